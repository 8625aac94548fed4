"""The liquid surface on disk: one binary little-endian PLY triangle mesh per frame.

The layout is docs/cache-format.md's "Liquid files"; :func:`read_liquid_mesh` is a strict reader
of exactly it (use meshio or Blender for general PLY files). Files are written atomically and
byte-for-byte deterministically. No Taichi here: :class:`LiquidMesh` is plain NumPy.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simcore.io.atomic import atomic_write_bytes

_FORMAT_LINE = "format binary_little_endian 1.0"
_POSITION = ("x", "y", "z")
_VELOCITY = ("vx", "vy", "vz")
_FACE_LINES = ["property list uchar int vertex_indices"]
_FACE_DTYPE = np.dtype([("count", "u1"), ("indices", "<i4", (3,))])  # packed: 13 bytes


class LiquidMeshFileError(ValueError):
    """A liquid mesh file that is missing, not one of ours, or truncated (one line naming the file)."""


@dataclass(frozen=True, eq=False)
class LiquidMesh:
    """A closed triangle mesh of the liquid surface (arrays are coerced to these dtypes)."""

    vertices: np.ndarray  # float32 (V, 3), world coordinates (metres, Z up)
    triangles: np.ndarray  # int32 (T, 3), counter-clockwise seen from outside
    velocities: np.ndarray | None = None  # float32 (V, 3) per-vertex velocity (m/s), or None

    def __post_init__(self):
        vertices = np.ascontiguousarray(self.vertices, dtype=np.float32).reshape(-1, 3)
        triangles = np.ascontiguousarray(self.triangles, dtype=np.int32).reshape(-1, 3)
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "triangles", triangles)
        if self.velocities is not None:
            velocities = np.ascontiguousarray(self.velocities, dtype=np.float32)
            if velocities.shape != vertices.shape:
                raise ValueError(f"liquid mesh velocities must have shape {vertices.shape}, "
                                 f"got {velocities.shape}")
            object.__setattr__(self, "velocities", velocities)
        if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(vertices)):
            raise ValueError(f"liquid mesh triangles index outside the {len(vertices)} vertices")

    @classmethod
    def empty(cls, with_velocity: bool) -> LiquidMesh:
        """No liquid: 0 vertices and 0 triangles (with an empty velocity array if asked)."""
        vertices = np.zeros((0, 3), np.float32)
        return cls(vertices, np.zeros((0, 3), np.int32), vertices.copy() if with_velocity else None)

    def volume(self) -> float:
        """The signed enclosed volume (m^3) by the divergence theorem, sum of a . (b x c) / 6 over the
        triangles; positive for a closed mesh with outward normals."""
        if not len(self.triangles):
            return 0.0
        points = self.vertices.astype(np.float64)
        points -= points.mean(axis=0)  # translation-invariant for a closed mesh; keeps precision
        a, b, c = (points[self.triangles[:, n]] for n in range(3))
        return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


# -- writing --------------------------------------------------------------------------------------
def _vertex_names(with_velocity: bool) -> tuple[str, ...]:
    return _POSITION + _VELOCITY if with_velocity else _POSITION


def _header(vertex_count: int, face_count: int, with_velocity: bool) -> list[str]:
    return ["ply", _FORMAT_LINE, f"element vertex {vertex_count}",
            *(f"property float {name}" for name in _vertex_names(with_velocity)),
            f"element face {face_count}", *_FACE_LINES, "end_header"]


def liquid_mesh_to_bytes(mesh: LiquidMesh) -> bytes:
    """The complete PLY file of ``mesh``."""
    with_velocity = mesh.velocities is not None
    columns = [mesh.vertices, mesh.velocities] if with_velocity else [mesh.vertices]
    vertices = np.concatenate(columns, axis=1).astype("<f4")
    faces = np.empty(len(mesh.triangles), dtype=_FACE_DTYPE)
    faces["count"] = 3
    faces["indices"] = mesh.triangles
    header = "\n".join(_header(len(vertices), len(faces), with_velocity)) + "\n"
    return header.encode("ascii") + vertices.tobytes() + faces.tobytes()


def write_liquid_mesh(path: str | Path, mesh: LiquidMesh) -> Path:
    """Write ``mesh`` to ``path`` atomically as a binary PLY (see the module's docstring); return the path."""
    return atomic_write_bytes(path, liquid_mesh_to_bytes(mesh))


# -- reading --------------------------------------------------------------------------------------
def read_liquid_mesh(path: str | Path) -> LiquidMesh:
    """Read a file written by :func:`write_liquid_mesh`.

    Raises :class:`LiquidMeshFileError` (a ValueError), one line naming the file, when it is
    missing, has another header, is truncated or longer, or holds a face that is not a
    triangle of existing vertices.
    """
    path = Path(path)
    if not path.is_file():
        raise LiquidMeshFileError(f"liquid mesh file not found: {path}")
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise LiquidMeshFileError(f"{path} is not a PLY file")
    lines = data[:end].decode("ascii", "replace").split("\n")[:-1] + ["end_header"]
    counts = _header_counts(lines)
    if counts is None:
        raise LiquidMeshFileError(f"{path} is not a simcore liquid mesh PLY (unexpected header)")
    vertex_count, face_count, with_velocity = counts
    vertex_dtype = np.dtype([(name, "<f4") for name in _vertex_names(with_velocity)])
    body = data[end + len(b"end_header\n"):]
    expected = vertex_count * vertex_dtype.itemsize + face_count * _FACE_DTYPE.itemsize
    if len(body) != expected:
        raise LiquidMeshFileError(f"{path}: {vertex_count} vertices and {face_count} faces need {expected} bytes "
                                  f"after the header, found {len(body)}")
    split = vertex_count * vertex_dtype.itemsize
    vertices = np.frombuffer(body[:split], dtype="<f4").reshape(vertex_count, len(vertex_dtype))
    faces = np.frombuffer(body[split:], dtype=_FACE_DTYPE)
    if np.any(faces["count"] != 3):
        raise LiquidMeshFileError(f"{path}: a face is not a triangle")
    triangles = faces["indices"]
    if face_count and (triangles.min() < 0 or triangles.max() >= vertex_count):
        raise LiquidMeshFileError(f"{path}: a face indexes a vertex outside 0..{vertex_count - 1}")
    return LiquidMesh(vertices[:, :3].copy(), triangles.copy(), vertices[:, 3:].copy() if with_velocity else None)


def _header_counts(lines: list[str]) -> tuple[int, int, bool] | None:
    """(vertices, faces, with velocity) when ``lines`` are exactly one of our two headers, else None."""
    vertex = re.fullmatch(r"element vertex (\d+)", lines[2]) if len(lines) > 2 else None
    with_velocity = len(lines) > 6 and lines[6] == "property float vx"
    face_at = 3 + len(_vertex_names(with_velocity))
    face = re.fullmatch(r"element face (\d+)", lines[face_at]) if len(lines) > face_at else None
    if vertex is None or face is None:
        return None
    counts = int(vertex[1]), int(face[1]), with_velocity
    return counts if lines == _header(*counts) else None
