"""Triangle meshes from OBJ, PLY and STL files (through meshio), for mesh emitters and colliders.

A file is read, checked and repaired here, once, so that every later step sees a clean
triangle soup: polygons fan-triangulated, vertices at exactly the same position welded into
one, only the vertices the faces use, no triangle without an area and no triangle twice.
What cannot be repaired (no file, no faces, faces naming vertices the file lacks, NaN or
infinite coordinates) raises :class:`MeshFileError` with a one-line reason naming the file.
docs/meshes.md lists them all. :func:`clip_to_box` cuts a mesh to the part near the domain.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

READERS = {".obj": "obj", ".ply": "ply", ".stl": "stl"}  # suffix -> meshio's format module


class MeshFileError(ValueError):
    """A mesh file that cannot be read or holds no usable triangles (one-line message)."""


@dataclass(frozen=True)
class TriangleMesh:
    """A checked triangle mesh: ``points`` float64 (N, 3), ``triangles`` int64 (M, 3)."""

    points: np.ndarray
    triangles: np.ndarray
    open_edges: int = 0  # edges used by an odd number of triangles: 0 for a closed mesh
    dropped: int = 0  # degenerate and duplicate triangles left out

    @property
    def closed(self) -> bool:
        return self.open_edges == 0


def require_closed(mesh: TriangleMesh, path: str | Path) -> TriangleMesh:
    """``mesh`` if it is closed (what an emitter needs), else MeshFileError."""
    if not mesh.closed:
        raise MeshFileError(
            f"mesh {path} is not closed ({mesh.open_edges} open edges: a hole's rim or a loose sheet's "
            "border): an emitter fills a closed mesh's inside (close the holes, e.g. in Blender: Merge by "
            "Distance, then Fill Holes)")
    return mesh


def load_triangle_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``(points float64 (N, 3), triangles int64 (M, 3))`` of the checked mesh at ``path``."""
    mesh = read_triangle_mesh(path)
    return mesh.points, mesh.triangles


def read_triangle_mesh(path: str | Path) -> TriangleMesh:
    """Read, check and repair the mesh at ``path`` (see the module docstring)."""
    path = Path(path)
    points, faces = _read_file(path)
    _check_indices(path, points, faces)
    _check_finite(path, points, faces)
    return _repaired(path, points, faces)


# -- reading ------------------------------------------------------------------------------------
def _read_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Raw ``(points (N, 3), triangles (M, 3))`` of the file; polygons fan-triangulated."""
    import meshio

    if not path.is_file():
        raise MeshFileError(f"mesh file not found: {path}")
    kind = READERS.get(path.suffix.lower())
    if kind is None:
        raise MeshFileError(f"unsupported mesh file type {path.suffix!r}: {path}")
    try:  # the format's own reader: meshio.read() prints and calls sys.exit() on a bad file
        mesh = getattr(meshio, kind).read(str(path))
        points = np.asarray(mesh.points, dtype=np.float64)
        blocks = [(block.type, np.asarray(block.data)) for block in mesh.cells]
    except Exception as exc:  # meshio raises many types; report them in one line
        reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
        raise MeshFileError(f"cannot read mesh {path}: {reason}") from None
    triangles = [tri for kind, faces in blocks for tri in _fan(kind, faces)]
    if points.size == 0 and not triangles:
        raise MeshFileError(f"mesh {path} has no vertices and no faces (an empty or non-mesh file)")
    if not triangles:
        raise MeshFileError(f"mesh {path} has {len(points)} vertices but no faces")
    if points.ndim != 2 or points.shape[1] < 3:
        points = points.reshape(len(points), -1) if points.size else np.zeros((0, 3))
        if points.shape[1] < 3:
            raise MeshFileError(f"mesh {path}: vertices have {points.shape[1]} coordinates, 3 needed")
    return points[:, :3], np.concatenate(triangles)


def _fan(kind: str, faces: np.ndarray) -> list[np.ndarray]:
    """Triangles of a block of polygons (a fan from each polygon's first vertex)."""
    if kind in ("line", "vertex") or faces.ndim != 2 or faces.shape[1] < 3:
        return []
    faces = faces.astype(np.int64)
    return [faces[:, [0, k, k + 1]] for k in range(1, faces.shape[1] - 1)]


# -- checks -------------------------------------------------------------------------------------
def _check_indices(path: Path, points: np.ndarray, triangles: np.ndarray) -> None:
    """Every face must name vertices the file has (OBJ's relative, negative indices are
    not supported: meshio does not resolve them)."""
    bad = ((triangles < 0) | (triangles >= len(points))).any(axis=1)
    if bad.any():
        relative = " (relative, negative OBJ indices are not supported)" if triangles.min() < 0 else ""
        raise MeshFileError(
            f"mesh {path}: {int(bad.sum())} of {len(triangles)} triangles refer to vertices the file "
            f"does not have{relative} (it has {len(points)}; first: triangle {int(np.argmax(bad)) + 1})")


def _check_finite(path: Path, points: np.ndarray, triangles: np.ndarray) -> None:
    """The vertices the faces use must have finite coordinates."""
    used = np.unique(triangles)
    bad = used[~np.isfinite(points[used]).all(axis=1)]
    if len(bad):
        raise MeshFileError(
            f"mesh {path}: {len(bad)} of {len(used)} vertices have NaN or infinite coordinates "
            f"(first: vertex {int(bad[0]) + 1})")


# -- repairs ------------------------------------------------------------------------------------
def _repaired(path: Path, points: np.ndarray, triangles: np.ndarray) -> TriangleMesh:
    """Weld equal vertices, count open edges, drop degenerate and duplicate triangles and
    the vertices no triangle uses."""
    # + 0.0 turns -0.0 into 0.0, so that the two weld
    unique, inverse = np.unique(points + 0.0, axis=0, return_inverse=True)
    triangles = inverse.reshape(-1)[triangles]
    distinct = ((triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2])
                & (triangles[:, 2] != triangles[:, 0]))
    # Open edges before the duplicates go: two closed boxes glued face to face stay closed.
    open_edges = count_open_edges(triangles[distinct])
    p = unique[triangles]
    area = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    keep = distinct & area.any(axis=1)
    _, first = np.unique(np.sort(triangles, axis=1), axis=0, return_index=True)
    once = np.zeros(len(triangles), dtype=bool)
    once[first] = True
    keep &= once
    if not keep.any():
        raise MeshFileError(f"mesh {path}: none of its {len(triangles)} triangles has an area "
                            "(all are degenerate: repeated or collinear vertices)")
    return _compact(unique, triangles[keep], open_edges, int(len(triangles) - keep.sum()))


