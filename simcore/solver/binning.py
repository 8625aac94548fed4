"""Particle binning: a counting sort of particles by grid cell.

After ``bin_particles``: ``grid.particle_count[c]`` particles lie in cell ``c``; their indices
are ``particles.sorted[grid.cell_start[c] : grid.cell_start[c] + particle_count[c]]``
(``c`` flattened in C order), in the order of their ids. P2G uses this to scatter without
atomics (transfer.py).

The order within a cell is the ids' and not the order in which the threads counted the
particles in, so every sum that runs over a cell's particles (P2G, the rigid groups' moments,
the density correction, the transitions' means) adds them in the same order in every bake and
after a resume, whatever the particles' order in memory (docs/reliability.md, *Repeatable
bakes*).

``sort_particles`` goes one step further when the particles have drifted out of that order:
it moves the particles themselves into it (``sorted`` becomes the identity), so that P2G
reads particle memory in runs rather than scattered.
"""

import numpy as np
import taichi as ti

from simcore.solver.launch import kernel
from simcore.solver.state import GRID, PARTICLES, Particles, grown_box


@ti.func
def cell_of(grid: ti.template(), x):
    """The cell holding x, clamped to the grid."""
    c = ti.floor((x - grid.origin) / grid.dx, ti.i32)
    return ti.min(ti.max(c, 0), ti.Vector(grid.label.shape) - 1)


@ti.func
def flat(grid: ti.template(), c) -> ti.i32:
    n = grid.label.shape
    return (c[0] * n[1] + c[1]) * n[2] + c[2]


