"""The granular phase: rigid-plastic Drucker-Prager flow (paper §4.1, after Zhu & Bridson 2005).

Algorithm 1, lines 11-15, around a second pressure projection (step.py): the yield test
(Eq. 7-10), rigid groups found by a lock-free union-find and moved as rigid bodies (Eq. 11),
and the frictional stress's flow (Eq. 8, 12); the liquid phase's yield condition (§4.3, mud)
runs through the same steps. docs/granular.md explains the steps, the signs and units, and
where this departs from the paper.
"""

import math
from contextlib import contextmanager

import numpy as np
import taichi as ti

from simcore.solver.advection import midpoint_step
from simcore.solver.allocation import allocate
from simcore.solver.binning import cell_of, flat, unflat
from simcore.solver.boundary import copy_axis_faces, copy_faces
from simcore.solver.declarations import DTYPES
from simcore.solver.declarations import GRANULAR as GRANULAR_ARRAYS
from simcore.solver.density import displacement
from simcore.solver.launch import Cells, Layout, cells, kernel
from simcore.solver.reductions import ACC, ACC_NAME
from simcore.solver.state import (
    AIR,
    FLUID,
    GRID,
    LIQUID,
    NEIGHBOURS,
    PARTICLES,
    SOLID,
    Box,
    MacGrid,
    Particles,
    array,
    axis,
    axis_members,
    face_offset,
    per_axis,
)
from simcore.solver.state import GRANULAR as GRAINS
from simcore.solver.transfer import g2p_particle, in_bounds

REPOSE_CALIBRATION = 0.82  # see friction_slope
NU_MAX = 1.0  # the frictional viscosity's cap, in dx^2 / dt: what Eq. 10 allows a flowing cell
FLOW_ITERATIONS = 4  # Eq. 12 in this many explicit sweeps of dt / FLOW_ITERATIONS (stable: see flow)
RIGID_STRAIN = 1e-5  # |D|_F dt below this is round-off: the cell is rigid
STILL_SOLID = 1e-6  # m/s: a solid moving slower than this holds a rigid group still


def friction_slope(friction_angle: float) -> float:
    """The slope k of the Drucker-Prager cone, |sigma_f|_F = k p (Eq. 8, where the paper has k = sqrt(3) sin Phi).

    We match the Drucker-Prager cone to Mohr-Coulomb in plane shear, where the shear stress
    is |sigma_f|_F / sqrt(2): k = sqrt(2) tan(Phi) makes a sheared layer slide exactly when
    tau / p = tan(Phi), so that Phi is the angle of repose an artist asks for, scaled by
    REPOSE_CALIBRATION, measured with the poured heap of tests/solver/phases/test_granular.py at 64 cells
    (docs/granular.md, *Calibration*): the rigid test (Eq. 10) freezes slow avalanches a
    little early, which steepens heaps. With it heaps settle within about 1 degree of Phi
    for Phi = 30 and 40; with the paper's sqrt(3) sin(Phi) they come out several degrees
    too steep for Phi = 30.
    """
    return REPOSE_CALIBRATION * math.sqrt(2.0) * math.tan(math.radians(friction_angle))


def yield_parameters(material) -> np.ndarray:
    """(yields, k, c / rho, viscosity) of a material's particles: row 0 for grains and dust
    particles (granular materials only), row 1 for the liquid phase (its ``liquid_*`` keys;
    all zero, the phase is a plain liquid that does not yield)."""
    dry = (1.0, friction_slope(material.friction_angle), material.cohesion / material.density, 0.0) \
        if material.kind == "granular" else (0.0, 0.0, 0.0, 0.0)
    wet = (float(material.viscous_liquid), friction_slope(material.liquid_friction_angle),
           material.liquid_cohesion / material.density, material.liquid_viscosity)
    return np.array([dry, wet])


@ti.func
def centred(pack: ti.template(), name: ti.template(), I):
    """The mean of cell I's two faces per axis of the face arrays ``name`` of ``pack``."""
    v = ti.math.vec3(0.0)
    for a in ti.static(range(3)):
        u = ti.static(axis(pack, name, a))
        v[a] = 0.5 * (u[I] + u[I + ti.Vector.unit(3, a, ti.i32)])
    return v


@ti.func
def cell_velocity(grid: ti.template(), I):
    """The velocity at the centre of cell I: the mean of its two faces per axis."""
    return centred(grid, "u", I)


@ti.func
def find(parent: ti.template(), f: ti.i32) -> ti.i32:
    """The root of cell f's group (no path compression: other threads may be hooking)."""
    g = f
    while parent[g] != g:
        g = parent[g]
    return g


# The solver's arrays (GranularSolver), named as its attributes; ``cell_mass`` and
# ``rigid_count`` are not ``mass`` and ``count`` because Taichi 1.7 tells the ndarrays of a
# kernel's argument packs apart by their member names alone, and PARTICLES has those two.
GRANULAR = Layout(
    yield_of=array(dtype=ti.types.vector(4, ti.f32), ndim=2), supported=Cells(ti.i8),
    friction_slope=Cells(ti.f32), cohesion=Cells(ti.f32),
    viscosity=Cells(ti.f32), cell_mass=Cells(ti.f32), rigid=Cells(ti.i8),
    nu=Cells(ti.f32), **per_axis("u_star", ti.f32), s_flow=Cells(ti.f32),
    parent=array(dtype=ti.i32, ndim=1), g_mass=array(dtype=ACC, ndim=1),
    g_mr=array(dtype=ti.types.vector(3, ACC), ndim=1), g_mu=array(dtype=ti.types.vector(3, ACC), ndim=1),
    g_mrxu=array(dtype=ti.types.vector(3, ACC), ndim=1),
    g_mrr=array(dtype=ti.types.matrix(3, 3, ACC), ndim=1), g_held=array(dtype=ti.i32, ndim=1),
    pocket=array(dtype=ti.i32, ndim=1), vented=array(dtype=ti.i32, ndim=1),
    g_normal=array(dtype=ti.types.vector(4, ACC), ndim=1), g_vsolid=array(dtype=ti.types.vector(3, ACC), ndim=1),
    g_push=array(dtype=ti.types.vector(3, ACC), ndim=1), g_impulse=array(dtype=ti.types.vector(3, ACC), ndim=1),
    g_grip=array(dtype=ti.types.vector(3, ACC), ndim=1), rigid_count=array(dtype=ti.i32, ndim=1))


