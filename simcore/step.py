"""One substep of the paper's Algorithm 1, as a pipeline of named phases.

Line numbers refer to Algorithm 1. The granular yield step (lines 11-15) and the frictional
walls (line 16) run when the scene has a granular material; the dust transitions (lines
5-10, 19-22) and moisture (lines 17-18, 24-27) slot in where marked, as their phases land.
With only liquids this is the paper's Fig. 9(c) case, an APIC liquid.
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
        if sim.granular:
            sim.granular.advect(p, grid, dt)  # line 1, rigid groups as rigid bodies
        else:
            advect_particles(p, dt)  # line 1
        sim.colliders.project_particles(p)
        sim.emit_inflow(frame_new)
        p = sim.state.particles  # emission may have grown the particle arrays
        forces.apply_gravity(p, sim.gravity * dt)  # line 2
    with timed("p2g"):
        sim.transfer.p2g(p, grid)  # line 3 (Eq. 3-4)
    with timed("projection"):
        box = boundary.classify_cells(grid)  # the fluid's bounds: later phases work inside
        if sim.granular:
            sim.granular.mark_cells(p, grid, box)
        boundary.enforce_solid_faces(grid, box)
        if sim.granular:
            # Line 16 (Eq. 22) acts on the velocity that moves into a solid, before the
            # projection turns that approach into pressure, so that friction sees the full
            # normal impulse.
            boundary.apply_friction(grid, box)
            sim.granular.save_predicted(grid, box)
        iterations = sim.pressure.project(grid, box)  # line 4
        # Lines 5-10 (transitions) arrive with the dust phase.
    if sim.granular:
        with timed("yield"):
            sim.granular.rigidify(grid, sim.pressure.s, dt, box)  # lines 11-13 (Eq. 7, 9-11)
        with timed("projection"):
            # Everything but the rigid groups is projected again with them as moving solids:
            # incompressible against them, and with the pressure that carries it on them.
            with sim.granular.rigid_as_solid(grid, box):
                iterations += sim.pressure.project(grid, box, sim.granular.s_flow)
        with timed("yield"):
            sim.granular.flow(grid, dt, box)  # lines 14-15 (Eq. 8, 12)
    with timed("g2p"):
        boundary.extrapolate_velocity(grid, box)
        sim.transfer.g2p(p, grid)  # line 23 (Eq. 5-6)
        if sim.granular:
            sim.granular.move_rigid_particles(p, grid)

    sim.state.time += dt
    sim.state.substep += 1
    return iterations
