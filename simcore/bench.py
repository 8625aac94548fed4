"""``simcore bench``: time the solver on a falling block of water or of sand.

Prints ms per substep split by phase (advect + emit, P2G, projection, the granular yield
step, G2P), the PLY write time per frame (I/O), substeps per 1/24 s frame and seconds per
frame, with the backend. The first frame (kernel compilation) is excluded from the figures.
"""

import argparse
import tempfile
import time
from pathlib import Path

from .scene import ARCHES

BENCH_SCENE = """
[scene]
name = "bench_block"
fps = 24
frames = {frames}

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 1.0, 1.0]
resolution = {resolution}
wall_friction = 0.0

[solver]
transfer = "{transfer}"
cfl = {cfl}

[materials.block]
{material_keys}
particles_per_cell = 8

[[emitters]]
material = "block"
shape = "box"
min = [{lo_xy}, {lo_xy}, {lo_z}]
max = [{hi_xy}, {hi_xy}, {hi_z}]
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--particles", type=_positive, default=200_000, help="particles in the block")
    parser.add_argument("--resolution", type=_positive, default=64, help="cells per axis (default 64)")
    parser.add_argument("--frames", type=_positive, default=6, help="timed frames after one warm-up frame")
    parser.add_argument("--arch", default="auto", choices=ARCHES, help="compute backend")
    parser.add_argument("--transfer", default="apic", choices=("apic", "flip", "pic"))
    parser.add_argument("--cfl", type=float, default=2.0)
    parser.add_argument("--material", default="liquid", choices=tuple(MATERIALS),
                        help="the block: water, or dry sand (the granular phase)")


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer; got {text}")
    return value


MATERIALS = {"liquid": 'kind = "liquid"', "granular": 'preset = "dry_sand"'}


def bench_scene_text(particles: int, resolution: int, frames: int, transfer: str, cfl: float,
                     material: str = "liquid") -> str:
    """A cube domain with a block of water or sand (8 per cell) lifted a little off the floor:
    the water splashes across the floor, the sand collapses into a heap."""
    dx = 1.0 / resolution
    side = (particles / 8) ** (1 / 3) * dx
    if side > 0.9:
        raise ValueError(f"{particles} particles do not fit a {resolution}^3 grid at 8 per cell")
    lo = 0.5 - side / 2
    return BENCH_SCENE.format(frames=frames + 2, resolution=resolution, transfer=transfer, cfl=cfl,
                              material_keys=MATERIALS[material], lo_xy=lo, hi_xy=lo + side, lo_z=0.05,
                              hi_z=0.05 + side)


def run(args) -> int:
    from .device import init_taichi
    from .io.ply import particles_to_bytes
    from .scene import load_scene

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(bench_scene_text(args.particles, args.resolution, args.frames, args.transfer, args.cfl,
                                         args.material))
        scene = load_scene(path)
        arch = init_taichi(args.arch)
        from .simulation import Simulation

        sim = Simulation(scene, profile=True)
        device = _device_name(arch)
        n = sim.state.particles.n
        print(f"simcore bench: {n} {args.material} particles, grid {'x'.join(map(str, scene.domain.shape))}, "
              f"{args.transfer}, arch {arch} ({device})")
        t0 = time.perf_counter()
        sim.advance_frame()
        particles_to_bytes(sim.particle_arrays())
        print(f"warm-up frame (compiles kernels): {time.perf_counter() - t0:.2f} s")
        sim.timers.reset()
        substeps, io_seconds, iterations = 0, 0.0, 0
        t0 = time.perf_counter()
        for _ in range(args.frames):
            stats = sim.advance_frame()
            substeps += stats.substeps
            iterations += stats.pressure_iterations
            t_io = time.perf_counter()
            particles_to_bytes(sim.particle_arrays())  # download + encode, as a bake does
            io_seconds += time.perf_counter() - t_io
        wall = time.perf_counter() - t0
    phases = dict(sim.timers.seconds)
    print(f"{'phase':<12}{'ms/substep':>12}")
    for name in ("advect", "p2g", "projection", "yield", "g2p"):
        if name not in phases:  # the yield step runs only with a granular material
            continue
        print(f"{name:<12}{1e3 * phases.get(name, 0.0) / substeps:>12.2f}")
    step_ms = 1e3 * sum(phases.values()) / substeps
    print(f"{'substep':<12}{step_ms:>12.2f}")
    print(f"{'I/O':<12}{1e3 * io_seconds / args.frames:>12.2f}  (ms per frame, PLY encode)")
    print(f"substeps per 1/24 s frame: {substeps / args.frames:.2f}")
    print(f"pressure iterations per substep: {iterations / substeps:.1f}"
          + (" (both projections)" if sim.granular else ""))
    if sim.granular:
        cells, groups = sim.granular.count_rigid(sim.state.grid, (0, 0, 0) + sim.state.grid.shape)
        granular = int(sim.state.grid.granular.to_numpy().sum())
        print(f"granular cells at the end: {granular}, rigid {cells} in {groups} groups")
    print(f"seconds per frame: {wall / args.frames:.3f}")
    return 0


def _device_name(arch: str) -> str:
    if arch == "cuda":
        try:
            import subprocess

            return subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                                  capture_output=True, text=True, timeout=10).stdout.strip() or "CUDA GPU"
        except (OSError, subprocess.SubprocessError):
            return "CUDA GPU"
    import os
    import platform

    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} threads"


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m simcore.bench", description=__doc__.splitlines()[0])
    add_arguments(p)
    raise SystemExit(run(p.parse_args()))
