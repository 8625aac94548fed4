"""The ``simcore`` command: bake, validate, info, mesh, free, bench, gallery, warmup.

Bad input prints one ``error: ...`` line (naming the file, the key, the allowed values and
what was given) and exits with status 2, having written nothing.
"""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from contextlib import nullcontext
from pathlib import Path

from simcore import __version__
from simcore.scene import ARCHES, SCALE_RANGE, SceneError, load_scene

PROGRESS = ("bar", "json", "none")


class UsageError(ValueError):
    pass


def parse_frames(text: str) -> tuple[int, int]:
    """``N`` -> frames 1..N; ``A-B`` -> frames A..B (1 <= A <= B)."""
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", text)
    if not m:
        raise UsageError(f"--frames: expected N or A-B (frames are 1-based); got {text!r}")
    a, b = (1, int(m[1])) if m[2] is None else (int(m[1]), int(m[2]))
    if not 1 <= a <= b:
        raise UsageError(f"--frames: need 1 <= A <= B; got {text!r}")
    return a, b


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="simcore", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"simcore {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    bake = sub.add_parser("bake", help="simulate a scene into a cache folder")
    bake.add_argument("scene", help="scene file (TOML, docs/scene-format.md)")
    bake.add_argument("--out", required=True, help="cache folder (docs/cache-format.md)")
    bake.add_argument("--frames", help="N (frames 1..N) or A-B; default: the scene's frames")
    bake.add_argument("--arch", choices=ARCHES, help="compute backend; default: the scene's solver.arch")
    bake.add_argument("--resume", action="store_true", help="continue an interrupted bake")
    bake.add_argument("--progress", choices=PROGRESS, default="bar",
                      help="bar (stderr), json (one object per line on stdout) or none")
    bake.add_argument("--no-surface", action="store_true",
                      help="leave out the liquid's surface meshes (build them later with simcore mesh)")
    _allow_outside(bake)
    _scale(bake)

    mesh = sub.add_parser("mesh", help="(re)build the liquid surface meshes of a bake from its particles")
    mesh.add_argument("cache")
    mesh.add_argument("--frames", help="N (frames 1..N) or A-B; default: every finished frame")
    mesh.add_argument("--refinement", type=int, help="fine SDF cells per simulation cell, 1..4 "
                      "(default: the scene's [surface])")
    mesh.add_argument("--adaptivity", type=float, help="OpenVDB mesh adaptivity, 0..1 (default: the scene's)")
    mesh.add_argument("--arch", choices=ARCHES, default="auto", help="compute backend for the SDF")
    _allow_outside(mesh)

    validate = sub.add_parser("validate", help="check a scene file and summarise it")
    validate.add_argument("scene")
    _allow_outside(validate)
    _scale(validate)

    info = sub.add_parser("info", help="describe a cache folder")
    info.add_argument("cache")
    info.add_argument("--json", action="store_true", help="print the manifest as JSON")
    info.add_argument("--verify", action="store_true",
                      help="check every file the manifest lists; exit 1 when some frame is missing or corrupt")

    free = sub.add_parser("free", help="delete a cache's files (only those its manifest lists)")
    free.add_argument("cache")

    bench = sub.add_parser("bench", help="time the solver on a block of water or sand, or a dust scene")
    from simcore.commands.bench.substep import add_arguments

    add_arguments(bench)

    warm = sub.add_parser("warmup", help="compile the solver's kernels ahead of any bake (once per machine "
                          "and Taichi version)")
    warm.add_argument("--arch", choices=ARCHES, default="auto", help="compute backend (default: auto)")

    gallery = sub.add_parser("gallery", help="bake the paper's scenes (scenes/gallery.toml) and render stills")
    from simcore.commands import gallery as gallery_command

    gallery_command.add_arguments(gallery)
    return parser


def _allow_outside(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--allow-outside-paths", action="store_true",
                        help="let the scene's mesh paths point outside the scene file's folder")


def _scale(parser: argparse.ArgumentParser) -> None:
    lo, hi = SCALE_RANGE
    parser.add_argument("--scale", default="1", metavar="S",
                        help=f"multiply [domain] resolution by S ({lo:g} <= S <= {hi:g}): cells per axis x S, "
                             "particles about x S^3, the same look (docs/scene-format.md)")


def parse_scale(text: str) -> float:
    """``--scale``'s number; the range is load_scene's to check (one message for both)."""
    try:
        return float(text)
    except ValueError:
        lo, hi = SCALE_RANGE
        raise UsageError(f"--scale: not a number; allowed: {lo:g} <= scale <= {hi:g}; got: {text!r}") from None


