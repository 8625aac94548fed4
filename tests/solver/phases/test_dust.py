"""The dust cloud and the transitions (paper §4.2, §5.1-5.3), on Taichi's CPU backend.

Each test states its tolerance: the cloud's implicit diffusion against the analytic heat
kernel, a conservative and bounded transport, the air's forces, mass bookkeeping across all
phases, Table 2's "no dust" row, and a still cloud that condenses and piles up.
"""

import numpy as np
import pytest
import taichi as ti
from support import make_scene

from simcore.scene import DustSettings, Explosion, Vortex, Wind
from simcore.solver.simulation import Simulation

pytestmark = pytest.mark.usefixtures("taichi_cpu")


def bare_cloud(n: int, dx: float, settings: DustSettings, forces=()):
    """A cloud on an empty n^3 grid of air (no particles, no colliders), its solver and forces."""
    from simcore.solver.phases.air import AirForces
    from simcore.solver.phases.dust import DustCloud
    from simcore.solver.pressure import PressureSolver
    from simcore.solver.state import AIR, MacGrid

    grid = MacGrid((n, n, n), (0.0, 0.0, 0.0), dx)
    grid.label.fill(AIR)
    cloud = DustCloud(grid, settings, gravity=(0.0, 0.0, -9.81))
    return grid, cloud, PressureSolver(grid.shape, 1e-8), AirForces(forces, {}, lambda m: 1.0)


def gaussian_puff(n: int, dx: float, centre, sigma: float, peak: float = 1.0) -> np.ndarray:
    x = (np.arange(n) + 0.5) * dx
    gx, gy, gz = np.meshgrid(x, x, x, indexing="ij")
    r2 = (gx - centre[0]) ** 2 + (gy - centre[1]) ** 2 + (gz - centre[2]) ** 2
    return (peak * np.exp(-r2 / (2 * sigma**2))).astype(np.float32)


def moments(rho: np.ndarray, dx: float):
    """Total, centroid and per-axis variance (m^2) of a cell field."""
    n = rho.shape[0]
    x = (np.arange(n) + 0.5) * dx
    total = rho.sum(dtype=np.float64)
    centre, variance = [], []
    for axis in range(3):
        profile = rho.sum(axis=tuple(a for a in range(3) if a != axis), dtype=np.float64)
        c = (profile * x).sum() / total
        centre.append(c)
        variance.append((profile * (x - c) ** 2).sum() / total)
    return total, np.array(centre), np.array(variance)


# -- Eq. 14: diffusion and transport -------------------------------------------------------------
@pytest.mark.parametrize("diffusion", [2e-3, 1e-2])
def test_puff_spreads_like_the_heat_kernel(diffusion):
    """A Gaussian puff under Eq. 14 with u = 0 stays Gaussian with sigma^2 = sigma0^2 + 2 lambda t.
    Backward Euler on the 7-point Laplacian grows the second moment by exactly 2 lambda dt a
    step, so the variance matches to 1%; the profile matches the analytic Gaussian to 3% (L2)."""
    n, dx, sigma0, dt, steps = 32, 1.0 / 32, 0.06, 0.01, 20
    grid, cloud, pressure, forces = bare_cloud(n, dx, DustSettings(enabled=True, diffusion=diffusion,
                                                                   settling_speed=0.0))
    centre = (0.5, 0.5, 0.5)
    cloud.rho.from_numpy(gaussian_puff(n, dx, centre, sigma0))
    m0, _, _ = moments(cloud.rho.to_numpy(), dx)
    for _ in range(steps):
        cloud.step(grid, pressure, forces, dt)
    rho = cloud.rho.to_numpy()
    total, c, variance = moments(rho, dx)
    t = steps * dt
    expected = sigma0**2 + 2 * diffusion * t
    assert total == pytest.approx(m0, rel=1e-5)
    np.testing.assert_allclose(c, centre, atol=1e-4)
    np.testing.assert_allclose(variance, expected, rtol=0.01)
    # The analytic heat kernel of the initial Gaussian, with the same mass.
    analytic = gaussian_puff(n, dx, centre, np.sqrt(expected)).astype(np.float64)
    analytic *= m0 / analytic.sum()
    assert np.linalg.norm(rho - analytic) / np.linalg.norm(analytic) < 0.03


