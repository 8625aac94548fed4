"""Panels: a simcore panel in the Physics properties (with sub-panels per role), a simcore
Force panel there for force fields and explosion Empties, a compact tab in the 3D View's
sidebar, and the bake's progress in the status bar."""

from __future__ import annotations

import bpy

from . import baking, export, geometry_nodes, loader, paths, presets, shading

SHAPED = {"MESH", "CURVE", "SURFACE", "META", "FONT"}
#: A material's settings for while it is liquid (kind Liquid, or grains wetter than the threshold).
LIQUID_PHASE = ("liquid_friction_angle", "liquid_cohesion", "liquid_viscosity")


# -- drawing, shared by the Physics panels and the sidebar -------------------------------------------
def draw_domain_settings(layout, domain) -> None:
    settings = domain.simcore.domain
    col = layout.column()
    col.prop(settings, "resolution")
    size = max(domain.dimensions) / settings.resolution if settings.resolution else 0.0
    col.label(text=f"Cell size {size:.3g} m", icon="MESH_GRID")
    sub = col.column(align=True)
    sub.prop(settings, "frame_start", text="Frame Start")
    sub.prop(settings, "frame_end", text="End")
    col.prop(settings, "seed")
    col.prop(settings, "transfer")
    if settings.transfer == "FLIP":
        col.prop(settings, "flip_blend")
    col.prop(settings, "wall_friction")
    col.prop(settings, "backend")
    col.prop(settings, "deterministic")


def draw_bake(layout, domain) -> None:
    settings = domain.simcore.domain
    col = layout.column()
    col.prop(settings, "cache_directory", text="Cache")
    if paths.is_temporary(settings.cache_directory):
        col.label(text=f"Unsaved file: baking into {paths.cache_folder(domain)}", icon="INFO")
    session = baking.SESSIONS.get(domain.name)
    if session is not None:
        col.progress(factor=session.status.fraction, type="BAR", text=session.summary())
        col.operator("simcore.cancel_bake", text="Stop", icon="CANCEL").domain = domain.name
        return
    row = col.row(align=True)
    row.operator("simcore.bake", text="Bake", icon="PHYSICS").domain = domain.name
    sub = row.row(align=True)
    sub.enabled = settings.bake_frame > 0  # a bake wrote frames: continue it (or extend it to a new end)
    resume = sub.operator("simcore.bake", text="Resume", icon="PLAY")
    resume.domain, resume.resume = domain.name, True
    row = col.row(align=True)
    row.operator("simcore.free_bake", icon="TRASH").domain = domain.name
    row.operator("simcore.load_cache", icon="IMPORT").domain = domain.name
    col.operator("simcore.export_scene", icon="CHECKMARK").domain = domain.name
    if settings.bake_error:
        box = col.box()
        box.alert = True
        box.label(text=settings.bake_error, icon="ERROR")
    elif settings.bake_state:
        state = {"done": "Baked", "stopped": "Stopped", "failed": "Failed"}.get(settings.bake_state,
                                                                                 settings.bake_state.title())
        col.label(text=f"{state}: frames {settings.frame_start}-{settings.bake_frame}", icon="INFO")
    elif settings.bake_message:
        col.label(text=settings.bake_message, icon="INFO")


def draw_display(layout, domain) -> None:
    settings = domain.simcore.domain
    col = layout.column()
    particles = settings.particles_object
    modifier = particles.modifiers.get(loader.MODIFIER) if particles else None
    if modifier is not None and modifier.node_group is not None:
        for name in ("Display Fraction", "Radius Scale", "Liquid Particles"):
            if geometry_nodes.has_input(modifier.node_group, name):  # a group of an older add-on lacks some
                key = geometry_nodes.input_identifier(modifier.node_group, name)
                col.prop(modifier, f'["{key}"]', text=name)
    dust = settings.dust_object
    node = shading.dust_node(dust.active_material) if dust else None
    if node is not None:
        col.prop(node.inputs["Color"], "default_value", text="Dust Color")
        col.prop(node.inputs["Density"], "default_value", text="Dust Density")
    if modifier is None and node is None and settings.liquid_object is None:
        col.label(text="Bake or load a cache to show it")


