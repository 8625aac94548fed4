"""Render one cached frame of a simcore bake to a PNG with Blender (bpy) and Cycles on the CPU.

    python scenes/render_preview.py CACHE_DIR --frame N --output out.png \
        [--resolution 640x360] [--samples 16] [--dust-density 100] [--no-colliders] \
        [--save-blend scene.blend]

The particles of ``particles/particles_NNNN.ply`` become spheres of their ``radius``
attribute (Geometry Nodes point cloud), sand-coloured (granular) or water-blue (liquid),
brightening with speed, above a floor at the domain's bottom and inside the domain's
wireframe box, seen in a 3/4 view from -Y.
When the manifest lists the ``liquid`` layer, the frame's ``liquid/liquid_NNNN.ply`` surface
mesh is drawn in glossy water blue (mud brown when the scene has ``[moisture]`` on) and the
liquid particles are left out (the mesh is them).
When the manifest lists the ``dust`` layer, the frame's ``dust/dust_NNNN.vdb`` becomes a
Volume object shaded by a tan Principled Volume reading the grid ``density`` (kg/m^3). Its
Density input, the grid's multiplier, is ``--dust-density`` (default 100, in m^2/kg: extinction
per meter per kg/m^3 of dust, about that of 10 micron mineral dust), so a cloud of 0.01 kg/m^3
is roughly one optical depth per meter. A listed layer whose file is missing only warns.
The ``[[colliders]]`` of the scene file named in the manifest are drawn as solid grey
objects, posed at the rendered frame (a missing or unreadable scene file only warns).
Blender-side code: reads the manifest with ``json`` and the scene with ``tomllib``, and
never imports simcore or taichi.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import tomllib
from pathlib import Path

FORMAT_NAME = "simcore-cache"
PARTICLE_PATTERN = "particles/particles_{frame:04d}.ply"
DUST_COLOUR = (0.9, 0.7, 0.42, 1.0)  # tan: the scattering colour of the cloud
#: Principled Volume "Absorption Color": absorbs 1 - sqrt(0.5) = 29 % of what the colour does not
#: scatter, so the dust is a bright, warm scatterer (single-scattering albedo ~0.97 R, 0.89 G, 0.71 B).
DUST_ABSORPTION = (0.5, 0.5, 0.5, 1.0)
#: Default Principled Volume Density for the dust: the cloud's mass extinction coefficient,
#: m^2/kg. Mineral dust of grains d = 10 micron (rho_p = 2650 kg/m^3, extinction efficiency
#: Q = 2) has 3 Q / (2 rho_p d) = 113 m^2/kg; finer dust has more.
DUST_DENSITY_SCALE = 100.0
COLLIDER_GREY = (0.42, 0.42, 0.42)
LIQUID_COLOUR = (0.1, 0.35, 0.75, 1.0)  # the liquid surface: water blue
MUD_COLOUR = (0.22, 0.13, 0.06, 1.0)  # ... or mud brown, when the scene's liquid is wet grains ([moisture] on)
CUBE_FACES = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
TRANSFORM = (("location", (0.0, 0.0, 0.0)), ("rotation_euler", (0.0, 0.0, 0.0)), ("scale", (1.0, 1.0, 1.0)))
# Blender's importers, told not to convert axes: the scene's mesh coordinates are used as-is
MESH_IMPORTERS = {
    ".obj": ("obj_import", {"forward_axis": "Y", "up_axis": "Z", "use_split_objects": False}),
    ".ply": ("ply_import", {"forward_axis": "Y", "up_axis": "Z"}),
    ".stl": ("stl_import", {"forward_axis": "Y", "up_axis": "Z"}),
}


class PreviewError(Exception):
    """A cache or frame that cannot be previewed (reported in one line)."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cache_dir", type=Path, help="bake folder holding manifest.json")
    parser.add_argument("--frame", type=int, help="scene frame (default: the last complete one)")
    parser.add_argument("--output", type=Path, required=True, help="PNG file to write")
    parser.add_argument("--resolution", default="640x360", type=_resolution, help="WIDTHxHEIGHT")
    parser.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel")
    parser.add_argument("--dust-density", type=float, default=DUST_DENSITY_SCALE, metavar="SCALE",
                        help="the dust volume's density multiplier: extinction per meter per kg/m^3 "
                             f"(default {DUST_DENSITY_SCALE:g})")
    parser.add_argument("--no-colliders", action="store_true", help="do not draw the scene's colliders")
    parser.add_argument("--save-blend", type=Path, metavar="PATH", help="also save the set-up scene as a .blend")
    args = parser.parse_args(argv)
    if args.samples < 1:
        parser.error("--samples must be at least 1")
    if not args.dust_density >= 0:
        parser.error("--dust-density must be 0 or more")
    return args


