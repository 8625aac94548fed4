"""The APIC liquid (paper Fig. 9(c)): still water, angular momentum, a dam break.

Physical checks with stated tolerances, on Taichi's CPU backend.
"""

import numpy as np
import pytest
from support import SCENES, make_scene

from simcore.scene import load_scene
from simcore.solver.simulation import Simulation

pytestmark = pytest.mark.usefixtures("taichi_cpu")


TANK = """
[scene]
name = "tank"
fps = 24
frames = 25
gravity = {gravity}

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 1.0, 1.0]
resolution = 16
wall_friction = 0.0

[solver]
transfer = "{transfer}"

[materials.water]
kind = "liquid"

[[emitters]]
material = "water"
shape = "{shape}"
{shape_keys}
"""


def tank(tmp_path, transfer="apic", gravity="[0.0, 0.0, -9.81]", shape="box",
         shape_keys="min = [0.0, 0.0, 0.0]\nmax = [1.0, 1.0, 0.375]"):
    return make_scene(tmp_path, TANK.format(transfer=transfer, gravity=gravity, shape=shape,
                                            shape_keys=shape_keys), f"tank_{transfer}.toml")


def test_still_water_stays_still_and_keeps_its_volume(tmp_path):
    sim = Simulation(tank(tmp_path))
    z0 = sim.particle_arrays()["position"][:, 2]
    for _ in range(24):  # 1 s
        stats = sim.advance_frame()
    z = sim.particle_arrays()["position"][:, 2]
    dx = sim.dx
    # Spurious currents stay far below the speed of a fall through one cell, sqrt(2 g dx) ~ 1.1 m/s.
    assert stats.max_speed < 0.05
    # The water level (mean height of the top 5% of particles) moves less than a quarter cell,
    # and the column's mean height (its volume, as particles never leave) by less than 2%.
    top0, top = np.percentile(z0, 95), np.percentile(z, 95)
    assert abs(top - top0) < 0.25 * dx
    assert abs(z.mean() - z0.mean()) < 0.02 * z0.mean()


def grid_angular_momentum(grid, center) -> np.ndarray:
    """L = sum over faces of m_a u_a (x_a - c) x e_a (the MAC grid's angular momentum)."""
    L = np.zeros(3)
    for a in range(3):
        m, u = grid.m[a].to_numpy(), grid.u[a].to_numpy()
        idx = np.stack(np.meshgrid(*[np.arange(n) for n in m.shape], indexing="ij"), -1).astype(float)
        offset = np.full(3, 0.5)
        offset[a] = 0.0
        x = np.asarray(grid.origin) + (idx + offset) * grid.dx - center
        momentum = np.zeros(x.shape)
        momentum[..., a] = m * u
        L += np.cross(x, momentum).reshape(-1, 3).sum(axis=0)
    return L


def spin(sim, omega, center):
    """Give every particle the rigid rotation u = omega x (x - c), and APIC's matching affine
    vectors c_a = grad u_a (the rows of the skew matrix of omega)."""
    p = sim.state.particles
    arrays = p.to_numpy()
    r = arrays["x"] - center
    arrays["v"] = np.cross(omega, r).astype(np.float32)
    wx, wy, wz = omega
    skew = np.array([[0, -wz, wy], [wz, 0, -wx], [-wy, wx, 0]], dtype=np.float32)
    arrays["c"] = np.broadcast_to(skew, arrays["c"].shape).copy()
    p.from_numpy(arrays)


BLOB = "center = [0.5, 0.5, 0.5]\nradius = 0.3"


@pytest.mark.parametrize("transfer", ["apic", "pic"])
def test_transfers_angular_momentum(tmp_path, transfer):
    """P2G -> G2P round trips: APIC conserves the grid's angular momentum to round-off, PIC
    loses a visible part of it on every transfer."""
    sim = Simulation(tank(tmp_path, transfer, "[0.0, 0.0, 0.0]", "sphere", BLOB))
    center = np.array([0.5, 0.5, 0.5])
    spin(sim, np.array([0.0, 0.0, 2.0]), center)
    p, grid = sim.state.particles, sim.state.grid
    sim.transfer.p2g(p, grid)
    L0 = grid_angular_momentum(grid, center)
    for _ in range(20):
        sim.transfer.g2p(p, grid)
        sim.transfer.p2g(p, grid)
    L = grid_angular_momentum(grid, center)
    if transfer == "apic":
        assert np.abs(L - L0).max() < 1e-5 * np.linalg.norm(L0)
    else:
        assert L[2] < 0.85 * L0[2]


