"""Export: the Blender scene as a simcore scene file (docs/scene-format.md).

The domain, emitter and collider objects become ``CACHE/scene.toml``, and the meshes of
the mesh-shaped ones ``CACHE/meshes/*.obj`` next to it. Static shapes are written in world
space, so any transform (parenting and shear included) is exact. A collider that moves
(an animation, a parent's, a constraint or a driver) is sampled at every frame of the
bake: its mesh is written in its own frame and its pose at each frame becomes a
``[[colliders.keyframes]]`` entry, which the engine interpolates linearly.

An emitter that moves is exported the same way, with ``[[emitters.keyframes]]``.

The domain's dust, transition, moisture and liquid surface settings become ``[dust]``,
``[transitions]``, ``[moisture]`` and ``[surface]``. Blender's Wind and Vortex force fields
and the Empties marked as explosions become ``[[forces]]``, taken where they are at the
bake's start frame (docs/blender-addon.md, "Forces").
"""

from __future__ import annotations

import io
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np

from . import cache, paths, scene_schema, toml_writer

MESH_FOLDER = "meshes"

#: The material keys written, each the emitter's material setting of the same name (the
#: preset's values are in those settings already): the keys of either kind, then those of
#: granular materials only (the engine refuses them on a liquid).
MATERIAL_KEYS = tuple(sorted(scene_schema.keys("materials", "preset"),
                             key=lambda name: scene_schema.TABLES["materials"][name]["granular"]))
#: ``[dust]``'s, ``[moisture]``'s and ``[surface]``'s keys, each the domain's setting of the same name.
DUST_KEYS = scene_schema.keys("dust", "enabled")
MOISTURE_KEYS = scene_schema.keys("moisture", "enabled")
SURFACE_KEYS = scene_schema.keys("surface", "enabled")
#: ``[transitions]``' thresholds that may be absent (their test off), each with its switch
#: (``use_u_max``...), and the keys always written.
OPTIONAL_THRESHOLDS = tuple((name, f"use_{name}") for name in scene_schema.keys("transitions", "enabled")
                            if scene_schema.default("transitions", name) is None)
TRANSITION_KEYS = scene_schema.keys("transitions", "enabled", *(name for name, _ in OPTIONAL_THRESHOLDS))
#: Blender's force-field Strength as simcore's air speed: a Wind of strength S blows at
#: S * WIND_SPEED_PER_STRENGTH m/s along its object's +Z; a Vortex of strength S turns at
#: |S| * VORTEX_SPEED_PER_STRENGTH m/s at its core radius.
WIND_SPEED_PER_STRENGTH = 1.0
VORTEX_SPEED_PER_STRENGTH = 1.0
#: The scene keys that come from the domain object, for naming it in the engine's errors.
DOMAIN_TABLES = ("domain", "dust", "transitions", "moisture", "surface")


class ExportError(ValueError):
    """The Blender scene cannot become a scene file (one line, naming the object)."""


@dataclass
class Export:
    """An exported scene: its file, its frames, and which object each scene key came from."""

    scene_path: Path
    frames: tuple[int, int]
    objects: dict[str, str] = field(default_factory=dict)  # "emitters[0]" -> object name

    def describe(self, message: str) -> str:
        """The engine's error (``FILE: KEY: problem ...``) with the object behind KEY named."""
        def name(match):
            key = match[0]
            return f'{key} (object "{self.objects[key]}")' if key in self.objects else key

        return _KEY.sub(name, message, count=1)


#: The object-level part of a scene key, where the engine's error names it.
_KEY = re.compile(r"(?<=: )(?:(?:emitters|colliders|forces)\[\d+\]|materials\.[A-Za-z0-9_-]+"
                  r"|" + "|".join(DOMAIN_TABLES) + r")(?=[.:\[])")


