"""Density correction: a divergence source in the pressure projection that keeps the rest volume.

The projection (pressure.py) makes the grid velocity divergence free, but the particles that
follow it drift together wherever a flow stops (a pour piling up, a pool filling): nothing in
``div u = 0`` remembers how much material a cell holds, so the lost volume is lost for good.
After the particle-count corrections of production FLIP solvers and in the spirit of
Kugelstadt et al. 2019 ("Implicit density projection for volume conserving liquids"), the
same solve gets a divergence source from each cell's particle volume fraction

    phi_c = sum_p W(x_c - x_p) V_p / dx^3,      V_p = m_p / rho_p

(trilinear W at the cell centres, rho_p the rest density of the particle's material, so an
evenly seeded cell holds phi = 1), and asks for

    div u = beta e_c / dt,     e_c = clamp(phi_c - 1, -LIMIT, LIMIT) shrunk by a band   (1)

in over-full cells (phi > 1: the material spreads) and in under-full *interior* cells (no
AIR neighbour: the material closes the gap; at the free surface an under-full cell is just
the surface). The bands (OVER_BAND, UNDER_BAND, WALL_BAND) leave the sampling noise alone.
``beta`` is the scene's ``solver.density_correction``: the fraction of a cell's excess
volume one substep removes (0 turns the correction off). In the solver's units (pressure.py:
the right-hand side is ``-sum_a (u_a[i + e_a] - u_a[i])``, velocities times one cell) Eq. 1
adds ``beta e_c dx / dt`` to the right-hand side of cell c; the system and its
preconditioner are unchanged, so the one solve does both. docs/pressure.md, "Density
correction", explains the choices and measures them.

Weights that fall in a solid cell go to the particle's own cell (a domain wall is handled by
the clamped stencil, as in moisture.py's Eq. 19 sums), so a full cell against a wall reads
phi = 1. Dust particles (the cloud's) are not bulk material and are left out.
"""

import numpy as np
import taichi as ti

from simcore.solver.allocation import allocate
from simcore.solver.binning import cell_of
from simcore.solver.boundary import clamped_stencil, corner_weight
from simcore.solver.declarations import DENSITY as DENSITY_ARRAYS
from simcore.solver.launch import Cells, Layout, cells, kernel
from simcore.solver.pressure import SELF_FLUID, SPAN
from simcore.solver.state import DUST, GRID, NEIGHBOURS, PARTICLES, SOLID, Box, MacGrid, Particles, array

# Eq. 1's e_c: phi_c - 1 clamped to [-LIMIT, LIMIT], then shrunk towards 0 by a band that
# lets the particles' sampling noise (a few percent a cell) go uncorrected: chasing it would
# stir the particles and, at the free surface, thin it out (measured in docs/pressure.md).
LIMIT = 0.5  # a cell twice full asks for no more than one 1.5 times full does
OVER_BAND = 0.1  # over-full: corrected beyond phi = 1.1
UNDER_BAND = 0.2  # under-full with fluid on all six sides: corrected below phi = 0.8
# Under-full against a solid wall: only below phi = 0.6. A seeded shape that stops short of
# a wall (the dam break's column, 2 cm off) leaves half-empty cells against it, which are no
# free surface to the solve; pulling the material into them would slow the flow away from it.
WALL_BAND = 0.4
DENSITY = Layout(fraction=Cells(ti.f32), rest_density_of=array(dtype=ti.f32, ndim=1))


