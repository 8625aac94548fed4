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
never imports simcore or taichi. The stage (the floor, the domain box, the colliders, the
sun, the camera and the render settings) is ``render_stage.py``'s, shared with
``render_gallery.py``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from render_stage import (
    RenderError,
    add_camera,
    add_colliders,
    build_stage,
    configure_render,
    domain_bounds,
    framing_view,
    read_colliders,
    read_manifest,
    read_scene,
    warn,
)

PARTICLE_PATTERN = "particles/particles_{frame:04d}.ply"
DUST_COLOUR = (0.9, 0.7, 0.42, 1.0)  # tan: the scattering colour of the cloud
#: Principled Volume "Absorption Color": absorbs 1 - sqrt(0.5) = 29 % of what the colour does not
#: scatter, so the dust is a bright, warm scatterer (single-scattering albedo ~0.97 R, 0.89 G, 0.71 B).
DUST_ABSORPTION = (0.5, 0.5, 0.5, 1.0)
#: Default Principled Volume Density for the dust: the cloud's mass extinction coefficient,
#: m^2/kg. Mineral dust of grains d = 10 micron (rho_p = 2650 kg/m^3, extinction efficiency
#: Q = 2) has 3 Q / (2 rho_p d) = 113 m^2/kg; finer dust has more.
DUST_DENSITY_SCALE = 100.0
LIQUID_COLOUR = (0.1, 0.35, 0.75, 1.0)  # the liquid surface: water blue
MUD_COLOUR = (0.22, 0.13, 0.06, 1.0)  # ... or mud brown, when the scene's liquid is wet grains ([moisture] on)
CAMERA_LENS = 40.0  # mm


class PreviewError(RenderError):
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
    manifest = read_manifest(cache_dir)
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


# --- Blender scene: the cache's layers (render_stage.py has the rest) ------------------------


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
    add_camera(bpy, *framing_view(low, high, args.resolution[0] / args.resolution[1], CAMERA_LENS), CAMERA_LENS)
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
    except RenderError as exc:
        print(f"render_preview: error: {exc}", file=sys.stderr)
        return 1
    print(f"render_preview: wrote {output} in {time.perf_counter() - start:.1f} s")
    print(output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
