"""Moisture (paper §5.4, Eq. 19-21), on Taichi's CPU backend.

Eq. 20 on the grid against the analytic heat kernel of a single wet cell; the particle
transfer keeps the water exactly; the threshold of Eq. 21 moves exactly the particles past it,
both ways, with and without hysteresis; dust particles and liquid materials stay as they are.
"""

import math
import textwrap

import numpy as np
import pytest
from support import make_scene

from simcore.scene import Material, MoistureSettings
from simcore.solver import boundary
from simcore.solver.simulation import Simulation
from simcore.solver.state import DUST, GRANULAR, LIQUID

pytestmark = pytest.mark.usefixtures("taichi_cpu")


def bare_moisture(n: int, dx: float, settings: MoistureSettings, materials=(Material("sand", "granular"),)):
    from simcore.solver.phases.moisture import Moisture
    from simcore.solver.pressure import PressureSolver
    from simcore.solver.state import MacGrid

    grid = MacGrid((n, n, n), (0.0, 0.0, 0.0), dx)
    return grid, Moisture(settings, list(materials), grid), PressureSolver(grid.shape, 1e-8)


def cell_average_heat_kernel(n: int, dx: float, wet: int, gamma: float, t: float) -> np.ndarray:
    """The exact solution of dM/dt = gamma laplacian M from M = 1 in cell ``wet`` (every axis)
    and 0 elsewhere, averaged over each cell (a product of 1-D factors; erf integrated in
    closed form: the integral of erf(x / s) is x erf(x / s) + s exp(-x^2 / s^2) / sqrt(pi))."""
    s = math.sqrt(4.0 * gamma * t)

    def erf_integral(x):
        return x * math.erf(x / s) + s * math.exp(-(x / s) ** 2) / math.sqrt(math.pi)

    def one_d(i):
        # u(x) = (erf((x + dx/2) / s) - erf((x - dx/2) / s)) / 2, x from the wet cell's centre
        a, b = (i - wet - 0.5) * dx, (i - wet + 0.5) * dx
        h = dx / 2
        return (erf_integral(b + h) - erf_integral(a + h) - erf_integral(b - h) + erf_integral(a - h)) / (2 * dx)

    f = np.array([one_d(i) for i in range(n)])
    return f[:, None, None] * f[None, :, None] * f[None, None, :]


@pytest.mark.parametrize("gamma", [2e-3, 1e-2, 5e-2])
def test_a_single_wet_cell_spreads_like_the_heat_kernel(gamma):
    # Spread to sqrt(2 gamma t) = 5 cells, far from the walls: the 7-point stencil's own error
    # is then 1.5% (it is 2.9% at 3.5 cells and falls as 1 / sigma^2), backward Euler adds 0.2%.
    n, dx, wet = 41, 0.02, 20
    sigma_end = 5.0 * dx
    t_end = sigma_end**2 / (2 * gamma)
    steps = 500
    dt = t_end / steps
    grid, moisture, pressure = bare_moisture(n, dx, MoistureSettings(enabled=True, gamma=gamma))
    water = np.zeros((n, n, n), np.float32)
    water[wet, wet, wet] = 1.0
    moisture.water.from_numpy(water)
    moisture.filled.from_numpy(np.ones((n, n, n), np.float32))  # every cell full of grains
    box = (0, 0, 0, n, n, n)
    moisture.concentrate(box)
    for _ in range(steps):
        moisture.diffuse(pressure, dt, box)
    result = moisture.water.to_numpy().astype(np.float64)
    exact = cell_average_heat_kernel(n, dx, wet, gamma, t_end)
    l2 = np.linalg.norm(result - exact) / np.linalg.norm(exact)
    assert l2 < 0.02, f"relative L2 error {l2:.4f} against the heat kernel (gamma {gamma})"
    assert result.sum() == pytest.approx(1.0, abs=1e-5)  # zero-flux walls keep it


BLOCK = """
    [scene]
    frames = 2
    gravity = [0, 0, 0]
    [domain]
    min = [0, 0, 0]
    max = [1, 1, 1]
    resolution = 16
    [materials.sand]
    kind = "granular"
    [materials.water]
    kind = "liquid"
    [[emitters]]
    material = "sand"
    shape = "box"
    min = [0.25, 0.25, 0.25]
    max = [0.75, 0.75, 0.75]
    [moisture]
    gamma = {gamma}
    threshold = 0.4
    hysteresis = {hysteresis}
"""