class GranularSolver:
    """Per-cell granular properties, the yield test, rigid groups and frictional flow of one grid.
    Kernels take it as a ``GRANULAR.type`` argument (its ``pack``)."""

    def __init__(self, grid: MacGrid, materials, wall_friction: float, gravity, deterministic: bool = False):
        """``deterministic``: the groups' sums (float atomic adds from many columns into one
        group's) run on one thread, so they add in one order (docs/reliability.md)."""
        shape = grid.shape
        self.serial_sums = bool(deterministic)
        # Per material (Scene.materials order) and phase slot (0: grains and dust particles,
        # 1: the liquid phase, paper §4.3): whether its particles yield, the friction
        # slope k (Eq. 8), c / rho and a kinematic viscosity (Eq. 12).
        vars(self).update(allocate(GRANULAR_ARRAYS, cells=shape, materials=len(materials)))
        self.yield_of.from_numpy(np.array([yield_parameters(m) for m in materials] or [np.zeros((2, 4))],
                                          np.float32))
        self.wall_friction = float(wall_friction)
        g = np.asarray(gravity, float)
        self.gravity = float(np.linalg.norm(g))  # m/s^2, for _release_unsupported
        self.down = ti.math.vec3(*(g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else g))
        # The grid axis closest to gravity and the step along it (-1 for -Z), for _support.
        self.down_axis = int(np.argmax(np.abs(g))) if np.linalg.norm(g) > 0 else -1
        self.down_step = int(np.sign(g[self.down_axis])) if self.down_axis >= 0 else 0
        self.pack = GRANULAR.pack(
            **axis_members("u_star", self.u_star),
            **{name: getattr(self, name) for name in GRANULAR.members if hasattr(self, name)})

    def mark_cells(self, particles: Particles, grid: MacGrid, box) -> None:
        """Set ``grid.granular`` and the cells' granular properties from the binned particles
        (after P2G and classify_cells)."""
        _mark_cells(particles, grid, self, box)

    def save_predicted(self, grid: MacGrid, box) -> None:
        """Keep the velocities about to be projected (after gravity, before the walls: the
        faces on solids are never read back, _rigid_faces, but their approach is part of the
        normal force of _contact_load)."""
        copy_faces(grid.u, self.u_star, box)

    def rigidify(self, grid: MacGrid, s, dt: float, box) -> None:
        """Lines 11-13 on the projected velocities of ``grid`` (``s``: the projection's
        kinematic pressure, an ndarray of the grid's cells): the yield test, the rigid groups
        and their motion (Eq. 7, 9-11). The faces of rigid groups take their motion; every
        other face goes back to its velocity before the projection, for the second
        projection (rigid_as_solid)."""
        _yield_test(grid, self, s, dt, box)
        self._label_groups(grid, box, moments=False)  # which groups are held
        if self.down_axis >= 0:
            _support(grid, self, self.down, self.wall_friction, self.down_axis, self.down_step, box)
            _release_unsupported(grid, self, self.gravity, box)
        _flowing_cells(grid, self, box)
        _components(grid, self.pocket, AHEAD_6, box)
        _seal_pockets(grid, self, box)
        self._label_groups(grid, box)
        _contact_load(grid, self, s, self.down, self.wall_friction, box, self.serial_sums)
        _rigid_motion(grid, self, self.down * (self.gravity * dt), box)
        _rigid_faces(grid, self, box)

    def _label_groups(self, grid: MacGrid, box, moments: bool = True) -> None:
        """The rigid cells' groups, whether each is held and (``moments``) their sums."""
        _start_groups(grid, self, box)
        _components(grid, self.parent, AHEAD_6, box)
        _accumulate(grid, self, self.down, self.wall_friction, moments, box, self.serial_sums)

    @contextmanager
    def rigid_as_solid(self, grid: MacGrid, box):
        """Within the block, rigid cells are labelled SOLID (their faces carry the groups'
        rigid motion), so that a second projection makes the flowing material incompressible
        against them and gives the pressure that carries it; on exit they are FLUID again."""
        _relabel_rigid(grid.label, self.rigid, SOLID, box)
        try:
            yield
        finally:
            _relabel_rigid(grid.label, self.rigid, FLUID, box)

    def flow(self, grid: MacGrid, dt: float, box) -> None:
        """Lines 14-15: the frictional stress (Eq. 8) from the second projection's pressure
        (``s_flow``) decelerates the flowing material (Eq. 12)."""
        _viscosity(grid, self, dt, box)
        for _ in range(FLOW_ITERATIONS):
            _frictional_flow(grid, self, dt / FLOW_ITERATIONS, box)

    def g2p(self, particles: Particles, grid: MacGrid, transfer, displace: bool = False) -> None:
        """Line 23 with ``transfer``'s scheme (Eq. 5-6); particles in a rigid cell take its
        group's motion exactly instead (Eq. 11 at the particle, and its gradient as APIC's c),
        rather than an interpolation that near the group's surface would mix in extrapolated
        air faces. With ``displace``, the grains outside rigid cells also move by the density
        correction's displacement (density.displace_grains, Eq. 2 there), their velocities
        untouched."""
        _g2p(particles, grid, self, transfer.mode, transfer.flip_blend, bool(displace))

    def advect(self, particles: Particles, grid: MacGrid, dt: float) -> None:
        """Algorithm 1, line 1: particles of the last substep's rigid groups turn and move
        with their group exactly (their cells and groups are still those of that substep:
        nothing has moved since); the others by advection.midpoint_step."""
        _advect(particles, grid, self, dt)

    # -- checkpoint ---------------------------------------------------------------------
    def state(self) -> dict:
        """What the next substep reads of this one (the checkpoint's ``granular_*``): the
        rigid flags and the support flags of every cell (stale ones outside the last box
        included: _support reads the cell under the box), the second projection's pressure
        (its warm start), and the rigid groups that line 1 moves the particles with (advect):
        each rigid cell's root, each root's centre, velocity and angular velocity."""
        rigid = self.rigid.to_numpy()
        members = np.flatnonzero(rigid).astype(np.int32)  # flat (C order) cell indices
        parent = np.zeros(len(members), np.int32)
        if len(members):
            _parents_of(self, members, parent)
        roots = np.unique(parent)
        motion = np.zeros((len(roots), 3, 3), DTYPES[ACC_NAME])  # per root: c, v, w (reductions.ACC)
        if len(roots):
            _motion_of(self, roots, motion)
        return {"rigid": rigid, "supported": self.supported.to_numpy(), "s_flow": self.s_flow.to_numpy(),
                "rigid_cells": members, "rigid_parent": parent, "roots": roots, "motion": motion}

    def restore(self, state: dict) -> None:
        """The inverse of :meth:`state`."""
        self.rigid.from_numpy(state["rigid"])
        self.supported.from_numpy(state["supported"])
        self.s_flow.from_numpy(state["s_flow"])
        self.parent.fill(-1)
        if len(state["rigid_cells"]):
            _set_parents(self, np.ascontiguousarray(state["rigid_cells"], np.int32),
                         np.ascontiguousarray(state["rigid_parent"], np.int32))
        if len(state["roots"]):
            _set_motion(self, np.ascontiguousarray(state["roots"], np.int32),
                        np.ascontiguousarray(state["motion"], DTYPES[ACC_NAME]))

    def count_rigid(self, grid: MacGrid, box) -> tuple[int, int]:
        """(rigid cells, rigid groups) of the last step, for tests and statistics."""
        _count_rigid(grid, self, box)
        counts = self.rigid_count.to_numpy()
        return int(counts[0]), int(counts[1])


