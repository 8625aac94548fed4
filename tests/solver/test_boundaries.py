"""Colliders, emitters and frictional walls: moving and mesh SDFs, inflow, Eq. 22."""

import shutil
import textwrap

import numpy as np
import pytest
from support import CUBE_OBJ, make_scene

from simcore.solver.simulation import Simulation

pytestmark = pytest.mark.usefixtures("taichi_cpu")

BASE = """
[scene]
name = "boundaries"
fps = 24
frames = 48
gravity = {gravity}

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 1.0, 1.0]
resolution = {resolution}
wall_friction = {wall_friction}

[materials.water]
kind = "liquid"
"""


def scene(tmp_path, body: str, wall_friction: float = 0.0, name: str = "scene.toml",
          gravity: str = "[0.0, 0.0, -9.81]", resolution: int = 16):
    """BASE followed by ``body``: the water's emitters and the colliders."""
    text = BASE.format(wall_friction=wall_friction, gravity=gravity, resolution=resolution)
    return make_scene(tmp_path, text + textwrap.dedent(body), name)


def box_sdf(points, center, half):
    d = np.abs(points - np.asarray(center)) - np.asarray(half)
    return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(axis=1), 0)


def test_moving_sphere_pushes_water_and_stays_empty(tmp_path):
    """A keyframed sphere sweeps through a pool: no particle is ever inside it, and the
    water just ahead of it is pushed along (its velocity enters the boundary condition)."""
    sim = Simulation(scene(tmp_path, """
        [[emitters]]
        material = "water"
        shape = "box"
        min = [0.0, 0.0, 0.0]
        max = [1.0, 1.0, 0.5]

        [[colliders]]
        shape = "sphere"
        center = [0.0, 0.0, 0.0]
        radius = 0.15
        [[colliders.keyframes]]
        frame = 1
        location = [0.2, 0.5, 0.3]
        [[colliders.keyframes]]
        frame = 13
        location = [0.8, 0.5, 0.3]
        """))
    dx = sim.dx
    for frame in range(2, 14):
        sim.advance_frame()
        a = sim.particle_arrays()
        center = np.array([0.2 + 0.6 * (frame - 1) / 12, 0.5, 0.3])
        assert np.linalg.norm(a["position"] - center, axis=1).min() > 0.15 - 0.05 * dx
        if frame == 7:  # the sphere moves at 0.6 m / 0.5 s = 1.2 m/s
            r = a["position"] - center
            ahead = ((r[:, 0] > 0.15) & (r[:, 0] < 0.15 + 2 * dx)
                     & (np.abs(r[:, 1]) < 0.1) & (np.abs(r[:, 2]) < 0.1))
            assert ahead.sum() > 10
            assert a["velocity"][ahead, 0].mean() > 0.4


def test_mesh_collider_through_openvdb(tmp_path):
    """A mesh cube (OBJ, made a level set by OpenVDB) placed, scaled and rotated in the
    water's way: the water never enters it."""
    shutil.copy(CUBE_OBJ, tmp_path / "cube.obj")
    sim = Simulation(scene(tmp_path, """
        [[emitters]]
        material = "water"
        shape = "box"
        min = [0.0, 0.0, 0.5]
        max = [1.0, 1.0, 0.8]

        [[colliders]]
        shape = "mesh"
        path = "cube.obj"
        location = [0.5, 0.5, 0.2]
        rotation_euler = [0.0, 0.0, 0.7853981634]
        scale = [0.4, 0.4, 0.4]
        """))
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    for _ in range(12):
        sim.advance_frame()
        x = sim.particle_arrays()["position"]
        local = (x - [0.5, 0.5, 0.2]) @ rot  # into the cube's frame (R^T x)
        depth = box_sdf(local, [0, 0, 0], [0.2, 0.2, 0.2])
        # Within a cell of an edge, two faces' distances are both small: there trilinear
        # interpolation of the level set (voxel h = dx / 2) rounds the convex edge by up to
        # h / 4, so the particles the solver keeps outside its level set may be that deep in
        # the exact cube; on the faces the allowance stays a tenth of a cell.
        near_edge = np.sort(0.2 - np.abs(local), axis=1)[:, 1] < sim.dx
        assert depth[~near_edge].min() > -0.1 * sim.dx
        assert depth[near_edge].min() > -0.25 * (sim.dx / 2)
    # The water came down around the cube and rests on the floor beside it.
    assert x[:, 2].min() < 0.1


