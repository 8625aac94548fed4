"""The scene file's keys, each declared once: its table, name, type, default, range, unit and
meaning (docs/scene-format.md).

The dataclasses of :mod:`simcore.scene.model` take their defaults from here, the reader its
defaults, ranges and key lists (the unknown-key errors), and :mod:`simcore.scene.published`
writes the add-on's ``blender_addon/scene_schema.json`` and the key tables of
docs/scene-format.md from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from simcore.geometry.transform import Transform
from simcore.scene.presets import PRESETS
from simcore.scene.tables import REQUIRED, Range

TRANSFERS = ("apic", "flip", "pic")
ARCHES = ("auto", "cpu", "cuda", "vulkan", "metal")
MATERIAL_KINDS = ("liquid", "granular")
SHAPE_KINDS = ("box", "sphere", "mesh")
FORCE_KINDS = ("wind", "vortex", "explosion")
MESH_SUFFIXES = (".obj", ".ply", ".stl")
MIN_CELLS_PER_AXIS = 3  # the solver's stencils need a cell between the two walls
DX_RANGE = (1e-4, 1e6)  # m: the cell sizes the solver handles (OpenVDB's smallest voxels; 32-bit masses)
COORDINATE_MAX = 1e9  # m: the domain's corners lie within this of the origin
SCALE_RANGE = (0.05, 4.0)  # --scale: the factor on [domain] resolution (cells per axis)
RESOLUTION_RANGE = (4, 1024)  # [domain] resolution, as written and once scaled
BOUNDS_TOLERANCE = 1e-6  # m: an emitter (or a force's centre) may touch the domain's walls up to this much

#: The tables of a scene file, in the order they are read.
TOP_TABLES = ("scene", "domain", "solver", "materials", "emitters", "colliders", "dust", "transitions", "forces",
              "moisture", "surface")

TYPES = ("number", "integer", "boolean", "string", "choice", "vector", "tables")


@dataclass(frozen=True)
class Key:
    """One key of a scene table.

    ``default`` is the value a file without the key gets, :data:`REQUIRED`, or None: absent,
    or computed by the reader from other keys (``default_doc`` then says how). ``range`` is a
    number's interval (a vector's per component); ``range_doc`` replaces its text in the docs
    where the reader's bound depends on other keys (``[1, scene.frames]``)."""

    name: str
    type: str  # one of TYPES
    meaning: str  # one line
    default: Any = REQUIRED
    range: Range | None = None
    unit: str = ""
    choices: tuple = ()
    default_doc: str | None = None
    range_doc: str | None = None
    granular: bool = False  # a material key only granular materials have

    @property
    def required(self) -> bool:
        return self.default is REQUIRED