def still_block(tmp_path, gamma=0.05, hysteresis=0.0):
    """A still, weightless block of sand (8 particles per cell); binned and labelled as in a
    substep, so that the moisture step can run on it directly."""
    sim = Simulation(make_scene(tmp_path, BLOCK.format(gamma=gamma, hysteresis=hysteresis)))
    sim.transfer.p2g(sim.state.particles, sim.state.grid)
    box = boundary.classify_cells(sim.state.grid)
    return sim, box


def water_volume(sim) -> float:
    a = sim.state.particles.to_numpy()
    keep = a["phase"] != DUST
    return float((a["mass"][keep].astype(np.float64) / 1000.0 * a["moisture"][keep]).sum())


def set_moisture(sim, values: np.ndarray, phase: np.ndarray | None = None) -> None:
    p = sim.state.particles
    a = p.to_numpy()
    a["moisture"][:] = values
    if phase is not None:
        a["phase"][:] = phase
    p.from_numpy(a)


def test_diffusion_between_particles_keeps_the_water_and_evens_it_out(tmp_path):
    sim, box = still_block(tmp_path, gamma=0.05)
    x = sim.state.particles.to_numpy()["x"]
    set_moisture(sim, np.where(x[:, 0] < 0.5, 0.35, 0.0).astype(np.float32))  # the left half damp
    before = water_volume(sim)
    for _ in range(40):
        sim.moisture.step(sim.state.particles, sim.state.grid, sim.pressure, 1.0 / 48, box)
    m = sim.state.particles.to_numpy()["moisture"]
    assert water_volume(sim) == pytest.approx(before, rel=1e-4)
    # The front has moved: the dry side gained, the damp side lost, and the profile is monotone.
    left, right = m[x[:, 0] < 0.5], m[x[:, 0] >= 0.5]
    assert right.mean() > 0.05 and left.mean() < 0.30
    centres = [m[(x[:, 0] >= a) & (x[:, 0] < a + 1 / 16)].mean() for a in np.arange(0.25, 0.75, 1 / 16)]
    assert all(b <= a + 1e-6 for a, b in zip(centres, centres[1:])), centres
    assert m.min() >= 0.0 and m.max() <= 0.35 + 1e-6  # no new extrema


@pytest.mark.parametrize("hysteresis", [0.0, 0.1])
def test_the_threshold_moves_exactly_the_particles_past_it_both_ways(tmp_path, hysteresis):
    sim, box = still_block(tmp_path, gamma=0.0, hysteresis=hysteresis)  # no diffusion: values stay put
    n = sim.state.particles.n
    rng = np.random.default_rng(3)
    wet = rng.uniform(0.0, 1.0, n).astype(np.float32)
    phase = np.full(n, GRANULAR, np.uint8)
    phase[:10] = DUST  # dust particles never turn liquid
    set_moisture(sim, wet, phase)
    sim.moisture.step(sim.state.particles, sim.state.grid, sim.pressure, 1.0 / 48, box)
    a = sim.state.particles.to_numpy()
    np.testing.assert_array_equal(a["moisture"], wet)
    expected = np.where(wet >= 0.4, LIQUID, GRANULAR)
    expected[:10] = DUST
    np.testing.assert_array_equal(a["phase"], expected)
    # Drying: every value shifted down by 0.05; liquid turns back below threshold - hysteresis.
    drier = np.clip(wet - 0.05, 0.0, 1.0).astype(np.float32)
    set_moisture(sim, drier)
    sim.moisture.step(sim.state.particles, sim.state.grid, sim.pressure, 1.0 / 48, box)
    a = sim.state.particles.to_numpy()
    was_liquid = expected == LIQUID
    back = np.where(was_liquid, np.where(drier < 0.4 - hysteresis, GRANULAR, LIQUID),
                    np.where(drier >= 0.4, LIQUID, GRANULAR))
    back[:10] = DUST
    np.testing.assert_array_equal(a["phase"], back)
    if hysteresis:
        assert np.any(was_liquid & (drier < 0.4) & (a["phase"] == LIQUID))  # held by the hysteresis


