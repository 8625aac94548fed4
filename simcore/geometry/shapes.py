"""Shapes on the host: local signed distance fields of emitters and colliders, placed in the world.

Each shape is a local SDF (analytic for boxes and spheres; for meshes a dense level set made
by OpenVDB's mesh-to-level-set, covering only what can reach the domain) placed by a 4x4
matrix and keyframed for moving colliders (geometry/transform.py). This module says where a
shape is, what is inside it and how fast its points move; boundary.py rasterises colliders and
emitters.py fills shapes. What meshes are accepted or refused: docs/meshes.md.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from simcore.geometry.transform import (
    Transform,
    box_corners,
    interpolate_transform,
    motion_samples,
    transformed_bounds,
)
from simcore.io.meshfile import MeshFileError, TriangleMesh, clip_to_box, read_triangle_mesh, require_closed
from simcore.io.openvdb_shim import import_openvdb

if TYPE_CHECKING:
    from simcore.scene import Collider, Shape

MESH_LIMIT_ENV = "SIMCORE_MESH_LIMIT_GB"
MESH_LIMIT_GB = 4.0  # the largest level set (host lattice, its device copy, OpenVDB's grid) by default
REACH_PAD_CELLS = 6  # how far beyond the domain's walls (cells) a collider's level set still reaches
CLIP_GAIN = 2.0  # a mesh is cut to its reach only when that makes the work this many times smaller


@dataclass
class LocalLevelSet:
    """A dense SDF sampled on a local lattice: value[i, j, k] at ``origin + (i, j, k) * h``."""

    values: np.ndarray  # float32 (nx, ny, nz), negative inside
    origin: np.ndarray  # float64 (3,)
    h: float

    def sample(self, q: np.ndarray) -> np.ndarray:
        """Trilinear SDF at local points q (M, 3); points outside the lattice are outside."""
        g = (q - self.origin) / self.h
        hi = np.array(self.values.shape) - 1
        gc = np.clip(g, 0, hi - 1e-4)
        base = np.floor(gc).astype(int)
        f = gc - base
        result = np.zeros(len(q))
        for corner in np.ndindex(2, 2, 2):
            w = np.prod(np.where(corner, f, 1 - f), axis=1)
            result += w * self.values[tuple((base + corner).T)]
        return result + np.linalg.norm(g - gc, axis=1) * self.h


def local_sdf(shape: Shape, q: np.ndarray, level_set: LocalLevelSet | None = None) -> np.ndarray:
    """Signed distance of local points q (M, 3) to ``shape`` in its local frame."""
    if shape.kind == "box":
        lo, hi = np.asarray(shape.min), np.asarray(shape.max)
        d = np.abs(q - (lo + hi) / 2) - (hi - lo) / 2
        return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(axis=1), 0)
    if shape.kind == "sphere":
        return np.linalg.norm(q - np.asarray(shape.center), axis=1) - shape.radius
    return level_set.sample(q)


def local_bounds(shape: Shape, level_set: LocalLevelSet | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds of the shape in its local frame."""
    if shape.kind == "box":
        return np.asarray(shape.min, float), np.asarray(shape.max, float)
    if shape.kind == "sphere":
        c = np.asarray(shape.center, float)
        return c - shape.radius, c + shape.radius
    return level_set.origin, level_set.origin + (np.array(level_set.values.shape) - 1) * level_set.h


def world_bounds(shape: Shape, matrix: np.ndarray, level_set: LocalLevelSet | None = None):
    """World-space axis-aligned bounds of the transformed local bounds (8 corners)."""
    return transformed_bounds(box_corners(*local_bounds(shape, level_set)), matrix)


@dataclass(frozen=True)
class LatticePlan:
    """Where a mesh's level set is computed, in voxel indices (lo, hi inclusive)."""

    lattice: tuple[np.ndarray, np.ndarray] | None  # the dense lattice kept; None: it never nears the domain
    work: tuple[np.ndarray, np.ndarray]  # the box OpenVDB voxelises (its inside is filled)
    clip: bool  # the mesh is cut to ``work`` first

    @property
    def bytes(self) -> int:
        """The estimate :func:`mesh_level_set` checks: the float32 lattice twice (host and
        device) and OpenVDB's grids while it fills the work box (about 12 bytes a voxel at
        their peak, measured on a closed cube of 9 M voxels)."""
        return 0 if self.lattice is None else 8 * _voxels(self.lattice) + 12 * _voxels(self.work)