def export_scene(context, domain) -> Export:
    """Write the scene file and meshes of ``domain``'s simulation into its cache folder."""
    settings = domain.simcore.domain
    first, last = settings.frame_start, settings.frame_end
    if last < first:
        raise ExportError(f'domain "{domain.name}": the end frame {last} is before the start frame {first}')
    scene = context.scene
    objects = [obj for obj in scene.objects if obj.simcore.role in ("EMITTER", "COLLIDER")]
    emitters = [obj for obj in objects if obj.simcore.role == "EMITTER"]
    colliders = [obj for obj in objects if obj.simcore.role == "COLLIDER"]
    if not emitters:
        raise ExportError("no emitter: mark an object as a simcore Emitter (Properties > Physics)")
    folder = paths.cache_folder(domain)
    result = Export(folder / cache.SCENE_NAME, (first, last), dict.fromkeys(DOMAIN_TABLES, domain.name))

    original = (scene.frame_current, scene.frame_subframe)
    try:
        motion = _sample_motion(scene, objects, first, last)
        scene.frame_set(first)
        depsgraph = context.evaluated_depsgraph_get()
        materials = {}
        emitter_tables = []
        for index, obj in enumerate(emitters):
            name = _unique(re.sub(r"[^A-Za-z0-9_-]+", "_", obj.name).strip("_") or "material", materials)
            materials[name] = _material(obj.simcore.emitter.material)
            emitter_tables.append(_emitter(obj, depsgraph, name, motion.get(obj.name),
                                           folder / MESH_FOLDER / f"emitter_{index}.obj"))
            result.objects[f"emitters[{index}]"] = obj.name
            result.objects[f"materials.{name}"] = obj.name
        collider_tables = []
        for index, obj in enumerate(colliders):
            collider_tables.append(_collider(obj, depsgraph, motion.get(obj.name),
                                             folder / MESH_FOLDER / f"collider_{index}.obj"))
            result.objects[f"colliders[{index}]"] = obj.name
        document = {
            "scene": _scene_table(scene, domain, last),
            "domain": _domain_table(domain, depsgraph),
            "solver": _solver_table(settings),
            "materials": materials,
            "emitters": emitter_tables,
            "dust": _dust_table(settings),
            "transitions": _transitions_table(settings, has_granular_emitter(scene)),
            "moisture": _moisture_table(settings, has_granular_emitter(scene)),
            "surface": _surface_table(settings, can_be_liquid(scene, settings)),
        }
        if collider_tables:
            document["colliders"] = collider_tables
        force_tables = []
        for obj in scene.objects:
            for table in _forces(obj, obj.evaluated_get(depsgraph)):
                result.objects[f"forces[{len(force_tables)}]"] = obj.name
                force_tables.append(table)
        if force_tables:
            document["forces"] = force_tables
    finally:
        scene.frame_set(original[0], subframe=original[1])
    source = bpy.path.basename(bpy.data.filepath) or "an unsaved file"
    header = (f'simcore scene exported by the Blender add-on from {source}, domain "{domain.name}".\n'
              "Edit the objects in Blender rather than this file: the next bake overwrites it.")
    _write_text(result.scene_path, toml_writer.dumps(document, header=header))
    return result


# -- tables -----------------------------------------------------------------------------------------
def _scene_table(scene, domain, frames: int) -> dict:
    gravity = tuple(scene.gravity) if scene.use_gravity else (0.0, 0.0, 0.0)
    return {"name": domain.name, "fps": scene.render.fps / scene.render.fps_base, "frames": frames,
            "gravity": list(gravity), "seed": domain.simcore.domain.seed}


def _domain_table(domain, depsgraph) -> dict:
    settings = domain.simcore.domain
    corners = _world_corners(domain.evaluated_get(depsgraph))
    return {"min": list(corners.min(axis=0)), "max": list(corners.max(axis=0)),
            "resolution": settings.resolution, "wall_friction": settings.wall_friction}


def _solver_table(settings) -> dict:
    table = {"transfer": settings.transfer.lower()}
    if settings.transfer == "FLIP":
        table["flip_blend"] = settings.flip_blend
    table.update(cfl=settings.cfl, max_substeps=settings.max_substeps, deterministic=settings.deterministic)
    return table


def _dust_table(settings) -> dict:
    """``[dust]``: the domain's cloud settings, or ``enabled = false``."""
    if not settings.use_dust:
        return {"enabled": False}
    return {"enabled": True, **{key: getattr(settings.dust, key) for key in DUST_KEYS}}


def has_granular_emitter(scene) -> bool:
    """Whether an emitter of ``scene`` has a granular material: transitions need one (the
    engine refuses enabled transitions in a scene of liquids only), so without one they are
    exported as off."""
    return any(obj.simcore.role == "EMITTER" and obj.simcore.emitter.material.kind == "GRANULAR"
               for obj in scene.objects)


