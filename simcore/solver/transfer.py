"""Particle <-> MAC-grid transfers: APIC (paper Eq. 3-6), with FLIP and PIC as alternatives.

All three schemes share one P2G kernel and one G2P function (``g2p_particle``, which the
granular phase's G2P calls too); the scheme is a compile-time switch, so the difference
between them is exactly the affine term (APIC) or the grid delta (FLIP):

- APIC: P2G carries ``u_a + c_a . (x_a - x_p)`` (Eq. 4); G2P sets ``u_p`` by Eq. 5 and
  ``c_a`` to the gradient of the trilinear interpolant (Eq. 6).
- PIC: no affine term; ``u_p`` = interpolated grid velocity.
- FLIP: ``u_p <- b (u_p + interp(u - u_p2g)) + (1 - b) interp(u)`` with blend ``b``.

Weights are trilinear, ``w = N(x_a - x_p)`` (Eq. 3); each axis ``a`` uses its own face lattice.
"""

import numpy as np
import taichi as ti

from simcore.solver.binning import flat, occupied_box, sort_particles, unflat
from simcore.solver.device import heavy_item_stride, is_cpu, run_serially
from simcore.solver.launch import kernel
from simcore.solver.state import (
    GRID,
    PARTICLES,
    Box,
    MacGrid,
    Particles,
    axis,
    box_cells,
    face_column,
    face_offset,
)

SCHEMES = {"apic": 0, "pic": 1, "flip": 2}
APIC, PIC, FLIP = 0, 1, 2
# Cells along k of one P2G block on a GPU, which wants many small blocks. On the CPU a block
# is 2 x 2 whole columns: four long runs of memory for the faces and (sorted) the particles,
# and half the classes (those of color k = 1) hold no block.
GPU_BLOCK_DEPTH = 2
COLORS = tuple(np.ndindex(2, 2, 2))  # the classes of blocks that P2G scatters one after another
# P2G defines u and m on the faces of the particles' cells grown by this many cells, and
# leaves the rest as it was: every later phase of the substep works within the FLUID cells'
# box grown by 2 (boundary.classify_cells), which lies inside, and nothing reads beyond it.
REACH = 2


@ti.func
def trilinear_stencil(x, origin, inv_dx, a: ti.template()):
    """Base node, fractional position and weights of the axis-``a`` face lattice around ``x``."""
    g = (x - origin) * inv_dx - face_offset(a)
    base = ti.floor(g, ti.i32)
    f = g - base
    w = [1.0 - f, f]  # per-axis linear weights of nodes base and base + 1
    return base, f, w


@ti.func
def in_bounds(I, shape) -> bool:
    return 0 <= I[0] < shape[0] and 0 <= I[1] < shape[1] and 0 <= I[2] < shape[2]


class Transfer:
    """The transfer scheme: one swappable piece of the time step."""

    def __init__(self, scheme: str, flip_blend: float = 0.97):
        if scheme not in SCHEMES:
            raise ValueError(f"unknown transfer scheme {scheme!r}; allowed: {', '.join(SCHEMES)}")
        self.scheme = scheme
        self.mode = SCHEMES[scheme]
        self.flip_blend = float(flip_blend)
        self.cpu = is_cpu()
        self.stride = heavy_item_stride()

    def p2g(self, particles: Particles, grid: MacGrid) -> None:
        """Eq. 3-4: face masses and momenta, normalised to velocities.

        Particles are binned by cell first (which also sets ``grid.particle_count``), and
        moved into that order when they have drifted from it (binning.sort_particles). A
        particle in cell c touches faces within one cell of c only, so blocks of 2 x 2 x depth
        cells two blocks apart never share a face: each of the 8 classes of blocks ``B % 2``
        scatters in parallel without atomics (on the CPU, with whole columns for blocks, only
        the 4 classes that hold any). Only the faces within REACH cells of the particles are
        cleared and normalised."""
        sort_particles(particles, grid)
        box = occupied_box(grid, REACH)
        serial = run_serially(3 * box_cells(box))
        _clear(grid, box, serial)
        depth = grid.shape[2] if self.cpu else GPU_BLOCK_DEPTH
        for color in COLORS:
            if color[2] == 0 or depth < grid.shape[2]:
                _p2g_cells(particles, grid, self.mode, ti.Vector(color), depth, box, self.stride)
        _normalise(grid, self.mode, box, serial)

    def g2p(self, particles: Particles, grid: MacGrid) -> None:
        """Eq. 5-6 (APIC), or the PIC / FLIP update."""
        _g2p(particles, grid, self.mode, self.flip_blend)