def test_transport_in_a_wind_is_conservative_bounded_and_on_time():
    """A puff carried by a steady wind for 0.3 s: mass kept to 1e-6, no new extrema (the
    MUSCL slopes are TVD), and its centre moves by wind * t to within a fifth of a cell (the
    box's sides are open to the air, so the wind blows through it)."""
    n, dx, wind = 32, 1.0 / 32, (0.8, 0.3, 0.0)
    settings = DustSettings(enabled=True, diffusion=0.0, air_drag=1000.0, settling_speed=0.0)
    grid, cloud, pressure, forces = bare_cloud(n, dx, settings, [Wind(velocity=wind, end_frame=1e9)])
    forces.set_frame(1.0)
    start = (0.3, 0.5, 0.35)
    rho0 = gaussian_puff(n, dx, start, 0.05, peak=2.0)
    cloud.rho.from_numpy(rho0)
    m0, _, _ = moments(rho0, dx)
    for _ in range(15):
        cloud.step(grid, pressure, forces, 0.02)
    rho = cloud.rho.to_numpy()
    total, c, _ = moments(rho, dx)
    assert total == pytest.approx(m0, rel=1e-6)
    assert rho.min() >= 0.0 and rho.max() <= rho0.max() * (1 + 1e-6)
    np.testing.assert_allclose(c, np.add(start, np.multiply(wind, 0.3)), atol=0.2 * dx)


def test_settling_carries_the_cloud_down_and_the_floor_stops_it():
    """Settling at 0.2 m/s for 2 s: a puff 0.3 m up sinks into the floor's layer of cells
    (its centre within a quarter cell of theirs) without losing mass (no flux through a wall)."""
    n, dx = 24, 1.0 / 24
    settings = DustSettings(enabled=True, diffusion=0.0, air_drag=0.0, settling_speed=0.2)
    grid, cloud, pressure, forces = bare_cloud(n, dx, settings)
    cloud.rho.from_numpy(gaussian_puff(n, dx, (0.5, 0.5, 0.3), 0.05))
    m0, _, _ = moments(cloud.rho.to_numpy(), dx)
    for _ in range(50):
        cloud.step(grid, pressure, forces, 0.04)
    total, c, _ = moments(cloud.rho.to_numpy(), dx)
    assert total == pytest.approx(m0, rel=1e-6)
    assert c[2] < 0.75 * dx  # the floor layer's centres are at dx / 2


# -- forces -----------------------------------------------------------------------------------------
def test_vortex_and_explosion_follow_their_formulas():
    """The Rankine vortex: tangential speed = speed at r = R and speed / 2 at r = 2R, updraft on
    the axis, inflow toward it; an explosion kicks a particle radially by strength (1 - d / R)."""
    from simcore.solver.launch import kernel
    from simcore.solver.phases.air import AIR_FORCES, AirForces, kick_particles, velocity
    from simcore.solver.state import Particles

    vortex = Vortex(center=(0.5, 0.5, 0.0), axis=(0.0, 0.0, 1.0), speed=3.0, radius=0.2, updraft=1.5,
                    inflow=0.5, end_frame=10.0)
    forces = AirForces([vortex], {}, lambda m: 1.0)
    forces.set_frame(1.0)
    points = np.array([[0.7, 0.5, 0.3], [0.9, 0.5, 0.3], [0.5, 0.5, 0.3]], np.float32)
    out = np.zeros_like(points)

    @kernel
    def sample(forces: AIR_FORCES.type, points: ti.types.ndarray(), out: ti.types.ndarray()):
        for i in range(points.shape[0]):
            w = velocity(forces, ti.math.vec3(points[i, 0], points[i, 1], points[i, 2]))
            for a in ti.static(range(3)):
                out[i, a] = w[a]

    sample(forces, points, out)
    np.testing.assert_allclose(out[0], [-0.5, 3.0, 1.5 * np.exp(-1)], atol=1e-5)  # r = R on +x
    np.testing.assert_allclose(out[1], [-0.25, 1.5, 1.5 * np.exp(-4)], atol=1e-5)  # r = 2R
    np.testing.assert_allclose(out[2], [0.0, 0.0, 1.5], atol=1e-5)  # on the axis
    forces.set_frame(10.0)  # end_frame is exclusive
    sample(forces, points, out)
    assert np.abs(out).max() == 0.0

    p = Particles(8)
    p.from_numpy({"x": np.array([[0.6, 0.5, 0.5], [0.5, 0.5, 0.5], [0.5, 0.5, 1.0]], np.float32),
                  "v": np.zeros((3, 3), np.float32)})
    blast = Explosion(center=(0.5, 0.5, 0.5), strength=4.0, radius=0.4)
    kick_particles(p, ti.math.vec3(*blast.center), blast.strength, blast.radius)
    np.testing.assert_allclose(p.to_numpy()["v"], [[3.0, 0, 0], [0, 0, 0], [0, 0, 0]], atol=1e-6)


