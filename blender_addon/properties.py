"""The simulation settings stored on Blender objects (``object.simcore``).

An object plays one role: the Domain (the simulated box, its solver, dust, transition,
moisture, liquid surface and cache settings), an Emitter (where a material appears, and
that material's settings) or a Collider (a solid obstacle). Force fields (Wind, Vortex) and
Empties marked as explosions carry their simcore settings in ``object.simcore.force``. Units
and ranges follow docs/scene-format.md; the exporter (``export.py``) turns these settings
into the scene file.
"""

from __future__ import annotations

import math

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from . import scene_schema

ROLES = [
    ("NONE", "None", "Not part of a simcore simulation"),
    ("DOMAIN", "Domain", "The simulated box: its bounds, resolution, frames and cache"),
    ("EMITTER", "Emitter", "Where material appears: its shape is filled once or refilled continuously"),
    ("COLLIDER", "Collider", "A solid obstacle; animated objects move the material they touch"),
]
SHAPES = [
    ("MESH", "Mesh", "The evaluated mesh (modifiers applied); it should be closed"),
    ("BOX", "Box", "The object's bounding box"),
    ("SPHERE", "Sphere", "The sphere around the bounding box's centre that touches its longest side"),
]


class SimcoreMaterial(bpy.types.PropertyGroup):
    """A material's settings; the presets (``presets.py``) fill them in."""

    kind: EnumProperty(name="Kind", default="GRANULAR", items=[
        ("GRANULAR", "Granular", "Sand, powder, gravel: frictional grains (Drucker-Prager)"),
        ("LIQUID", "Liquid", "Water and other incompressible liquids"),
    ])
    density: FloatProperty(name="Density", description="Rest density, kg/m³",
                           **scene_schema.prop("materials", "density", open_min=0.001, default=1600.0),
                           soft_max=5000.0)
    particles_per_cell: IntProperty(name="Particles per Cell",
                                    **scene_schema.prop("materials", "particles_per_cell"),
                                    description="Particles seeded per filled grid cell "
                                                "(8 or 27: one per sub-cell)")
    friction_angle: FloatProperty(name="Friction Angle", subtype="ANGLE",
                                  **scene_schema.prop("materials", "friction_angle"),
                                  description="Internal friction angle: the steepest slope a heap keeps")
    cohesion: FloatProperty(name="Cohesion", description="Cohesion, Pa: how strongly grains stick together",
                            **scene_schema.prop("materials", "cohesion"), soft_max=10000.0)
    grain_radius: FloatProperty(name="Grain Radius", subtype="DISTANCE",  # 0: the engine's default (none given)
                                **scene_schema.prop("materials", "grain_radius", open_min=0.0, default=0.0),
                                soft_max=0.05, precision=4,
                                description="Radius of the rendered grains; 0: derived from the grid")
    moisture: FloatProperty(name="Moisture", **scene_schema.prop("materials", "moisture"), subtype="FACTOR",
                            description="Initial moisture of its particles, 0 dry to 1 soaked: with the domain's "
                                        "Moisture on it spreads, and grains wetter than its Liquid Threshold "
                                        "flow as mud with the liquid phase settings below")
    # The yield condition while liquid: wet grains above the domain's moisture threshold, and
    # always for a Liquid material (all 0: a plain inviscid liquid such as water).
    liquid_friction_angle: FloatProperty(name="Liquid Friction Angle", subtype="ANGLE",
                                         **scene_schema.prop("materials", "liquid_friction_angle"),
                                         soft_max=math.radians(45.0),
                                         description="Friction angle while liquid: 0 runs flat like water, "
                                                     "more lets wet mud stand in a heap and slump only on "
                                                     "steeper slopes")
    liquid_cohesion: FloatProperty(name="Liquid Cohesion", **scene_schema.prop("materials", "liquid_cohesion"),
                                   soft_max=1000.0,
                                   description="Yield stress while liquid, Pa: mud holds its shape until pushed "
                                               "(0: flows at once, like water)")
    liquid_viscosity: FloatProperty(name="Liquid Viscosity", **scene_schema.prop("materials", "liquid_viscosity"),
                                    soft_max=0.2,
                                    precision=4, step=0.1,
                                    description="Kinematic viscosity while liquid, m²/s: thicker, slower mud "
                                                "(0: inviscid, like water; honey is roughly 0.005)")