@ti.func
def scatter_particle(particles: ti.template(), grid: ti.template(), mode: ti.template(), p):
    """Add particle p's mass and (affine, Eq. 4) momentum to its 8 faces of each axis.
    Plain read-modify-write: the caller guarantees no other thread touches these faces.

    The particle is read once. Eq. 4's ``u_a + c_a . (x_a - x_p)`` is linear in the node
    offset d (x_a - x_p = (d - f) dx), so it is ``u0 + c_a . d dx`` with ``u0`` the value at
    the base node. A node past the grid (a tangential axis within dx/2 of a wall) gets zero
    weight and the index of its in-grid neighbour, a face of the same stencil: adding zero
    there changes nothing, and the 8 updates need no bounds tests."""
    inv_dx = 1.0 / grid.dx
    xp = particles.x[p]
    mp = particles.mass[p]
    vp = particles.v[p]
    cp = particles.c[p]
    for a in ti.static(range(3)):
        u, m = ti.static(axis(grid, "u", a), axis(grid, "m", a))
        base, f, w = trilinear_stencil(xp, grid.origin, inv_dx, a)
        last = ti.Vector(u.shape) - 1
        for b in ti.static(range(3)):
            if base[b] < 0:
                w[0][b] = 0.0
            if base[b] + 1 > last[b]:
                w[1][b] = 0.0
        lo = ti.max(base, 0)
        hi = ti.min(base + 1, last)
        u0 = vp[a]
        du = ti.math.vec3(0.0)
        if ti.static(mode == APIC):
            ca = ti.math.vec3(cp[a, 0], cp[a, 1], cp[a, 2])
            u0 -= ca.dot(f) * grid.dx
            du = ca * grid.dx
        for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
            I = ti.Vector([hi[0] if di else lo[0], hi[1] if dj else lo[1], hi[2] if dk else lo[2]])
            weight = w[di][0] * w[dj][1] * w[dk][2] * mp
            ua = u0
            if ti.static(mode == APIC):
                ua += di * du[0] + dj * du[1] + dk * du[2]
            m[I] = m[I] + weight
            u[I] = u[I] + weight * ua