# Each kernel loops over a box of cells: (i, j) in parallel, k serially.
@kernel
def _mark_cells(particles: PARTICLES.type, grid: GRID.type, solver: GRANULAR.type, box: Box):
    """A FLUID cell is granular (under the yield condition) when yielding particles carry at
    least half its mass: grains and dust particles, and liquid particles whose material gives
    its liquid phase a yield condition. Its k, c / rho and viscosity are their mass-weighted
    means."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            m_all, m_yield = 0.0, 0.0
            sums = ti.math.vec3(0.0)  # m k, m c / rho, m viscosity
            if grid.label[I] == FLUID:
                start = grid.cell_start[flat(grid, I)]
                for q in range(start, start + grid.particle_count[I]):
                    p = particles.sorted[q]
                    m = particles.mass[p]
                    m_all += m
                    params = solver.yield_of[ti.cast(particles.material[p], ti.i32),
                                             1 if particles.phase[p] == LIQUID else 0]
                    if params[0] > 0.0:
                        m_yield += m
                        sums += m * params[1:4]
            is_granular = m_yield > 0.0 and 2.0 * m_yield >= m_all
            grid.granular[I] = 1 if is_granular else 0
            solver.cell_mass[I] = m_all
            means = sums / m_yield if is_granular else ti.math.vec3(0.0)
            solver.friction_slope[I] = means[0]
            solver.cohesion[I] = means[1]
            solver.viscosity[I] = means[2]


@ti.func
def velocity_gradient(grid: ti.template(), I):
    """grad[a, b] = d u_a / d x_b at the centre of cell I. Diagonal terms are exact MAC
    differences; the cross derivatives are central differences of cell-centred velocities,
    one-sided where a neighbour is not fluid, zero where neither is."""
    v0 = cell_velocity(grid, I)
    top = ti.Vector(grid.label.shape) - 1
    grad = ti.math.mat3(0.0)
    for b in ti.static(range(3)):
        e = ti.Vector.unit(3, b, ti.i32)
        u = ti.static(axis(grid, "u", b))
        grad[b, b] = (u[I + e] - u[I]) / grid.dx
        up = in_bounds(I + e, grid.label.shape) and grid.label[ti.min(I + e, top)] == FLUID
        dn = in_bounds(I - e, grid.label.shape) and grid.label[ti.max(I - e, 0)] == FLUID
        if up or dn:
            vp, vm, h = v0, v0, 0.0
            if up:
                vp = cell_velocity(grid, I + e)
                h += 1.0
            if dn:
                vm = cell_velocity(grid, I - e)
                h += 1.0
            for a in ti.static(range(3)):
                if ti.static(a != b):
                    grad[a, b] = (vp[a] - vm[a]) / (h * grid.dx)
    return grad


@ti.func
def strain_rate(grid: ti.template(), I):
    """Eq. 7 at the centre of cell I."""
    grad = velocity_gradient(grid, I)
    return 0.5 * (grad + grad.transpose())


@kernel
def _yield_test(grid: GRID.type, solver: GRANULAR.type, s: cells(ti.f32), dt: ti.f32, box: Box):
    """Eq. 7, 9 and 10 per granular cell: rigid when |sigma_r| < |sigma_f| + c."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            is_rigid = 0
            if grid.granular[I] == 1:
                d_norm = strain_rate(grid, I).norm()  # Eq. 7
                p = ti.max(s[I], 0.0) * grid.dx / dt  # p / rho
                sigma_r = d_norm * grid.dx * grid.dx / dt  # |sigma_r|_F of Eq. 9
                sigma_f = solver.friction_slope[I] * p  # |sigma_f|_F of Eq. 8
                if d_norm * dt < RIGID_STRAIN or sigma_r < sigma_f + solver.cohesion[I]:  # Eq. 10
                    is_rigid = 1
            solver.rigid[I] = is_rigid


