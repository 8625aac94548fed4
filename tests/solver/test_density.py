"""The density correction (simcore/solver/density.py, issue 21): the projection's divergence
source from the particles' volume fraction, and the volume that poured, piled and splashing
material keeps with it.

The references: an evenly seeded block fills its cells (phi = 1); the solve meets Eq. 1's
divergence exactly; the rest volume mass / density of what was poured; the dam break's surge
front as the solver without the correction gave it (measured on main before issue 21).
"""

import numpy as np
import pytest
from support import SCENES, make_scene

from simcore.commands.validation import volume
from simcore.scene import SceneError, load_scene
from simcore.solver import boundary, density
from simcore.solver.simulation import Simulation

pytestmark = pytest.mark.usefixtures("taichi_cpu")

BLOCK = """
[scene]
name = "block"
fps = 24
frames = 12
gravity = {gravity}

[domain]
min = [0.0, 0.0, 0.0]
max = [0.5, 0.5, 0.5]
resolution = 16
wall_friction = 0.3

[solver]
density_correction = {correction}
granular_density_correction = {correction}

[materials.m]
kind = "{kind}"
density = 1600.0
{material_keys}

[[emitters]]
material = "m"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [{side}, {side}, {side}]
"""


def block(tmp_path, kind="liquid", gravity="[0.0, 0.0, 0.0]", correction=1.0, side=0.25, material_keys=""):
    scene = make_scene(tmp_path, BLOCK.format(kind=kind, gravity=gravity, correction=correction, side=side,
                                              material_keys=material_keys), f"block_{kind}.toml")
    return Simulation(scene)


def interior_cells(label: np.ndarray) -> np.ndarray:
    """FLUID cells whose six neighbours are FLUID too."""
    fluid = np.pad(label == 1, 1)
    inner = fluid[1:-1, 1:-1, 1:-1].copy()
    for a in range(3):
        for shift in (1, -1):
            inner &= np.roll(fluid, shift, axis=a)[1:-1, 1:-1, 1:-1]
    return inner


def label_and_count(sim, dt):
    """This substep's P2G, labels and the correction's volume fractions (step.py's order)."""
    p, grid = sim.state.particles, sim.state.grid
    sim.transfer.p2g(p, grid)
    box = boundary.classify_cells(grid)
    boundary.enforce_solid_faces(grid, box)
    sim.density.prepare(p, grid, box, dt)
    return box


def test_an_evenly_seeded_block_fills_its_cells(tmp_path):
    """phi = sum W V / dx^3 of a jittered, stratified seeding is 1 within the sampling noise,
    in the cells against the domain's walls too (the block touches three of them), where P2G
    sees particles from one side only."""
    sim = block(tmp_path)
    label_and_count(sim, 1e-3)
    phi = sim.density.fraction.to_numpy()
    n = round(0.25 / sim.dx)  # the block's cells a side
    full = phi[:n - 1, :n - 1, :n - 1]  # the cells the seeding fills (the last layer straddles the surface)
    assert abs(full.mean() - 1.0) < 0.01
    assert full.std() < 0.07  # the jitter's noise, within the bands density.py leaves alone
    walls = np.concatenate([full[0].ravel(), full[:, 0].ravel(), full[:, :, 0].ravel()])
    assert abs(walls.mean() - 1.0) < 0.02