def draw_dust(layout, domain) -> None:
    settings = domain.simcore.domain
    col = layout.column()
    col.active = settings.use_dust
    for name in export.DUST_KEYS:
        col.prop(settings.dust, name)


def draw_transitions(layout, domain, scene) -> None:
    settings = domain.simcore.domain
    values = settings.transitions
    draw_presets(layout, presets.SIMCORE_MT_transition_presets, presets.SIMCORE_OT_transition_preset_add)
    col = layout.column()
    col.active = settings.use_transitions
    for key, switch in export.OPTIONAL_THRESHOLDS:
        row = col.row(align=True, heading=values.bl_rna.properties[switch].name)
        row.prop(values, switch, text="")
        sub = row.row(align=True)
        sub.active = getattr(values, switch)
        sub.prop(values, key)
    condense = col.column()
    condense.active = values.use_rho_th
    condense.prop(values, "u_min")
    condense.prop(values, "beta")
    condense.prop(values, "neighbourhood")
    breakup = col.column(align=True)
    breakup.active = values.use_u_rel
    breakup.prop(values, "alpha_min")
    breakup.prop(values, "alpha_max", text="Max")
    if settings.use_transitions and not export.has_granular_emitter(scene):
        col.label(text="No granular emitter: exported as off", icon="INFO")


def draw_moisture(layout, domain, scene) -> None:
    settings = domain.simcore.domain
    col = layout.column()
    col.active = settings.use_moisture
    for name in export.MOISTURE_KEYS:
        col.prop(settings.moisture, name)
    if settings.use_moisture and not export.has_granular_emitter(scene):
        col.label(text="No granular emitter: exported as off", icon="INFO")


def draw_surface(layout, domain, scene) -> None:
    settings = domain.simcore.domain
    col = layout.column()
    col.active = settings.use_surface
    for name in export.SURFACE_KEYS:
        col.prop(settings.surface, name)
    if settings.use_surface and not export.can_be_liquid(scene, settings):
        col.label(text="No liquid (a Liquid material or Moisture): exported as off", icon="INFO")
    row = layout.row()
    row.enabled = settings.bake_frame > 0 and domain.name not in baking.SESSIONS  # frames to mesh, no bake
    row.operator("simcore.rebuild_surface", icon="MOD_FLUIDSIM").domain = domain.name


def draw_presets(layout, menu, add_operator) -> None:
    """A preset menu with its save and remove buttons."""
    row = layout.row(align=True)
    row.menu(menu.__name__, text=menu.bl_label)
    row.operator(add_operator.bl_idname, text="", icon="ADD")
    row.operator(add_operator.bl_idname, text="", icon="REMOVE").remove_active = True


def draw_force(layout, obj) -> None:
    """A Wind or Vortex field's simcore settings, and an Empty's explosion marker."""
    settings = obj.simcore.force
    col = layout.column()
    kind = export.field_kind(obj)
    if kind is not None:
        col.prop(settings, "export", text=f"Export {kind.title()}")
        sub = col.column()
        sub.active = settings.export
        sub.label(text=export.describe_field(obj), icon="FORCE_WIND" if kind == "WIND" else "FORCE_VORTEX")
        sub.prop(settings, "use_frame_range")
        if settings.use_frame_range:
            frames = sub.column(align=True)
            frames.prop(settings, "start_frame", text="Frame Start")
            frames.prop(settings, "end_frame", text="End")
        sub.prop(settings, "particle_drag")
        if kind == "VORTEX":
            for name in ("radius", "updraft", "inflow"):
                sub.prop(settings, name)
    if obj.type == "EMPTY":
        col.prop(settings, "explosion")
        if settings.explosion:
            col.prop(settings, "frame")
            col.prop(settings, "strength")
            col.label(text=f"Radius {export.explosion_radius(obj):.3g} m: the Empty's size", icon="SPHERE")


