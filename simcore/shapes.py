"""Shapes on the host: transforms, keyframes and local signed distance fields.

Every emitter and collider shape is a local SDF (analytic for boxes and spheres; a dense
level set made by OpenVDB's own mesh-to-level-set for meshes) placed in the world by a 4x4
matrix, keyframed for moving colliders. boundary.py rasterises colliders onto the grid each
substep and emitters.py fills shapes with particles; this module only says *where* a shape
is, what is inside it and how fast each of its points moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .io.meshfile import load_triangle_mesh
from .io.openvdb_shim import import_openvdb
from .scene import Collider, Keyframe, Shape, Transform


def interpolate_transform(keys: tuple[Keyframe, ...], frame: float) -> Transform:
    """Linear interpolation of location, rotation and scale; held outside the keyed range."""
    if frame <= keys[0].frame:
        return keys[0].transform
    if frame >= keys[-1].frame:
        return keys[-1].transform
    for k0, k1 in zip(keys, keys[1:]):
        if k0.frame <= frame <= k1.frame:
            s = (frame - k0.frame) / (k1.frame - k0.frame)
            lerp = lambda a, b: tuple((1 - s) * x + s * y for x, y in zip(a, b))  # noqa: E731
            a, b = k0.transform, k1.transform
            return Transform(lerp(a.location, b.location), lerp(a.rotation_euler, b.rotation_euler),
                             lerp(a.scale, b.scale))
    return keys[-1].transform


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
    lo, hi = local_bounds(shape, level_set)
    corners = np.array([np.where(c, hi, lo) for c in np.ndindex(2, 2, 2)])
    world = corners @ matrix[:3, :3].T + matrix[:3, 3]
    return world.min(axis=0), world.max(axis=0)


def mesh_level_set(shape: Shape, voxel_size: float, exterior_band: int = 3) -> LocalLevelSet:
    """SDF of a closed mesh in its local frame, through OpenVDB's mesh-to-level-set."""
    vdb = import_openvdb()
    points, triangles = load_triangle_mesh(shape.path)
    lo = np.floor(points.min(axis=0) / voxel_size).astype(int) - exterior_band - 1
    hi = np.ceil(points.max(axis=0) / voxel_size).astype(int) + exterior_band + 1
    interior_band = float(max(hi - lo))  # resolve the whole inside, so pushout always has a gradient
    grid = vdb.FloatGrid.createLevelSetFromPolygons(
        points.astype(np.float32), triangles=triangles.astype(np.uint32),
        transform=vdb.createLinearTransform(voxelSize=voxel_size),
        exBandWidth=float(exterior_band), inBandWidth=interior_band)
    values = np.zeros(tuple(hi - lo + 1), dtype=np.float32)
    grid.copyToArray(values, ijk=tuple(int(i) for i in lo))
    return LocalLevelSet(values, lo * voxel_size, voxel_size)


class ColliderGeometry:
    """One collider: its local SDF and its world matrix at any (fractional) frame."""

    def __init__(self, collider: Collider, dx: float):
        self.collider = collider
        self.shape = collider.shape
        self.friction = collider.friction
        self.level_set = None
        if self.shape.kind == "mesh":
            largest_scale = max(max(abs(s) for s in k.transform.scale)
                                for k in (collider.keyframes or (Keyframe(1, self.shape.transform),)))
            self.level_set = mesh_level_set(self.shape, dx / largest_scale)

    @property
    def animated(self) -> bool:
        return self.collider.animated

    def transform_at(self, frame: float) -> Transform:
        if self.collider.keyframes:
            return interpolate_transform(self.collider.keyframes, frame)
        return self.shape.transform

    def matrix_at(self, frame: float) -> np.ndarray:
        return self.transform_at(frame).matrix()


def velocity_matrix(m_old: np.ndarray, m_new: np.ndarray, dt: float) -> np.ndarray:
    """Affine map x -> v(x) of a body that moved from m_old to m_new in dt, for points x at
    the new pose: the point now at x was at M_old M_new^-1 x, so v = (I - M_old M_new^-1) x / dt."""
    if dt <= 0:
        return np.zeros((4, 4))
    return (np.eye(4) - m_old @ np.linalg.inv(m_new)) / dt