@kernel
def _start_groups(grid: GRID.type, solver: GRANULAR.type, box: Box):
    """Every rigid cell a group of its own (parent = itself, zero sums); others no group."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            f = flat(grid, ti.Vector([i, j, k]))
            solver.parent[f] = -1
            if solver.rigid[i, j, k] == 1:
                start_group(f, solver.parent, solver.g_mass, solver.g_mr, solver.g_mu, solver.g_mrxu, solver.g_mrr,
                            solver.g_held)


@ti.func
def start_group(f, parent: ti.template(), g_mass: ti.template(), g_mr: ti.template(), g_mu: ti.template(),
                g_mrxu: ti.template(), g_mrr: ti.template(), g_held: ti.template()):
    """Rigid cell f as a group of its own: its own parent, zero sums."""
    parent[f] = f
    g_mass[f] = 0.0
    g_mr[f] = ti.Vector.zero(ACC, 3)
    g_mu[f] = ti.Vector.zero(ACC, 3)
    g_mrxu[f] = ti.Vector.zero(ACC, 3)
    g_mrr[f] = ti.Matrix.zero(ACC, 3, 3)
    g_held[f] = 0


@ti.func
def union(parent: ti.template(), a: ti.i32, b: ti.i32) -> ti.i32:
    """Join the groups of cells a and b: hook the larger root onto the smaller one. If the
    larger root was hooked meanwhile (atomic_min returns another parent), the link it had
    may have been replaced, so its old parent is joined with b in turn. Returns how many
    parents it lowered (0: a and b were found in one group already)."""
    x, y = a, b
    lowered = 0
    while True:
        rx, ry = find(parent, x), find(parent, y)
        if rx == ry:
            break
        hi, lo = ti.max(rx, ry), ti.min(rx, ry)
        old = ti.atomic_min(parent[hi], lo)
        if old > lo:
            lowered += 1
        if old == hi:
            break
        x, y = old, lo
    return lowered


AHEAD_6 = ((1, 0, 0), (0, 1, 0), (0, 0, 1))  # with each pair visited from its first cell: 6-connected


# A pass that links lowers some parent (parents only go down), so the passes end; the bound
# only turns a backend that never settles into an error.
MAX_LINK_PASSES = 100


def _components(grid: MacGrid, parent, ahead: tuple, box) -> None:
    """Connected components of the cells with parent >= 0 (each started as its own root),
    linked through the offsets ``ahead``; afterwards every member points at its root. Rigid
    groups, like the pressure's flux, connect through faces: cells meeting at an edge or a
    corner only are two groups (a 26-connected labelling glues flowing grains to the heap
    and steepens it by several degrees).

    One linking pass is complete only where every thread sees the others' links as they are
    made, which a GPU's memory need not give. So link and compress until a linking pass
    lowers no parent: such a pass writes nothing, so every thread reads the true forest and
    every pair of neighbours shares a root (on the CPU and llvmpipe: one pass that links,
    one that checks)."""
    for _ in range(MAX_LINK_PASSES):
        if _link(grid, parent, ahead, box) == 0:
            return
        _compress(grid, parent, box)
    raise RuntimeError(f"granular._components: no fixed point after {MAX_LINK_PASSES} linking passes")


@kernel
def _link(grid: GRID.type, parent: array(dtype=ti.i32, ndim=1), ahead: ti.template(), box: Box) -> ti.i32:
    """Union every member cell with its members at the offsets ``ahead``; returns how many
    parents were lowered. A thread a cell: on Vulkan (llvmpipe, Taichi 1.7.4) a serial loop
    over a column's cells around union's loop stopped after a cell or two."""
    lowered = 0
    for i, j, k in ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5])):
        I = ti.Vector([i, j, k])
        f = flat(grid, I)
        if parent[f] >= 0:
            for q in ti.static(range(len(ahead))):
                J = I + ti.Vector(ahead[q])
                if box[0] <= J[0] < box[3] and box[1] <= J[1] < box[4] and box[2] <= J[2] < box[5]:
                    g = flat(grid, J)
                    if parent[g] >= 0:
                        lowered += union(parent, f, g)
    return lowered


@kernel
def _compress(grid: GRID.type, parent: array(dtype=ti.i32, ndim=1), box: Box):
    """Every member cell points at its root (a root only ever points at itself)."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            f = flat(grid, ti.Vector([i, j, k]))
            if parent[f] >= 0:
                parent[f] = find(parent, f)


@kernel
def _flowing_cells(grid: GRID.type, solver: GRANULAR.type, box: Box):
    """Start the components of the fluid cells that are not rigid."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            f = flat(grid, ti.Vector([i, j, k]))
            solver.pocket[f] = f if grid.label[i, j, k] == FLUID and solver.rigid[i, j, k] == 0 else -1
            solver.vented[f] = 0


@kernel
def _seal_pockets(grid: GRID.type, solver: GRANULAR.type, box: Box):
    """A component of flowing cells with no air cell next to it is sealed in by rigid cells
    and solids: it cannot flow (it is incompressible), and the second projection would be
    singular there (no pressure level is fixed). Its cells become rigid, joining the group
    around them."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            f = flat(grid, I)
            if solver.pocket[f] >= 0:
                for q in ti.static(range(6)):
                    J = I + ti.Vector(NEIGHBOURS[q])
                    if in_bounds(J, grid.label.shape):
                        if grid.label[J] == AIR:
                            solver.vented[solver.pocket[f]] = 1
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            f = flat(grid, ti.Vector([i, j, k]))
            if solver.pocket[f] >= 0:
                if solver.vented[solver.pocket[f]] == 0:
                    solver.rigid[i, j, k] = 1


@kernel
def _support(grid: GRID.type, solver: GRANULAR.type, down: ti.math.vec3, wall_mu: ti.f32, axis: ti.template(),
             step: ti.i32, box: Box):
    """supported = a rigid cell with a column of supported rigid cells beneath it (along
    gravity) standing on a solid that carries its weight (supports). One serial scan per
    column, from its lowest cell up."""
    n = grid.label.shape
    b = ti.static((axis + 1) % 3)
    c = ti.static((axis + 2) % 3)
    e = ti.Vector.unit(3, axis, ti.i32) * step  # one cell down
    for u, v in ti.ndrange((box[b], box[3 + b]), (box[c], box[3 + c])):
        for h in range(box[3 + axis] - box[axis]):
            I = ti.Vector([0, 0, 0])
            I[axis] = box[axis] + h if step < 0 else box[3 + axis] - 1 - h
            I[b] = u
            I[c] = v
            value = 0
            if solver.rigid[I] == 1:
                J = I + e
                if not in_bounds(J, n):
                    value = 1 if supports(-ti.cast(e, ti.f32), down, wall_mu) else 0
                else:
                    K = ti.min(ti.max(J, 0), ti.Vector(n) - 1)
                    if grid.label[K] == SOLID:
                        if grid.solid_v[K].norm() < STILL_SOLID:
                            value = 1 if supports(grid.solid_n[K], down, grid.solid_mu[K]) else 0
                    elif solver.rigid[K] == 1:
                        value = ti.cast(solver.supported[K], ti.i32)
            solver.supported[I] = value