@kernel
def _p2g_cells(particles: PARTICLES.type, grid: GRID.type, mode: ti.template(),
               color: ti.types.vector(3, ti.i32), depth: ti.i32, box: Box, stride: ti.template()):
    """Scatter the particles of every block of 2 x 2 x ``depth`` cells B with B % 2 == color
    that meets ``box``. A block's column (i, j) is a run of consecutive cells (k fastest),
    whose particles are one run of ``sorted``. The blocks are heavy items of a loop with
    ``stride`` iterations each (device.heavy_item_stride). (One launch a class: with the class
    and the depth runtime arguments this kernel compiles once; the 8 classes unrolled into
    one kernel compile 15x longer.)"""
    n = grid.label.shape
    size = ti.Vector([2, 2, depth])
    lo = (ti.Vector([box[0], box[1], box[2]]) // size - color + 1) // 2  # the first I with 2 I + color >= lo
    blocks = ti.max(((ti.Vector([box[3], box[4], box[5]]) + size - 1) // size - color + 1) // 2 - lo, 0)
    for t in range(blocks[0] * blocks[1] * blocks[2] * stride):
        if t % stride == 0:
            I = lo + unflat(blocks, t // stride)
            B = 2 * I + color  # the block; its cells start at B * (2, 2, depth)
            k0 = B[2] * depth
            for c in range(4):
                i, j = 2 * B[0] + c // 2, 2 * B[1] + c % 2
                if i < n[0] and j < n[1] and k0 < n[2]:
                    f = flat(grid, ti.Vector([i, j, k0]))  # cells f .. f + run - 1, in one column
                    run = ti.min(depth, n[2] - k0)
                    for k in range(grid.cell_start[f], grid.cell_start[f + run]):
                        scatter_particle(particles, grid, mode, particles.sorted[k])


@kernel
def _clear(grid: GRID.type, box: Box, serial: ti.template()):
    """u_a = m_a = 0 on the faces of the cells of ``box``, of the three axes (one loop)."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3] + 1), (box[1], box[4] + 1)):
        for a in ti.static(range(3)):
            u, m = ti.static(axis(grid, "u", a), axis(grid, "m", a))
            lo, hi = face_column(box, a, i, j)
            for k in range(lo, hi):
                u[i, j, k] = 0.0
                m[i, j, k] = 0.0


@kernel
def _normalise(grid: GRID.type, mode: ti.template(), box: Box, serial: ti.template()):
    """Eq. 4's division: u_a = sum(w m_p u) / sum(w m_p) where particles reached the face
    (m_a > 0), on the faces of ``box``. FLIP keeps the result as u_p2g for its grid delta;
    APIC and PIC never read it."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3] + 1), (box[1], box[4] + 1)):
        for a in ti.static(range(3)):
            u, m, u_p2g = ti.static(axis(grid, "u", a), axis(grid, "m", a), axis(grid, "u_p2g", a))
            lo, hi = face_column(box, a, i, j)
            for k in range(lo, hi):
                if m[i, j, k] > 0:
                    u[i, j, k] /= m[i, j, k]
                if ti.static(mode == FLIP):
                    u_p2g[i, j, k] = u[i, j, k]


@ti.func
def corners(field: ti.template(), lo, hi):
    """The values of ``field`` at the 8 nodes of a trilinear stencil, ``[di][dj][dk]`` (node
    ``lo`` on an axis where d = 0, ``hi`` where d = 1)."""
    return [[[field[hi[0] if di else lo[0], hi[1] if dj else lo[1], hi[2] if dk else lo[2]]
              for dk in ti.static(range(2))] for dj in ti.static(range(2))] for di in ti.static(range(2))]


@ti.func
def trilinear(q: ti.template(), f):
    """Value and gradient (per unit of f) of the trilinear interpolant of the 2 x 2 x 2 node
    values ``q[di][dj][dk]`` at the fractional position ``f`` (Eq. 3 and its derivative),
    interpolated one axis at a time: along k, then j, then i."""
    a = [[q[di][dj][0] + f[2] * (q[di][dj][1] - q[di][dj][0]) for dj in ti.static(range(2))]
         for di in ti.static(range(2))]
    az = [[q[di][dj][1] - q[di][dj][0] for dj in ti.static(range(2))] for di in ti.static(range(2))]
    b = [a[di][0] + f[1] * (a[di][1] - a[di][0]) for di in ti.static(range(2))]
    by = [a[di][1] - a[di][0] for di in ti.static(range(2))]
    bz = [az[di][0] + f[1] * (az[di][1] - az[di][0]) for di in ti.static(range(2))]
    value = b[0] + f[0] * (b[1] - b[0])
    gradient = ti.math.vec3(b[1] - b[0], by[0] + f[0] * (by[1] - by[0]), bz[0] + f[0] * (bz[1] - bz[0]))
    return value, gradient


@ti.func
def face_stencil(u: ti.template(), x, origin, inv_dx, a: ti.template()):
    """The nodes (``lo``, ``hi``) and fractional position of the trilinear stencil of the
    axis-``a`` face array ``u`` at ``x``. A node past a wall (tangential axes, within dx/2 of
    it) takes the value of the face inside: a free-slip ghost, so walls are only as sticky as
    Eq. 22 says."""
    base, f, _ = trilinear_stencil(x, origin, inv_dx, a)
    last = ti.Vector(u.shape) - 1
    return ti.min(ti.max(base, 0), last), ti.min(ti.max(base + 1, 0), last), f


@ti.func
def g2p_particle(particles: ti.template(), grid: ti.template(), mode: ti.template(), blend, p):
    """Particle p's u_p = sum_a w_a u_a (Eq. 5); APIC's c_a = sum_a grad w_a u_a (Eq. 6), the
    gradient of the trilinear interpolant at x_p; FLIP adds the interpolated grid change
    instead."""
    inv_dx = 1.0 / grid.dx
    xp = particles.x[p]
    v_pic = ti.math.vec3(0.0)
    dv = ti.math.vec3(0.0)
    affine = ti.math.mat3(0.0)
    for a in ti.static(range(3)):
        u, u_p2g = ti.static(axis(grid, "u", a), axis(grid, "u_p2g", a))
        lo, hi, f = face_stencil(u, xp, grid.origin, inv_dx, a)
        value, gradient = trilinear(corners(u, lo, hi), f)
        v_pic[a] = value
        if ti.static(mode == FLIP):  # the interpolant is linear in the node values
            dv[a] = value - trilinear(corners(u_p2g, lo, hi), f)[0]
        if ti.static(mode == APIC):
            for b in ti.static(range(3)):  # Eq. 6: the interpolant's gradient
                affine[a, b] = gradient[b]
    if ti.static(mode == FLIP):
        particles.v[p] = blend * (particles.v[p] + dv) + (1.0 - blend) * v_pic
    else:
        particles.v[p] = v_pic
    particles.c[p] = affine * inv_dx


@kernel
def _g2p(particles: PARTICLES.type, grid: GRID.type, mode: ti.template(), blend: ti.f32):
    """Eq. 5-6 (APIC), or the PIC / FLIP update, for every particle."""
    for p in range(particles.count[None]):
        g2p_particle(particles, grid, mode, blend, p)
