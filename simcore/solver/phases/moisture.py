"""Moisture: diffusion between particles and the granular-liquid transition (paper §5.4).

Algorithm 1, lines 17-18 and 24-25, once per substep after G2P: particles to cells (Eq. 19),
one implicit diffusion step on the grid (Eq. 20), the change back to the particles keeping the
water exactly, evaporation, and the phase flags (Eq. 21). docs/moisture.md explains each step,
what is conserved and the limits.
"""

import math

import numpy as np
import taichi as ti

from simcore.solver.allocation import allocate
from simcore.solver.boundary import clamped_stencil, corner_weight, sample_cells
from simcore.solver.declarations import MOISTURE as MOISTURE_ARRAYS
from simcore.solver.launch import Cells, Layout, kernel
from simcore.solver.pressure import PressureSolver
from simcore.solver.state import (
    DUST,
    FLUID,
    GRANULAR,
    GRID,
    LIQUID,
    PARTICLES,
    SOLID,
    Box,
    MacGrid,
    Particles,
    array,
)

PHI_MIN = 0.25  # a cell takes part in Eq. 20 when its particles fill at least this fraction of it
SUBCELL_RATE = 12.0  # the particles' sub-cell deviation decays at SUBCELL_RATE gamma / dx^2 (see module doc)

# The moisture's arrays (Moisture): cell fields, and per material its density and whether it
# turns liquid (indexed by a particle's ``material``). ``unknowns`` is Moisture.label: a
# kernel's packs must not share an array's name (Taichi 1.7 mixes them up), and GRID has a
# ``label``.
MOISTURE = Layout(
    water=Cells(ti.f32), before=Cells(ti.f32), gain=Cells(ti.f32),
    filled=Cells(ti.f32), unknowns=Cells(ti.i8), density_of=array(dtype=ti.f32, ndim=1),
    turns_liquid=array(dtype=ti.i8, ndim=1))


@ti.func
def cell_stencil(grid: ti.template(), x):
    """P2G's trilinear stencil of cell centres around x (clamped into the grid, as
    boundary.sample_cells reads it): the lower corner and the fractions."""
    base, f, _ = clamped_stencil(grid.label.shape, (x - grid.origin) / grid.dx - 0.5)
    return base, f


class Moisture:
    """The moisture field of one grid and the phase flags it sets. Kernels take its arrays as
    a ``MOISTURE.type`` argument (its ``pack``)."""

    def __init__(self, settings, materials, grid: MacGrid, deterministic: bool = False):
        """``deterministic``: Eq. 19's splat runs on one thread, so its float atomic adds come in
        the particles' order (docs/reliability.md, *Repeatable bakes*)."""
        self.settings = settings
        self.serial = bool(deterministic)
        self.dx = grid.dx
        shape = grid.shape
        vars(self).update(allocate(MOISTURE_ARRAYS, cells=shape, materials=len(materials)))
        for values in (self.water, self.before, self.gain, self.filled):
            values.fill(0.0)
        self.label.fill(SOLID)
        self.density_of.from_numpy(np.array([m.density for m in materials] or [1.0], np.float32))
        self.turns_liquid.from_numpy(np.array([m.kind == "granular" for m in materials] or [0], np.int8))
        self._last_box = None
        self.pack = MOISTURE.pack(unknowns=self.label,
                                  **{name: getattr(self, name) for name in MOISTURE.members if name != "unknowns"})

    def step(self, particles: Particles, grid: MacGrid, pressure: PressureSolver, dt: float, box) -> int:
        """Lines 17-18 and 24-25 (Eq. 19-21) inside ``box`` (every particle's cell and one
        more); returns the CG iterations of Eq. 20."""
        self.to_grid(particles, grid, box)
        iterations = self.diffuse(pressure, dt, box)
        self.to_particles(particles, grid, dt, box)
        return iterations

    def to_grid(self, particles: Particles, grid: MacGrid, box) -> None:
        """Eq. 19: the particles' moisture and filled fraction at the cell centres."""
        reset = _union(box, self._last_box)
        self._last_box = box
        _clear(self, reset)
        _splat(particles, grid, self, self.serial)
        self.concentrate(box)

    def concentrate(self, box) -> None:
        """M_g from the sums of Eq. 19, and which cells are unknowns of Eq. 20."""
        _concentration(self, box)

    def diffuse(self, pressure: PressureSolver, dt: float, box) -> int:
        """Eq. 20: one backward-Euler step of the cell moisture; returns the CG iterations."""
        if self.settings.gamma <= 0.0:
            return 0
        return pressure.diffuse(self.water, self.label, screening(self.settings.gamma, dt, self.dx), box)

    def to_particles(self, particles: Particles, grid: MacGrid, dt: float, box) -> None:
        """Eq. 20's change back to the particles, evaporation, and Eq. 21's phase flags."""
        s = self.settings
        relax = 1.0 - math.exp(-SUBCELL_RATE * s.gamma * dt / self.dx**2)
        _gain(self, box)
        _gather(particles, grid, self, relax, math.exp(-s.evaporation * dt), s.evaporation > 0.0, s.threshold,
                s.threshold - s.hysteresis)


    def state(self) -> dict:
        """What the next substep reads of this one (the checkpoint's ``moisture_*``): the box
        whose cells it clears first (to_grid), all -1 before the first substep. The fields
        themselves are rebuilt from the particles each substep."""
        return {"last_box": np.array(self._last_box if self._last_box is not None else (-1,) * 6, np.int32)}

    def restore(self, state: dict) -> None:
        box = tuple(int(v) for v in state["last_box"])
        self._last_box = None if box[0] < 0 else box