def _summary(scene) -> str:
    from simcore.plan.memory import describe, estimate

    d = scene.domain
    lines = [
        f"{scene.path}: ok",
        f"scene {scene.info.name!r}: {scene.info.frames} frames at {scene.info.fps:g} fps",
        f"domain {list(d.min)} .. {list(d.max)}, grid {d.shape[0]}x{d.shape[1]}x{d.shape[2]}, dx {d.dx:.4g} m"
        + (f" (--scale {scene.scale:g}: resolution {d.resolution})" if scene.scale != 1.0 else ""),
        _particles(scene),
        f"solver {scene.solver.transfer}, cfl {scene.solver.cfl:g}, arch {scene.solver.arch}",
        f"materials: {', '.join(_material(m) for m in scene.materials.values())}",
        f"emitters: {len(scene.emitters)}, colliders: {len(scene.colliders)}",
        _dust(scene.dust),
        _transitions(scene.transitions, scene.dust.enabled),
        _moisture(scene.moisture),
        _surface(scene.surface),
        f"forces: {len(scene.forces)}",
        *(f"  {_force(f)}" for f in scene.forces),
        describe(estimate(scene)),
    ]
    return "\n".join(lines)


def _particles(scene) -> str:
    from simcore.plan.census import count_particles

    census = count_particles(scene)
    inflow = f" + about {census.inflow:.0f} by inflow" if census.inflow else ""
    return f"particles: {census.fills} in the first fills{inflow} (without the transitions' dust particles)"


def _dust(d) -> str:
    if not d.enabled:
        return "dust: off"
    return (f"dust: on, diffusion {d.diffusion:g} m^2/s, dissipation {d.dissipation:g} 1/s, "
            f"air drag {d.air_drag:g} 1/s, settling {d.settling_speed:g} m/s")


def _transitions(t, cloud: bool) -> str:
    if not t.enabled:
        return "transitions: off"

    def threshold(value, unit):
        return "off" if value is None else f"{value:g} {unit}"

    text = (f"transitions: u_max {threshold(t.u_max, 'm/s')}, u_rel {threshold(t.u_rel, 'm/s')}, "
            f"rho_th {threshold(t.rho_th, 'kg/m^3')} (beta {t.beta:g}, N {t.neighbourhood}), "
            f"u_min {t.u_min:g} m/s, alpha {t.alpha_min:g}-{t.alpha_max:g}")
    return text if cloud else text + " (no dust cloud: fast grains only break into dust particles)"


def _moisture(m) -> str:
    if not m.enabled:
        return "moisture: off"
    return (f"moisture: on, gamma {m.gamma:g} m^2/s, threshold {m.threshold:g} (hysteresis {m.hysteresis:g}), "
            f"evaporation {m.evaporation:g} 1/s")


def _surface(s) -> str:
    if not s.enabled:
        return "liquid surface: off"
    return (f"liquid surface: on, refinement {s.refinement}, adaptivity {s.adaptivity:g}, "
            f"velocity {'on' if s.velocity else 'off'}")


def _force(f) -> str:
    from simcore.scene import Explosion, Vortex

    if isinstance(f, Explosion):
        return f"explosion at {list(f.center)}, frame {f.frame}: {f.strength:g} m/s, radius {f.radius:g} m"
    timing = f"frames {f.start_frame:g}-{f.end_frame:g}, particle drag {f.particle_drag:g} 1/s"
    if isinstance(f, Vortex):
        return (f"vortex at {list(f.center)} axis {[round(a, 4) for a in f.axis]}: {f.speed:g} m/s at r "
                f"{f.radius:g} m, updraft {f.updraft:g} m/s, inflow {f.inflow:g} m/s, {timing}")
    return f"wind {list(f.velocity)} m/s, {timing}"


def _material(m) -> str:
    if m.kind != "granular":
        return f"{m.name} ({m.kind}, {m.density:g} kg/m^3{_wet(m)})"
    preset = f"preset {m.preset}, " if m.preset else ""
    return (f"{m.name} (granular, {preset}{m.density:g} kg/m^3, friction angle {m.friction_angle:g} deg, "
            f"cohesion {m.cohesion:g} Pa{_wet(m)})")


def _wet(m) -> str:
    parts = [f"moisture {m.moisture:g}"] if m.moisture else []
    if m.viscous_liquid:
        parts.append(f"liquid phase: friction angle {m.liquid_friction_angle:g} deg, cohesion "
                     f"{m.liquid_cohesion:g} Pa, viscosity {m.liquid_viscosity:g} m^2/s")
    return "".join(f", {p}" for p in parts)


def _verify(cache: str) -> int:
    from simcore.io.manifest import CacheError
    from simcore.io.verify import summary, verify_cache

    try:
        report = verify_cache(cache)
    except CacheError as exc:
        raise UsageError(str(exc)) from None
    print("\n".join(summary(report)))
    return 0 if report.ok else 1