# -- transitions ----------------------------------------------------------------------------------
THROW = """
[scene]
frames = 24
[domain]
min = [0.0, 0.0, 0.0]
max = [0.6, 0.6, 0.6]
resolution = 24
[materials.powder]
preset = "fine_powder"
[[emitters]]
material = "powder"
shape = "box"
min = [0.2, 0.2, 0.05]
max = [0.35, 0.35, 0.2]
velocity = [2.0, 1.2, 2.0]
[dust]
diffusion = 0.0005
settling_speed = 0.1
[transitions]
{transitions}
"""


def all_masses(sim) -> dict:
    counts, masses = sim.phase_totals(sim.particle_arrays())
    return masses


def test_every_transition_moves_exactly_the_mass_it_removes(tmp_path):
    """A powder block thrown into a corner with Table 2 (d)'s thresholds: all three transitions
    happen; at every call the mass leaving one phase arrives in another and in the transition's
    own float64 tally (to 1e-5 of the moved mass, plus 1e-6 of the cloud's mass: the cloud is
    float32, so a small deposit into dense cells rounds by float32's epsilon times their mass);
    over the run the sum granular + dust particles + cloud + discarded stays at the initial
    mass within 0.1%."""
    sim = Simulation(make_scene(tmp_path, THROW.format(transitions="u_max = 1.0\nu_rel = 0.2\nrho_th = 0.03\n"
                                                                   "u_min = 0.03")))
    m0 = sum(all_masses(sim).values())
    checks = {"break_up": [], "condense": []}
    tr = sim.transitions

    def watched(name):
        original = getattr(tr, name)

        def call(*args):
            before, moved_before = all_masses(sim), tr.masses
            original(*args)
            after, moved_after = all_masses(sim), tr.masses
            delta = {k: after[k] - before[k] for k in after}
            moved = {k: moved_after[k] - moved_before[k] for k in moved_after}
            checks[name].append((delta, moved, 1e-6 * max(before["cloud"], after["cloud"])))

        setattr(tr, name, call)

    watched("break_up")
    watched("condense")
    for _ in range(16):
        sim.advance_frame()
    totals = all_masses(sim)
    assert sum(totals.values()) == pytest.approx(m0, rel=1e-3)
    moved = tr.masses
    assert moved["to_cloud"] > 0 and moved["fragmented"] > 0 and moved["condensed"] > 0
    for delta, step, cloud_rounding in checks["break_up"]:
        scale = max(step["to_cloud"] + step["fragmented"], 1e-9 * m0)
        particles = delta["granular"] + delta["dust_particles"]
        assert -particles == pytest.approx(step["to_cloud"], abs=1e-5 * scale)
        assert delta["cloud"] == pytest.approx(step["to_cloud"], abs=1e-5 * scale + cloud_rounding)
    for delta, step, cloud_rounding in checks["condense"]:
        scale = max(step["condensed"], abs(delta["discarded"]), 1e-9 * m0)
        assert delta["dust_particles"] == pytest.approx(step["condensed"], abs=1e-5 * scale)
        assert -delta["cloud"] == pytest.approx(step["condensed"] + delta["discarded"],
                                                abs=1e-5 * scale + cloud_rounding)
    assert totals["dust_particles"] > 0.0 and totals["cloud"] > 0.0


