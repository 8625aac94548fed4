"""The granular phase (paper §4.1, §6.2): Drucker-Prager rigid-plastic sand on the APIC solver.

Physical checks with stated tolerances, on Taichi's CPU backend: the angle of repose, no
creep at rest, cohesion, rigid groups in free fall, and sand with water in one scene.
"""

import numpy as np
import pytest
from support import make_scene

from simcore.commands.validation.experiments import heap_slope
from simcore.solver.simulation import Simulation

pytestmark = pytest.mark.usefixtures("taichi_cpu")


def run(sim, frames: int) -> dict:
    for _ in range(frames):
        sim.advance_frame()
    return sim.particle_arrays()


# -- angle of repose ---------------------------------------------------------------------------
# A quasi-2-D pour: a slab an eighth of a meter (8 cells) thick between frictionless side walls, a
# rough floor, and sand fed at the top of the growing heap (a gentle pour: the heap's slope
# is set by avalanches on its flanks, not by the impact of a fast stream).
POUR = """
[scene]
name = "pour"
fps = 24
frames = 72

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 0.125, 0.5]
resolution = 64
wall_friction = 0.0

[materials.sand]
kind = "granular"
density = 1600.0
friction_angle = {phi}

[[emitters]]
material = "sand"
shape = "box"
min = [0.45, 0.0, 0.36]
max = [0.55, 0.125, 0.41]
velocity = [0.0, 0.0, -0.5]
end_frame = 48

[[colliders]]
shape = "box"
min = [-1.0, -1.0, -1.0]
max = [2.0, 2.0, 0.03]
friction = 0.6
"""


@pytest.fixture(scope="module", params=[30.0, 40.0], ids=["phi30", "phi40"])
def poured_heap(request, tmp_path_factory, taichi_cpu):
    """A heap poured for 2 s (48 frames) and left to settle for 1 s."""
    phi = request.param
    sim = Simulation(make_scene(tmp_path_factory.mktemp("pour"), POUR.format(phi=phi), "pour.toml"))
    run(sim, 71)
    return phi, sim


def test_poured_heap_settles_at_the_friction_angle(poured_heap):
    """The heap's flanks settle within 3 degrees of the friction angle (their mean) and
    within 6 degrees of each other, and the heap is at rest."""
    phi, sim = poured_heap
    a = sim.particle_arrays()
    left, right = heap_slope(a["position"], sim.dx, min_columns=5)
    assert abs((left + right) / 2 - phi) <= 3.0, (left, right)
    assert abs(left - right) <= 6.0, (left, right)
    assert np.median(np.linalg.norm(a["velocity"], axis=1)) < 0.01  # m/s


def test_settled_heap_does_not_creep(poured_heap):
    """Over 2 more seconds the heap does not creep: its grains move by less than a
    twentieth of a cell on average, and 97 % of them not at all (less than 1/1000 of a cell;
    the rest are stragglers rolling down at its foot)."""
    _, sim = poured_heap
    before = sim.particle_arrays()
    after = run(sim, 48)
    moved = np.linalg.norm(after["position"] - before["position"], axis=1) / sim.dx
    assert moved.mean() < 0.05, np.percentile(moved, [50, 97, 99, 100])
    assert np.percentile(moved, 97) < 1e-3, np.percentile(moved, [50, 97, 99, 100])


# -- blocks -------------------------------------------------------------------------------------
SAND = """
[scene]
name = "{name}"
fps = 24
frames = 48
gravity = {gravity}

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, {depth}, 1.0]
resolution = 32
wall_friction = {wall_friction}

[materials.sand]
kind = "granular"
density = 1600.0
friction_angle = 30.0
cohesion = {cohesion}

[[emitters]]
material = "sand"
shape = "box"
min = {lo}
max = {hi}
velocity = {velocity}
"""


