"""``simcore gallery``: bake the paper's scenes and render their still frames through the add-on.

For each entry of the registry (scenes/gallery.toml, read by simcore.scene.gallery_registry) named on
the command line: bake it in its own process (skipped when the folder already holds it),
render its stills in a Blender process (``scenes/render_gallery.py``), and index them in
``DIR/gallery.json``. The options, the skip rule and the exit statuses: docs/cli.md, "simcore
gallery"; the images: docs/gallery.md. Nothing here imports Taichi or bpy.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

from simcore.commands.arguments import usage_errors
from simcore.io.atomic import atomic_write_text
from simcore.io.manifest import baked_through, read_manifest, read_stats
from simcore.scene import gallery_registry as registry

RENDERER = registry.SCENES / "render_gallery.py"
INDEX = "gallery.json"
RESULT_MARKER = "GALLERY-RESULT "  # scenes/render_gallery.py's result line
THRESHOLDS = ("u_max", "u_rel", "rho_th", "u_min")
BAD_INPUT, FAILED, STOPPED = 2, 3, 130


class EntryFailure(Exception):
    """One entry that could not be baked or rendered: its message and exit status."""

    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code


@dataclass(frozen=True)
class Job:
    """What the gallery does for one entry."""

    entry: registry.Entry
    cache: Path  # DIR/NAME: the bake, and the entry's images
    scale: float
    frames: int  # bakes frames 1..frames
    stills: tuple[int, ...]

    def image(self, frame: int) -> Path:
        return self.cache / f"{self.entry.name}_{frame:04d}.png"


HELP = "bake the paper's scenes (scenes/gallery.toml) and render stills"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``gallery`` subcommand's arguments."""
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help="gallery entries or sets (table1, fig12..fig15, all); default: all")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR",
                        help="folder of the bakes, images and gallery.json")
    scale = parser.add_mutually_exclusive_group()
    scale.add_argument("--scale", type=float, metavar="S",
                       help="bake every entry at --scale S (default: each entry's cpu_scale)")
    scale.add_argument("--paper-scale", action="store_true", help="bake at the paper's resolution (--scale 1)")
    parser.add_argument("--frames", type=int, metavar="N", help="bake frames 1..N (default: each entry's frames)")
    parser.add_argument("--resolution", default="640x360", metavar="WxH", help="image size (default 640x360)")
    parser.add_argument("--samples", type=int, default=16, metavar="N",
                        help="Cycles samples per pixel (default 16)")
    parser.add_argument("--registry", type=Path, default=registry.GALLERY, metavar="FILE",
                        help="the gallery registry (default: scenes/gallery.toml)")


def parse_resolution(text: str) -> tuple[int, int]:
    """``WxH`` -> (W, H), both at least 16; ValueError otherwise."""
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--resolution: expected WIDTHxHEIGHT, e.g. 640x360; got {text!r}") from None
    if width < 16 or height < 16:
        raise ValueError(f"--resolution: allowed: at least 16x16; got {text!r}")
    return width, height


def plan(entries: list[registry.Entry], args: argparse.Namespace) -> list[Job]:
    """The jobs for the selected ``entries`` under the command line's options."""
    jobs = []
    for entry in entries:
        scale = 1.0 if args.paper_scale else (args.scale if args.scale is not None else entry.cpu_scale)
        frames = args.frames or entry.frames
        stills = tuple(f for f in entry.render["stills"] if f <= frames) or (frames,)
        jobs.append(Job(entry, args.out / entry.name, scale, frames, stills))
    return jobs


@usage_errors(ValueError)
def run(args: argparse.Namespace) -> int:
    """The ``gallery`` command; ValueError (registry.GalleryError among them) for bad input."""
    resolution = parse_resolution(args.resolution)
    if args.samples < 1:
        raise ValueError(f"--samples: allowed: 1 or more; got {args.samples}")
    if args.frames is not None and args.frames < 1:
        raise ValueError(f"--frames: allowed: 1 or more; got {args.frames}")
    if args.scale is not None and not args.scale > 0:
        raise ValueError(f"--scale: allowed: a number above 0; got {args.scale:g}")
    jobs = plan(registry.select(registry.load_gallery(args.registry), args.names), args)
    args.out.mkdir(parents=True, exist_ok=True)
    status = 0
    for job in jobs:
        try:
            bake = bake_entry(job)
            rendered = render_entry(job, resolution, args.samples)
        except EntryFailure as exc:
            print(f"error: {exc}", file=sys.stderr, flush=True)
            if exc.exit_code == STOPPED:
                return STOPPED
            status = max(status, exc.exit_code)
            continue
        except KeyboardInterrupt:  # the bake stops after its frame (it got the signal too); images stay
            print(f"gallery: stopped at {job.entry.name}; {args.out / INDEX} lists the finished images",
                  file=sys.stderr)
            return STOPPED
        update_index(args.out, [image_record(job, bake, still, resolution, args.samples) for still in rendered])
    images = len(read_index(args.out))
    print(f"gallery: {args.out / INDEX} lists {images} image{'s' * (images != 1)}", flush=True)
    return status


def say(job: Job, text: str) -> None:
    print(f"gallery: {job.entry.name}: {text}", flush=True)


# --- bake --------------------------------------------------------------------------------------


def holds_bake(job: Job) -> bool:
    """Whether the job's folder holds a complete bake of its scene file (same SHA-256), at its
    scale, of frames 1..job.frames at least."""
    last = baked_through(job.cache, job.entry.scene, job.scale)
    return last is not None and last >= job.frames


@dataclass(frozen=True)
class Bake:
    skipped: bool
    seconds: float | None  # the bake process's wall time, None when skipped


