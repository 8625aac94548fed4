"""Particle advection (Algorithm 1, line 1)."""

import taichi as ti

from simcore.solver.launch import kernel
from simcore.solver.state import PARTICLES


@ti.func
def midpoint_step(v, c, dt):
    """The displacement over dt by the midpoint rule in the particle's own affine velocity
    field u(x) = u_p + C_p (x - x_p) (APIC's c vectors, Eq. 6; zero under PIC and FLIP,
    where this is forward Euler): dt (u_p + dt/2 C_p u_p). Second order, so that a
    rotation keeps its radius (forward Euler grows it by sqrt(1 + (w dt)^2) every step)."""
    return dt * (v + 0.5 * dt * (c @ v))


@kernel
def advect_particles(particles: PARTICLES.type, dt: ti.f32):
    """Algorithm 1, line 1 (boundary.project_particles then keeps particles out of solids;
    granular.GranularSolver.advect moves the particles of rigid groups exactly)."""
    for p in range(particles.count[None]):
        particles.x[p] += midpoint_step(particles.v[p], particles.c[p], dt)