def sand(tmp_path, name: str, lo, hi, cohesion: float = 0.0, depth: float = 1.0,
         gravity: str = "[0.0, 0.0, -9.81]", wall_friction: float = 0.5, velocity=(0.0, 0.0, 0.0)):
    return make_scene(tmp_path, SAND.format(name=name, lo=list(lo), hi=list(hi), cohesion=cohesion, depth=depth,
                                            gravity=gravity, wall_friction=wall_friction,
                                            velocity=list(velocity)), f"{name}.toml")


def test_resting_block_does_not_creep(tmp_path):
    """A block of sand filling the floor wall to wall stays put for 2 s: every grain moves
    less than 5 % of a cell (the rigid test holds it, Eq. 10, and the floor holds the group)."""
    sim = Simulation(sand(tmp_path, "rest", (0.0, 0.0, 0.0), (1.0, 1.0, 0.3)))
    before = sim.particle_arrays()
    after = run(sim, 48)
    moved = np.linalg.norm(after["position"] - before["position"], axis=1) / sim.dx
    assert moved.max() < 0.05
    assert sim.granular.count_rigid(sim.state.grid, (0, 0, 0) + sim.state.grid.shape)[1] == 1


@pytest.mark.parametrize("cohesion, stands", [(2000.0, True), (0.0, False)])
def test_cohesion_holds_up_a_vertical_wall(tmp_path, cohesion, stands):
    """A 0.4 m vertical wall of sand against the domain's side: with c = 2 kPa (Eq. 10) it
    stands (its face moves less than a tenth of a cell in 1 s; Rankine's critical height
    4 c / (rho g) tan(45 + Phi/2) is 0.88 m); without cohesion it slumps: its toe runs out
    by more than 10 cells, and its free face, once vertical, leans back below 50 degrees."""
    sim = Simulation(sand(tmp_path, f"wall_{cohesion:g}", (0.0, 0.0, 0.0), (0.25, 0.125, 0.4),
                          cohesion=cohesion, depth=0.125))
    before = sim.particle_arrays()["position"]
    after = run(sim, 24)["position"]
    moved = np.linalg.norm(after - before, axis=1) / sim.dx
    if stands:
        assert moved.max() < 0.1
    else:
        toe = after[:, 0].max()
        assert toe > before[:, 0].max() + 10 * sim.dx
        face = np.degrees(np.arctan(after[:, 2].max() / toe))  # from the top at the wall to the toe
        assert face < 50.0


def test_block_in_free_fall_is_one_rigid_body(tmp_path):
    """A spinning clump of slightly cohesive sand (c = 100 Pa: dry grains would fly apart,
    as real ones do) falling freely moves as one rigid body (Eq. 11): the distances between
    its grains change by less than 1 % of a cell over 0.25 s (95 % of the pairs; a grain
    alone in a corner cell, touching the block by an edge only, is a group of its own and may
    drift by up to a fifth of a cell), its angular momentum about its centre of mass is conserved
    within 1 %, and its momentum grows as m g t (within 0.5 %)."""
    sim = Simulation(sand(tmp_path, "spin", (0.4, 0.4, 0.6), (0.6, 0.6, 0.8), cohesion=100.0))
    raw = sim.state.particles.to_numpy()
    omega = np.array([1.0, 0.0, 3.0])  # rad/s
    centre = raw["x"].mean(axis=0)
    skew = np.array([[0.0, -omega[2], omega[1]], [omega[2], 0.0, -omega[0]], [-omega[1], omega[0], 0.0]])
    raw["v"] = ((raw["x"] - centre) @ skew.T).astype(np.float32)  # v = w x r
    raw["c"] = np.broadcast_to(skew, raw["c"].shape).astype(np.float32)  # APIC: c_a = grad u_a
    sim.state.particles.from_numpy(raw)

    def angular_momentum(a):
        m = a["mass"][:, None].astype(np.float64)
        x = a["position"].astype(np.float64)
        com = (m * x).sum(axis=0) / m.sum()
        v = a["velocity"].astype(np.float64)
        vcom = (m * v).sum(axis=0) / m.sum()
        return (m * np.cross(x - com, v - vcom)).sum(axis=0), com

    l0, c0 = angular_momentum(sim.particle_arrays())
    pairs = np.random.default_rng(0).integers(0, len(raw["x"]), size=(2000, 2))
    d0 = np.linalg.norm(raw["x"][pairs[:, 0]] - raw["x"][pairs[:, 1]], axis=1)
    a = run(sim, 6)
    d1 = np.linalg.norm(a["position"][pairs[:, 0]] - a["position"][pairs[:, 1]], axis=1)
    l1, c1 = angular_momentum(a)
    change = np.abs(d1 - d0) / sim.dx
    assert np.percentile(change, 95) < 0.01 and change.max() < 0.2, np.percentile(change, [50, 95, 99, 100])
    assert np.linalg.norm(l1 - l0) < 0.01 * np.linalg.norm(l0)
    t = 6 / 24
    velocity = (a["mass"][:, None] * a["velocity"]).sum(axis=0) / a["mass"].sum()
    assert velocity[2] == pytest.approx(-9.81 * t, rel=0.005)  # the projection keeps momentum
    assert abs(velocity[0]) < 0.01 and abs(velocity[1]) < 0.01
    assert c1[2] < c0[2] - 0.8 * 0.5 * 9.81 * t * t  # falling (first order in time: a little late)