def draw_material(layout, obj, scene) -> None:
    material = obj.simcore.emitter.material
    draw_presets(layout, presets.SIMCORE_MT_material_presets, presets.SIMCORE_OT_material_preset_add)
    col = layout.column()
    col.prop(material, "kind")
    col.prop(material, "density")
    col.prop(material, "particles_per_cell")
    granular = col.column()
    granular.active = material.kind == "GRANULAR"
    granular.prop(material, "friction_angle")
    granular.prop(material, "cohesion")
    granular.prop(material, "grain_radius")
    col.prop(material, "moisture")
    liquid = col.column()
    liquid.active = material.kind == "LIQUID" or moisture_on(scene)
    for name in LIQUID_PHASE:
        liquid.prop(material, name)


def moisture_on(scene) -> bool:
    """Whether the scene's domain has Moisture on: then wet grains can turn liquid."""
    return any(obj.simcore.role == "DOMAIN" and obj.simcore.domain.use_moisture for obj in scene.objects)


def draw_emission(layout, obj) -> None:
    settings = obj.simcore.emitter
    col = layout.column()
    col.prop(settings, "behavior")
    sub = col.column(align=True)
    sub.prop(settings, "start_frame", text="Frame Start")
    if settings.behavior == "CONTINUOUS":
        sub.prop(settings, "end_frame", text="End")
    col.prop(settings, "velocity")
    row = col.row(align=True, heading="Override Moisture")
    row.prop(settings, "use_moisture", text="")
    sub = row.row(align=True)
    sub.active = settings.use_moisture
    sub.prop(settings, "moisture")
    col.prop(settings, "shape")
    draw_motion(col, obj)


def draw_motion(layout, obj) -> None:
    """Says that an emitter's or collider's transform is animated."""
    if export.may_move(obj):
        layout.label(text="Animated: its motion is sampled every frame", icon="ANIM")


def draw_collider(layout, obj) -> None:
    settings = obj.simcore.collider
    col = layout.column()
    col.prop(settings, "friction")
    col.prop(settings, "shape")
    draw_motion(col, obj)


# -- Physics properties -------------------------------------------------------------------------------
class _Physics:
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "physics"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type in SHAPED


class SIMCORE_PT_physics(_Physics, bpy.types.Panel):
    bl_label = "simcore"

    def draw(self, context):
        self.layout.prop(context.object.simcore, "role", expand=True)


class _RolePanel(_Physics):
    bl_parent_id = "SIMCORE_PT_physics"
    role = ""

    @classmethod
    def poll(cls, context):
        return super().poll(context) and context.object.simcore.role == cls.role

    def setup(self, context):
        """Lay out properties Blender's way; return the object the panel is about."""
        self.layout.use_property_split = True
        self.layout.use_property_decorate = False
        return context.object


class SIMCORE_PT_domain_settings(_RolePanel, bpy.types.Panel):
    bl_label = "Settings"
    role = "DOMAIN"

    def draw(self, context):
        draw_domain_settings(self.layout, self.setup(context))


class SIMCORE_PT_domain_bake(_RolePanel, bpy.types.Panel):
    bl_label = "Bake"
    role = "DOMAIN"

    def draw(self, context):
        draw_bake(self.layout, self.setup(context))


class _PhasePanel(_RolePanel):
    """A domain phase, switched on and off by the checkbox in its header."""

    role = "DOMAIN"
    bl_options = {"DEFAULT_CLOSED"}
    switch = ""

    def draw_header(self, context):
        self.layout.prop(context.object.simcore.domain, self.switch, text="")


class SIMCORE_PT_domain_dust(_PhasePanel, bpy.types.Panel):
    bl_label = "Dust"
    switch = "use_dust"

    def draw(self, context):
        draw_dust(self.layout, self.setup(context))


