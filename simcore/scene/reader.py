"""The scene reader: :func:`load_scene` checks a scene file key by key and returns its
:class:`~simcore.scene.model.Scene` (docs/scene-format.md).

World units are meters, Z is up, frames are 1-based: Blender's conventions. A shape is given
in its local frame and placed by ``location``, ``rotation_euler`` and ``scale``
(``x_world = T @ R @ S @ x_local``); a collider's or emitter's ``keyframes`` move it over time.
Each key's type, default and range are declared in :mod:`simcore.scene.schema`; the rules that
join keys (a box's ``max > min``, the transitions' thresholds, the forces' kinds) are here.

Any bad input raises :class:`SceneError`, one line naming the file, the key, the allowed values
and what was given, never another exception (tests/scene/test_scene_fuzz.py). A scene file is
data: parsed as TOML, never executed, and its paths stay inside its folder unless the caller
allows otherwise.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

import simcore.scene.schema as schema
from simcore.geometry.transform import Keyframe, Transform, box_corners, transformed_bounds
from simcore.io.meshfile import MeshFileError, read_triangle_mesh, require_closed
from simcore.scene.model import (
    Collider,
    Domain,
    DustSettings,
    Emitter,
    Explosion,
    Force,
    Material,
    MoistureSettings,
    Scene,
    SceneInfo,
    Shape,
    SolverSettings,
    SurfaceSettings,
    TransitionSettings,
    Vortex,
    Wind,
)
from simcore.scene.presets import PRESETS
from simcore.scene.schema import (
    BOUNDS_TOLERANCE,
    COORDINATE_MAX,
    DX_RANGE,
    MESH_SUFFIXES,
    MIN_CELLS_PER_AXIS,
    RESOLUTION_RANGE,
    SCALE_RANGE,
)
from simcore.scene.tables import (
    FLOAT32_MAX,
    NAME_RE,
    REQUIRED,
    Range,
    SceneError,
    Table,
    Vec3,
    one_line,
    parse_toml,
    show,
    show_vector,
)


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
        raise SceneError(shown, "(file)", one_line(f"cannot read ({exc.strerror or exc})")) from None
    except (ValueError, RuntimeError) as exc:  # a NUL byte in the path, a symlink loop
        raise SceneError(shown, "(file)", one_line(f"cannot read ({exc})")) from None
    data = parse_toml(shown, raw)

    top = Table(shown, folder, "", data, allow_outside_paths)
    top.check_keys(schema.TOP_TABLES, problem="unknown top-level table")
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
                         f"(the factor on [domain] resolution); got: {show(scale)}")


def scaled_resolution(lo: Vec3, hi: Vec3, resolution: int, scale: float) -> int:
    """``resolution`` times ``scale``, rounded, and at least what gives every axis
    MIN_CELLS_PER_AXIS cells (and RESOLUTION_RANGE's minimum)."""
    extents = [b - a for a, b in zip(lo, hi)]
    thinnest = min(extents) / max(extents)
    needed = math.floor((MIN_CELLS_PER_AXIS - 1) / thinnest + 1e-9) + 1  # ceil(r * thinnest) >= 3
    return max(round(resolution * scale), needed, RESOLUTION_RANGE[0])


# --- sections -------------------------------------------------------------------------------

_SHAPE_KEYS = {kind: section.names for kind, section in schema.SHAPES.items()}
_FORCE_KEYS = {kind: section.names for kind, section in schema.FORCES.items()}


def _read_info(t: Table, default_name: str) -> SceneInfo:
    keys = schema.SCENE
    t.check_keys(keys.names)
    return SceneInfo(
        name=t.read(keys["name"], default_name),
        fps=t.read(keys["fps"]),
        frames=t.read(keys["frames"]),
        gravity=t.read(keys["gravity"]),
        seed=t.read(keys["seed"]),
    )


def _read_domain(t: Table, scale: float = 1.0) -> Domain:
    """``[domain]``, its resolution multiplied by ``scale`` (load_scene's)."""
    keys = schema.DOMAIN
    t.check_keys(keys.names)
    lo = t.read(keys["min"])
    hi = t.read(keys["max"])
    if any(b <= a for a, b in zip(lo, hi)):
        raise t.error("max", "must be greater than domain.min on every axis", f"> {show_vector(lo)} per axis",
                      show_vector(hi))
    for name, corner in (("min", lo), ("max", hi)):
        if max(map(abs, corner)) > COORDINATE_MAX:
            raise t.error(name, "out of range", f"coordinates in [{-COORDINATE_MAX:g}, {COORDINATE_MAX:g}] m",
                          show_vector(corner))
    resolution = t.read(keys["resolution"])
    if scale != 1.0:
        resolution = scaled_resolution(lo, hi, resolution, scale)
        if resolution > RESOLUTION_RANGE[1]:
            raise SceneError(t.file, "--scale", f"gives [domain] resolution {resolution}; allowed: a scale that "
                             f"keeps it <= {RESOLUTION_RANGE[1]}; got: {show(scale)}")
    domain = Domain(min=lo, max=hi, resolution=resolution, wall_friction=t.read(keys["wall_friction"]))
    if not DX_RANGE[0] <= domain.dx <= DX_RANGE[1]:
        key = "resolution" if "resolution" in t.data else "max"
        raise t.error(key, f"gives a cell size of {domain.dx:.6g} m (the longest extent / resolution)",
                      f"a cell size in [{DX_RANGE[0]:g}, {DX_RANGE[1]:g}] m",
                      f"{show_vector(lo)} .. {show_vector(hi)} at resolution {domain.resolution}")
    if min(domain.shape) < MIN_CELLS_PER_AXIS:
        cells = "x".join(map(str, domain.shape))
        raise t.error("resolution", f"gives a grid of {cells} cells; every axis needs at least "
                      f"{MIN_CELLS_PER_AXIS}", "a resolution (or a thicker domain) with "
                      f">= {MIN_CELLS_PER_AXIS} cells on the shortest axis", str(domain.resolution))
    return domain


def _read_solver(t: Table) -> SolverSettings:
    t.check_keys(schema.SOLVER.names)
    return SolverSettings(**{key.name: t.read(key) for key in schema.SOLVER.keys})


def _read_materials(top: Table) -> dict[str, Material]:
    mats = top.table("materials", required=True)
    if not mats.data:
        raise top.error("materials", "at least one material required",
                        "one or more [materials.NAME] tables", "none")
    materials = {}
    for name in mats.data:
        if not NAME_RE.fullmatch(name):
            raise mats.error(name, "invalid material name", "letters, digits, '_' and '-'", show(name))
        materials[name] = _read_material(name, mats.table(name, required=True))
    return materials


def _read_material(name: str, t: Table) -> Material:
    """``[materials.NAME]``: a preset, if given, supplies the defaults of the keys it has."""
    keys = schema.MATERIAL
    t.check_keys(keys.names)
    preset = PRESETS[t.read(keys["preset"])] if "preset" in t.data else None
    kind = t.read(keys["kind"], "granular" if preset else REQUIRED)
    if preset and kind != "granular":
        raise t.error("kind", "a preset is a granular material", '"granular" (or leave kind out)', show(kind))
    if kind != "granular":
        for key in keys.keys:
            if key.granular and key.name in t.data:
                raise t.error(key.name, f"only granular materials have it (this one is {kind})",
                              'kind = "granular"', f"{key.name} = {show(t.data[key.name])}")
    def value(name: str) -> Any:  # the preset's default where it has one
        return t.read(keys[name], getattr(preset, name, keys[name].default))

    return Material(
        name=name,
        kind=kind,
        density=value("density"),
        particles_per_cell=value("particles_per_cell"),
        friction_angle=value("friction_angle"),
        cohesion=value("cohesion"),
        grain_radius=value("grain_radius") if "grain_radius" in t.data else None,
        preset=t.data.get("preset"),
        moisture=value("moisture"),
        liquid_friction_angle=value("liquid_friction_angle"),
        liquid_cohesion=value("liquid_cohesion"),
        liquid_viscosity=value("liquid_viscosity"),
    )


def _read_emitter(t: Table, info: SceneInfo, domain: Domain, materials: dict[str, Material]) -> Emitter:
    keys = schema.EMITTER
    shape, mesh_points = _read_shape(t, extra_keys=keys.names, closed=True)
    material = t.read(keys["material"])
    if material not in materials:
        raise t.error("material", "undefined material", ", ".join(map(show, materials)), show(material))
    velocity = t.read(keys["velocity"])
    start = t.read(keys["start_frame"], within=Range(1, info.frames))
    end = t.read(keys["end_frame"], start, Range(start, None))
    moisture = t.read(keys["moisture"]) if "moisture" in t.data else None
    keyframes = _read_keyframes(t, shape)
    for key in keyframes or (Keyframe(1, shape.transform),):
        lo, hi = _finite_bounds(t, shape, key, keyframes, mesh_points)
        walls = np.subtract(domain.min, BOUNDS_TOLERANCE), np.add(domain.max, BOUNDS_TOLERANCE)
        if np.any(lo < walls[0]) or np.any(hi > walls[1]):
            where = f" at keyframe {show(key.frame)}" if keyframes else ""
            raise t.error(
                None,
                f"lies outside the domain{where}",
                f"within the domain {show_vector(domain.min)} .. {show_vector(domain.max)}",
                f"bounds {show_vector(lo)} .. {show_vector(hi)}",
            )
    return Emitter(material=material, shape=shape, velocity=velocity, start_frame=start, end_frame=end,
                   moisture=moisture, keyframes=keyframes)


def _read_collider(t: Table) -> Collider:
    keys = schema.COLLIDER
    shape, mesh_points = _read_shape(t, extra_keys=keys.names, closed=False)
    friction = t.read(keys["friction"])
    keyframes = _read_keyframes(t, shape)
    for key in keyframes or (Keyframe(1, shape.transform),):
        _finite_bounds(t, shape, key, keyframes, mesh_points)
    return Collider(shape=shape, friction=friction, keyframes=keyframes)


def _finite_bounds(t: Table, shape: Shape, key: Keyframe, keyframes: tuple[Keyframe, ...],
                   mesh_points: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The world bounds of ``shape`` at ``key``; an error when the transform overflows them."""
    lo, hi = _world_bounds(replace(shape, transform=key.transform), mesh_points)
    if not (np.all(np.abs(lo) <= FLOAT32_MAX) and np.all(np.abs(hi) <= FLOAT32_MAX)):  # also false for nan
        where = f" at keyframe {show(key.frame)}" if keyframes else ""
        raise t.error(None, f"its world-space bounds overflow the solver's 32-bit floats{where}",
                      f"a shape and transform with world coordinates within +-{FLOAT32_MAX:g}",
                      f"bounds {show_vector(lo)} .. {show_vector(hi)}")
    return lo, hi


def _read_keyframes(t: Table, shape: Shape) -> tuple[Keyframe, ...]:
    """A moving shape's ``[[...keyframes]]``: strictly increasing frames, each key's transform
    defaulting to the shape's own."""
    keyframes: list[Keyframe] = []
    written = None  # the previous key's frame as written, for the message
    for k in t.tables("keyframes"):
        k.check_keys(schema.KEYFRAME.names)
        frame = k.read(schema.KEYFRAME["frame"])
        if keyframes and frame <= keyframes[-1].frame:
            raise k.error("frame", "keyframes must have strictly increasing frames",
                          str(Range(written, None, lo_open=True)), show(k.data["frame"]))
        written = k.data["frame"]
        keyframes.append(Keyframe(frame, _read_transform(k, default=shape.transform)))
    return tuple(keyframes)


def _read_moisture(t: Table, written: bool, materials: dict[str, Material]) -> MoistureSettings:
    """``[moisture]``; ``written`` as for :func:`_read_dust`."""
    keys = schema.MOISTURE
    t.check_keys(keys.names)
    threshold = t.read(keys["threshold"])
    settings = MoistureSettings(
        enabled=t.read(keys["enabled"], written),
        gamma=t.read(keys["gamma"]),
        threshold=threshold,
        hysteresis=t.read(keys["hysteresis"], within=Range(
            0, threshold, hi_open=True, label=f"[0, threshold = {show(threshold)})")),
        evaporation=t.read(keys["evaporation"]),
    )
    if settings.enabled and not any(m.kind == "granular" for m in materials.values()):
        liquids = ", ".join(f"{name} ({m.kind})" for name, m in materials.items())
        raise t.error("enabled" if "enabled" in t.data else None,
                      "enabled, but no material is granular (only grains turn liquid)",
                      'a [materials.NAME] with kind = "granular", or enabled = false', one_line(liquids))
    return settings


def _read_surface(t: Table, can_be_liquid: bool) -> SurfaceSettings:
    """``[surface]``: on by default whenever some particle can be liquid."""
    keys = schema.SURFACE
    t.check_keys(keys.names)
    return SurfaceSettings(enabled=t.read(keys["enabled"], can_be_liquid),
                           **{key.name: t.read(key) for key in keys.keys if key.name != "enabled"})


def _read_dust(t: Table, written: bool) -> DustSettings:
    """``[dust]``; ``written``: the file has the table (then it is enabled unless it says otherwise)."""
    keys = schema.DUST
    t.check_keys(keys.names)
    return DustSettings(enabled=t.read(keys["enabled"], written),
                        **{key.name: t.read(key) for key in keys.keys if key.name != "enabled"})


def _read_transitions(t: Table, written: bool, materials: dict[str, Material]) -> TransitionSettings:
    """``[transitions]``; ``written`` as for :func:`_read_dust`. The ranges are checked whether
    or not it is enabled, so that switching it on never reveals a bad value."""
    keys = schema.TRANSITIONS
    t.check_keys(keys.names)

    def threshold(name: str) -> float | None:
        if name not in t.data:
            return None  # Table 2's "-": the test is off
        within = keys[name].range
        return t.number(name, within=within, allowed=f"a number {within}, or no {name} key (that test off)")

    neighbourhood = t.read(keys["neighbourhood"])
    if neighbourhood not in keys["neighbourhood"].choices:
        raise t.error("neighbourhood", "must be 8 or 27 cells (N of Eq. 17: the 2x2x2 or 3x3x3 block)",
                      "8, 27", show(neighbourhood))
    beta = t.read(keys["beta"], within=Range(1.0 / neighbourhood, 1, lo_open=True,
                                             label=f"(1/{neighbourhood}, 1] (beta > 1/N, N = neighbourhood)"))
    alpha_min = t.read(keys["alpha_min"])
    alpha_max = t.read(keys["alpha_max"])
    if alpha_max < alpha_min:
        raise t.error("alpha_max", "must not be less than alpha_min", f"a number [{show(alpha_min)}, 0.5]",
                      show(t.data["alpha_max"]))
    u_max = threshold("u_max")
    rho_th = threshold("rho_th")
    u_min = t.read(keys["u_min"])
    if u_max is not None and rho_th is not None and u_min >= u_max:
        shown = show(t.data["u_min"]) if "u_min" in t.data else f"{show(u_min)} (the default)"
        raise t.error("u_min", "must be below u_max (dust condensed from a cloud faster than u_max would "
                      "turn straight back into cloud)", f"a number (0, {show(t.data['u_max'])})", shown)
    settings = TransitionSettings(
        enabled=t.read(keys["enabled"], written),
        u_max=u_max,
        u_rel=threshold("u_rel"),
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
                      'a [materials.NAME] with kind = "granular", or enabled = false', one_line(liquids))
    return settings


def _read_force(t: Table, info: SceneInfo, domain: Domain) -> Force:
    kind = t.read(schema.FORCE["kind"])
    keys = schema.FORCES[kind]
    article = "an" if kind[0] in "aeiou" else "a"
    foreign = {key: f"not a key of {article} {kind} force" for names in _FORCE_KEYS.values() for key in names}
    t.check_keys(("kind", *keys.names), hints=foreign)
    lo, hi = np.array(domain.min), np.array(domain.max)
    middle = 0.5 * (lo + hi)
    quarter = 0.25 * float(min(hi - lo))  # the default radius: a quarter of the shortest extent
    frames = Range(1, info.frames)
    if kind == "explosion":
        return Explosion(
            center=_read_centre(t, domain, tuple(float(v) for v in middle)),
            frame=t.read(keys["frame"], within=frames),
            strength=t.read(keys["strength"]),
            radius=t.read(keys["radius"], quarter),
        )
    start = t.read(keys["start_frame"], within=frames)
    end = t.read(keys["end_frame"], float(info.frames),
                 Range(start, None, label=f">= start_frame ({show(t.data.get('start_frame', 1))})"))
    timing = dict(start_frame=start, end_frame=end, particle_drag=t.read(keys["particle_drag"]))
    if kind == "wind":
        return Wind(velocity=t.read(keys["velocity"]), **timing)
    axis = t.vec3("axis", keys["axis"].default, direction=True)
    largest = max(map(abs, axis))
    if largest == 0.0:
        raise t.error("axis", "must have a non-zero length", "an array of 3 numbers, not all 0",
                      show(t.data["axis"]))
    axis = tuple(a / largest for a in axis)  # no overflow or underflow in the length
    length = math.hypot(*axis)
    return Vortex(
        center=_read_centre(t, domain, (float(middle[0]), float(middle[1]), domain.min[2])),
        axis=tuple(a / length for a in axis),
        speed=t.read(keys["speed"]),
        radius=t.read(keys["radius"], quarter),
        updraft=t.read(keys["updraft"]),
        inflow=t.read(keys["inflow"]),
        **timing,
    )


def _read_centre(t: Table, domain: Domain, default: Vec3) -> Vec3:
    """A force's ``center``: a point of the domain (its walls included)."""
    centre = t.vec3("center", default)
    if any(c < a - BOUNDS_TOLERANCE or c > b + BOUNDS_TOLERANCE
           for c, a, b in zip(centre, domain.min, domain.max)):
        raise t.error("center", "must lie within the domain",
                      f"a point within the domain {show_vector(domain.min)} .. {show_vector(domain.max)}",
                      show(t.data["center"]))
    return centre


def _read_transform(t: Table, default: Transform = Transform()) -> Transform:
    keys = schema.TRANSFORM
    return Transform(**{key.name: t.read(key, getattr(default, key.name)) for key in keys.keys})


def _read_shape(t: Table, extra_keys: Sequence[str], closed: bool) -> tuple[Shape, np.ndarray | None]:
    """The shape keys of an emitter or collider table, and a mesh's local points (else None).
    ``closed``: a mesh must be closed (an emitter fills its inside; a collider may be open,
    docs/meshes.md)."""
    kind = t.read(schema.SHAPE["shape"])
    keys = schema.SHAPES[kind]
    foreign = {key: f"not a key of a {kind} shape" for names in _SHAPE_KEYS.values() for key in names}
    t.check_keys(("shape", *keys.names, *schema.TRANSFORM.names, *extra_keys), hints=foreign)
    transform = _read_transform(t)
    if kind == "box":
        lo, hi = t.read(keys["min"]), t.read(keys["max"])
        if any(b <= a for a, b in zip(lo, hi)):
            raise t.error("max", "must be greater than min on every axis", f"> {show_vector(lo)} per axis",
                          show_vector(hi))
        return Shape(kind, min=lo, max=hi, transform=transform), None
    if kind == "sphere":
        center = t.read(keys["center"])
        radius = t.read(keys["radius"])
        return Shape(kind, center=center, radius=radius, transform=transform), None
    path, points = _read_mesh(t, closed)
    return Shape(kind, path=path, transform=transform), points


def _read_mesh(t: Table, closed: bool) -> tuple[Path, np.ndarray]:
    """Resolve, check and load the ``path`` of a mesh shape: (absolute path, local points)."""
    given = t.read(schema.SHAPES["mesh"]["path"])
    path = _scene_path(t, "path", given)
    allowed = "an existing " + "/".join(MESH_SUFFIXES) + " file"
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise t.error("path", "unsupported mesh file type", ", ".join(MESH_SUFFIXES), show(given))
    try:
        found = path.is_file()
    except OSError as exc:  # a name too long, a path through a file...
        raise t.error("path", f"cannot read the mesh file ({exc.strerror or exc})", allowed,
                      show(str(path))) from None
    if not found:
        raise t.error("path", "mesh file not found", allowed, show(str(path)))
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
    raise t.error("path", f"cannot load mesh ({one_line(problem)})", allowed + (" closed" if closed else "")
                  + " with faces", show(str(path)))


def _scene_path(t: Table, name: str, given: str) -> Path:
    """The absolute, resolved path of ``given`` (a path in the scene, relative to its folder);
    it must stay inside the scene's folder unless the caller allows otherwise."""
    try:
        path = (t.folder / given).resolve()
    except (OSError, RuntimeError, ValueError) as exc:  # a symlink loop, a NUL byte
        raise t.error(name, f"cannot resolve the path ({one_line(str(exc))})", "a path to a file",
                      show(given)) from None
    if not t.allow_outside_paths and not path.is_relative_to(t.folder):
        resolved = f" (resolves to {show(str(path))})" if str(path) != given else ""
        raise t.error(name, f"resolves outside the scene's folder ({t.folder})",
                      "a path inside it, or pass --allow-outside-paths", show(given) + resolved)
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


