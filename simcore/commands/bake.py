"""The bake: run a simulation frame by frame into a cache folder (docs/cache-format.md).

Crash safety: each frame's files are written atomically, then the stats and the
checkpoint, and the manifest last (the commit point). SIGINT/SIGTERM stop the bake after
the frame in progress is safely written; ``resume=True`` continues from the checkpoint and
never touches a finished frame.
"""

from __future__ import annotations

import json
import signal
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import asdict, replace
from pathlib import Path

from simcore import __version__
from simcore.commands.arguments import (
    PROGRESS,
    add_allow_outside,
    add_scale,
    frames_of,
    parse_scale,
    report_error,
)
from simcore.commands.mesh import frame_mesh
from simcore.commands.usd import stage_spec
from simcore.io.atomic import atomic_write_bytes, remove_stale_temporaries
from simcore.io.cache_files import free_if_cache
from simcore.io.liquid_mesh import write_liquid_mesh
from simcore.io.lock import CacheLock, CacheLocked
from simcore.io.manifest import (
    CHECKPOINT_NAME,
    LAYERS,
    STAGE_FILES,
    STAGE_NAME,
    STATS_NAME,
    CacheError,
    layer_path,
    read_manifest,
    read_stats,
    write_manifest,
    write_stats,
    written_layers,
)
from simcore.io.meshfile import MeshFileError
from simcore.io.ply import write_particles
from simcore.io.usd_stage import StageWriter
from simcore.io.vdb import write_dust
from simcore.plan.memory import check
from simcore.scene import ARCHES, Scene, load_scene
from simcore.solver.device import ArchError, init_taichi

EXIT_OK, EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED = 0, 2, 3, 130


class BakeError(RuntimeError):
    """A bake that cannot start or go on; ``exit_code`` is the CLI's exit status."""

    def __init__(self, message: str, exit_code: int = EXIT_BAD_INPUT):
        super().__init__(message)
        self.exit_code = exit_code


# -- progress -----------------------------------------------------------------------------------
class Progress:
    """Reports frames as a bar (stderr), JSON lines (stdout, for the add-on) or not at all."""

    # A compile report at most this often (seconds): a burst of kernels is one line that counts.
    COMPILE_EVERY = 0.5

    def __init__(self, mode: str, first: int, last: int):
        self.mode, self.first, self.last = mode, first, last
        self.tick = time.perf_counter()
        self.durations: list[float] = []  # wall seconds of the frames simulated so far
        self.compiling = [0, 0.0]  # kernels compiled (or loaded from the cache) since the last frame, seconds
        self._compile_shown = 0.0

    def emit(self, **event) -> None:
        if self.mode == "json":
            print(json.dumps(event), flush=True)

    def message(self, text: str) -> None:
        if self.mode == "json":
            self.emit(event="message", message=text)
        elif self.mode == "bar":
            print(text, file=sys.stderr, flush=True)

    def compiled(self, name: str, seconds: float) -> None:
        """A kernel was compiled or loaded from Taichi's offline cache (launch.COMPILES):
        the bar says so, the JSON lines carry a ``compile`` event (at most every
        COMPILE_EVERY seconds), so that a first frame spent compiling does not look hung."""
        self.compiling[0] += 1
        self.compiling[1] += seconds
        now = time.perf_counter()
        if now - self._compile_shown < self.COMPILE_EVERY:
            return
        self._compile_shown = now
        kernels, total = self.compiling
        if self.mode == "json":
            self.emit(event="compile", kernels=kernels, seconds=round(total, 2), kernel=name)
        elif self.mode == "bar":
            print(f"\rcompiling kernels: {kernels} ({total:.0f} s; once per machine and Taichi version)   ",
                  end="", file=sys.stderr, flush=True)

    def frame(self, frame: int, substeps: int, simulated: bool) -> None:
        """Report a written frame; the ETA is from the last few frames, leaving out the first
        one simulated (it compiles the kernels) once there are others."""
        if self.compiling[0] and self.mode == "json":
            self.emit(event="compile", kernels=self.compiling[0], seconds=round(self.compiling[1], 2), done=True)
        self.compiling = [0, 0.0]
        now = time.perf_counter()
        if simulated:
            self.durations.append(now - self.tick)
        self.tick = now
        recent = self.durations[1:][-5:] or self.durations
        eta = round((self.last - frame) * sum(recent) / len(recent), 2) if recent else None
        if self.mode == "json":
            self.emit(event="frame", frame=frame, of=self.last, substeps=substeps, eta_s=eta)
        elif self.mode == "bar":
            total = self.last - self.first + 1
            fraction = (frame - self.first + 1) / total
            bar = "#" * int(30 * fraction)
            eta_text = f"{eta:.0f}s" if eta is not None else "?"
            end = "\n" if frame == self.last else ""
            print(f"\rframe {frame}/{self.last} [{bar:<30}] {100 * fraction:5.1f}%  "
                  f"substeps {substeps:3d}  eta {eta_text}   ", end=end, file=sys.stderr, flush=True)