def plan_lattice(points: np.ndarray, h: float, exterior_band: int = 3,
                 reach: tuple[np.ndarray, np.ndarray] | None = None) -> LatticePlan:
    """The lattice of a mesh with vertices ``points`` at voxel h: its bounds grown by the
    band and a voxel, cut to ``reach`` (local lo, hi: :func:`reach_box`) when given. The
    mesh itself is cut to that lattice (grown by the band and two voxels, so the distances
    inside it stay exact) when that makes OpenVDB's work CLIP_GAIN times smaller."""
    full = _voxel_bounds(points, h, exterior_band + 1)
    if reach is None:
        return LatticePlan(full, full, False)
    lattice = _intersection(full, _voxel_bounds(np.asarray(reach), h, 0))
    if lattice is None:
        return LatticePlan(None, full, False)
    cut = (lattice[0] - exterior_band - 2, lattice[1] + exterior_band + 2)
    if _voxels(full) > CLIP_GAIN * _voxels(cut):
        return LatticePlan(lattice, cut, True)
    return LatticePlan(lattice, full, False)


def mesh_level_set(shape: Shape, voxel_size: float, exterior_band: int = 3, role: str = "collider",
                   reach: tuple[np.ndarray, np.ndarray] | None = None) -> LocalLevelSet:
    """SDF of a mesh in its local frame, through OpenVDB's mesh-to-level-set, on the lattice
    :func:`plan_lattice` gives. ``role`` "emitter" needs a closed mesh with an inside; a
    "collider" from an open mesh (or a closed one with no inside) is a shell, solid within
    one voxel of its surface. Raises MeshFileError (one line) for a mesh it cannot use."""
    h = voxel_size
    mesh = read_triangle_mesh(shape.path)
    if role == "emitter":
        require_closed(mesh, shape.path)
    plan = plan_lattice(mesh.points, h, exterior_band, reach)
    _check_memory(shape.path, plan, h)
    if plan.clip:
        mesh = clip_to_box(mesh, plan.work[0] * h, plan.work[1] * h, cap_depth=2 * h)
    if plan.lattice is None or len(mesh.triangles) == 0:  # nothing of it comes near the domain
        far = plan.work[0] if plan.lattice is None else plan.lattice[0]
        return LocalLevelSet(np.full((2, 2, 2), exterior_band * h, np.float32), far * h, h)
    shell = not mesh.closed
    interior_band = float(max(plan.work[1] - plan.work[0]))
    values = _openvdb_level_set(mesh, h, plan.lattice, exterior_band + shell, interior_band)
    inside = bool((values < -0.5 * h).any())
    if role == "emitter" and not inside:
        raise MeshFileError(
            f"mesh {shape.path} encloses no volume at a {h:.3g} voxel (in its own units): it is flat, "
            "double-sided or thinner than a voxel; an emitter needs a closed mesh with an inside")
    if not inside and not shell:  # closed but flat (a double-sided sheet): a shell after all
        shell = True
        values = _openvdb_level_set(mesh, h, plan.lattice, exterior_band + 1, interior_band)
    if shell:
        values = np.minimum(values, np.abs(values) - np.float32(h))
    return LocalLevelSet(values, plan.lattice[0] * h, h)


def _openvdb_level_set(mesh: TriangleMesh, h: float, lattice, exterior_band: int,
                       interior_band: float) -> np.ndarray:
    """OpenVDB's level set of the mesh at voxel h, copied into the dense ``lattice``
    (lo, hi voxel indices, inclusive); ``interior_band`` voxels resolve the inside."""
    vdb = import_openvdb()
    grid = vdb.FloatGrid.createLevelSetFromPolygons(
        mesh.points.astype(np.float32), triangles=mesh.triangles.astype(np.uint32),
        transform=vdb.createLinearTransform(voxelSize=h),
        exBandWidth=float(exterior_band), inBandWidth=interior_band)
    lo, hi = lattice
    values = np.zeros(tuple(hi - lo + 1), dtype=np.float32)
    grid.copyToArray(values, ijk=tuple(int(i) for i in lo))
    return values