class DensityCorrection:
    """The divergence source of Eq. 1 for one grid. ``prepare`` counts the particles' volume
    per cell (once a substep, after the cells are labelled); the pressure solver then calls
    ``add_to`` on its right-hand side (PressureSolver.project's ``source``)."""

    def __init__(self, strength: float, materials, grid: MacGrid):
        self.strength = float(strength)
        self.dx = grid.dx
        vars(self).update(allocate(DENSITY_ARRAYS, cells=grid.shape, materials=len(materials)))
        self.rest_density_of.from_numpy(np.array([m.density for m in materials] or [1.0], np.float32))
        self.pack = DENSITY.pack(fraction=self.fraction, rest_density_of=self.rest_density_of)
        self.scale = 0.0  # beta dx / dt of the substep in progress
        self.solid_phi = grid.solid_phi

    def prepare(self, particles: Particles, grid: MacGrid, box, dt: float) -> None:
        """phi_c over ``box`` (the FLUID cells' box grown by 2: boundary.classify_cells) for a
        substep of ``dt`` seconds; the grid's labels must be this substep's."""
        self.scale = self.strength * self.dx / dt
        _clear(self.pack, box)
        _splat(particles, grid, self.pack)

    def add_to(self, b, info, span, box, serial: bool) -> None:
        """b += beta e_c dx / dt (Eq. 1) on the solve's unknowns (``info``: pressure.py's
        stencil words, ``span``: its columns' k ranges)."""
        _add_source(b, self.fraction, self.solid_phi, info, span, self.scale, box, serial)


@kernel
def _clear(density: DENSITY.type, box: Box):
    for i, j, k in ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5])):
        density.fraction[i, j, k] = 0.0


@kernel
def _splat(particles: PARTICLES.type, grid: GRID.type, density: DENSITY.type):
    """phi_c = sum_p W V_p / dx^3 at the cell centres around each non-dust particle; a weight
    that falls in a SOLID cell goes to the particle's own cell."""
    for p in range(particles.count[None]):
        if particles.phase[p] != DUST:
            xp = particles.x[p]
            rho = density.rest_density_of[ti.cast(particles.material[p], ti.i32)]
            volume = particles.mass[p] / rho / grid.dx**3
            base, f, _ = clamped_stencil(grid.label.shape, (xp - grid.origin) / grid.dx - 0.5)
            own = cell_of(grid, xp)
            for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
                I = base + ti.Vector([di, dj, dk])
                if grid.label[I] == SOLID:
                    I = own
                density.fraction[I] += corner_weight(f, di, dj, dk) * volume


@kernel
def _add_source(b: cells(ti.f32), fraction: cells(ti.f32), solid_phi: cells(ti.f32), info: cells(ti.i32),
                span: cells(SPAN, 2), scale: ti.f32, box: Box, serial: ti.template()):
    """b += scale e_c (Eq. 1) on the unknowns of pressure.py's stencil words: over-full cells
    everywhere, under-full ones only where no neighbour is AIR (an under-full cell at the
    free surface is the surface), with the bands of the module's constants."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        lohi = span[i, j]
        for k in range(lohi[0], lohi[1]):
            code = info[i, j, k]
            if code & SELF_FLUID:
                e = ti.min(fraction[i, j, k] - 1.0, LIMIT)
                if e > 0.0:
                    e = ti.max(e - OVER_BAND, 0.0)
                else:
                    fluid = 0  # fluid neighbours; (code >> 8) & 7 counts the non-solid ones
                    for q in ti.static(range(6)):
                        fluid += (code >> q) & 1
                    band = UNDER_BAND
                    if fluid < ((code >> 8) & 7):
                        band = 1.0  # an AIR neighbour: the free surface, never pulled in
                    elif fluid < 6 and against_wall(solid_phi, ti.Vector([i, j, k])):
                        band = WALL_BAND
                    e = ti.min(ti.max(e, -LIMIT) + band, 0.0)
                b[i, j, k] += scale * e


@ti.func
def against_wall(solid_phi: ti.template(), I) -> bool:
    """Is a face neighbour of cell I a collider's or the domain's wall (not a rigid group,
    which the flow's solve also sees as SOLID)?"""
    wall = False
    for q in ti.static(range(6)):
        J = I + ti.Vector(NEIGHBOURS[q])
        n = solid_phi.shape
        if not (0 <= J[0] < n[0] and 0 <= J[1] < n[1] and 0 <= J[2] < n[2]):
            wall = True
        elif solid_phi[J] < 0.0:
            wall = True
    return wall
