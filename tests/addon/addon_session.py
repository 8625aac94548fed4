"""The Blender side of the add-on tests: one Blender session (bpy as a module) per call.

    python tests/addon/addon_session.py STEP '{"json": "arguments"}'

runs ``STEP`` and prints its result as one line ``SESSION-RESULT {json}``. Every session is
its own process, as Blender's state would leak from one test into the next otherwise. The
add-on is enabled from the extension the tests installed (``BLENDER_USER_RESOURCES``),
except by ``render``, which can run without it, as on a render farm.

The scene (``build_scene``) is also the user guide's: ``docs-images`` renders
docs/images/ from it (``python tests/addon/addon_session.py docs-images '{"out": "docs/images"}'``).
"""

from __future__ import annotations

import json
import math
import sys
import traceback
from pathlib import Path

import bpy

ADDON = "bl_ext.user_default.simcore"
MARKER = "SESSION-RESULT "
PRESET = "Dry_Sand.py"


def enable_addon(solver: str) -> None:
    import addon_utils

    addon_utils.enable(ADDON, default_set=True, handle_error=_raise)
    bpy.context.preferences.addons[ADDON].preferences.solver_path = solver


def _raise(exc):
    raise exc


def open_blend(path: str, addon: bool = True, solver: str = sys.executable) -> None:
    bpy.ops.wm.open_mainfile(filepath=path)
    if addon:
        enable_addon(solver)


def save(path: str) -> None:
    bpy.ops.wm.save_as_mainfile(filepath=str(path))


# -- the scene ----------------------------------------------------------------------------------------
def box(name: str, location, scale, rotation=(0.0, 0.0, 0.0)):
    bpy.ops.mesh.primitive_cube_add(size=2.0, location=location, rotation=rotation)
    obj = bpy.context.active_object
    obj.name = name
    obj.scale = scale
    return obj


def material(name: str, color):
    mat = bpy.data.materials.new(name)
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*color, 1.0)
    return mat


def build_scene(blend: str, resolution: int = 14, frames: int = 6, cache: str = "//cache",
                emitter_offset: float = 0.0) -> dict:
    """A 1 m domain on the floor; a sphere of dry sand falls onto a tilted ramp while a
    paddle (a moving collider, keyframed) sweeps in from +X."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    enable_addon(sys.executable)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames

    domain = box("Domain", (0.0, 0.0, 0.5), (0.5, 0.5, 0.5))
    domain.simcore.role = "DOMAIN"
    settings = domain.simcore.domain
    settings.resolution = resolution
    settings.frame_start, settings.frame_end = 1, frames
    settings.cache_directory = cache
    settings.backend = "CPU"

    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.2, location=(-0.15 + emitter_offset, 0.0, 0.62),
                                         segments=24, ring_count=12)
    sand = bpy.context.active_object
    sand.name = "Sand"
    sand.simcore.role = "EMITTER"
    sand.simcore.emitter.velocity = (0.6, 0.0, 0.0)
    bpy.ops.script.execute_preset(filepath=str(preset_path(PRESET)), menu_idname="SIMCORE_MT_material_presets")

    ramp = box("Ramp", (0.1, 0.0, 0.22), (0.3, 0.42, 0.03), rotation=(0.0, math.radians(20.0), 0.0))
    ramp.simcore.role = "COLLIDER"
    ramp.simcore.collider.friction = 0.5
    ramp.data.materials.append(material("Ramp", (0.35, 0.35, 0.37)))

    paddle = box("Paddle", (0.42, 0.0, 0.12), (0.03, 0.3, 0.1))
    paddle.simcore.role = "COLLIDER"
    paddle.simcore.collider.shape = "BOX"
    paddle.keyframe_insert("location", frame=1)
    paddle.location.x = 0.3
    paddle.keyframe_insert("location", frame=frames)
    paddle.data.materials.append(material("Paddle", (0.3, 0.32, 0.36)))

    stage(scene)
    bpy.context.view_layer.objects.active = domain
    scene.frame_set(1)
    save(blend)
    return {"blend": blend}


def preset_path(name: str, kind: str = "material") -> Path:
    """A shipped preset file (``kind``: material or transitions)."""
    from bl_ext.user_default.simcore import presets

    return presets.FOLDER / kind / name


def stage(scene) -> None:
    """Floor, sun, sky and a camera on the domain from the front left."""
    from mathutils import Vector

    bpy.ops.mesh.primitive_plane_add(size=6.0, location=(0.0, 0.0, 0.0))
    floor = bpy.context.active_object
    floor.name = "Floor"
    floor.data.materials.append(material("Floor", (0.5, 0.5, 0.5)))
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (math.radians(35.0), math.radians(15.0), math.radians(-40.0))
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("Sky")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.45, 0.55, 0.75, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.7
    scene.world = world
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.location = (1.3, -1.9, 1.25)
    camera.rotation_euler = (Vector((0.0, 0.0, 0.35)) - camera.location).to_track_quat("-Z", "Y").to_euler()
    camera.data.lens = 38.0
    scene.collection.objects.link(camera)
    scene.camera = camera


# -- steps --------------------------------------------------------------------------------------------
def step_build(args: dict) -> dict:
    return build_scene(**args)


def step_export(args: dict) -> dict:
    """Export and validate with the add-on's operator; report the scene file."""
    open_blend(args["blend"])
    bpy.ops.simcore.export_scene(domain="Domain")
    domain = bpy.data.objects["Domain"]
    from bl_ext.user_default.simcore import paths

    return {"scene": str(paths.cache_folder(domain) / "scene.toml"), "message": domain.simcore.domain.bake_message}


