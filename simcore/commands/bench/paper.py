"""``simcore bench --paper``: the paper's Table 1 against this solver.

Bakes every Table 1 entry of the gallery registry, each in its own process
(``python -m simcore.commands.bench.paper --one NAME``, one JSON line back), times frames of
action after an untimed warm-up and a rolled-back rehearsal (:func:`rehearse`), and prints our
ms per frame against the paper's and the device memory per particle and per cell;
``--scaling`` bakes one entry at two particle counts and two resolutions. What each column
means, and the figures: docs/benchmarks.md, "Table 1 against the paper". No kernels here.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from simcore.plan import memory
from simcore.scene import ARCHES, SceneError, load_scene
from simcore.scene import gallery_registry as registry
from simcore.solver.device import device_name, init_taichi

DEFAULT_FRAMES = 4  # timed frames per entry
# The frame the timed frames start from, per Table 1 entry (frames START+1 .. START+N are
# timed): when its action is under way. Frame 1 is the initial state, computing frame 2 is the
# warm-up; every frame up to START is simulated untimed.
START_FRAMES = {
    "interaction_1": 6,  # the bat swings through the powder in frames 5-15
    "interaction_2": 12,  # the pour has hit the hanging ball (about frame 5) and throws off dust
    "explosion": 3,  # the blast fires at frame 2; the grains fly and the cloud forms
    "sandstorm": 24,  # the vortex (frames 1-72) has lifted the bed into a dusty column
    "horse_1": 6,  # the horse has hit the floor and collapses (dust off its front)
    "horse_2": 6,
    "horse_3": 6,
    "mudslide": 12,  # the mud is sliding, partly liquid
    "concrete": 24,  # the chute (frames 1-48) pours into a pool that already holds concrete
}
FIRST_TIMED = 2  # the earliest start: computing frame 2 is the warm-up
SCALING_ENTRY = "horse_3"  # APIC water: the paper's cheapest row, no phase switching on and off
SCALING_CELLS = 4.0  # the finer grid of --scaling has this many times the cells
SCALING_CPU_SCALE = 0.75  # --scaling's base on the CPU: 48^3 for a 64^3 entry (at 0.5, fixed costs dominate)
PROBE_SLOTS = 1 << 16  # particle slots allocated to measure Taichi's bytes per slot
HOST_ARCHES = ("x64", "arm64", "cpu")


class PaperBenchError(ValueError):
    """Bad input to the paper bench; ``str(err)`` is one line."""


# -- command line -----------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The --paper flags of ``simcore bench`` (--frames and --arch are bench's own)."""
    parser.add_argument("--paper", action="store_true",
                        help="Table 1 of the paper: bake every Table 1 scene of scenes/gallery.toml and print "
                             "our timings against the paper's (see docs/benchmarks.md)")
    parser.add_argument("--only", nargs="+", metavar="NAME",
                        help="with --paper: these Table 1 entries (or sets) only")
    parser.add_argument("--scale", type=_positive_float, default=None,
                        help="with --paper: cells per axis times SCALE (default: each entry's cpu_scale on the "
                             "CPU, 1 on a GPU)")
    parser.add_argument("--start-frame", type=int, default=None, metavar="F",
                        help=f"with --paper: time the N frames after frame F, F+1 .. F+N (default: each entry's "
                             f"frame of action, START_FRAMES in simcore/commands/bench/paper.py; at least "
                             f"{FIRST_TIMED}: frame 2 is the warm-up)")
    parser.add_argument("--scaling", nargs="?", const=SCALING_ENTRY, default=None, metavar="NAME",
                        help=f"with --paper: one entry (default {SCALING_ENTRY}) at two particle counts and two "
                             f"resolutions")
    parser.add_argument("--gallery", type=Path, default=registry.GALLERY, help=argparse.SUPPRESS)


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive; got {text}")
    return value


