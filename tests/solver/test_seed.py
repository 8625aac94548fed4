"""The scene's ``[scene] seed`` (docs/reliability.md, "The seed"), on Taichi's CPU backend.

Every random choice of a bake derives from it: the emitters' jitter (emitters.py, numpy's
generator keyed by the seed, the emitter, and its frame or substep) and the transitions'
pieces (transitions.scattered_in_ball, a PCG hash of the grain or cell, the piece and the
seed). One seed gives the same particles every time; another seed another sample of the same
scene (the same particles per emitter, the same mass, elsewhere in their sub-cells); seed 0
is the sample of the bakes from before scenes had a seed; and no seed compiles a kernel.
"""

import numpy as np
import pytest
import taichi as ti
from support import THROWN_POWDER, make_scene

from simcore.geometry.shapes import local_sdf
from simcore.solver.launch import COMPILES, kernel
from simcore.solver.phases import transitions
from simcore.solver.simulation import Simulation
from simcore.solver.state import DUST, array

pytestmark = pytest.mark.usefixtures("taichi_cpu")

# Two emitters of two materials, each box on the sub-cells of its seeding lattice (dx = 0.05 m,
# 8 particles a cell: sub-cells of 0.025 m), so every jittered point lands inside the box
# whatever the seed: an emitter's count does not depend on the jitter.
EMITTERS = """
[scene]
frames = 2
seed = {seed}
[domain]
min = [0.0, 0.0, 0.0]
max = [0.6, 0.6, 0.6]
resolution = 12
[materials.water]
kind = "liquid"
[materials.sand]
preset = "dry_sand"
[[emitters]]
material = "water"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.2, 0.3, 0.15]
[[emitters]]
material = "sand"
shape = "box"
min = [0.35, 0.3, 0.1]
max = [0.55, 0.5, 0.3]
[[emitters]]
material = "water"
shape = "box"
min = [0.3, 0.05, 0.4]
max = [0.4, 0.15, 0.5]
velocity = [0.0, 0.0, -1.0]
end_frame = 2
"""


def emitted(tmp_path, seed: int) -> tuple[Simulation, dict]:
    """A Simulation of EMITTERS at ``seed`` (its first frame's fill done) and its particles."""
    sim = Simulation(make_scene(tmp_path, EMITTERS, f"seed_{seed}.toml", seed=seed))
    return sim, sim.state.particles.to_numpy()


def test_one_seed_gives_the_same_particles_another_the_same_counts_and_masses_elsewhere(tmp_path):
    """Two Simulations at seed 5 seed the same particles bit for bit (positions, masses and
    ids); seed 6 seeds as many particles of each material, of the same masses, but each
    elsewhere in its sub-cell. An inflow's refills follow the seed as well."""
    _, a = emitted(tmp_path, 5)
    _, again = emitted(tmp_path, 5)
    sim, other = emitted(tmp_path, 6)
    assert len(a["x"]) == 1152  # (72 + 64 + 8) cells, 8 particles each
    for name in ("x", "mass", "id", "material", "phase"):
        np.testing.assert_array_equal(a[name], again[name])
    for material in (0, 1):
        mine, theirs = a["material"] == material, other["material"] == material
        assert np.count_nonzero(mine) == np.count_nonzero(theirs) >= 512
        assert a["mass"][mine].sum(dtype=np.float64) == other["mass"][theirs].sum(dtype=np.float64)
    # The same sub-cells filled: sorted by sub-cell, the points differ within it (sub-cell 0.025 m).
    sub = sim.emitters[0].sub_h

    def by_sub_cell(x):
        return x[np.lexsort(np.floor(x / sub).T)]

    moved = np.abs(by_sub_cell(a["x"]) - by_sub_cell(other["x"]))
    assert moved.max() < sub and np.median(moved) > 0.1 * sub
    inflow = sim.emitters[2]
    np.testing.assert_array_equal(inflow.candidates((1, 3), 6), inflow.candidates((1, 3), 6))
    assert not np.array_equal(inflow.candidates((1, 3), 6), inflow.candidates((1, 3), 7))
    assert len(inflow.candidates((1, 3), 6)) == len(inflow.candidates((1, 3), 7))


def test_seed_0_seeds_what_the_bakes_before_the_seed_did(tmp_path):
    """The jitter at seed 0 is that of the key the emitters used before scenes had a seed:
    numpy's generator seeded with [emitter, 0 (a fill), frame]."""
    sim, _ = emitted(tmp_path, 0)
    for source in sim.emitters:
        before = source.lattice.jittered(np.random.default_rng([source.index, 0, 1]))
        q = before @ source.to_local[:3, :3].T + source.to_local[:3, 3]
        inside = before[local_sdf(source.emitter.shape, q) < 0]
        np.testing.assert_array_equal(source.candidates((0, 1), 0), inside.astype(np.float32))


# -- the transitions' pieces --------------------------------------------------------------------
# Powder thrown into a corner (support.THROWN_POWDER): its fast grains fragment in the first substep.
POWDER = THROWN_POWDER.replace("[scene]\n", "[scene]\nseed = {seed}\n", 1)


