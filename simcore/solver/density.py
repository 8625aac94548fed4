"""Density correction: a divergence source in the pressure projection that keeps the rest volume.

The projection (pressure.py) makes the grid velocity divergence free, but the particles that
follow it drift together wherever a flow stops (a pour piling up, a pool filling): nothing in
``div u = 0`` remembers how much material a cell holds, so the lost volume is lost for good.
After the particle-count corrections of production FLIP solvers and in the spirit of
Kugelstadt et al. 2019 ("Implicit density projection for volume conserving liquids"), the
same solve gets a divergence source from each cell's particle volume fraction

    phi_c = sum_p W(x_c - x_p) V_p / dx^3,      V_p = m_p / rho_p

(W trilinear, rho_p the rest density of the particle's material, so an evenly seeded cell
holds phi = 1), read off P2G's face masses (no pass over the particles of its own), and asks for

    div u = beta e_c / dt,     e_c = clamp(phi_c - 1, -LIMIT, LIMIT) shrunk by a band   (1)

in over-full cells (phi > 1: the material spreads) and in under-full *interior* cells (no
AIR neighbour and no wall: the material closes the gap; at the free surface an under-full
cell is just the surface, at a wall material leaving it). The bands (OVER_BAND, UNDER_BAND)
leave the sampling noise alone.
``beta`` is the scene's ``solver.density_correction``: the fraction of a cell's excess
volume one substep removes (0 turns the correction off). In the solver's units (pressure.py:
the right-hand side is ``-sum_a (u_a[i + e_a] - u_a[i])``, velocities times one cell) Eq. 1
adds ``beta e_c dx / dt`` to the right-hand side of cell c; the system and its
preconditioner are unchanged, so the one solve does both.

Cells whose mass is mostly grains take their share as a displacement instead, with
``beta_g`` = ``solver.granular_density_correction`` (the position-based form of Kugelstadt
et al.): after the flow's projection, on its labels (rigid groups SOLID),

    div d = beta_g e_c,     d = -grad q,     x_p += d(x_p)                              (2)

for the grains outside rigid cells, whose velocities are left as G2P made them. As a
velocity (Eq. 1) the correction would keep a heap's flanks flowing past what the yield
test allows; moved, the grains keep their bulk density and the heap its angle. Eq. 2 is
one more solve of the same system, to a loose tolerance. docs/pressure.md, "Density
correction", explains the choices and measures them.

P2G sees no particle beyond a wall, so _volume_fraction compensates the faces next to one:
a full cell against a wall reads phi = 1 too. Dust particles (the cloud's) are left out of a
cell's rest density where the materials' densities differ.
"""

import numpy as np
import taichi as ti

from simcore.solver.allocation import allocate
from simcore.solver.boundary import clear_faces
from simcore.solver.declarations import DENSITY as DENSITY_ARRAYS
from simcore.solver.device import run_serially
from simcore.solver.launch import Cells, Layout, cells, kernel
from simcore.solver.pressure import SELF_FLUID, SPAN
from simcore.solver.state import (
    DUST,
    FLUID,
    GRANULAR,
    GRID,
    NEIGHBOURS,
    PARTICLES,
    SOLID,
    Box,
    MacGrid,
    Particles,
    array,
    axis,
    box_cells,
)
from simcore.solver.transfer import corners, face_stencil, trilinear

# Eq. 1's e_c: phi_c - 1 clamped to [-LIMIT, LIMIT], then shrunk towards 0 by a band that
# lets the particles' sampling noise (a few percent a cell) go uncorrected: chasing it would
# stir the particles and, at the free surface, thin it out (measured in docs/pressure.md).
LIMIT = 0.5  # a cell twice full asks for no more than one 1.5 times full does
OVER_BAND = 0.15  # over-full: corrected beyond phi = 1.15
UNDER_BAND = 0.2  # under-full with fluid on all six sides: corrected below phi = 0.8
# Under-full cells next to air or against a solid wall are never pulled full: the first is
# the free surface, the second where material leaves a wall (boundary.enforce_solid_faces: a
# solid pushes, never pulls), and pulling material back into it held a water block leaving a
# wall at 0.95 of its speed (tests/solver/test_walls.py asks 0.98) and stirred still water.
DENSITY = Layout(fraction=Cells(ti.f32), grains=Cells(ti.i8), rest_density_of=array(dtype=ti.f32, ndim=1))
# The grains' displacement (Eq. 2) needs no precision: it removes a fraction of an excess that
# the bands already leave a margin around, so its solve stops at this relative residual.
DISPLACEMENT_TOLERANCE = 0.1
GRAIN_CELLS_ALL = 2  # DensityCorrection.grain_cells: every cell that holds material