class SimcoreEmitter(bpy.types.PropertyGroup):
    material: PointerProperty(type=SimcoreMaterial)
    behavior: EnumProperty(name="Behavior", default="ONE_SHOT", items=[
        ("ONE_SHOT", "One-Shot", "Fill the shape once, at the start frame"),
        ("CONTINUOUS", "Continuous", "Keep the shape full from the start to the end frame: a steady inflow"),
    ])
    start_frame: IntProperty(name="Start", **scene_schema.prop("emitters", "start_frame"),
                             description="First frame of emission")
    end_frame: IntProperty(name="End", default=48, min=1, description="Last frame of a continuous emission")
    velocity: FloatVectorProperty(name="Initial Velocity", subtype="VELOCITY", size=3,
                                  description="Velocity of the emitted material, m/s (world space)")
    shape: EnumProperty(name="Shape", items=SHAPES, default="MESH")
    use_moisture: BoolProperty(name="Override Moisture", default=False,
                               description="Give this emitter's particles their own initial moisture instead "
                                           "of the material's")
    moisture: FloatProperty(name="Moisture",
                            **scene_schema.prop("emitters", "moisture", default=0.0), subtype="FACTOR",
                            description="Initial moisture of the particles this emitter makes, 0 dry to 1 "
                                        "soaked (instead of the material's)")


class SimcoreCollider(bpy.types.PropertyGroup):
    friction: FloatProperty(name="Friction", **scene_schema.prop("colliders", "friction"), soft_max=2.0,
                            description="Coulomb friction coefficient of the surface (0: free slip)")
    shape: EnumProperty(name="Shape", items=SHAPES, default="MESH")


class SimcoreDust(bpy.types.PropertyGroup):
    """``[dust]``: the Eulerian dust cloud (paper §4.2, Eq. 14)."""

    diffusion: FloatProperty(name="Diffusion", **scene_schema.prop("dust", "diffusion"), soft_max=0.1, precision=4,
                             description="Diffusion coefficient of the cloud, m²/s (lambda of Eq. 14)")
    dissipation: FloatProperty(name="Dissipation", **scene_schema.prop("dust", "dissipation"), soft_max=10.0,
                               description="Rate at which the cloud fades, 1/s (d of Eq. 14; 0 in the paper)")
    air_drag: FloatProperty(name="Air Drag", **scene_schema.prop("dust", "air_drag"), soft_max=50.0,
                            description="Rate, 1/s, at which the cloud's velocity relaxes toward the wind's")
    settling_speed: FloatProperty(name="Settling Speed", unit="VELOCITY",
                                  **scene_schema.prop("dust", "settling_speed"),
                                  soft_max=1.0, precision=3,
                                  description="Speed at which the cloud sinks: gravity less buoyancy, m/s")


def _transition(name: str, default: float) -> dict:
    """A ``[transitions]`` threshold's property: the engine's bounds (its open lower bound as
    1e-6) and the add-on's own default, Table 1's "Interaction 2" (the engine has none: an
    absent threshold is a test switched off)."""
    return scene_schema.prop("transitions", name, open_min=1e-6, default=default)