def _resolution(text: str) -> tuple[int, int]:
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if width < 1 or height < 1:
        raise argparse.ArgumentTypeError(f"resolution must be positive, got {text!r}")
    return width, height


def locate_frame(cache_dir: Path, frame: int | None) -> tuple[dict, int, Path]:
    """Read the manifest and return ``(manifest, frame, particle file)``; raise PreviewError."""
    manifest_path = cache_dir / "manifest.json"
    if not manifest_path.is_file():
        raise PreviewError(f"no simcore cache at {cache_dir} ({manifest_path.name} not found)")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PreviewError(f"{manifest_path} is not valid JSON: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise PreviewError(f"{manifest_path} is not a {FORMAT_NAME} manifest")
    if frame is None:
        frame = manifest.get("last_frame")
        if frame is None:
            raise PreviewError(f"the cache at {cache_dir} has no complete frame yet")
    pattern = manifest.get("layers", {}).get("particles", PARTICLE_PATTERN)
    path = cache_dir / pattern.format(frame=frame)
    if not path.is_file():
        done = manifest.get("frame_start"), manifest.get("last_frame")
        raise PreviewError(f"frame {frame} is not in the cache ({path} not found; "
                           f"frames {done[0]}..{done[1]} baked)")
    return manifest, frame, path


def locate_layer(cache_dir: Path, manifest: dict, layer: str, frame: int) -> Path | None:
    """The frame's file of ``layer`` (``dust``, ``liquid``) when the manifest lists the layer;
    None (with a warning when the layer is listed but the file is missing) otherwise."""
    pattern = manifest.get("layers", {}).get(layer)
    if not isinstance(pattern, str):
        return None
    path = cache_dir / pattern.format(frame=frame)
    if not path.is_file():
        warn(f"the cache lists a {layer} layer but {path} is missing; drawing no {layer}")
        return None
    return path


def domain_bounds(manifest: dict) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The domain's ``(min, max)`` corners from the manifest."""
    try:
        low = tuple(float(v) for v in manifest["domain"]["min"])
        high = tuple(float(v) for v in manifest["domain"]["max"])
    except (KeyError, TypeError, ValueError):
        raise PreviewError("the manifest lacks domain.min / domain.max") from None
    if len(low) != 3 or len(high) != 3 or any(h <= l for l, h in zip(low, high)):
        raise PreviewError(f"bad domain bounds in the manifest: {low} .. {high}")
    return low, high


def warn(message: str) -> None:
    print(f"render_preview: warning: {message}", file=sys.stderr)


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


# --- Blender scene --------------------------------------------------------------------------


def has_no_vertices(path: Path) -> bool:
    """Blender's PLY importer refuses files without vertices: read the header first."""
    with open(path, "rb") as handle:
        return b"\nelement vertex 0\n" in handle.read(4096).split(b"end_header")[0]


def import_particles(bpy, path: Path):
    """Import the PLY with Blender's importer; add a normalised ``speed`` attribute and the
    ``phase`` as a float ``phase_value`` (for the shader)."""
    import numpy as np

    if has_no_vertices(path):
        return bpy.data.objects.new("particles", bpy.data.meshes.new("particles"))
    try:
        bpy.ops.wm.ply_import(filepath=str(path), import_attributes=True)
    except RuntimeError as exc:
        raise PreviewError(f"Blender cannot import {path}: {str(exc).strip().splitlines()[-1]}") from None
    obj = bpy.context.selected_objects[0]
    mesh = obj.data
    count = len(mesh.vertices)
    velocity = np.zeros((3, count), dtype=np.float32)
    for axis, name in enumerate(("vx", "vy", "vz")):
        if name in mesh.attributes:
            mesh.attributes[name].data.foreach_get("value", velocity[axis])
    speed = np.linalg.norm(velocity, axis=0)
    top = float(speed.max()) if count else 0.0
    mesh.attributes.new("speed", "FLOAT", "POINT").data.foreach_set(
        "value", speed / top if top > 0 else speed
    )
    # The shader reads float attributes: the phase (uint8 in the file) as one.
    phase = np.zeros(count, dtype=np.float32)
    if "phase" in mesh.attributes:
        values = np.zeros(count, dtype=np.int32 if mesh.attributes["phase"].data_type == "INT" else np.float32)
        mesh.attributes["phase"].data.foreach_get("value", values)
        phase[:] = values
    mesh.attributes.new("phase_value", "FLOAT", "POINT").data.foreach_set("value", phase)
    if "radius" not in mesh.attributes:
        raise PreviewError(f"{path} has no 'radius' vertex property")
    return obj


PHASE_COLOURS = {  # the cache's phase: (slow, fast) colours, lighter with speed
    0: ((0.30, 0.15, 0.04, 1.0), (0.80, 0.52, 0.20, 1.0)),  # granular: sand
    2: ((0.005, 0.05, 0.35, 1.0), (0.2, 0.6, 1.0, 1.0)),  # liquid: water blue
}


def particle_material(bpy):
    """Sand-coloured granular particles and water-blue liquid ones (the ``phase``
    attribute), lighter where the ``speed`` attribute (0..1) is higher."""
    mat = bpy.data.materials.new("simcore_particles")
    tree = mat.node_tree
    bsdf = tree.nodes["Principled BSDF"]
    bsdf.inputs["Roughness"].default_value = 0.35
    speed = tree.nodes.new("ShaderNodeAttribute")
    speed.attribute_name = "speed"
    phase = tree.nodes.new("ShaderNodeAttribute")
    phase.attribute_name = "phase_value"
    is_liquid = tree.nodes.new("ShaderNodeMath")
    is_liquid.operation = "GREATER_THAN"
    is_liquid.inputs[1].default_value = 1.5
    tree.links.new(phase.outputs["Fac"], is_liquid.inputs[0])
    ramps = []
    for kind in (0, 2):
        ramp = tree.nodes.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color, ramp.color_ramp.elements[1].color = PHASE_COLOURS[kind]
        tree.links.new(speed.outputs["Fac"], ramp.inputs["Fac"])
        ramps.append(ramp)
    mix = tree.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    socket = {s.identifier: s for s in (*mix.inputs, *mix.outputs)}  # names repeat per data type
    tree.links.new(is_liquid.outputs["Value"], socket["Factor_Float"])
    tree.links.new(ramps[0].outputs["Color"], socket["A_Color"])
    tree.links.new(ramps[1].outputs["Color"], socket["B_Color"])
    tree.links.new(socket["Result_Color"], bsdf.inputs["Base Color"])
    return mat


def points_modifier(bpy, obj, material, hide_liquid: bool = False) -> None:
    """Geometry Nodes: Mesh to Points with the ``radius`` attribute, then Set Material; with
    ``hide_liquid`` the liquid particles (phase 2) are left out: their surface mesh shows them."""
    group = bpy.data.node_groups.new("simcore_points", "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    group_in = nodes.new("NodeGroupInput")
    group_out = nodes.new("NodeGroupOutput")
    radius = nodes.new("GeometryNodeInputNamedAttribute")
    radius.data_type = "FLOAT"
    radius.inputs["Name"].default_value = "radius"
    to_points = nodes.new("GeometryNodeMeshToPoints")
    set_material = nodes.new("GeometryNodeSetMaterial")
    set_material.inputs["Material"].default_value = material
    source = group_in.outputs[0]
    if hide_liquid:
        phase = nodes.new("GeometryNodeInputNamedAttribute")
        phase.data_type = "FLOAT"
        phase.inputs["Name"].default_value = "phase_value"
        liquid = nodes.new("FunctionNodeCompare")
        liquid.operation = "GREATER_THAN"
        liquid.inputs["B"].default_value = 1.5
        delete = nodes.new("GeometryNodeDeleteGeometry")
        delete.domain = "POINT"
        links.new(phase.outputs["Attribute"], liquid.inputs["A"])
        links.new(source, delete.inputs["Geometry"])
        links.new(liquid.outputs["Result"], delete.inputs["Selection"])
        source = delete.outputs["Geometry"]
    links.new(source, to_points.inputs["Mesh"])
    links.new(radius.outputs["Attribute"], to_points.inputs["Radius"])
    links.new(to_points.outputs["Points"], set_material.inputs["Geometry"])
    links.new(set_material.outputs["Geometry"], group_out.inputs[0])
    obj.modifiers.new("simcore_points", "NODES").node_group = group


def add_dust(bpy, path: Path, density_scale: float):
    """The dust cloud: a Volume object reading ``path``, whose grids are already in world
    space (docs/cache-format.md), with a tan Principled Volume reading the grid ``density``."""
    volume = bpy.data.volumes.new("dust")
    volume.filepath = str(path)
    if not volume.grids.load():
        raise PreviewError(f"Blender cannot read {path}: {volume.grids.error_message}")
    if "density" not in volume.grids:
        raise PreviewError(f"{path} has no 'density' grid (grids: {', '.join(g.name for g in volume.grids)})")
    mat = bpy.data.materials.new("simcore_dust")
    nodes = mat.node_tree.nodes
    nodes.remove(nodes["Principled BSDF"])
    shader = nodes.new("ShaderNodeVolumePrincipled")
    shader.inputs["Color"].default_value = DUST_COLOUR
    shader.inputs["Density"].default_value = density_scale
    shader.inputs["Density Attribute"].default_value = "density"
    shader.inputs["Absorption Color"].default_value = DUST_ABSORPTION
    mat.node_tree.links.new(shader.outputs["Volume"], nodes["Material Output"].inputs["Volume"])
    volume.materials.append(mat)
    obj = bpy.data.objects.new("dust", volume)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def moisture_on(scene: tuple[dict, Path] | str) -> bool:
    """Does the scene (read_scene) have ``[moisture]`` on, so that its liquid is mud, not water?"""
    table = scene[0].get("moisture") if not isinstance(scene, str) else None
    return isinstance(table, dict) and table.get("enabled", True) is not False


def add_liquid(bpy, path: Path, colour):
    """The liquid's surface mesh (world coordinates, docs/cache-format.md) with a glossy,
    slightly translucent material of ``colour``; None for a frame without liquid."""
    if has_no_vertices(path):
        return None
    try:
        bpy.ops.wm.ply_import(filepath=str(path), forward_axis="Y", up_axis="Z")
    except RuntimeError as exc:
        raise PreviewError(f"Blender cannot import {path}: {str(exc).strip().splitlines()[-1]}") from None
    obj = bpy.context.selected_objects[0]
    obj.name = "liquid"
    mat = bpy.data.materials.new("simcore_liquid")
    shader = mat.node_tree.nodes["Principled BSDF"]
    shader.inputs["Base Color"].default_value = colour
    shader.inputs["Roughness"].default_value = 0.08
    shader.inputs["Transmission Weight"].default_value = 0.3
    obj.data.materials.append(mat)
    for polygon in obj.data.polygons:
        polygon.use_smooth = True
    return obj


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


def build_stage(bpy, low, high) -> None:
    """Floor at the domain bottom, the domain box as a thin wireframe, sun and world."""
    size = max(h - l for l, h in zip(low, high))
    (x0, y0, z0), (x1, y1, _) = low, high
    pad = 2.0 * size
    add_object(bpy, "floor", [(x0 - pad, y0 - pad, z0), (x1 + pad, y0 - pad, z0),
                              (x1 + pad, y1 + pad, z0), (x0 - pad, y1 + pad, z0)],
               [(0, 1, 2, 3)], (0.55, 0.52, 0.48))
    box = add_object(bpy, "domain", box_corners(low, high), CUBE_FACES, (0.08, 0.08, 0.08))
    wire = box.modifiers.new("wire", "WIREFRAME")
    wire.thickness = 0.004 * size
    wire.use_even_offset = False
    sun_data = bpy.data.lights.new("sun", "SUN")
    sun_data.energy = 3.5
    sun_data.angle = math.radians(5.0)
    sun = bpy.data.objects.new("sun", sun_data)
    sun.rotation_euler = (math.radians(40.0), math.radians(10.0), math.radians(-30.0))
    bpy.context.scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("simcore_world")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.62, 0.72, 0.85, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    bpy.context.scene.world = world


def box_corners(low, high) -> list[tuple[float, float, float]]:
    """The 8 corners of an axis-aligned box, in the order CUBE_FACES expects."""
    return [(x, y, z) for z in (low[2], high[2]) for y in (low[1], high[1]) for x in (low[0], high[0])]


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


def add_colliders(bpy, colliders: list[dict], scene_dir: Path, frame: float) -> None:
    """One solid grey object per collider, posed at ``frame``; a broken entry is skipped with a warning."""
    material = plain_material(bpy, "simcore_collider", COLLIDER_GREY)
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


def add_camera(bpy, low, high, aspect: float) -> None:
    """A camera framing the domain box from -Y, 3/4 view, +Z up, aimed at the centre."""
    from mathutils import Vector

    centre = Vector([(l + h) / 2 for l, h in zip(low, high)])
    radius = (Vector(high) - Vector(low)).length / 2
    direction = Vector((math.sin(math.radians(35)), -math.cos(math.radians(35)), 0.6)).normalized()
    cam_data = bpy.data.cameras.new("camera")
    cam_data.lens = 40.0
    cam_data.sensor_fit = "AUTO"
    # AUTO fit: ``angle`` spans the longer image side; fit the sphere in the shorter one
    half_fov = math.atan(math.tan(cam_data.angle / 2) / max(aspect, 1 / aspect))
    distance = 1.05 * radius / math.sin(half_fov)
    cam_data.clip_end = max(100.0, 4 * distance)
    cam = bpy.data.objects.new("camera", cam_data)
    cam.location = centre + direction * distance
    cam.rotation_euler = (-direction).to_track_quat("-Z", "Y").to_euler()
    bpy.context.scene.collection.objects.link(cam)
    bpy.context.scene.camera = cam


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


def render_preview(args: argparse.Namespace) -> Path:
    """Build the scene for ``args`` and render it; return the PNG's path."""
    cache_dir = args.cache_dir.resolve()
    manifest, frame, ply_path = locate_frame(cache_dir, args.frame)
    low, high = domain_bounds(manifest)
    dust_path = locate_layer(cache_dir, manifest, "dust", frame)
    liquid_path = locate_layer(cache_dir, manifest, "liquid", frame)
    output = args.output.resolve()
    output.parent.mkdir(parents=True, exist_ok=True)

    import bpy

    scene = read_scene(manifest)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    particles = import_particles(bpy, ply_path)
    if particles.name not in bpy.context.scene.collection.all_objects:
        bpy.context.scene.collection.objects.link(particles)
    points_modifier(bpy, particles, particle_material(bpy), hide_liquid=liquid_path is not None)
    if liquid_path is not None:
        add_liquid(bpy, liquid_path, MUD_COLOUR if moisture_on(scene) else LIQUID_COLOUR)
    if dust_path is not None:
        add_dust(bpy, dust_path, args.dust_density)
    build_stage(bpy, low, high)
    if not args.no_colliders:
        add_colliders(bpy, *read_colliders(scene), frame)
    add_camera(bpy, low, high, args.resolution[0] / args.resolution[1])
    configure_render(bpy, output, args.resolution, args.samples)
    bpy.context.scene.frame_set(frame)
    if args.save_blend:
        args.save_blend.parent.mkdir(parents=True, exist_ok=True)
        bpy.ops.wm.save_as_mainfile(filepath=str(args.save_blend.resolve()), copy=True)
    bpy.ops.render.render(write_still=True)
    if not output.is_file():
        raise PreviewError(f"Blender did not write {output}")
    return output


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    start = time.perf_counter()
    try:
        output = render_preview(args)
    except PreviewError as exc:
        print(f"render_preview: error: {exc}", file=sys.stderr)
        return 1
    print(f"render_preview: wrote {output} in {time.perf_counter() - start:.1f} s")
    print(output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
