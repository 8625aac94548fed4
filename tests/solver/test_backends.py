"""The same tiny scenes on Taichi's CPU backend and on Vulkan, in f64 and on the f32-only
path, compared as a user would (issue 22, docs/backends.md).

Each scene is baked once a configuration by ``simcore bake`` subprocesses (one Taichi
runtime a bake; Taichi's offline cache shares the kernels between them); the reference is
the CPU bake with 64-bit floats. Compared at the last frame: every particle phase's mass
(exact), its centroid (0.1 dx), the fastest particle (2 %), the heap's repose angle (1 degree), the
cloud's mass and the liquid mesh's volume (1 %); for the water, every particle's position at
every frame (1e-5 m). The Vulkan configurations need a Vulkan device (the ``vulkan`` marker);
the CPU's f32-only path runs everywhere.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from support import THROWN_POWDER, write_scene

from simcore.commands.validation.experiments import heap_slope
from simcore.io.liquid_mesh import read_liquid_mesh
from simcore.io.manifest import layer_path, read_manifest, read_stats
from simcore.io.ply import read_particles

# The dam break, 12 cells long.
WATER = """
[scene]
frames = 3
[domain]
min = [0.0, 0.0, 0.0]
max = [2.0, 1.0, 1.0]
resolution = 12
[materials.water]
kind = "liquid"
[[emitters]]
material = "water"
shape = "box"
min = [0.02, 0.02, 0.02]
max = [0.6, 0.98, 0.6]
[[colliders]]
shape = "box"
min = [1.2, 0.4, 0.0]
max = [1.4, 0.6, 0.35]
"""

# A column of dry sand slumping into a heap.
SAND = """
[scene]
frames = 8
[domain]
min = [0.0, 0.0, 0.0]
max = [0.8, 0.1, 0.4]
resolution = 32
[materials.sand]
kind = "granular"
friction_angle = 35.0
[[emitters]]
material = "sand"
shape = "box"
min = [0.3, 0.0, 0.0]
max = [0.5, 0.1, 0.3]
"""

# Powder thrown into a corner with Table 2 (d)'s thresholds: to the cloud, fragmentation and
# condensation, all three in the first frame (tests/solver/phases/test_dust.py's throw, at
# half its resolution). Its masses can be compared exactly because (docs/backends.md,
# "Measured") a bake repeats itself: the pieces of a fragment and of a condensing cell are
# scattered by a hash of the grain's id or the cell (transitions.scattered_in_ball), not by
# ti.random()'s per-thread streams, with which two bakes drifted apart wherever those loops
# ran on several threads (test_a_bake_repeats_itself); and because condensation takes whole
# quanta of mass, exact in f32, so the dust particles do not carry the cloud's last bits,
# which differ from backend to backend. At frame 2 every configuration has the same masses
# bit for bit; later frames differ by a few quanta (a cell at a quantum's edge), so the scene
# stops there.
DUST = THROWN_POWDER

# Wet mud beside drier sand: the mud turns liquid at once (Eq. 21), the water spreads into the
# sand (Eq. 19-20), and the liquid's surface is meshed.
MUD = """
[scene]
frames = 4
[domain]
min = [0.0, 0.0, 0.0]
max = [0.8, 0.4, 0.4]
resolution = 16
[materials.mud]
preset = "mud"
[[emitters]]
material = "mud"
shape = "box"
min = [0.1, 0.05, 0.0]
max = [0.35, 0.35, 0.25]
[[emitters]]
material = "mud"
shape = "box"
min = [0.35, 0.05, 0.0]
max = [0.55, 0.35, 0.15]
moisture = 0.3
[moisture]
threshold = 0.4
[surface]
enabled = true
"""

# A ball swept through a pool.
COLLIDER = """
[scene]
frames = 4
[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 0.5, 0.5]
resolution = 12
[materials.water]
kind = "liquid"
[[emitters]]
material = "water"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [1.0, 0.5, 0.25]
[[colliders]]
shape = "sphere"
center = [0.0, 0.0, 0.0]
radius = 0.12
[[colliders.keyframes]]
frame = 1
location = [0.2, 0.25, 0.2]
[[colliders.keyframes]]
frame = 5
location = [0.8, 0.25, 0.2]
"""

SCENES = {"water": WATER, "sand": SAND, "dust": DUST, "mud": MUD, "collider": COLLIDER}
# (backend, SIMCORE_DEVICE_F64, more bake arguments) of each configuration; "cpu" is the reference.
CONFIGS = {"cpu": ("cpu", "1", ()), "vulkan": ("vulkan", "1", ()), "vulkan-f32": ("vulkan", "0", ()),
           "cpu-f32": ("cpu", "0", ()), "cpu-again": ("cpu", "1", ()),
           "vulkan-deterministic": ("vulkan", "1", ("--deterministic",)),
           "vulkan-deterministic-again": ("vulkan", "1", ("--deterministic",))}
COMPARED = [pytest.param("vulkan", marks=pytest.mark.vulkan), pytest.param("vulkan-f32", marks=pytest.mark.vulkan),
            "cpu-f32"]
class Bakes:
    """The scenes' caches, each baked on first use."""

    def __init__(self, folder):
        self.folder, self.done = folder, {}

    def __call__(self, scene: str, config: str):
        key = (scene, config)
        if key not in self.done:
            arch, f64, more = CONFIGS[config]
            path = write_scene(self.folder, SCENES[scene], f"{scene}.toml")
            out = self.folder / f"{scene}-{config}"
            proc = subprocess.run([sys.executable, "-m", "simcore", "bake", str(path), "--arch", arch, "--out",
                                   str(out), "--progress", "none", *more],
                                  env={**os.environ, "SIMCORE_DEVICE_F64": f64}, capture_output=True, text=True)
            assert proc.returncode == 0, proc.stderr
            self.done[key] = Cache(out)
        return self.done[key]