def step_bake(args: dict) -> dict:
    """The blocking bake operator, as ``blender -b`` runs it; save the file with the loaded cache."""
    open_blend(args["blend"])
    domain = bpy.data.objects["Domain"]
    for key, value in args.get("settings", {}).items():
        setattr(domain.simcore.domain, key, value)
    error = ""
    try:
        bpy.ops.simcore.bake(domain="Domain", resume=args.get("resume", False))
    except RuntimeError as exc:
        error = str(exc).strip()
    save(args["blend"])
    return {**bake_state(domain), "operator_error": error}


def step_liquid(args: dict) -> dict:
    """Make the scene's sand a liquid (water), whose surface the bake meshes."""
    open_blend(args["blend"])
    material = bpy.data.objects["Sand"].simcore.emitter.material
    material.kind, material.density = "LIQUID", 1000.0
    save(args["blend"])
    return {}


def step_rebuild(args: dict) -> dict:
    """Set the domain's Liquid Surface settings and run the blocking Rebuild Surface operator;
    save the file with the cache loaded again."""
    open_blend(args["blend"])
    domain = bpy.data.objects["Domain"]
    for key, value in args.get("surface", {}).items():
        setattr(domain.simcore.domain.surface, key, value)
    error = operator_error(lambda: bpy.ops.simcore.rebuild_surface(domain="Domain"))
    save(args["blend"])
    return {**bake_state(domain), "operator_error": error}


def bake_state(domain) -> dict:
    settings = domain.simcore.domain
    return {"state": settings.bake_state, "frame": settings.bake_frame, "error": settings.bake_error,
            "particles": settings.particles_object.name if settings.particles_object else None}


def step_inspect(args: dict) -> dict:
    """Step the frames; report the particle object's evaluated points and attributes."""
    open_blend(args["blend"], addon=args.get("addon", True))
    scene = bpy.context.scene
    obj = bpy.data.objects[args.get("object", "Domain Particles")]
    modifier = obj.modifiers["simcore Cache"]
    inputs = modifier.node_group.interface.items_tree
    for name, value in args.get("inputs", {}).items():
        modifier[inputs[name].identifier] = value
    obj.update_tag()
    files = modifier[inputs["Files"].identifier]
    frames = {}
    for frame in args["frames"]:
        scene.frame_set(frame)
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        frames[frame] = geometry_summary(evaluated, args.get("attributes", ()))
    return {"files": files, "frames": frames}