@kernel
def _release_unsupported(grid: GRID.type, solver: GRANULAR.type, g: ti.f32, box: Box):
    """A rigid cell of a held group with nothing under it (over an opening, on the steep
    side of a ball) hangs only by the group's rigidity; without the cohesion to carry its
    own weight (c / rho < g dx, g the scene's gravity) it flows instead."""
    g_dx = g * grid.dx
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            if solver.rigid[i, j, k] == 1 and solver.supported[i, j, k] == 0 and solver.cohesion[i, j, k] < g_dx:
                if solver.g_held[solver.parent[flat(grid, ti.Vector([i, j, k]))]] == 1:
                    solver.rigid[i, j, k] = 0


@ti.func
def supports(normal, down, mu) -> bool:
    """Can a still solid surface with outward normal ``normal`` and friction ``mu`` hold a
    rigid group up against gravity (direction ``down``)? When the weight lies inside the
    contact's friction cone: -down . n >= cos(atan(mu)). A floor does, a wall or the
    underside of a ball does not; without gravity nothing is held."""
    return mu > 0.0 and -down.dot(normal) * ti.sqrt(1.0 + mu * mu) >= 1.0


@ti.func
def flush(root, sums, g_mass: ti.template(), g_mr: ti.template(), g_mu: ti.template(), g_mrxu: ti.template(),
          g_mrr: ti.template()):
    g_mass[root] += sums[0]
    for a in ti.static(range(3)):
        g_mr[root][a] += sums[1 + a]
        g_mu[root][a] += sums[4 + a]
        g_mrxu[root][a] += sums[7 + a]
        for b in ti.static(range(3)):
            g_mrr[root][a, b] += sums[10 + 3 * a + b]


@kernel
def _accumulate(grid: GRID.type, solver: GRANULAR.type, down: ti.math.vec3, wall_mu: ti.f32,
                moments: ti.template(), box: Box, serial: ti.template()):
    """Whether each group rests on a still solid that holds it (supports) and, with
    ``moments``, its mass, first and second moments, momentum and angular momentum
    (positions in cells relative to the root cell, so the sums, in reductions.ACC, stay
    exact). A column's run of cells in one group is summed locally and added to the group once
    (reductions.py: what keeps the f32 sums accurate). ``serial``: the columns on one thread,
    so that a group's partial sums add in one order (the deterministic mode).

    A held group is marked with a plain store of 1, not an atomic: every writer writes the same
    value, and only later kernels act on it. An integer atomic inside the serial loop over k
    (whose bounds are run-time values) loses loop iterations on Mesa's llvmpipe with Taichi
    1.7.4's SPIR-V: with ``ti.atomic_max(g_held[root], 1)`` here the powder's one group summed
    no mass at all (docs/backends.md, "Measured"); float atomics and plain stores there are
    fine."""
    n = grid.label.shape
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        run_root = -1
        sums = ti.Vector.zero(ACC, 19)  # m, m r, m u, m r x u + spin, m r r^T
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            if solver.rigid[I] == 1:
                root = solver.parent[flat(grid, I)]
                if ti.static(moments):
                    if root != run_root:
                        if run_root >= 0:
                            flush(run_root, sums, solver.g_mass, solver.g_mr, solver.g_mu, solver.g_mrxu,
                                  solver.g_mrr)
                        run_root = root
                        sums = ti.Vector.zero(ACC, 19)
                    r = ti.cast(I - unflat(n, root), ACC)
                    m = ti.cast(solver.cell_mass[I], ACC)
                    u = ti.cast(cell_velocity(grid, I), ACC)
                    # Orbital angular momentum about the root, plus the cell's own spin: a
                    # uniform cube turning at w = curl(u) / 2 has (m / 6) w (in cells).
                    grad = velocity_gradient(grid, I) * grid.dx
                    spin = 0.5 * ti.Vector([grad[2, 1] - grad[1, 2], grad[0, 2] - grad[2, 0],
                                            grad[1, 0] - grad[0, 1]])
                    L = m * r.cross(u) + (m / 6.0) * ti.cast(spin, ACC)
                    sums[0] += m
                    for a in ti.static(range(3)):
                        sums[1 + a] += m * r[a]
                        sums[4 + a] += m * u[a]
                        sums[7 + a] += L[a]
                        for b in ti.static(range(3)):
                            sums[10 + 3 * a + b] += m * r[a] * r[b]
                held = False
                for q in ti.static(range(6)):
                    J = I + ti.Vector(NEIGHBOURS[q])
                    if not in_bounds(J, n):  # a domain wall, facing into the grid
                        held |= supports(-ti.Vector(NEIGHBOURS[q], ti.f32), down, wall_mu)
                    elif grid.label[J] == SOLID:
                        if grid.solid_v[J].norm() < STILL_SOLID:
                            held |= supports(grid.solid_n[J], down, grid.solid_mu[J])
                if held and solver.g_held[root] == 0:  # read first: most of a floor's cells find it set
                    solver.g_held[root] = 1
        if ti.static(moments):
            if run_root >= 0:
                flush(run_root, sums, solver.g_mass, solver.g_mr, solver.g_mu, solver.g_mrxu, solver.g_mrr)


@ti.func
def predicted_velocity(solver: ti.template(), I):
    """The velocity at the centre of cell I before the walls and the projection (u_star)."""
    return centred(solver, "u_star", I)