# -- stopping ---------------------------------------------------------------------------------
class StopFlag:
    def __init__(self):
        self.signal = None

    def __bool__(self) -> bool:
        return self.signal is not None


@contextmanager
def stop_on_signals():
    """SIGINT/SIGTERM set the flag instead of killing the process mid-write."""
    flag = StopFlag()

    def handler(signum, _frame):
        flag.signal = signum

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


# -- the cache ----------------------------------------------------------------------------------
class CacheWriter:
    """Writes frames, stats, checkpoint and manifest in the crash-safe order."""

    def __init__(self, out: Path, scene: Scene, frame_start: int, frame_end: int, arch: str, usd: bool = False,
                 device: dict | None = None):
        """``usd``: also keep the USD stage ``CACHE/stage.usda`` covering the finished frames;
        ``device``: the device.Device the bake runs on (its manifest entry)."""
        self.out = out
        self.rows: list[dict] = []
        self.files: list[str] = []
        self.committed: int | None = None  # the last frame the manifest on disk lists
        self.layers = written_layers(scene.dust.enabled, scene.surface.enabled)
        domain = scene.domain
        self.manifest = {
            "simcore_version": __version__,
            "scene": {"name": scene.info.name, "path": str(scene.path), "sha256": scene.sha256},
            "scale": scene.scale,
            "seed": scene.info.seed,
            "deterministic": scene.solver.deterministic,
            "fps": scene.info.fps,
            "frame_start": frame_start,
            "frame_end": frame_end,
            "frames_completed": 0,
            "last_frame": None,
            "domain": {"min": list(domain.min), "max": list(domain.max), "dx": domain.dx,
                       "shape": list(domain.shape)},
            "arch": arch,
            **({"device": device} if device else {}),
            "layers": {name: LAYERS[name] for name in self.layers},
            "stats": STATS_NAME,
            "checkpoint": CHECKPOINT_NAME,
            "files": self.files,
        }
        self.stage = None
        if usd:
            self.manifest["stage"] = STAGE_NAME
            self.stage = StageWriter(out / STAGE_NAME, stage_spec(out, self.manifest, scene,
                                                                  range(frame_start, frame_end + 1)))

    def adopt(self, manifest: dict, rows: list[dict], last_frame: int) -> None:
        """Continue an existing cache whose frames up to ``last_frame`` are finished (the
        manifest's last frame, or one more when a crash hit between checkpoint and manifest)."""
        self.rows = [r for r in rows if r["frame"] <= last_frame]
        self.files[:] = list(manifest.get("files", []))
        for frame in range(self.manifest["frame_start"], last_frame + 1):
            for layer in self.layers:
                if layer_path(self.out, layer, frame).is_file():  # a layer switched on since has none
                    self._record(layer_path(self.out, layer, frame))
        if self.stage is not None:  # the clips a stopped bake had not written yet
            for path in self.stage.write_all(last_frame, missing_only=True) + self.stage.files(last_frame):
                self._record(path)
        self.manifest["last_frame"] = last_frame
        self.manifest["frames_completed"] = last_frame - self.manifest["frame_start"] + 1
        write_manifest(self.out, self.manifest)
        self.committed = last_frame
        if self.stage is not None:  # the stage's root follows the manifest: it never shows an unfinished frame
            self.stage.cover(last_frame)

    def _record(self, path: Path) -> None:
        rel = path.relative_to(self.out).as_posix()
        if rel not in self.files:
            self.files.append(rel)

    def discard_uncommitted(self) -> str:
        """After a failed write: a cache without a single committed frame is no cache, so the
        files this bake wrote go (nothing lists them); else the committed frames stay.
        Return what is kept, for the message."""
        if self.committed is not None:
            return f"frames up to {self.committed} are kept"
        for rel in self.files:
            (self.out / rel).unlink(missing_ok=True)
        for folder in sorted({(self.out / rel).parent for rel in self.files}, reverse=True):
            if folder != self.out and folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        self.files.clear()
        return "nothing was kept"

    def write_frame(self, frame: int, arrays: dict, cloud, liquid, stats_row: dict, checkpoint: bytes,
                    started: float) -> None:
        """``cloud``: the dust cloud (its density and velocity grids are written) or None;
        ``liquid``: the liquid's surface mesh or None."""
        self._record(write_particles(layer_path(self.out, "particles", frame), arrays,
                                     comment=f"simcore {__version__} frame {frame}"))
        if liquid is not None:
            self._record(write_liquid_mesh(layer_path(self.out, "liquid", frame), liquid))
        if cloud is not None:
            density, velocity = cloud.arrays()
            domain = self.manifest["domain"]
            self._record(write_dust(layer_path(self.out, "dust", frame), density, velocity, domain["min"],
                                    domain["dx"]))
        if self.stage is not None:  # the frame's clip; the root, once the manifest lists the frame
            for path in self.stage.add_clip(frame) + [self.stage.paths.root]:
                self._record(path)
        stats_row["wall_seconds"] = round(time.perf_counter() - started, 4)
        self.rows.append(stats_row)
        self._record(write_stats(self.out, self.rows))
        self._record(atomic_write_bytes(self.out / CHECKPOINT_NAME, checkpoint))
        self.manifest["last_frame"] = frame
        self.manifest["frames_completed"] = frame - self.manifest["frame_start"] + 1
        write_manifest(self.out, self.manifest)
        self.committed = frame
        if self.stage is not None:
            self.stage.cover(frame)