def run(args) -> int:
    """``simcore bench --paper``: the table (or the scaling runs); 0, or 3 when a scene failed."""
    entries = table1_entries(args.gallery, args.only)
    scaling = None
    if args.scaling is not None:
        scaling = next((e for e in entries if e.name == args.scaling), None)
        if scaling is None:
            raise PaperBenchError(f"--scaling: {args.scaling!r} is not a Table 1 entry; allowed: "
                                  f"{', '.join(e.name for e in entries)}")
    if args.start_frame is not None and args.start_frame < FIRST_TIMED:
        raise PaperBenchError(f"--start-frame: at least {FIRST_TIMED} (frame 2 is the warm-up); "
                              f"got {args.start_frame}")
    arch = init_taichi(args.arch)  # the concrete backend, passed to every child
    frames = args.frames or DEFAULT_FRAMES
    if scaling is not None:
        return _run_scaling(scaling, args, arch, frames)
    print(header(arch, args.scale, frames), flush=True)
    rows = []
    for entry in entries:
        scale = args.scale or default_scale(entry, arch)
        _progress(f"{entry.name}: scale {scale:g}, timed frames {_timed(_start(entry, args), frames)} ...")
        t0 = time.perf_counter()
        rows.append(bake_in_child(entry, args.gallery, arch, scale, frames, _start(entry, args)))
        _progress(_done(entry, rows[-1], time.perf_counter() - t0))
    print(format_table(entries, rows))
    print()
    print(format_memory(entries, rows))
    failed = [f"{e.name}: {r['error']}" for e, r in zip(entries, rows) if "error" in r]
    for line in failed:
        print(f"error: {line}", file=sys.stderr)
    return 3 if failed else 0


def table1_entries(gallery: Path, only: list[str] | None) -> list[registry.Entry]:
    """The registry's Table 1 entries, or those of them ``only`` names (PaperBenchError,
    one line, for a name that is not one)."""
    try:
        entries = [e for e in registry.load_gallery(gallery) if e.table1 is not None]
        return registry.select(entries, only or [])
    except registry.GalleryError as exc:
        raise PaperBenchError(f"--only: {exc}" if only else str(exc)) from None


def default_scale(entry: registry.Entry, arch: str) -> float:
    """The entry's cpu_scale on the CPU, the paper's scale (1) on a GPU."""
    return entry.cpu_scale if arch in HOST_ARCHES else 1.0


def _start(entry: registry.Entry, args) -> int:
    return args.start_frame or START_FRAMES.get(entry.name, FIRST_TIMED)


def _timed(start: int, frames: int) -> str:
    """The frames computed by the timed steps out of frame ``start`` (Blender's numbers)."""
    return f"{start + 1}-{start + frames}"


def _done(entry: registry.Entry, row: dict, seconds: float) -> str:
    """The progress line after an entry: its wall clock, warm-up and the scene file's hash."""
    if "error" in row:
        return f"{entry.name}: failed after {seconds:.0f} s: {row['error']}"
    return (f"{entry.name}: {seconds:.0f} s in all (warm-up {row['warmup_seconds']:.0f} s, timed "
            f"{row['seconds']:.1f} s), {entry.scene.name} sha256 {row['sha256'][:12]}")


def header(arch: str, scale: float | None, frames: int) -> str:
    what = (f"the CPU backend ({arch}, {device_name(arch)}): REDUCED SCALE, "
            + (f"every scene at scale {scale:g}" if scale else "each scene at its cpu_scale")
            + " (cells per axis x scale, particles about x scale^3) against the paper's full-size rows"
            if arch in HOST_ARCHES else
            f"{arch} ({device_name(arch)}): " + (f"scale {scale:g}" if scale else "the paper's scale (1)"))
    return (f"simcore bench --paper: Table 1 on {what}; {frames} timed frame{'s' * (frames != 1)} per scene "
            f"after the warm-up, the frames before its start and a rehearsal; the paper: a GTX 1080")


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# -- the child: one entry in its own process --------------------------------------------------------
@dataclass(frozen=True)
class Bake:
    """What ``--one`` measures for one entry."""

    name: str
    sha256: str  # of the scene file
    arch: str
    scale: float
    grid: tuple[int, int, int]
    cells: int
    start_frame: int
    frames: int  # timed
    fps: float
    particles: int  # at the end of the timed frames
    particles_at_start: int  # at the start of the timed frames
    substeps: int
    seconds: float  # the timed frames' wall clock
    warmup_seconds: float  # untimed: the warm-up, the frames up to the start, the rehearsal
    pressure_iterations: int
    # memory: simcore.plan.memory's estimate and what Taichi allocated (bytes)
    estimate_slot_bytes: float
    estimate_particle_bytes: float  # device bytes per live particle at the bake's peak (every slot on the way)
    estimate_cell_bytes: float  # the cell-side fields of a fresh Simulation per cell
    estimate_device_bytes: int  # the whole bake's device peak
    measured_slot_bytes: float
    measured_cell_bytes: float
    measured_field_bytes: int  # every field allocated by the end of the timed frames
    rss_growth_bytes: int  # the process's resident memory, from before the Simulation to the end

    @property
    def ms_per_substep(self) -> float:
        return 1e3 * self.seconds / self.substeps

    @property
    def substeps_per_frame(self) -> float:
        """Substeps per 1/24 s of simulated time."""
        return self.substeps / (self.frames * 24.0 / self.fps)

    @property
    def ms_per_frame(self) -> float:
        """Wall clock per 1/24 s of simulated time."""
        return 1e3 * self.seconds / (self.frames * 24.0 / self.fps)


