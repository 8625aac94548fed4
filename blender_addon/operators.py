"""The add-on's operators: bake (modal in the UI, blocking in background mode), cancel,
resume, rebuild the liquid surface (the same way), free, load, and export-and-validate."""

from __future__ import annotations

import signal
import sys
import threading
import time

import bpy
from bpy.props import BoolProperty, StringProperty

from . import baking, cache, engine, export, loader, paths, preferences

POLL_SECONDS = 0.25


def find_domain(context, name: str = ""):
    """The domain named ``name``, else the active object if it is a domain, else the scene's
    only domain; raise ValueError saying what is missing."""
    if name:
        obj = context.scene.objects.get(name)
        if obj is None or obj.simcore.role != "DOMAIN":
            raise ValueError(f'no simcore domain "{name}" in scene "{context.scene.name}"')
        return obj
    active = context.view_layer.objects.active if context.view_layer else None
    if active is not None and active.simcore.role == "DOMAIN":
        return active
    domains = [obj for obj in context.scene.objects if obj.simcore.role == "DOMAIN"]
    if len(domains) != 1:
        raise ValueError("no simcore domain in the scene" if not domains else
                         f"{len(domains)} simcore domains: choose one ({', '.join(o.name for o in domains)})")
    return domains[0]


class _DomainOperator:
    domain: StringProperty(name="Domain", description="The domain object (empty: the active or only one)",
                           options={"SKIP_SAVE"})

    def _domain(self, context):
        try:
            return find_domain(context, self.domain)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return None