def eq16_relative_speeds(x: np.ndarray, v: np.ndarray, m: np.ndarray, h: float) -> np.ndarray:
    """Eq. 16 by brute force over every pair: |u_p - sum m W u / sum m W| with W = max(0,
    1 - d^2 / h^2) over the other particles (0 where none lies within h)."""
    d2 = ((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2)
    w = np.maximum(0.0, 1.0 - d2 / h**2) * m[None, :]
    np.fill_diagonal(w, 0.0)
    sw = w.sum(axis=1)
    mean = (w @ v) / np.where(sw > 0.0, sw, 1.0)[:, None]
    return np.where(sw > 0.0, np.linalg.norm(v - mean, axis=1), 0.0)


def test_the_relative_test_is_eq16_over_the_particles_within_h(tmp_path):
    """Eq. 16's test on 1.7k grains of random positions, velocities and masses, binned as a
    substep bins them: a grain is marked to break up exactly where the relative speed that a
    brute-force sum over all pairs gives (float64) exceeds u_rel. u_rel is that speed's median,
    so about half break; the grains within 1e-3 of it (float32 rounding) are not judged."""
    from simcore.solver.binning import bin_particles
    from simcore.solver.state import GRANULAR

    sim = Simulation(make_scene(tmp_path, THROW.format(transitions="u_rel = 0.3")))
    p, grid, tr = sim.state.particles, sim.state.grid, sim.transitions
    n = p.n
    rng = np.random.default_rng(7)
    x, v, m, phase = p.x.to_numpy(), p.v.to_numpy(), p.mass.to_numpy(), p.phase.to_numpy()
    x[:n] = rng.uniform((0.2, 0.2, 0.05), (0.35, 0.35, 0.2), (n, 3))
    v[:n] = rng.normal(0.0, 0.5, (n, 3))
    m[:n] *= rng.uniform(0.5, 1.5, n)
    phase[:n] = GRANULAR
    for array, values in ((p.x, x), (p.v, v), (p.mass, m), (p.phase, phase)):
        array.from_numpy(values)
    bin_particles(p, grid)
    speeds = eq16_relative_speeds(x[:n].astype(np.float64), v[:n].astype(np.float64), m[:n].astype(np.float64),
                                  np.sqrt(tr.h2))
    u_rel = float(np.median(speeds))
    thresholds = (tr.cloud_rho, tr.rho_cap, tr.cloud is not None, -1.0, u_rel, tr.h2,
                  tr.settings.alpha_min, tr.settings.alpha_max)
    tr._decide(p, grid, thresholds)
    breaks = p.flag.to_numpy()[:n] != 0
    judged = np.abs(speeds / u_rel - 1.0) > 1e-3
    assert judged.sum() > 0.99 * n
    assert np.array_equal(breaks[judged], speeds[judged] > u_rel)
    assert 0.4 * n < breaks.sum() < 0.6 * n


def test_the_neighbour_table_follows_the_particle_arrays(tmp_path):
    """Eq. 16's neighbour table has a row per particle slot after a growth and after a checkpoint
    of a larger capacity is restored (Simulation._take_particles), so the sums of the next
    substep read only rows that exist; a frame then runs."""
    scene = make_scene(tmp_path, THROW.format(transitions="u_rel = 0.3"))
    grown, fresh = Simulation(scene), Simulation(scene)
    grown.ensure_capacity(4 * grown.state.particles.capacity)
    fresh.restore(grown.checkpoint_bytes())
    for sim in (grown, fresh):
        assert sim.transitions.near_x.shape[0] == sim.transitions.near_v.shape[0] >= sim.state.particles.capacity
    fresh.advance_frame()


def test_table2_b_high_threshold_makes_no_dust(tmp_path):
    """Table 2 (b): u_max = 100 and the relative test off: the same throw makes no dust at all."""
    sim = Simulation(make_scene(tmp_path, THROW.format(transitions="u_max = 100.0")))
    m0 = all_masses(sim)["granular"]
    for _ in range(12):
        sim.advance_frame()
    masses = all_masses(sim)
    assert masses["granular"] == pytest.approx(m0, rel=1e-6)
    assert masses["dust_particles"] == 0.0 and masses["cloud"] == 0.0
    assert sim.transitions.masses == {"to_cloud": 0.0, "fragmented": 0.0, "condensed": 0.0}


STILL = """
[scene]
frames = 48
[domain]
min = [0.0, 0.0, 0.0]
max = [0.5, 0.5, 0.5]
resolution = 24
[materials.powder]
preset = "fine_powder"
[[emitters]]
material = "powder"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.04, 0.04, 0.04]
[dust]
diffusion = 0.0005
settling_speed = 0.1
[transitions]
u_max = 4.0
rho_th = 0.05
u_min = 0.05
"""


def test_still_dense_cloud_condenses_into_dust_that_falls_and_piles(tmp_path):
    """A still cloud of 2 kg/m^3 hanging 0.3 m up becomes dust particles (Eq. 17-18), which
    fall and settle on the floor: after 1 s nearly all of the cloud's mass lies in dust
    particles within 4 cells of the floor, nearly still, and no mass is lost (1e-6)."""
    sim = Simulation(make_scene(tmp_path, STILL))
    n = sim.state.grid.shape
    rho = np.zeros(n, np.float32)
    rho[9:15, 9:15, 14:18] = 2.0
    sim.cloud.rho.from_numpy(rho)
    sim.cloud.active = True
    cloud0 = sim.cloud.mass()
    m0 = sum(all_masses(sim).values())
    sim.advance_frame()
    assert all_masses(sim)["dust_particles"] > 0.9 * cloud0  # condensed at once: dense and still
    for _ in range(23):
        sim.advance_frame()
    a = sim.particle_arrays()
    dust = a["phase"] == 1
    masses = all_masses(sim)
    assert sum(masses.values()) == pytest.approx(m0, rel=1e-6)
    assert masses["dust_particles"] + masses["cloud"] + masses["discarded"] == pytest.approx(cloud0, rel=1e-5)
    assert masses["dust_particles"] > 0.9 * cloud0
    assert np.all(a["position"][dust, 2] < 4 * sim.dx)
    # They land at sqrt(2 g h) = 2.4 m/s and then settle: 5% of it on average, 20% at most.
    speed = np.linalg.norm(a["velocity"][dust], axis=1)
    assert speed.mean() < 0.12 and speed.max() < 0.5


def test_the_cloud_works_in_its_region_and_books_what_it_drops():
    """A puff in a corner of a 48^3 domain, and a wisp far from it thinner than REGION_CUTOFF
    of the peak. After one step the region (the cells the cloud's kernels visit) holds the
    puff's dust at least BOX_MARGIN cells inside its edge and covers under a tenth of the
    domain; the faces outside it carry the wind; the wisp and the puff's far tail were
    dropped and booked in ``discarded`` to the float's round-off, so the mass adds up."""
    from simcore.solver.phases.dust import BOX_MARGIN, REGION_CUTOFF

    n, dx, wind = 48, 1.0 / 48, (0.5, 0.0, 0.0)
    settings = DustSettings(enabled=True, diffusion=1e-3, settling_speed=0.1)
    grid, cloud, pressure, forces = bare_cloud(n, dx, settings, [Wind(velocity=wind, end_frame=1e9)])
    forces.set_frame(1.0)
    rho0 = gaussian_puff(n, dx, (0.2, 0.2, 0.25), 0.03)
    rho0[40, 40, 40] = 0.1 * REGION_CUTOFF
    cloud.rho.from_numpy(rho0)
    m0 = rho0.sum(dtype=np.float64) * dx**3
    cloud.step(grid, pressure, forces, 0.01)
    span = cloud.region.to_numpy()
    k = np.arange(n)
    inside = (span[:, :, :1] <= k) & (k < span[:, :, 1:])
    assert inside.mean() < 0.1
    dense = np.argwhere(rho0 > REGION_CUTOFF * rho0.max())
    for offset in np.ndindex(3, 3, 3):  # the dense cells' neighbours within BOX_MARGIN
        d = (np.array(offset) - 1) * BOX_MARGIN
        near = np.clip(dense + d, 0, n - 1)
        assert inside[tuple(near.T)].all()
    dropped = rho0[~inside].sum(dtype=np.float64) * dx**3
    assert dropped > 0.0 and cloud.discarded == pytest.approx(dropped, rel=1e-6)
    assert cloud.rho.to_numpy()[40, 40, 40] == 0.0
    assert cloud.mass() + cloud.discarded == pytest.approx(m0, rel=1e-6)
    u = cloud.u[0].to_numpy()
    outside_faces = ~inside[:-1] & ~inside[1:]  # x-faces between two cells outside the region
    np.testing.assert_allclose(u[1:-1][outside_faces], wind[0], rtol=1e-6)
