"""Kernels compile once (simcore/solver/launch.py): not again for a new Simulation, a growth of the
particle arrays, a scene with other materials or, with run-time shapes, another resolution (in
the process or in the offline cache); run-time shapes index as numpy does; the bake shows its
compilation; both shape modes give the same particles; `simcore warmup`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support import write_scene

from simcore.io.ply import read_particles
from simcore.scene import load_scene
from simcore.solver.launch import COMPILES
from simcore.solver.simulation import Simulation

TIMEOUT = 600

SCENE = """\
[scene]
name = "compile_{name}"
frames = 4

[domain]
min = [0.0, 0.0, 0.0]
max = [0.4, 0.4, 0.4]
resolution = {resolution}

[materials.water]
kind = "liquid"

[materials.sand]
preset = "dry_sand"
friction_angle = {angle}

[[emitters]]
material = "water"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.15, 0.4, 0.15]

[[emitters]]
material = "sand"
shape = "box"
min = [0.25, 0.1, 0.0]
max = [0.4, 0.3, 0.1]

[[emitters]]
material = "water"
shape = "box"
min = [0.18, 0.18, 0.3]
max = [0.22, 0.22, 0.34]
velocity = [0.0, 0.0, -1.0]
start_frame = 1
end_frame = 4
"""


def compile_scene(folder: Path, name: str, resolution: int = 12, angle: float = 30.0) -> Path:
    """SCENE as ``folder/{name}.toml``."""
    return write_scene(folder, SCENE.format(name=name, resolution=resolution, angle=angle), f"{name}.toml")


def advance(sim, frames: int) -> None:
    for _ in range(frames):
        sim.advance_frame()


def test_a_second_simulation_another_material_and_a_growth_compile_nothing(taichi_cpu, tmp_path):
    """After one bake of the scene, a new Simulation with another friction angle and a growth
    of its particle arrays (a new Particles) compile no kernel."""
    first = Simulation(load_scene(compile_scene(tmp_path, "first")))
    advance(first, 3)
    first.particle_arrays()  # what each frame's write reads
    before = COMPILES.kernels
    sim = Simulation(load_scene(compile_scene(tmp_path, "other", angle=38.0)))
    advance(sim, 1)
    capacity = sim.state.particles.capacity
    sim.ensure_capacity(capacity + 1)  # as an emission or a transition that runs out of room does
    assert sim.state.particles.capacity == 2 * capacity
    advance(sim, 2)
    assert COMPILES.kernels == before


def test_another_resolution_compiles_nothing_with_run_time_shapes(taichi_cpu, tmp_path):
    """With SIMCORE_KERNEL_SHAPES=runtime (the suite's mode) a scene at another resolution
    compiles no kernel either."""
    from simcore.solver import launch

    assert launch.RUNTIME_SHAPES
    advance(Simulation(load_scene(compile_scene(tmp_path, "a", resolution=12))), 2)
    before = COMPILES.kernels
    advance(Simulation(load_scene(compile_scene(tmp_path, "b", resolution=15))), 2)
    assert COMPILES.kernels == before


def bake(scene: Path, out: Path, env: dict, *extra: str) -> list[dict]:
    result = subprocess.run([sys.executable, "-m", "simcore", "bake", str(scene), "--out", str(out), "--arch",
                             "cpu",
                             "--progress", "json", *extra], capture_output=True, text=True, timeout=TIMEOUT,
                            env={**os.environ, **env})
    assert result.returncode == 0, result.stderr
    return [json.loads(line) for line in result.stdout.splitlines()]


def test_a_bake_at_another_resolution_finds_every_kernel_in_the_offline_cache(tmp_path):
    """With run-time shapes (the suite's mode), two bakes (processes) of one scene at 12 and
    then 15 cells per axis into an offline cache of their own: the second adds no kernel to it
    (it compiles nothing for its resolution)."""
    cache = tmp_path / "kernel_cache"
    env = {"SIMCORE_KERNEL_SHAPES": "runtime", "TI_OFFLINE_CACHE_FILE_PATH": str(cache)}
    bake(compile_scene(tmp_path, "twelve", resolution=12), tmp_path / "twelve", env, "--frames", "2")
    before = {path.name for path in cache.rglob("*.tic")}
    bake(compile_scene(tmp_path, "fifteen", resolution=15), tmp_path / "fifteen", env, "--frames", "2")
    after = {path.name for path in cache.rglob("*.tic")}
    assert len(before) > 10 and after == before


def test_the_shape_specialised_kernels_give_the_suites_particles(tmp_path):
    """A bake with the default, shape-specialised kernels (a subprocess) and one with
    run-time shapes give the same particles, to float rounding, after 4 frames of water,
    sand and an inflow; the JSON progress reports the compilation before the first frame."""
    scene = compile_scene(tmp_path, "modes")
    events = bake(scene, tmp_path / "static", {"SIMCORE_KERNEL_SHAPES": "static"})
    compile_events = [e for e in events if e["event"] == "compile"]
    first_frame = next(i for i, e in enumerate(events) if e["event"] == "frame" and e["frame"] == 2)
    assert compile_events and events.index(compile_events[0]) < first_frame
    done = [e for e in compile_events if e.get("done")]
    assert done and done[0]["kernels"] > 10 and done[0]["seconds"] >= 0.0
    bake(scene, tmp_path / "runtime", {"SIMCORE_KERNEL_SHAPES": "runtime"})
    a = read_particles(tmp_path / "static" / "particles" / "particles_0004.ply")
    b = read_particles(tmp_path / "runtime" / "particles" / "particles_0004.ply")
    assert len(a) == len(b) > 1000
    np.testing.assert_array_equal(a["id"], b["id"])
    for axis in "xyz":
        assert np.abs(a[axis] - b[axis]).max() < 1e-4  # m: dx is 3.3 cm


def test_a_bad_shape_mode_is_refused_in_one_line(tmp_path):
    result = subprocess.run([sys.executable, "-c", "import simcore.solver.launch"], capture_output=True, text=True,
                            timeout=TIMEOUT, env={**os.environ, "SIMCORE_KERNEL_SHAPES": "fast"})
    assert result.returncode != 0
    assert "SIMCORE_KERNEL_SHAPES: allowed: static, runtime; got: 'fast'" in result.stderr


def test_warmup_compiles_the_phases_and_says_what_it_did(tmp_path):
    result = subprocess.run([sys.executable, "-m", "simcore", "warmup", "--arch", "cpu"], capture_output=True,
                            text=True, timeout=TIMEOUT)
    assert result.returncode == 0, result.stderr
    summary = result.stdout.splitlines()[0]
    assert summary.startswith("warmup on x64: ")
    reached, of = (int(n) for n in summary.split("; ")[1].split(" kernels")[0].split(" of "))
    assert reached >= 0.9 * of  # a few rare kernels may be left for the first bake that needs them
    for tag in ("liquid/apic", "liquid/flip", "liquid/pic", "sand/apic", "mud/apic"):
        assert tag in result.stderr


def test_auto_never_picks_a_software_vulkan_device():
    """Where every Vulkan device is a CPU one (Mesa's llvmpipe), or there is none, auto runs on
    Taichi's CPU backend."""
    from simcore.solver.vulkan_probe import only_software_vulkan

    code = "from simcore.solver.device import init_taichi; print(init_taichi('auto'))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT)
    assert result.returncode == 0, result.stderr
    if only_software_vulkan():
        assert result.stdout.split()[-1] in ("x64", "arm64", "cuda")


def test_a_kernel_error_still_names_its_line_twice(taichi_cpu):
    """Source excerpts are formatted once per AST node (simcore/solver/taichi_front_end.py):
    an error in a kernel names its file, line and the code under a caret, the second time
    too."""
    import taichi as ti

    from simcore.solver.launch import kernel

    @kernel
    def broken():  # no annotations: this file's are strings (from __future__ import annotations)
        y = ti.f32(1.0) + not_defined_anywhere  # noqa: F821
        y += 1.0

    line = broken.fn.__code__.co_firstlineno + 2
    for _ in range(2):
        with pytest.raises(Exception) as error:
            broken()
        text = str(error.value)
        assert f'{Path(__file__).name}", line {line}' in text
        assert "not_defined_anywhere" in text and "^" in text



def test_the_short_line_wrapper_wraps_as_textwrap_does():
    """taichi_front_end.ShortLineWrapper gives textwrap's lines for every line of the solver's
    source, each caret line the front end makes for it, and the edge cases around its fast path
    (80 and 81 columns, blank, trailing spaces, tabs, hyphens, non-ASCII)."""
    import textwrap

    import simcore
    from simcore.solver.taichi_front_end import ShortLineWrapper

    texts = ["", " ", " " * 80, " " * 81, "a" * 80, "a" * 81, "x = 1   ", "  y = -2 - z  ", "\tz = 3",
             "a-b " * 20, "a-b " * 21, "é = 1", "w" + " " * 79 + "v", " " * 79 + "^"]
    for path in sorted(Path(simcore.__file__).parent.rglob("*.py")):
        for line in path.read_text().splitlines():
            code = line.rstrip()
            first = len(code) - len(code.lstrip())
            texts += [line, code, " " * first + "^" * (len(code) - first)]
    expected, fast = textwrap.TextWrapper(width=80), ShortLineWrapper(width=80)
    for text in texts:
        assert fast.wrap(text) == expected.wrap(text), repr(text)


CONSTANTS_PROBE = """
import taichi as ti
from simcore.solver.device import init_taichi
init_taichi("cpu")
from simcore.solver import launch
from simcore.solver.state import GRID, MacGrid

@launch.kernel
def cell_of_point(grid: GRID.type, x: ti.math.vec3) -> ti.math.ivec3:
    return ti.floor((x - grid.origin) / grid.dx, ti.i32)

a = MacGrid((4, 4, 4), (0.0, 0.0, 0.0), 0.25)
b = MacGrid((4, 4, 4), (1.0, 0.0, 0.0), 0.5)
got = [list(cell_of_point(g, ti.math.vec3(1.3, 0.6, 0.1))) for g in (a, b, a)]
print(launch.RUNTIME_SHAPES, len(cell_of_point._by_shapes) - 1, got)
"""


def run_probe(tmp_path: Path, text: str, env: dict) -> str:
    """Run ``text`` as a script (Taichi reads a kernel's source from its file); its stdout."""
    script = tmp_path / "probe.py"
    script.write_text(text)
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=TIMEOUT,
                            env={**os.environ, **env})
    assert result.returncode == 0, result.stderr
    return result.stdout.strip().splitlines()[-1]


@pytest.mark.parametrize("mode, instances", [("static", 2), ("runtime", 0)])
def test_the_grids_dx_and_origin_are_literals_of_a_static_instance(tmp_path, mode, instances):
    """launch.Constant: two grids of one shape but another dx and origin get one kernel
    instance each with the default shapes (their dx and origin compiled in), none beyond the
    shared one with run-time shapes; both read the right values."""
    runtime, extra, got = run_probe(tmp_path, CONSTANTS_PROBE, {"SIMCORE_KERNEL_SHAPES": mode}).split(" ", 2)
    assert runtime == str(mode == "runtime") and int(extra) == instances
    assert json.loads(got) == [[5, 2, 0], [0, 1, 0], [5, 2, 0]]


LAUNCH_PROBE = """
import numpy as np
import taichi as ti
from taichi.lang import impl
from simcore.solver.device import init_taichi
init_taichi("cpu")
from simcore.solver.launch import kernel

@kernel(cfg_optimization=False)
def add(values: ti.types.ndarray(dtype=ti.f32, ndim=1), amount: ti.f32):
    for i in range(values.shape[0]):
        values[i] += amount * (i + 1)

values = ti.ndarray(ti.f32, 5)
values.fill(0.0)
for amount in (1.0, 2.0, 3.5):
    add(values, amount)
(plan,) = add._launches.values()
print(values.to_numpy().tolist(), plan._ctx is not None, impl.get_runtime().prog.config().cfg_optimization)
"""


def test_a_kept_launch_context_serves_every_launch_and_compile_options_are_restored(tmp_path):
    """On the CPU a plan keeps one launch context (arrays written by address): launches of
    one kernel with new numbers each time all reach the same array. A kernel's compile options
    hold only while it compiles."""
    line = run_probe(tmp_path, LAUNCH_PROBE, {})
    values, kept, cfg = line.rsplit(" ", 2)
    np.testing.assert_allclose(json.loads(values), 6.5 * np.arange(1, 6))
    assert kept == "True" and cfg == "True"


def test_bound_views_read_the_right_shape_in_every_block(taichi_cpu):
    """A view's run-time shape is bound once per loop body (launch._ViewPack._bound): read
    first inside a branch, a while loop's test or an inner loop, and again after them, it
    indexes as numpy does, on two shapes with one kernel instance."""
    import taichi as ti

    from simcore.solver.launch import CellArray, cells, kernel

    def shifted_sums(out, u, flag):  # annotated below: this file's annotations are strings
        for i, j in ti.ndrange(u.shape[0] - 1, u.shape[1]):
            if flag > 0:
                out[i, j, 0] = u[i + 1, j, 0]  # first read inside a branch
            else:
                out[i, j, 0] = -u[i + 1, j, 0]
            k = 1
            while k < u.shape[2]:  # read in a while loop's test
                out[i, j, k] = out[i, j, k - 1] + u[i, j, k]
                k += 1
            for m in range(u.shape[2]):  # and after the branch and the loop
                out[i, j, m] += u[i, j, m]

    shifted_sums.__annotations__ = {"out": cells(ti.f32), "u": cells(ti.f32), "flag": ti.i32}
    shifted_sums = kernel(shifted_sums)
    for shape in ((4, 5, 6), (7, 3, 2)):
        values = np.arange(np.prod(shape), dtype=np.float32).reshape(shape)
        u, out = CellArray(ti.f32, shape), CellArray(ti.f32, shape)
        u.from_numpy(values)
        out.fill(0.0)
        shifted_sums(out, u, 1)
        expected = np.zeros(shape, np.float32)
        expected[:-1, :, 0] = values[1:, :, 0]
        for k in range(1, shape[2]):
            expected[:-1, :, k] = expected[:-1, :, k - 1] + values[:-1, :, k]
        expected[:-1] += values[:-1]
        np.testing.assert_array_equal(out.to_numpy(), expected)
    assert shifted_sums.instances == 1


LSR_PROBE = """
import ctypes
import taichi as ti
from taichi._lib.core import taichi_python
from simcore.solver import llvm_codegen
from simcore.solver.device import init_taichi
option = b"_ZL10DisableLSR"  # LLVM's cl::opt<bool> behind -disable-lsr (TargetPassConfig.cpp)
symbols = llvm_codegen.symbol_table(taichi_python.__file__, (option, llvm_codegen.ANCHOR))
if symbols is None:
    print("unavailable")
    raise SystemExit
at, size = symbols[option]
storage = llvm_codegen.load_address(taichi_python.__file__, symbols) + at
before = ctypes.string_at(storage, size)
init_taichi("cpu")
after = ctypes.string_at(storage, size)
field = ti.field(ti.f32, 64)

@ti.kernel
def strided():
    for i in range(8):
        for k in range(8):
            field[8 * i + k] = 3.0 * i + k

strided()
print(before != after, llvm_codegen.skip_repeated_strength_reduction(),
      sum(abs(field[8 * i + k] - (3.0 * i + k)) for i in range(8) for k in range(8)))
"""


def test_the_cpu_backend_loads_kernels_without_a_second_strength_reduction(tmp_path):
    """init_taichi("cpu") turns off the JIT code generator's loop strength reduction
    (simcore/solver/llvm_codegen.py): LLVM's own option changes, and kernels with strided loops
    still compute what they should. Where the library has no symbol table (not a PyPI wheel on
    Linux) it must say so rather than pass silently: the test skips."""
    got = run_probe(tmp_path, LSR_PROBE, {})
    if got == "unavailable":
        pytest.skip("taichi_python has no symbol table here: kernels load with LLVM's defaults")
    changed, enabled, error = got.split()
    assert (changed, enabled) == ("True", "True")
    assert float(error) == 0.0

