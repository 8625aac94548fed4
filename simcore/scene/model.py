"""The model of a scene: the frozen dataclasses a scene file becomes (docs/scene-format.md).

Their defaults are the declared ones of :mod:`simcore.scene.schema`; :func:`simcore.scene.reader.load_scene`
makes them from a file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from simcore.geometry.transform import Keyframe, Transform
from simcore.scene.schema import (
    COLLIDER,
    DOMAIN,
    DUST,
    EMITTER,
    FORCES,
    MATERIAL,
    MOISTURE,
    SCENE,
    SOLVER,
    SURFACE,
    TRANSITIONS,
)

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SceneInfo:
    name: str
    fps: float = SCENE.default("fps")
    frames: int = SCENE.default("frames")
    gravity: Vec3 = SCENE.default("gravity")
    seed: int = SCENE.default("seed")


@dataclass(frozen=True)
class Domain:
    min: Vec3
    max: Vec3
    resolution: int = DOMAIN.default("resolution")
    wall_friction: float = DOMAIN.default("wall_friction")

    @property
    def dx(self) -> float:
        """Cell size: the longest extent divided by ``resolution``."""
        return max(b - a for a, b in zip(self.min, self.max)) / self.resolution

    @property
    def shape(self) -> tuple[int, int, int]:
        """Cells per axis; the domain's max corner is snapped up to whole cells."""
        dx = self.dx
        return tuple(max(1, math.ceil((b - a) / dx - 1e-6)) for a, b in zip(self.min, self.max))


@dataclass(frozen=True)
class SolverSettings:
    transfer: str = SOLVER.default("transfer")
    flip_blend: float = SOLVER.default("flip_blend")
    cfl: float = SOLVER.default("cfl")
    max_substeps: int = SOLVER.default("max_substeps")
    pressure_tolerance: float = SOLVER.default("pressure_tolerance")
    density_correction: float = SOLVER.default("density_correction")
    granular_density_correction: float = SOLVER.default("granular_density_correction")
    deterministic: bool = SOLVER.default("deterministic")
    arch: str = SOLVER.default("arch")


@dataclass(frozen=True)
class Material:
    name: str
    kind: str  # one of MATERIAL_KINDS
    density: float = MATERIAL.default("density")
    particles_per_cell: int = MATERIAL.default("particles_per_cell")
    # Granular materials only (kind == "granular"): friction_angle, cohesion, grain_radius
    friction_angle: float = MATERIAL.default("friction_angle")
    cohesion: float = MATERIAL.default("cohesion")
    grain_radius: float | None = MATERIAL.default("grain_radius")
    preset: str | None = MATERIAL.default("preset")
    # Moisture (paper §5.4) and the liquid phase's yield condition (§4.3), either kind:
    moisture: float = MATERIAL.default("moisture")
    liquid_friction_angle: float = MATERIAL.default("liquid_friction_angle")
    liquid_cohesion: float = MATERIAL.default("liquid_cohesion")
    liquid_viscosity: float = MATERIAL.default("liquid_viscosity")

    @property
    def viscous_liquid(self) -> bool:
        """Does its liquid phase have a yield condition (else it is a plain APIC liquid)?"""
        return self.liquid_friction_angle > 0.0 or self.liquid_cohesion > 0.0 or self.liquid_viscosity > 0.0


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
    velocity: Vec3 = EMITTER.default("velocity")
    start_frame: int = EMITTER.default("start_frame")
    end_frame: int = EMITTER.default("end_frame")
    moisture: float | None = EMITTER.default("moisture")
    keyframes: tuple[Keyframe, ...] = ()  # as a collider's: a moving emitter

    @property
    def continuous(self) -> bool:
        return self.end_frame > self.start_frame

    @property
    def animated(self) -> bool:
        return len(self.keyframes) > 1


@dataclass(frozen=True)
class Collider:
    shape: Shape
    friction: float = COLLIDER.default("friction")
    keyframes: tuple[Keyframe, ...] = ()  # sorted by frame; empty: static at shape.transform

    @property
    def animated(self) -> bool:
        return len(self.keyframes) > 1


@dataclass(frozen=True)
class DustSettings:
    """``[dust]``: the Eulerian dust cloud (paper §4.2, Eq. 13-14)."""

    enabled: bool = DUST.default("enabled")
    diffusion: float = DUST.default("diffusion")
    dissipation: float = DUST.default("dissipation")
    air_drag: float = DUST.default("air_drag")
    settling_speed: float = DUST.default("settling_speed")