class SimcoreTransitions(bpy.types.PropertyGroup):
    """``[transitions]``: grains to dust and cloud and back, global to the scene (paper §5,
    thresholds of Table 1). A threshold whose switch is off is left out: its test is off."""

    use_u_max: BoolProperty(name="Lift-Off", default=True, description="Test the lift-off speed (u_th^max)")
    u_max: FloatProperty(name="Lift-Off Speed", unit="VELOCITY", **_transition("u_max", 2.0),
                         soft_max=20.0, description="Particle to cloud: any grain or dust particle at the "
                                                    "surface faster than this becomes cloud (u_th^max)")
    use_u_rel: BoolProperty(name="Breakup", default=True, description="Test the relative speed (u_th^rel)")
    u_rel: FloatProperty(name="Relative Speed", unit="VELOCITY", **_transition("u_rel", 0.2),
                         soft_max=5.0, description="Particle to cloud or dust particles: the speed relative "
                                                   "to its neighbours (Eq. 16) that breaks a grain (u_th^rel)")
    use_rho_th: BoolProperty(name="Condensation", default=True,
                             description="Let the cloud condense into dust particles (rho_th)")
    rho_th: FloatProperty(name="Condense Density", **_transition("rho_th", 0.02), soft_max=1.0,
                          precision=3, description="Cloud to dust particles: the gathered density (Eq. 17), "
                                                   "kg/m³, above which the cloud condenses (rho_th)")
    u_min: FloatProperty(name="Settle Speed", unit="VELOCITY", **_transition("u_min", 0.03), soft_max=1.0,
                         precision=3, description="The cloud condenses only where it is slower than this "
                                                  "(u_th^min); below the lift-off speed")
    beta: FloatProperty(name="Beta", **scene_schema.prop("transitions", "beta", min=0.04, max=1.0), precision=3,
                        description="Share of the gathered cloud that condenses (beta of Eq. 17-18, "
                                    "above 1/Neighbourhood; 1 conserves mass)")
    neighbourhood: EnumProperty(name="Neighbourhood",
                                default=str(scene_schema.default("transitions", "neighbourhood")), items=[
        ("8", "2×2×2", "Gather the cloud over 8 cells"),
        ("27", "3×3×3", "Gather the cloud over 27 cells (the paper's)"),
    ], description="The cells the cloud is gathered over (N of Eq. 17)")
    alpha_min: FloatProperty(name="Alpha Min",
                             **scene_schema.prop("transitions", "alpha_min", open_min=0.001), precision=3,
                             description="Smallest mass fraction of a dust particle broken from a grain "
                                         "(alpha of Eq. 15)")
    alpha_max: FloatProperty(name="Alpha Max",
                             **scene_schema.prop("transitions", "alpha_max", open_min=0.001), precision=3,
                             description="Largest mass fraction of a dust particle broken from a grain; "
                                         "at least Alpha Min")


class SimcoreMoisture(bpy.types.PropertyGroup):
    """``[moisture]``: moisture spreading between particles, and grains turning liquid (mud)
    above a threshold and back."""

    gamma: FloatProperty(name="Diffusion", **scene_schema.prop("moisture", "gamma"), soft_max=0.1, precision=4,
                         step=0.1, description="How fast moisture spreads from wet particles to the dry ones they "
                                               "touch, m²/s (gamma; 0: it stays where it starts)")
    threshold: FloatProperty(name="Liquid Threshold", **scene_schema.prop("moisture", "threshold", open_min=0.001),
                             subtype="FACTOR",
                             description="Grains wetter than this turn liquid and flow with their material's "
                                         "liquid phase settings: mud (M_th)")
    hysteresis: FloatProperty(name="Hysteresis", **scene_schema.prop("moisture", "hysteresis", min=0.0, max=0.999),
                              soft_max=0.5, precision=3,
                              description="Liquid turns back to grains only below Liquid Threshold minus this: "
                                          "keeps mud at the threshold from flickering between the two "
                                          "(less than the threshold)")
    evaporation: FloatProperty(name="Evaporation",
                               **scene_schema.prop("moisture", "evaporation"), soft_max=1.0, precision=3,
                               description="Rate at which moisture dries out, 1/s: mud dries back into grains "
                                           "(0: never)")


class SimcoreSurface(bpy.types.PropertyGroup):
    """``[surface]``: the liquid's surface mesh, written per frame into the cache."""

    refinement: IntProperty(name="Refinement", **scene_schema.prop("surface", "refinement"),
                            description="Mesh cells per simulation cell along each axis: higher gives a "
                                        "smoother, more detailed surface, slower and with larger files")
    adaptivity: FloatProperty(name="Adaptivity", **scene_schema.prop("surface", "adaptivity"), subtype="FACTOR",
                              description="Merges flat parts of the surface into fewer, larger triangles "
                                          "(0: an even mesh; 1: the fewest triangles)")
    velocity: BoolProperty(name="Velocity", **scene_schema.prop("surface", "velocity"),
                           description="Store each vertex's velocity in the mesh files: the loaded mesh's "
                                       "'velocity' attribute, for motion blur")