class _SessionOperator(_DomainOperator):
    """Runs a :class:`baking.BakeSession`: modal in the UI, blocking without a window."""

    remesh = False  # the session's kind: a bake, or simcore mesh

    def invoke(self, context, _event):
        if context.window is None:  # no event loop to drive a modal operator
            return self.execute(context)
        self.session = self._start(context)
        if self.session is None:
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(POLL_SECONDS, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self.session.cancel()
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        running = self.session.update(context)
        _redraw(context)
        if running:
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        return self._finish(self.session)

    def cancel(self, context):
        """Blender is closing or the operator is aborted: stop the solver too."""
        self.session.cancel()
        context.window_manager.event_timer_remove(self._timer)
        baking.SESSIONS.pop(self.session.domain_name, None)

    def execute(self, context):
        """Blocking: for ``blender -b FILE --python-expr "import bpy; bpy.ops.simcore.bake()"``.
        Ctrl+C stops the bake after the current frame, like Esc in the UI."""
        session = self._start(context)
        if session is None:
            return {"CANCELLED"}
        shown = None
        # Ctrl+C sets a flag rather than raising KeyboardInterrupt, which Blender may swallow
        # when it lands inside one of its own calls (loading a frame, say).
        interrupted = threading.Event()
        try:
            previous = signal.signal(signal.SIGINT, lambda *_: interrupted.set())
        except ValueError:  # not the main thread: no signal handling here
            previous = None
        try:
            stopping = False
            while session.update(context):
                if interrupted.is_set() and not stopping:
                    print("simcore: stopping after the current frame", flush=True)
                    session.cancel()
                    stopping = True
                shown = _print_once(session.summary(), shown)
                time.sleep(POLL_SECONDS)
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
        _print_once(session.summary(), shown)
        return self._finish(session)

    def _start(self, context):
        domain = self._domain(context)
        if domain is None:
            return None
        try:
            return baking.BakeSession(context, domain, resume=getattr(self, "resume", False), remesh=self.remesh)
        except baking.BakeError as exc:
            if not self.remesh:  # a surface that cannot be rebuilt leaves the bake as it is
                settings = domain.simcore.domain
                settings.bake_state, settings.bake_error = "failed", str(exc)
            self.report({"ERROR"}, str(exc))
            return None

    def _finish(self, session):
        status = session.status
        if status.state == "done":
            self.report({"INFO"}, f"simcore: {session.summary()}")
            return {"FINISHED"}
        if status.state == "stopped":
            then = "Rebuild Surface meshes them all again" if self.remesh else "Resume continues the bake"
            self.report({"WARNING"}, f"simcore: {session.summary()}; {then}")
            return {"FINISHED"}
        self.report({"ERROR"}, f"simcore: {session.error()}")
        return {"CANCELLED"}


class SIMCORE_OT_bake(_SessionOperator, bpy.types.Operator):
    """Bake the domain's simulation with simcore in a separate process (Esc stops it after the current frame)"""

    bl_idname = "simcore.bake"
    bl_label = "Bake"

    resume: BoolProperty(name="Resume", options={"SKIP_SAVE"},
                         description="Continue the interrupted bake from its last finished frame")


class SIMCORE_OT_rebuild_surface(_SessionOperator, bpy.types.Operator):
    """Mesh the baked frames' liquid surface again with the current Refinement and Adaptivity (no simulation)"""

    bl_idname = "simcore.rebuild_surface"
    bl_label = "Rebuild Surface"
    remesh = True


class SIMCORE_OT_cancel_bake(_DomainOperator, bpy.types.Operator):
    """Stop the running bake after the frame being written"""

    bl_idname = "simcore.cancel_bake"
    bl_label = "Stop Bake"

    def execute(self, context):
        domain = self._domain(context)
        session = baking.SESSIONS.get(domain.name) if domain else None
        if session is None:
            self.report({"WARNING"}, "no bake is running")
            return {"CANCELLED"}
        session.cancel()
        return {"FINISHED"}


class SIMCORE_OT_free_bake(_DomainOperator, bpy.types.Operator):
    """Delete the files of the bake (exactly those its manifest lists, through simcore free)"""

    bl_idname = "simcore.free_bake"
    bl_label = "Free Bake"

    def execute(self, context):
        domain = self._domain(context)
        if domain is None:
            return {"CANCELLED"}
        if domain.name in baking.SESSIONS:
            self.report({"ERROR"}, "stop the bake first")
            return {"CANCELLED"}
        folder = paths.cache_folder(domain)
        try:
            manifest = cache.read_manifest(folder)
            said = engine.free(preferences.solver_command(context), folder)
        except (cache.CacheError, engine.SolverError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        loader.show_frames(domain, (manifest["frame_start"], manifest["frame_start"] - 1))
        settings = domain.simcore.domain
        settings.bake_state, settings.bake_frame = "", 0
        settings.bake_message, settings.bake_error = f"freed: {said.split(': ', 1)[-1]}", ""
        self.report({"INFO"}, f"simcore: {said}")
        return {"FINISHED"}


class SIMCORE_OT_load_cache(_DomainOperator, bpy.types.Operator):
    """Load the domain's cache as render-safe objects (particles, dust, liquid)"""

    bl_idname = "simcore.load_cache"
    bl_label = "Load Cache"

    def execute(self, context):
        domain = self._domain(context)
        if domain is None:
            return {"CANCELLED"}
        try:
            layers = loader.load_cache(context, domain)
        except (cache.CacheError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"simcore: loaded {', '.join(layers) or 'no layers'}")
        return {"FINISHED"}


class SIMCORE_OT_export_scene(_DomainOperator, bpy.types.Operator):
    """Write the scene file into the cache folder and check it with 'simcore validate'"""

    bl_idname = "simcore.export_scene"
    bl_label = "Export and Validate"

    def execute(self, context):
        domain = self._domain(context)
        if domain is None:
            return {"CANCELLED"}
        try:
            result = export.export_scene(context, domain)
        except (export.ExportError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        try:
            summary = engine.validate(preferences.solver_command(context), result.scene_path)
        except engine.SolverError as exc:
            self.report({"ERROR"}, result.describe(str(exc)))
            return {"CANCELLED"}
        domain.simcore.domain.bake_message = summary.splitlines()[0]
        self.report({"INFO"}, summary.replace("\n", "; "))
        return {"FINISHED"}


def _print_once(line: str, previous: str | None) -> str:
    if line != previous:
        print(f"simcore: {line}", file=sys.stdout, flush=True)
    return line


def _redraw(context) -> None:
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type in {"PROPERTIES", "VIEW_3D", "STATUSBAR"}:
                area.tag_redraw()


CLASSES = (SIMCORE_OT_bake, SIMCORE_OT_rebuild_surface, SIMCORE_OT_cancel_bake, SIMCORE_OT_free_bake,
           SIMCORE_OT_load_cache, SIMCORE_OT_export_scene)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