def reference_p2g(grid, x, v, mass, a):
    """Eq. 3-4 without the affine term, in numpy: the axis-``a`` face masses and velocities
    (trilinear weights on the face lattice; nodes past the grid dropped)."""
    offset = np.full(3, 0.5)
    offset[a] = 0.0
    g = (x - np.asarray(grid.origin)) / grid.dx - offset
    base = np.floor(g).astype(int)
    f = g - base
    shape = grid.m[a].shape
    m, mu = np.zeros(shape), np.zeros(shape)
    for corner in np.ndindex(2, 2, 2):
        w = np.prod(np.where(corner, f, 1.0 - f), axis=1) * mass
        node = base + corner
        ok = np.all((node >= 0) & (node < shape), axis=1)
        np.add.at(m, tuple(node[ok].T), w[ok])
        np.add.at(mu, tuple(node[ok].T), (w * v[:, a])[ok])
    return m, np.divide(mu, m, out=np.zeros(shape), where=m > 0)


@pytest.mark.parametrize("blocks", ["cpu", "gpu"])
def test_p2g_defines_every_face_within_reach_of_the_particles(tmp_path, blocks):
    """P2G clears and fills only the faces within transfer.REACH cells of the particles'
    cells (the region every later phase works in): there it matches a numpy P2G, including
    faces an earlier substep left values on and no particle reaches now. Both block layouts:
    the CPU's whole columns in 4 classes spread over tasks, and the GPU's 2 x 2 x 2 blocks
    in 8 classes."""
    from simcore.solver.transfer import REACH

    small_blob = "center = [0.5, 0.5, 0.5]\nradius = 0.15"
    sim = Simulation(tank(tmp_path, "apic", "[0.0, 0.0, 0.0]", "sphere", small_blob))
    if blocks == "gpu":
        sim.transfer.cpu, sim.transfer.stride = False, 1
    p, grid = sim.state.particles, sim.state.grid
    arrays = p.to_numpy()
    arrays["v"] = np.random.default_rng(0).normal(size=arrays["v"].shape).astype(np.float32)
    arrays["c"][:] = 0.0
    p.from_numpy(arrays)
    for a in range(3):  # what an earlier substep left
        grid.u[a].fill(7.0)
        grid.m[a].fill(7.0)
    sim.transfer.p2g(p, grid)

    x, v, mass = (arrays[k].astype(np.float64) for k in ("x", "v", "mass"))
    cells = np.floor((x - np.asarray(grid.origin)) / grid.dx).astype(int)
    lo = np.maximum(cells.min(axis=0) - REACH, 0)
    hi = np.minimum(cells.max(axis=0) + 1 + REACH, grid.shape)
    assert np.all(lo > 0) and np.all(hi < grid.shape)  # the region is a part of the grid
    for a in range(3):
        m_ref, u_ref = reference_p2g(grid, x, v, mass, a)
        region = np.zeros(m_ref.shape, bool)
        region[tuple(slice(lo[b], hi[b] + (b == a)) for b in range(3))] = True
        assert m_ref[~region].sum() == 0.0  # no particle reaches beyond it
        m, u = grid.m[a].to_numpy(), grid.u[a].to_numpy()
        np.testing.assert_allclose(m[region], m_ref[region], rtol=1e-5, atol=1e-6 * m_ref.max())
        np.testing.assert_allclose(u[region], u_ref[region], atol=1e-5 * np.abs(v).max())
        cleared = region & (m_ref == 0.0)
        assert cleared.sum() > 100 and np.all(m[cleared] == 0.0) and np.all(u[cleared] == 0.0)
        assert abs(m.sum(where=region) - mass.sum()) < 1e-5 * mass.sum()  # Eq. 3's weights sum to 1