def _voxel_bounds(points: np.ndarray, h: float, pad: int) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) voxel indices of the points' bounds, ``pad`` voxels more on every side."""
    lo = np.floor(points.min(axis=0) / h).astype(np.int64) - pad
    hi = np.ceil(points.max(axis=0) / h).astype(np.int64) + pad
    return lo, hi


def _intersection(a, b):
    lo, hi = np.maximum(a[0], b[0]), np.minimum(a[1], b[1])
    return (lo, hi) if np.all(hi > lo) else None


def _voxels(bounds) -> int:
    return int(np.prod((bounds[1] - bounds[0] + 1).astype(float)))


def mesh_memory_limit() -> float:
    """Bytes a mesh's level set may take: MESH_LIMIT_GB, or the SIMCORE_MESH_LIMIT_GB
    environment variable."""
    text = os.environ.get(MESH_LIMIT_ENV)
    if text is None:
        return MESH_LIMIT_GB * 1e9
    try:
        gigabytes = float(text)
    except ValueError:
        gigabytes = math.nan
    if not gigabytes > 0 or math.isinf(gigabytes):
        raise MeshFileError(f"{MESH_LIMIT_ENV} must be a number of gigabytes > 0; got {text!r}")
    return gigabytes * 1e9


def _check_memory(path, plan: LatticePlan, h: float) -> None:
    """Refuse, before any allocation, a level set bigger than mesh_memory_limit()."""
    limit = mesh_memory_limit()
    if plan.bytes > limit:
        dims = "x".join(str(int(n)) for n in plan.lattice[1] - plan.lattice[0] + 1)
        raise MeshFileError(
            f"mesh {path} needs a {dims} level set at a {h:.3g} voxel (in its own units): about "
            f"{plan.bytes / 1e9:.3g} GB, over the {limit / 1e9:.3g} GB limit ({MESH_LIMIT_ENV}); use a "
            "coarser domain.resolution or a smaller, uniformly scaled mesh")


def reach_box(domain: tuple, transforms: list[Transform], pad: float) -> tuple[np.ndarray, np.ndarray]:
    """The local-frame box that can reach the domain (lo, hi world corners) grown by ``pad``
    (m): the union of its images under the inverse of every pose in ``transforms`` (a
    dense sampling of the motion, :func:`motion_samples`), plus a sliver for the chords
    between the samples (a turn of at most a degree strays 4e-5 of the radius from its chord)."""
    lo, hi = np.asarray(domain[0], float) - pad, np.asarray(domain[1], float) + pad
    corners = box_corners(lo, hi)
    images = []
    for t in transforms:
        inverse = np.linalg.inv(t.matrix())
        images.append(corners @ inverse[:3, :3].T + inverse[:3, 3])
    images = np.concatenate(images)
    sliver = 1e-4 * np.linalg.norm(images, axis=1).max() if len(transforms) > 1 else 0.0
    return images.min(axis=0) - sliver, images.max(axis=0) + sliver


def collider_voxel(collider: Collider, dx: float, domain: tuple | None = None):
    """(voxel, reach) of a mesh collider's level set: dx over its largest scale (so no axis
    is coarser than a cell), and with ``domain`` (lo, hi world corners) the local box that
    can reach it (:func:`reach_box`, REACH_PAD_CELLS cells beyond the walls), else None."""
    poses = motion_samples(collider.keyframes, collider.shape.transform)
    voxel = dx / max(max(abs(s) for s in t.scale) for t in poses)
    return voxel, None if domain is None else reach_box(domain, poses, REACH_PAD_CELLS * dx)


class ColliderGeometry:
    """One collider: its local SDF and its world matrix at any (fractional) frame."""

    def __init__(self, collider: Collider, dx: float, domain: tuple | None = None):
        """``domain`` (lo, hi world corners): build a mesh's level set only where it can
        reach the domain (the whole mesh when None)."""
        self.collider = collider
        self.shape = collider.shape
        self.friction = collider.friction
        self.level_set = None
        if self.shape.kind == "mesh":
            voxel, reach = collider_voxel(collider, dx, domain)
            self.level_set = mesh_level_set(self.shape, voxel, reach=reach)

    @property
    def animated(self) -> bool:
        return self.collider.animated

    def transform_at(self, frame: float) -> Transform:
        if self.collider.keyframes:
            return interpolate_transform(self.collider.keyframes, frame)
        return self.shape.transform

    def matrix_at(self, frame: float) -> np.ndarray:
        return self.transform_at(frame).matrix()
