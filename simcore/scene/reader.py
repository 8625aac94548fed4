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
file, the key, the allowed values and what was given) for any bad input, never another
exception (tests/scene/test_scene_fuzz.py). A scene file is data: it is parsed as TOML, never
executed, and the paths in it stay inside its folder unless the caller allows otherwise.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from simcore.geometry.transform import Keyframe, Transform, box_corners, transformed_bounds
from simcore.io.meshfile import MeshFileError, read_triangle_mesh, require_closed
from simcore.scene.presets import PRESETS

Vec3 = tuple[float, float, float]

TRANSFERS = ("apic", "flip", "pic")
ARCHES = ("auto", "cpu", "cuda", "vulkan", "metal")
MATERIAL_KINDS = ("liquid", "granular")
SHAPE_KINDS = ("box", "sphere", "mesh")
MESH_SUFFIXES = (".obj", ".ply", ".stl")
MIN_CELLS_PER_AXIS = 3  # the solver's stencils need a cell between the two walls
FLOAT32_MAX = 3.4e38  # the solver computes in 32-bit floats: no number of a scene may be larger
DX_RANGE = (1e-4, 1e6)  # m: the cell sizes the solver handles (OpenVDB's smallest voxels; 32-bit masses)
COORDINATE_MAX = 1e9  # m: the domain's corners lie within this of the origin
SCALE_RANGE = (0.05, 4.0)  # --scale: the factor on [domain] resolution (cells per axis)
RESOLUTION_RANGE = (4, 1024)  # [domain] resolution, as written and once scaled


class SceneError(ValueError):
    """Bad scene input. ``str(err)`` is one line: ``FILE: KEY: problem; allowed: ...; got: ...``."""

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
    # Granular materials only (kind == "granular"):
    friction_angle: float = 30.0  # degrees: Phi of Eq. 8
    cohesion: float = 0.0  # Pa: c of Eq. 10
    grain_radius: float | None = None  # m, the rendered radius; None: the particle's share of a cell
    preset: str | None = None  # the key of simcore.scene.presets.PRESETS it started from
    # Moisture (paper §5.4) and the liquid phase's yield condition (§4.3), either kind:
    moisture: float = 0.0  # initial moisture of its particles, 0..1
    liquid_friction_angle: float = 0.0  # degrees: Phi of Eq. 8 for its particles in the liquid phase
    liquid_cohesion: float = 0.0  # Pa: c of Eq. 10 in the liquid phase (a yield stress)
    liquid_viscosity: float = 0.0  # m^2/s: a kinematic viscosity added to Eq. 12's in the liquid phase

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
    velocity: Vec3 = (0.0, 0.0, 0.0)
    start_frame: int = 1
    end_frame: int = 1  # == start_frame: one-shot fill; > start_frame: continuous inflow
    moisture: float | None = None  # initial moisture of its particles; None: the material's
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
    friction: float = 0.3  # mu of Eq. 22 on this collider
    keyframes: tuple[Keyframe, ...] = ()  # sorted by frame; empty: static at shape.transform

    @property
    def animated(self) -> bool:
        return len(self.keyframes) > 1


@dataclass(frozen=True)
class DustSettings:
    """``[dust]``: the Eulerian dust cloud (paper §4.2, Eq. 13-14)."""

    enabled: bool = False  # True when the table is written, unless it says otherwise
    diffusion: float = 1e-3  # lambda of Eq. 14, m^2/s
    dissipation: float = 0.0  # d of Eq. 14, 1/s (0 in all of the paper's scenes)
    air_drag: float = 2.0  # 1/s: the rate at which the cloud's velocity relaxes to the wind
    settling_speed: float = 0.05  # m/s along gravity: the net of gravity and buoyancy on fine dust


@dataclass(frozen=True)
class TransitionSettings:
    """``[transitions]``: grains to cloud and dust particles and back (paper §5.1-5.3).
    A threshold of None switches its test off (Table 2 writes it as "-")."""

    enabled: bool = False  # True when the table is written, unless it says otherwise
    u_max: float | None = None  # u_th^max, m/s: any grain or dust particle this fast becomes cloud
    u_rel: float | None = None  # u_th^rel, m/s: the relative speed of Eq. 16 that breaks a grain
    rho_th: float | None = None  # rho_th, kg/m^3: the gathered density (Eq. 17) that condenses
    u_min: float = 0.05  # u_th^min, m/s: condensation needs a cloud slower than this
    beta: float = 1.0  # beta of Eq. 17-18, in (1/N, 1]
    neighbourhood: int = 27  # N of Eq. 17: 8 or 27 cells
    alpha_min: float = 0.25  # the range of alpha (Eq. 15): a grain breaks into 1/alpha dust particles
    alpha_max: float = 0.5


@dataclass(frozen=True)
class Wind:
    """A uniform air velocity from the time of frame ``start_frame`` to that of ``end_frame``
    (fractional frames allowed)."""

    velocity: Vec3 = (2.0, 0.0, 0.0)
    start_frame: float = 1.0
    end_frame: float = math.inf
    particle_drag: float = 1.0  # 1/s: drag rate on a grain of the material's radius at the surface


@dataclass(frozen=True)
class Vortex:
    """The spiral tornado wind of Fig. 8: a Rankine vortex about ``axis`` through ``center``
    (tangential ``speed`` at ``radius``), an ``updraft`` along the axis in its core and an
    ``inflow`` toward the axis."""

    center: Vec3 = (0.0, 0.0, 0.0)
    axis: Vec3 = (0.0, 0.0, 1.0)  # unit length after reading
    speed: float = 3.0
    radius: float = 0.25
    updraft: float = 1.0
    inflow: float = 0.5
    start_frame: float = 1.0
    end_frame: float = math.inf
    particle_drag: float = 1.0