def test_sort_moves_every_channel_of_a_particle_into_cell_order(tmp_path):
    """binning.sort_particles with a forced move: afterwards the rows are in cell order (C
    order, k fastest), each row still holds one particle's values in every channel, and
    ``sorted`` is the identity; a rebinning then finds every cell's particles at its
    ``cell_start`` run."""
    from simcore.solver import binning
    from simcore.solver.state import Particles

    sim = Simulation(tank(tmp_path))
    p, grid = sim.state.particles, sim.state.grid
    n = p.n
    rng = np.random.default_rng(1)
    rows = {name: getattr(p, name).to_numpy()[:n] for name in Particles.LAYOUT}
    shuffle = rng.permutation(n)  # scatter the rows, so that many runs break
    rows = {name: values[shuffle] for name, values in rows.items()}
    rows["v"] = rng.normal(size=rows["v"].shape).astype(np.float32)
    rows["c"] = rng.normal(size=rows["c"].shape).astype(np.float32)
    rows["moisture"] = rng.random(n).astype(np.float32)
    for name, values in rows.items():
        field = getattr(p, name)
        full = field.to_numpy()
        full[:n] = values
        field.from_numpy(full)

    assert binning.sort_particles(p, grid)  # the shuffle broke far more than a quarter of the runs
    after = {name: getattr(p, name).to_numpy()[:n] for name in Particles.LAYOUT}
    order = {int(i): r for r, i in enumerate(rows["id"])}
    moved_from = np.array([order[int(i)] for i in after["id"]])
    assert sorted(moved_from) == list(range(n))  # a permutation: nobody lost or doubled
    for name in Particles.LAYOUT:
        np.testing.assert_array_equal(after[name], rows[name][moved_from], err_msg=name)
    cells = np.floor((after["x"] - np.asarray(grid.origin)) / grid.dx).astype(int)
    cells = np.clip(cells, 0, np.asarray(grid.shape) - 1)
    flat = np.ravel_multi_index(tuple(cells.T), grid.shape)
    assert np.all(np.diff(flat) >= 0)
    np.testing.assert_array_equal(p.sorted.to_numpy()[:n], np.arange(n))
    assert not binning.sort_particles(p, grid)  # in order now: binning alone, nothing moves
    start = grid.cell_start.to_numpy()
    np.testing.assert_array_equal(start[flat], np.searchsorted(flat, flat, side="left"))


def particle_angular_momentum(arrays, center) -> float:
    r = arrays["position"] - center
    return float((arrays["mass"][:, None] * np.cross(r, arrays["velocity"]))[:, 2].sum())


def test_rotating_blob_keeps_spinning_with_apic_not_pic(tmp_path):
    """The full step (with the free-surface projection) for 0.5 s without gravity."""
    center = np.array([0.5, 0.5, 0.5])
    kept = {}
    for transfer in ("apic", "pic"):
        sim = Simulation(tank(tmp_path, transfer, "[0.0, 0.0, 0.0]", "sphere", BLOB))
        spin(sim, np.array([0.0, 0.0, 2.0]), center)
        L0 = particle_angular_momentum(sim.particle_arrays(), center)
        for _ in range(12):
            sim.advance_frame()
        kept[transfer] = particle_angular_momentum(sim.particle_arrays(), center) / L0
    assert kept["apic"] > 0.95
    assert kept["pic"] < kept["apic"] - 0.15


def box_sdf(points, lo, hi):
    c, h = (np.asarray(lo) + hi) / 2, (np.asarray(hi) - lo) / 2
    d = np.abs(points - c) - h
    return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(axis=1), 0)


def test_dam_break_front_advances_and_nothing_leaks():
    """The shipped default scene: the front (the farthest 0.1% of the water) moves forward
    monotonically until it reaches the far wall; no particle is ever outside the domain or
    inside the obstacle."""
    scene = load_scene(SCENES / "dam_break.toml")
    sim = Simulation(scene)
    lo, hi = np.asarray(scene.domain.min), np.asarray(scene.domain.max)
    obstacle = scene.colliders[0].shape
    dx = sim.dx
    fronts = []
    for _ in range(20):
        sim.advance_frame()
        x = sim.particle_arrays()["position"]
        assert np.all(x >= lo) and np.all(x <= hi)
        assert box_sdf(x, obstacle.min, obstacle.max).min() > -0.05 * dx
        fronts.append(np.percentile(x[:, 0], 99.9))
    at_wall = next((i for i, f in enumerate(fronts) if f > hi[0] - 2 * dx), len(fronts))
    advancing = fronts[:at_wall]
    assert len(advancing) >= 8
    assert np.all(np.diff(advancing) > -0.25 * dx)
    assert advancing[-1] - fronts[0] > 0.5  # it really travelled
