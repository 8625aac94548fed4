"""Render the still frames of one gallery entry's bake through the simcore Blender add-on.

    python scenes/render_gallery.py '{"cache": ..., "stills": [...], ...}'

``simcore gallery`` (simcore/commands/gallery.py) runs this in its own Blender (bpy as a module)
process per entry, with one JSON argument, the job:

* ``cache``: the bake folder; ``addon``: the add-on's folder (default: this checkout's
  ``blender_addon``);
* ``stills``: ``[{"frame": N, "output": "PATH.png"}, ...]``;
* ``resolution``: ``[width, height]``; ``samples``: Cycles samples per pixel;
* ``render``: the entry's ``[scene.render]`` table as simcore.scene.gallery_registry validated it, with its
  defaults filled in: ``camera`` and ``target`` (m; null: a 3/4 view from -Y framing the
  domain), ``lens`` (mm), ``dust_density`` (m^2/kg), ``dust_color`` (null: the add-on's tan),
  ``radius_scale``, ``liquid_color`` (null: the add-on's clear water), ``floor``, ``box``,
  ``exposure``.

The cache is shown as an artist would see it: the add-on is enabled, a Domain object's cache
folder is set to the bake, and the add-on's Load Cache operator makes its objects (the dust
as a Volume, grains and dust particles as point clouds, the liquid as a mesh, with the
add-on's materials). The look keys are then set where the add-on's *Domain > Display* panel
sets them. The floor, the scene file's colliders, the sun, the sky and the camera come from
render_stage.py (as for render_preview.py). Cycles renders on the CPU.

Prints ``GALLERY-RESULT {"stills": [{"frame", "output", "seconds"}], "setup_seconds"}`` on
success; one line ``render_gallery: error: ...`` on stderr and exit status 1 otherwise.
Blender-side code: never imports simcore or taichi.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import render_stage as stage

MARKER = "GALLERY-RESULT "
ADDON_FOLDER = Path(__file__).resolve().parent.parent / "blender_addon"
DOMAIN = "Domain"
#: A dark ground, so that the pale grains and the dust cloud stand out against it.
GROUND = (0.12, 0.115, 0.11)


def enable_addon(bpy, folder: Path) -> str:
    """Register the add-on in ``folder`` (as a legacy add-on named after the folder); return its
    module name."""
    import addon_utils

    if not (folder / "__init__.py").is_file():
        raise stage.RenderError(f"no Blender add-on in {folder}")
    if str(folder.parent) not in sys.path:
        sys.path.insert(0, str(folder.parent))

    def fail(exc):
        raise stage.RenderError(f"the add-on in {folder} does not register: {exc}")

    addon_utils.enable(folder.name, default_set=True, handle_error=fail)
    if not hasattr(bpy.types, "SIMCORE_OT_load_cache"):
        raise stage.RenderError(f"the add-on in {folder} registered no Load Cache operator")
    return folder.name


def load_through_addon(bpy, cache: Path, low, high):
    """A Domain object whose cache folder is ``cache``, loaded with the add-on's Load Cache
    operator; returns the domain's settings (its ``particles_object``, ``dust_object``,
    ``liquid_object``)."""
    mesh = bpy.data.meshes.new(DOMAIN)
    mesh.from_pydata(stage.box_corners(low, high), [], stage.CUBE_FACES)
    domain = bpy.data.objects.new(DOMAIN, mesh)
    bpy.context.scene.collection.objects.link(domain)
    domain.simcore.role = "DOMAIN"
    settings = domain.simcore.domain
    settings.cache_directory = str(cache)
    try:
        result = bpy.ops.simcore.load_cache(domain=domain.name)
    except RuntimeError as exc:  # the operator's ERROR report
        raise stage.RenderError(f"the add-on cannot load {cache}: {str(exc).strip()}") from None
    if "FINISHED" not in result:
        raise stage.RenderError(f"the add-on did not load {cache}")
    return settings


def apply_look(bpy, addon: str, settings, look: dict) -> None:
    """Set the loaded objects' look where *Domain > Display* does: the particles' Radius Scale,
    the dust's Color and Density; and, with a ``liquid_color`` (mud, concrete), an opaque
    glossy colour on the add-on's liquid surface and liquid particle materials instead of water."""
    geometry_nodes, loader, shading = (sys.modules[f"{addon}.{name}"] for name in ("geometry_nodes", "loader",
                                                                                   "shading"))
    particles = settings.particles_object
    modifier = particles.modifiers.get(loader.MODIFIER) if particles else None
    if modifier is not None:
        geometry_nodes.set_inputs(modifier, Radius_Scale=look["radius_scale"])
    node = shading.dust_node(settings.dust_object.active_material) if settings.dust_object else None
    if node is not None:
        node.inputs["Density"].default_value = look["dust_density"]
        if look["dust_color"] is not None:
            node.inputs["Color"].default_value = (*look["dust_color"], 1.0)
    if look["liquid_color"] is None:
        return
    for name in (shading.LIQUID_SURFACE, shading.LIQUID_PARTICLES):  # the mesh, and the particles without it
        liquid = bpy.data.materials.get(name)
        if liquid is not None:
            bsdf = liquid.node_tree.nodes["Principled BSDF"]
            bsdf.inputs["Base Color"].default_value = (*look["liquid_color"], 1.0)
            bsdf.inputs["Transmission Weight"].default_value = 0.0
            bsdf.inputs["Roughness"].default_value = 0.3