def _compact(points: np.ndarray, triangles: np.ndarray, open_edges: int, dropped: int) -> TriangleMesh:
    """The mesh with only the vertices its triangles use."""
    used, inverse = np.unique(triangles, return_inverse=True)
    return TriangleMesh(points[used], inverse.reshape(-1, 3).astype(np.int64), open_edges, dropped)


def count_open_edges(triangles: np.ndarray) -> int:
    """Edges used by an odd number of triangles: a hole's rim, a loose sheet's border, a fin
    on a closed surface. 0 for a closed mesh (manifold or not)."""
    if len(triangles) == 0:
        return 0
    edges = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    keys = edges[:, 0] * (int(triangles.max()) + 1) + edges[:, 1]
    _, counts = np.unique(keys, return_counts=True)
    return int((counts % 2 == 1).sum())


# -- clipping -----------------------------------------------------------------------------------
def clip_to_box(mesh: TriangleMesh, lo, hi, cap_depth: float) -> TriangleMesh:
    """The part of ``mesh`` inside the box [lo, hi]: triangles crossing a face are cut
    there. A closed mesh stays closed where it can: each cut is capped by a cone from an
    apex ``cap_depth`` outside the face (outside the box, so nothing inside it changes),
    unless a cut has a hole in it (a pipe leaving the box), which a cone would plug; then
    the result is the open cut (``open_edges > 0``)."""
    if mesh.closed:
        capped = _clip(mesh, lo, hi, cap_depth)
        if capped is not None and capped.closed:
            return capped
    return _clip(mesh, lo, hi, None)


def _clip(mesh: TriangleMesh, lo, hi, cap_depth: float | None) -> TriangleMesh | None:
    """Cut by the six faces in turn; None when a cap cannot be made."""
    points, triangles = mesh.points, mesh.triangles
    for axis in range(3):
        for side, bound in ((-1.0, lo[axis]), (1.0, hi[axis])):
            if len(triangles) == 0:
                break
            plane = _free_plane(points[:, axis], float(bound), side)
            if (side * (points[np.unique(triangles), axis] - plane)).max() <= 0:
                continue  # nothing beyond this face
            points, triangles, rim = _cut(points, triangles, axis, side, plane)
            if cap_depth is not None and len(rim):
                cap = _cone_cap(points, rim, axis, side, plane, cap_depth)
                if cap is None:
                    return None
                points = np.vstack([points, cap[0]])
                triangles = np.vstack([triangles, cap[1]])
    if len(triangles) == 0:
        return TriangleMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), 0, mesh.dropped)
    return _compact(points, triangles, count_open_edges(triangles), mesh.dropped)


