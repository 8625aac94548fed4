"""Placement in the world: a shape's transform, keyframed motion, and world-space bounds.

A shape is given in its local frame and placed by ``x_world = T(location) @ Rz @ Ry @ Rx @
S(scale) @ x_local`` (Blender's ``matrix_world`` for the XYZ euler order); keyframes are
interpolated linearly and held outside their range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Transform:
    location: Vec3 = (0.0, 0.0, 0.0)
    rotation_euler: Vec3 = (0.0, 0.0, 0.0)  # radians, XYZ order (Blender's default)
    scale: Vec3 = (1.0, 1.0, 1.0)

    def matrix(self) -> np.ndarray:
        """The 4x4 world matrix ``T(location) @ Rz @ Ry @ Rx @ S(scale)``."""
        rx, ry, rz = self.rotation_euler
        cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
        r_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        r_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        r_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        m = np.eye(4)
        m[:3, :3] = r_z @ r_y @ r_x @ np.diag(self.scale)
        m[:3, 3] = self.location
        return m


@dataclass(frozen=True)
class Keyframe:
    frame: float
    transform: Transform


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


def motion_samples(keys: tuple[Keyframe, ...], fallback: Transform) -> list[Transform]:
    """Poses along a keyframed motion (every key and at least 16 steps, and one per degree of
    turn, between two keys), or ``[fallback]`` when it does not move."""
    if not keys:
        return [fallback]
    poses = [keys[0].transform]
    for k0, k1 in zip(keys, keys[1:]):
        turn = max(abs(b - a) for a, b in zip(k0.transform.rotation_euler, k1.transform.rotation_euler))
        steps = max(16, math.ceil(math.degrees(turn)))
        poses += [interpolate_transform(keys, k0.frame + (k1.frame - k0.frame) * i / steps)
                  for i in range(1, steps + 1)]
    return poses


def velocity_matrix(m_old: np.ndarray, m_new: np.ndarray, dt: float) -> np.ndarray:
    """Affine map x -> v(x) of a body that moved from m_old to m_new in dt, for points x at
    the new pose: the point now at x was at M_old M_new^-1 x, so v = (I - M_old M_new^-1) x / dt."""
    if dt <= 0:
        return np.zeros((4, 4))
    return (np.eye(4) - m_old @ np.linalg.inv(m_new)) / dt


def box_corners(lo, hi) -> np.ndarray:
    """The 8 corners (8, 3) of the axis-aligned box lo .. hi."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return np.array([np.where(c, hi, lo) for c in np.ndindex(2, 2, 2)])


def transformed_bounds(points: np.ndarray, matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-space axis-aligned bounds (lo, hi) of local ``points`` (M, 3) placed by ``matrix``."""
    world = points @ matrix[:3, :3].T + matrix[:3, 3]
    return world.min(axis=0), world.max(axis=0)
