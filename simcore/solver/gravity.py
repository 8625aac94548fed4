"""External forces on particles (Algorithm 1, line 2)."""

import taichi as ti

from simcore.solver.launch import kernel
from simcore.solver.state import PARTICLES


@kernel
def apply_gravity(particles: PARTICLES.type, dv: ti.math.vec3):
    """u_p += g dt for every particle."""
    for p in range(particles.count[None]):
        particles.v[p] += dv
