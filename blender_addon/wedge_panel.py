"""The Wedge panel on the Domain: parameters to vary and their values, the scheduler's address
and the contact sheet's frame; Bake Wedge exports the scene once and runs ``simcore wedge`` in
the background (``wedge.py``), Load Variant shows one variant's cache on the domain.

The settings live in ``object.simcore_wedge`` (a domain's); the running wedges in :data:`RUNNING`.
"""

from __future__ import annotations

from pathlib import Path

import bpy
from bpy.props import CollectionProperty, EnumProperty, IntProperty, PointerProperty, StringProperty

from . import engine, export, loader, operators, paths, preferences, wedge

POLL_SECONDS = 0.5
#: The wedges running in this Blender, by domain object name.
RUNNING: dict[str, wedge.WedgeProcess] = {}


class SimcoreWedgeKey(bpy.types.PropertyGroup):
    key: StringProperty(name="Key", default="materials.sand.friction_angle",
                        description="A dotted scene key (docs/scene-format.md), such as "
                                    "materials.sand.friction_angle")
    values: StringProperty(name="Values", default="30,35,40", description="Its values, separated by commas")


def _variant_items(settings, _context):
    items = [(v["name"], v["name"], ", ".join(f"{k}={x}" for k, x in v.get("values", {}).items()))
             for v in wedge.read_variants(_wedge_folder(settings.id_data))]
    _variant_items.cache = items or [("", "(none baked)", "")]  # Blender needs the strings kept alive
    return _variant_items.cache


class SimcoreWedge(bpy.types.PropertyGroup):
    keys: CollectionProperty(type=SimcoreWedgeKey)
    active_key: IntProperty(name="Active Key")
    folder: StringProperty(name="Wedge Folder", subtype="DIR_PATH", default="//simcore_wedge",
                           options={"PATH_SUPPORTS_BLEND_RELATIVE"},
                           description="A scene file and a cache folder a variant, and wedge.json "
                                       "(on storage the cluster's workers see)")
    scheduler: StringProperty(name="Scheduler", default="",
                              description="tcp://HOST:PORT of a running Dask scheduler; empty: this machine")
    sheet_frame: IntProperty(name="Sheet Frame", default=0, min=0,
                             description="The frame of the contact sheet (DIR/sheet_FFFF.png); 0: none")
    variant: EnumProperty(name="Variant", items=_variant_items, description="The variant Load Variant shows")
    state: StringProperty(name="State")
    message: StringProperty(name="Message")


def _wedge_folder(obj) -> Path:
    setting = obj.simcore_wedge.folder
    return Path(bpy.path.abspath(setting)).resolve() if setting.strip() else paths.cache_folder(obj) / "wedge"


class SIMCORE_OT_wedge_key(operators._DomainOperator, bpy.types.Operator):
    """Add a parameter to vary, or remove the active one"""

    bl_idname = "simcore.wedge_key"
    bl_label = "Wedge Key"
    bl_options = {"REGISTER", "UNDO"}
    remove: bpy.props.BoolProperty(options={"SKIP_SAVE"})

    def execute(self, context):
        domain = self._domain(context)
        if domain is None:
            return {"CANCELLED"}
        settings = domain.simcore_wedge
        if self.remove:
            if settings.keys:
                settings.keys.remove(settings.active_key)
                settings.active_key = max(0, settings.active_key - 1)
        else:
            settings.keys.add()
            settings.active_key = len(settings.keys) - 1
        return {"FINISHED"}


