"""A bake as the panel and the background command run it.

A :class:`BakeSession` exports the domain's scene (or, to resume, reuses the exported
one, whose SHA-256 the cache checks), starts ``simcore bake`` as a separate process,
copies its progress into the domain's settings for the panel and the status bar, and
loads the cache as frames arrive, so the viewport shows the bake growing. The modal
operator and the blocking one (``operators.py``) both drive it by calling
:meth:`BakeSession.update` until it returns False.

With ``remesh`` the session runs ``simcore mesh`` instead: the finished frames' liquid
surface rebuilt with the domain's current Liquid Surface settings, from the bake's own
scene file (which must be unchanged), and the cache loaded again at the end. It leaves the
bake's state (its frames, its error) as it was.
"""

from __future__ import annotations

import atexit

import bpy

from . import cache, engine, export, loader, paths, preferences

#: The bakes running in this Blender, by domain object name.
SESSIONS: dict[str, BakeSession] = {}


@atexit.register
def _stop_all() -> None:
    """Blender is quitting: let every solver finish its frame and stop, not bake on unseen."""
    for session in list(SESSIONS.values()):
        session.cancel()


class BakeError(RuntimeError):
    """A bake that cannot start (one line for the UI)."""


class BakeSession:
    def __init__(self, context, domain, resume: bool = False, remesh: bool = False):
        if domain.name in SESSIONS:
            raise BakeError(f'"{domain.name}" is already baking')
        settings = domain.simcore.domain
        folder = paths.cache_folder(domain)
        self.remesh = remesh
        try:
            command = preferences.solver_command(context)
            if remesh:
                frames = cache.completed_frames(cache.read_manifest(folder))
                if frames is None:
                    raise BakeError(f"the cache in {folder} holds no finished frame to mesh")
                self.export = export.Export(folder / cache.SCENE_NAME, frames)
            elif resume:
                manifest = cache.read_manifest(folder)
                scene_file = folder / cache.SCENE_NAME
                if not scene_file.is_file():
                    raise BakeError(f"cannot resume: {scene_file} is missing; bake again")
                self.export = export.Export(scene_file, (manifest["frame_start"], settings.frame_end))
            else:
                self.export = export.export_scene(context, domain)
        except (engine.SolverError, cache.CacheError, export.ExportError, OSError) as exc:
            raise BakeError(str(exc)) from None
        backend = settings.backend.lower()
        arch = preferences.preferences(context).backend if backend == "default" else backend
        try:
            if remesh:
                surface = settings.surface
                args = engine.mesh_arguments(command, folder, surface.refinement, surface.adaptivity, arch)
                self.process = engine.MeshProcess(args, self.export.frames, cwd=folder)
            else:
                args = engine.bake_arguments(command, self.export.scene_path, folder, self.export.frames, arch,
                                             resume)
                self.process = engine.BakeProcess(args, self.export.frames, cwd=folder)
        except engine.SolverError as exc:
            raise BakeError(str(exc)) from None
        self.domain_name = domain.name
        self.loaded = False
        if not (resume or remesh):  # the engine starts by freeing the old bake: stop showing it
            loader.show_frames(domain, (self.export.frames[0], self.export.frames[0] - 1))
        SESSIONS[self.domain_name] = self
        self._publish(domain)

    @property
    def status(self) -> engine.BakeStatus:
        return self.process.status

    def domain(self):
        """The domain object, or None if it was deleted or renamed meanwhile."""
        obj = bpy.data.objects.get(self.domain_name)
        return obj if obj is not None and obj.simcore.role == "DOMAIN" else None

    def update(self, context) -> bool:
        """Take in the engine's progress; return whether the bake is still running."""
        events = self.process.poll()
        domain = self.domain()
        if domain is not None and (events or self.status.finished):
            self._publish(domain)
            self._show(context, domain)
        if self.status.finished:
            SESSIONS.pop(self.domain_name, None)
            return False
        return True

    def cancel(self) -> None:
        """Stop after the frame being written (the engine keeps every finished frame)."""
        self.process.cancel()

    def summary(self) -> str:
        """One line for the status bar and the background log."""
        status = self.status
        if status.finished:
            frames = f"frames {status.frame_start}-{status.frame}" if status.frame is not None else "no frames"
            return f"{self.domain_name}: {status.state}, {frames}"
        if status.compiling:
            return (f"{self.domain_name}: compiling the solver's kernels ({status.compiling}, "
                    f"{status.compile_s:.0f} s; once per machine)")
        if status.frame is None:
            return f"{self.domain_name}: starting the solver"
        eta = f", {status.eta_s:.0f} s left" if status.eta_s is not None else ""
        doing = "meshing frame" if self.remesh else "frame"
        return f"{self.domain_name}: {doing} {status.frame} of {status.frame_start}-{status.frame_end}{eta}"

    def error(self) -> str:
        """The engine's error line, with the objects behind its scene keys named."""
        return self.export.describe(self.status.error) if self.status.error else ""

    def _publish(self, domain) -> None:
        """Copy the status into the domain's settings, which the panel draws (a remesh only
        reports through its operator: the bake's state stays)."""
        if self.remesh:
            return
        settings, status = domain.simcore.domain, self.status
        settings.bake_state = status.state
        settings.bake_frame = status.frame or 0
        settings.bake_message = status.message
        settings.bake_error = self.error()

    def _show(self, context, domain) -> None:
        """Show the frames written so far: load the cache at its first frame, then widen the
        range as the bake grows. A bake refused before writing shows the old one again."""
        status = self.status
        if self.remesh:  # the new meshes, and the layer in the manifest, are there at the end
            if status.finished:
                try:
                    loader.load_cache(context, domain)
                except cache.CacheError:
                    pass
            return
        if status.frame is None and not status.finished:
            return
        if not self.loaded:
            try:
                loader.load_cache(context, domain)  # shows the frames its manifest holds
            except cache.CacheError:
                return  # no manifest (yet)
            self.loaded = True
        if status.frame is not None:
            loader.show_frames(domain, (status.frame_start, status.frame))