@dataclass(frozen=True)
class Explosion:
    """A radial velocity impulse on particles and air at the start of ``frame`` (Fig. 7):
    ``strength`` m/s at the centre, falling linearly to zero at ``radius``."""

    center: Vec3 = (0.0, 0.0, 0.0)
    frame: int = 1
    strength: float = 5.0
    radius: float = 0.25


@dataclass(frozen=True)
class MoistureSettings:
    """``[moisture]``: moisture diffusion between particles and the granular-liquid
    transition (paper §5.4, Eq. 19-21)."""

    enabled: bool = False  # True when the table is written, unless it says otherwise
    gamma: float = 0.01  # gamma of Eq. 20: the moisture's diffusivity, m^2/s
    threshold: float = 0.4  # M_th of Eq. 21
    hysteresis: float = 0.0  # liquid turns back to granular below threshold - hysteresis
    evaporation: float = 0.0  # 1/s: moisture lost by particles next to air


@dataclass(frozen=True)
class SurfaceSettings:
    """``[surface]``: the liquid's surface mesh (paper §4.3), one file per frame."""

    enabled: bool = False  # default: True when some material can be liquid
    refinement: int = 2  # fine SDF cells per simulation cell
    adaptivity: float = 0.0  # OpenVDB's mesh adaptivity, 0..1
    velocity: bool = True  # write per-vertex velocities


Force = Wind | Vortex | Explosion
FORCE_KINDS = {"wind": Wind, "vortex": Vortex, "explosion": Explosion}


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


def load_scene(path: str | Path, allow_outside_paths: bool = False, scale: float = 1.0) -> Scene:
    """Read, validate and return the scene at ``path``; raise :class:`SceneError` on bad input.

    The paths in the scene (a mesh shape's ``path``) resolve against the scene file's folder
    and, unless ``allow_outside_paths`` (the command line's ``--allow-outside-paths``), must
    stay inside it once ``..`` and symbolic links are resolved.

    ``scale`` (the command line's ``--scale``, within SCALE_RANGE) multiplies ``[domain]
    resolution``: the cells per axis follow it and, since every emitter seeds
    ``particles_per_cell`` per cell, the particles follow its cube, while everything given in
    meters, seconds or kilograms stays (docs/scene-format.md, "Scaling a scene")."""
    shown = str(path)
    check_scale(shown, scale)
    try:
        abs_path = Path(path).absolute()
        raw = abs_path.read_bytes()
        folder = abs_path.parent.resolve()
    except FileNotFoundError:
        raise SceneError(shown, "(file)", "not found") from None
    except OSError as exc:
        raise SceneError(shown, "(file)", _one_line(f"cannot read ({exc.strerror or exc})")) from None
    except (ValueError, RuntimeError) as exc:  # a NUL byte in the path, a symlink loop
        raise SceneError(shown, "(file)", _one_line(f"cannot read ({exc})")) from None
    data = _parse_toml(shown, raw)

    top = _Table(shown, folder, "", data, allow_outside_paths)
    top.check_keys(_TOP_KEYS, problem="unknown top-level table")
    info = _read_info(top.table("scene"), default_name=abs_path.stem)
    domain = _read_domain(top.table("domain", required=True), scale)
    solver = _read_solver(top.table("solver"))
    materials = _read_materials(top)
    emitters = tuple(_read_emitter(t, info, domain, materials) for t in top.tables("emitters", required=True))
    colliders = tuple(_read_collider(t) for t in top.tables("colliders"))
    dust = _read_dust(top.table("dust"), written="dust" in top.data)
    transitions = _read_transitions(top.table("transitions"), "transitions" in top.data, materials)
    forces = tuple(_read_force(t, info, domain) for t in top.tables("forces"))
    moisture = _read_moisture(top.table("moisture"), "moisture" in top.data, materials)
    can_be_liquid = moisture.enabled or any(m.kind == "liquid" for m in materials.values())
    surface = _read_surface(top.table("surface"), can_be_liquid)
    return Scene(
        path=abs_path,
        sha256=hashlib.sha256(raw).hexdigest(),
        info=info,
        domain=domain,
        solver=solver,
        materials=materials,
        emitters=emitters,
        colliders=colliders,
        dust=dust,
        transitions=transitions,
        forces=forces,
        moisture=moisture,
        surface=surface,
        scale=float(scale),
    )


def check_scale(shown: str, scale: Any) -> None:
    """A SceneError naming ``--scale`` unless ``scale`` is a number within SCALE_RANGE."""
    lo, hi = SCALE_RANGE
    number = isinstance(scale, (int, float)) and not isinstance(scale, bool)
    if not (number and lo <= scale <= hi):  # nan fails the comparison
        raise SceneError(shown, "--scale", f"out of range; allowed: {lo:g} <= scale <= {hi:g} "
                         f"(the factor on [domain] resolution); got: {_show(scale)}")


def scaled_resolution(lo: Vec3, hi: Vec3, resolution: int, scale: float) -> int:
    """``resolution`` times ``scale``, rounded, and at least what gives every axis
    MIN_CELLS_PER_AXIS cells (and RESOLUTION_RANGE's minimum)."""
    extents = [b - a for a, b in zip(lo, hi)]
    thinnest = min(extents) / max(extents)
    needed = math.floor((MIN_CELLS_PER_AXIS - 1) / thinnest + 1e-9) + 1  # ceil(r * thinnest) >= 3
    return max(round(resolution * scale), needed, RESOLUTION_RANGE[0])