def render_job(job: dict) -> dict:
    """Set the scene up for ``job`` (see the module's docstring) and render its stills."""
    start = time.perf_counter()
    cache = Path(job["cache"]).resolve()
    manifest = stage.read_manifest(cache)
    low, high = stage.domain_bounds(manifest)
    look = job["render"]
    width, height = job["resolution"]

    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon = enable_addon(bpy, Path(job.get("addon") or ADDON_FOLDER).resolve())
    settings = load_through_addon(bpy, cache, low, high)
    apply_look(bpy, addon, settings, look)
    stage.build_stage(bpy, low, high, floor=look["floor"], box=look["box"], floor_colour=GROUND)
    first = job["stills"][0]["frame"]
    colliders = stage.add_colliders(bpy, *stage.read_colliders(stage.read_scene(manifest)), first)
    camera, target = look.get("camera"), look.get("target")
    if camera is None or target is None:
        camera, target = stage.framing_view(low, high, width / height, look["lens"])
    stage.add_camera(bpy, camera, target, look["lens"])
    scene = bpy.context.scene
    scene.view_settings.exposure = look["exposure"]
    setup = time.perf_counter() - start
    stills = []
    for still in job["stills"]:
        output = Path(still["output"]).resolve()
        output.parent.mkdir(parents=True, exist_ok=True)
        began = time.perf_counter()
        stage.configure_render(bpy, output, (width, height), job["samples"])
        scene.frame_set(still["frame"])
        stage.pose_colliders(colliders, still["frame"])
        bpy.ops.render.render(write_still=True)
        if not output.is_file():
            raise stage.RenderError(f"Blender did not write {output}")
        stills.append({"frame": still["frame"], "output": str(output),
                       "seconds": round(time.perf_counter() - began, 2)})
        print(f"render_gallery: frame {still['frame']}: {output} in {stills[-1]['seconds']:.1f} s", flush=True)
    return {"stills": stills, "setup_seconds": round(setup, 2)}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python scenes/render_gallery.py JOB_JSON", file=sys.stderr)
        return 2
    try:
        result = render_job(json.loads(argv[0]))
    except (stage.RenderError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        reason = f"missing job key {exc}" if isinstance(exc, KeyError) else str(exc).splitlines()[0]
        print(f"render_gallery: error: {reason}", file=sys.stderr)
        return 1
    print(MARKER + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