def _free(cache: str) -> int:
    from simcore.io.cache_files import free_cache
    from simcore.io.lock import CacheLock, CacheLocked
    from simcore.io.manifest import CacheError

    try:
        with CacheLock(cache, "free") if Path(cache).is_dir() else nullcontext():
            freed = free_cache(cache)
    except (CacheError, CacheLocked) as exc:
        raise UsageError(str(exc)) from None
    print(f"{cache}: deleted {len(freed.removed)} files and the manifest")
    for rel in freed.left_alone:
        print(f"  left alone (not a cache file inside the folder): {rel}")
    return 0


def _info(cache: str, as_json: bool) -> int:
    import json

    from simcore.io.manifest import CacheError, read_manifest, read_stats

    try:
        manifest = read_manifest(cache)
        rows = read_stats(cache)
    except CacheError as exc:
        raise UsageError(str(exc)) from None
    if as_json:
        print(json.dumps(manifest, indent=2, sort_keys=True))
        return 0
    d = manifest["domain"]
    print(f"{Path(cache)}: {manifest['format']} v{manifest['format_version']} "
          f"by simcore {manifest['simcore_version']}")
    print(f"scene {manifest['scene']['name']!r} ({manifest['scene']['path']})")
    print(f"frames {manifest['frame_start']}-{manifest['frame_end']}, completed {manifest['frames_completed']}"
          f" (last {manifest['last_frame']}), {manifest['fps']:g} fps, arch {manifest['arch']}")
    print(f"grid {'x'.join(map(str, d['shape']))}, dx {d['dx']:.4g} m")
    print(f"layers: {', '.join(f'{k} {v}' for k, v in manifest['layers'].items())}")
    if rows:
        last = rows[-1]
        wall = sum(r["wall_seconds"] for r in rows)
        print(f"last frame: {sum(last['counts'].values())} particles, max speed {last['max_speed']:.3g} m/s; "
              f"total wall time {wall:.1f} s")
        masses = last["mass_kg"]
        print("mass (kg): " + ", ".join(f"{k} {v:.6g}" for k, v in masses.items()) +
              f"; total {sum(masses.values()):.6g}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "validate":
            print(_summary(load_scene(args.scene, allow_outside_paths=args.allow_outside_paths,
                                      scale=parse_scale(args.scale))))
            return 0
        if args.command == "info":
            return _verify(args.cache) if args.verify else _info(args.cache, args.json)
        if args.command == "free":
            return _free(args.cache)
        if args.command == "bench":
            from simcore.commands.bench.substep import run
            from simcore.solver.device import ArchError

            try:
                return run(args)
            except (ArchError, ValueError) as exc:
                raise UsageError(str(exc).splitlines()[0]) from None
        if args.command == "warmup":
            from simcore.commands.warmup import run as warmup
            from simcore.solver.device import ArchError

            try:
                return warmup(args)
            except ArchError as exc:
                raise UsageError(str(exc)) from None
        if args.command == "gallery":
            from simcore.commands.gallery import run as gallery

            try:
                return gallery(args)
            except ValueError as exc:
                raise UsageError(str(exc).splitlines()[0]) from None
        frames = parse_frames(args.frames) if args.frames is not None else None
        if args.command == "mesh":
            return _mesh(args, frames)
        from simcore.commands.bake import BakeError, bake

        scene = load_scene(args.scene, allow_outside_paths=args.allow_outside_paths, scale=parse_scale(args.scale))
        try:
            with warnings.catch_warnings():  # numpy's overflow warnings: the blow-up guard reports instead
                warnings.simplefilter("ignore", RuntimeWarning)
                return bake(scene, args.out, frames=frames, arch=args.arch, resume=args.resume,
                            progress=args.progress, surface=not args.no_surface)
        except BakeError as exc:
            _error(str(exc), args.progress)
            return exc.exit_code
    except (SceneError, UsageError) as exc:
        _error(str(exc), getattr(args, "progress", "bar"))
        return 2


def _mesh(args, frames) -> int:
    from simcore.commands.mesh import MeshError, remesh
    from simcore.solver.device import ArchError

    try:
        remesh(args.cache, frames, args.refinement, args.adaptivity, args.arch,
               report=lambda text: print(text, file=sys.stderr, flush=True),
               allow_outside_paths=args.allow_outside_paths)
    except (MeshError, ArchError) as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:  # every mesh written so far is complete (atomic writes)
        print("simcore mesh: stopped; the meshes written so far are complete", file=sys.stderr)
        return 130
    return 0


def _error(message: str, progress: str) -> None:
    if progress == "json":
        import json

        print(json.dumps({"event": "error", "message": message}), flush=True)
    print(f"error: {message}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