def test_mesh_emitter_fills_its_volume(tmp_path):
    """A mesh emitter fills its inside: particles * (dx^3 / ppc) is the mesh's volume."""
    shutil.copy(CUBE_OBJ, tmp_path / "cube.obj")
    sim = Simulation(scene(tmp_path, """
        [[emitters]]
        material = "water"
        shape = "mesh"
        path = "cube.obj"
        location = [0.5, 0.5, 0.5]
        scale = [0.5, 0.3, 0.4]
        """))
    a = sim.particle_arrays()
    volume = len(a["id"]) * sim.dx**3 / 8
    assert volume == pytest.approx(0.5 * 0.3 * 0.4, rel=0.05)
    local = a["position"] - 0.5
    assert box_sdf(local, [0, 0, 0], [0.25, 0.15, 0.2]).max() < 1e-6
    assert a["mass"].sum() == pytest.approx(1000.0 * 0.5 * 0.3 * 0.4, rel=0.05)


def test_continuous_inflow_rate_and_stop(tmp_path):
    """Without gravity, an inflow at 1 m/s through a 0.25 x 0.25 m box adds ppc |v| A / dx^3
    particles per second while it is active (frames 1-12), and none after."""
    sim = Simulation(scene(tmp_path, gravity="[0.0, 0.0, 0.0]", body="""
        [[emitters]]
        material = "water"
        shape = "box"
        min = [0.0, 0.375, 0.375]
        max = [0.125, 0.625, 0.625]
        velocity = [1.0, 0.0, 0.0]
        start_frame = 1
        end_frame = 12
        """, name="inflow.toml"))
    dx = sim.dx
    n0 = sim.state.particles.n
    for _ in range(11):  # to frame 12: 11/24 s of inflow
        sim.advance_frame()
    n12 = sim.state.particles.n
    rate = (n12 - n0) / (11 / 24)
    expected = 8 * 1.0 * 0.25 * 0.25 / dx**3
    print(f"inflow: {rate:.0f} particles/s, expected {expected:.0f}")
    assert rate == pytest.approx(expected, rel=0.15)
    for _ in range(6):
        sim.advance_frame()
    assert sim.state.particles.n == n12
    ids = sim.particle_arrays()["id"]
    assert len(np.unique(ids)) == len(ids)  # ids stay unique as the arrays grow


def bottom_layer_speed(tmp_path, mu: float) -> float:
    sim = Simulation(scene(tmp_path, """
        [[emitters]]
        material = "water"
        shape = "box"
        min = [0.0, 0.0, 0.0]
        max = [0.4, 1.0, 0.125]
        velocity = [1.0, 0.0, 0.0]
        """, wall_friction=mu, name=f"slab_{mu}.toml"))
    for _ in range(6):  # 0.25 s
        sim.advance_frame()
    a = sim.particle_arrays()
    bottom = a["position"][:, 2] < 1.0 * sim.dx
    return float(a["velocity"][bottom, 0].mean())


def test_liquid_slides_freely_on_frictional_walls(tmp_path):
    """The frictional condition (Eq. 22) is the granular phase's (paper §6.2); a liquid
    slides along a wall as freely with mu = 1 as with mu = 0 (the granular side is in
    test_granular.py)."""
    free = bottom_layer_speed(tmp_path, 0.0)
    rough = bottom_layer_speed(tmp_path, 1.0)
    assert free > 0.9  # a free-slip wall: the floor itself adds no drag
    assert rough == pytest.approx(free, rel=0.02)


def test_overlapping_fills_never_double_the_material(tmp_path):
    """A second emitter over material that is already there only fills free sub-cells."""
    box = """
        [[emitters]]
        material = "water"
        shape = "box"
        min = [0.25, 0.25, 0.25]
        max = [0.75, 0.75, 0.75]
        """
    one = Simulation(scene(tmp_path, box, name="one.toml")).state.particles.n
    two = Simulation(scene(tmp_path, box + box.replace("0.75", "0.5"), name="two.toml")).state.particles.n
    assert one == 8 * 8**3  # 8 cells of 1/16 m per axis, 8 particles each
    assert two == one


def test_small_grid_bakes(tmp_path):
    """The coarsest grid the scene format allows (4 cells a side) still gets a working
    multigrid and keeps still water still."""
    sim = Simulation(scene(tmp_path, """
        [[emitters]]
        material = "water"
        shape = "box"
        min = [0.0, 0.0, 0.0]
        max = [1.0, 1.0, 0.5]
        """, name="small.toml", resolution=4))
    for _ in range(3):
        stats = sim.advance_frame()
    assert stats.max_speed < 0.5