def _free_plane(x: np.ndarray, bound: float, side: float) -> float:
    """``bound`` moved outward until no vertex lies exactly on it (so every vertex is on
    one side and every cut edge has one crossing point)."""
    step = max(abs(bound), 1.0) * 1e-9
    while np.any(x == bound):
        bound += side * step
        step *= 2
    return bound


def _cut(points, triangles, axis: int, side: float, plane: float):
    """Keep the part of the triangles on the inner side of the plane ``side * (x[axis] -
    plane) <= 0``. Returns the new points, triangles and the rim: the new edges on the
    plane (E, 2), each directed as in its triangle."""
    outside = side * (points[:, axis] - plane) > 0
    count = outside[triangles].sum(axis=1)
    kept = triangles[count == 0]
    one = _rolled(triangles[count == 1], outside, True)  # the outside vertex first
    two = _rolled(triangles[count == 2], outside, False)  # the inside vertex first
    crossing = np.vstack([one[:, [0, 1]], one[:, [0, 2]], two[:, [0, 1]], two[:, [0, 2]]])
    pairs, index = np.unique(np.sort(crossing, axis=1), axis=0, return_inverse=True)
    index = index.reshape(-1) + len(points)
    a, b = points[pairs[:, 0]], points[pairs[:, 1]]  # from the lower index: shared cuts match
    t = (plane - a[:, axis]) / (b[:, axis] - a[:, axis])
    new = a + t[:, None] * (b - a)
    new[:, axis] = plane
    n1, n2 = len(one), len(two)
    ab1, ac1 = index[:n1], index[n1:2 * n1]
    ab2, ac2 = index[2 * n1:2 * n1 + n2], index[2 * n1 + n2:]
    pieces = [kept,
              np.stack([ab1, one[:, 1], one[:, 2]], axis=1), np.stack([ab1, one[:, 2], ac1], axis=1),
              np.stack([two[:, 0], ab2, ac2], axis=1)]
    rim = np.vstack([np.stack([ac1, ab1], axis=1), np.stack([ab2, ac2], axis=1)])
    return np.vstack([points, new]), np.vstack(pieces).astype(np.int64), rim


def _rolled(triangles: np.ndarray, outside: np.ndarray, odd_one_outside: bool) -> np.ndarray:
    """Triangles turned (keeping their winding) so that the vertex alone on its side is first."""
    alone = outside[triangles] if odd_one_outside else ~outside[triangles]
    first = np.argmax(alone, axis=1)
    order = (first[:, None] + np.arange(3)) % 3
    return np.take_along_axis(triangles, order, axis=1)


def _cone_cap(points, rim, axis: int, side: float, plane: float, depth: float):
    """(points (1, 3), triangles (E, 3)) closing the rim with a cone whose apex lies
    ``depth`` beyond the plane; None when one rim loop lies inside another (a hole in the
    cut, which the cone would plug)."""
    if _nested_loops(points, rim, axis):
        return None
    apex = points[np.unique(rim)].mean(axis=0)
    apex[axis] = plane + side * depth
    apex_index = len(points)
    cap = np.stack([rim[:, 1], rim[:, 0], np.full(len(rim), apex_index)], axis=1)
    return apex[None], cap


def _nested_loops(points, rim, axis: int) -> bool:
    """Whether a vertex of one rim loop lies inside another loop (even-odd rule, in the plane)."""
    loop = _components(rim)
    u, v = [a for a in range(3) if a != axis]
    seg = points[rim]  # (E, 2, 3)
    y0, y1 = seg[:, 0, v], seg[:, 1, v]
    x0, x1 = seg[:, 0, u], seg[:, 1, u]
    for k in np.unique(loop):
        px, py = points[rim[loop == k][0, 0], [u, v]]
        other = loop != k
        straddle = other & ((y0 > py) != (y1 > py))
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
        hits = np.bincount(loop[straddle & (x_at > px)], minlength=loop.max() + 1)
        if np.any(hits % 2 == 1):
            return True
    return False


def _components(edges: np.ndarray) -> np.ndarray:
    """Connected component label of each edge (union-find over its vertices)."""
    parent: dict[int, int] = {}

    def find(i: int) -> int:
        root = i
        while parent.setdefault(root, root) != root:
            root = parent[root]
        while parent[i] != root:
            parent[i], i = root, parent[i]
        return root

    for a, b in edges.tolist():
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(a) for a in edges[:, 0].tolist()])
    return np.unique(roots, return_inverse=True)[1].reshape(-1)