class DensityCorrection:
    """The divergence source of Eq. 1 for one grid. ``prepare`` counts the particles' volume
    per cell (once a substep, after the cells are labelled); the pressure solver then calls
    ``add_to`` on its right-hand side (PressureSolver.project's ``source``)."""

    def __init__(self, strength: float, granular_strength: float, materials, grid: MacGrid,
                 only_grains: bool = False):
        """``only_grains``: nothing in the scene is or can turn liquid, so every cell that
        holds material is a grains' cell (no per-cell count of who carries its mass)."""
        self.strength = float(strength)
        self.granular_strength = float(granular_strength)
        self.dx = grid.dx
        vars(self).update(allocate(DENSITY_ARRAYS, cells=grid.shape, materials=len(materials)))
        densities = [m.density for m in materials] or [1.0]
        self.rest_density_of.from_numpy(np.array(densities, np.float32))
        # One rest density for the whole scene (a kernel constant), or 0: per cell, from its particles.
        self.uniform = float(densities[0]) if len(set(densities)) == 1 else 0.0
        self.pack = DENSITY.pack(fraction=self.fraction, grains=self.grains, rest_density_of=self.rest_density_of)
        self.has_grains = any(m.kind == "granular" for m in materials)
        # Which cells are the grains' (_volume_fraction): none, by their particles, or all.
        self.grain_cells = GRAIN_CELLS_ALL if only_grains and self.has_grains else int(self.has_grains)
        self.scale = 0.0  # dx / dt of the substep in progress
        self.solid_phi = grid.solid_phi

    def prepare(self, particles: Particles, grid: MacGrid, box, dt: float) -> None:
        """phi_c on the FLUID cells of ``box`` (boundary.classify_cells' box and labels, this
        substep's) from P2G's face masses, for a substep of ``dt`` seconds."""
        self.scale = self.dx / dt
        _volume_fraction(particles, grid, self.pack, self.uniform, self.grain_cells, box,
                         run_serially(box_cells(box)))

    @property
    def displaces_grains(self) -> bool:
        """Do grains take their correction as a displacement (Eq. 2)?"""
        return self.has_grains and self.granular_strength > 0.0

    def add_to(self, b, info, span, box, serial: bool) -> None:
        """b += beta e_c dx / dt (Eq. 1) on the solve's unknowns (``info``: pressure.py's
        stencil words, ``span``: its columns' k ranges), in the cells that are not mostly
        grains (those are displaced instead: displace_grains)."""
        if self.strength > 0.0:
            _add_source(b, self.fraction, self.grains, self.solid_phi, info, span, self.strength * self.scale,
                        0.0, box, serial)

    def displace_grains(self, pressure, grid: MacGrid, box) -> int:
        """Eq. 2: the displacement field d (into ``grid.u_next``, metres on the faces) whose
        divergence is beta_g e_c in the grains' cells and 0 elsewhere, d = -grad q, by one
        solve of ``pressure`` on the labels of its last solve, the flow's (rigid groups SOLID,
        so their faces keep d = 0); returns its CG iterations. G2P applies it
        (granular.g2p with ``displace``)."""
        clear_faces(grid.u_next, box)
        return pressure.project(grid.u_next, grid.label, box, self.potential, tolerance=DISPLACEMENT_TOLERANCE,
                                source=_GrainShare(self), same_labels=True)

    # -- checkpoint ---------------------------------------------------------------------
    def state(self) -> dict:
        """What the next substep reads of this one (the checkpoint's ``density_*``): the
        grains' displacement potential, its solve's warm start."""
        return {"potential": self.potential.to_numpy()}

    def restore(self, state: dict) -> None:
        self.potential.from_numpy(state["potential"])


class _GrainShare:
    """The source of displace_grains' solve: beta_g e_c dx in the grains' cells (Eq. 2's
    divergence times one cell, the unit of pressure.py's right-hand side for a field in
    metres), nothing elsewhere."""

    def __init__(self, correction: DensityCorrection):
        self.c = correction

    def add_to(self, b, info, span, box, serial: bool) -> None:
        c = self.c
        _add_source(b, c.fraction, c.grains, c.solid_phi, info, span, 0.0, c.granular_strength * c.dx, box, serial)


@ti.func
def is_solid(grid: ti.template(), I) -> bool:
    """Cell I is SOLID, or outside the grid (a domain wall)."""
    n = grid.label.shape
    solid = True
    if 0 <= I[0] < n[0] and 0 <= I[1] < n[1] and 0 <= I[2] < n[2]:
        solid = grid.label[I] == SOLID
    return solid