@kernel
def _contact_load(grid: GRID.type, solver: GRANULAR.type, s: cells(ti.f32), down: ti.math.vec3, wall_mu: ti.f32,
                  box: Box, serial: ti.template()):
    """What the solids a rigid group touches do to it. Each rigid cell beside a solid (a face
    neighbour that is a SOLID cell or the domain's wall) is pushed by it with the first
    projection's pressure s (kinematic, m/s: the velocity it gives the cell in one substep).
    Where the material presses on the solid (the face was held at the solid's velocity,
    boundary.enforce_solid_faces), the contact can bring friction: per group the
    load-weighted contact normal and total load, sum m s (n, 1) (g_normal), solid velocity
    sum m s v_s (g_vsolid) and friction coefficient sum mu m s n (g_grip). Where the material
    leaves the solid (the face kept the material's velocity, and it leaves faster than the
    push s would move it: not a face that round-off tipped), a solid does not push: that
    push, sum m s n, is taken back from the group (g_push), so that a group under load (a
    slab on a floor) leaves a wall at its own speed. A held group (resting on a solid that
    carries its weight, _accumulate) counts only such contacts, the floors it rests on: the
    walls beside it squeeze it but do not tilt its contact normal. The normal force itself is
    the impulse the walls and the projection gave the group, sum m (u - u_star) over its cells
    (g_impulse): a group at rest on a floor gets exactly its weight's, M g dt. ``serial``: the
    sums on one thread (the deterministic mode, as _accumulate's)."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            f = flat(grid, ti.Vector([i, j, k]))
            if solver.rigid[i, j, k] == 1 and solver.parent[f] == f:
                solver.g_normal[f] = ti.Vector.zero(ACC, 4)
                solver.g_vsolid[f] = ti.Vector.zero(ACC, 3)
                solver.g_push[f] = ti.Vector.zero(ACC, 3)
                solver.g_impulse[f] = ti.Vector.zero(ACC, 3)
                solver.g_grip[f] = ti.Vector.zero(ACC, 3)
    n = grid.label.shape
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            if solver.rigid[I] == 1:
                root = solver.parent[flat(grid, I)]
                m = solver.cell_mass[I]
                load = ti.cast(m * ti.max(s[I], 0.0), ACC)  # kg m/s
                for q in ti.static(range(6)):
                    offset = ti.Vector(NEIGHBOURS[q])
                    J = I + offset
                    touching = False
                    normal = -ti.cast(offset, ti.f32)  # a domain wall's, facing into the grid
                    mu, vs = wall_mu, ti.math.vec3(0.0)
                    if not in_bounds(J, n):
                        touching = True
                    elif grid.label[J] == SOLID:
                        touching = True
                        normal, mu, vs = grid.solid_n[J], grid.solid_mu[J], grid.solid_v[J]
                    if touching:
                        a = ti.static(q // 2)  # NEIGHBOURS: +x, -x, +y, -y, +z, -z
                        face = I + ti.max(offset, 0)
                        u = ti.static(axis(grid, "u", a))
                        away = ti.cast(-offset[a], ti.f32)  # +1: the solid is on the low side
                        if (u[face] - vs[a]) * away > s[I]:  # faster than the push would move it
                            solver.g_push[root] += load * ti.cast(-offset, ACC)
                        elif load > 0.0 and (solver.g_held[root] == 0 or supports(normal, down, mu)):
                            solver.g_normal[root] += load * ti.Vector([normal[0], normal[1], normal[2], 1.0], ACC)
                            solver.g_vsolid[root] += load * ti.cast(vs, ACC)
                            solver.g_grip[root] += load * ti.cast(mu * normal, ACC)
                change = cell_velocity(grid, I) - predicted_velocity(solver, I)
                solver.g_impulse[root] += ti.cast(m * change, ACC)


@ti.func
def coulomb(v, w, M, contact, impulse, g_dt, vsolid, grip, held):
    """Coulomb friction on a rigid group (velocity v, angular velocity w, mass M) through its
    centre. The contacts (_contact_load) have a load-weighted normal n and solid velocity
    v_s; the normal force's impulse is N = impulse . n (what the walls and the pressure took
    off its approach, and what stopping the group's own approach along n takes), at least its
    weight's, -M g_dt . n (the projection's impulse falls short where the group's cells are
    partly filled, as they are at the ends of a sliding slab), and its friction coefficient
    mu that of the contacts along n (weighted by m s n . n: opposite side walls that only
    squeeze the group cancel, as they do in n). Relative to v_s, the sliding velocity (across
    n) loses at most mu N / M. A group that friction stops, resting where the contact
    can carry its weight (``held``), is at rest exactly: v = w = 0 (static friction, no creep)."""
    total = contact[3]
    along = ti.Vector([contact[0], contact[1], contact[2]])
    if total > 0.0 and along.norm() > 1e-6 * total:
        n = along.normalized()
        vs = vsolid / total
        mu = grip.dot(n) / along.norm()
        rel = v - vs
        vn = rel.dot(n)
        vt = rel - vn * n
        vt_norm = vt.norm()
        # A rigid body cannot move into the solid it rests on (the first projection, which
        # treats the group as liquid, lets its centre sink as a liquid slab would slump): the
        # contact stops that approach too, and carries its impulse.
        approach = ti.max(-vn, 0.0)
        vn += approach
        slip = mu * ti.max(impulse.dot(n) / M + approach, -ti.cast(g_dt, ACC).dot(n))
        if vt_norm <= slip:
            vt = ti.Vector.zero(ACC, 3)
            if held:
                vn = 0.0
                w = ti.Vector.zero(ACC, 3)
        else:
            vt *= 1.0 - slip / vt_norm
        v = vs + vn * n + vt
    elif held:
        v = ti.Vector.zero(ACC, 3)
        w = ti.Vector.zero(ACC, 3)
    return v, w


@kernel
def _rigid_motion(grid: GRID.type, solver: GRANULAR.type, g_dt: ti.math.vec3, box: Box):
    """Eq. 11 at every root: the centre c, velocity v and angular velocity w (in m/s per
    cell) of the rigid motion with the group's momentum and angular momentum about c,
    w = I^-1 L with I = tr(S) 1 - S + M/6 1 (S = sum m (r - c)(r - c)^T; M/6 per axis is
    the cells' own inertia as unit cubes); then the solids' Coulomb friction (coulomb), with
    g_dt the substep's gravity impulse per unit mass."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            f = flat(grid, ti.Vector([i, j, k]))
            if solver.rigid[i, j, k] == 1 and solver.parent[f] == f:
                M = solver.g_mass[f]
                c = ti.Vector.zero(ACC, 3)
                v = ti.Vector.zero(ACC, 3)
                w = ti.Vector.zero(ACC, 3)
                if M > 0.0:
                    c = solver.g_mr[f] / M
                    v = solver.g_mu[f] / M
                    L = solver.g_mrxu[f] - M * c.cross(v)
                    S = solver.g_mrr[f] - M * c.outer_product(c)
                    inertia = (S.trace() + M / 6.0) * ti.Matrix.identity(ACC, 3) - S
                    w = inertia.inverse() @ L
                    # No push from the solids it leaves (_contact_load), where it still leaves
                    # them without that push (else it is in contact, and round-off had its
                    # face leave: a slab squeezed between two walls).
                    push = solver.g_push[f] / M
                    if (v - push).dot(push) <= 0.0:
                        push = ti.Vector.zero(ACC, 3)
                    v -= push
                    v, w = coulomb(v, w, M, solver.g_normal[f], solver.g_impulse[f] - M * push, g_dt,
                                   solver.g_vsolid[f], solver.g_grip[f], solver.g_held[f] == 1)
                solver.g_mr[f] = c
                solver.g_mu[f] = v
                solver.g_mrxu[f] = w


@ti.func
def group_velocity(grid: ti.template(), root, g_c: ti.template(), g_v: ti.template(), g_w: ti.template(), x):
    """Eq. 11: the velocity of group ``root`` at ``x`` (reductions.ACC, in cells from the grid's
    origin, a cell centre at i + 1/2), and w (per cell)."""
    r = x - (ti.cast(unflat(grid.label.shape, root), ACC) + 0.5) - g_c[root]
    return g_v[root] + g_w[root].cross(r), g_w[root]


@kernel
def _rigid_faces(grid: GRID.type, solver: GRANULAR.type, box: Box):
    """Faces of a rigid group's cells take its motion (Eq. 11): inside the group, at its
    surface and where other material meets it (which must not flow into it). Other faces
    not on a solid go back to u_star. The three axes in one launch."""
    g_c, g_v, g_w = ti.static(solver.g_mr, solver.g_mu, solver.g_mrxu)
    n = grid.label.shape
    for a in ti.static(range(3)):
        u, u_star = ti.static(axis(grid, "u", a), axis(solver, "u_star", a))
        e = ti.Vector.unit(3, a, ti.i32)
        for i, j in ti.ndrange((box[0], box[3] + e[0]), (box[1], box[4] + e[1])):
            for k in range(box[2], box[5] + e[2]):
                I = ti.Vector([i, j, k])
                if in_bounds(I, n) and in_bounds(I - e, n):
                    lo, hi = I - e, I
                    if grid.label[lo] != SOLID and grid.label[hi] != SOLID:
                        root = -1
                        if solver.rigid[lo] == 1:
                            root = solver.parent[flat(grid, lo)]
                        elif solver.rigid[hi] == 1:
                            root = solver.parent[flat(grid, hi)]
                        if root >= 0:
                            x = ti.cast(I, ACC) + ti.cast(face_offset(a), ACC)
                            v, _ = group_velocity(grid, root, g_c, g_v, g_w, x)
                            u[I] = ti.cast(v[a], ti.f32)
                        else:
                            u[I] = u_star[I]


@kernel
def _viscosity(grid: GRID.type, solver: GRANULAR.type, dt: ti.f32, box: Box):
    """The frictional stress of Eq. 8 as sigma_f = nu D with nu = k p / |D|_F, plus the liquid
    phase's viscosity (paper §4.3: a viscous liquid is the yield condition with other
    parameters), capped at NU_MAX dx^2 / dt (the explicit Eq. 12 then never reverses a shear in one step).
    Rigid cells resist their neighbours' sliding as much as the cap allows; air, liquid and
    solid cells carry no stress."""
    s = ti.static(solver.s_flow)
    cap = NU_MAX * grid.dx * grid.dx / dt
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            value = 0.0
            if solver.rigid[I] == 1:
                value = cap
            elif grid.granular[I] == 1 and grid.label[I] == FLUID:
                d_norm = strain_rate(grid, I).norm()
                p = ti.max(s[I], 0.0) * grid.dx / dt  # p / rho
                value = cap
                if solver.friction_slope[I] * p + solver.viscosity[I] * d_norm < cap * d_norm:
                    value = solver.friction_slope[I] * p / d_norm + solver.viscosity[I]
            solver.nu[I] = value


@ti.func
def edge_stress(grid: ti.template(), nu: ti.template(), a: ti.template(), b: ti.template(), J):
    """sigma_ab = nu D_ab on the edge along the third axis at the corner J shared by cells
    J, J - e_a, J - e_b and J - e_a - e_b: D_ab from the four faces around the edge, nu the
    cells' mean. An edge touching air or the outside is a free surface (no shear stress)."""
    ea = ti.Vector.unit(3, a, ti.i32)
    eb = ti.Vector.unit(3, b, ti.i32)
    n = grid.label.shape
    result = 0.0
    if in_bounds(J, n) and in_bounds(J - ea - eb, n):
        cells = (J, J - ea, J - eb, J - ea - eb)
        free = False
        mean = 0.0
        for q in ti.static(range(4)):
            free |= grid.label[cells[q]] == AIR
            mean += 0.25 * nu[cells[q]]
        if not free and mean > 0.0:
            ua, ub = ti.static(axis(grid, "u", a), axis(grid, "u", b))
            d_ab = 0.5 * (ua[J] - ua[J - eb] + ub[J] - ub[J - ea]) / grid.dx
            result = mean * d_ab
    return result


@ti.func
def frictional_flow(grid: ti.template(), solver: ti.template(), a: ti.template(), dt, box):
    """Eq. 12, u_a += dt (div sigma)_a, into u_next, on the faces of flowing granular cells
    (not on a solid, not on a rigid group); every other face of the box keeps u_a. The normal
    stress lives at cell centres, the shear stress on edges, so that a flowing layer one cell
    thick still feels the friction at its base. (A loop: call it at a kernel's top level.)"""
    u_a, u_next = ti.static(axis(grid, "u", a), axis(grid, "u_next", a))
    n = grid.label.shape
    ea = ti.Vector.unit(3, a, ti.i32)
    for i, j in ti.ndrange((box[0], box[3] + ea[0]), (box[1], box[4] + ea[1])):
        for k in range(box[2], box[5] + ea[2]):
            I = ti.Vector([i, j, k])
            u = u_a[I]
            if in_bounds(I, n) and in_bounds(I - ea, n):
                lo, hi = I - ea, I
                if grid.label[lo] != SOLID and grid.label[hi] != SOLID and solver.rigid[lo] == 0 \
                        and solver.rigid[hi] == 0 and (grid.granular[lo] == 1 or grid.granular[hi] == 1):
                    d_hi = (u_a[hi + ea] - u_a[hi]) / grid.dx
                    d_lo = (u_a[I] - u_a[lo]) / grid.dx
                    div = (solver.nu[hi] * d_hi - solver.nu[lo] * d_lo) / grid.dx
                    for b in ti.static(range(3)):
                        if ti.static(b != a):
                            eb = ti.Vector.unit(3, b, ti.i32)
                            div += (edge_stress(grid, solver.nu, a, b, I + eb)
                                    - edge_stress(grid, solver.nu, a, b, I)) / grid.dx
                    u += dt * div
            u_next[I] = u


@kernel(cfg_optimization=False)
def _frictional_flow(grid: GRID.type, solver: GRANULAR.type, dt: ti.f32, box: Box):
    """One explicit sweep of Eq. 12 over dt, in one launch: the three axes from the same
    velocities into u_next, then copied back to u."""
    for a in ti.static(range(3)):
        frictional_flow(grid, solver, a, dt, box)
    for a in ti.static(range(3)):
        u_next, u = ti.static(axis(grid, "u_next", a), axis(grid, "u", a))
        copy_axis_faces(u_next, u, a, box, False, False)


@kernel
def _count_rigid(grid: GRID.type, solver: GRANULAR.type, box: Box):
    solver.rigid_count[0] = 0
    solver.rigid_count[1] = 0
    for i, j, k in ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5])):
        if solver.rigid[i, j, k] == 1:
            f = flat(grid, ti.Vector([i, j, k]))
            solver.rigid_count[0] += 1
            if solver.parent[f] == f:
                solver.rigid_count[1] += 1