def load_scaled(path: Path, scale: float, ppc_factor: float = 1.0):
    """The scene at ``path`` with cells per axis times ``scale`` (scene.load_scene's
    ``scale``) and every material's particles_per_cell times ``ppc_factor`` (at least 1)."""
    scene = load_scene(path, scale=scale)
    if ppc_factor != 1.0:
        scene = replace(scene, materials={
            k: replace(m, particles_per_cell=max(1, round(m.particles_per_cell * ppc_factor)))
            for k, m in scene.materials.items()})
    return scene


def bake_one(entry: registry.Entry, arch: str, scale: float, frames: int, start_frame: int,
             ppc_factor: float = 1.0) -> Bake:
    """Bake ``entry`` (in this process, whose Taichi is initialised on ``arch``) and measure it."""
    from simcore.solver.simulation import Simulation
    from simcore.solver.state import Particles

    scene = load_scaled(entry.scene, scale, ppc_factor)
    e = memory.check(scene, arch)
    fields0, rss0 = device_array_bytes(), resident_bytes()
    sim = Simulation(scene)
    built, capacity = device_array_bytes() - fields0, sim.state.particles.capacity
    t0 = time.perf_counter()
    while sim.frame < start_frame:  # the warm-up frame and the frames before the action
        sim.advance_frame()
    at_start = sim.state.particles.n
    rehearse(sim, frames)
    warmup = time.perf_counter() - t0
    substeps, seconds, iterations = 0, 0.0, 0
    for _ in range(frames):
        stats = sim.advance_frame()
        substeps += stats.substeps
        seconds += stats.wall_seconds
        iterations += stats.pressure_iterations
    fields, rss = device_array_bytes() - fields0, resident_bytes() - rss0
    probe_before = device_array_bytes()
    probe = Particles(PROBE_SLOTS)
    slot = (device_array_bytes() - probe_before - PARTICLES_FIXED) / PROBE_SLOTS
    del probe
    slot_estimate = memory.SLOT_BYTES
    cells = e.cells
    return Bake(
        name=entry.name, sha256=scene.sha256, arch=arch, scale=scale, grid=tuple(scene.domain.shape), cells=cells,
        start_frame=start_frame, frames=frames, fps=scene.info.fps, particles=sim.state.particles.n,
        particles_at_start=at_start, substeps=substeps, seconds=seconds, warmup_seconds=warmup,
        pressure_iterations=iterations, estimate_slot_bytes=slot_estimate,
        estimate_particle_bytes=sum(p.particle for p in e.device.values()) / max(e.particles, 1),
        estimate_cell_bytes=(e.device_at_start - slot_estimate * capacity - PARTICLES_FIXED) / cells,
        estimate_device_bytes=e.device_bytes, measured_slot_bytes=slot,
        measured_cell_bytes=(built - slot * capacity - PARTICLES_FIXED) / cells,
        measured_field_bytes=fields, rss_growth_bytes=rss)


def rehearse(sim, frames: int) -> None:
    """Run the next ``frames`` frames untimed, then go back to where they started (the bake's
    own checkpoint), so that the timed run of the same frames calls only compiled kernels.
    Taichi compiles a kernel when it is first called, and again for every new object a
    template kernel is given: the first particle sort, the first cloud, the first dust
    particles and every growth of the particle arrays (a new Particles object, which
    recompiles every particle kernel) would otherwise land in the timed frames, for seconds."""
    checkpoint = sim.checkpoint_bytes()
    for _ in range(frames):
        sim.advance_frame()
    sim.restore(checkpoint)


PARTICLES_FIXED = 12  # Particles.count (i32) and .moves (2 x i32): not per slot


def device_array_bytes() -> int:
    """Bytes of every ndarray alive in this process (the solver's state: launch.py), and of any
    field Taichi has allocated (the sizes of its SNode trees)."""
    import gc

    import taichi as ti
    from taichi._snode.fields_builder import FieldsBuilder
    from taichi.lang._ndarray import Ndarray

    ti.lang.impl.get_runtime().materialize()
    fields = sum(root.ptr.cell_size_bytes for root in FieldsBuilder._finalized_roots())
    gc.collect()  # arrays no longer referenced are freed by then, whatever cycle held them
    arrays = (a for a in gc.get_objects() if isinstance(a, Ndarray))
    return fields + sum(a._get_nelement() * a._get_element_size() for a in arrays)


