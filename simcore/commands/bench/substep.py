"""``simcore bench``: ms per substep, phase by phase, on a falling block of water or of sand, the
paper's dust scenes (a sandstorm, an explosion) or a mudslide (moisture, the liquid phase, dust
and the liquid's surface mesh).

Also the PLY write and the surface's meshing per frame, substeps and seconds per frame, with
the backend. The first frame and a rolled-back rehearsal of the timed frames
(:func:`simcore.commands.bench.paper.rehearse`) compile the kernels and are left out. ``--paper``
runs the paper's Table 1 instead (paper.py). Figures: docs/benchmarks.md.
"""

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from simcore.commands.arguments import usage_errors
from simcore.commands.bench import paper as paper_bench
from simcore.commands.mesh import frame_mesh
from simcore.io.ply import particles_to_bytes
from simcore.scene import ARCHES, load_scene
from simcore.solver.device import ArchError, device_name, init_taichi

BLOCK_FRAMES = 6  # the default timed frames of the block and dust cases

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


HELP = "time the solver on a block of water or sand, or a dust scene"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--particles", type=_positive, default=200_000, help="particles in the block")
    parser.add_argument("--resolution", type=_positive, default=64, help="cells per axis (default 64)")
    parser.add_argument("--frames", type=_positive, default=None,
                        help=f"timed frames after one warm-up frame (default {BLOCK_FRAMES}; with --paper "
                             f"{paper_bench.DEFAULT_FRAMES})")
    parser.add_argument("--arch", default="auto", choices=ARCHES, help="compute backend")
    parser.add_argument("--transfer", default="apic", choices=("apic", "flip", "pic"))
    parser.add_argument("--cfl", type=float, default=2.0)
    parser.add_argument("--deterministic", action="store_true",
                        help="time the deterministic mode (solver.deterministic, docs/reliability.md)")
    parser.add_argument("--material", default="liquid", choices=tuple(MATERIALS),
                        help="the block: water, or dry sand (the granular phase)")
    parser.add_argument("--case", default="block", choices=("block", "sandstorm", "explosion", "mudslide"),
                        help="block: a falling block of --material; sandstorm: a sand bed under a spiral "
                             "wind (Fig. 8, Table 1's thresholds); explosion: a ball of powder blown apart "
                             "(Fig. 7); mudslide: wet mud sliding down a slope (Fig. 10's thresholds, "
                             "moisture, the surface mesh)")
    paper_bench.add_arguments(parser)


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


# The dust cases: Table 1's thresholds for Fig. 8, Fig. 7 and Fig. 10; the event starts after
# the warm-up frame, so the timed frames hold the cloud.
DUST_CASES = {
    "sandstorm": """
[materials.block]
preset = "dry_sand"
[[emitters]]
material = "block"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [1.0, 1.0, {height}]
[dust]
diffusion = 0.0005
[transitions]
u_max = 3.5
u_rel = 0.5
rho_th = 0.03
u_min = 0.05
[[forces]]
kind = "vortex"
center = [0.5, 0.5, 0.0]
speed = 4.0
radius = 0.2
updraft = 2.0
inflow = 1.0
particle_drag = 8.0
start_frame = 2
""",
    "explosion": """
[materials.block]
preset = "fine_powder"
[[emitters]]
material = "block"
shape = "sphere"
center = [0.5, 0.5, {centre_z}]
radius = {radius}
[dust]
diffusion = 0.0005
[transitions]
u_max = 4.0
u_rel = 0.5
rho_th = 0.05
u_min = 0.05
[[forces]]
kind = "explosion"
center = [0.5, 0.5, {centre_z}]
frame = 2
strength = 6.0
radius = {blast}
""",
    # Fig. 10's thresholds; a wet lower half (liquid from the start) under a damp cap, on a slope.
    "mudslide": """
[materials.block]
preset = "mud"
[[emitters]]
material = "block"
moisture = 0.6
shape = "box"
min = [0.05, 0.2, 0.45]
max = [{length}, 0.8, {middle}]
[[emitters]]
material = "block"
moisture = 0.2
shape = "box"
min = [0.05, 0.2, {middle}]
max = [{length}, 0.8, {top}]
[[colliders]]
shape = "box"
min = [-0.8, -0.1, -0.1]
max = [0.8, 1.1, 0.1]
rotation_euler = [0.0, 0.5, 0.0]
location = [0.5, 0.5, 0.2]
friction = 0.4
[dust]
diffusion = 0.0005
[transitions]
u_max = 2.0
u_rel = 0.2
rho_th = 0.1
u_min = 0.01
[moisture]
gamma = 0.01
threshold = 0.4
""",
}