class SIMCORE_PT_domain_transitions(_PhasePanel, bpy.types.Panel):
    bl_label = "Transitions"
    switch = "use_transitions"

    def draw(self, context):
        draw_transitions(self.layout, self.setup(context), context.scene)


class SIMCORE_PT_domain_moisture(_PhasePanel, bpy.types.Panel):
    bl_label = "Moisture"
    switch = "use_moisture"

    def draw(self, context):
        draw_moisture(self.layout, self.setup(context), context.scene)


class SIMCORE_PT_domain_surface(_PhasePanel, bpy.types.Panel):
    bl_label = "Liquid Surface"
    switch = "use_surface"

    def draw(self, context):
        draw_surface(self.layout, self.setup(context), context.scene)


class SIMCORE_PT_domain_display(_RolePanel, bpy.types.Panel):
    bl_label = "Display"
    role = "DOMAIN"

    def draw(self, context):
        draw_display(self.layout, self.setup(context))


class SIMCORE_PT_emitter_material(_RolePanel, bpy.types.Panel):
    bl_label = "Material"
    role = "EMITTER"

    def draw(self, context):
        draw_material(self.layout, self.setup(context), context.scene)


class SIMCORE_PT_emitter(_RolePanel, bpy.types.Panel):
    bl_label = "Emission"
    role = "EMITTER"

    def draw(self, context):
        draw_emission(self.layout, self.setup(context))


class SIMCORE_PT_collider(_RolePanel, bpy.types.Panel):
    bl_label = "Collider"
    role = "COLLIDER"

    def draw(self, context):
        draw_collider(self.layout, self.setup(context))


class SIMCORE_PT_force(bpy.types.Panel):
    """For Wind and Vortex force fields (any object) and Empties (the explosion marker)."""

    bl_label = "simcore Force"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "physics"

    @classmethod
    def poll(cls, context):
        obj = context.object
        return obj is not None and (obj.type == "EMPTY" or export.field_kind(obj) is not None)

    def draw(self, context):
        self.layout.use_property_split = True
        self.layout.use_property_decorate = False
        draw_force(self.layout, context.object)


# -- 3D View sidebar ----------------------------------------------------------------------------------
class SIMCORE_PT_sidebar(bpy.types.Panel):
    bl_label = "simcore"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "simcore"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type in SHAPED

    def draw(self, context):
        layout, obj = self.layout, context.object
        layout.prop(obj.simcore, "role", text="")
        layout.use_property_split = True
        layout.use_property_decorate = False
        role = obj.simcore.role
        if role == "DOMAIN":
            layout.prop(obj.simcore.domain, "resolution")
            draw_bake(layout, obj)
        elif role == "EMITTER":
            draw_material(layout, obj, context.scene)
            draw_emission(layout, obj)
        elif role == "COLLIDER":
            draw_collider(layout, obj)


# -- status bar ---------------------------------------------------------------------------------------
def draw_status(self, _context) -> None:
    for name, session in baking.SESSIONS.items():
        row = self.layout.row(align=True)
        row.progress(factor=session.status.fraction, type="BAR", text=session.summary())
        row.operator("simcore.cancel_bake", text="", icon="CANCEL").domain = name


CLASSES = (
    SIMCORE_PT_physics, SIMCORE_PT_domain_settings, SIMCORE_PT_domain_bake, SIMCORE_PT_domain_dust,
    SIMCORE_PT_domain_transitions, SIMCORE_PT_domain_moisture, SIMCORE_PT_domain_surface,
    SIMCORE_PT_domain_display, SIMCORE_PT_emitter_material, SIMCORE_PT_emitter, SIMCORE_PT_collider,
    SIMCORE_PT_force, SIMCORE_PT_sidebar,
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.STATUSBAR_HT_header.append(draw_status)


def unregister():
    bpy.types.STATUSBAR_HT_header.remove(draw_status)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