def test_a_liquid_material_wets_sand_and_stays_liquid(tmp_path):
    text = BLOCK.format(gamma=0.05, hysteresis=0.0) + textwrap.dedent("""
        [[emitters]]
        material = "water"
        moisture = 1.0
        shape = "box"
        min = [0.25, 0.25, 0.75]
        max = [0.75, 0.75, 0.875]
    """)
    sim = Simulation(make_scene(tmp_path, text))
    sim.transfer.p2g(sim.state.particles, sim.state.grid)
    box = boundary.classify_cells(sim.state.grid)
    before = water_volume(sim)
    for _ in range(3):
        sim.moisture.step(sim.state.particles, sim.state.grid, sim.pressure, 1.0 / 48, box)
    a = sim.state.particles.to_numpy()
    water, m, z = a["material"] == 1, a["moisture"], a["x"][:, 2]
    sand = ~water
    assert np.all(a["phase"][water] == LIQUID)  # a liquid material stays liquid, however dry
    np.testing.assert_array_equal(a["phase"][sand], np.where(m[sand] >= 0.4, LIQUID, GRANULAR))
    assert np.count_nonzero(a["phase"][sand] == LIQUID) > 50, "the sand under the water turned to mud"
    assert m[sand & (z > 0.69)].mean() > 0.2 and m[sand & (z < 0.5)].max() < 0.02  # wet from the top
    assert water_volume(sim) == pytest.approx(before, rel=1e-4)


def test_evaporation_dries_only_the_surface(tmp_path):
    text = BLOCK.format(gamma=0.0, hysteresis=0.0) + "evaporation = 2.0\n"
    sim = Simulation(make_scene(tmp_path, text))
    sim.transfer.p2g(sim.state.particles, sim.state.grid)
    box = boundary.classify_cells(sim.state.grid)
    boundary.mark_exposed(sim.state.grid, box)
    set_moisture(sim, np.full(sim.state.particles.n, 0.3, np.float32))
    dt = 1.0 / 48
    sim.moisture.step(sim.state.particles, sim.state.grid, sim.pressure, dt, box)
    a = sim.state.particles.to_numpy()
    x = a["x"]
    inner = np.all((x > 0.25 + 2 / 16) & (x < 0.75 - 2 / 16), axis=1)
    np.testing.assert_allclose(a["moisture"][inner], 0.3, rtol=1e-6)
    outer = np.any((x < 0.25 + 1 / 16) | (x > 0.75 - 1 / 16), axis=1)
    np.testing.assert_allclose(a["moisture"][outer], 0.3 * math.exp(-2.0 * dt), rtol=1e-5)


COLUMN = """
    [scene]
    frames = 12
    [domain]
    min = [0, 0, 0]
    max = [1, 0.25, 0.5]
    resolution = 32
    [materials.wet]
    kind = "granular"
    moisture = 1.0
    {liquid_phase}
    [[emitters]]
    material = "wet"
    shape = "box"
    min = [0.0, 0.0, 0.0]
    max = [0.2, 0.25, 0.4]
    [moisture]
    gamma = 0.0
    [surface]
    enabled = false
"""


def spread_after(tmp_path, liquid_phase: str, frames: int = 12) -> tuple[float, np.ndarray]:
    """How far (m) a soaked column has run out along x after ``frames``, and its phases."""
    sim = Simulation(make_scene(tmp_path, COLUMN.format(liquid_phase=liquid_phase)))
    for _ in range(frames):
        sim.advance_frame()
    a = sim.state.particles.to_numpy()
    assert np.all(np.isfinite(a["x"])) and np.all(np.isfinite(a["v"]))
    return float(np.percentile(a["x"][:, 0], 99)), a["phase"]


def test_the_liquid_phase_yield_condition_makes_mud_viscous(tmp_path):
    """Soaked grains (moisture 1 > M_th) are liquid from the first substep. Without liquid_*
    keys they run out like water (Fig. 9(c)); with a yield stress and a viscosity (paper §4.3)
    the same column slumps and stops: the liquid phase's parameters control its viscosity."""
    water, phase_w = spread_after(tmp_path, "")
    mud, phase_m = spread_after(tmp_path, "liquid_friction_angle = 10.0\nliquid_cohesion = 300.0\n"
                                          "liquid_viscosity = 0.05")
    assert np.all(phase_w == LIQUID) and np.all(phase_m == LIQUID)
    assert water > 0.75, f"the plain liquid phase should run out across the tank, reached {water:.2f} m"
    assert mud < 0.6 * water, f"mud ran out {mud:.2f} m, water {water:.2f} m"
