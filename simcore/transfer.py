"""Particle <-> MAC-grid transfers: APIC (paper Eq. 3-6), with FLIP and PIC as alternatives.

All three schemes share one P2G and one G2P kernel; the scheme is a compile-time switch, so
the difference between them is exactly the affine term (APIC) or the grid delta (FLIP):

- APIC: P2G carries ``u_a + c_a . (x_a - x_p)`` (Eq. 4); G2P sets ``u_p`` by Eq. 5 and
  ``c_a`` to the gradient of the trilinear interpolant (Eq. 6).
- PIC: no affine term; ``u_p`` = interpolated grid velocity.
- FLIP: ``u_p <- b (u_p + interp(u - u_p2g)) + (1 - b) interp(u)`` with blend ``b``.

Weights are trilinear, ``w = N(x_a - x_p)`` (Eq. 3); each axis ``a`` uses its own face lattice.
"""

import numpy as np
import taichi as ti

from .binning import bin_particles, flat
from .state import MacGrid, Particles, face_offset

SCHEMES = {"apic": 0, "pic": 1, "flip": 2}
APIC, PIC, FLIP = 0, 1, 2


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

    def p2g(self, particles: Particles, grid: MacGrid) -> None:
        """Eq. 3-4: face masses and momenta, normalised to velocities.

        Particles are binned by cell first (which also sets ``grid.particle_count``). A
        particle in cell c touches faces within one cell of c only, so 2x2x2 blocks of cells
        two blocks apart never share a face: each of the 8 classes of blocks ``B % 2``
        scatters in parallel without atomics."""
        for a in range(3):
            grid.u[a].fill(0.0)
            grid.m[a].fill(0.0)
        bin_particles(particles, grid)
        for color in np.ndindex(2, 2, 2):
            _p2g_cells(particles, grid, self.mode, ti.Vector(color))
        for a in range(3):
            _normalise(grid.u[a], grid.m[a], grid.u_p2g[a])

    def g2p(self, particles: Particles, grid: MacGrid) -> None:
        """Eq. 5-6 (APIC), or the PIC / FLIP update."""
        _g2p(particles, grid, self.mode, self.flip_blend)


@ti.func
def scatter_particle(particles: ti.template(), grid: ti.template(), mode: ti.template(), p):
    """Add particle p's mass and (affine, Eq. 4) momentum to its 8 faces of each axis.
    Plain read-modify-write: the caller guarantees no other thread touches these faces."""
    inv_dx = 1.0 / grid.dx
    xp = particles.x[p]
    mp = particles.mass[p]
    for a in ti.static(range(3)):
        base, f, w = trilinear_stencil(xp, grid.origin, inv_dx, a)
        for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
            I = base + ti.Vector([di, dj, dk])
            if in_bounds(I, grid.u[a].shape):
                weight = w[di][0] * w[dj][1] * w[dk][2]
                ua = particles.v[p][a]
                if ti.static(mode == APIC):
                    dpos = (ti.Vector([di, dj, dk]) - f) * grid.dx  # x_a - x_p
                    ua += particles.c[p][a, :].dot(dpos)
                grid.m[a][I] = grid.m[a][I] + weight * mp
                grid.u[a][I] = grid.u[a][I] + weight * mp * ua


@ti.kernel
def _p2g_cells(particles: ti.template(), grid: ti.template(), mode: ti.template(),
               color: ti.types.vector(3, ti.i32)):
    """Scatter the particles of every 2x2x2 block of cells B with B % 2 == color."""
    n = grid.label.shape
    for I in ti.grouped(ti.ndrange((n[0] + 3) // 4, (n[1] + 3) // 4, (n[2] + 3) // 4)):
        block = 2 * (2 * I + color)
        for c in range(8):  # a dynamic loop: unrolling it would octuple the kernel's code
            cell = block + ti.Vector([c // 4, (c // 2) % 2, c % 2])
            if cell[0] < n[0] and cell[1] < n[1] and cell[2] < n[2]:
                start = grid.cell_start[flat(grid, cell)]
                for k in range(start, start + grid.particle_count[cell]):
                    scatter_particle(particles, grid, mode, particles.sorted[k])


@ti.kernel
def _normalise(u: ti.template(), m: ti.template(), u_p2g: ti.template()):
    for I in ti.grouped(u):
        if m[I] > 0:
            u[I] /= m[I]
        u_p2g[I] = u[I]


@ti.kernel
def _g2p(particles: ti.template(), grid: ti.template(), mode: ti.template(), blend: ti.f32):
    inv_dx = 1.0 / grid.dx
    for p in range(particles.count[None]):
        xp = particles.x[p]
        v_pic = ti.math.vec3(0.0)
        dv = ti.math.vec3(0.0)
        c = ti.math.mat3(0.0)
        for a in ti.static(range(3)):
            base, f, w = trilinear_stencil(xp, grid.origin, inv_dx, a)
            for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
                # A node past a wall (tangential axes, within dx/2 of it) takes the value of
                # the face inside: a free-slip ghost, so walls are only as sticky as Eq. 22 says.
                I = ti.min(ti.max(base + ti.Vector([di, dj, dk]), 0), ti.Vector(grid.u[a].shape) - 1)
                wx, wy, wz = w[di][0], w[dj][1], w[dk][2]
                ua = grid.u[a][I]
                v_pic[a] += wx * wy * wz * ua
                if ti.static(mode == FLIP):
                    dv[a] += wx * wy * wz * (ua - grid.u_p2g[a][I])
                if ti.static(mode == APIC):
                    # Eq. 6: gradient of the trilinear interpolant with respect to x_p.
                    sx = 1.0 if di == 1 else -1.0
                    sy = 1.0 if dj == 1 else -1.0
                    sz = 1.0 if dk == 1 else -1.0
                    grad = ti.math.vec3(sx * wy * wz, wx * sy * wz, wx * wy * sz) * inv_dx
                    c[a, 0] += grad[0] * ua
                    c[a, 1] += grad[1] * ua
                    c[a, 2] += grad[2] * ua
        if ti.static(mode == FLIP):
            particles.v[p] = blend * (particles.v[p] + dv) + (1.0 - blend) * v_pic
        else:
            particles.v[p] = v_pic
        particles.c[p] = c
