"""The stage a cached bake is rendered on, shared by ``render_preview.py`` and ``render_gallery.py``.

Blender-side code (bpy as a module): the cache's manifest read with ``json``, the scene file
with ``tomllib``; it never imports simcore or taichi. What both renderers need besides the
cache's own layers:

* the manifest and the domain's bounds (:func:`read_manifest`, :func:`domain_bounds`);
* the scene file's ``[[colliders]]`` as solid grey objects posed at the rendered frame
  (:func:`read_scene`, :func:`read_colliders`, :func:`add_colliders`);
* a floor at the domain's bottom, the domain box as a thin wireframe, a sun and a sky
  (:func:`build_stage`);
* a camera, aimed at a point or framing the domain in a 3/4 view from -Y
  (:func:`add_camera`, :func:`framing_view`);
* Cycles on the CPU writing a PNG (:func:`configure_render`).

Problems with the cache are :class:`RenderError` (one line); a collider or scene file that
cannot be drawn only warns, prefixed with the running script's name.
"""

from __future__ import annotations

import json
import math
import sys
import tomllib
from pathlib import Path

FORMAT_NAME = "simcore-cache"
COLLIDER_GREY = (0.42, 0.42, 0.42)
FLOOR_COLOUR = (0.55, 0.52, 0.48)
SKY_COLOUR = (0.62, 0.72, 0.85, 1.0)
CUBE_FACES = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
TRANSFORM = (("location", (0.0, 0.0, 0.0)), ("rotation_euler", (0.0, 0.0, 0.0)), ("scale", (1.0, 1.0, 1.0)))
SENSOR_WIDTH = 36.0  # mm, Blender's default camera sensor
# Blender's importers, told not to convert axes: the scene's mesh coordinates are used as-is
MESH_IMPORTERS = {
    ".obj": ("obj_import", {"forward_axis": "Y", "up_axis": "Z", "use_split_objects": False}),
    ".ply": ("ply_import", {"forward_axis": "Y", "up_axis": "Z"}),
    ".stl": ("stl_import", {"forward_axis": "Y", "up_axis": "Z"}),
}


class RenderError(Exception):
    """A cache or frame that cannot be rendered (reported in one line)."""


def warn(message: str) -> None:
    """A warning on stderr, prefixed with the running script's name (``render_preview: warning: ...``)."""
    print(f"{Path(sys.argv[0]).stem or 'render'}: warning: {message}", file=sys.stderr)


# --- the cache and the scene file ---------------------------------------------------------


def read_manifest(cache_dir: Path) -> dict:
    """The cache's ``manifest.json``; RenderError when it is missing or not a simcore manifest."""
    manifest_path = cache_dir / "manifest.json"
    if not manifest_path.is_file():
        raise RenderError(f"no simcore cache at {cache_dir} ({manifest_path.name} not found)")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RenderError(f"{manifest_path} is not valid JSON: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise RenderError(f"{manifest_path} is not a {FORMAT_NAME} manifest")
    return manifest


def domain_bounds(manifest: dict) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The domain's ``(min, max)`` corners from the manifest."""
    try:
        low = tuple(float(v) for v in manifest["domain"]["min"])
        high = tuple(float(v) for v in manifest["domain"]["max"])
    except (KeyError, TypeError, ValueError):
        raise RenderError("the manifest lacks domain.min / domain.max") from None
    if len(low) != 3 or len(high) != 3 or any(h <= l for l, h in zip(low, high)):
        raise RenderError(f"bad domain bounds in the manifest: {low} .. {high}")
    return low, high


def read_scene(manifest: dict) -> tuple[dict, Path] | str:
    """The manifest's scene file as a table, and its path; or why it cannot be read."""
    try:
        path = Path(manifest["scene"]["path"])
    except (KeyError, TypeError):
        return "the manifest names no scene file (scene.path)"
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle), path
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc).splitlines()[0]
        return f"cannot read the scene file {path} ({reason})"


def read_colliders(scene: tuple[dict, Path] | str) -> tuple[list[dict], Path]:
    """The ``[[colliders]]`` tables of the scene (read_scene) and the scene file's folder.

    Warns and returns no colliders when the scene file is not named, missing or unreadable.
    """
    if isinstance(scene, str):
        warn(f"{scene}; drawing no colliders")
        return [], Path()
    table, path = scene
    colliders = table.get("colliders", [])
    if not isinstance(colliders, list) or not all(isinstance(c, dict) for c in colliders):
        warn(f"{path}: colliders is not an array of tables; drawing no colliders")
        return [], Path()
    return colliders, path.parent