def _transitions_table(settings, granular: bool) -> dict:
    """``[transitions]``: the domain's thresholds (those switched off left out), or ``enabled = false``
    when switched off or without a granular material."""
    if not (settings.use_transitions and granular):
        return {"enabled": False}
    values = settings.transitions
    table = {"enabled": True}
    table.update({key: getattr(values, key) for key, switch in OPTIONAL_THRESHOLDS if getattr(values, switch)})
    table.update({key: getattr(values, key) for key in TRANSITION_KEYS})
    table["neighbourhood"] = int(values.neighbourhood)  # an enum of "8", "27"
    return table


def _moisture_table(settings, granular: bool) -> dict:
    """``[moisture]``: the domain's moisture settings, or ``enabled = false`` when switched off
    or without a granular material (only grains turn liquid; the engine refuses moisture in a
    scene of liquids only)."""
    if not (settings.use_moisture and granular):
        return {"enabled": False}
    return {"enabled": True, **{key: getattr(settings.moisture, key) for key in MOISTURE_KEYS}}


def can_be_liquid(scene, settings) -> bool:
    """Whether some material of ``scene`` can be liquid: an emitter's material is a liquid, or
    the domain's moisture is on (wet grains turn liquid). Without one there is no surface to
    mesh, so the surface is exported as off."""
    return settings.use_moisture or any(
        obj.simcore.role == "EMITTER" and obj.simcore.emitter.material.kind == "LIQUID" for obj in scene.objects)


def _surface_table(settings, liquid: bool) -> dict:
    """``[surface]``: the liquid surface mesh's settings, or ``enabled = false`` when switched
    off or when nothing can be liquid."""
    if not (settings.use_surface and liquid):
        return {"enabled": False}
    return {"enabled": True, **{key: getattr(settings.surface, key) for key in SURFACE_KEYS}}


def _material(material) -> dict:
    """``[materials.NAME]`` of an emitter's material: angles in degrees (the engine's), a
    grain radius of 0 left out (the engine derives it from the grid)."""
    table = {}
    for key in MATERIAL_KEYS:
        spec = scene_schema.TABLES["materials"][key]
        if spec["granular"] and material.kind != "GRANULAR":
            continue
        value = getattr(material, key)
        if key == "kind":
            value = value.lower()
        elif spec["unit"] == "degrees":
            value = math.degrees(value)
        if value or key != "grain_radius":
            table[key] = value
    return table


def _emitter(obj, depsgraph, material: str, poses: list[tuple[int, object]] | None, mesh_path: Path) -> dict:
    settings = obj.simcore.emitter
    table = {"material": material, **_shape(obj, depsgraph, settings.shape, poses, mesh_path)}
    table["velocity"] = list(settings.velocity)
    if settings.use_moisture:
        table["moisture"] = settings.moisture
    table["start_frame"] = settings.start_frame
    if settings.behavior == "CONTINUOUS":
        if settings.end_frame <= settings.start_frame:
            raise ExportError(f'emitter "{obj.name}": a continuous emission needs an end frame after its start '
                              f"frame {settings.start_frame}; got {settings.end_frame}")
        table["end_frame"] = settings.end_frame
    return table


def _collider(obj, depsgraph, poses: list[tuple[int, object]] | None, mesh_path: Path) -> dict:
    settings = obj.simcore.collider
    table = _shape(obj, depsgraph, settings.shape, poses, mesh_path)
    table["friction"] = settings.friction
    return table


# -- forces -----------------------------------------------------------------------------------------
def _forces(obj, evaluated) -> list[dict]:
    """The ``[[forces]]`` tables of ``obj``: its Wind or Vortex field, and its explosion if it
    is an Empty marked as one."""
    settings = obj.simcore.force
    tables = []
    kind = field_kind(obj)
    if kind is not None and settings.export:
        tables.append(FIELD_FORCES[kind](obj, evaluated, obj.field.strength, settings))
    if obj.type == "EMPTY" and settings.explosion:
        tables.append(_explosion(obj, evaluated, settings))
    return tables


def _wind(obj, evaluated, strength: float, settings) -> dict:
    """A Wind field: a uniform air velocity along the object's +Z, its strength in m/s."""
    velocity = _z_axis(obj, evaluated) * strength * WIND_SPEED_PER_STRENGTH
    return {"kind": "wind", "velocity": _floats(velocity), **_timing(settings)}


