"""The scene file: parse, validate and hold the static description of a bake (the "Model").

A scene is a TOML file (docs/scene-format.md). World units are meters, Z is up, the frame
is right-handed and frames are 1-based: exactly Blender's conventions, so the add-on and the
solver never convert axes.

Every shape (emitter or collider) is given in its *local* frame and placed in the world by
``location``, ``rotation_euler`` (radians, Blender's default XYZ order) and ``scale``:
``x_world = T(location) @ R(rotation_euler) @ S(scale) @ x_local``. The defaults are the
identity, so a box's ``min``/``max`` and a sphere's ``center``/``radius`` are world
coordinates unless a transform is given. A collider with ``keyframes`` overrides that
transform over time (linear interpolation between keys, held constant outside them).

``load_scene`` is the only entry point; it raises :class:`SceneError` (one line naming the
file, the key, the allowed values and what was given) for any bad input.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

Vec3 = tuple[float, float, float]

TRANSFERS = ("apic", "flip", "pic")
ARCHES = ("auto", "cpu", "cuda", "vulkan", "metal")
MATERIAL_KINDS = ("liquid", "granular")
SHAPE_KINDS = ("box", "sphere", "mesh")
MESH_SUFFIXES = (".obj", ".ply", ".stl")


class SceneError(ValueError):
    """Bad scene input. ``str(err)`` is one line: ``FILE: KEY: problem (allowed ...; got ...)``."""

    def __init__(self, path: Path | str, key: str, message: str):
        self.path = str(path)
        self.key = key
        self.message = message
        super().__init__(f"{self.path}: {key}: {message}")


@dataclass(frozen=True)
class SceneInfo:
    name: str
    fps: float = 24.0
    frames: int = 48
    gravity: Vec3 = (0.0, 0.0, -9.81)


@dataclass(frozen=True)
class Domain:
    min: Vec3
    max: Vec3
    resolution: int = 64  # cells on the longest axis
    wall_friction: float = 0.3  # mu of Eq. 22 on the domain walls

    @property
    def dx(self) -> float:
        """Cell size: the longest extent divided by ``resolution``."""
        return max(b - a for a, b in zip(self.min, self.max)) / self.resolution

    @property
    def shape(self) -> tuple[int, int, int]:
        """Cells per axis; the domain's max corner is snapped up to whole cells."""
        dx = self.dx
        return tuple(max(1, math.ceil((b - a) / dx - 1e-6)) for a, b in zip(self.min, self.max))

    @property
    def grid_max(self) -> Vec3:
        """Max corner of the grid (``min + shape * dx``), >= ``max``."""
        return tuple(a + n * self.dx for a, n in zip(self.min, self.shape))


@dataclass(frozen=True)
class SolverSettings:
    transfer: str = "apic"  # one of TRANSFERS
    flip_blend: float = 0.97  # FLIP fraction of the FLIP/PIC blend, used when transfer == "flip"
    cfl: float = 2.0  # max cells a particle may travel per substep
    max_substeps: int = 64  # per frame
    pressure_tolerance: float = 1e-6  # relative residual of the MGPCG solve
    arch: str = "auto"  # one of ARCHES


@dataclass(frozen=True)
class Material:
    name: str
    kind: str  # one of MATERIAL_KINDS
    density: float = 1000.0  # kg/m^3
    particles_per_cell: int = 8


@dataclass(frozen=True)
class Transform:
    location: Vec3 = (0.0, 0.0, 0.0)
    rotation_euler: Vec3 = (0.0, 0.0, 0.0)  # radians, XYZ order (Blender's default)
    scale: Vec3 = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Shape:
    """A solid region in its local frame. Only the fields of its ``kind`` are meaningful."""

    kind: str  # one of SHAPE_KINDS
    min: Vec3 = (0.0, 0.0, 0.0)  # box
    max: Vec3 = (0.0, 0.0, 0.0)  # box
    center: Vec3 = (0.0, 0.0, 0.0)  # sphere
    radius: float = 0.0  # sphere
    path: Path | None = None  # mesh: absolute path (resolved against the scene file's folder)
    transform: Transform = field(default_factory=Transform)


@dataclass(frozen=True)
class Emitter:
    material: str  # a key of Scene.materials
    shape: Shape
    velocity: Vec3 = (0.0, 0.0, 0.0)
    start_frame: int = 1
    end_frame: int = 1  # == start_frame: one-shot fill; > start_frame: continuous inflow

    @property
    def continuous(self) -> bool:
        return self.end_frame > self.start_frame


@dataclass(frozen=True)
class Keyframe:
    frame: float
    transform: Transform


@dataclass(frozen=True)
class Collider:
    shape: Shape
    friction: float = 0.3  # mu of Eq. 22 on this collider
    keyframes: tuple[Keyframe, ...] = ()  # sorted by frame; empty: static at shape.transform

    @property
    def animated(self) -> bool:
        return len(self.keyframes) > 1


@dataclass(frozen=True)
class Scene:
    path: Path  # absolute path of the scene file
    sha256: str  # of the file's bytes
    info: SceneInfo
    domain: Domain
    solver: SolverSettings
    materials: dict[str, Material]
    emitters: tuple[Emitter, ...]
    colliders: tuple[Collider, ...] = ()


def load_scene(path: str | Path) -> Scene:
    """Read, validate and return the scene at ``path``; raise :class:`SceneError` on bad input."""
    raise NotImplementedError