def screening(gamma: float, dt: float, dx: float) -> float:
    """Eq. 20 as the screened Poisson problem of PressureSolver.diffuse: (c + A) M = c M_old
    with A the 7-point Laplacian times dx^2 and c = dx^2 / (gamma dt)."""
    return dx * dx / (gamma * dt)


def _union(a, b):
    if b is None:
        return a
    return tuple(min(a[i], b[i]) for i in range(3)) + tuple(max(a[i], b[i]) for i in range(3, 6))


@kernel
def _clear(moisture: MOISTURE.type, box: Box):
    for i, j, k in ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5])):
        moisture.water[i, j, k] = 0.0
        moisture.filled[i, j, k] = 0.0
        moisture.unknowns[i, j, k] = SOLID


@kernel
def _splat(particles: PARTICLES.type, grid: GRID.type, moisture: MOISTURE.type, serial: ti.template()):
    """Eq. 19's sums: sum W V M and sum W V at the cell centres around each grain and liquid
    particle (V = m / rho), the filled fraction in units of dx^3."""
    ti.loop_config(serialize=serial)
    for p in range(particles.count[None]):
        if particles.phase[p] != DUST:
            volume = particles.mass[p] / moisture.density_of[ti.cast(particles.material[p], ti.i32)] / grid.dx**3
            base, f = cell_stencil(grid, particles.x[p])
            for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
                I = base + ti.Vector([di, dj, dk])
                w = corner_weight(f, di, dj, dk) * volume
                moisture.water[I] += w * particles.moisture[p]
                moisture.filled[I] += w


@kernel
def _concentration(moisture: MOISTURE.type, box: Box):
    """Eq. 19, M_g = sum W V M / sum W V, in every cell that particles reach; those filled
    enough to diffuse are the unknowns of Eq. 20 (FLUID)."""
    for i, j, k in ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5])):
        m = 0.0
        if moisture.filled[i, j, k] > 0.0:
            m = moisture.water[i, j, k] / moisture.filled[i, j, k]
        if moisture.filled[i, j, k] >= PHI_MIN:
            moisture.unknowns[i, j, k] = FLUID
        moisture.water[i, j, k] = m
        moisture.before[i, j, k] = m


@kernel
def _gain(moisture: MOISTURE.type, box: Box):
    """Eq. 20's change per unit of filled fraction, dM_g / phi_g, on its unknowns (0 elsewhere):
    a particle's share of cell g's new water is its weight times this."""
    for i, j, k in ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5])):
        g = 0.0
        if moisture.unknowns[i, j, k] == FLUID:
            g = (moisture.water[i, j, k] - moisture.before[i, j, k]) / moisture.filled[i, j, k]
        moisture.gain[i, j, k] = g


@kernel
def _gather(particles: PARTICLES.type, grid: GRID.type, moisture: MOISTURE.type, relax: ti.f32, keep: ti.f32,
            evaporate: ti.template(), wet: ti.f32, dry: ti.f32):
    """Eq. 20's change back to the particles (each its share of its cells' water), the decay of
    their sub-cell deviation from the grid's field, evaporation next to air, and Eq. 21."""
    top = ti.Vector(grid.label.shape) - 1
    for p in range(particles.count[None]):
        # (Locals are not named like a pack's members, x, c, phase: Taichi forbids that.)
        phase_p = particles.phase[p]
        if phase_p != DUST:
            xp = particles.x[p]
            m = particles.moisture[p]
            m += sample_cells(moisture.gain, grid, xp) + relax * (sample_cells(moisture.before, grid, xp) - m)
            if ti.static(evaporate):
                cell = ti.min(ti.max(ti.cast(ti.floor((xp - grid.origin) / grid.dx), ti.i32), 0), top)
                if grid.exposed[cell] == 1:
                    m *= keep
            m = ti.min(ti.max(m, 0.0), 1.0)
            particles.moisture[p] = m
            if moisture.turns_liquid[ti.cast(particles.material[p], ti.i32)] == 1:  # Eq. 21
                if phase_p == GRANULAR and m >= wet:
                    particles.phase[p] = ti.cast(LIQUID, ti.u8)
                elif phase_p == LIQUID and m < dry:
                    particles.phase[p] = ti.cast(GRANULAR, ti.u8)