def stats_row(frame_stats, counts: dict, masses: dict, moved: dict | None = None) -> dict:
    row = asdict(frame_stats)
    row.update(counts=counts, mass_kg=masses)
    if moved is not None:
        row["moved_kg"] = moved
    return row


# -- the bake ---------------------------------------------------------------------------------
HELP = "simulate a scene into a cache folder"


def add_arguments(parser) -> None:
    parser.add_argument("scene", help="scene file (TOML, docs/scene-format.md)")
    parser.add_argument("--out", required=True, help="cache folder (docs/cache-format.md)")
    parser.add_argument("--frames", help="N (frames 1..N) or A-B; default: the scene's frames")
    parser.add_argument("--arch", choices=ARCHES, help="compute backend; default: the scene's solver.arch")
    parser.add_argument("--resume", action="store_true", help="continue an interrupted bake")
    parser.add_argument("--progress", choices=PROGRESS, default="bar",
                        help="bar (stderr), json (one object per line on stdout) or none")
    parser.add_argument("--no-surface", action="store_true",
                        help="leave out the liquid's surface meshes (build them later with simcore mesh)")
    parser.add_argument("--usd", action="store_true",
                        help="keep a USD stage of the bake, CACHE/stage.usda, up to date after each frame")
    parser.add_argument("--deterministic", action="store_true",
                        help="bit-for-bit repeatable on this backend and machine (sets solver.deterministic)")
    add_allow_outside(parser)
    add_scale(parser)


def run(args) -> int:
    """The command: the scene is read (and refused) before anything is written."""
    frames = frames_of(args)
    scene = load_scene(args.scene, allow_outside_paths=args.allow_outside_paths, scale=parse_scale(args.scale))
    if args.deterministic:
        scene = replace(scene, solver=replace(scene.solver, deterministic=True))
    try:
        with warnings.catch_warnings():  # numpy's overflow warnings: the blow-up guard reports instead
            warnings.simplefilter("ignore", RuntimeWarning)
            return bake(scene, args.out, frames=frames, arch=args.arch, resume=args.resume,
                        progress=args.progress, surface=not args.no_surface, usd=args.usd)
    except BakeError as exc:
        report_error(str(exc), args.progress)
        return exc.exit_code