def _vortex(obj, evaluated, strength: float, settings) -> dict:
    """A Vortex field: turning about the object's +Z axis through its origin, counter-clockwise
    seen from the tip of +Z for a positive strength (as Blender's field turns). A negative
    strength turns the other way: the axis is flipped, and with it the updraft's sign, so the
    updraft still points along the object's +Z."""
    sign = 1.0 if strength >= 0 else -1.0
    return {"kind": "vortex", "center": _location(evaluated), "axis": _floats(sign * _z_axis(obj, evaluated)),
            "speed": abs(strength) * VORTEX_SPEED_PER_STRENGTH, "radius": settings.radius,
            "updraft": sign * settings.updraft, "inflow": settings.inflow, **_timing(settings)}


FIELD_FORCES = {"WIND": _wind, "VORTEX": _vortex}
SPEED_PER_STRENGTH = {"WIND": WIND_SPEED_PER_STRENGTH, "VORTEX": VORTEX_SPEED_PER_STRENGTH}


def field_kind(obj) -> str | None:
    """``"WIND"`` or ``"VORTEX"`` for an object with such a force field, else None."""
    field = getattr(obj, "field", None)
    return field.type if field is not None and field.type in FIELD_FORCES else None


def describe_field(obj) -> str:
    """What the object's field exports as, for the panel: "Wind 2 m/s along +Z"."""
    kind = field_kind(obj)
    speed = obj.field.strength * SPEED_PER_STRENGTH[kind]
    if kind == "WIND":
        return f"Wind {speed:.3g} m/s along the object's +Z"
    turn = "counter-clockwise" if speed >= 0 else "clockwise"
    return f"Vortex {abs(speed):.3g} m/s {turn} about +Z"


def explosion_radius(obj) -> float:
    """An explosion Empty's reach: its display size times its largest scale."""
    return obj.empty_display_size * max(abs(s) for s in obj.matrix_world.to_scale())


def _explosion(obj, evaluated, settings) -> dict:
    """An explosion Empty: at its location, as far as its (scaled) display size reaches."""
    radius = explosion_radius(evaluated)
    if radius <= 0.0:
        raise ExportError(f'explosion "{obj.name}": its size is 0; give the Empty a size (its blast radius)')
    return {"kind": "explosion", "center": _location(evaluated), "frame": settings.frame,
            "strength": settings.strength, "radius": radius}


def _timing(settings) -> dict:
    """A wind's or vortex's frames (left out: the whole bake) and particle drag."""
    table = {"particle_drag": settings.particle_drag}
    if settings.use_frame_range:
        table = {"start_frame": settings.start_frame, "end_frame": settings.end_frame, **table}
    return table


def _location(evaluated) -> list[float]:
    return _floats(evaluated.matrix_world.translation)


def _floats(vector) -> list[float]:
    """A vector (numpy or mathutils) as Python floats, which the TOML writer takes."""
    return [float(v) for v in vector]


def _z_axis(obj, evaluated) -> np.ndarray:
    """The object's local +Z in world space, unit length."""
    axis = np.array(evaluated.matrix_world)[:3, 2]
    length = float(np.linalg.norm(axis))
    if length <= 1e-12:
        raise ExportError(f'force field "{obj.name}": a zero scale leaves it no direction; apply the scale')
    return axis / length


# -- shapes -----------------------------------------------------------------------------------------
def _shape(obj, depsgraph, shape: str, poses: list[tuple[int, object]] | None, mesh_path: Path) -> dict:
    """An emitter's or collider's shape: static where it is now (``poses`` None), or moving:
    the shape in its own frame, posed by a keyframe per sampled frame."""
    if poses is None:
        return _static_shape(obj, depsgraph, shape, mesh_path)
    table = _local_shape(obj, depsgraph, shape, mesh_path)
    keys, euler = [], None
    for frame, matrix in poses:
        pose, euler = _pose(obj, matrix, euler)
        keys.append({"frame": frame, **pose})
    table.update({key: keys[0][key] for key in ("location", "rotation_euler", "scale")})
    table["keyframes"] = keys
    return table


def _static_shape(obj, depsgraph, shape: str, mesh_path: Path) -> dict:
    """The shape where it is now: a world-space mesh, or a box or sphere with its transform."""
    evaluated = obj.evaluated_get(depsgraph)
    if shape == "MESH":
        vertices, triangles = _triangles(obj, evaluated)
        matrix = np.array(evaluated.matrix_world)
        _write_obj(mesh_path, vertices @ matrix[:3, :3].T + matrix[:3, 3], triangles)
        return {"shape": "mesh", "path": f"{MESH_FOLDER}/{mesh_path.name}"}
    pose, _ = _pose(obj, evaluated.matrix_world, None)
    return {**_local_shape(obj, depsgraph, shape, mesh_path), **pose}