def geometry_summary(evaluated, attributes) -> dict:
    """The evaluated object's geometry: for each part (the instances' point clouds, or the
    mesh) its size, material and attribute names; the named point attributes of all parts."""
    import numpy as np

    geometry = evaluated.evaluated_geometry()  # holds the data below alive
    parts = [ref for ref in geometry.instance_references() if isinstance(ref, bpy.types.GeometrySet)]
    summary = {"parts": [], **{name: [] for name in attributes}}
    for part in parts or [geometry]:
        data = part.pointcloud or part.mesh
        if data is None:
            continue
        points = data.attributes
        count = len(points["position"].data)
        entry = {"type": "POINTCLOUD" if part.pointcloud else "MESH", "count": count,
                 "materials": [m.name for m in data.materials if m],
                 "attributes": sorted(a.name for a in points if not a.name.startswith("."))}
        if part.pointcloud is None:
            entry["faces"] = len(data.polygons)
            entry["smooth"] = all(polygon.use_smooth for polygon in data.polygons)
        summary["parts"].append(entry)
        for name in attributes:
            attribute = points.get(name)
            if attribute is None or attribute.domain != "POINT":
                continue
            width = 3 if attribute.data_type == "FLOAT_VECTOR" else 1
            values = np.empty(count * width, dtype=np.float64)
            attribute.data.foreach_get("vector" if width == 3 else "value", values)
            summary[name] += values.reshape(count, width).tolist() if width == 3 else values.tolist()
    summary["count"] = sum(part["count"] for part in summary["parts"])
    return summary


def step_render(args: dict) -> dict:
    """Render one frame with Cycles on the CPU, and again with ``hide`` objects hidden; with
    ``addon`` false (the default) the add-on is never enabled, as on a render farm. Returns
    both images' pixels (RGB, 0..1, rows from the bottom)."""
    import addon_utils

    open_blend(args["blend"], addon=args.get("addon", False))
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.get("samples", 4)
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = args.get("denoise", False)
    scene.render.resolution_x, scene.render.resolution_y = args.get("size", (96, 96))
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.frame_set(args["frame"])
    images = {"with": render(scene, args["out"])}
    if args.get("hide"):
        for name in args["hide"]:
            bpy.data.objects[name].hide_render = True
        images["without"] = render(scene, str(Path(args["out"]).with_suffix(".hidden.png")))
    return {**images,
            "addons": [name for name in bpy.context.preferences.addons.keys() if "simcore" in name],
            "registered": hasattr(bpy.types, "SIMCORE_OT_bake"),
            "importable": [m.__name__ for m in addon_utils.modules() if "simcore" in m.__name__]}


def render(scene, path: str) -> list:
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(path)
    width, height = image.size
    pixels = list(image.pixels)
    return [[pixels[(y * width + x) * 4: (y * width + x) * 4 + 3] for x in range(width)] for y in range(height)]


def step_load(args: dict) -> dict:
    """Load the domain's cache with the operator, then save."""
    open_blend(args["blend"])
    domain = bpy.data.objects["Domain"]
    if "cache" in args:
        domain.simcore.domain.cache_directory = args["cache"]
    bpy.ops.simcore.load_cache(domain="Domain")
    save(args["blend"])
    settings = domain.simcore.domain
    return {layer: getattr(settings, f"{layer}_object").name
            for layer in ("particles", "dust", "liquid") if getattr(settings, f"{layer}_object")}


def step_volume(args: dict) -> dict:
    """The dust object's file, grids and material at each frame."""
    open_blend(args["blend"], addon=False)
    scene = bpy.context.scene
    obj = bpy.data.objects[args["object"]]
    frames = {}
    for frame in args["frames"]:
        scene.frame_set(frame)
        volume = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
        volume.grids.load()
        frames[frame] = {"file": Path(volume.grids.frame_filepath).name if volume.grids.is_loaded else None,
                         "grids": sorted(grid.name for grid in volume.grids)}
    material = obj.active_material
    node = material.node_tree.nodes["Dust"]
    return {"frames": frames, "filepath": obj.data.filepath, "material": material.name,
            "density_attribute": node.inputs["Density Attribute"].default_value,
            "density_scale": node.inputs["Density"].default_value,
            "velocity": [obj.data.velocity_grid, obj.data.velocity_unit]}