def bake_entry(job: Job) -> Bake:
    """Bake the job's scene into its folder unless it holds the bake already."""
    if not job.entry.scene.is_file():
        raise EntryFailure(f"{job.entry.name}: scene file {job.entry.scene} not found", BAD_INPUT)
    if holds_bake(job):
        say(job, f"bake skipped: {job.cache} holds frames 1-{job.frames} at scale {job.scale:g}")
        return Bake(skipped=True, seconds=None)
    say(job, f"baking {job.entry.scene.name} at scale {job.scale:g}, frames 1-{job.frames}")
    command = [sys.executable, "-m", "simcore", "bake", str(job.entry.scene), "--out", str(job.cache),
               "--scale", f"{job.scale:g}", "--frames", f"1-{job.frames}", "--progress", "none"]
    start = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        reason = last_line(proc.stderr, "error: ") or f"exit status {proc.returncode}"
        code = STOPPED if proc.returncode == STOPPED else BAD_INPUT if proc.returncode == 2 else FAILED
        raise EntryFailure(f"{job.entry.name}: the bake failed: {reason}", code)
    say(job, f"baked in {seconds:.0f} s")
    return Bake(skipped=False, seconds=round(seconds, 1))


def last_line(text: str, prefix: str = "") -> str:
    """The last non-empty line of ``text`` (the last one starting with ``prefix``, which is
    removed, when there is one)."""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    marked = [line.removeprefix(prefix) for line in lines if prefix and line.startswith(prefix)]
    return (marked or lines or [""])[-1]


# --- render ------------------------------------------------------------------------------------


def render_entry(job: Job, resolution: tuple[int, int], samples: int) -> list[dict]:
    """Render the job's stills in a Blender process; ``[{"frame", "output", "seconds"}]``."""
    request = {"cache": str(job.cache.resolve()), "resolution": list(resolution), "samples": samples,
               "render": job.entry.render,
               "stills": [{"frame": f, "output": str(job.image(f).resolve())} for f in job.stills]}
    say(job, f"rendering frame{'s' * (len(job.stills) > 1)} {', '.join(map(str, job.stills))}")
    proc = subprocess.run([sys.executable, str(RENDERER), json.dumps(request)], capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith(RESULT_MARKER)]
    if proc.returncode != 0 or not lines:
        reason = last_line(proc.stderr, "render_gallery: error: ") or f"exit status {proc.returncode}"
        raise EntryFailure(f"{job.entry.name}: the render failed: {reason}", FAILED)
    stills = json.loads(lines[-1].removeprefix(RESULT_MARKER))["stills"]
    say(job, "rendered " + ", ".join(f"frame {s['frame']} in {s['seconds']:.0f} s" for s in stills))
    return stills


# --- index -------------------------------------------------------------------------------------


def thresholds(scene: Path) -> dict | None:
    """The scene file's transition thresholds (None: the transitions are off; a threshold
    switched off is None)."""
    try:
        table = tomllib.loads(scene.read_text(encoding="utf-8")).get("transitions")
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    if not isinstance(table, dict) or table.get("enabled", True) is False:
        return None
    return {key: table.get(key) for key in THRESHOLDS}


def image_record(job: Job, bake: Bake, still: dict, resolution: tuple[int, int], samples: int) -> dict:
    """The index's line for one rendered still."""
    manifest = read_manifest(job.cache)
    stats = {row["frame"]: row for row in read_stats(job.cache)}
    counts = stats.get(still["frame"], {}).get("counts", {})
    entry = job.entry
    return {
        "image": f"{entry.name}/{Path(still['output']).name}",
        "entry": entry.name,
        "figure": entry.figure,
        "caption": entry.caption,
        "sets": list(entry.sets),
        "table1": entry.table1.title if entry.table1 else None,
        "scene": display_path(entry.scene),
        "scale": job.scale,
        "grid": manifest["domain"]["shape"],
        "dx": manifest["domain"]["dx"],
        "frame": still["frame"],
        "frames": job.frames,
        "particles": sum(counts.values()),
        "counts": counts,
        "thresholds": thresholds(entry.scene),
        "bake_seconds": round(sum(stats[f]["wall_seconds"] for f in stats if f <= job.frames), 1),
        "bake_process_seconds": bake.seconds,
        "bake_skipped": bake.skipped,
        "render_seconds": still["seconds"],
        "resolution": list(resolution),
        "samples": samples,
        "arch": manifest.get("arch"),
    }


def display_path(path: Path) -> str:
    """``path`` relative to the working folder when it lies inside it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def read_index(out: Path) -> list[dict]:
    """The images ``out/gallery.json`` lists (none when it is missing or unreadable)."""
    try:
        images = json.loads((out / INDEX).read_text(encoding="utf-8")).get("images", [])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        return []
    return [image for image in images if isinstance(image, dict) and "image" in image]


def update_index(out: Path, records: list[dict]) -> None:
    """Put ``records`` into the index, replacing the earlier images of their entries; a skipped
    bake keeps the bake time its earlier images recorded (same scale and frames)."""
    entries = {record["entry"] for record in records}
    images = read_index(out)
    for record in records:
        if record["bake_skipped"]:
            record["bake_process_seconds"] = next(
                (image.get("bake_process_seconds") for image in images if image.get("entry") == record["entry"]
                 and image.get("scale") == record["scale"] and image.get("frames") == record["frames"]), None)
    kept = [image for image in images if image.get("entry") not in entries]
    atomic_write_text(out / INDEX, json.dumps({"images": kept + records}, indent=2) + "\n")