def test_the_solve_meets_the_divergence_source(tmp_path):
    """With the inner cells' particles twice as heavy (phi = 2 there), one projection leaves
    every interior cell with sum_a (u_a[i + e_a] - u_a[i]) = beta e_c dx / dt (Eq. 1), in the
    same solve: the over-full cells spread, the rest stays divergence free (its e_c is 0)."""
    sim = block(tmp_path)
    p = sim.state.particles
    a = p.to_numpy()
    inner = np.all((a["x"] > 0.08) & (a["x"] < 0.17), axis=1)
    a["mass"][inner] *= 2.0
    p.from_numpy(a)
    dt = 2e-3
    box = label_and_count(sim, dt)
    grid = sim.state.grid
    sim.pressure.project(grid.u, grid.label, box, source=sim.density)
    u = [grid.u[axis].to_numpy() for axis in range(3)]
    div = (u[0][1:] - u[0][:-1]) + (u[1][:, 1:] - u[1][:, :-1]) + (u[2][:, :, 1:] - u[2][:, :, :-1])
    phi = sim.density.fraction.to_numpy()
    e = np.clip(phi - 1.0, -density.LIMIT, density.LIMIT)
    e = np.where(e > 0, np.maximum(e - density.OVER_BAND, 0), np.minimum(e + density.UNDER_BAND, 0))
    expected = sim.density.strength * sim.dx / dt * e
    cells = interior_cells(grid.label.to_numpy())
    assert (expected[cells] > 0.1).sum() >= 8  # the heavy cells ask for a real spreading
    np.testing.assert_allclose(div[cells], expected[cells], atol=1e-3 * np.abs(expected).max())


def test_the_grains_displacement_meets_its_source(tmp_path):
    """Grains take their correction as a displacement d (Eq. 2): with the inner cells of a
    sand block twice as heavy, one solve leaves every interior cell with
    sum_a (d_a[i + e_a] - d_a[i]) = beta e_c dx (metres) to the solve's tolerance, and the
    grains then move out of the heavy cells in G2P, which gives them the velocities it gives
    without the displacement."""
    sim = block(tmp_path, kind="granular")
    p = sim.state.particles
    a = p.to_numpy()
    inner = np.all((a["x"] > 0.08) & (a["x"] < 0.17), axis=1)
    a["mass"][inner] *= 2.0
    a["v"][:] = [0.1, -0.2, 0.3]
    p.from_numpy(a)
    box = label_and_count(sim, 2e-3)
    grid = sim.state.grid
    sim.density.displace_grains(sim.pressure, grid, box)
    d = [grid.u_next[axis].to_numpy() for axis in range(3)]
    div = (d[0][1:] - d[0][:-1]) + (d[1][:, 1:] - d[1][:, :-1]) + (d[2][:, :, 1:] - d[2][:, :, :-1])
    e = np.minimum(sim.density.fraction.to_numpy() - 1.0, density.LIMIT)
    e = np.where(e > 0, np.maximum(e - density.OVER_BAND, 0), np.minimum(e + density.UNDER_BAND, 0))
    expected = sim.density.granular_strength * sim.dx * e
    cells = interior_cells(grid.label.to_numpy())
    assert (expected[cells] > 0.1 * sim.dx).sum() >= 8  # the heavy cells ask for a real spreading
    np.testing.assert_allclose(div[cells], expected[cells], atol=density.DISPLACEMENT_TOLERANCE * expected.max())

    sim.granular.g2p(p, grid, sim.transfer)  # G2P alone: the velocities it gives
    plain = p.to_numpy()
    p.from_numpy(a)
    sim.granular.g2p(p, grid, sim.transfer, displace=True)
    b = p.to_numpy()
    centre = a["x"][inner].mean(axis=0)
    outward = np.einsum("ij,ij->i", b["x"][inner] - a["x"][inner], a["x"][inner] - centre)
    assert outward.mean() > 0 and np.abs(b["x"] - a["x"]).max() < density.LIMIT * sim.dx
    assert np.array_equal(plain["x"], a["x"]) and np.array_equal(b["v"], plain["v"])