def first_pieces(tmp_path, seed: int, grains: dict) -> tuple[dict, int]:
    """The dust particles right after the first break-up that fragments, in a Simulation of
    POWDER at ``seed`` whose particles are replaced by ``grains`` (so that only the pieces'
    scattering may differ), and the kernels compiled meanwhile."""
    sim = Simulation(make_scene(tmp_path, POWDER, f"powder_{seed}.toml", seed=seed))
    sim.state.particles.from_numpy(grains)
    tr, pieces = sim.transitions, []
    original = tr.break_up

    def break_up(*args):
        original(*args)
        if tr.masses["fragmented"] > 0.0 and not pieces:
            pieces.append(sim.state.particles.to_numpy())

    tr.break_up = break_up
    before = COMPILES.kernels
    while not pieces:
        sim.advance_frame()
    dust = pieces[0]["phase"] == DUST
    return {name: values[dust] for name, values in pieces[0].items()}, COMPILES.kernels - before


def split(dust: dict, grains: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fragmented grains' positions by id (they keep theirs), their new pieces' positions
    and masses sorted by position (their slots and ids follow thread timing)."""
    parent = dust["id"] < grains
    order = np.argsort(dust["id"][parent])
    x = dust["x"][~parent]
    by_position = np.lexsort(x.T)
    return dust["x"][parent][order], x[by_position], dust["mass"][~parent][by_position]


def test_the_transitions_pieces_move_with_the_seed_and_no_seed_compiles_a_kernel(tmp_path):
    """From the same grains (seed 0's fill), the first fragmentation at seed 0 twice scatters
    its pieces to the same places, bit for bit; at seed 9 it fragments the same grains (they
    stay where they were) into as many pieces of the same masses, every piece elsewhere, and
    compiles no kernel."""
    grains = Simulation(make_scene(tmp_path, POWDER, "grains.toml", seed=0)).state.particles.to_numpy()
    n = len(grains["x"])
    runs = [first_pieces(tmp_path, seed, grains) for seed in (0, 0, 9)]
    zero, again, nine = (split(dust, n) for dust, _ in runs)
    compiled = runs[2][1]  # after the same scene at seed 0
    parents, pieces, masses = zero
    assert len(parents) > 10 and len(pieces) >= len(parents)
    for a, b in zip(zero, again):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(nine[0], parents)
    assert len(nine[1]) == len(pieces)
    np.testing.assert_array_equal(np.sort(nine[2]), np.sort(masses))
    seen = {row.tobytes() for row in pieces}
    assert not any(row.tobytes() in seen for row in nine[1])
    assert compiled == 0


@kernel
def _scatter(out: array(dtype=ti.f32, ndim=2), seed: ti.u32):
    for i in range(out.shape[0]):
        d = transitions.scattered_in_ball(1.0, 1000 + i, i % 7, i % 3, seed)
        for q in ti.static(range(3)):
            out[i, q] = d[q]


def pcg_hash(x):
    """Jarzynski & Olano's PCG hash (JCGT 9(3), 2020) in numpy's uint32."""
    state = x * np.uint32(747796405) + np.uint32(2891336453)
    word = ((state >> ((state >> np.uint32(28)) + np.uint32(4))) ^ state) * np.uint32(277803737)
    return (word >> np.uint32(22)) ^ word


def reference_scatter(n: int, seed: int) -> np.ndarray:
    """scattered_in_ball's points for _scatter's keys: the hash of the keys, xor the seed, then
    rejection from the cube [-1, 1)^3, three hashes a try, in float32."""
    i = np.arange(n, dtype=np.uint32)
    h = pcg_hash((np.uint32(1000) + i) ^ pcg_hash(i % np.uint32(7) ^ pcg_hash(i % np.uint32(3)))) ^ np.uint32(seed)
    out = np.empty((n, 3), np.float32)
    one, two = np.float32(1.0), np.float32(2.0)
    for k in range(n):
        d, word = np.ones(3, np.float32), h[k]
        while d[0] * d[0] + d[1] * d[1] + d[2] * d[2] > one:
            for q in range(3):
                word = pcg_hash(word)
                d[q] = two * np.float32(word >> np.uint32(8)) / np.float32(16777216.0) - one
        out[k] = d
    return out


def test_scattered_in_ball_is_the_pcg_hash_of_the_keys_xor_the_seed():
    """The pieces' offsets against a numpy PCG hash: at seed 0 they are the keys' hash alone
    (what they were before scenes had a seed); at seed 12345 every one is another point; all
    lie in the unit ball."""
    n = 512
    out = {}
    with np.errstate(over="ignore"):
        for seed in (0, 12345):
            out[seed] = np.zeros((n, 3), np.float32)
            _scatter(out[seed], seed)
            np.testing.assert_array_equal(out[seed], reference_scatter(n, seed))
            assert (np.linalg.norm(out[seed], axis=1) <= 1.0 + 1e-6).all()
    assert (out[0] != out[12345]).any(axis=1).all()
