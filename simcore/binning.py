"""Particle binning: a counting sort of particles by grid cell.

After ``bin_particles``: ``grid.particle_count[c]`` particles lie in cell ``c``; their indices
are ``particles.sorted[grid.cell_start[c] : grid.cell_start[c] + particle_count[c]]``
(``c`` flattened in C order). P2G uses this to scatter without atomics (transfer.py).
"""

import taichi as ti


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


@ti.kernel
def count_particles(particles: ti.template(), grid: ti.template()):
    """grid.particle_count per cell; particles.slot = each particle's rank in its cell."""
    for I in ti.grouped(grid.particle_count):
        grid.particle_count[I] = 0
    for p in range(particles.count[None]):
        c = cell_of(grid, particles.x[p])
        particles.slot[p] = ti.atomic_add(grid.particle_count[c], 1)


@ti.kernel
def _prefix_sum(grid: ti.template()):
    """cell_start = exclusive prefix sum of the counts (serial: a few ns per cell)."""
    total = 0
    ti.loop_config(serialize=True)
    for i in range(grid.cell_start.shape[0] - 1):
        c = unflat(grid.label.shape, i)
        grid.cell_start[i] = total
        total += grid.particle_count[c]
    grid.cell_start[grid.cell_start.shape[0] - 1] = total


@ti.kernel
def _scatter(particles: ti.template(), grid: ti.template()):
    for p in range(particles.count[None]):
        c = cell_of(grid, particles.x[p])
        particles.sorted[grid.cell_start[flat(grid, c)] + particles.slot[p]] = p


def bin_particles(particles, grid) -> None:
    count_particles(particles, grid)
    _prefix_sum(grid)
    _scatter(particles, grid)