def collider_pose(collider: dict, frame: float) -> list[tuple[float, ...]]:
    """``[location, rotation_euler, scale]`` of ``collider`` at ``frame``.

    Keyframes are interpolated linearly and held before the first and after the last; a key
    without a transform key takes the collider's own.
    """
    own = [tuple(float(v) for v in collider.get(key, default)) for key, default in TRANSFORM]
    names = [key for key, _ in TRANSFORM]
    keys = [(float(k["frame"]), [tuple(float(v) for v in k.get(key, base)) for key, base in zip(names, own)])
            for k in collider.get("keyframes", [])]
    if not keys:
        return own
    if frame <= keys[0][0]:
        return keys[0][1]
    for (f0, pose0), (f1, pose1) in zip(keys, keys[1:]):
        if frame <= f1:
            t = (frame - f0) / (f1 - f0)
            return [tuple(a + t * (b - a) for a, b in zip(v0, v1)) for v0, v1 in zip(pose0, pose1)]
    return keys[-1][1]


# --- objects --------------------------------------------------------------------------------


def plain_material(bpy, name: str, color):
    """A plain diffuse material of ``color``."""
    mat = bpy.data.materials.new(name)
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*color, 1.0)
    return mat


def link_mesh(bpy, name: str, mesh, material):
    """Link a new object of ``mesh``, with ``material``, into the scene."""
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def add_object(bpy, name: str, vertices, faces, color, edges=()):
    """Link a new mesh object with a plain diffuse material of ``color``."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices, list(edges), faces)
    return link_mesh(bpy, name, mesh, plain_material(bpy, name, color))


def box_corners(low, high) -> list[tuple[float, float, float]]:
    """The 8 corners of an axis-aligned box, in the order CUBE_FACES expects."""
    return [(x, y, z) for z in (low[2], high[2]) for y in (low[1], high[1]) for x in (low[0], high[0])]


def build_stage(bpy, low, high, floor: bool = True, box: bool = True, floor_colour=FLOOR_COLOUR) -> None:
    """A floor of ``floor_colour`` at the domain bottom (``floor``), the domain box as a thin
    wireframe (``box``), a sun and a sky."""
    size = max(h - l for l, h in zip(low, high))
    (x0, y0, z0), (x1, y1, _) = low, high
    pad = 2.0 * size
    if floor:
        add_object(bpy, "floor", [(x0 - pad, y0 - pad, z0), (x1 + pad, y0 - pad, z0),
                                  (x1 + pad, y1 + pad, z0), (x0 - pad, y1 + pad, z0)],
                   [(0, 1, 2, 3)], floor_colour)
    if box:
        wireframe = add_object(bpy, "domain", box_corners(low, high), CUBE_FACES, (0.08, 0.08, 0.08))
        wire = wireframe.modifiers.new("wire", "WIREFRAME")
        wire.thickness = 0.004 * size
        wire.use_even_offset = False
    sun_data = bpy.data.lights.new("sun", "SUN")
    sun_data.energy = 3.5
    sun_data.angle = math.radians(5.0)
    sun = bpy.data.objects.new("sun", sun_data)
    sun.rotation_euler = (math.radians(40.0), math.radians(10.0), math.radians(-30.0))
    bpy.context.scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("simcore_world")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = SKY_COLOUR
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    bpy.context.scene.world = world


def box_mesh(bpy, name: str, collider: dict):
    """A box collider's cube, from its ``min``/``max`` corners."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(box_corners(collider["min"], collider["max"]), [], CUBE_FACES)
    return mesh


def sphere_mesh(bpy, name: str, collider: dict):
    """A sphere collider as a smooth-shaded UV sphere of its ``center`` and ``radius``."""
    import bmesh
    from mathutils import Matrix

    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=48, v_segments=24, radius=float(collider["radius"]),
                              matrix=Matrix.Translation(collider["center"]))
    mesh = bpy.data.meshes.new(name)
    bm.to_mesh(mesh)
    bm.free()
    mesh.shade_smooth()
    return mesh