class SimcoreDomain(bpy.types.PropertyGroup):
    resolution: IntProperty(name="Resolution", **scene_schema.prop("domain", "resolution"), soft_max=256,
                            description="Grid cells along the domain's longest side")
    frame_start: IntProperty(name="Start", default=1, min=1,
                             description="First frame of the bake (its initial state)")
    frame_end: IntProperty(name="End",
                           **scene_schema.prop("scene", "frames"), description="Last frame of the bake")
    seed: IntProperty(name="Seed", **scene_schema.prop("scene", "seed"),
                      description="Seed of the bake's random choices (the emitters' jitter, the transitions' "
                                  "pieces): another seed gives another sample of the same shot")
    deterministic: BoolProperty(name="Deterministic", **scene_schema.prop("solver", "deterministic"),
                                description="Bit-for-bit repeatable bakes on this backend and machine "
                                            "(fixed-order sums, a little slower)")
    transfer: EnumProperty(name="Transfer",
                           default=scene_schema.default("solver", "transfer").upper(), items=[
        ("APIC", "APIC", "Affine particle-in-cell: keeps rotation and detail, no noise (recommended)"),
        ("FLIP", "FLIP", "Lively, a little noisy; blended with PIC by FLIP Blend"),
        ("PIC", "PIC", "Very smooth and dissipative"),
    ])
    flip_blend: FloatProperty(name="FLIP Blend", **scene_schema.prop("solver", "flip_blend"),
                              description="FLIP fraction of the FLIP/PIC blend")
    wall_friction: FloatProperty(name="Wall Friction",
                                 **scene_schema.prop("domain", "wall_friction"), soft_max=2.0,
                                 description="Friction coefficient of the domain's walls")
    cfl: FloatProperty(name="CFL", **scene_schema.prop("solver", "cfl", open_min=0.01),
                       description="The most cells material may travel in one substep")
    max_substeps: IntProperty(name="Max Substeps", **scene_schema.prop("solver", "max_substeps"),
                              description="The most substeps per frame")
    backend: EnumProperty(name="Backend", default="DEFAULT", items=[
        ("DEFAULT", "Preferences", "The add-on preferences' default backend"),
        ("AUTO", "Auto", "The fastest backend this machine has"),
        ("CPU", "CPU", ""), ("CUDA", "CUDA", ""), ("VULKAN", "Vulkan", ""), ("METAL", "Metal", ""),
    ])
    cache_directory: StringProperty(name="Cache", subtype="DIR_PATH", default="//simcore_cache",
                                    options={"PATH_SUPPORTS_BLEND_RELATIVE"},
                                    description="Folder of the bake ('//' is the .blend file's folder; an unsaved "
                                                "file bakes into a temporary folder)")
    use_dust: BoolProperty(name="Dust", default=False, description="Simulate the Eulerian dust cloud")
    dust: PointerProperty(type=SimcoreDust)
    use_transitions: BoolProperty(name="Transitions", default=False,
                                  description="Let grains become dust and the cloud condense into dust particles "
                                              "(needs a granular emitter)")
    transitions: PointerProperty(type=SimcoreTransitions)
    use_moisture: BoolProperty(name="Moisture", default=False,
                               description="Let moisture spread between particles and turn grains wetter than "
                                           "the threshold liquid (mud)")
    moisture: PointerProperty(type=SimcoreMoisture)
    use_surface: BoolProperty(name="Liquid Surface", default=True,
                              description="Mesh the liquid's surface every frame (needs a Liquid material or "
                                          "Moisture on)")
    surface: PointerProperty(type=SimcoreSurface)
    # The last bake's outcome, as the panel shows it (saved with the file).
    bake_state: StringProperty(name="Bake State", description="starting, running, done, stopped or failed")
    bake_frame: IntProperty(name="Baked Frame", description="The last frame written")
    bake_message: StringProperty(name="Message")
    bake_error: StringProperty(name="Error")
    # The objects that show this domain's cache (see loader.py).
    particles_object: PointerProperty(type=bpy.types.Object, name="Particles")
    dust_object: PointerProperty(type=bpy.types.Object, name="Dust")
    liquid_object: PointerProperty(type=bpy.types.Object, name="Liquid")


