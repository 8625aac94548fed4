"""One substep of the paper's Algorithm 1, as a pipeline of named phases.

Line numbers refer to Algorithm 1. The yield step (lines 11-15) and the frictional walls
(line 16, Coulomb's from the load the walls carry, after the frictional flow) run when the
scene has a granular material or a viscous liquid phase; solid faces are unilateral for every
material (boundary.enforce_solid_faces). With only
plain liquids this is the paper's Fig. 9(c) case, an APIC liquid.

Moisture (lines 17-18, 24-25) runs after G2P, where the particles still sit in the cells P2G
binned them into; a grain that turns liquid there is out of the transitions that follow.
The transitions of lines 5-10 run after G2P (line 23), on the particles' new velocities:
removing particles between P2G and G2P would leave their mass in the grid's solve. This is
the same state the next substep's line 5 would see, before its own forces. The dust cloud
(lines 19-22) follows, on the particles' final grid velocities.
"""

import taichi as ti

from simcore.solver import boundary, gravity
from simcore.solver.advection import advect_particles
from simcore.solver.phases import air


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
        gravity.apply_gravity(p, sim.gravity * dt)  # line 2
        sim.air.set_frame(frame_old)
        for e in sim.air.explosions_between(frame_old, frame_new):
            air.kick_particles(p, ti.math.vec3(*e.center), e.strength, e.radius)
            if sim.cloud:
                sim.cloud.kick(e.center, e.strength, e.radius)
    with timed("p2g"):
        sim.transfer.p2g(p, grid)  # line 3 (Eq. 3-4)
    with timed("projection"):
        box = boundary.classify_cells(grid)  # the fluid's bounds: later phases work inside
        if sim.granular:
            sim.granular.mark_cells(p, grid, box)
        if sim.granular:
            sim.granular.save_predicted(grid, box)
        boundary.enforce_solid_faces(grid, box)
        if sim.density:
            sim.density.prepare(p, grid, box, dt)
        # Line 4. With a granular solver, this solve's pressure is the yield test's (Eq. 7), so
        # it stays the incompressible one; the density correction goes into the flow's solve.
        iterations = sim.pressure.project(grid.u, grid.label, box,
                                          source=None if sim.granular else sim.density)
    if sim.granular:
        with timed("yield"):
            sim.granular.rigidify(grid, sim.pressure.s, dt, box)  # lines 11-13 (Eq. 7, 9-11)
        with timed("projection"):
            # Everything but the rigid groups is projected again with them as moving solids:
            # incompressible against them, and with the pressure that carries it on them.
            with sim.granular.rigid_as_solid(grid, box):
                iterations += sim.pressure.project(grid.u, grid.label, box, sim.granular.s_flow,
                                                   source=sim.density)
        with timed("yield"):
            sim.granular.flow(grid, dt, box)  # lines 14-15 (Eq. 8, 12)
            # Line 16 (Eq. 22): Coulomb friction from the pressure that carries the flowing
            # cells on the solids (the rigid groups had theirs in rigidify).
            boundary.apply_friction(grid, box, sim.granular.s_flow, sim.granular.rigid, sim.granular.u_star)
        displaces = sim.density is not None and sim.density.displaces_grains
        if displaces:
            with timed("projection"), sim.granular.rigid_as_solid(grid, box):
                # The grains' density correction moves them (density.py, Eq. 2): as a velocity
                # it would keep a heap's flanks flowing past what the yield test allows.
                iterations += sim.density.displace_grains(sim.pressure, grid, box)
    with timed("g2p"):
        boundary.extrapolate_velocity(grid, box)
        if sim.granular:
            sim.granular.g2p(p, grid, sim.transfer, displaces)  # line 23, rigid groups' particles exactly
        else:
            sim.transfer.g2p(p, grid)  # line 23 (Eq. 5-6)
    if sim.air.any_air_motion or sim.transitions or (sim.moisture and sim.moisture.settings.evaporation > 0):
        boundary.mark_exposed(grid, box)
    if sim.moisture:
        with timed("moisture"):
            iterations += sim.moisture.step(p, grid, sim.pressure, dt, box)  # lines 17-18, 24-25 (Eq. 19-21)
    if sim.air.any_air_motion:
        with timed("wind"):
            air.drag_particles(p, grid, sim.air, dt)
    if sim.transitions:
        with timed("transitions"):
            sim.transitions.break_up(sim.state, grid, sim.ensure_capacity)  # lines 5-10 (Eq. 15-16)
    if sim.cloud and sim.cloud.active:
        with timed("dust"):
            iterations += sim.cloud.step(grid, sim.pressure, sim.air, dt)  # lines 19-20 (Eq. 13-14)
        if sim.transitions:
            with timed("transitions"):
                sim.transitions.condense(sim.state, grid, sim.ensure_capacity)  # lines 21-22 (Eq. 17-18)

    sim.state.time += dt
    sim.state.substep += 1
    return iterations