def test_sand_and_water_share_a_scene(tmp_path):
    """A block of sand and a block of water, 0.3 m tall, collapse at the two ends of a tank
    for half a second: no NaN, the total mass is exactly what was emitted and every grain
    keeps its phase; the water falls to under 60 % of its height, the sand, which only
    slumps at its face, stays above 80 %."""
    scene = make_scene(tmp_path, """
        [scene]
        name = "mixed"
        frames = 12

        [domain]
        min = [0.0, 0.0, 0.0]
        max = [1.5, 0.25, 0.5]
        resolution = 48
        wall_friction = 0.5

        [materials.sand]
        preset = "dry_sand"

        [materials.water]
        kind = "liquid"

        [[emitters]]
        material = "sand"
        shape = "box"
        min = [0.0, 0.0, 0.0]
        max = [0.25, 0.25, 0.3]

        [[emitters]]
        material = "water"
        shape = "box"
        min = [1.25, 0.0, 0.0]
        max = [1.5, 0.25, 0.3]
        """, "mixed.toml")
    sim = Simulation(scene)
    a0 = sim.particle_arrays()
    mass0 = a0["mass"].astype(np.float64).sum()
    a = run(sim, 12)
    assert np.isfinite(a["position"]).all() and np.isfinite(a["velocity"]).all()
    assert a["mass"].astype(np.float64).sum() == mass0
    assert np.array_equal(a["phase"], a0["phase"])
    sand, water = a0["phase"] == 0, a0["phase"] == 2
    assert sand.any() and water.any()
    assert a["position"][water, 2].max() < 0.6 * 0.3
    assert a["position"][sand, 2].max() > 0.8 * 0.3


@pytest.mark.parametrize("mu, slides", [(0.0, True), (1.0, False)])
def test_walls_hold_sand_by_their_friction(tmp_path, mu, slides):
    """Eq. 22 with the walls' own friction: a slab of sand pushed along a frictionless floor
    keeps sliding as one body; on a floor with mu = 1 it is held."""
    sim = Simulation(sand(tmp_path, f"slide_{mu:g}", (0.0, 0.0, 0.0), (0.4, 1.0, 0.125), wall_friction=mu,
                          velocity=(1.0, 0.0, 0.0)))
    a = run(sim, 6)  # 0.25 s
    speed = float(a["velocity"][:, 0].mean())
    if slides:
        assert speed > 0.9
    else:
        assert speed < 0.05
