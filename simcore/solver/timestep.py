"""Adaptive substeps from the CFL number."""

import math

import taichi as ti

from simcore.solver.launch import kernel
from simcore.solver.state import PARTICLES


@kernel
def max_speed(particles: PARTICLES.type) -> ti.f32:
    """Largest particle speed (a NaN counts as infinite, so blow-ups are caught)."""
    fastest = 0.0
    for p in range(particles.count[None]):
        s = particles.v[p].norm()
        if not (s <= 3.0e38):
            s = 3.0e38
        ti.atomic_max(fastest, s)
    return fastest


def cfl_substep(v_max: float, dx: float, gravity: float, cfl: float, remaining: float,
                min_dt: float) -> float:
    """Substep length: a particle moves at most ``cfl`` cells, counting the speed gravity can
    add within one cell (Bridson's u_max + sqrt(5 dx |g|)); not below ``min_dt`` (the frame
    over max_substeps) and never past the frame's end. A step that would leave a sliver
    shorter than itself is split in two halves instead (so the last two may be shorter)."""
    speed = v_max + math.sqrt(5.0 * dx * gravity)
    dt = cfl * dx / speed if speed > 0 else remaining
    dt = max(dt, min_dt)
    if dt >= remaining:
        return remaining
    if 2.0 * dt > remaining:
        return 0.5 * remaining
    return dt