@dataclass(frozen=True)
class TransitionSettings:
    """``[transitions]``: grains to cloud and dust particles and back (paper §5.1-5.3).
    A threshold of None switches its test off (Table 2 writes it as "-")."""

    enabled: bool = TRANSITIONS.default("enabled")
    u_max: float | None = TRANSITIONS.default("u_max")
    u_rel: float | None = TRANSITIONS.default("u_rel")
    rho_th: float | None = TRANSITIONS.default("rho_th")
    u_min: float = TRANSITIONS.default("u_min")
    beta: float = TRANSITIONS.default("beta")
    neighbourhood: int = TRANSITIONS.default("neighbourhood")
    alpha_min: float = TRANSITIONS.default("alpha_min")
    alpha_max: float = TRANSITIONS.default("alpha_max")


@dataclass(frozen=True)
class Wind:
    """A uniform air velocity from the time of frame ``start_frame`` to that of ``end_frame``
    (fractional frames allowed)."""

    velocity: Vec3 = FORCES["wind"].default("velocity")
    start_frame: float = FORCES["wind"].default("start_frame")
    end_frame: float = math.inf
    particle_drag: float = FORCES["wind"].default("particle_drag")


@dataclass(frozen=True)
class Vortex:
    """The spiral tornado wind of Fig. 8: a Rankine vortex about ``axis`` through ``center``
    (tangential ``speed`` at ``radius``), an ``updraft`` along the axis in its core and an
    ``inflow`` toward the axis."""

    center: Vec3 = (0.0, 0.0, 0.0)
    axis: Vec3 = FORCES["vortex"].default("axis")
    speed: float = FORCES["vortex"].default("speed")
    radius: float = 0.25
    updraft: float = FORCES["vortex"].default("updraft")
    inflow: float = FORCES["vortex"].default("inflow")
    start_frame: float = FORCES["vortex"].default("start_frame")
    end_frame: float = math.inf
    particle_drag: float = FORCES["vortex"].default("particle_drag")


@dataclass(frozen=True)
class Explosion:
    """A radial velocity impulse on particles and air at the start of ``frame`` (Fig. 7):
    ``strength`` m/s at the centre, falling linearly to zero at ``radius``."""

    center: Vec3 = (0.0, 0.0, 0.0)
    frame: int = FORCES["explosion"].default("frame")
    strength: float = FORCES["explosion"].default("strength")
    radius: float = 0.25


@dataclass(frozen=True)
class MoistureSettings:
    """``[moisture]``: moisture diffusion between particles and the granular-liquid
    transition (paper §5.4, Eq. 19-21)."""

    enabled: bool = MOISTURE.default("enabled")
    gamma: float = MOISTURE.default("gamma")
    threshold: float = MOISTURE.default("threshold")
    hysteresis: float = MOISTURE.default("hysteresis")
    evaporation: float = MOISTURE.default("evaporation")


@dataclass(frozen=True)
class SurfaceSettings:
    """``[surface]``: the liquid's surface mesh (paper §4.3), one file per frame."""

    enabled: bool = SURFACE.default("enabled")
    refinement: int = SURFACE.default("refinement")
    adaptivity: float = SURFACE.default("adaptivity")
    velocity: bool = SURFACE.default("velocity")


Force = Wind | Vortex | Explosion
FORCE_KINDS = {"wind": Wind, "vortex": Vortex, "explosion": Explosion}  # the kinds of [[forces]]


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
    dust: DustSettings = DustSettings()
    transitions: TransitionSettings = TransitionSettings()
    forces: tuple[Force, ...] = ()
    moisture: MoistureSettings = MoistureSettings()
    surface: SurfaceSettings = SurfaceSettings()
    scale: float = 1.0  # the --scale it was loaded at: domain.resolution is the file's times this

    @property
    def can_be_liquid(self) -> bool:
        """Is some material liquid, or can it turn liquid (moisture, a viscous liquid phase)?"""
        return self.moisture.enabled or any(m.kind != "granular" or m.viscous_liquid
                                            for m in self.materials.values())

    @property
    def corrects_density(self) -> bool:
        """Does the density correction (solver/density.py) act on anything: grains with their
        own strength on, or material that is or can turn liquid with the liquids' on?"""
        grains = any(m.kind == "granular" for m in self.materials.values())
        return ((self.solver.granular_density_correction > 0 and grains)
                or (self.solver.density_correction > 0 and self.can_be_liquid))