def test_a_rigid_group_is_not_pushed_apart(tmp_path):
    """A cohesive sand block, twice over-full, resting on the floor: below its yield stress it
    moves as one rigid group, which the correction leaves alone; the same block as a liquid
    spreads out (its particles' spread grows)."""
    keys = 'friction_angle = 35.0\ncohesion = 20000.0'
    spreads = {}
    for kind in ("granular", "liquid"):
        sim = block(tmp_path / kind, kind=kind, gravity="[0.0, 0.0, -9.81]", side=0.2,
                    material_keys=keys if kind == "granular" else "")
        p = sim.state.particles
        a = p.to_numpy()
        a["mass"] *= 2.0
        p.from_numpy(a)
        start = a["x"].copy()
        for _ in range(6):
            sim.advance_frame()
        moved = np.linalg.norm(sim.state.particles.to_numpy()["x"] - start, axis=1)
        spreads[kind] = moved
    assert np.percentile(spreads["granular"], 99) < 0.25 * sim.dx
    assert np.percentile(spreads["liquid"], 50) > 0.5 * sim.dx


@pytest.mark.parametrize("kind", ["granular", "liquid"])
def test_a_poured_tap_keeps_its_volume(tmp_path, kind):
    """Issue 21: sand or water poured from a tap for 1 s into a 0.6 m box at 32 cells and left
    for 1 s: the 95th percentile of particles per occupied cell at most twice the seeded 8;
    the grains' occupied volume (their surface mesh's) within 10 % and the water's surface
    mesh within 5 % of mass / density, with the scene's default corrections. Without them:
    22 grains a cell and -38 % for sand, +25 % for water (docs/pressure.md)."""
    run = volume.tap(tmp_path, kind)
    tolerance = volume.GRANULAR_VOLUME_TOLERANCE if kind == "granular" else volume.LIQUID_VOLUME_TOLERANCE
    assert run.crowding[-1] <= volume.CROWDING_TOLERANCE * run.seeded
    assert abs(run.volume_error[-1]) <= tolerance, run.summary()


# The dam break's surge front (99.9th percentile of x, m) at frames 5 and 9 (it reaches the far
# wall by frame 13) on main before issue 21 (fe1d3ab, the CPU backend), and how far it may move
# (the target).
DAM_FRONT = {5: 0.804, 9: 1.391}
FRONT_TOLERANCE = 0.05
DAM_VOLUME_TOLERANCE = 0.03


@pytest.fixture(scope="module")
def dam(taichi_cpu):
    """scenes/dam_break.toml over its whole bake (48 frames), measured every 4th frame and its
    front every frame."""
    return volume.dam_break(SCENES, every=4, front_every=1)


def test_the_dam_break_keeps_its_front(dam):
    """The surge front within 5 % of the solver's without the correction."""
    fronts = dict(zip(dam.front_frames, dam.fronts))
    for frame, reference in DAM_FRONT.items():
        assert abs(fronts[frame] / reference - 1.0) <= FRONT_TOLERANCE, (frame, fronts[frame])


def test_the_dam_break_keeps_its_volume(dam):
    """The surface mesh's volume within 3 % of mass / density every 4th frame (at the default
    refinement 3; at 2 the mesh of its splash sheets loses up to 3.5 %, docs/pressure.md)."""
    assert np.abs(dam.volume_error).max() <= DAM_VOLUME_TOLERANCE, dam.summary()


def test_the_key_is_checked(tmp_path):
    """solver.density_correction outside [0, 1]: one error naming the file, the key and the range."""
    sim_text = BLOCK.format(kind="liquid", gravity="[0.0, 0.0, 0.0]", correction=1.5, side=0.25, material_keys="")
    path = tmp_path / "bad.toml"
    path.write_text(sim_text)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    text = str(info.value)
    assert "bad.toml" in text and "density_correction" in text and "1" in text and "0" in text
    off = make_scene(tmp_path, sim_text.replace("1.5", "0"), "off.toml")
    assert Simulation(off).density is None
    sand = make_scene(tmp_path, sim_text.replace("1.5", "1").replace('"liquid"', '"granular"').replace(
        "granular_density_correction = 1", "granular_density_correction = 0"), "sand.toml")
    assert Simulation(sand).density is None  # nothing it would act on: dry grains, their correction off
