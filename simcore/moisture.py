"""Moisture: diffusion between particles and the granular-liquid transition (paper §5.4).

Algorithm 1, lines 17-18 and 24-25, once per substep after G2P (the particles are where
P2G binned them):

1. Eq. 19, particles to cell centres: ``M_g = sum_i W_i M_i / sum_i W_i`` over the grains and
   liquid particles around the centre (dust particles and the cloud carry none), with the
   trilinear weights of P2G times the particle's volume ``V_i = m_i / rho_i``. The cell's
   filled fraction ``phi_g = sum_i W_i V_i / dx^3`` is kept.
2. Eq. 20, one backward-Euler step of ``dM/dt = gamma laplacian M`` over the cells at least
   ``PHI_MIN`` full, solved by the project's MGPCG as a screened Poisson problem
   (``pressure.PressureSolver.diffuse``); every other cell, air and solids are walls (no
   flux), so the step keeps ``sum_g M_g`` up to the solver's tolerance.
3. Back to particles as an increment, ``M_i += sum_g W_ig dM_g / phi_g``: particle i takes
   its share of the water that came into cell g, so ``sum_i V_i M_i`` (the water) is kept
   exactly by the transfer (``sum_i W_ig V_i = phi_g dx^3``). A partly filled cell changes
   faster than the grid step assumed (it holds less material).
   What the grid cannot see, a particle's deviation from the interpolated ``M_g`` (sub-cell
   detail), decays as diffusion would decay it: at the rate of the grid's fastest mode,
   ``12 gamma / dx^2``, toward ``sum_g W_ig M_g``. That relaxation keeps the water exactly
   too (``sum_i V_i sum_g W_ig M_g = sum_g M_g phi_g dx^3 = sum_i V_i M_i``), and with
   ``gamma = 0`` nothing changes. The result is clamped to [0, 1].
4. Evaporation (optional): particles in cells next to air lose ``M *= exp(-e dt)``.
5. Eq. 21: a grain whose moisture reaches ``M_th`` becomes a liquid particle (phase 2); a
   liquid particle of a granular material whose moisture falls below ``M_th - hysteresis``
   becomes a grain again. Liquid materials' particles stay liquid (they carry moisture to
   the grains they touch); dust particles never become liquid.
"""

import math

import numpy as np
import taichi as ti

from .boundary import clamped_stencil, corner_weight, sample_cells
from .pressure import PressureSolver
from .state import DUST, FLUID, GRANULAR, LIQUID, SOLID, MacGrid, Particles

PHI_MIN = 0.25  # a cell takes part in Eq. 20 when its particles fill at least this fraction of it
SUBCELL_RATE = 12.0  # the particles' sub-cell deviation decays at SUBCELL_RATE gamma / dx^2 (see module doc)


@ti.func
def cell_stencil(grid: ti.template(), x):
    """P2G's trilinear stencil of cell centres around x (clamped into the grid, as
    boundary.sample_cells reads it): the lower corner and the fractions."""
    base, f, _ = clamped_stencil(grid.label.shape, (x - grid.origin) / grid.dx - 0.5)
    return base, f


class Moisture:
    """The moisture field of one grid and the phase flags it sets."""

    def __init__(self, settings, materials, grid: MacGrid):
        self.settings = settings
        self.dx = grid.dx
        shape = grid.shape
        self.water = ti.field(ti.f32, shape=shape)  # sum W V M, then M_g (Eq. 19)
        self.before = ti.field(ti.f32, shape=shape)  # M_g before Eq. 20
        self.gain = ti.field(ti.f32, shape=shape)  # Eq. 20's change per unit of filled fraction
        self.filled = ti.field(ti.f32, shape=shape)  # sum W V / dx^3
        self.label = ti.field(ti.i8, shape=shape)  # FLUID: an unknown of Eq. 20
        self.label.fill(SOLID)
        self.density_of = ti.field(ti.f32, shape=max(1, len(materials)))
        self.density_of.from_numpy(np.array([m.density for m in materials] or [1.0], np.float32))
        self.turns_liquid = ti.field(ti.i8, shape=max(1, len(materials)))  # granular materials
        self.turns_liquid.from_numpy(np.array([m.kind == "granular" for m in materials] or [0], np.int8))
        self._last_box = None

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
        _clear(self.water, self.filled, self.label, reset)
        _splat(particles, grid, self.water, self.filled, self.density_of)
        self.concentrate(box)

    def concentrate(self, box) -> None:
        """M_g from the sums of Eq. 19, and which cells are unknowns of Eq. 20."""
        _concentration(self.water, self.before, self.filled, self.label, box)

    def diffuse(self, pressure: PressureSolver, dt: float, box) -> int:
        """Eq. 20: one backward-Euler step of the cell moisture; returns the CG iterations."""
        if self.settings.gamma <= 0.0:
            return 0
        return pressure.diffuse(self.water, self.label, screening(self.settings.gamma, dt, self.dx), box)

    def to_particles(self, particles: Particles, grid: MacGrid, dt: float, box) -> None:
        """Eq. 20's change back to the particles, evaporation, and Eq. 21's phase flags."""
        s = self.settings
        relax = 1.0 - math.exp(-SUBCELL_RATE * s.gamma * dt / self.dx**2)
        _gain(self.water, self.before, self.filled, self.label, self.gain, box)
        _gather(particles, grid, self.gain, self.before, self.turns_liquid, relax, math.exp(-s.evaporation * dt),
                s.evaporation > 0.0, s.threshold, s.threshold - s.hysteresis)


