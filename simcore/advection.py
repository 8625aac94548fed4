"""Particle advection (Algorithm 1, line 1)."""

import taichi as ti


@ti.kernel
def advect_particles(particles: ti.template(), dt: ti.f32):
    """Algorithm 1, line 1: x_p += dt u_p (boundary.project_particles keeps them out of solids)."""
    for p in range(particles.count[None]):
        particles.x[p] += dt * particles.v[p]