class Cache:
    def __init__(self, out):
        self.out, self.manifest, self.stats = out, read_manifest(out), read_stats(out)
        self.last = self.manifest["last_frame"]
        self.dx = self.manifest["domain"]["dx"]

    def particles(self, frame=None) -> np.ndarray:
        records = read_particles(layer_path(self.out, "particles", frame or self.last))
        return records[np.argsort(records["id"])]

    def positions(self, frame=None) -> np.ndarray:
        p = self.particles(frame)
        return np.stack([p["x"], p["y"], p["z"]], axis=1).astype(np.float64)


@pytest.fixture(scope="session")
def bakes(tmp_path_factory):
    return Bakes(tmp_path_factory.mktemp("backends"))


def figures(cache: Cache, scene: str) -> dict:
    """What is compared, at the last frame."""
    last = cache.stats[-1]
    p = cache.particles()
    x = cache.positions()
    mass = {phase: last["mass_kg"][phase] for phase in ("granular", "liquid", "dust_particles")}
    out = {"mass": mass, "max_speed": last["max_speed"], "cloud": last["mass_kg"]["cloud"],
           "centroid": {int(ph): x[p["phase"] == ph].mean(axis=0) for ph in np.unique(p["phase"])}}
    if scene == "sand":
        out["repose"] = float(np.mean(heap_slope(x, cache.dx)))
    if "liquid" in cache.manifest["layers"]:
        out["volume"] = read_liquid_mesh(layer_path(cache.out, "liquid", cache.last)).volume()
    return out


@pytest.mark.parametrize("config", COMPARED)
@pytest.mark.parametrize("scene", SCENES)
def test_backend_matches_the_cpu(bakes, scene, config):
    """Every particle phase's mass, centroid, the fastest speed, the repose angle, the cloud's
    mass and the mesh's volume agree with the CPU's f64 bake within the issue's tolerances."""
    ref, other = bakes(scene, "cpu"), bakes(scene, config)
    a, b = figures(ref, scene), figures(other, scene)
    print(json.dumps({"scene": scene, "config": config, "ref": _plain(a), "other": _plain(b)}))
    assert other.manifest["device"]["floats"] == ("f32" if config.endswith("f32") else "f64")
    assert b["mass"] == a["mass"]
    assert a["centroid"].keys() == b["centroid"].keys()
    for phase, c in a["centroid"].items():
        assert np.abs(b["centroid"][phase] - c).max() <= 0.1 * ref.dx, phase
    assert b["max_speed"] == pytest.approx(a["max_speed"], rel=0.02)
    if "repose" in a:
        assert abs(b["repose"] - a["repose"]) <= 1.0
    assert b["cloud"] == pytest.approx(a["cloud"], rel=0.01)
    if "volume" in a:
        assert b["volume"] == pytest.approx(a["volume"], rel=0.01)