def step_phases(args: dict) -> dict:
    """Switch the dust and the transitions on (Table 1's "Interaction 2" from its preset, one
    test switched off), set the largest seed and the deterministic switch, add a Wind and a
    Vortex force field and an explosion Empty (and two fields that are not exported); export
    two set-ups the engine refuses (their errors name the object), then the scene, which
    validates."""
    open_blend(args["blend"])
    domain = bpy.data.objects["Domain"]
    bpy.context.view_layer.objects.active = domain
    settings = domain.simcore.domain
    settings.use_dust = settings.use_transitions = True
    settings.dust.diffusion = 0.002
    bpy.ops.script.execute_preset(filepath=str(preset_path("Interaction_2.py", "transitions")),
                                  menu_idname="SIMCORE_MT_transition_presets")
    settings.transitions.use_u_rel = False  # its key is left out: that test off
    settings.seed, settings.deterministic = 2**31 - 1, True  # the largest seed the engine takes

    wind = effector("Breeze", "WIND", 3.0, (0.3, 0.0, 0.5), rotation=(0.0, math.radians(90.0), 0.0))
    wind.simcore.force.use_frame_range = True
    wind.simcore.force.start_frame, wind.simcore.force.end_frame = 2, 5
    wind.simcore.force.particle_drag = 0.5
    vortex = effector("Twister", "VORTEX", -2.0, (0.1, -0.1, 0.0))  # negative: turning clockwise
    force = vortex.simcore.force
    force.radius, force.updraft, force.inflow = 0.2, 0.8, 0.3
    effector("Off", "WIND", 1.0, (0.0, 0.0, 0.5)).simcore.force.export = False
    effector("Noise", "TURBULENCE", 1.0, (0.0, 0.0, 0.5))  # not a simcore force
    bpy.ops.object.empty_add(type="PLAIN_AXES", location=(0.0, 0.0, 0.3))
    blast = bpy.context.active_object
    blast.name = "Blast"
    blast.empty_display_size, blast.scale = 0.2, (1.5, 1.5, 1.5)
    blast.simcore.force.explosion = True
    blast.simcore.force.frame, blast.simcore.force.strength = 3, 4.0
    from bl_ext.user_default.simcore import export, paths

    def export_scene() -> str:
        return operator_error(lambda: bpy.ops.simcore.export_scene(domain="Domain"))

    result = {"scene": str(paths.cache_folder(domain) / "scene.toml")}
    blast.location.z = 1.5
    result["outside"] = export_scene()
    blast.location.z = 0.3
    settings.transitions.use_u_max = settings.transitions.use_rho_th = False
    result["no thresholds"] = export_scene()
    settings.transitions.use_u_max = settings.transitions.use_rho_th = True
    result.update(error=export_scene(), message=settings.bake_message, blast_display=blast.empty_display_type,
                  labels=[export.describe_field(wind), export.describe_field(vortex)])
    save(args["blend"])
    return result


def step_moisture(args: dict) -> dict:
    """Switch the moisture on and set it and the liquid surface up; give the sand the Mud
    preset, its own moisture and a keyframed path (a moving emitter); add a static box of
    water. Export a set-up the engine refuses (its error names the domain), the scene with
    the surface switched off, then the scene, which validates."""
    open_blend(args["blend"])
    scene = bpy.context.scene
    domain = bpy.data.objects["Domain"]
    settings = domain.simcore.domain
    settings.use_moisture = True
    moisture = settings.moisture
    moisture.gamma, moisture.threshold, moisture.hysteresis, moisture.evaporation = 0.02, 0.5, 0.1, 0.05
    surface = settings.surface
    surface.refinement, surface.adaptivity, surface.velocity = 3, 0.25, False

    sand = bpy.data.objects["Sand"]
    bpy.context.view_layer.objects.active = sand
    bpy.ops.script.execute_preset(filepath=str(preset_path("Mud.py")), menu_idname="SIMCORE_MT_material_presets")
    sand.simcore.emitter.use_moisture, sand.simcore.emitter.moisture = True, 0.7
    sand.keyframe_insert("location", frame=1)
    sand.location.x += 0.2
    sand.keyframe_insert("location", frame=settings.frame_end)
    water = box("Water", (0.3, 0.2, 0.7), (0.1, 0.1, 0.1))
    water.simcore.role = "EMITTER"
    water.simcore.emitter.shape = "BOX"
    liquid = water.simcore.emitter.material
    liquid.kind, liquid.density, liquid.moisture = "LIQUID", 1000.0, 1.0
    scene.frame_set(1)
    from bl_ext.user_default.simcore import paths

    scene_file = paths.cache_folder(domain) / "scene.toml"

    def export_scene() -> str:
        return operator_error(lambda: bpy.ops.simcore.export_scene(domain="Domain"))

    import tomllib

    result = {"scene": str(scene_file)}
    moisture.hysteresis = 0.5
    result["hysteresis"] = export_scene()
    moisture.hysteresis = 0.1
    settings.use_surface = False
    result["surface off"] = [export_scene(), tomllib.loads(scene_file.read_text())["surface"]]
    settings.use_surface = True
    result.update(error=export_scene(), message=settings.bake_message)
    save(args["blend"])
    return result