def bake(scene: Scene, out: str | Path, frames: tuple[int, int] | None = None, arch: str | None = None,
         resume: bool = False, progress: str = "bar", surface: bool = True, usd: bool = False) -> int:
    """Bake ``scene`` into ``out``; return the exit status (0 done, 130 stopped by a signal).
    ``surface=False`` leaves out the liquid's surface meshes whatever the scene says; ``usd``
    keeps the stage ``out/stage.usda`` (a resumed bake whose cache has one keeps it anyway).

    Nothing is written until the scene, the frame range, the backend and the memory estimate
    are known to be good; then the folder's lock is taken (one writer per cache)."""
    if not surface:
        scene = replace(scene, surface=replace(scene.surface, enabled=False))
    out = Path(out)
    first, last = _resume_range(scene, out, frames) if resume else (frames or (1, scene.info.frames))

    with stop_on_signals() as stop:  # from here on a signal means: stop at a safe point
        try:
            arch_name = init_taichi(arch or scene.solver.arch)
        except ArchError as exc:
            raise BakeError(str(exc)) from None
        _check_memory(scene, arch_name)
        created = not out.exists()
        try:
            out.mkdir(parents=True, exist_ok=True)
            lock = CacheLock(out, "bake")
            lock.acquire()
        except CacheLocked as exc:
            raise BakeError(str(exc)) from None
        except OSError as exc:
            raise BakeError(f"cannot create the cache folder {out}: {exc.strerror or exc}") from None
        try:
            if resume:  # again under the lock: another bake may have moved it on meanwhile
                first, last = _resume_range(scene, out, frames)
            return _bake_frames(scene, out, first, last, arch_name, resume, Progress(progress, first, last), stop,
                                usd)
        finally:
            lock.release()
            if created and not any(out.iterdir()):  # refused or failed before its first file
                out.rmdir()


def _resume_range(scene: Scene, out: Path, frames: tuple[int, int] | None) -> tuple[int, int]:
    """The frames a ``--resume`` bakes; BakeError when the cache cannot be continued."""
    try:
        manifest = read_manifest(out)
    except CacheError as exc:
        raise BakeError(f"cannot resume: {exc}") from None
    if manifest["scene"]["sha256"] != scene.sha256:
        raise BakeError(f"cannot resume: {scene.path} changed since the bake in {out} "
                        f"(scene SHA-256 {scene.sha256[:12]}… is not {manifest['scene']['sha256'][:12]}…); "
                        "bake again without --resume")
    baked_scale = manifest.get("scale", 1.0)  # caches from before --scale were baked at 1
    if baked_scale != scene.scale:
        raise BakeError(f"cannot resume: the cache in {out} was baked at --scale {baked_scale:g}, not "
                        f"{scene.scale:g} (its grid is {'x'.join(map(str, manifest['domain']['shape']))}); "
                        f"resume with --scale {baked_scale:g}, or bake again without --resume")
    baked_deterministic = manifest.get("deterministic", False)
    if baked_deterministic != scene.solver.deterministic:
        flag = "with --deterministic" if baked_deterministic else "without --deterministic"
        raise BakeError(f"cannot resume: the cache in {out} was baked {flag} (solver.deterministic = "
                        f"{str(baked_deterministic).lower()}); resume {flag}, or bake again without --resume")
    first = manifest["frame_start"]
    last = frames[1] if frames else manifest["frame_end"]
    if frames and frames[0] != first:
        raise BakeError(f"cannot resume: the cache in {out} starts at frame {first}, not {frames[0]}")
    done = manifest["last_frame"]
    if done is not None and last < done:
        raise BakeError(f"cannot resume to frame {last}: the cache in {out} already holds frames "
                        f"{first}-{done}")
    return first, last


def _check_memory(scene: Scene, arch_name: str) -> None:
    """Refuse, before anything is written, a bake whose memory estimate does not fit."""
    try:
        check(scene, arch_name)
    except ValueError as exc:  # MemoryRefusal, or a malformed SIMCORE_MEMORY_LIMIT
        raise BakeError(str(exc)) from None


def _bake_frames(scene: Scene, out: Path, first: int, last: int, arch_name: str, resume: bool,
                 report: Progress, stop: StopFlag, usd: bool = False) -> int:
    """The bake proper, holding the folder's lock."""
    from simcore.solver.launch import COMPILES

    COMPILES.listen(report.compiled)
    try:
        return _simulate_frames(scene, out, first, last, arch_name, resume, report, stop, usd)
    finally:
        COMPILES.forget(report.compiled)