def screening(gamma: float, dt: float, dx: float) -> float:
    """Eq. 20 as the screened Poisson problem of PressureSolver.diffuse: (c + A) M = c M_old
    with A the 7-point Laplacian times dx^2 and c = dx^2 / (gamma dt)."""
    return dx * dx / (gamma * dt)


def _union(a, b):
    if b is None:
        return a
    return tuple(min(a[i], b[i]) for i in range(3)) + tuple(max(a[i], b[i]) for i in range(3, 6))


@ti.kernel
def _clear(water: ti.template(), filled: ti.template(), label: ti.template(), box: ti.types.vector(6, ti.i32)):
    for i, j, k in ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5])):
        water[i, j, k] = 0.0
        filled[i, j, k] = 0.0
        label[i, j, k] = SOLID


@ti.kernel
def _splat(particles: ti.template(), grid: ti.template(), water: ti.template(), filled: ti.template(),
           density_of: ti.template()):
    """Eq. 19's sums: sum W V M and sum W V at the cell centres around each grain and liquid
    particle (V = m / rho), the filled fraction in units of dx^3."""
    for p in range(particles.count[None]):
        if particles.phase[p] != DUST:
            volume = particles.mass[p] / density_of[ti.cast(particles.material[p], ti.i32)] / grid.dx**3
            base, f = cell_stencil(grid, particles.x[p])
            for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
                I = base + ti.Vector([di, dj, dk])
                w = corner_weight(f, di, dj, dk) * volume
                water[I] += w * particles.moisture[p]
                filled[I] += w


@ti.kernel
def _concentration(water: ti.template(), before: ti.template(), filled: ti.template(), label: ti.template(),
                   box: ti.types.vector(6, ti.i32)):
    """Eq. 19, M_g = sum W V M / sum W V, in every cell that particles reach; those filled
    enough to diffuse are the unknowns of Eq. 20 (FLUID)."""
    for i, j, k in ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5])):
        m = 0.0
        if filled[i, j, k] > 0.0:
            m = water[i, j, k] / filled[i, j, k]
        if filled[i, j, k] >= PHI_MIN:
            label[i, j, k] = FLUID
        water[i, j, k] = m
        before[i, j, k] = m


@ti.kernel
def _gain(moisture: ti.template(), before: ti.template(), filled: ti.template(), label: ti.template(),
          gain: ti.template(), box: ti.types.vector(6, ti.i32)):
    """Eq. 20's change per unit of filled fraction, dM_g / phi_g, on its unknowns (0 elsewhere):
    a particle's share of cell g's new water is its weight times this."""
    for i, j, k in ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5])):
        g = 0.0
        if label[i, j, k] == FLUID:
            g = (moisture[i, j, k] - before[i, j, k]) / filled[i, j, k]
        gain[i, j, k] = g


@ti.kernel
def _gather(particles: ti.template(), grid: ti.template(), gain: ti.template(), before: ti.template(),
            turns_liquid: ti.template(), relax: ti.f32, keep: ti.f32, evaporate: ti.template(), wet: ti.f32,
            dry: ti.f32):
    """Eq. 20's change back to the particles (each its share of its cells' water), the decay of
    their sub-cell deviation from the grid's field, evaporation next to air, and Eq. 21."""
    top = ti.Vector(grid.label.shape) - 1
    for p in range(particles.count[None]):
        phase = particles.phase[p]
        if phase != DUST:
            x = particles.x[p]
            m = particles.moisture[p]
            m += sample_cells(gain, grid, x) + relax * (sample_cells(before, grid, x) - m)
            if ti.static(evaporate):
                c = ti.min(ti.max(ti.cast(ti.floor((x - grid.origin) / grid.dx), ti.i32), 0), top)
                if grid.exposed[c] == 1:
                    m *= keep
            m = ti.min(ti.max(m, 0.0), 1.0)
            particles.moisture[p] = m
            if turns_liquid[ti.cast(particles.material[p], ti.i32)] == 1:  # Eq. 21
                if phase == GRANULAR and m >= wet:
                    particles.phase[p] = ti.cast(LIQUID, ti.u8)
                elif phase == LIQUID and m < dry:
                    particles.phase[p] = ti.cast(GRANULAR, ti.u8)