def effector(name: str, kind: str, strength: float, location, rotation=(0.0, 0.0, 0.0)):
    """A force-field Empty, as *Add > Force Field* makes it."""
    bpy.ops.object.effector_add(type=kind, location=location, rotation=rotation)
    obj = bpy.context.active_object
    obj.name = name
    obj.field.strength = strength
    return obj


def step_presets(args: dict) -> dict:
    """Apply each shipped material preset to an emitter and each transition preset to a
    domain; then save, change and re-apply a user preset of each."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    enable_addon(sys.executable)
    bpy.ops.mesh.primitive_cube_add()
    emitter = bpy.context.active_object
    emitter.simcore.role = "EMITTER"
    material = emitter.simcore.emitter.material
    applied = apply_presets("material", "SIMCORE_MT_material_presets", material,
                            ("kind", "density", "friction_angle", "cohesion", "moisture",
                             "liquid_friction_angle", "liquid_cohesion", "liquid_viscosity"))
    material.density, material.cohesion = 1234.0, 56.0
    user_material = save_and_reapply(material, "material", "My Sand", {"density": 0.0, "cohesion": 0.0})

    bpy.ops.mesh.primitive_cube_add()
    domain = bpy.context.active_object
    domain.simcore.role = "DOMAIN"
    transitions = domain.simcore.domain.transitions
    table_1 = apply_presets("transitions", "SIMCORE_MT_transition_presets", transitions,
                            ("use_u_max", "u_max", "use_u_rel", "u_rel", "use_rho_th", "rho_th", "u_min"))
    transitions.u_max, transitions.use_rho_th, transitions.neighbourhood = 7.5, False, "8"
    user_transitions = save_and_reapply(transitions, "transition", "My Storm",
                                        {"u_max": 1.0, "use_rho_th": True, "neighbourhood": "27"})
    return {"material": applied, "transitions": table_1, "user_material": user_material,
            "user_transitions": user_transitions}


def apply_presets(kind: str, menu_name: str, settings, names) -> dict:
    """Run each shipped preset of ``kind``; ``{menu label: {name: value}}`` after each."""
    menu = getattr(bpy.types, menu_name)
    applied = {}
    for path in sorted(preset_path("", kind).glob("*.py")):
        bpy.ops.script.execute_preset(filepath=str(path), menu_idname=menu_name)
        applied[menu.bl_label] = {name: getattr(settings, name) for name in names}
    return applied


def save_and_reapply(settings, kind: str, name: str, clobber: dict) -> list:
    """Save ``settings`` as the user's ``kind`` preset ``name``, overwrite them with ``clobber``
    and re-apply the preset; return its file name, and the clobbered settings' values before
    saving and after re-applying."""
    before = [getattr(settings, key) for key in clobber]
    getattr(bpy.ops.simcore, f"{kind}_preset_add")(name=name)
    for key, value in clobber.items():
        setattr(settings, key, value)
    folder = "transitions" if kind == "transition" else kind
    user = Path(bpy.utils.preset_paths(f"simcore/{folder}")[0]) / f"{name.replace(' ', '_')}.py"
    bpy.ops.script.execute_preset(filepath=str(user), menu_idname=f"SIMCORE_MT_{kind}_presets")
    return [user.name, before, [getattr(settings, key) for key in clobber]]


def step_register(args: dict) -> dict:
    """Enable the add-on as ``args["module"]`` (an extension or a legacy add-on) and report
    what registered."""
    import addon_utils

    bpy.ops.wm.read_factory_settings(use_empty=True)
    module = addon_utils.enable(args["module"], default_set=True, handle_error=_raise)
    preferences = bpy.context.preferences.addons[args["module"]].preferences
    registered = sorted(name for name in dir(bpy.types) if name.startswith(("SIMCORE_", "Simcore")))
    addon_utils.disable(args["module"], default_set=True, handle_error=_raise)
    return {"file": module.__file__, "preferences": type(preferences).__name__, "registered": registered,
            "after_disable": sorted(name for name in dir(bpy.types) if name.startswith("SIMCORE_")),
            "bl_info": getattr(module, "bl_info", {}).get("blender")}


def step_paths(args: dict) -> dict:
    """Where an unsaved file's domain caches, then the same after saving."""
    from bl_ext.user_default.simcore import paths

    bpy.ops.wm.read_factory_settings(use_empty=True)
    enable_addon(sys.executable)
    bpy.ops.mesh.primitive_cube_add()
    domain = bpy.context.active_object
    domain.name = "My Domain"
    domain.simcore.role = "DOMAIN"
    unsaved = str(paths.cache_folder(domain))
    save(args["blend"])
    return {"unsaved": unsaved, "saved": str(paths.cache_folder(domain)),
            "display": [domain.display_type, domain.hide_render]}


