"""The simulation settings stored on Blender objects (``object.simcore``).

An object plays one role: the Domain (the simulated box, its solver and cache settings),
an Emitter (where a material appears, and that material's settings) or a Collider (a solid
obstacle). Units and ranges follow docs/scene-format.md; the exporter (``export.py``)
turns these settings into the scene file.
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
    density: FloatProperty(name="Density", description="Rest density, kg/m³", default=1600.0,
                           min=0.001, max=100000.0, soft_max=5000.0)
    particles_per_cell: IntProperty(name="Particles per Cell", default=8, min=1, max=64,
                                    description="Particles seeded per filled grid cell "
                                                "(8 or 27: one per sub-cell)")
    friction_angle: FloatProperty(name="Friction Angle", subtype="ANGLE", default=math.radians(30.0),
                                  min=0.0, max=math.radians(89.0),
                                  description="Internal friction angle: the steepest slope a heap keeps")
    cohesion: FloatProperty(name="Cohesion", description="Cohesion, Pa: how strongly grains stick together",
                            default=0.0, min=0.0, max=1e6, soft_max=10000.0)
    grain_radius: FloatProperty(name="Grain Radius", subtype="DISTANCE", default=0.0, min=0.0, max=1.0,
                                soft_max=0.05, precision=4,
                                description="Radius of the rendered grains; 0: derived from the grid")
    moisture: FloatProperty(name="Moisture", default=0.0, min=0.0, max=1.0,
                            description="Initial moisture content (0 dry); wet grains stick and turn muddy")
    # The transition thresholds of Table 1 of Gao et al. (the paper's symbols in brackets).
    u_max_th: FloatProperty(name="Lift-Off Speed", unit="VELOCITY", default=2.0, min=0.0,
                            description="Granular to dust: grains faster than this may become dust (u_max^th)")
    u_rel_th: FloatProperty(name="Relative Speed", unit="VELOCITY", default=0.2, min=0.0,
                            description="Granular to dust: the least speed of grains relative to the air "
                                        "(u_rel^th)")
    rho_th: FloatProperty(name="Deposit Density", default=0.02, min=0.0, precision=3,
                          description="Dust to granular: dust denser than this may deposit (rho^th)")
    u_min_th: FloatProperty(name="Settle Speed", unit="VELOCITY", default=0.03, min=0.0, precision=3,
                            description="Dust to granular: dust slower than this may deposit (u_min^th)")


class SimcoreEmitter(bpy.types.PropertyGroup):
    material: PointerProperty(type=SimcoreMaterial)
    behavior: EnumProperty(name="Behavior", default="ONE_SHOT", items=[
        ("ONE_SHOT", "One-Shot", "Fill the shape once, at the start frame"),
        ("CONTINUOUS", "Continuous", "Keep the shape full from the start to the end frame: a steady inflow"),
    ])
    start_frame: IntProperty(name="Start", default=1, min=1, description="First frame of emission")
    end_frame: IntProperty(name="End", default=48, min=1, description="Last frame of a continuous emission")
    velocity: FloatVectorProperty(name="Initial Velocity", subtype="VELOCITY", size=3,
                                  description="Velocity of the emitted material, m/s (world space)")
    shape: EnumProperty(name="Shape", items=SHAPES, default="MESH")


class SimcoreCollider(bpy.types.PropertyGroup):
    friction: FloatProperty(name="Friction", default=0.3, min=0.0, max=10.0, soft_max=2.0,
                            description="Coulomb friction coefficient of the surface (0: free slip)")
    shape: EnumProperty(name="Shape", items=SHAPES, default="MESH")


class SimcoreDomain(bpy.types.PropertyGroup):
    resolution: IntProperty(name="Resolution", default=64, min=4, max=1024, soft_max=256,
                            description="Grid cells along the domain's longest side")
    frame_start: IntProperty(name="Start", default=1, min=1,
                             description="First frame of the bake (its initial state)")
    frame_end: IntProperty(name="End", default=48, min=1, description="Last frame of the bake")
    transfer: EnumProperty(name="Transfer", default="APIC", items=[
        ("APIC", "APIC", "Affine particle-in-cell: keeps rotation and detail, no noise (recommended)"),
        ("FLIP", "FLIP", "Lively, a little noisy; blended with PIC by FLIP Blend"),
        ("PIC", "PIC", "Very smooth and dissipative"),
    ])
    flip_blend: FloatProperty(name="FLIP Blend", default=0.97, min=0.0, max=1.0,
                              description="FLIP fraction of the FLIP/PIC blend")
    wall_friction: FloatProperty(name="Wall Friction", default=0.3, min=0.0, max=10.0, soft_max=2.0,
                                 description="Friction coefficient of the domain's walls")
    cfl: FloatProperty(name="CFL", default=2.0, min=0.01, max=10.0,
                       description="The most cells material may travel in one substep")
    max_substeps: IntProperty(name="Max Substeps", default=64, min=1, max=10000,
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
    use_dust: BoolProperty(name="Dust", default=True, description="Simulate the Eulerian dust cloud")
    use_transitions: BoolProperty(name="Transitions", default=True,
                                  description="Let grains become dust and dust deposit as grains")
    use_moisture: BoolProperty(name="Moisture", default=False,
                               description="Let moisture spread and turn wet material muddy")
    # The last bake's outcome, as the panel shows it (saved with the file).
    bake_state: StringProperty(name="Bake State", description="starting, running, done, stopped or failed")
    bake_frame: IntProperty(name="Baked Frame", description="The last frame written")
    bake_message: StringProperty(name="Message")
    bake_error: StringProperty(name="Error")
    # The objects that show this domain's cache (see loader.py).
    particles_object: PointerProperty(type=bpy.types.Object, name="Particles")
    dust_object: PointerProperty(type=bpy.types.Object, name="Dust")
    liquid_object: PointerProperty(type=bpy.types.Object, name="Liquid")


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


CLASSES = (SimcoreMaterial, SimcoreEmitter, SimcoreCollider, SimcoreDomain, SimcoreObject)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.simcore = PointerProperty(type=SimcoreObject)


def unregister():
    del bpy.types.Object.simcore
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
