"""The MGPCG pressure solve (simcore/solver/pressure.py) against a dense solve of the same system.

Random labels (fluid, air and solid cells scattered through every column, so each column's
fluid span holds air and solid gaps) and random face velocities on a small grid: after
``project`` the fluid cells' divergence is zero to the solver's tolerance, and the pressure
equals numpy's dense solution of ``A s = b`` (the 7-point stencil of pressure.py's docstring,
air Dirichlet, solid and the grid's walls Neumann). The shifted solve of ``diffuse`` keeps
the sum of the values and matches its dense solve too.
"""

import numpy as np
import pytest

from simcore.solver.launch import CellArray
from simcore.solver.state import AIR, FLUID, SOLID

SHAPE = (12, 10, 14)  # two multigrid levels: small enough for a dense solve
DEEP = (40, 36, 44)  # four levels: the fused coarse cycle runs every kind of level
NEIGHBOURS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))

pytestmark = pytest.mark.usefixtures("taichi_cpu")


def random_labels(seed: int, shape=SHAPE) -> np.ndarray:
    rng = np.random.default_rng(seed)
    label = np.full(shape, FLUID, np.int8)
    label[rng.random(shape) < 0.15] = AIR
    label[rng.random(shape) < 0.10] = SOLID
    label[:, :, -3:] = AIR  # a free surface on top, as a liquid has
    return label


def unknowns(label: np.ndarray) -> list[tuple[int, int, int]]:
    """Fluid cells with at least one non-solid neighbour (pressure.py's unknowns), in C order."""
    padded = np.pad(label, 1, constant_values=SOLID)
    n = label.shape
    open_side = np.zeros(n, bool)
    for e in NEIGHBOURS:
        open_side |= padded[tuple(slice(1 + e[a], 1 + e[a] + n[a]) for a in range(3))] != SOLID
    return [tuple(int(v) for v in c) for c in np.argwhere((label == FLUID) & open_side)]


def _label(label, J):
    if all(0 <= J[a] < SHAPE[a] for a in range(3)):
        return label[tuple(J)]
    return SOLID


def dense_matrix(label: np.ndarray, cells, shift: float = 0.0, fluid_only: bool = True) -> np.ndarray:
    """``shift + A``: diagonal = non-solid neighbours, -1 per fluid neighbour."""
    index = {c: n for n, c in enumerate(cells)}
    a = np.zeros((len(cells), len(cells)))
    for n, c in enumerate(cells):
        a[n, n] = shift
        for e in NEIGHBOURS:
            J = tuple(int(v) for v in np.add(c, e))
            lab = _label(label, J)
            if lab != SOLID:
                a[n, n] += 1.0
            if lab == FLUID and J in index:
                a[n, index[J]] = -1.0
    return a


def make_grid(label: np.ndarray, seed: int):
    from simcore.solver.state import MacGrid

    grid = MacGrid(label.shape, (0.0, 0.0, 0.0), 0.1)
    grid.label.from_numpy(label)
    rng = np.random.default_rng(seed + 100)
    for a in range(3):
        u = rng.normal(size=grid.u[a].shape).astype(np.float32)
        # faces touching a solid cell or the grid's walls carry no flux (boundary.py's job)
        lo = np.pad(label, [(1, 0) if b == a else (0, 0) for b in range(3)], constant_values=SOLID)
        hi = np.pad(label, [(0, 1) if b == a else (0, 0) for b in range(3)], constant_values=SOLID)
        u[(lo == SOLID) | (hi == SOLID)] = 0.0
        grid.u[a].from_numpy(u)
    return grid


def divergence_field(grid) -> np.ndarray:
    u = [grid.u[a].to_numpy().astype(np.float64) for a in range(3)]
    return (u[0][1:] - u[0][:-1]) + (u[1][:, 1:] - u[1][:, :-1]) + (u[2][:, :, 1:] - u[2][:, :, :-1])


def apply_matrix(label: np.ndarray, s: np.ndarray) -> np.ndarray:
    """A s on every cell (vectorised): non-solid neighbours x s_i - sum of fluid neighbours' s."""
    padded_label = np.pad(label, 1, constant_values=SOLID)
    padded_s = np.pad(np.where(label == FLUID, s.astype(np.float64), 0.0), 1)
    out = np.zeros(label.shape)
    n = label.shape
    for e in NEIGHBOURS:
        window = tuple(slice(1 + e[a], 1 + e[a] + n[a]) for a in range(3))
        out += np.where(padded_label[window] != SOLID, s, 0.0) - padded_s[window]
    return out


def divergence(grid, cells) -> np.ndarray:
    u = [grid.u[a].to_numpy().astype(np.float64) for a in range(3)]
    out = []
    for i, j, k in cells:
        out.append(u[0][i + 1, j, k] - u[0][i, j, k] + u[1][i, j + 1, k] - u[1][i, j, k]
                   + u[2][i, j, k + 1] - u[2][i, j, k])
    return np.array(out)


@pytest.fixture(params=["serial", "parallel"])
def loops(request, monkeypatch):
    """Run the solver's loops serially, as the CPU does for boxes this small, or in parallel,
    as it does for large boxes and as every GPU does (device.run_serially)."""
    from simcore.solver import device

    monkeypatch.setattr(device, "SERIAL_CELLS_TIMES_THREADS", 1 << 40 if request.param == "serial" else 0)
    return request.param