def test_moving_emitter_seeds_along_its_path_with_its_motion_and_moisture(tmp_path):
    """Without gravity, a small inflow keyframed from x = 0.1 to x = 0.9 over frames 1-13
    (1.6 m/s) seeds where it is; its particles carry the emitter's velocity plus its motion
    (so, weightless, they travel along with it), and the emitter's moisture."""
    sim = Simulation(scene(tmp_path, gravity="[0.0, 0.0, 0.0]", body="""
        [[emitters]]
        material = "water"
        moisture = 0.75
        shape = "box"
        min = [-0.0625, 0.4375, 0.4375]
        max = [0.0625, 0.5625, 0.5625]
        velocity = [0.0, 0.0, -0.5]
        start_frame = 1
        end_frame = 12
        [[emitters.keyframes]]
        frame = 1
        location = [0.1, 0.0, 0.0]
        [[emitters.keyframes]]
        frame = 13
        location = [0.9, 0.0, 0.0]
        """, name="moving.toml"))
    first = sim.particle_arrays()["position"]
    assert np.all(np.abs(first[:, 0] - 0.1) <= 0.0625 + 1e-6)  # seeded where it starts
    for _ in range(6):
        sim.advance_frame()
    a = sim.particle_arrays()
    np.testing.assert_allclose(a["moisture"], 0.75)
    centre = 0.1 + 0.8 * 6 / 12  # the emitter at frame 7
    newest = a["id"] >= np.sort(a["id"])[-50]  # the last ones seeded: inside the emitter
    assert np.all(np.abs(a["position"][newest, 0] - centre) <= 0.0625 + 0.05)
    v = a["velocity"].mean(axis=0)
    assert v[0] == pytest.approx(0.8 / (12 / 24), rel=0.1) and v[2] == pytest.approx(-0.5, abs=0.1)


def reference_extrapolation(label: np.ndarray, u: list[np.ndarray], box) -> list[np.ndarray]:
    """boundary.extrapolate_velocity's rule in numpy: every face of the box's cells that is
    not next to a FLUID cell takes the mean of its face neighbours that are (if any)."""
    from simcore.solver.state import FLUID, NEIGHBOURS, SOLID

    n = label.shape
    out = [v.copy() for v in u]
    for a in range(3):
        e = np.eye(3, dtype=int)[a]

        def next_to_fluid(I):
            lo = label[tuple(I - e)] if I[a] - 1 >= 0 else SOLID
            hi = label[tuple(I)] if I[a] < n[a] else SOLID
            return FLUID in (lo, hi)

        ranges = [range(box[b], box[3 + b] + e[b]) for b in range(3)]
        for I in np.ndindex(*[len(r) for r in ranges]):
            I = np.array([ranges[b][I[b]] for b in range(3)])
            if next_to_fluid(I):
                continue
            values = [u[a][tuple(J)] for J in (I + np.array(d) for d in NEIGHBOURS)
                      if np.all(J >= 0) and np.all(J < u[a].shape) and next_to_fluid(J)]
            if values:
                out[a][tuple(I)] = np.mean(values, dtype=np.float32)
    return out


def test_extrapolation_matches_its_rule_on_scattered_fluid():
    """Scattered FLUID cells (columns with gaps, solids, cells at the walls): the
    extrapolation, which visits only the faces a FLUID cell can reach in each column,
    changes exactly the faces its rule says and to the same values."""
    from simcore.solver import boundary
    from simcore.solver.state import FLUID, SOLID, MacGrid

    rng = np.random.default_rng(11)
    shape = (12, 10, 14)
    label = np.zeros(shape, np.int8)
    label[rng.random(shape) < 0.06] = FLUID
    label[2:5, 3:6, 0:4] = FLUID  # a pool in a corner column block
    label[rng.random(shape) < 0.05] = SOLID
    grid = MacGrid(shape, (0.0, 0.0, 0.0), 0.1)
    grid.solid_phi.from_numpy(np.where(label == SOLID, -1.0, 1.0).astype(np.float32))
    grid.particle_count.from_numpy((label == FLUID).astype(np.int32))
    box = boundary.classify_cells(grid)
    np.testing.assert_array_equal(grid.label.to_numpy(), label)
    u = [rng.normal(size=f.shape).astype(np.float32) for f in grid.u]
    for a in range(3):
        grid.u[a].from_numpy(u[a])
    boundary.extrapolate_velocity(grid, box)
    expected = reference_extrapolation(label, u, box)
    changed = 0
    for a in range(3):
        got = grid.u[a].to_numpy()
        np.testing.assert_allclose(got, expected[a], rtol=1e-6, atol=1e-6)
        changed += int((expected[a] != u[a]).sum())
    assert changed > 500