@dataclass(frozen=True)
class Section:
    """The declared keys of one kind of table (``[dust]``, ``[[emitters]]``, a box shape...)."""

    name: str  # as the docs head it: "[dust]", "[[emitters]]"
    keys: tuple[Key, ...]

    def __getitem__(self, name: str) -> Key:
        for key in self.keys:
            if key.name == name:
                return key
        raise KeyError(name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(key.name for key in self.keys)

    def default(self, name: str) -> Any:
        return self[name].default


def _number(name, meaning, default=REQUIRED, lo=None, hi=None, lo_open=False, hi_open=False, **kw) -> Key:
    within = Range(lo, hi, lo_open, hi_open) if lo is not None or hi is not None else None
    return Key(name, "number", meaning, default, within, **kw)


def _integer(name, meaning, default=REQUIRED, lo=None, hi=None, **kw) -> Key:
    within = Range(lo, hi) if lo is not None or hi is not None else None
    return Key(name, "integer", meaning, default, within, **kw)


_POSITIVE = Range(0, None, lo_open=True)
_SPEED = dict(lo=0, hi=10000, lo_open=True, unit="m/s")
_IDENTITY = Transform()

SCENE = Section("[scene]", (
    Key("name", "string", "Name of the bake (for caches and the add-on).", None,
        default_doc="the file's stem", range_doc="non-empty"),
    _number("fps", "Frames per second.", 24.0, 0, 1000, lo_open=True),
    _integer("frames", "Number of frames to bake: frames `1 … frames`.", 48, 1, 100000),
    Key("gravity", "vector", "Gravitational acceleration.", (0.0, 0.0, -9.81), unit="m/s²"),
    _integer("seed", "Seed of every random choice of the bake (emitters' jitter, the transitions' pieces): "
             "another seed gives another sample of the same scene (docs/reliability.md, *Repeatable bakes*).",
             0, 0, 2**31 - 1),
))

DOMAIN = Section("[domain]", (
    Key("min", "vector", "Lower corner.", unit="m", range_doc=f"`[{-COORDINATE_MAX:g}, {COORDINATE_MAX:g}]` each"),
    Key("max", "vector", "Upper corner.", unit="m",
        range_doc=f"`> min` on every axis, `[{-COORDINATE_MAX:g}, {COORDINATE_MAX:g}]` each"),
    _integer("resolution", "Grid cells along the longest axis.", 64, *RESOLUTION_RANGE),
    _number("wall_friction", "Friction coefficient μ of the domain walls (Eq. 22, see *Friction*).", 0.3, 0, 10),
))

SOLVER = Section("[solver]", (
    Key("transfer", "choice", "Particle/grid transfer scheme (below).", "apic", choices=TRANSFERS),
    _number("flip_blend", 'FLIP fraction of the FLIP/PIC blend; only used by `"flip"`.', 0.97, 0, 1),
    _number("cfl", "The most cells a particle may travel in one substep; sets the substep size.", 2.0, 0, 10,
            lo_open=True),
    _integer("max_substeps", "The most substeps per frame (a frame never takes more, even if the CFL limit "
             "asks for it).", 64, 1, 10000),
    _number("pressure_tolerance", "Relative residual at which the pressure solve (conjugate gradients "
            "preconditioned by multigrid, MGPCG) stops.", 1e-6, 0, 0.1, lo_open=True),
    _number("density_correction", "Fraction of a cell's excess particle volume (over the materials' rest "
            "density) the pressure projection removes each substep, so that poured and piled material keeps "
            "its volume (docs/pressure.md, *Density correction*); `0` turns it off.", 1.0, 0, 1),
    _number("granular_density_correction", "The same for cells that hold mostly grains, as a displacement of "
            "the flowing grains each substep (their velocities untouched, rigid groups left alone), so that "
            "poured sand keeps its bulk density and its heaps their angle (docs/pressure.md, *Density "
            "correction*); `0` turns it off.", 1.0, 0, 1),
    Key("deterministic", "boolean", "Bit-for-bit repeatable bakes on one backend and machine: fixed-order sums "
        "and particle orders (docs/reliability.md, *Repeatable bakes*); `simcore bake --deterministic` sets it.",
        False),
    Key("arch", "choice", 'Compute backend. `"auto"` picks CUDA if available, then Vulkan or Metal, then the CPU.',
        "auto", choices=ARCHES),
))

#: ``[materials.NAME]``, in the order the unknown-key error lists them.
MATERIAL = Section("[materials.NAME]", (
    Key("kind", "choice", "What the material is.", choices=MATERIAL_KINDS,
        default_doc='required, unless `preset` is given (then `"granular"`)'),
    Key("preset", "choice", "A granular preset (below): sets `kind = \"granular\"` and the defaults of the keys "
        "marked *(or the preset's)*; keys written in the table override it.", None, choices=tuple(PRESETS),
        default_doc="none"),
    _number("density", "Rest (bulk) density.", 1000.0, 0, 100000, lo_open=True, unit="kg/m³",
            default_doc="`1000` (or the preset's)"),
    _integer("particles_per_cell", "Particles seeded per filled grid cell.", 8, 1, 64),
    _number("moisture", "Initial moisture of its particles (Eq. 19-21), when `[moisture]` is on. Grains at or "
            "above `moisture.threshold` start as liquid particles after the first substep. A liquid material's "
            "moisture wets the grains it touches.", 0.0, 0, 1, default_doc="`0` (or the preset's)"),
    _number("friction_angle", "Φ of Eq. 8: the angle of repose a poured heap settles at (within about 1° at "
            "the default resolution, see docs/granular.md).", 30.0, 0, 89, unit="degrees",
            default_doc="`30` (or the preset's)", granular=True),
    _number("cohesion", "c of Eq. 10: the stress the material holds without yielding. A vertical cut of height "
            "H stands roughly when c > ρ g H / (4 tan(45° + Φ/2)) (Rankine); a few pascals already keep a clump "
            "together in free fall.", 0.0, 0, 1_000_000, unit="Pa", default_doc="`0` (or the preset's)",
            granular=True),
    Key("grain_radius", "number", "The radius written to the cache for rendering; the simulation does not "
        "use it.", None, Range(0, 1, lo_open=True), unit="m",
        default_doc="the particle's share of a cell: `(3 dx³ / (4π ppc))^(1/3)`", granular=True),
    _number("liquid_friction_angle", "Φ of Eq. 8 for its particles **in the liquid phase** (wet grains; a "
            "liquid material's particles always). Visible as: wet mud that still piles a little.", 0.0, 0, 89,
            unit="degrees", default_doc="`0` (or the preset's)"),
    _number("liquid_cohesion", "c of Eq. 10 in the liquid phase: a yield stress. Visible as: mud that holds "
            "its shape until pushed, and comes to rest on a slope.", 0.0, 0, 1_000_000, unit="Pa",
            default_doc="`0` (or the preset's)"),
    _number("liquid_viscosity", "A kinematic viscosity added to Eq. 12's in the liquid phase. Visible as: "
            "thicker, slower mud (0.01: runny, 0.1: paste; capped at dx²/Δt per substep).", 0.0, 0, 10,
            unit="m²/s", default_doc="`0` (or the preset's)"),
))

#: The shape keys of an emitter or collider: ``shape`` picks the kind, whose keys follow.
SHAPE = Section("shape", (Key("shape", "choice", "The kind of shape; only its keys are allowed.",
                              choices=SHAPE_KINDS),))
SHAPES = {
    "box": Section("box", (
        Key("min", "vector", "Box: the lower corner (local frame).", unit="m"),
        Key("max", "vector", "Box: the upper corner (local frame), `> min` on every axis.", unit="m"),
    )),
    "sphere": Section("sphere", (
        Key("center", "vector", "Sphere: the centre (local frame).", unit="m"),
        Key("radius", "number", "Sphere: the radius.", range=_POSITIVE, unit="m"),
    )),
    "mesh": Section("mesh", (
        Key("path", "string", "Mesh: a " + "/".join(MESH_SUFFIXES) + " file, relative to the scene file's "
            "folder and inside it (*Paths*); an emitter's must be closed.", range_doc="non-empty"),
    )),
}

TRANSFORM = Section("transform", (
    Key("location", "vector", "Translation.", _IDENTITY.location, unit="m"),
    Key("rotation_euler", "vector", "Rotation, XYZ order (see *Conventions*).", _IDENTITY.rotation_euler,
        unit="radians"),
    Key("scale", "vector", "Scale per local axis.", _IDENTITY.scale, _POSITIVE),
))

KEYFRAME = Section("[[colliders.keyframes]], [[emitters.keyframes]]", (
    _number("frame", "The frame of the key (fractional frames allowed); strictly increasing from key to key."),
    *(Key(k.name, k.type, "The shape's, at this key.", None, k.range, k.unit,
          default_doc=f"the shape's `{k.name}`") for k in TRANSFORM.keys),
))

_FRAMES = "`[1, scene.frames]`"
_KEYFRAMES = Key("keyframes", "tables", "Animation: `frame`, `location`, `rotation_euler`, `scale`, linearly "
                 "interpolated (below).", None, default_doc="none")

EMITTER = Section("[[emitters]]", (
    Key("material", "string", "The material emitted.", range_doc="a defined `NAME`"),
    Key("velocity", "vector", "Initial velocity of emitted particles (world frame).", (0.0, 0.0, 0.0),
        unit="m/s"),
    _integer("start_frame", "First frame of emission.", 1, 1, None, range_doc=_FRAMES),
    _integer("end_frame", "Last frame of emission: `start_frame` fills the shape once, later frames keep it "
             "full (an inflow).", 1, default_doc="`start_frame`", range_doc="`>= start_frame`"),
    _number("moisture", "Initial moisture of its particles.", None, 0, 1, default_doc="the material's"),
    Key("keyframes", "tables", "A moving emitter, as a collider's keyframes: it seeds where it is at each "
        "substep, and its particles add the velocity of its centre's motion to `velocity`. Every keyed pose "
        "must lie inside the domain.", None, default_doc="none"),
))

COLLIDER = Section("[[colliders]]", (
    _number("friction", "Friction coefficient μ of this collider (Eq. 22, see *Friction*).", 0.3, 0, 10),
    _KEYFRAMES,
))

DUST = Section("[dust]", (
    Key("enabled", "boolean", "Whether there is a dust cloud. `false` keeps the table's values, so the cloud "
        "can be switched off and on again without losing them.", False,
        default_doc="`true` when the table is written"),
    _number("diffusion", "λ of Eq. 14: the diffusion coefficient.", 1e-3, 0, 10, unit="m²/s"),
    _number("dissipation", "d of Eq. 14: the cloud decays as `exp(−d t)`; what disappears counts as "
            "*discarded* mass in the cache's statistics. The paper uses 0 in every scene, so the cloud leaves "
            "only by condensing (`transitions.rho_th`).", 0.0, 0, 1000, unit="1/s"),
    _number("air_drag", "Rate at which the cloud's velocity `u_d` relaxes toward the air's velocity (the "
            "winds of `[[forces]]`; still air without any).", 2.0, 0, 1000, unit="1/s"),
    _number("settling_speed", "Speed at which the cloud sinks along gravity: what is left of gravity once "
            "buoyancy is taken off fine dust. With it, a cloud settles slowly (paper §4.2).", 0.05, 0, 100,
            unit="m/s"),
))

_OFF = "absent (test off)"
TRANSITIONS = Section("[transitions]", (
    Key("enabled", "boolean", "Whether transitions happen. `false` keeps the values, for switching them off "
        "and on again.", False, default_doc="`true` when the table is written"),
    _number("u_max", "u_th^max: the absolute speed threshold.", None, default_doc=_OFF, **_SPEED),
    _number("u_rel", "u_th^rel (Table 1's u_p^rel): the relative speed threshold (Eq. 16).", None,
            default_doc=_OFF, **_SPEED),
    _number("rho_th", "ρ_th: the condensation threshold on `ρ_c` of Eq. 17, the cloud density *summed* over "
            "the `N` cells, times `β`. A different `neighbourhood` therefore needs a different `rho_th` for "
            "the same cloud.", None, 0, 100000, lo_open=True, unit="kg/m³", default_doc=_OFF),
    _number("u_min", "u_th^min: the cloud condenses only where it is slower than this.", 0.05,
            range_doc="`(0, 10000]`, and `< u_max` when `u_max` and `rho_th` are both given", **_SPEED),
    _number("beta", "β of Eq. 17–18: the share of the gathered cloud that condenses.", 1.0,
            range_doc="`(1/N, 1]`"),
    Key("neighbourhood", "integer", "N of Eq. 17: the cells gathered around a cell, 2×2×2 or 3×3×3.", 27,
        Range(label="8 or 27"), choices=(8, 27)),
    _number("alpha_min", "α of Eq. 15: the smallest mass fraction of a dust particle broken from a grain (at "
            "most `1/alpha_min` pieces).", 0.25, 0, 0.5, lo_open=True),
    _number("alpha_max", "α of Eq. 15: the largest mass fraction (at least `1/alpha_max` pieces; 0.5: 2).", 0.5,
            0, 0.5, lo_open=True, range_doc="`[alpha_min, 0.5]`"),
))

MOISTURE = Section("[moisture]", (
    Key("enabled", "boolean", "Switch.", False, default_doc="`true` when the table is written"),
    _number("gamma", "γ of Eq. 20, the moisture's diffusivity: moisture spreads about `sqrt(2 γ t)` in time t "
            "(0.01: 14 cm in a second). 0: each particle keeps its own.", 0.01, 0, 10, unit="m²/s"),
    _number("threshold", "M_th of Eq. 21: a grain at or above it becomes a liquid particle (meshed, with the "
            "liquid-phase yield condition).", 0.4, 0, 1, lo_open=True),
    _number("hysteresis", "A liquid particle turns back into a grain only below `threshold - hysteresis` (0: "
            "exactly Eq. 21). Stops particles at the threshold flickering between phases.", 0.0,
            range_doc="`[0, threshold)`"),
    _number("evaporation", "Particles next to air lose moisture as `M *= exp(-evaporation dt)` (0: moisture is "
            "conserved).", 0.0, 0, 1000, unit="1/s"),
))

SURFACE = Section("[surface]", (
    Key("enabled", "boolean", "Switch.", False, default_doc="`true` when some particle can be liquid, else "
        "`false`"),
    _integer("refinement", "SDF grid points per simulation cell along an axis: 3 resolves the particles' "
             "radius, so that thin sheets and drops keep their volume (2 loses up to 3.5 % of a splash's); "
             "each step up costs about 2.5× the meshing time.", 3, 1, 4),
    _number("adaptivity", "OpenVDB's mesh adaptivity: 0 keeps every triangle; 0.5 leaves about an eighth of "
            "them and loses a few percent of the volume.", 0.0, 0, 1),
    Key("velocity", "boolean", "Write each vertex's velocity (`vx vy vz`), for motion blur.", True),
))

#: The keys every wind and vortex has: when it acts, and its drag on grains.
TIMING = Section("wind and vortex", (
    _number("start_frame", "Wind and vortex: the first frame it acts.", 1.0, 1, None, range_doc=_FRAMES),
    _number("end_frame", "Wind and vortex: the last frame it acts.", None,
            default_doc="`scene.frames` (the last frame)", range_doc="`>= start_frame`"),
    _number("particle_drag", "Wind and vortex: the drag rate on surface grains (above). `0`: only the dust "
            "cloud feels it.", 1.0, 0, 1000, unit="1/s"),
))

FORCE = Section("[[forces]]", (Key("kind", "choice", "The kind of force; only its keys are allowed.",
                                   choices=FORCE_KINDS), *TIMING.keys))

_QUARTER = "a quarter of the domain's shortest extent"
FORCES = {
    "wind": Section('kind = "wind"', (
        Key("velocity", "vector", "The air's velocity (world frame).", (2.0, 0.0, 0.0), unit="m/s"),
        *TIMING.keys,
    )),
    "vortex": Section('kind = "vortex"', (
        Key("center", "vector", "A point on the axis, within the domain.", None, unit="m",
            default_doc="the centre of the domain's floor: `[(min.x + max.x)/2, (min.y + max.y)/2, min.z]`"),
        Key("axis", "vector", "The axis direction; made unit length.", (0.0, 0.0, 1.0), range_doc="not all 0"),
        _number("speed", "Tangential speed at `r = radius`.", 3.0, 0, 10000, unit="m/s"),
        Key("radius", "number", "Core radius.", None, _POSITIVE, unit="m", default_doc=_QUARTER),
        _number("updraft", "Speed along the axis on the axis.", 1.0, -10000, 10000, unit="m/s"),
        _number("inflow", "Speed toward the axis at `r = radius`.", 0.5, -10000, 10000, unit="m/s"),
        *TIMING.keys,
    )),
    "explosion": Section('kind = "explosion"', (
        Key("center", "vector", "Centre of the blast, within the domain.", None, unit="m",
            default_doc="the centre of the domain"),
        _integer("frame", "The frame at whose start it goes off.", 1, 1, None, range_doc=_FRAMES),
        _number("strength", "The kick at the centre.", 5.0, 0, 10000, unit="m/s"),
        Key("radius", "number", "Reach.", None, _POSITIVE, unit="m", default_doc=_QUARTER),
    )),
}

#: Every declared table, by the name the add-on's schema file and the docs' markers use.
SECTIONS = {
    "scene": SCENE, "domain": DOMAIN, "solver": SOLVER, "materials": MATERIAL, "shape": SHAPE,
    **{f"shape.{kind}": section for kind, section in SHAPES.items()}, "transform": TRANSFORM,
    "emitters": EMITTER, "colliders": COLLIDER, "keyframes": KEYFRAME, "dust": DUST, "transitions": TRANSITIONS,
    "moisture": MOISTURE, "surface": SURFACE, "forces": FORCE,
    **{f"forces.{kind}": section for kind, section in FORCES.items()},
}