class SIMCORE_OT_bake_wedge(operators._DomainOperator, bpy.types.Operator):
    """Export the scene once and bake every variant with simcore wedge in the background (Esc stops every bake
    after its frame)"""

    bl_idname = "simcore.bake_wedge"
    bl_label = "Bake Wedge"

    def invoke(self, context, _event):
        if self._start(context) is None:
            return {"CANCELLED"}
        if context.window is None:
            return self._wait()
        wm = context.window_manager
        self._timer = wm.event_timer_add(POLL_SECONDS, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        return self._wait() if self._start(context) is not None else {"CANCELLED"}

    def _start(self, context):
        domain = self._domain(context)
        if domain is None:
            return None
        if domain.name in RUNNING:
            self.report({"ERROR"}, f'"{domain.name}" is already baking a wedge')
            return None
        settings, wedge_settings = domain.simcore.domain, domain.simcore_wedge
        varies = [(k.key, k.values) for k in wedge_settings.keys]
        try:
            if not any(key.strip() and values.strip() for key, values in varies):
                raise ValueError("add a parameter to vary, and its values")
            command = preferences.solver_command(context)
            scene = export.export_scene(context, domain)
            backend = settings.backend.lower()
            arch = preferences.preferences(context).backend if backend == "default" else backend
            args = wedge.wedge_arguments(command, scene.scene_path, _wedge_folder(domain), varies, scene.frames,
                                         arch, wedge_settings.scheduler, wedge_settings.sheet_frame)
            process = wedge.WedgeProcess(args, scene.frames, cwd=scene.scene_path.parent)
        except (ValueError, OSError, engine.SolverError) as exc:  # ExportError is a ValueError
            self.report({"ERROR"}, str(exc))
            return None
        self.domain_name = domain.name
        RUNNING[domain.name] = process
        wedge_settings.state, wedge_settings.message = "starting", ""
        return process

    def _update(self) -> bool:
        """Take in the wedge's progress; return whether it still runs."""
        process = RUNNING[self.domain_name]
        process.poll()
        status = process.status
        domain = bpy.data.objects.get(self.domain_name)
        if domain is not None:
            domain.simcore_wedge.state = status.state
            domain.simcore_wedge.message = status.error or status.message
        if status.finished:
            RUNNING.pop(self.domain_name, None)
        return not status.finished

    def _wait(self):
        import time

        while self._update():
            time.sleep(POLL_SECONDS)
        return self._finish()

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            RUNNING[self.domain_name].cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        running = self._update()
        operators._redraw(context)
        if running:
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        return self._finish()

    def _finish(self):
        domain = bpy.data.objects.get(self.domain_name)
        message = domain.simcore_wedge.message if domain is not None else ""
        state = domain.simcore_wedge.state if domain is not None else "failed"
        level = {"done": "INFO", "stopped": "WARNING"}.get(state, "ERROR")
        self.report({level}, f"simcore wedge: {state}{': ' + message if message else ''}")
        return {"FINISHED"} if state in ("done", "stopped") else {"CANCELLED"}


class SIMCORE_OT_cancel_wedge(operators._DomainOperator, bpy.types.Operator):
    """Stop every bake of the wedge after its frame (the finished frames stay; Bake Wedge resumes)"""

    bl_idname = "simcore.cancel_wedge"
    bl_label = "Stop Wedge"

    def execute(self, context):
        domain = self._domain(context)
        if domain is None or domain.name not in RUNNING:
            return {"CANCELLED"}
        RUNNING[domain.name].cancel()
        return {"FINISHED"}


class SIMCORE_OT_load_variant(operators._DomainOperator, bpy.types.Operator):
    """Show the chosen variant's cache on the domain (its Cache folder becomes the variant's)"""

    bl_idname = "simcore.load_variant"
    bl_label = "Load Variant"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        domain = self._domain(context)
        if domain is None:
            return {"CANCELLED"}
        folder = _wedge_folder(domain)
        chosen = [v for v in wedge.read_variants(folder) if v["name"] == domain.simcore_wedge.variant]
        if not chosen:
            self.report({"ERROR"}, f"no variant {domain.simcore_wedge.variant!r} in {folder / wedge.INDEX}")
            return {"CANCELLED"}
        cache = wedge.variant_cache(folder, chosen[0])
        domain.simcore.domain.cache_directory = paths.blend_relative(cache, domain.simcore_wedge.folder)
        try:
            loader.load_cache(context, domain)
        except (OSError, ValueError) as exc:  # CacheError is a ValueError
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"simcore: showing {chosen[0]['name']} ({cache})")
        return {"FINISHED"}


class SIMCORE_UL_wedge_keys(bpy.types.UIList):
    def draw_item(self, _context, layout, _data, item, _icon, _active_data, _active_property, _index=0):
        row = layout.row(align=True)
        row.prop(item, "key", text="", emboss=False)
        row.prop(item, "values", text="")


class SIMCORE_PT_domain_wedge(bpy.types.Panel):
    bl_label = "Wedge"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "physics"
    bl_parent_id = "SIMCORE_PT_physics"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.simcore.role == "DOMAIN"

    def draw(self, context):
        layout, domain = self.layout, context.object
        settings = domain.simcore_wedge
        row = layout.row()
        row.template_list("SIMCORE_UL_wedge_keys", "", settings, "keys", settings, "active_key", rows=3)
        column = row.column(align=True)
        column.operator("simcore.wedge_key", text="", icon="ADD")
        column.operator("simcore.wedge_key", text="", icon="REMOVE").remove = True
        layout.use_property_split = True
        layout.prop(settings, "folder")
        layout.prop(settings, "scheduler")
        layout.prop(settings, "sheet_frame")
        process = RUNNING.get(domain.name)
        if process is not None:
            row = layout.row(align=True)
            row.progress(factor=process.status.fraction, type="BAR", text=process.status.message or "starting")
            row.operator("simcore.cancel_wedge", text="", icon="CANCEL")
        else:
            layout.operator("simcore.bake_wedge", icon="RENDER_ANIMATION")
        if settings.state and process is None:
            layout.label(text=f"{settings.state}: {settings.message}" if settings.message else settings.state)
        row = layout.row(align=True)
        row.prop(settings, "variant")
        row.operator("simcore.load_variant", text="", icon="IMPORT")


CLASSES = (SimcoreWedgeKey, SimcoreWedge, SIMCORE_OT_wedge_key, SIMCORE_OT_bake_wedge, SIMCORE_OT_cancel_wedge,
           SIMCORE_OT_load_variant, SIMCORE_UL_wedge_keys, SIMCORE_PT_domain_wedge)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.simcore_wedge = PointerProperty(type=SimcoreWedge)


def unregister():
    del bpy.types.Object.simcore_wedge
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