def dust_scene_text(case: str, particles: int, resolution: int, frames: int, transfer: str, cfl: float) -> str:
    """A unit cube with a sand bed (sandstorm) or a ball of powder (explosion) of about
    ``particles`` particles at 8 per cell."""
    volume = particles / 8 / resolution**3
    radius = (3 * volume / (4 * 3.141592653589793)) ** (1 / 3)
    if volume > 0.5 or radius > 0.45:
        raise ValueError(f"{particles} particles do not fit the {case} case on a {resolution}^3 grid")
    header = BENCH_SCENE[:BENCH_SCENE.index("[materials.block]")].format(
        frames=frames + 2, resolution=resolution, transfer=transfer, cfl=cfl)
    length = 0.05 + min(0.45, volume / 0.6 / 0.25)  # a 0.25 m deep block on the slope's upper end
    return header + DUST_CASES[case].format(height=volume, centre_z=radius + 0.02, radius=radius,
                                            blast=1.5 * radius, length=length,
                                            middle=0.45 + 0.5 * volume / 0.6 / (length - 0.05),
                                            top=0.45 + volume / 0.6 / (length - 0.05))


@usage_errors(ArchError, ValueError)
def run(args) -> int:
    if args.paper:
        return paper_bench.run(args)
    if args.only or args.scaling or args.scale or args.start_frame:
        raise ValueError("--only, --scale, --start-frame and --scaling go with --paper")
    args.frames = args.frames or BLOCK_FRAMES

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        if args.case == "block":
            text = bench_scene_text(args.particles, args.resolution, args.frames, args.transfer, args.cfl,
                                    args.material)
        else:
            text = dust_scene_text(args.case, args.particles, args.resolution, args.frames, args.transfer,
                                   args.cfl)
        path.write_text(text)
        scene = load_scene(path)
        if args.deterministic:
            scene = replace(scene, solver=replace(scene.solver, deterministic=True))
        arch = init_taichi(args.arch)
        from simcore.solver.simulation import Simulation

        sim = Simulation(scene, profile=True)
        device = device_name(arch)
        n = sim.state.particles.n
        what = args.material if args.case == "block" else f"{args.case}:"
        print(f"simcore bench: {what} {n} particles, grid {'x'.join(map(str, scene.domain.shape))}, "
              f"{args.transfer}, arch {arch} ({device}){', deterministic' if args.deterministic else ''}")
        def surface() -> float:
            """Mesh the liquid as a bake does; seconds (0 without a surface layer)."""
            if not scene.surface.enabled:
                return 0.0
            t = time.perf_counter()
            frame_mesh(sim.particle_arrays(), scene, sim.state.grid.solid_phi.to_numpy(), scene.surface)
            return time.perf_counter() - t

        t0 = time.perf_counter()
        sim.advance_frame()
        particles_to_bytes(sim.particle_arrays())
        surface()
        # kernels first called in the timed frames (the first sort) compile here
        paper_bench.rehearse(sim, args.frames)
        print(f"warm-up (compiles kernels): {time.perf_counter() - t0:.2f} s")
        sim.timers.reset()
        substeps, io_seconds, surface_seconds, iterations = 0, 0.0, 0.0, 0
        t0 = time.perf_counter()
        for _ in range(args.frames):
            stats = sim.advance_frame()
            substeps += stats.substeps
            iterations += stats.pressure_iterations
            t_io = time.perf_counter()
            particles_to_bytes(sim.particle_arrays())  # download + encode, as a bake does
            io_seconds += time.perf_counter() - t_io
            surface_seconds += surface()
        wall = time.perf_counter() - t0
    phases = dict(sim.timers.seconds)
    print(f"{'phase':<12}{'ms/substep':>12}")
    for name in ("advect", "p2g", "projection", "yield", "g2p", "moisture", "wind", "transitions", "dust"):
        if name not in phases:  # the yield step runs only with a granular material, etc.
            continue
        print(f"{name:<12}{1e3 * phases.get(name, 0.0) / substeps:>12.2f}")
    step_ms = 1e3 * sum(phases.values()) / substeps
    print(f"{'substep':<12}{step_ms:>12.2f}")
    print(f"{'I/O':<12}{1e3 * io_seconds / args.frames:>12.2f}  (ms per frame, PLY encode)")
    if scene.surface.enabled:
        print(f"{'surface':<12}{1e3 * surface_seconds / args.frames:>12.2f}  (ms per frame, SDF + OpenVDB mesh, "
              f"refinement {scene.surface.refinement})")
    print(f"substeps per 1/24 s frame: {substeps / args.frames:.2f}")
    print(f"pressure iterations per substep: {iterations / substeps:.1f}"
          + (" (both projections)" if sim.granular else ""))
    if sim.granular:
        cells, groups = sim.granular.count_rigid(sim.state.grid, (0, 0, 0) + sim.state.grid.shape)
        granular = int(sim.state.grid.granular.to_numpy().sum())
        print(f"granular cells at the end: {granular}, rigid {cells} in {groups} groups")
    if sim.moisture:
        counts, _ = sim.phase_totals(sim.particle_arrays())
        print(f"at the end: {counts['liquid']} liquid particles of {sum(counts.values())}")
    if sim.cloud:
        counts, masses = sim.phase_totals(sim.particle_arrays())
        print(f"at the end: {counts['dust_particles']} dust particles, cloud {masses['cloud']:.4g} kg "
              f"of {sum(masses.values()):.4g} kg")
    print(f"seconds per frame: {wall / args.frames:.3f}")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m simcore.commands.bench.substep",
                                description=__doc__.splitlines()[0])
    add_arguments(p)
    raise SystemExit(run(p.parse_args()))