@kernel
def _relabel_rigid(label: cells(ti.i8), rigid: cells(ti.i8), value: ti.i8, box: Box):
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            if rigid[i, j, k] == 1:
                label[i, j, k] = value


@kernel
def _g2p(particles: PARTICLES.type, grid: GRID.type, solver: GRANULAR.type, mode: ti.template(), blend: ti.f32,
         displace: ti.template()):
    """G2P (transfer.g2p_particle) for the particles outside rigid groups, and with
    ``displace`` the grains among them moved by density.displacement; the velocity and
    velocity gradient of their group's motion for those in a rigid cell."""
    g_c, g_v, g_w = ti.static(solver.g_mr, solver.g_mu, solver.g_mrxu)
    for p in range(particles.count[None]):
        I = cell_of(grid, particles.x[p])
        if solver.rigid[I] == 1:
            root = solver.parent[flat(grid, I)]
            x_cells = ti.cast((particles.x[p] - grid.origin) / grid.dx, ACC)  # in cells
            v_rigid, w = group_velocity(grid, root, g_c, g_v, g_w, x_cells)
            particles.v[p] = ti.cast(v_rigid, ti.f32)
            # grad (w x r) = [w]_x, per cell: divide by dx for per meter.
            skew = ti.Matrix([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]], ACC)
            particles.c[p] = ti.cast(skew / grid.dx, ti.f32)
        else:
            g2p_particle(particles, grid, mode, blend, p)
            if ti.static(displace):
                if particles.phase[p] == GRAINS:
                    particles.x[p] += displacement(grid, particles.x[p])