@ti.func
def unflat(shape, f: ti.i32):
    """The cell of flat (C order) index f: the inverse of ``flat``."""
    return ti.Vector([f // (shape[1] * shape[2]), (f // shape[2]) % shape[1], f % shape[2]])


@kernel
def count_particles(particles: PARTICLES.type, grid: GRID.type):
    """grid.particle_count per cell; particles.slot = each particle's rank in its cell."""
    n = grid.particle_count.shape
    for i, j in ti.ndrange(n[0], n[1]):
        for k in range(n[2]):
            grid.particle_count[i, j, k] = 0
    for p in range(particles.count[None]):
        cell = cell_of(grid, particles.x[p])
        particles.slot[p] = ti.atomic_add(grid.particle_count[cell], 1)


@kernel
def _prefix_sum(grid: GRID.type):
    """cell_start = exclusive prefix sum of the counts, and particle_box = the bounds of the
    cells that hold particles (empty: lo > hi). Serial: a few ns per cell."""
    n = grid.label.shape
    lo, hi = ti.Vector([n[0], n[1], n[2]]), ti.Vector([0, 0, 0])
    total = 0
    ti.loop_config(serialize=True)
    for i in range(grid.cell_start.shape[0] - 1):
        c = unflat(n, i)
        grid.cell_start[i] = total
        count = grid.particle_count[c]
        total += count
        if count > 0:
            lo = ti.min(lo, c)
            hi = ti.max(hi, c + 1)
    grid.cell_start[grid.cell_start.shape[0] - 1] = total
    grid.particle_box[None] = ti.Vector([lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]])


@kernel
def _scatter(particles: PARTICLES.type, grid: GRID.type):
    """sorted[cell_start[c] + slot[p]] = p, then each cell's run sorted by id."""
    for p in range(particles.count[None]):
        cell = cell_of(grid, particles.x[p])
        particles.sorted[grid.cell_start[flat(grid, cell)] + particles.slot[p]] = p
    for c in range(grid.cell_start.shape[0] - 1):
        sort_run_by_id(particles, grid.cell_start[c], grid.cell_start[c + 1])


@ti.func
def sort_run_by_id(particles: ti.template(), lo, hi):
    """Insertion sort of sorted[lo:hi] by particle id: a cell holds a few particles (8 seeded,
    rarely over 30), and the atomic count leaves them nearly in order when the particles lie
    in memory sorted (sort_particles), so this is a few compares a particle."""
    for q in range(lo + 1, hi):
        p = particles.sorted[q]
        key = particles.id[p]
        r = q
        while r > lo and particles.id[particles.sorted[r - 1]] > key:
            particles.sorted[r] = particles.sorted[r - 1]
            r -= 1
        particles.sorted[r] = p


def bin_particles(particles, grid) -> None:
    count_particles(particles, grid)
    _prefix_sum(grid)
    _scatter(particles, grid)


def occupied_box(grid, pad: int) -> tuple[int, ...]:
    """The cells that held particles at the last binning, grown by ``pad`` cells and clipped
    to the grid (lo xyz, hi xyz; hi = lo when there were none)."""
    return grown_box(grid.particle_box.to_numpy(), pad, grid.shape)


# -- physical sort ----------------------------------------------------------------------------
# Every 32-bit channel of a particle (each entry of Particles.LAYOUT, component by component):
# (array name, component index; () for a scalar array, whether it holds floats).
CHANNELS = tuple((name, index, dtype == np.float32) for name, (shape, dtype) in Particles.LAYOUT.items()
                 for index in ([()] if shape == () else
                               [(i,) for i in range(shape[0])] if len(shape) == 1 else
                               [(i, j) for i in range(shape[0]) for j in range(shape[1])]))
# The scratch the permutation goes through, three channels at a time: per-particle i32 arrays
# that hold nothing between the phases that use them (``slot`` only serves the binning above,
# ``hole`` and ``mover`` only Particles.remove_flagged), so the sort costs no memory.
SCRATCH = ("slot", "hole", "mover")
# Sort when more than this fraction of the runs of ``sorted`` break, a run breaking where
# sorted[k + 1] - sorted[k] is not within 1 .. SORT_NEAR: the next particle of the cell order
# does not follow the last one closely in memory. A few substeps of motion after the last sort.
SORT_WHEN_BROKEN = 0.25
SORT_NEAR = 64  # rows: 64 particles of the largest channel (c, 36 B) are 2.3 KB, in L1 together


@ti.func
def channel_bits(field: ti.template(), index: ti.template(), is_float: ti.template(), p) -> ti.i32:
    """Channel ``index`` of ``field[p]`` as 32 raw bits (a float's bits, an integer widened)."""
    bits = 0
    if ti.static(len(index) == 0):
        bits = _to_bits(field[p], is_float)
    elif ti.static(len(index) == 1):
        bits = _to_bits(field[p][index[0]], is_float)
    else:
        bits = _to_bits(field[p][index[0], index[1]], is_float)
    return bits


@ti.func
def _to_bits(value, is_float: ti.template()) -> ti.i32:
    bits = 0
    if ti.static(is_float):
        bits = ti.bit_cast(value, ti.i32)
    else:
        bits = ti.cast(value, ti.i32)
    return bits


@ti.func
def set_channel_bits(field: ti.template(), index: ti.template(), is_float: ti.template(), p, bits: ti.i32):
    """The inverse of ``channel_bits``: ``field[p]``'s channel ``index`` = ``bits`` (an
    integer channel takes the array's own type on assignment)."""
    if ti.static(is_float):
        value = ti.bit_cast(bits, ti.f32)
        if ti.static(len(index) == 0):
            field[p] = value
        elif ti.static(len(index) == 1):
            field[p][index[0]] = value
        else:
            field[p][index[0], index[1]] = value
    else:
        field[p] = bits


@kernel
def _broken_runs(particles: PARTICLES.type, near: ti.i32) -> ti.i32:
    """How many k have sorted[k + 1] - sorted[k] outside 1 .. near."""
    breaks = 0
    for k in range(particles.count[None] - 1):
        step = particles.sorted[k + 1] - particles.sorted[k]
        if step < 1 or step > near:
            breaks += 1
    return breaks


@ti.func
def gather_channels(particles: ti.template(), first: ti.template(), k):
    """Scratch row k = channels ``first .. first + 2`` of CHANNELS of particle ``sorted[k]``."""
    p = particles.sorted[k]
    for s in ti.static(range(len(SCRATCH))):
        if ti.static(first + s < len(CHANNELS)):
            name, index, is_float = ti.static(CHANNELS[first + s])
            scratch = ti.static(getattr(particles, SCRATCH[s]))
            scratch[k] = channel_bits(ti.static(getattr(particles, name)), index, is_float, p)


@ti.func
def store_channels(particles: ti.template(), first: ti.template(), k):
    """Channels ``first .. first + 2`` of particle k = scratch row k."""
    for s in ti.static(range(len(SCRATCH))):
        if ti.static(first + s < len(CHANNELS)):
            name, index, is_float = ti.static(CHANNELS[first + s])
            scratch = ti.static(getattr(particles, SCRATCH[s]))
            set_channel_bits(ti.static(getattr(particles, name)), index, is_float, k, scratch[k])


@kernel
def _permute(particles: PARTICLES.type):
    """Particle k takes the values of particle ``sorted[k]``, every channel, three at a time
    through the scratch arrays (one launch); then ``sorted`` is the identity. Each loop stores
    the group of channels the loop before gathered and gathers the next group: its iteration
    k writes row k of the one and reads rows ``sorted[k]`` of the other, so no iteration
    reads what another writes, and the groups take one loop each, not two."""
    groups = ti.static(tuple(range(0, len(CHANNELS), len(SCRATCH))))
    for g in ti.static(range(len(groups) + 1)):
        for k in range(particles.count[None]):
            if ti.static(g > 0):
                store_channels(particles, groups[g - 1], k)
            if ti.static(g < len(groups)):
                gather_channels(particles, groups[g], k)
            else:
                particles.sorted[k] = k


def sort_particles(particles, grid, when_broken: float = SORT_WHEN_BROKEN, near: int = SORT_NEAR) -> bool:
    """Bin the particles (``bin_particles``) and, when more than ``when_broken`` of the runs
    of ``sorted`` are broken (a step outside 1 .. ``near``), move them into the binned order:
    particle ``k`` becomes the old ``sorted[k]``, every field of Particles.LAYOUT with it; the
    particles of cell c are then ``cell_start[c] .. cell_start[c] + particle_count[c] - 1``
    and ``sorted`` is the identity.
    Moving overwrites ``slot``, ``hole`` and ``mover``; ``flag`` is left as it is (it only
    carries a fate within one call of the transitions). Returns whether the particles moved."""
    bin_particles(particles, grid)
    n = particles.n
    if n < 2 or _broken_runs(particles, near) <= when_broken * n:
        return False
    _permute(particles)
    return True