def test_a_bake_repeats_itself(bakes):
    """Two CPU bakes of the powder, which fragments, turns to cloud and condenses, have the
    same statistics and the same particles, bit for bit (in an order that follows thread
    timing: compared sorted)."""
    a, b = bakes("dust", "cpu"), bakes("dust", "cpu-again")
    drop = ("wall_seconds",)
    assert [{k: v for k, v in row.items() if k not in drop} for row in a.stats] == \
        [{k: v for k, v in row.items() if k not in drop} for row in b.stats]
    for frame in range(1, a.last + 1):
        x, y = a.positions(frame), b.positions(frame)
        assert np.array_equal(x[np.lexsort(x.T)], y[np.lexsort(y.T)]), frame


@pytest.mark.vulkan
def test_a_deterministic_bake_repeats_itself_on_vulkan(bakes):
    """Two deterministic bakes of the powder on Vulkan write the same particle and dust files
    byte for byte and the same statistics (the mode's one-thread kernels take their slots
    with plain stores, no integer atomic: SERIAL_LOOPS), with the CPU's particle counts."""
    a, b = bakes("dust", "vulkan-deterministic"), bakes("dust", "vulkan-deterministic-again")
    drop = ("wall_seconds",)
    assert [{k: v for k, v in row.items() if k not in drop} for row in a.stats] == \
        [{k: v for k, v in row.items() if k not in drop} for row in b.stats]
    for layer in ("particles", "dust"):
        for frame in range(1, a.last + 1):
            assert layer_path(a.out, layer, frame).read_bytes() == layer_path(b.out, layer, frame).read_bytes()
    assert [row["counts"] for row in a.stats] == [row["counts"] for row in bakes("dust", "cpu").stats]


@pytest.mark.parametrize("config", COMPARED)
def test_water_particles_match_the_cpu(bakes, config):
    """Every water particle of the dam break is where the CPU bake has it, to 1e-5 m, at
    every frame."""
    ref, other = bakes("water", "cpu"), bakes("water", config)
    for frame in range(1, ref.last + 1):
        gap = np.abs(other.positions(frame) - ref.positions(frame)).max()
        print(f"water {config} frame {frame}: {gap:.2e} m")
        assert gap <= 1e-5, frame


# The rigid groups' union-find (granular._components) on one backend, in its own Taichi
# runtime: the sand scene's 32 x 4 x 16 grid all rigid, two blocks a cell apart, and a block
# inside the grid, labelled within its own box.
COMPONENTS = """
import sys
import numpy as np
from support import make_scene
from simcore.solver.device import init_taichi
init_taichi(sys.argv[1])
from simcore.solver.phases import granular
from simcore.solver.simulation import Simulation
sim = Simulation(make_scene(sys.argv[2], sys.argv[3], "sand.toml"))
grid, parent = sim.state.grid, sim.granular.parent
shape = grid.label.shape
cells = np.arange(np.prod(shape), dtype=np.int32).reshape(shape)
apart = cells.copy()
apart[shape[0] // 2] = -1
inside = np.full(shape, -1, dtype=np.int32)
inside[2:-2, 1:, 1:-1] = cells[2:-2, 1:, 1:-1]
whole, within = [0, 0, 0, *shape], [2, 1, 1, shape[0] - 2, shape[1], shape[2] - 1]
for start, box in ((cells, whole), (apart, whole), (inside, within)):
    parent.from_numpy(start.ravel())
    granular._components(grid, parent, granular.AHEAD_6, np.array(box, dtype=np.int32))
    print(len(np.unique(parent.to_numpy()[start.ravel() >= 0])))
"""


@pytest.mark.parametrize("arch", ["cpu", pytest.param("vulkan", marks=pytest.mark.vulkan)])
def test_rigid_groups_are_the_connected_blocks(tmp_path, arch):
    """Every cell of the grid rigid is one group; cut by a plane of cells that are not, two; a
    block within a box short of the grid's walls, one."""
    tests = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-c", COMPONENTS, arch, str(tmp_path), SAND],
                          env={**os.environ, "PYTHONPATH": path}, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["1", "2", "1"]


def _plain(figures: dict) -> dict:
    return {k: ({str(p): list(map(float, c)) for p, c in v.items()} if k == "centroid" else v)
            for k, v in figures.items()}