@ti.func
def rotate(r, axis_angle):
    """r turned by the rotation vector axis_angle (Rodrigues' formula)."""
    theta = axis_angle.norm()
    result = r
    if theta > 1e-12:
        k = axis_angle / theta
        result = r * ti.cos(theta) + k.cross(r) * ti.sin(theta) + k * k.dot(r) * (1.0 - ti.cos(theta))
    return result


@kernel
def _advect(particles: PARTICLES.type, grid: GRID.type, solver: GRANULAR.type, dt: ti.f32):
    g_c, g_v, g_w = ti.static(solver.g_mr, solver.g_mu, solver.g_mrxu)
    n = grid.label.shape
    for p in range(particles.count[None]):
        I = cell_of(grid, particles.x[p])
        if solver.rigid[I] == 1:
            # x_new = c + v dt + R(w dt) (x - c): a rigid motion, exact for any turn per step
            # (the midpoint rule would lose a fraction (w dt)^2 / 2 of its angular momentum).
            root = solver.parent[flat(grid, I)]
            centre = grid.origin + (ti.cast(unflat(n, root), ti.f32) + 0.5 + ti.cast(g_c[root], ti.f32)) * grid.dx
            w = ti.cast(g_w[root], ti.f32) / grid.dx  # rad/s
            v_rigid = ti.cast(g_v[root], ti.f32)
            r = rotate(particles.x[p] - centre, w * dt)
            particles.x[p] = centre + v_rigid * dt + r
            particles.v[p] = v_rigid + w.cross(r)
        else:
            particles.x[p] += midpoint_step(particles.v[p], particles.c[p], dt)


# -- checkpoint (GranularSolver.state, restore) ------------------------------------------------
@kernel
def _parents_of(solver: GRANULAR.type, members: array(dtype=ti.i32, ndim=1), parent: array(dtype=ti.i32, ndim=1)):
    for q in range(members.shape[0]):
        parent[q] = solver.parent[members[q]]


@kernel
def _set_parents(solver: GRANULAR.type, members: array(dtype=ti.i32, ndim=1), parent: array(dtype=ti.i32, ndim=1)):
    for q in range(members.shape[0]):
        solver.parent[members[q]] = parent[q]


@kernel
def _motion_of(solver: GRANULAR.type, roots: array(dtype=ti.i32, ndim=1), motion: array(dtype=ACC, ndim=3)):
    """motion[q] = (c, v, w) of group roots[q], as _rigid_motion left them in g_mr, g_mu, g_mrxu."""
    for q in range(roots.shape[0]):
        f = roots[q]
        for a in ti.static(range(3)):
            motion[q, 0, a] = solver.g_mr[f][a]
            motion[q, 1, a] = solver.g_mu[f][a]
            motion[q, 2, a] = solver.g_mrxu[f][a]


@kernel
def _set_motion(solver: GRANULAR.type, roots: array(dtype=ti.i32, ndim=1), motion: array(dtype=ACC, ndim=3)):
    for q in range(roots.shape[0]):
        f = roots[q]
        for a in ti.static(range(3)):
            solver.g_mr[f][a] = motion[q, 0, a]
            solver.g_mu[f][a] = motion[q, 1, a]
            solver.g_mrxu[f][a] = motion[q, 2, a]