def _simulate_frames(scene: Scene, out: Path, first: int, last: int, arch_name: str, resume: bool,
                     report: Progress, stop: StopFlag, usd: bool = False) -> int:
    from simcore.solver.device import running_device
    from simcore.solver.simulation import Simulation, SimulationError

    device = running_device()
    report.emit(event="start", arch=arch_name, device=device.manifest(), frame_start=first, frame_end=last)
    report.message(f"simcore {__version__}: baking {scene.info.name} frames {first}-{last} on {device.describe()}")
    remove_stale_temporaries(out, names=("manifest.json.", "stats.jsonl."), recursive=False)
    for pattern in LAYERS.values():
        folder, name = pattern.split("/")
        remove_stale_temporaries(out / folder, names=(name.split("{")[0],), recursive=False)
    remove_stale_temporaries(out / "checkpoint", names=("state.npz.",), recursive=False)
    remove_stale_temporaries(out, names=(STAGE_NAME + ".",), recursive=False)
    remove_stale_temporaries(out / "stage_clips", names=tuple(n.split("/")[1].split("{")[0] for n in STAGE_FILES),
                             recursive=False)
    try:
        sim = Simulation(scene, frame_start=first)
    except (ImportError, MeshFileError) as exc:  # no OpenVDB bindings; a mesh's level set too big
        raise BakeError(_first_line(exc)) from None
    except Exception as exc:  # a solver bug must still be one line, with nothing written
        raise BakeError(f"internal error setting up the simulation: {type(exc).__name__}: {_first_line(exc)} "
                        "(please report this)", EXIT_FAILED) from None
    manifest = read_manifest(out) if resume else None
    writer = CacheWriter(out, scene, first, last, arch_name, usd=usd or bool(manifest and manifest.get("stage")),
                         device=device.manifest())
    if manifest is not None and manifest["last_frame"] is not None:
        _resume(writer, sim, manifest, out)
        report.message(f"resuming after frame {sim.frame}")
    else:
        free_if_cache(out)
        _write(writer, sim, sim.initial_stats(), time.perf_counter())
        report.frame(first, 0, simulated=False)

    while sim.frame < last:
        if stop:
            report.message(f"stopped after frame {sim.frame}; continue with --resume")
            report.emit(event="stopped", frame=sim.frame)
            return EXIT_INTERRUPTED
        start = time.perf_counter()
        try:
            frame_stats = sim.advance_frame()
        except SimulationError as exc:
            raise BakeError(f"{exc} (frames up to {sim.frame} are kept)", EXIT_FAILED) from None
        except Exception as exc:  # a solver bug must still leave one line and the finished frames
            raise BakeError(f"internal error in frame {sim.frame + 1}: {type(exc).__name__}: {_first_line(exc)} "
                            f"(frames up to {sim.frame} are kept; please report this)", EXIT_FAILED) from None
        _write(writer, sim, frame_stats, start)
        report.frame(sim.frame, frame_stats.substeps, simulated=True)
    report.emit(event="done", frame=sim.frame)
    return EXIT_OK


def _first_line(exc: BaseException) -> str:
    return (str(exc).splitlines() or [""])[0]


def _resume(writer: CacheWriter, sim, manifest: dict, out: Path) -> None:
    """Load the checkpoint and adopt the finished frames. The checkpoint is written just
    before the manifest, so it may be one frame ahead of it: that frame's files are
    complete (they were written first) and are kept."""
    from simcore.solver.simulation import SimulationError

    try:
        sim.restore((out / CHECKPOINT_NAME).read_bytes())
    except (OSError, ValueError, KeyError, SimulationError) as exc:
        raise BakeError(f"cannot resume: the checkpoint in {out} is unreadable ({exc})") from None
    last = manifest["last_frame"]
    ahead = sim.frame == last + 1 and layer_path(out, "particles", sim.frame).is_file()
    if sim.frame != last and not ahead:
        raise BakeError(f"cannot resume: the checkpoint in {out} is for frame {sim.frame}, "
                        f"the manifest's last frame is {last}; bake again without --resume")
    writer.adopt(manifest, read_stats(out), sim.frame)


def _write(writer: CacheWriter, sim, frame_stats, started: float) -> None:
    """Write the current frame; its wall time runs from ``started`` to its particle file."""
    raw = sim.state.particles.to_numpy()
    arrays = sim.particle_arrays(raw)
    counts, masses = sim.phase_totals(arrays)
    row = stats_row(frame_stats, counts, masses, sim.transitions.masses if sim.transitions else None)
    try:
        liquid = None
        if sim.scene.surface.enabled:
            meshing = time.perf_counter()
            liquid = frame_mesh(arrays, sim.scene, sim.state.grid.solid_phi.to_numpy(), sim.scene.surface)
            row["surface_seconds"] = round(time.perf_counter() - meshing, 4)
        writer.write_frame(sim.frame, arrays, sim.cloud, liquid, row, sim.checkpoint_bytes(raw), started)
    except Exception as exc:  # OSError: the disk; ValueError: a writer refused non-finite data; else a bug
        reason = getattr(exc, "strerror", None) or _first_line(exc)
        if not isinstance(exc, OSError | ValueError):
            reason = f"internal error: {type(exc).__name__}: {reason} (please report this)"
        kept = writer.discard_uncommitted()
        raise BakeError(f"cannot write frame {sim.frame} to {writer.out}: {reason} ({kept})",
                        EXIT_FAILED) from None
