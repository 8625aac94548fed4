"""``simcore wedge SCENE --vary KEY=V1,V2,... --out DIR``: bake every combination of some scene
keys' values on a Dask cluster, and lay one frame of each out on a contact sheet.

Every variant is checked by the scene reader before anything is written (a bad value: exit
2, one line naming the key and the value). Then each variant's scene file ``DIR/NAME.toml`` is
written and baked into ``DIR/NAME/`` by one Dask task (``cluster.py``); ``DIR/wedge.json``
lists the variants (values, folder, state, frames done, wall time) and is kept up to date.
Re-running the command finishes a wedge without redoing work: complete, verified variants are
skipped and interrupted ones resume. Exit status: 0 all baked, 3 some variant failed, 130
stopped (Ctrl+C), 2 bad input. docs/wedge.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from dataclasses import replace
from pathlib import Path

from simcore.commands.arguments import (
    PROGRESS,
    UsageError,
    add_allow_outside,
    add_scale,
    parse_frames,
    parse_scale,
)
from simcore.commands.gallery import parse_resolution
from simcore.commands.wedge import cluster, sheet
from simcore.commands.wedge.variants import Variant, check, parse_value, parse_vary, plan
from simcore.io.atomic import atomic_write_text
from simcore.io.manifest import CacheError, read_stats
from simcore.scene import ARCHES

INDEX = "wedge.json"
EXIT_OK, EXIT_FAILED, EXIT_STOPPED = 0, 3, 130
STOP_WAIT_S = 600.0  # after Ctrl+C, how long the bakes get to finish their frame

HELP = "bake variants of a scene (--vary KEY=V1,V2,...) on a Dask cluster, with a contact sheet"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="the base scene file (TOML, docs/scene-format.md)")
    parser.add_argument("--vary", action="append", required=True, metavar="KEY=V1,V2,...",
                        help="a dotted scene key and its values (materials.sand.friction_angle=30,40); "
                             "repeat for more keys: the variants are every combination")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR",
                        help="the wedge's folder: a scene file and a cache folder a variant, and wedge.json")
    parser.add_argument("--frames", help="N (frames 1..N) or A-B; default: each variant's scene's frames")
    parser.add_argument("--arch", choices=ARCHES, help="compute backend of the bakes; default: the scene's")
    parser.add_argument("--progress", choices=PROGRESS, default="bar",
                        help="bar (a line a variant, on stderr), json (objects naming the variant, on stdout) "
                             "or none")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                        help="a running Dask scheduler (workers started with `dask worker`); "
                             "default: an embedded cluster, one worker a GPU (or one)")
    parser.add_argument("--variant", type=int, metavar="N",
                        help="bake only the N-th variant (1-based, in the order of wedge.json), here and "
                             "without Dask: one task of a render farm's job (docs/wedge.md, Flamenco)")
    parser.add_argument("--sheet", metavar="FRAME[,FRAME...]",
                        help="render these frames of every variant through Blender into DIR/sheet_FFFF.png")
    parser.add_argument("--resolution", default="320x180", metavar="WxH", help="a sheet tile's size (320x180)")
    parser.add_argument("--samples", type=int, default=16, metavar="N", help="Cycles samples of a tile (16)")
    add_allow_outside(parser)
    add_scale(parser)


def parse_sheet(text: str | None) -> list[int]:
    if text is None:
        return []
    values = [parse_value(part.strip()) for part in text.split(",")]
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in values):
        raise UsageError(f"--sheet: expected frame numbers (1 or more) separated by commas; got {text!r}")
    return sorted(set(values))


def run(args: argparse.Namespace) -> int:
    """The command: everything is checked before the first file is written."""
    frames = parse_frames(args.frames) if args.frames is not None else None
    scale = parse_scale(args.scale)
    varies = [parse_vary(text) for text in args.vary]
    keys = [v.key for v in varies]
    if len(set(keys)) != len(keys):
        raise UsageError(f"--vary: a key is given twice; got {', '.join(keys)}")
    stills = parse_sheet(args.sheet)
    resolution = _usage(parse_resolution, args.resolution)
    if args.samples < 1:
        raise UsageError(f"--samples: allowed: 1 or more; got {args.samples}")
    base, out = Path(args.scene), args.out
    variants = plan(base, varies, out)
    checked = check(base, variants, scale, args.allow_outside_paths)
    ranges = {v.name: frames or (1, checked.frames[v.name]) for v in variants}
    for still in stills:
        short = [name for name, (first, last) in ranges.items() if not first <= still <= last]
        if short:
            first, last = ranges[short[0]]
            raise UsageError(f"--sheet {still}: variant {short[0]} bakes frames {first}-{last}")

    if args.variant is not None and not 1 <= args.variant <= len(variants):
        raise UsageError(f"--variant: allowed: 1-{len(variants)} (the wedge has {len(variants)} variants); "
                         f"got {args.variant}")

    out.mkdir(parents=True, exist_ok=True)
    for variant in variants:
        if not variant.scene.is_file() or variant.scene.read_text(encoding="utf-8") != checked.texts[variant.name]:
            atomic_write_text(variant.scene, checked.texts[variant.name])
    jobs = [cluster.BakeJob(v.name, str(v.scene.resolve()), str(v.cache.resolve()), ranges[v.name], scale,
                            args.arch, checked.meshes) for v in variants]
    if args.variant is not None:
        return bake_one(jobs[args.variant - 1], args.progress)
    wedge = Wedge(out, base, varies, variants, jobs, args)
    try:
        status = wedge.bake()
    except KeyboardInterrupt:  # before the bakes were submitted (the cluster was starting)
        print(f"wedge: stopped; {out / INDEX} lists the variants", file=sys.stderr)
        return EXIT_STOPPED
    if status == EXIT_OK and stills:
        status = wedge.contact_sheets(stills, resolution, args.samples)
    return status


def bake_one(job: cluster.BakeJob, progress: str) -> int:
    """One variant's bake, as a farm's task runs it (skipped when complete, resumed when it can)."""
    result = cluster.run_bake(job)
    if progress == "json":
        print(json.dumps({"event": "variant", "variant": job.name, **result}), flush=True)
    elif progress == "bar":
        print(f"wedge: {job.name}: {result['state']} in {result['seconds']:.0f} s", file=sys.stderr)
    if result["state"] == "failed":
        print(f"error: {job.name}: {result['error']}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_STOPPED if result["state"] == "stopped" else EXIT_OK


def _usage(parse, text):
    try:
        return parse(text)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


class Wedge:
    """The variants' bakes on the cluster, their states in DIR/wedge.json, and the sheets."""

    def __init__(self, out: Path, base: Path, varies, variants: list[Variant], jobs: list[cluster.BakeJob], args):
        self.out, self.variants, self.jobs = out, variants, {job.name: job for job in jobs}
        self.progress = args.progress
        self.scheduler = args.scheduler
        self.arch = args.arch
        self.index = {"scene": str(base), "vary": {v.key: list(v.values) for v in varies},
                      "scale": jobs[0].scale, "scheduler": args.scheduler, "variants": [], "sheets": []}
        self.records = {}
        for variant, job in zip(variants, jobs):
            self.records[variant.name] = {
                "name": variant.name, "values": variant.values, "scene": variant.scene.name,
                "folder": variant.cache.name, "frames": list(job.frames), "state": "queued",
                "frames_done": cluster.frames_done(job.cache), "wall_seconds": None, "error": ""}
        self.index["variants"] = list(self.records.values())
        self._shown: dict[str, tuple] = {}

    # -- the bakes ---------------------------------------------------------------------------
    def bake(self) -> int:
        todo = []
        for name, job in self.jobs.items():
            if cluster.cache_state(job) == "complete":
                self._set(name, "skipped")
            else:
                todo.append(job)
        self._write()
        if not todo:
            self._say(f"wedge: all {len(self.jobs)} variants are baked already ({self.out / INDEX})")
            return EXIT_OK
        stop_event = f"simcore-wedge-stop-{uuid.uuid4().hex[:12]}"
        with cluster.connect(self.scheduler, self.arch) as (client, options, pin_gpu):
            if pin_gpu:
                todo = [replace(job, pin_gpu=True) for job in todo]
            from distributed import Event

            stop = Event(stop_event, client=client)
            futures = cluster.submit(client, todo, options, stop_event)
            for name in futures:
                self._set(name, "baking")
            self._write()
            try:
                self._follow(futures)
            except KeyboardInterrupt:
                self._say("wedge: stopping every bake after its frame (the finished frames stay)")
                stop.set()
                try:
                    self._follow(futures, timeout=STOP_WAIT_S)
                except KeyboardInterrupt:
                    client.cancel(list(futures.values()))
                for name in futures:
                    if self.records[name]["state"] == "baking":
                        self._set(name, "stopped")
                self._write()
                return EXIT_STOPPED
        states = {r["state"] for r in self.records.values()}
        failed = [r for r in self.records.values() if r["state"] == "failed"]
        for record in failed:
            print(f"error: {record['name']}: {record['error']}", file=sys.stderr)
        self._say(f"wedge: {self.out / INDEX}: " + ", ".join(
            f"{sum(r['state'] == s for r in self.records.values())} {s}" for s in sorted(states)))
        return EXIT_FAILED if failed else EXIT_STOPPED if "stopped" in states else EXIT_OK

    def _follow(self, futures: dict, timeout: float | None = None) -> None:
        """Until every future is done: show the bakes' frames, take in their outcomes."""
        pending = dict(futures)
        deadline = None if timeout is None else time.monotonic() + timeout
        while pending and (deadline is None or time.monotonic() < deadline):
            for name, future in list(pending.items()):
                self._frames(name)
                if future.done():
                    del pending[name]
                    self._outcome(name, future)
            time.sleep(cluster.POLL_S)

    def _outcome(self, name: str, future) -> None:
        try:
            result = future.result()
        except Exception as exc:  # the task raised after its retries, or was cancelled
            result = {"state": "failed", "error": str(exc).splitlines()[0] if str(exc) else type(exc).__name__}
        self.records[name]["error"] = result.get("error", "")
        self._frames(name)
        self._set(name, result["state"])
        self._write()

    def _frames(self, name: str) -> None:
        done = cluster.frames_done(self.jobs[name].cache)
        if done != self.records[name]["frames_done"]:
            self.records[name]["frames_done"] = done
            self._show(name)
            self._write()

    def _set(self, name: str, state: str) -> None:
        record = self.records[name]
        record["state"] = state
        record["frames_done"] = cluster.frames_done(self.jobs[name].cache)
        try:
            rows = read_stats(self.jobs[name].cache)
        except CacheError:  # no stats yet
            rows = None
        record["wall_seconds"] = round(sum(row["wall_seconds"] for row in rows), 2) if rows else None
        self._show(name)

    def _write(self) -> None:
        atomic_write_text(self.out / INDEX, json.dumps(self.index, indent=2) + "\n")

    # -- progress ----------------------------------------------------------------------------
    def _show(self, name: str) -> None:
        record, job = self.records[name], self.jobs[name]
        total = job.frames[1] - job.frames[0] + 1
        shown = (record["state"], record["frames_done"])
        if self._shown.get(name) == shown:
            return
        self._shown[name] = shown
        if self.progress == "json":
            print(json.dumps({"event": "variant", "variant": name, "state": record["state"],
                              "frames_done": record["frames_done"], "of": total}), flush=True)
        elif self.progress == "bar":
            bar = "#" * int(20 * record["frames_done"] / total)
            print(f"{name:<32} [{bar:<20}] {record['frames_done']:4d}/{total} {record['state']}", file=sys.stderr,
                  flush=True)

    def _say(self, text: str) -> None:
        if self.progress == "json":
            print(json.dumps({"event": "message", "message": text}), flush=True)
        elif self.progress == "bar":
            print(text, file=sys.stderr, flush=True)

    # -- the contact sheets ------------------------------------------------------------------
    def contact_sheets(self, stills: list[int], resolution: tuple[int, int], samples: int) -> int:
        tiles = {}
        for variant in self.variants:
            self._say(f"wedge: rendering {variant.name}, frame{'s' * (len(stills) > 1)} "
                      f"{', '.join(map(str, stills))}")
            try:
                tiles[variant.name] = sheet.render_tiles(self.out, variant, stills, resolution, samples)
            except sheet.SheetError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return EXIT_FAILED
        title = Path(self.index["scene"]).name
        for i, frame in enumerate(stills):
            output = self.out / f"sheet_{frame:04d}.png"
            record = sheet.compose([sheet.Tile(v, tiles[v.name][i]) for v in self.variants], output,
                                   f"{title}, frame {frame}")
            self.index["sheets"] = [s for s in self.index["sheets"] if s.get("frame") != frame]
            self.index["sheets"].append({"frame": frame, **record})
            self._write()
            self._say(f"wedge: contact sheet {output}")
        return EXIT_OK