def step_errors(args: dict) -> dict:
    """The one-line errors of set-ups that cannot bake, as the operators report them."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    enable_addon(sys.executable)
    bpy.ops.mesh.primitive_cube_add()
    domain = bpy.context.active_object
    domain.name = "Domain"
    domain.simcore.role = "DOMAIN"
    domain.simcore.domain.cache_directory = args["cache"]
    errors = {"no emitter": operator_error(bpy.ops.simcore.bake)}
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.3)
    emitter = bpy.context.active_object
    emitter.name = "Tap"
    emitter.simcore.role = "EMITTER"
    emitter.simcore.emitter.behavior = "CONTINUOUS"
    emitter.simcore.emitter.start_frame = emitter.simcore.emitter.end_frame = 5
    errors["instant inflow"] = operator_error(bpy.ops.simcore.export_scene)
    emitter.simcore.emitter.end_frame = 20
    bpy.ops.mesh.primitive_plane_add(size=0.5, location=(0.0, 0.0, -0.5))
    floor = bpy.context.active_object
    floor.name = "Flat"
    floor.simcore.role = "COLLIDER"
    floor.simcore.collider.shape = "BOX"
    errors["flat box"] = operator_error(bpy.ops.simcore.export_scene)
    floor.simcore.collider.shape = "MESH"
    emitter.simcore.emitter.material.kind = "LIQUID"
    domain.simcore.domain.use_moisture = True  # only grains turn liquid: exported as off
    bpy.ops.simcore.export_scene()
    import tomllib

    scene_file = Path(args["cache"]) / "scene.toml"
    exported = tomllib.loads(scene_file.read_text())
    errors["liquid export"] = [domain.simcore.domain.bake_message, exported["materials"], exported["moisture"],
                               exported["surface"]]
    bpy.context.preferences.addons[ADDON].preferences.solver_path = args["missing_solver"]
    errors["no solver"] = operator_error(bpy.ops.simcore.bake)
    errors["state"] = [domain.simcore.domain.bake_state, domain.simcore.domain.bake_error]
    errors["check"] = operator_error(bpy.ops.simcore.check_solver)
    return errors


class Layout:
    """Stands in for Blender's UILayout (which exists only while a window draws): records
    what a panel draws, and fails on a property its data lacks, an operator or menu that is
    not registered, or an operator property that does not exist."""

    def __init__(self, log: list):
        object.__setattr__(self, "log", log)

    FLAGS = {"use_property_split", "use_property_decorate", "active", "enabled", "alert", "emboss"}

    def __setattr__(self, name, value):
        assert name in self.FLAGS, name

    def _sub(self, *_args, **_kwargs):
        return Layout(self.log)

    row = column = box = split = _sub

    def prop(self, data, name, text=None, **_kwargs):
        if name.startswith('["'):  # a custom property, such as a Geometry Nodes modifier's input
            assert name[2:-2] in data.keys(), (data, name)
        else:
            assert name in data.bl_rna.properties, (data, name)
            text = data.bl_rna.properties[name].name if text is None else text
        self.log.append(["prop", text])

    def operator(self, idname, text=None, **_kwargs):
        module, name = idname.split(".")
        rna = getattr(getattr(bpy.ops, module), name).get_rna_type()
        self.log.append(["operator", idname, text])
        return _OperatorProperties(rna)

    def label(self, text="", **_kwargs):
        self.log.append(["label", text])

    def menu(self, menu, text="", **_kwargs):
        assert hasattr(bpy.types, menu), menu
        self.log.append(["menu", menu, text])

    def progress(self, factor=0.0, type="", text=""):
        self.log.append(["progress", factor, text])

    def separator(self, **_kwargs):
        pass


class _OperatorProperties:
    def __init__(self, rna):
        object.__setattr__(self, "rna", rna)

    def __setattr__(self, name, value):
        assert name in self.rna.properties, (self.rna.identifier, name)


def step_panels(args: dict) -> dict:
    """Draw every simcore panel that polls true for each named object; return what they drew."""
    import types

    open_blend(args["blend"])
    from bl_ext.user_default.simcore import ui

    drawn = {}
    for name in args["objects"]:
        bpy.context.view_layer.objects.active = bpy.data.objects[name]
        drawn[name] = {}
        for cls in ui.CLASSES:
            if not cls.poll(bpy.context):
                continue
            panel = types.SimpleNamespace(layout=Layout([]), switch=getattr(cls, "switch", ""))
            if hasattr(cls, "setup"):
                panel.setup = types.MethodType(cls.setup, panel)
            if hasattr(cls, "draw_header"):
                cls.draw_header(panel, bpy.context)
            cls.draw(panel, bpy.context)
            drawn[name][cls.__name__] = panel.layout.log
    return drawn


def step_docs_images(args: dict) -> dict:
    """The user guide's pictures: the tests' scene, baked finer and longer, rendered larger.
    ``{"out": "docs/images", "work": "/tmp/simcore_docs", "resolution": 24, "frames": 36}``"""
    out, work = Path(args["out"]).resolve(), Path(args.get("work", "/tmp/simcore_docs"))
    frames = args.get("frames", 36)
    out.mkdir(parents=True, exist_ok=True)
    blend = str(work / "shot.blend")
    work.mkdir(parents=True, exist_ok=True)
    build_scene(blend, resolution=args.get("resolution", 24), frames=frames)
    bpy.ops.simcore.bake(domain="Domain")
    save(blend)
    written = []
    for frame in args.get("shots", (1, frames // 2, frames)):
        written.append(render_still(blend, out / f"addon_shot_{frame:03d}.png", frame))
    return {"images": written}


def render_still(blend: str, path: Path, frame: int) -> str:
    open_blend(blend, addon=False)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 32
    scene.cycles.use_denoising = True
    scene.render.resolution_x, scene.render.resolution_y = 640, 400
    settings = scene.render.image_settings
    settings.file_format, settings.color_mode, settings.compression = "PNG", "RGB", 100
    scene.frame_set(frame)
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return str(path)


def operator_error(operator) -> str:
    try:
        operator()
    except RuntimeError as exc:
        return str(exc).strip()
    return ""


STEPS = {"build": step_build, "export": step_export, "bake": step_bake, "inspect": step_inspect,
         "render": step_render, "load": step_load, "volume": step_volume, "presets": step_presets,
         "phases": step_phases, "moisture": step_moisture, "liquid": step_liquid, "rebuild": step_rebuild,
         "register": step_register, "paths": step_paths, "errors": step_errors, "panels": step_panels,
         "docs-images": step_docs_images}


def main() -> int:
    step, args = sys.argv[1], json.loads(sys.argv[2]) if len(sys.argv) > 2 else {}
    try:
        result = STEPS[step](args)
    except Exception as exc:  # the test shows it
        traceback.print_exc()
        result = {"exception": f"{type(exc).__name__}: {exc}"}
    print(MARKER + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