def _parse_toml(shown: str, raw: bytes) -> dict:
    """The TOML document in ``raw``; a ``(syntax)`` SceneError with the line for anything else."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SceneError(shown, "(syntax)", f"not UTF-8 text: invalid byte 0x{raw[exc.start]:02x} "
                         f"({_position(raw, exc.start)}); a scene file is UTF-8 encoded TOML") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = _one_line(str(exc))
        lines = text.count("\n") + 1
        message = message.replace("(at end of document)", f"(at the end of the document, line {lines})")
        raise SceneError(shown, "(syntax)", message) from None
    except RecursionError:
        deep = _too_deep(text)
        where = f" (at {_position(text, deep)})" if deep is not None else ""
        raise SceneError(shown, "(syntax)", f"arrays or inline tables nested too deeply{where}") from None
    except ValueError as exc:  # the parser's own int(): more digits than Python converts
        digits = re.search(r"[0-9][0-9_]{4000,}", text)
        where = f" (at {_position(text, digits.start())})" if digits else ""
        raise SceneError(shown, "(syntax)", _one_line(f"invalid value{where}: {exc}")) from None


def _position(text: str | bytes, index: int) -> str:
    """``line L, column C`` (1-based) of ``index`` in ``text``."""
    newline = "\n" if isinstance(text, str) else b"\n"
    line = text.count(newline, 0, index) + 1
    return f"line {line}, column {index - (text.rfind(newline, 0, index) + 1) + 1}"


def _too_deep(text: str, limit: int = 64) -> int | None:
    """Where brackets first nest deeper than ``limit`` (strings and comments not told apart)."""
    depth = 0
    for i, ch in enumerate(text):
        if ch in "[{":
            depth += 1
            if depth > limit:
                return i
        elif ch in "]}":
            depth = max(0, depth - 1)
    return None


# --- sections -------------------------------------------------------------------------------

_TOP_KEYS = ("scene", "domain", "solver", "materials", "emitters", "colliders", "dust", "transitions",
             "forces", "moisture", "surface")
_TRANSFORM_KEYS = ("location", "rotation_euler", "scale")
_SHAPE_KEYS = {"box": ("min", "max"), "sphere": ("center", "radius"), "mesh": ("path",)}
_NAME_RE = re.compile(r"[A-Za-z0-9_-]+")
_BOUNDS_TOL = 1e-6  # an emitter (or a force's centre) may touch the domain's walls up to this much (meters)
_MOISTURE_KEYS = ("enabled", "gamma", "threshold", "hysteresis", "evaporation")
_SURFACE_KEYS = ("enabled", "refinement", "adaptivity", "velocity")
_DUST_KEYS = ("enabled", "diffusion", "dissipation", "air_drag", "settling_speed")
_TRANSITION_KEYS = ("enabled", "u_max", "u_rel", "rho_th", "u_min", "beta", "neighbourhood", "alpha_min",
                    "alpha_max")
_FORCE_KEYS = {
    "wind": ("velocity", "start_frame", "end_frame", "particle_drag"),
    "vortex": ("center", "axis", "speed", "radius", "updraft", "inflow", "start_frame", "end_frame",
               "particle_drag"),
    "explosion": ("center", "frame", "strength", "radius"),
}


def _read_info(t: _Table, default_name: str) -> SceneInfo:
    t.check_keys(("name", "fps", "frames", "gravity"))
    return SceneInfo(
        name=t.string("name", default_name),
        fps=t.number("fps", 24.0, _Range(0, 1000, lo_open=True)),
        frames=t.integer("frames", 48, _Range(1, 100000)),
        gravity=t.vec3("gravity", (0.0, 0.0, -9.81)),
    )


def _read_domain(t: _Table, scale: float = 1.0) -> Domain:
    """``[domain]``, its resolution multiplied by ``scale`` (load_scene's)."""
    t.check_keys(("min", "max", "resolution", "wall_friction"))
    lo = t.vec3("min")
    hi = t.vec3("max")
    if any(b <= a for a, b in zip(lo, hi)):
        raise t.error("max", "must be greater than domain.min on every axis", f"> {_vec(lo)} per axis", _vec(hi))
    for name, corner in (("min", lo), ("max", hi)):
        if max(map(abs, corner)) > COORDINATE_MAX:
            raise t.error(name, "out of range", f"coordinates in [{-COORDINATE_MAX:g}, {COORDINATE_MAX:g}] m",
                          _vec(corner))
    resolution = t.integer("resolution", 64, _Range(*RESOLUTION_RANGE))
    if scale != 1.0:
        resolution = scaled_resolution(lo, hi, resolution, scale)
        if resolution > RESOLUTION_RANGE[1]:
            raise SceneError(t.file, "--scale", f"gives [domain] resolution {resolution}; allowed: a scale that "
                             f"keeps it <= {RESOLUTION_RANGE[1]}; got: {_show(scale)}")
    domain = Domain(
        min=lo,
        max=hi,
        resolution=resolution,
        wall_friction=t.number("wall_friction", 0.3, _Range(0, 10)),
    )
    if not DX_RANGE[0] <= domain.dx <= DX_RANGE[1]:
        key = "resolution" if "resolution" in t.data else "max"
        raise t.error(key, f"gives a cell size of {domain.dx:.6g} m (the longest extent / resolution)",
                      f"a cell size in [{DX_RANGE[0]:g}, {DX_RANGE[1]:g}] m",
                      f"{_vec(lo)} .. {_vec(hi)} at resolution {domain.resolution}")
    if min(domain.shape) < MIN_CELLS_PER_AXIS:
        cells = "x".join(map(str, domain.shape))
        raise t.error("resolution", f"gives a grid of {cells} cells; every axis needs at least "
                      f"{MIN_CELLS_PER_AXIS}", "a resolution (or a thicker domain) with "
                      f">= {MIN_CELLS_PER_AXIS} cells on the shortest axis", str(domain.resolution))
    return domain


def _read_solver(t: _Table) -> SolverSettings:
    t.check_keys(("transfer", "flip_blend", "cfl", "max_substeps", "pressure_tolerance", "arch"))
    return SolverSettings(
        transfer=t.choice("transfer", TRANSFERS, "apic"),
        flip_blend=t.number("flip_blend", 0.97, _Range(0, 1)),
        cfl=t.number("cfl", 2.0, _Range(0, 10, lo_open=True)),
        max_substeps=t.integer("max_substeps", 64, _Range(1, 10000)),
        pressure_tolerance=t.number("pressure_tolerance", 1e-6, _Range(0, 0.1, lo_open=True)),
        arch=t.choice("arch", ARCHES, "auto"),
    )


def _read_materials(top: _Table) -> dict[str, Material]:
    mats = top.table("materials", required=True)
    if not mats.data:
        raise top.error("materials", "at least one material required",
                        "one or more [materials.NAME] tables", "none")
    materials = {}
    for name in mats.data:
        if not _NAME_RE.fullmatch(name):
            raise mats.error(name, "invalid material name", "letters, digits, '_' and '-'", _show(name))
        materials[name] = _read_material(name, mats.table(name, required=True))
    return materials


_GRANULAR_KEYS = ("friction_angle", "cohesion", "grain_radius")
_LIQUID_PHASE_KEYS = ("liquid_friction_angle", "liquid_cohesion", "liquid_viscosity")


def _read_material(name: str, t: _Table) -> Material:
    t.check_keys(("kind", "preset", "density", "particles_per_cell", "moisture", *_GRANULAR_KEYS,
                  *_LIQUID_PHASE_KEYS))
    preset = None
    if "preset" in t.data:
        preset = PRESETS[t.choice("preset", tuple(PRESETS))]
    kind = t.choice("kind", MATERIAL_KINDS, "granular" if preset else _REQUIRED)
    if preset and kind != "granular":
        raise t.error("kind", "a preset is a granular material", '"granular" (or leave kind out)', _show(kind))
    if kind != "granular":
        for key in _GRANULAR_KEYS:
            if key in t.data:
                raise t.error(key, f"only granular materials have it (this one is {kind})",
                              'kind = "granular"', f"{key} = {_show(t.data[key])}")
    return Material(
        name=name,
        kind=kind,
        density=t.number("density", preset.density if preset else 1000.0, _Range(0, 100000, lo_open=True)),
        particles_per_cell=t.integer("particles_per_cell", 8, _Range(1, 64)),
        friction_angle=t.number("friction_angle", preset.friction_angle if preset else 30.0, _Range(0, 89)),
        cohesion=t.number("cohesion", preset.cohesion if preset else 0.0, _Range(0, 1_000_000)),
        grain_radius=t.number("grain_radius", None, _Range(0, 1, lo_open=True)) if "grain_radius" in t.data
        else None,
        preset=t.data.get("preset"),
        moisture=t.number("moisture", preset.moisture if preset else 0.0, _Range(0, 1)),
        liquid_friction_angle=t.number("liquid_friction_angle", preset.liquid_friction_angle if preset else 0.0,
                                       _Range(0, 89)),
        liquid_cohesion=t.number("liquid_cohesion", preset.liquid_cohesion if preset else 0.0,
                                 _Range(0, 1_000_000)),
        liquid_viscosity=t.number("liquid_viscosity", preset.liquid_viscosity if preset else 0.0, _Range(0, 10)),
    )


def _read_emitter(t: _Table, info: SceneInfo, domain: Domain, materials: dict[str, Material]) -> Emitter:
    shape, mesh_points = _read_shape(t, extra_keys=("material", "velocity", "start_frame", "end_frame",
                                                    "moisture", "keyframes"), closed=True)
    material = t.string("material")
    if material not in materials:
        raise t.error("material", "undefined material", ", ".join(map(_show, materials)), _show(material))
    velocity = t.vec3("velocity", (0.0, 0.0, 0.0))
    start = t.integer("start_frame", 1, _Range(1, info.frames))
    end = t.integer("end_frame", start, _Range(start, None))
    moisture = t.number("moisture", None, _Range(0, 1)) if "moisture" in t.data else None
    keyframes = _read_keyframes(t, shape)
    for key in keyframes or (Keyframe(1, shape.transform),):
        lo, hi = _finite_bounds(t, shape, key, keyframes, mesh_points)
        if np.any(lo < np.subtract(domain.min, _BOUNDS_TOL)) or np.any(hi > np.add(domain.max, _BOUNDS_TOL)):
            where = f" at keyframe {_show(key.frame)}" if keyframes else ""
            raise t.error(
                None,
                f"lies outside the domain{where}",
                f"within the domain {_vec(domain.min)} .. {_vec(domain.max)}",
                f"bounds {_vec(lo)} .. {_vec(hi)}",
            )
    return Emitter(material=material, shape=shape, velocity=velocity, start_frame=start, end_frame=end,
                   moisture=moisture, keyframes=keyframes)


def _read_collider(t: _Table) -> Collider:
    shape, mesh_points = _read_shape(t, extra_keys=("friction", "keyframes"), closed=False)
    friction = t.number("friction", 0.3, _Range(0, 10))
    keyframes = _read_keyframes(t, shape)
    for key in keyframes or (Keyframe(1, shape.transform),):
        _finite_bounds(t, shape, key, keyframes, mesh_points)
    return Collider(shape=shape, friction=friction, keyframes=keyframes)


def _finite_bounds(t: _Table, shape: Shape, key: Keyframe, keyframes: tuple[Keyframe, ...],
                   mesh_points: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The world bounds of ``shape`` at ``key``; an error when the transform overflows them."""
    lo, hi = _world_bounds(replace(shape, transform=key.transform), mesh_points)
    if not (np.all(np.abs(lo) <= FLOAT32_MAX) and np.all(np.abs(hi) <= FLOAT32_MAX)):  # also false for nan
        where = f" at keyframe {_show(key.frame)}" if keyframes else ""
        raise t.error(None, f"its world-space bounds overflow the solver's 32-bit floats{where}",
                      f"a shape and transform with world coordinates within +-{FLOAT32_MAX:g}",
                      f"bounds {_vec(lo)} .. {_vec(hi)}")
    return lo, hi


def _read_keyframes(t: _Table, shape: Shape) -> tuple[Keyframe, ...]:
    """A moving shape's ``[[...keyframes]]``: strictly increasing frames, each key's transform
    defaulting to the shape's own."""
    keyframes: list[Keyframe] = []
    written = None  # the previous key's frame as written, for the message
    for k in t.tables("keyframes"):
        k.check_keys(("frame", *_TRANSFORM_KEYS))
        frame = k.number("frame")
        if keyframes and frame <= keyframes[-1].frame:
            raise k.error("frame", "keyframes must have strictly increasing frames",
                          str(_Range(written, None, lo_open=True)), _show(k.data["frame"]))
        written = k.data["frame"]
        keyframes.append(Keyframe(frame, _read_transform(k, default=shape.transform)))
    return tuple(keyframes)


def _read_moisture(t: _Table, written: bool, materials: dict[str, Material]) -> MoistureSettings:
    """``[moisture]``; ``written`` as for :func:`_read_dust`."""
    t.check_keys(_MOISTURE_KEYS)
    d = MoistureSettings()
    threshold = t.number("threshold", d.threshold, _Range(0, 1, lo_open=True))
    settings = MoistureSettings(
        enabled=t.boolean("enabled", written),
        gamma=t.number("gamma", d.gamma, _Range(0, 10)),
        threshold=threshold,
        hysteresis=t.number("hysteresis", d.hysteresis,
                            _Range(0, threshold, hi_open=True, label=f"[0, threshold = {_show(threshold)})")),
        evaporation=t.number("evaporation", d.evaporation, _Range(0, 1000)),
    )
    if settings.enabled and not any(m.kind == "granular" for m in materials.values()):
        liquids = ", ".join(f"{name} ({m.kind})" for name, m in materials.items())
        raise t.error("enabled" if "enabled" in t.data else None,
                      "enabled, but no material is granular (only grains turn liquid)",
                      'a [materials.NAME] with kind = "granular", or enabled = false', _one_line(liquids))
    return settings


def _read_surface(t: _Table, can_be_liquid: bool) -> SurfaceSettings:
    """``[surface]``: on by default whenever some particle can be liquid."""
    t.check_keys(_SURFACE_KEYS)
    d = SurfaceSettings()
    return SurfaceSettings(
        enabled=t.boolean("enabled", can_be_liquid),
        refinement=t.integer("refinement", d.refinement, _Range(1, 4)),
        adaptivity=t.number("adaptivity", d.adaptivity, _Range(0, 1)),
        velocity=t.boolean("velocity", d.velocity),
    )


def _read_dust(t: _Table, written: bool) -> DustSettings:
    """``[dust]``; ``written``: the file has the table (then it is enabled unless it says otherwise)."""
    t.check_keys(_DUST_KEYS)
    d = DustSettings()
    return DustSettings(
        enabled=t.boolean("enabled", written),
        diffusion=t.number("diffusion", d.diffusion, _Range(0, 10)),
        dissipation=t.number("dissipation", d.dissipation, _Range(0, 1000)),
        air_drag=t.number("air_drag", d.air_drag, _Range(0, 1000)),
        settling_speed=t.number("settling_speed", d.settling_speed, _Range(0, 100)),
    )


def _read_transitions(t: _Table, written: bool, materials: dict[str, Material]) -> TransitionSettings:
    """``[transitions]``; ``written`` as for :func:`_read_dust`. The ranges are checked whether
    or not it is enabled, so that switching it on never reveals a bad value."""
    t.check_keys(_TRANSITION_KEYS)
    d = TransitionSettings()
    speed = _Range(0, 10000, lo_open=True)  # m/s

    def threshold(name: str, within: _Range) -> float | None:
        if name not in t.data:
            return None  # Table 2's "-": the test is off
        return t.number(name, within=within, allowed=f"a number {within}, or no {name} key (that test off)")

    neighbourhood = t.integer("neighbourhood", d.neighbourhood, _Range(label="8 or 27"))
    if neighbourhood not in (8, 27):
        raise t.error("neighbourhood", "must be 8 or 27 cells (N of Eq. 17: the 2x2x2 or 3x3x3 block)",
                      "8, 27", _show(neighbourhood))
    beta = t.number("beta", d.beta, _Range(1.0 / neighbourhood, 1, lo_open=True,
                                           label=f"(1/{neighbourhood}, 1] (beta > 1/N, N = neighbourhood)"))
    alpha_min = t.number("alpha_min", d.alpha_min, _Range(0, 0.5, lo_open=True))
    alpha_max = t.number("alpha_max", d.alpha_max, _Range(0, 0.5, lo_open=True))
    if alpha_max < alpha_min:
        raise t.error("alpha_max", "must not be less than alpha_min", f"a number [{_show(alpha_min)}, 0.5]",
                      _show(t.data["alpha_max"]))
    u_max = threshold("u_max", speed)
    rho_th = threshold("rho_th", _Range(0, 100000, lo_open=True))
    u_min = t.number("u_min", d.u_min, speed)
    if u_max is not None and rho_th is not None and u_min >= u_max:
        shown = _show(t.data["u_min"]) if "u_min" in t.data else f"{_show(u_min)} (the default)"
        raise t.error("u_min", "must be below u_max (dust condensed from a cloud faster than u_max would "
                      "turn straight back into cloud)", f"a number (0, {_show(t.data['u_max'])})", shown)
    settings = TransitionSettings(
        enabled=t.boolean("enabled", written),
        u_max=u_max,
        u_rel=threshold("u_rel", speed),
        rho_th=rho_th,
        u_min=u_min,
        beta=beta,
        neighbourhood=neighbourhood,
        alpha_min=alpha_min,
        alpha_max=alpha_max,
    )
    if not settings.enabled:
        return settings
    if settings.u_max is None and settings.u_rel is None and settings.rho_th is None:
        raise t.error(None, "enabled, but u_max, u_rel and rho_th are all absent, so no transition can happen",
                      "at least one of u_max, u_rel, rho_th, or enabled = false", "none of them")
    if not any(m.kind == "granular" for m in materials.values()):
        liquids = ", ".join(f"{name} ({m.kind})" for name, m in materials.items())
        raise t.error("enabled" if "enabled" in t.data else None, "enabled, but no material is granular",
                      'a [materials.NAME] with kind = "granular", or enabled = false', _one_line(liquids))
    return settings


def _read_force(t: _Table, info: SceneInfo, domain: Domain) -> Force:
    kind = t.choice("kind", tuple(FORCE_KINDS))
    article = "an" if kind[0] in "aeiou" else "a"
    foreign = {key: f"not a key of {article} {kind} force" for keys in _FORCE_KEYS.values() for key in keys}
    t.check_keys(("kind", *_FORCE_KEYS[kind]), hints=foreign)
    lo, hi = np.array(domain.min), np.array(domain.max)
    middle = 0.5 * (lo + hi)
    radius = _Range(0, None, lo_open=True)
    quarter = 0.25 * float(min(hi - lo))  # the default radius: a quarter of the shortest extent
    if kind == "explosion":
        return Explosion(
            center=_read_centre(t, domain, tuple(float(v) for v in middle)),
            frame=t.integer("frame", 1, _Range(1, info.frames)),
            strength=t.number("strength", Explosion.strength, _Range(0, 10000)),
            radius=t.number("radius", quarter, radius),
        )
    start = t.number("start_frame", 1.0, _Range(1, info.frames))
    end = t.number("end_frame", float(info.frames),
                   _Range(start, None, label=f">= start_frame ({_show(t.data.get('start_frame', 1))})"))
    timing = dict(start_frame=start, end_frame=end,
                  particle_drag=t.number("particle_drag", Wind.particle_drag, _Range(0, 1000)))
    if kind == "wind":
        return Wind(velocity=t.vec3("velocity", Wind.velocity), **timing)
    axis = t.vec3("axis", Vortex.axis, direction=True)
    largest = max(map(abs, axis))
    if largest == 0.0:
        raise t.error("axis", "must have a non-zero length", "an array of 3 numbers, not all 0",
                      _show(t.data["axis"]))
    axis = tuple(a / largest for a in axis)  # no overflow or underflow in the length
    length = math.hypot(*axis)
    return Vortex(
        center=_read_centre(t, domain, (float(middle[0]), float(middle[1]), domain.min[2])),
        axis=tuple(a / length for a in axis),
        speed=t.number("speed", Vortex.speed, _Range(0, 10000)),
        radius=t.number("radius", quarter, radius),
        updraft=t.number("updraft", Vortex.updraft, _Range(-10000, 10000)),
        inflow=t.number("inflow", Vortex.inflow, _Range(-10000, 10000)),
        **timing,
    )


def _read_centre(t: _Table, domain: Domain, default: Vec3) -> Vec3:
    """A force's ``center``: a point of the domain (its walls included)."""
    centre = t.vec3("center", default)
    if any(c < a - _BOUNDS_TOL or c > b + _BOUNDS_TOL for c, a, b in zip(centre, domain.min, domain.max)):
        raise t.error("center", "must lie within the domain",
                      f"a point within the domain {_vec(domain.min)} .. {_vec(domain.max)}",
                      _show(t.data["center"]))
    return centre


def _read_transform(t: _Table, default: Transform = Transform()) -> Transform:
    return Transform(
        location=t.vec3("location", default.location),
        rotation_euler=t.vec3("rotation_euler", default.rotation_euler),
        scale=t.vec3("scale", default.scale, positive=True),
    )


def _read_shape(t: _Table, extra_keys: Sequence[str], closed: bool) -> tuple[Shape, np.ndarray | None]:
    """The shape keys of an emitter or collider table, and a mesh's local points (else None).
    ``closed``: a mesh must be closed (an emitter fills its inside; a collider may be open,
    docs/meshes.md)."""
    kind = t.choice("shape", SHAPE_KINDS)
    foreign = {key: f"not a key of a {kind} shape" for keys in _SHAPE_KEYS.values() for key in keys}
    t.check_keys(("shape", *_SHAPE_KEYS[kind], *_TRANSFORM_KEYS, *extra_keys), hints=foreign)
    transform = _read_transform(t)
    if kind == "box":
        lo, hi = t.vec3("min"), t.vec3("max")
        if any(b <= a for a, b in zip(lo, hi)):
            raise t.error("max", "must be greater than min on every axis", f"> {_vec(lo)} per axis", _vec(hi))
        return Shape(kind, min=lo, max=hi, transform=transform), None
    if kind == "sphere":
        center = t.vec3("center")
        radius = t.number("radius", within=_Range(0, None, lo_open=True))
        return Shape(kind, center=center, radius=radius, transform=transform), None
    path, points = _read_mesh(t, closed)
    return Shape(kind, path=path, transform=transform), points


def _read_mesh(t: _Table, closed: bool) -> tuple[Path, np.ndarray]:
    """Resolve, check and load the ``path`` of a mesh shape: (absolute path, local points)."""
    given = t.string("path")
    path = _scene_path(t, "path", given)
    allowed = "an existing " + "/".join(MESH_SUFFIXES) + " file"
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise t.error("path", "unsupported mesh file type", ", ".join(MESH_SUFFIXES), _show(given))
    try:
        found = path.is_file()
    except OSError as exc:  # a name too long, a path through a file...
        raise t.error("path", f"cannot read the mesh file ({exc.strerror or exc})", allowed,
                      _show(str(path))) from None
    if not found:
        raise t.error("path", "mesh file not found", allowed, _show(str(path)))
    try:
        mesh = read_triangle_mesh(path)  # checked (finite, valid faces) and repaired
        if closed:
            require_closed(mesh, path)
    except MeshFileError as exc:
        problem = str(exc)
    except Exception as exc:  # the mesh readers raise many types; any of them is a bad mesh file
        problem = f"cannot read mesh {path}: {type(exc).__name__}: {exc}"
    else:
        return path, mesh.points
    raise t.error("path", f"cannot load mesh ({_one_line(problem)})", allowed + (" closed" if closed else "")
                  + " with faces", _show(str(path)))


def _scene_path(t: _Table, name: str, given: str) -> Path:
    """The absolute, resolved path of ``given`` (a path in the scene, relative to its folder);
    it must stay inside the scene's folder unless the caller allows otherwise."""
    try:
        path = (t.folder / given).resolve()
    except (OSError, RuntimeError, ValueError) as exc:  # a symlink loop, a NUL byte
        raise t.error(name, f"cannot resolve the path ({_one_line(str(exc))})", "a path to a file",
                      _show(given)) from None
    if not t.allow_outside_paths and not path.is_relative_to(t.folder):
        resolved = f" (resolves to {_show(str(path))})" if str(path) != given else ""
        raise t.error(name, f"resolves outside the scene's folder ({t.folder})",
                      "a path inside it, or pass --allow-outside-paths", _show(given) + resolved)
    return path


# --- geometry -------------------------------------------------------------------------------


def _world_bounds(shape: Shape, mesh_points: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """World-space axis-aligned bounds (lo, hi) of a transformed shape."""
    with np.errstate(over="ignore", invalid="ignore"):  # overflow gives inf/nan bounds, refused by the callers
        return _transformed_bounds(shape, mesh_points)


def _transformed_bounds(shape: Shape, mesh_points: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    m = shape.transform.matrix()
    if shape.kind == "sphere":
        center = m[:3, :3] @ shape.center + m[:3, 3]
        r = shape.radius * max(shape.transform.scale)
        return center - r, center + r
    return transformed_bounds(box_corners(shape.min, shape.max) if shape.kind == "box" else mesh_points, m)


# --- typed reading of TOML tables -----------------------------------------------------------

_REQUIRED: Any = object()
_NOT_FINITE = f"must be finite (within +-{FLOAT32_MAX:g}, the solver's 32-bit floats)"


@dataclass(frozen=True)
class _Range:
    """A closed, open or half-bounded interval; ``str`` is ``[lo, hi]``, ``(lo, hi]``, ``>= lo``..."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    label: str | None = None  # shown instead of the bounds (``(1/27, 1]`` rather than ``(0.037037..., 1]``)

    def __contains__(self, x: float) -> bool:
        above = self.lo is None or (x > self.lo if self.lo_open else x >= self.lo)
        below = self.hi is None or (x < self.hi if self.hi_open else x <= self.hi)
        return above and below

    def __str__(self) -> str:
        if self.label is not None:
            return self.label
        if self.hi is None:
            return f"{'>' if self.lo_open else '>='} {_show(self.lo)}"
        if self.lo is None:
            return f"{'<' if self.hi_open else '<='} {_show(self.hi)}"
        return f"{'(' if self.lo_open else '['}{_show(self.lo)}, {_show(self.hi)}{')' if self.hi_open else ']'}"


class _Table:
    """A TOML table at a dotted key; its typed readers raise :class:`SceneError` naming the key."""

    def __init__(self, file: str, folder: Path, key: str, data: dict, allow_outside_paths: bool = False):
        self.file = file  # the scene file as given, for error messages
        self.folder = folder  # the scene file's folder (resolved), for relative mesh paths
        self.key = key
        self.data = data
        self.allow_outside_paths = allow_outside_paths  # may a path leave the folder?

    def child(self, key: str, data: Any) -> _Table:
        return _Table(self.file, self.folder, key, data, self.allow_outside_paths)

    def dotted(self, name: str | None) -> str:
        if name is None:
            return self.key
        part = name if _NAME_RE.fullmatch(name) else _quote(name)
        return f"{self.key}.{part}" if self.key else part

    def error(self, name: str | None, problem: str, allowed: str, got: str) -> SceneError:
        """A SceneError for key ``name`` of this table (``None``: the table itself)."""
        return SceneError(self.file, self.dotted(name), _one_line(f"{problem}; allowed: {allowed}; got: {got}"))

    def check_keys(self, allowed: Sequence[str], problem: str = "unknown key", hints: dict | None = None) -> None:
        """Reject keys not in ``allowed``; ``hints`` gives a better problem text for some keys."""
        for name in self.data:
            if name not in allowed:
                raise self.error(name, (hints or {}).get(name, problem), ", ".join(allowed), _show(name))

    def _get(self, name: str, default: Any, allowed: str) -> Any:
        if name in self.data:
            return self.data[name]
        if default is _REQUIRED:
            raise self.error(name, "missing required key", allowed, "nothing")
        return default

    def number(self, name: str, default: Any = _REQUIRED, within: _Range | None = None,
               allowed: str | None = None) -> float:
        """``allowed`` replaces the ``a number RANGE`` text of the messages."""
        allowed = allowed or (f"a number {within}" if within else "a number")
        value = self._get(name, default, allowed)
        if not _is_number(value):
            raise self.error(name, "must be a number", allowed, _typed(value))
        if not _is_finite(value):
            raise self.error(name, _NOT_FINITE, allowed, _show(value))
        if within is not None and value not in within:
            raise self.error(name, "out of range", allowed, _show(value))
        return float(value)

    def integer(self, name: str, default: Any = _REQUIRED, within: _Range | None = None) -> int:
        allowed = f"an integer {within}" if within else "an integer"
        value = self._get(name, default, allowed)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, "must be an integer", allowed, _typed(value))
        if within is not None and value not in within:
            raise self.error(name, "out of range", allowed, _show(value))
        return value

    def boolean(self, name: str, default: Any = _REQUIRED) -> bool:
        value = self._get(name, default, "true, false")
        if not isinstance(value, bool):
            raise self.error(name, "must be true or false", "true, false", _typed(value))
        return value

    def string(self, name: str, default: Any = _REQUIRED) -> str:
        value = self._get(name, default, "a non-empty string")
        if not isinstance(value, str) or not value:
            raise self.error(name, "must be a non-empty string", "a non-empty string", _typed(value))
        return value

    def choice(self, name: str, choices: Sequence[str], default: Any = _REQUIRED) -> str:
        allowed = ", ".join(map(_show, choices))
        value = self._get(name, default, allowed)
        if not isinstance(value, str) or value not in choices:
            raise self.error(name, "unknown value", allowed, _typed(value))
        return value

    def vec3(self, name: str, default: Any = _REQUIRED, positive: bool = False, direction: bool = False) -> Vec3:
        """``direction``: only the direction counts (it is made unit length), so any finite
        64-bit float will do."""
        allowed = "an array of 3 numbers" + (", each > 0" if positive else "")
        value = self._get(name, default, allowed)
        if not isinstance(value, (list, tuple)) or len(value) != 3 or not all(map(_is_number, value)):
            raise self.error(name, "must be an array of 3 numbers", allowed, _typed(value))
        if not all(_is_finite(v, sys.float_info.max if direction else FLOAT32_MAX) for v in value):
            raise self.error(name, "must be finite" if direction else _NOT_FINITE, allowed, _show(value))
        if positive and min(value) <= 0:
            raise self.error(name, "must be > 0 on every axis", allowed, _show(value))
        return tuple(float(x) for x in value)

    def table(self, name: str, required: bool = False) -> _Table:
        """The sub-table ``[name]``; an empty one when it is optional and absent."""
        value = self._get(name, _REQUIRED if required else {}, f"a table [{self.dotted(name)}]")
        if not isinstance(value, dict):
            raise self.error(name, "must be a table", f"a table [{self.dotted(name)}]", _typed(value))
        return self.child(self.dotted(name), value)

    def tables(self, name: str, required: bool = False) -> list[_Table]:
        """The array of tables ``[[name]]``; at least one when ``required``."""
        allowed = f"one or more [[{self.dotted(name)}]] tables" if required else f"[[{self.dotted(name)}]] tables"
        value = self._get(name, _REQUIRED if required else [], allowed)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.error(name, "must be an array of tables", allowed, _typed(value))
        if required and not value:
            raise self.error(name, "at least one table required", allowed, "none")
        return [self.child(f"{self.dotted(name)}[{i}]", v) for i, v in enumerate(value)]


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_finite(value: int | float, bound: float = FLOAT32_MAX) -> bool:
    """A number the solver's 32-bit floats hold: not nan, not inf, no larger than ``bound``."""
    try:
        return abs(float(value)) <= bound  # false for nan
    except OverflowError:  # an integer too large for any float
        return False


def _quote(text: str) -> str:
    """``text`` as a double-quoted string on one line: JSON escapes, and ``\\uXXXX`` for any
    other character that is not printable (line and paragraph separators...)."""
    quoted = json.dumps(text, ensure_ascii=False)
    if quoted.isprintable():
        return quoted
    return "".join(ch if ch.isprintable() else
                   (f"\\u{ord(ch):04x}" if ord(ch) < 0x10000 else f"\\U{ord(ch):08x}") for ch in quoted)


def _show(value: Any, limit: int = 80) -> str:
    """``value`` as one line of TOML-like text, cut to about ``limit`` characters."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = _quote(value[: 2 * limit])
    elif isinstance(value, float) and not math.isfinite(value):
        text = "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    elif isinstance(value, int) and abs(value) >= 10**limit:
        try:
            text = f"{str(value)[:limit]}..."
        except ValueError:  # str() refuses integers of more than 4300 digits
            text = f"an integer of {int(math.log10(abs(value))) + 1} digits"
    elif isinstance(value, (list, tuple, dict)):
        items = value.items() if isinstance(value, dict) else value
        parts, length = [], 0
        for item in items:  # stop once the text is long enough: the array may be huge
            if isinstance(value, dict):
                k, v = item
                part = f"{k if _NAME_RE.fullmatch(k) else _quote(k)} = {_show(v, limit)}"
            else:
                part = _show(item, limit)
            parts.append(part)
            length += len(part) + 2
            if length > limit:
                break
        text = ", ".join(parts)
        text = f"[{text}]" if not isinstance(value, dict) else f"{{{text}}}"
        if len(parts) < len(value):
            text = text[:-1] + ", ...]" if not isinstance(value, dict) else text[:-1] + ", ...}"
    else:
        text = str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _typed(value: Any) -> str:
    """``value`` followed by its TOML type, for wrong-type messages."""
    kinds = {bool: "boolean", int: "integer", float: "float", str: "string", list: "array", dict: "table"}
    return f"{_show(value)} ({kinds.get(type(value), 'date/time')})"


def _vec(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{float(x):.6g}" for x in v) + "]"


def _one_line(text: str) -> str:
    return " ".join(text.split())