@pytest.mark.parametrize("seed", [1, 2])
def test_projection_matches_the_dense_solve(seed, loops):
    from simcore.solver.pressure import PressureSolver

    label = random_labels(seed)
    cells = unknowns(label)
    assert len(cells) > 800
    grid = make_grid(label, seed)
    b = -divergence(grid, cells)
    solver = PressureSolver(SHAPE, 1e-6)
    box = (0, 0, 0) + SHAPE
    iterations = solver.project(grid.u, grid.label, box)
    assert 0 < iterations < 60
    assert solver.last_residual <= 1e-6

    exact = np.linalg.solve(dense_matrix(label, cells), b)
    s = solver.s.to_numpy()
    got = np.array([s[c] for c in cells])
    assert np.abs(got - exact).max() <= 1e-4 * np.abs(exact).max()
    # the projected velocities are divergence-free on every unknown, to float32 round-off
    assert np.abs(divergence(grid, cells)).max() <= 1e-4 * np.abs(b).max()


def test_a_deep_hierarchy_converges_to_the_tolerance(loops):
    """Four levels (all in one launch of the V-cycle): the residual of the returned pressure,
    recomputed in float64, is within the tolerance."""
    from simcore.solver.pressure import PressureSolver

    label = random_labels(5, DEEP)
    grid = make_grid(label, 5)
    fluid = np.zeros(DEEP, bool)
    fluid[tuple(np.array(unknowns(label)).T)] = True
    b = np.where(fluid, -divergence_field(grid), 0.0)
    solver = PressureSolver(DEEP, 1e-6)
    assert len(solver.shapes) == 4
    iterations = solver.project(grid.u, grid.label, (0, 0, 0) + DEEP)
    assert solver.serial_levels[0] == (loops == "serial")
    assert 0 < iterations < 40
    s = solver.s.to_numpy()
    residual = np.where(fluid, b - apply_matrix(label, s), 0.0)
    assert np.linalg.norm(residual) <= 2e-6 * np.linalg.norm(b)
    assert np.abs(np.where(fluid, divergence_field(grid), 0.0)).max() <= 1e-4 * np.abs(b).max()


def test_the_serial_v_cycle_is_the_parallel_one_to_the_bit():
    """One V-cycle of the four-level problem with every loop serial (the half sweeps as one
    wavefront over the i planes, pressure.smooth) and with every loop parallel (one loop a
    half sweep): the same preconditioned residual z and search direction d, bit for bit."""
    from simcore.solver.pressure import PressureSolver

    label = random_labels(6, DEEP)
    grid = make_grid(label, 6)
    solver = PressureSolver(DEEP, 1e-6)
    solver.project(grid.u, grid.label, (0, 0, 0) + DEEP)  # builds the levels
    r = np.random.default_rng(8).normal(size=DEEP).astype(np.float32)
    results = []
    for serial in (True, False):
        levels = (serial,) * len(solver.shapes)
        solver.r[0].from_numpy(r)
        solver.d.fill(0.0)
        solver._cg_step(solver.s, 0.0, 0.0, levels)  # alpha = 0: r stays; the first half sweep
        rz, _ = solver._precondition(0.0, 0.0, levels)  # d = z
        results.append((solver.z[0].to_numpy(), solver.d.to_numpy(), rz))
    (z_serial, d_serial, rz_serial), (z_parallel, d_parallel, rz_parallel) = results
    fluid = np.zeros(DEEP, bool)
    fluid[tuple(np.array(unknowns(label)).T)] = True
    assert np.abs(z_serial[fluid]).min() > 0.0  # every unknown was smoothed
    np.testing.assert_array_equal(z_serial[fluid], z_parallel[fluid])
    np.testing.assert_array_equal(d_serial[fluid], d_parallel[fluid])
    assert rz_serial == pytest.approx(rz_parallel, rel=1e-12)


def test_the_warm_started_second_solve_needs_no_iteration():
    from simcore.solver.pressure import PressureSolver

    label = random_labels(3)
    grid = make_grid(label, 3)
    solver = PressureSolver(SHAPE, 1e-5)
    box = (0, 0, 0) + SHAPE
    assert solver.project(grid.u, grid.label, box) > 0
    before = solver.s.to_numpy()
    # the same right-hand side again: the warm start is already the solution
    grid2 = make_grid(label, 3)
    assert solver.project(grid2.u, grid2.label, box) == 0
    np.testing.assert_array_equal(solver.s.to_numpy(), before)


def test_diffusion_keeps_the_sum_and_matches_the_dense_solve():
    import taichi

    from simcore.solver.pressure import PressureSolver

    label = random_labels(4)
    cells = unknowns(label)
    rng = np.random.default_rng(7)
    values = rng.random(SHAPE).astype(np.float32)
    field = CellArray(taichi.f32, SHAPE)
    field.from_numpy(values)
    # diffuse's labels: FLUID cells are the unknowns, SOLID cells walls (moisture.py's use)
    wall_label = np.where(label == FLUID, FLUID, SOLID).astype(np.int8)
    label_field = CellArray(taichi.i8, SHAPE)
    label_field.from_numpy(wall_label)
    shift = 2.0
    solver = PressureSolver(SHAPE, 1e-7)
    iterations = solver.diffuse(field, label_field, shift, (0, 0, 0) + SHAPE)
    assert iterations > 0
    after = field.to_numpy()

    # the walls (air and solid here) keep their values; the unknowns diffuse among themselves
    walls = wall_label != FLUID
    np.testing.assert_array_equal(after[walls], values[walls])
    # diffuse's system: (shift + A) x = shift x_old with zero flux through every wall
    diffusing = unknowns(wall_label)
    x_old = np.array([values[c] for c in diffusing], np.float64)
    exact = np.linalg.solve(dense_matrix(wall_label, diffusing, shift), shift * x_old)
    got = np.array([after[c] for c in diffusing])
    assert np.abs(got - exact).max() <= 1e-5
    assert abs(got.sum() - x_old.sum()) <= 1e-5 * x_old.sum()
    assert len(diffusing) <= len(cells)