def resident_bytes() -> int:
    """The process's resident memory (VmRSS), 0 where /proc is missing."""
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmRSS:"))
    except (OSError, StopIteration, ValueError):
        return 0


def bake_in_child(entry: registry.Entry, gallery: Path, arch: str, scale: float, frames: int, start_frame: int,
                  ppc_factor: float = 1.0) -> dict:
    """Run ``--one`` for ``entry`` in a fresh process; its Bake as a dict with the derived
    figures, or ``{"error": line}`` when it failed."""
    command = [sys.executable, "-m", "simcore.commands.bench.paper", "--one", entry.name,
               "--gallery", str(gallery), "--arch", arch, "--scale", repr(scale), "--frames", str(frames),
               "--start-frame", str(start_frame), "--ppc-factor", repr(ppc_factor)]
    proc = subprocess.run(command, capture_output=True, text=True)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
        tail = (errors or proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
        return {"error": tail.removeprefix("error: ")}
    return json.loads(lines[-1])


def _child_main(argv: list[str]) -> int:
    """``python -m simcore.commands.bench.paper --one NAME ...``: one JSON line (the Bake and its
    derived figures) on stdout; ``error: ...`` on stderr and exit 2 (bad input) or 3."""
    p = argparse.ArgumentParser(prog="python -m simcore.commands.bench.paper",
                                description="bake one Table 1 entry")
    p.add_argument("--one", required=True, metavar="NAME")
    p.add_argument("--gallery", type=Path, default=registry.GALLERY)
    p.add_argument("--arch", default="auto", choices=ARCHES + HOST_ARCHES)
    p.add_argument("--scale", type=_positive_float, default=None)
    p.add_argument("--frames", type=int, default=DEFAULT_FRAMES)
    p.add_argument("--start-frame", type=int, default=None)
    p.add_argument("--ppc-factor", type=_positive_float, default=1.0)
    args = p.parse_args(argv)
    from simcore.solver.simulation import SimulationError

    try:
        (entry,) = table1_entries(args.gallery, [args.one])
        arch = init_taichi("cpu" if args.arch in HOST_ARCHES else args.arch)
        result = bake_one(entry, arch, args.scale or default_scale(entry, arch), args.frames,
                          max(FIRST_TIMED, args.start_frame or START_FRAMES.get(entry.name, FIRST_TIMED)),
                          args.ppc_factor)
    except (SceneError, ValueError) as exc:  # PaperBenchError, MemoryRefusal
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    except SimulationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    derived = {k: getattr(result, k) for k in ("ms_per_substep", "substeps_per_frame", "ms_per_frame")}
    print(json.dumps({**asdict(result), **derived}))
    return 0


# -- the tables ---------------------------------------------------------------------------------
TABLE_COLUMNS = ("scene", "our grid", "paper grid", "particles (ours)", "particles (paper)", "ms / substep",
                 "substeps / frame", "ms / frame", "paper ms / frame", "paper / ours")


def table_row(entry: registry.Entry, row: dict) -> list[str]:
    """One row of the table: the paper's figures and ours (or the error)."""
    t = entry.table1
    scene = f"{t.title} ({entry.figure})"
    paper_grid = "x".join(map(str, t.grid))
    if "error" in row:
        return [scene, "-", paper_grid, "-", _count(t.particles), "-", "-", "-", f"{t.ms_per_frame:.2f}",
                f"failed: {row['error']}"]
    ratio = t.ms_per_frame / row["ms_per_frame"]
    return [scene, "x".join(map(str, row["grid"])) + f" (scale {row['scale']:g})", paper_grid,
            _count(row["particles"]), _count(t.particles), f"{row['ms_per_substep']:.1f}",
            f"{row['substeps_per_frame']:.2f}", f"{row['ms_per_frame']:.1f}", f"{t.ms_per_frame:.2f}",
            f"{ratio:.3g}"]


def format_table(entries: list[registry.Entry], rows: list[dict]) -> str:
    return markdown(TABLE_COLUMNS, [table_row(e, r) for e, r in zip(entries, rows)])


MEMORY_COLUMNS = ("scene", "B / slot (est.)", "B / slot (Taichi)", "B / cell (est.)", "B / cell (Taichi)",
                  "B / particle at peak (est.)", "device peak (est.)", "fields held (Taichi)", "RSS growth")


def format_memory(entries: list[registry.Entry], rows: list[dict]) -> str:
    """The device memory table: per particle slot and per cell, the estimate (simcore.plan.memory)
    against Taichi's allocation in the run; the cell figures are the fields of a freshly built
    Simulation other than its particle arrays, over the cells."""
    body = [[e.name, f"{r['estimate_slot_bytes']:.0f}", f"{r['measured_slot_bytes']:.1f}",
             f"{r['estimate_cell_bytes']:.0f}", f"{r['measured_cell_bytes']:.0f}",
             f"{r['estimate_particle_bytes']:.0f}", _mib(r["estimate_device_bytes"]),
             _mib(r["measured_field_bytes"]), _mib(r["rss_growth_bytes"])]
            for e, r in zip(entries, rows) if "error" not in r]
    note = "\n".join([
        "Device memory (est.: simcore.plan.memory.estimate; Taichi: the bytes of the ndarrays alive in this run):",
        "  B / slot: one particle slot of the arrays (their capacity, not the live count)",
        "  B / cell: the arrays of a freshly built Simulation other than its particle arrays, over the cells",
        "  B / particle at peak: every device byte that grows with the particles, over the estimated peak count "
        "(the arrays double; while they grow, the old and the new are both allocated)",
        "  device peak: the estimate of the whole bake; fields held: Taichi's at the end of the timed frames; "
        "RSS growth: the process's resident memory over the bake (on the CPU the fields live there)"])
    return note + "\n\n" + markdown(MEMORY_COLUMNS, body)


def markdown(columns, rows) -> str:
    """A Markdown table with padded columns (readable in a terminal too)."""
    widths = [max([len(c), *(len(r[i]) for r in rows)]) for i, c in enumerate(columns)]

    def line(cells) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths)) + " |"

    return "\n".join([line(columns), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)])


