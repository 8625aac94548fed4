"""One substep of the paper's Algorithm 1, as a pipeline of named phases.

Line numbers refer to Algorithm 1. The granular yield step (lines 11-15), the dust
transitions (lines 5-10, 19-22) and moisture (lines 17-18, 24-27) slot in where marked, as
their phases land; with them absent this is the paper's Fig. 9(c) case, an APIC liquid.
"""

from . import boundary, forces
from .advection import advect_particles


def substep(sim, dt: float) -> int:
    """Advance ``sim`` by ``dt`` seconds; return the pressure solver's CG iterations."""
    p, grid, timed = sim.state.particles, sim.state.grid, sim.timers
    frame_old = sim.frame_at(sim.state.time)
    frame_new = sim.frame_at(sim.state.time + dt)

    with timed("advect"):
        sim.colliders.update(frame_old, frame_new, dt)  # moving solids at the end of the substep
        advect_particles(p, dt)  # line 1
        sim.colliders.project_particles(p)
        sim.emit_inflow(frame_new)
        p = sim.state.particles  # emission may have grown the particle arrays
        forces.apply_gravity(p, sim.gravity * dt)  # line 2
    with timed("p2g"):
        sim.transfer.p2g(p, grid)  # line 3 (Eq. 3-4)
    with timed("projection"):
        box = boundary.classify_cells(grid)  # the fluid's bounds: later phases work inside
        boundary.enforce_solid_faces(grid, box)
        # Line 16 (Eq. 22) acts on the velocity that moves into a solid, before the projection
        # turns that approach into pressure, so that friction sees the full normal impulse.
        boundary.apply_friction(grid, box)
        iterations = sim.pressure.project(grid, box)  # line 4
        # Lines 5-15 (transitions, yield condition) arrive with the granular and dust phases.
    with timed("g2p"):
        boundary.extrapolate_velocity(grid, box)
        sim.transfer.g2p(p, grid)  # line 23 (Eq. 5-6)

    sim.state.time += dt
    sim.state.substep += 1
    return iterations