def _local_shape(obj, depsgraph, shape: str, mesh_path: Path) -> dict:
    """The shape in the object's own frame (its transform not applied)."""
    evaluated = obj.evaluated_get(depsgraph)
    if shape == "MESH":
        _write_obj(mesh_path, *_triangles(obj, evaluated))
        return {"shape": "mesh", "path": f"{MESH_FOLDER}/{mesh_path.name}"}
    corners = np.array([tuple(corner) for corner in evaluated.bound_box])
    low, high = corners.min(axis=0), corners.max(axis=0)
    if np.any(high - low <= 0.0):
        raise ExportError(f'"{obj.name}": its bounding box is flat; use a solid object or the Mesh shape')
    if shape == "BOX":
        return {"shape": "box", "min": list(low), "max": list(high)}
    return {"shape": "sphere", "center": list((low + high) / 2), "radius": float((high - low).max() / 2)}


def _pose(obj, matrix, previous_euler) -> tuple[dict, object]:
    """``matrix`` as the scene format's location, XYZ Euler rotation and scale; each Euler is
    chosen closest to the previous one, so that interpolating two keys never spins around."""
    location, rotation, scale = matrix.decompose()
    if min(scale) <= 1e-9:
        raise ExportError(f'"{obj.name}": a mirrored or zero scale {tuple(round(s, 4) for s in scale)} cannot '
                          "be a simcore transform; apply the scale (Ctrl+A)")
    euler = rotation.to_euler("XYZ", previous_euler) if previous_euler is not None else rotation.to_euler("XYZ")
    return {"location": list(location), "rotation_euler": list(euler), "scale": list(scale)}, euler


def _triangles(obj, evaluated) -> tuple[np.ndarray, np.ndarray]:
    """The evaluated object's vertices (local space) and triangles."""
    mesh = evaluated.to_mesh()
    try:
        mesh.calc_loop_triangles()
        vertices = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", vertices)
        triangles = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", triangles)
    finally:
        evaluated.to_mesh_clear()
    if not len(triangles):
        raise ExportError(f'"{obj.name}" has no faces: a mesh shape must be a closed surface')
    return vertices.reshape(-1, 3), triangles.reshape(-1, 3)


def _world_corners(evaluated) -> np.ndarray:
    matrix = np.array(evaluated.matrix_world)
    corners = np.array([tuple(corner) for corner in evaluated.bound_box])
    return corners @ matrix[:3, :3].T + matrix[:3, 3]


# -- motion -----------------------------------------------------------------------------------------
def _sample_motion(scene, objects, first: int, last: int) -> dict[str, list]:
    """``{name: [(frame, world matrix), ...]}`` for the emitters and colliders that move during
    the bake."""
    candidates = [obj for obj in objects if may_move(obj)]
    if not candidates:
        return {}
    samples = {obj.name: [] for obj in candidates}
    for frame in range(first, last + 1):
        scene.frame_set(frame)
        for obj in candidates:
            samples[obj.name].append((frame, obj.matrix_world.copy()))
    return {name: poses for name, poses in samples.items()
            if any(_differs(matrix, poses[0][1]) for _, matrix in poses)}


def may_move(obj) -> bool:
    """Whether anything could animate ``obj``'s transform: an action or drivers, or
    constraints, on it or on a parent."""
    while obj is not None:
        if obj.animation_data is not None or len(obj.constraints):
            return True
        obj = obj.parent
    return False


def _differs(a, b) -> bool:
    return any(abs(x - y) > 1e-7 for row_a, row_b in zip(a, b) for x, y in zip(row_a, row_b))


# -- files ------------------------------------------------------------------------------------------
def _unique(name: str, taken) -> str:
    candidate, number = name, 1
    while candidate in taken:
        number += 1
        candidate = f"{name}_{number}"
    return candidate


def _write_obj(path: Path, vertices: np.ndarray, triangles: np.ndarray) -> None:
    text = io.StringIO()
    text.write("# simcore collider/emitter mesh exported by the Blender add-on (meters, Z up)\n")
    np.savetxt(text, vertices, fmt="v %.7g %.7g %.7g")
    np.savetxt(text, triangles + 1, fmt="f %d %d %d")
    _write_text(path, text.getvalue())


def _write_text(path: Path, text: str) -> None:
    """Write through a temporary file, so a crash never leaves a half-written scene."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(text, encoding="utf-8")
    os.replace(temporary, path)