def import_mesh(bpy, name: str, path: Path):
    """Import an OBJ/PLY/STL file with Blender's importer, coordinates unchanged; return its mesh."""
    if path.suffix.lower() not in MESH_IMPORTERS:
        raise ValueError(f"{path.name}: not an .obj, .ply or .stl file")
    if not path.is_file():
        raise ValueError(f"{path} not found")
    operator, options = MESH_IMPORTERS[path.suffix.lower()]
    try:
        getattr(bpy.ops.wm, operator)(filepath=str(path), **options)
    except RuntimeError as exc:
        raise ValueError(f"Blender cannot import {path}: {str(exc).strip().splitlines()[-1]}") from None
    imported = bpy.context.selected_objects
    if len(imported) != 1 or imported[0].type != "MESH":
        raise ValueError(f"{path} did not import as one mesh")
    mesh = imported[0].data
    bpy.data.objects.remove(imported[0])
    mesh.name = name
    mesh.materials.clear()
    return mesh


def collider_mesh(bpy, name: str, collider: dict, scene_dir: Path):
    """The collider's shape as a mesh in its local frame."""
    shape = collider.get("shape")
    if shape == "box":
        return box_mesh(bpy, name, collider)
    if shape == "sphere":
        return sphere_mesh(bpy, name, collider)
    if shape == "mesh":
        return import_mesh(bpy, name, scene_dir / collider["path"])
    raise ValueError(f"unknown shape {shape!r}")


def add_colliders(bpy, colliders: list[dict], scene_dir: Path, frame: float) -> list:
    """One solid grey object per collider, posed at ``frame``; a broken entry is skipped with a
    warning. Returns ``[(object, collider table)]`` (:func:`pose_colliders` moves them)."""
    material = plain_material(bpy, "simcore_collider", COLLIDER_GREY)
    drawn = []
    for index, collider in enumerate(colliders):
        name = f"collider_{index}"
        try:
            pose = collider_pose(collider, frame)
            mesh = collider_mesh(bpy, name, collider, scene_dir)
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            warn(f"colliders[{index}] not drawn: {'missing key ' if isinstance(exc, KeyError) else ''}{exc}")
            continue
        obj = link_mesh(bpy, name, mesh, material)
        obj.location, obj.rotation_euler, obj.scale = pose
        drawn.append((obj, collider))
    return drawn


def pose_colliders(drawn: list, frame: float) -> None:
    """Move the colliders of :func:`add_colliders` to where they are at ``frame``."""
    for obj, collider in drawn:
        obj.location, obj.rotation_euler, obj.scale = collider_pose(collider, frame)


# --- camera and render ----------------------------------------------------------------------


def framing_view(low, high, aspect: float, lens: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(location, target)`` of a camera of ``lens`` (mm) that frames the domain box from -Y in a
    3/4 view, +Z up, aimed at its centre, for an image of ``aspect`` (width / height)."""
    centre = [(l + h) / 2 for l, h in zip(low, high)]
    radius = math.dist(low, high) / 2
    direction = (math.sin(math.radians(35)), -math.cos(math.radians(35)), 0.6)
    norm = math.hypot(*direction)
    # the sensor's width spans the longer image side; fit the domain's sphere in the shorter one
    half_fov = math.atan(SENSOR_WIDTH / 2 / lens / max(aspect, 1 / aspect))
    distance = 1.05 * radius / math.sin(half_fov)
    return tuple(c + d / norm * distance for c, d in zip(centre, direction)), tuple(centre)


def add_camera(bpy, location, target, lens: float):
    """The scene's camera at ``location`` looking at ``target``, +Z up, with a ``lens`` (mm)."""
    from mathutils import Vector

    cam_data = bpy.data.cameras.new("camera")
    cam_data.lens = lens
    cam_data.sensor_width = SENSOR_WIDTH
    cam_data.sensor_fit = "AUTO"
    cam_data.clip_end = max(100.0, 4 * (Vector(target) - Vector(location)).length)
    cam = bpy.data.objects.new("camera", cam_data)
    cam.location = location
    cam.rotation_euler = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    bpy.context.scene.collection.objects.link(cam)
    bpy.context.scene.camera = cam
    return cam


def configure_render(bpy, output: Path, resolution: tuple[int, int], samples: int) -> None:
    """Cycles on the CPU, few samples, OIDN denoising where this build has it, PNG out."""
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.max_bounces = 4
    scene.cycles.volume_bounces = 4  # multiple scattering lights thick dust (costs nothing without volumes)
    try:
        import _cycles

        scene.cycles.use_denoising = bool(getattr(_cycles, "with_openimagedenoise", False))
    except ImportError:
        scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.render.image_settings.color_depth = "8"
    scene.render.filepath = str(output)
