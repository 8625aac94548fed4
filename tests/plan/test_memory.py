"""The memory estimate and the refusal before a bake (simcore/plan/memory.py, docs/memory.md).

The estimate is checked against real simulations built in a subprocess on Taichi's CPU
backend: the bytes Taichi reports for its fields (the sizes of its SNode trees) and the
growth of the process's resident memory.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from simcore.plan import memory
from simcore.plan.memory import MemoryRefusal, check, describe, estimate, parse_size
from simcore.scene import load_scene

REPO = Path(__file__).resolve().parents[2]
# every scene file shipped (the gallery's registry is no scene)
SHIPPED = sorted(p for p in (REPO / "scenes").glob("*.toml") if p.name != "gallery.toml")
GiB = 2**30


def write_scene(folder: Path, name: str = "box", resolution: int = 32, ppc: int = 8, kind: str = "granular",
                fill: str = "[0.0, 0.0, 0.0], [1.0, 1.0, 0.5]", extra: str = "", frames: int = 24) -> Path:
    """A 1 m cube holding one box of material (``fill``: its min and max)."""
    lo, hi = fill.split("], [")
    material = 'preset = "dry_sand"' if kind == "granular" else 'kind = "liquid"'
    path = folder / f"{name}.toml"
    path.write_text(textwrap.dedent(f"""\
        [scene]
        name = "{name}"
        frames = {frames}
        [domain]
        min = [0.0, 0.0, 0.0]
        max = [1.0, 1.0, 1.0]
        resolution = {resolution}
        [materials.m]
        {material}
        particles_per_cell = {ppc}
        [[emitters]]
        material = "m"
        shape = "box"
        min = {lo}]
        max = [{hi}
        """) + textwrap.dedent(extra))
    return path


def test_memory_module_does_not_import_taichi():
    """`simcore validate` prints the estimate without starting Taichi."""
    code = "import sys, simcore.plan.memory; sys.exit('taichi' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0


def test_the_estimate_reads_the_declarations():
    """The particle arrays are solver/declarations.py's (98 bytes a slot, 78 of state that
    the host copies); the surface's constants are surface.py's."""
    import numpy as np

    from simcore.solver import declarations, surface
    from simcore.solver.state import Particles

    assert memory.SLOT_BYTES == 98 and memory.LAYOUT_BYTES == 78
    assert memory.LAYOUT_BYTES == sum(int(np.prod(s, dtype=int)) * np.dtype(d).itemsize
                                      for s, d in Particles.LAYOUT.values())
    assert tuple(Particles.LAYOUT) == declarations.PARTICLE_STATE
    assert (memory.SUPPORT_PER_RADIUS, memory.MARGIN_POINTS) == (surface.SUPPORT_PER_RADIUS, surface.MARGIN_POINTS)


# Where an ndarray may be made: the allocator and the launcher's own array types.
ALLOCATORS = {"allocation.py", "launch.py"}
ALLOCATION = re.compile(r"\b(ti\.ndarray|ti\.field|(Vector|Matrix)\.(ndarray|field)|CellArray|element_ndarray)\(")


def test_every_device_array_is_allocated_from_a_declaration():
    """No solver module makes an ndarray but through solver/allocation.py (so every array has
    its declaration, which the estimate reads)."""
    found = [f"{path.relative_to(REPO)}:{n}: {line.strip()}"
             for path in sorted((REPO / "simcore" / "solver").rglob("*.py")) if path.name not in ALLOCATORS
             for n, line in enumerate(path.read_text().splitlines(), 1) if ALLOCATION.search(line.split("#")[0])]
    assert not found, "\n".join(found)


def test_linear_in_particles_and_cells(tmp_path):
    """Device bytes are a + b * particles at a fixed grid, and grow with the cells at a fixed
    fill fraction: per cell the same within a few percent from 32^3 to 128^3."""
    by_ppc = {ppc: estimate(load_scene(write_scene(tmp_path, f"p{ppc}", ppc=ppc))) for ppc in (1, 8, 27, 64)}
    particle_side = {ppc: sum(p.particle for p in e.device.values()) for ppc, e in by_ppc.items()}
    for ppc, e in by_ppc.items():
        assert e.particles == pytest.approx(32 * 32 * 16 * ppc, rel=1e-6)
        assert particle_side[ppc] == pytest.approx(particle_side[1] * ppc, rel=1e-6)
        assert e.device_bytes - particle_side[ppc] == by_ppc[1].device_bytes - particle_side[1]  # the grid's
    by_res = {n: estimate(load_scene(write_scene(tmp_path, f"r{n}", resolution=n))) for n in (32, 64, 128)}
    for n, e in by_res.items():
        assert e.cells == n**3
        assert e.particles == pytest.approx(n**3 / 2 * 8, rel=1e-6)
        assert e.bytes_per_cell == pytest.approx(by_res[128].bytes_per_cell, rel=0.05)
        assert e.device_bytes == pytest.approx(by_res[32].device_bytes * (n / 32) ** 3, rel=0.05)
    assert by_res[64].host_bytes < by_res[128].host_bytes


def test_a_resolution_1024_domain_full_of_sand_is_refused(tmp_path):
    scene = load_scene(write_scene(tmp_path, "dune", resolution=1024, fill="[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]"))
    e = estimate(scene)
    assert e.cells == 1024**3 and e.particles == 8 * 1024**3
    assert e.device_bytes > 1000 * GiB
    for arch, free in (("cuda", 80 * GiB), ("cpu", 64 * GiB), ("x64", 2000 * GiB)):
        with pytest.raises(MemoryRefusal) as err:
            check(scene, arch, available=free)
        message = str(err.value)
        assert "\n" not in message
        assert message.startswith(f"{scene.path}: the bake needs about ")
        assert re.search(r"\d+\.\d GiB .*\(8\.6 G particles x \d+ B, 1\.1 G cells x \d+ B", message), message
        assert f"{free / GiB:.1f} GiB free" in message
        assert message.endswith("; lower domain.resolution or materials.m.particles_per_cell")
        assert ("cuda has" if arch == "cuda" else "the host has") in message


def test_the_environment_overrides_what_is_free(tmp_path, monkeypatch):
    scene = load_scene(write_scene(tmp_path, resolution=64))
    need = estimate(scene)
    monkeypatch.setenv(memory.ENV_LIMIT, "64MiB")
    assert memory.available_bytes("cpu") == memory.available_bytes("cuda") == 64 * 2**20
    with pytest.raises(MemoryRefusal, match="but the host has 64 MiB free"):
        check(scene, "cpu")
    monkeypatch.setenv(memory.ENV_LIMIT, str(need.device_bytes + need.host_bytes + 2**20))
    assert check(scene, "cpu") == need
    monkeypatch.setenv(memory.ENV_LIMIT, "lots")
    with pytest.raises(ValueError, match="SIMCORE_MEMORY_LIMIT"):
        check(scene, "cpu")


@pytest.mark.parametrize("text, size", [("2GiB", 2 * GiB), ("512 MiB", 512 * 2**20), ("3e9", 3 * 10**9),
                                        ("1.5GB", 1_500_000_000), ("4096", 4096), ("2 KiB", 2048), ("1T", 10**12)])
def test_parse_size(text, size):
    assert parse_size(text) == size


def test_available_memory_never_crashes(monkeypatch):
    monkeypatch.delenv(memory.ENV_LIMIT, raising=False)
    host = memory.available_bytes("cpu")
    assert host is None or host > 0
    assert memory.available_bytes("x64") == pytest.approx(host, rel=0.2)
    cuda = memory.available_bytes("cuda")  # None on a machine without a CUDA driver or device
    assert cuda is None or cuda > 0
    assert memory.available_bytes("vulkan") is None
    assert memory.available_bytes("auto") is not None  # CUDA's, or the host's without CUDA


class FakeDriver:
    """The libcuda calls cuda_available makes, recorded; ``legacy``: without the _v2 names."""

    def __init__(self, current: bool = False, init: int = 0, info: int = 0, legacy: bool = False):
        self.current, self.init, self.info, self.calls = current, init, info, []
        if not legacy:
            for name in ("cuMemGetInfo", "cuCtxPushCurrent", "cuCtxPopCurrent", "cuDevicePrimaryCtxRelease"):
                setattr(self, name + "_v2", getattr(self, name))

    def cuInit(self, flags):
        self.calls.append("init")
        return self.init

    def cuCtxGetCurrent(self, context):
        context._obj.value = 0x1234 if self.current else None
        return 0

    def cuDeviceGet(self, device, ordinal):
        device._obj.value = ordinal
        return 0

    def cuDevicePrimaryCtxRetain(self, context, device):
        self.calls.append("retain")
        context._obj.value = 0x5678
        return 0

    def cuCtxPushCurrent(self, context):
        self.calls.append("push")
        return 0

    def cuMemGetInfo(self, free, total):
        self.calls.append("info")
        free._obj.value, total._obj.value = 7 * GiB, 80 * GiB
        return self.info

    def cuCtxPopCurrent(self, context):
        self.calls.append("pop")
        return 0

    def cuDevicePrimaryCtxRelease(self, device):
        self.calls.append("release")
        return 0


@pytest.mark.parametrize("driver, free, calls", [
    (FakeDriver(), 7 * GiB, ["init", "retain", "push", "info", "pop", "release"]),
    (FakeDriver(legacy=True), 7 * GiB, ["init", "retain", "push", "info", "pop", "release"]),
    (FakeDriver(current=True), 7 * GiB, ["init", "info"]),
    (FakeDriver(init=100), None, ["init"]),
    (FakeDriver(info=2), None, ["init", "retain", "push", "info", "pop", "release"])])
def test_cuda_free_memory_through_the_driver(monkeypatch, driver, free, calls):
    """cuMemGetInfo in the current context, else in the primary one, which is released again;
    any failure is None, never an exception."""
    import ctypes

    monkeypatch.delenv(memory.ENV_LIMIT, raising=False)
    monkeypatch.setattr(ctypes, "CDLL", lambda name: driver)
    assert memory.cuda_available() == free
    assert driver.calls == calls
    if free is not None:
        assert memory.available_bytes("cuda") == memory.available_bytes("auto") == free


def test_no_cuda_driver(monkeypatch):
    import ctypes

    def missing(name):
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.delenv(memory.ENV_LIMIT, raising=False)
    monkeypatch.setattr(ctypes, "CDLL", missing)
    assert memory.cuda_available() is None
    assert memory.available_bytes("auto") == pytest.approx(memory.available_bytes("cpu"), rel=0.2)


def test_the_gpu_check_counts_taichis_reserve(tmp_path, monkeypatch):
    monkeypatch.delenv(memory.ENV_LIMIT, raising=False)
    scene = load_scene(write_scene(tmp_path, resolution=64))
    e = estimate(scene)
    assert check(scene, "cuda", available=e.device_bytes + memory.CUDA_RESERVE_BYTES) == e
    with pytest.raises(MemoryRefusal, match=r"1\.0 GiB for Taichi's runtime\) but cuda has"):
        check(scene, "cuda", available=e.device_bytes + memory.CUDA_RESERVE_BYTES - 1)
    with pytest.raises(MemoryRefusal, match=r"on the GPU \(.*\) but vulkan has"):  # a size the caller knows
        check(scene, "vulkan", available=e.device_bytes - 1)
    assert check(scene, "vulkan") == e  # its free memory cannot be asked: only the host is checked


def test_shipped_scenes_fit_and_are_listed_in_the_docs():
    """Every shipped scene fits a 4 GiB CPU and an 8 GiB GPU, and docs/memory.md lists its
    estimate (regenerate the table with python -m simcore.plan.memory scenes/*.toml)."""
    doc = (REPO / "docs" / "memory.md").read_text()
    for path in SHIPPED:
        scene = load_scene(path)
        e = check(scene, "cpu", available=4 * GiB)
        assert check(scene, "cuda", available=8 * GiB) == e
        assert e.device_bytes + e.host_bytes < 4 * GiB
        row = re.search(rf"^\| {path.stem} \| [0-9x]+ \| [^|]+ \| (\d+) MiB \|", doc, re.M)
        assert row, f"docs/memory.md lists no estimate for {path.name}"
        assert int(row[1]) == pytest.approx(e.device_bytes / 2**20, rel=0.1, abs=2), path.name
        line = describe(e)
        assert line.startswith("memory: about ") and "\n" not in line and " on the host" in line


def test_inflows_and_transitions_add_particles(tmp_path):
    """An inflow adds its flux over its frames (at most the domain full); the transitions'
    dust particles add room per grain."""
    inflow = """\
        [[emitters]]
        material = "m"
        shape = "box"
        min = [0.4, 0.4, 0.8]
        max = [0.6, 0.6, 0.9]
        velocity = [0.0, 0.0, -1.0]
        start_frame = 1
        end_frame = 24
        """
    still = estimate(load_scene(write_scene(tmp_path, "still")))
    poured = estimate(load_scene(write_scene(tmp_path, "poured", extra=inflow)))
    # 0.04 m^2 at 1 m/s plus the drain of a 0.1 m column, for one second, at 8 per (1/32 m)^3
    flux = 0.04 * (1.0 + math.sqrt(2 * 9.81 * 0.1))
    assert poured.particles - still.particles == pytest.approx((0.004 + flux) * 8 * 32**3, rel=0.01)
    longer = inflow.replace("end_frame = 24", "end_frame = 2400")
    assert estimate(load_scene(write_scene(tmp_path, "longer", extra=longer))) == poured.__class__(
        **{**poured.__dict__, "name": str(tmp_path / "longer.toml")})  # the inflow ends with the scene's frames
    flood = estimate(load_scene(write_scene(tmp_path, "flood", extra=longer, frames=2400)))
    assert flood.particles == 8 * 32**3  # at most the domain full
    dusty = estimate(load_scene(write_scene(tmp_path, "dusty", extra="[dust]\n[transitions]\nu_max = 2.0\n"
                                                                     "rho_th = 0.05\n")))
    assert dusty.particles == pytest.approx(still.particles * (1 + 3 + memory.CONDENSED_PER_GRAIN), rel=1e-6)
    assert dusty.device_bytes > still.device_bytes


MEASURE = """
import gc, json, sys
from simcore.solver.device import init_taichi
init_taichi("cpu")
from simcore.commands.bench.paper import device_array_bytes as fields, resident_bytes as rss
from simcore.scene import load_scene
from simcore.solver.simulation import Simulation

out = []
for arg in sys.argv[1:]:
    path, grow, scale = arg.split("=")
    f0, r0 = fields(), rss()
    sim = Simulation(load_scene(path, scale=float(scale)))
    row = {"path": path, "fields": fields() - f0, "rss": rss() - r0, "live": sim.state.particles.n}
    while sim.state.particles.capacity < int(grow):  # grow the arrays the way emission does
        sim.ensure_capacity(sim.state.particles.capacity + 1)
    row["grown"] = fields() - f0
    out.append(row)
    del sim  # its arrays are freed with it (ndarrays): the next scene starts from nothing
    gc.collect()
print(json.dumps(out))
"""
# (scene, grow the arrays to the estimated particle count?, --scale: the mudslide ships at the
# paper's 128 cells; 0.5 is the 64 x 32 x 23 grid it was measured on)
MEASURED = (("throw_c", True, 1.0), ("sand_horse", False, 1.0), ("mudslide", True, 0.5), ("explosion", False, 1.0))


@pytest.fixture(scope="module")
def measured():
    """What real simulations of MEASURED allocate (Taichi's CPU backend, one subprocess)."""
    scenes = {name: load_scene(REPO / "scenes" / f"{name}.toml", scale=scale) for name, _, scale in MEASURED}
    args = [f"{scenes[name].path}={estimate(scenes[name]).particles if grow else 0}={scale}"
            for name, grow, scale in MEASURED]
    proc = subprocess.run([sys.executable, "-c", MEASURE, *args], capture_output=True, text=True, timeout=300,
                          cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads(proc.stdout.strip().splitlines()[-1])
    return {name: (scenes[name], row) for (name, _, _), row in zip(MEASURED, rows)}


@pytest.mark.parametrize("name, grow, scale", MEASURED)
def test_estimate_matches_the_fields_taichi_allocates(measured, name, grow, scale):
    """The declarations give the arrays of a freshly built Simulation to the byte Taichi
    holds, and after the arrays double up to the estimated particle count, everything it then
    holds (the old particle arrays are freed once copied: the estimate's "growth" part is
    their peak while they are)."""
    scene, row = measured[name]
    e = estimate(scene)
    assert e.device_at_start == row["fields"]
    if grow:
        transient = e.device.get("surface", e.device.get("emission"))
        assert e.device["growth"].total > 0
        assert e.device_bytes - transient.total - e.device["growth"].total == row["grown"]
    assert row["live"] <= e.particles
    if name == "sand_horse":  # a one-shot fill of a mesh, no transitions: the count itself
        assert e.particles == pytest.approx(row["live"], rel=0.02)


@pytest.mark.parametrize("name", ["throw_c", "explosion"])
def test_estimate_matches_the_resident_memory(measured, name):
    """Where the fields dominate (over 100 MB), building the Simulation grows the process's
    resident memory by the estimated fields within a factor of 1.5 (measured: 0.77-0.97 of it;
    the rest is compiled kernels and numpy)."""
    scene, row = measured[name]
    e = estimate(scene)
    assert e.device_at_start > 100e6
    assert 1 / 1.5 < e.device_at_start / row["rss"] < 1.5