@ti.func
def rest_density(particles: ti.template(), grid: ti.template(), density: ti.template(), I):
    """The rest density of cell I's own particles (binning.py's bins), sum m / sum m / rho, and
    whether grains (the GRANULAR phase) carry at least half of their mass."""
    n = grid.label.shape
    f = (I[0] * n[1] + I[1]) * n[2] + I[2]
    mass, volume, grain_mass = 0.0, 0.0, 0.0
    for q in range(grid.cell_start[f], grid.cell_start[f] + grid.particle_count[I]):
        p = particles.sorted[q]
        if particles.phase[p] != DUST:
            mass += particles.mass[p]
            volume += particles.mass[p] / density.rest_density_of[ti.cast(particles.material[p], ti.i32)]
            if particles.phase[p] == GRANULAR:
                grain_mass += particles.mass[p]
    rho = density.rest_density_of[0]
    if volume > 0.0:
        rho = mass / volume
    return rho, 2.0 * grain_mass >= mass and grain_mass > 0.0


@kernel
def _volume_fraction(particles: PARTICLES.type, grid: GRID.type, density: DENSITY.type, uniform: ti.f32,
                     grain_cells: ti.i32, box: Box, serial: ti.template()):
    """phi_c = sum_p W V_p / dx^3 from P2G's face masses, m_a = sum_p W_a m_p (Eq. 3): the
    mean over the cell's six faces of m_a / (rho_c dx^3), rho_c the rest density (``uniform``,
    or its particles' when 0). P2G sees no particle beyond a wall: a wall face's mass counts
    twice (a particle reaches it from one side only), and a face whose cell has a wall across
    a tangential axis is divided by 1 - 1/8 a wall side (the share of its trilinear weight
    that lies in the wall), so that an evenly filled cell reads 1 against walls too.
    ``grains`` marks the cells whose mass is mostly grains: none (``grain_cells`` 0), those
    whose particles say so (1), or every FLUID cell (GRAIN_CELLS_ALL)."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        lohi = grid.fluid_span[i, j]
        for k in range(lohi[0], lohi[1]):
            I = ti.Vector([i, j, k])
            phi = 0.0
            if grid.label[I] == FLUID:
                walls = ti.Vector([0.0, 0.0, 0.0])  # solid sides per axis
                lo_wall = ti.Vector([0, 0, 0])
                hi_wall = ti.Vector([0, 0, 0])
                for a in ti.static(range(3)):
                    e = ti.Vector.unit(3, a, ti.i32)
                    lo_wall[a] = ti.cast(is_solid(grid, I - e), ti.i32)
                    hi_wall[a] = ti.cast(is_solid(grid, I + e), ti.i32)
                    walls[a] = lo_wall[a] + hi_wall[a]
                for a in ti.static(range(3)):
                    m = ti.static(axis(grid, "m", a))
                    e = ti.Vector.unit(3, a, ti.i32)
                    face = 0.5 * ((1 + lo_wall[a]) * m[I] + (1 + hi_wall[a]) * m[I + e])
                    for b in ti.static(range(3)):
                        if ti.static(b != a):
                            face /= 1.0 - 0.125 * walls[b]
                    phi += face
                rho = uniform
                mostly_grains = grain_cells == GRAIN_CELLS_ALL
                if rho <= 0.0 or grain_cells == 1:
                    rho_c, grains_c = rest_density(particles, grid, density, I)
                    if grain_cells == 1:
                        mostly_grains = grains_c
                    if rho <= 0.0:
                        rho = rho_c
                phi /= 3.0 * rho * grid.dx**3
                density.grains[I] = ti.cast(mostly_grains, ti.i8)
            density.fraction[I] = phi


@kernel
def _add_source(b: cells(ti.f32), fraction: cells(ti.f32), grains: cells(ti.i8), solid_phi: cells(ti.f32),
                info: cells(ti.i32), span: cells(SPAN, 2), scale: ti.f32, grain_scale: ti.f32, box: Box,
                serial: ti.template()):
    """b += scale e_c (Eq. 1) on the unknowns of pressure.py's stencil words: over-full cells
    everywhere, under-full ones only where no neighbour is AIR or a wall (an under-full cell
    at the free surface is the surface, at a wall material leaving it), with the bands of the
    module's constants."""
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
                    surface = fluid < ((code >> 8) & 7)  # an AIR neighbour
                    if not surface and fluid < 6:
                        surface = against_wall(solid_phi, ti.Vector([i, j, k]))
                    e = 0.0 if surface else ti.min(ti.max(e, -LIMIT) + UNDER_BAND, 0.0)
                b[i, j, k] += (grain_scale if grains[i, j, k] != 0 else scale) * e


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


@ti.func
def displacement(grid: ti.template(), x):
    """Eq. 2's d at x, trilinear from the faces of grid.u_next as G2P's velocity is
    (transfer.face_stencil: walls are free-slip ghosts): a grain's move, G2P adds it
    (granular._g2p)."""
    inv_dx = 1.0 / grid.dx
    shift = ti.math.vec3(0.0)
    for a in ti.static(range(3)):
        d = ti.static(axis(grid, "u_next", a))
        lo, hi, f = face_stencil(d, x, grid.origin, inv_dx, a)
        shift[a] = trilinear(corners(d, lo, hi), f)[0]
    return shift
