"""Panels: a simcore panel in the Physics properties (with sub-panels per role), a compact
tab in the 3D View's sidebar, and the bake's progress in the status bar."""

from __future__ import annotations

import bpy

from . import baking, export, geometry_nodes, loader, paths, presets, shading

SHAPED = {"MESH", "CURVE", "SURFACE", "META", "FONT"}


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
    col.prop(settings, "transfer")
    if settings.transfer == "FLIP":
        col.prop(settings, "flip_blend")
    col.prop(settings, "wall_friction")
    col.prop(settings, "backend")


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
        for name in ("Display Fraction", "Radius Scale"):
            key = geometry_nodes.input_identifier(modifier.node_group, name)
            col.prop(modifier, f'["{key}"]', text=name)
    dust = settings.dust_object
    node = shading.dust_node(dust.active_material) if dust else None
    if node is not None:
        col.prop(node.inputs["Color"], "default_value", text="Dust Color")
        col.prop(node.inputs["Density"], "default_value", text="Dust Density")
    if modifier is None and node is None and settings.liquid_object is None:
        col.label(text="Bake or load a cache to show it")


def draw_material(layout, obj) -> None:
    material = obj.simcore.emitter.material
    row = layout.row(align=True)
    row.menu(presets.SIMCORE_MT_material_presets.__name__, text=presets.SIMCORE_MT_material_presets.bl_label)
    row.operator(presets.SIMCORE_OT_material_preset_add.bl_idname, text="", icon="ADD")
    remove = row.operator(presets.SIMCORE_OT_material_preset_add.bl_idname, text="", icon="REMOVE")
    remove.remove_active = True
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


def draw_emission(layout, obj) -> None:
    settings = obj.simcore.emitter
    col = layout.column()
    col.prop(settings, "behavior")
    sub = col.column(align=True)
    sub.prop(settings, "start_frame", text="Frame Start")
    if settings.behavior == "CONTINUOUS":
        sub.prop(settings, "end_frame", text="End")
    col.prop(settings, "velocity")
    col.prop(settings, "shape")


def draw_collider(layout, obj) -> None:
    settings = obj.simcore.collider
    col = layout.column()
    col.prop(settings, "friction")
    col.prop(settings, "shape")
    if export.may_move(obj):
        col.label(text="Animated: its motion is sampled every frame", icon="ANIM")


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


class SIMCORE_PT_domain_phases(_RolePanel, bpy.types.Panel):
    bl_label = "Phases"
    role = "DOMAIN"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        settings = self.setup(context).simcore.domain
        col = self.layout.column()
        col.prop(settings, "use_dust")
        col.prop(settings, "use_transitions")
        col.prop(settings, "use_moisture")
        col.label(text="Kept for the solver's dust, transition and moisture phases", icon="INFO")


class SIMCORE_PT_domain_display(_RolePanel, bpy.types.Panel):
    bl_label = "Display"
    role = "DOMAIN"

    def draw(self, context):
        draw_display(self.layout, self.setup(context))


class SIMCORE_PT_emitter_material(_RolePanel, bpy.types.Panel):
    bl_label = "Material"
    role = "EMITTER"

    def draw(self, context):
        draw_material(self.layout, self.setup(context))


class SIMCORE_PT_emitter_transitions(_RolePanel, bpy.types.Panel):
    bl_label = "Transitions"
    bl_parent_id = "SIMCORE_PT_emitter_material"
    bl_options = {"DEFAULT_CLOSED"}
    role = "EMITTER"

    def draw(self, context):
        material = self.setup(context).simcore.emitter.material
        col = self.layout.column()
        for name in ("u_max_th", "u_rel_th", "rho_th", "u_min_th"):
            col.prop(material, name)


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
            draw_material(layout, obj)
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
    SIMCORE_PT_physics, SIMCORE_PT_domain_settings, SIMCORE_PT_domain_bake, SIMCORE_PT_domain_phases,
    SIMCORE_PT_domain_display, SIMCORE_PT_emitter_material, SIMCORE_PT_emitter_transitions, SIMCORE_PT_emitter,
    SIMCORE_PT_collider, SIMCORE_PT_sidebar,
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.STATUSBAR_HT_header.append(draw_status)


def unregister():
    bpy.types.STATUSBAR_HT_header.remove(draw_status)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