def _count(n: int) -> str:
    return f"{n / 1e3:.0f}k" if n >= 10_000 else f"{n / 1e3:.1f}k"


def _mib(n: int) -> str:
    return f"{n / 2**20:.0f} MiB"


# -- scaling --------------------------------------------------------------------------------------
def scaling_runs(base: float) -> list[tuple[str, float, float]]:
    """(label, scale, particles_per_cell factor) of the four runs: two particle counts on
    the grid of ``base``, two grids at the scene's particles per cell."""
    finer = base * SCALING_CELLS ** (1 / 3)
    return [("fewer particles", base, 0.5), ("more particles", base, 2.0),
            ("coarser grid", base, 1.0), ("finer grid", finer, 1.0)]


def _run_scaling(entry: registry.Entry, args, arch: str, frames: int) -> int:
    base = args.scale or (SCALING_CPU_SCALE if arch in HOST_ARCHES else 1.0)
    start = _start(entry, args)
    print(f"simcore bench --paper --scaling: {entry.table1.title} ({entry.figure}) on {arch}, frames "
          f"{_timed(start, frames)} timed; ms per substep at two particle counts (same grid, "
          f"particles_per_cell x0.5 and x2) and two grids (same particles per cell, cells x{SCALING_CELLS:g})",
          flush=True)
    results = []
    for label, scale, factor in scaling_runs(base):
        _progress(f"{entry.name}: {label}, scale {scale:.3g}, particles_per_cell x{factor:g}")
        results.append(bake_in_child(entry, args.gallery, arch, scale, frames, start, factor))
    failed = [r["error"] for r in results if "error" in r]
    if failed:
        print(f"error: {failed[0]}", file=sys.stderr)
        return 3
    print(format_scaling([label for label, _, _ in scaling_runs(base)], results))
    return 0


SCALING_COLUMNS = ("run", "grid", "cells", "particles", "ms / substep", "substeps / frame")
PAIR_COLUMNS = ("pair", "x particles", "x cells", "x ms / substep", "x ms / substep per x work")


def format_scaling(labels: list[str], results: list[dict]) -> str:
    """The four runs, then each pair's ratios: the time's against the particles' and the
    cells'; ``per x work`` divides the time's ratio by the larger of the two (1: linear)."""
    runs = [[label, "x".join(map(str, r["grid"])), str(r["cells"]), str(r["particles"]),
             f"{r['ms_per_substep']:.1f}", f"{r['substeps_per_frame']:.2f}"] for label, r in zip(labels, results)]
    pairs = []
    for name, (lo, hi) in (("particles, same grid", results[:2]), ("cells, same particles per cell", results[2:])):
        particles = hi["particles"] / lo["particles"]
        cells = hi["cells"] / lo["cells"]
        timing = hi["ms_per_substep"] / lo["ms_per_substep"]
        pairs.append([name, f"{particles:.2f}", f"{cells:.2f}", f"{timing:.2f}",
                      f"{timing / max(particles, cells):.2f}"])
    return markdown(SCALING_COLUMNS, runs) + "\n\n" + markdown(PAIR_COLUMNS, pairs)


if __name__ == "__main__":
    raise SystemExit(_child_main(sys.argv[1:]))
