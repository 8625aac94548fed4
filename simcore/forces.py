"""External forces on particles (Algorithm 1, line 2)."""

import taichi as ti


@ti.kernel
def apply_gravity(particles: ti.template(), dv: ti.math.vec3):
    """u_p += g dt for every particle."""
    for p in range(particles.count[None]):
        particles.v[p] += dv