def _explosion_changed(settings, _context):
    """An explosion's Empty is drawn as a sphere: its size is the blast's radius."""
    obj = settings.id_data
    if settings.explosion and obj.type == "EMPTY":
        obj.empty_display_type = "SPHERE"


class SimcoreForce(bpy.types.PropertyGroup):
    """The simcore side of a Wind or Vortex force field, or the explosion marker of an Empty."""

    export: BoolProperty(name="Export", default=True,
                         description="Export this force field to the simcore scene")
    use_frame_range: BoolProperty(name="Frame Range", default=False,
                                  description="Act only from Start to End (else during the whole bake)")
    start_frame: IntProperty(name="Start", **scene_schema.prop("forces", "start_frame", cast=int),
                             description="First frame the force acts")
    end_frame: IntProperty(name="End", default=48, min=1, description="Last frame the force acts")
    particle_drag: FloatProperty(name="Particle Drag",
                                 **scene_schema.prop("forces", "particle_drag"), soft_max=20.0,
                                 description="Drag rate of the wind on surface grains, 1/s "
                                             "(0: only the dust cloud feels it)")
    radius: FloatProperty(name="Core Radius", subtype="DISTANCE", default=0.25, min=1e-4, soft_max=10.0,
                          description="Vortex: the radius at which the tangential speed is largest")
    updraft: FloatProperty(name="Updraft", unit="VELOCITY", **scene_schema.prop("forces.vortex", "updraft"),
                           soft_min=-10.0, soft_max=10.0,
                           description="Vortex: speed along the object's +Z on the axis (negative: down)")
    inflow: FloatProperty(name="Inflow", unit="VELOCITY", **scene_schema.prop("forces.vortex", "inflow"),
                          soft_min=-10.0, soft_max=10.0,
                          description="Vortex: speed toward the axis at the core radius (negative: outward)")
    explosion: BoolProperty(name="Explosion", default=False, update=_explosion_changed,
                            description="This Empty is a simcore explosion: a radial kick at its location, "
                                        "reaching as far as its size")
    frame: IntProperty(name="Frame", **scene_schema.prop("forces.explosion", "frame"),
                       description="The frame at whose start it goes off")
    strength: FloatProperty(name="Strength", unit="VELOCITY", **scene_schema.prop("forces.explosion", "strength"),
                            soft_max=50.0,
                            description="The kick at the centre, m/s, falling linearly to zero at the radius")


def _role_changed(settings, _context):
    """Domains and emitters are drawn as wireframes and not rendered, like Blender's fluids."""
    obj = settings.id_data
    helper = settings.role in ("DOMAIN", "EMITTER")
    obj.display_type = "WIRE" if helper else "TEXTURED"
    obj.hide_render = helper


class SimcoreObject(bpy.types.PropertyGroup):
    role: EnumProperty(name="Type", items=ROLES, default="NONE", update=_role_changed)
    domain: PointerProperty(type=SimcoreDomain)
    emitter: PointerProperty(type=SimcoreEmitter)
    collider: PointerProperty(type=SimcoreCollider)
    force: PointerProperty(type=SimcoreForce)


CLASSES = (SimcoreMaterial, SimcoreEmitter, SimcoreCollider, SimcoreDust, SimcoreTransitions, SimcoreMoisture,
           SimcoreSurface, SimcoreDomain, SimcoreForce, SimcoreObject)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.simcore = PointerProperty(type=SimcoreObject)


def unregister():
    del bpy.types.Object.simcore
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
