"""Triangle meshes from OBJ, PLY and STL files (through meshio), for mesh emitters and colliders."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class MeshFileError(ValueError):
    """A mesh file that cannot be read or holds no triangles."""


def load_triangle_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(points float64 (N, 3), triangles int64 (M, 3))`` of the mesh at ``path``.

    Quads and other polygons are fan-triangulated. Raises :class:`MeshFileError` with a
    one-line reason when the file is missing, unreadable or has no faces.
    """
    import meshio

    path = Path(path)
    if not path.is_file():
        raise MeshFileError(f"mesh file not found: {path}")
    try:
        mesh = meshio.read(path)
    except Exception as exc:  # meshio raises many types; report them in one line
        raise MeshFileError(f"cannot read mesh {path}: {exc}".splitlines()[0]) from None
    triangles = []
    for block in mesh.cells:
        faces = np.asarray(block.data, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] < 3 or block.type in ("line", "vertex"):
            continue
        for k in range(1, faces.shape[1] - 1):  # fan triangulation of polygons
            triangles.append(faces[:, [0, k, k + 1]])
    if not triangles:
        raise MeshFileError(f"mesh {path} has no faces")
    points = np.asarray(mesh.points, dtype=np.float64)[:, :3]
    return points, np.concatenate(triangles)
