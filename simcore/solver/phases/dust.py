"""The dust cloud: an Eulerian density field with its own velocity (paper §4.2, Eq. 13-14).

Algorithm 1, lines 19-20: the dust-laden air (Eq. 13: advected, relaxed toward the wind,
projected around the material) and the density's conservative MUSCL transport, implicit
diffusion and dissipation (Eq. 14); :func:`deposit` takes in grains that become cloud
(transitions.py). docs/dust.md explains the schemes, the boundaries and the limits.

The cloud works in its **region**: the cells within reach of dust (denser than REGION_CUTOFF
of the peak), per column a k range like the fluid's spans. Every step of Eq. 13-14, the air's
projection and diffusion included, runs there only; outside it the air is the ambient wind
and holds no dust, so the cost follows the dusty cells and not the domain.
"""

import math

import numpy as np
import taichi as ti

from simcore.solver.allocation import allocate
from simcore.solver.boundary import (
    corner_weight,
    face_neighbour_labels,
    face_velocity,
    solid_face_velocity,
    trilinear,
)
from simcore.solver.declarations import DUST
from simcore.solver.launch import Cells, Constant, Layout, cells, kernel
from simcore.solver.phases.air import AIR_FORCES, explosion_kick, velocity
from simcore.solver.pressure import SPAN
from simcore.solver.reductions import ACC, fixed_order_total
from simcore.solver.state import (
    AIR,
    FLUID,
    GRID,
    NEIGHBOURS,
    SOLID,
    Box,
    MacGrid,
    array,
    axis,
    axis_members,
    face_offset,
    per_axis,
)
from simcore.solver.transfer import in_bounds

TRANSPORT_CFL = 0.5  # cells per transport sub-step
BOX_MARGIN = 4  # cells around the dust (plus its travel) that the cloud's steps cover
REGION_CUTOFF = 1e-6  # of the peak density: thinner dust does not hold the region open
AIR_TOLERANCE = 1e-3  # relative residual of the air's projection: it only carries dust
AIR_SHIFT = 1e-4  # the air solve's regularisation (pressure.PressureSolver.project's shift)


@ti.func
def minmod(a, b):
    r = 0.0
    if a * b > 0.0:
        r = a if ti.abs(a) < ti.abs(b) else b
    return r


# The cloud's arrays (DustCloud; ``u``, ``u_old``, ``flux`` and ``v_dust`` per axis) and its
# placement and settling velocity. A kernel takes the grid's shape as ``cloud.rho.shape``.
# ``u`` and ``label`` are the members ``air_u`` and ``air_label``: Taichi (1.7.4) mixes up
# the ndarrays of two packs of one kernel that share a member's name, and GRID has ``u`` and
# ``label``.
CLOUD = Layout(
    rho=Cells(ti.f32), **per_axis("air_u", ti.f32), **per_axis("u_old", ti.f32),
    **per_axis("flux", ti.f32), **per_axis("v_dust", ti.f32), air_label=Cells(ti.i8),
    s_air=Cells(ti.f32), open_cells=Cells(ti.i8), outflow=Cells(ti.f32),
    add_mass=Cells(ti.f32), add_momentum=Cells(ti.math.vec3),
    centre_velocity=Cells(ti.math.vec3),
    max_face=array(dtype=ti.f32, ndim=0), bounds=array(dtype=Box, ndim=0), peak=array(dtype=ti.f32, ndim=0),
    region=Cells(SPAN, 2), region_i=Cells(SPAN, 2),
    origin=Constant(ti.math.vec3), dx=Constant(ti.f32), settling=ti.math.vec3)


class DustCloud:
    """The cloud's arrays on a grid of ``grid.shape`` cells; ``u`` and ``label`` are what the
    pressure solver projects (the air's own MAC grid). Kernels take it as a ``CLOUD.type``
    argument (its ``pack``)."""

    def __init__(self, grid: MacGrid, settings, gravity, deterministic: bool = False):
        """``deterministic``: the eviction from solids (float atomic adds into the cells it
        moves dust to) runs on one thread (docs/reliability.md, *Repeatable bakes*)."""
        self.settings = settings
        self.serial = bool(deterministic)
        self.shape = grid.shape
        self.dx = grid.dx
        self.origin = grid.origin
        vars(self).update(allocate(DUST, cells=self.shape))
        self.last_box = (0, 0, 0) + self.shape  # of the last step: all the dust lies in it
        g = np.asarray(gravity, float)
        down = g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.zeros(3)
        self.settling = ti.math.vec3(*(settings.settling_speed * down))
        self.discarded = 0.0  # kg removed by dissipation and by transitions.discard (float64)
        self.active = False  # whether the cloud holds mass (else its steps are skipped)
        arrays = ("rho", "s_air", "open_cells", "outflow", "add_mass", "add_momentum", "centre_velocity",
                  "max_face", "bounds", "peak", "region", "region_i")
        self.pack = CLOUD.pack(
            **axis_members("air_u", self.u), **axis_members("u_old", self.u_old),
            **axis_members("flux", self.flux), **axis_members("v_dust", self.v_dust), air_label=self.label,
            **{name: getattr(self, name) for name in arrays}, origin=self.origin, dx=self.dx,
            settling=self.settling)

    # -- mass ---------------------------------------------------------------------------
    def mass(self) -> float:
        """The cloud's total mass, kg (summed on the device in reductions.ACC)."""
        return float(_total(self.rho, self.columns, self.rows, (0, 0, 0) + self.shape)) * self.dx**3

    def absorb_deposits(self) -> None:
        """Add the substep's deposits to the cloud: u takes the mass-weighted mean of its
        velocity and the deposits' (Eq. 13's initial value), then rho grows."""
        _mix_momentum(self)
        _add_deposits(self)
        self.active = True

    # -- Eq. 13-14 ----------------------------------------------------------------------
    def box(self, forces, dt: float) -> tuple[int, ...]:
        """Mark the region the cloud's steps work in and return its bounding box: the cells
        holding dust denser than REGION_CUTOFF of the peak, grown by as many cells as it can
        travel this substep (at the fastest of its last speed and the winds) plus BOX_MARGIN
        for the stencils. Outside it the air is the ambient wind and holds no dust: the
        thinner dust found there is dropped and booked in ``discarded``."""
        speed = max(self.max_face[None], forces.max_speed)
        pad = min(BOX_MARGIN + math.ceil(speed * dt / self.dx), max(self.shape))
        lost = _mark_region(self, REGION_CUTOFF, pad, self.columns, self.rows)
        self.discarded += float(lost) * self.dx**3
        b = self.bounds[None]
        return tuple(int(b[a]) for a in range(3)) + tuple(max(int(b[a + 3]), int(b[a])) for a in range(3))

    def step(self, grid: MacGrid, pressure, forces, dt: float) -> int:
        """Lines 19-20 of Algorithm 1 in the cloud's box; returns the air solve's CG iterations."""
        s = self.settings
        box = self.last_box = self.box(forces, dt)
        _ambient(self, forces)
        _air_faces(grid, self, forces, dt, 1.0 - math.exp(-s.air_drag * dt), box)
        _air_labels(grid, self)
        iterations = pressure.project(self.u, self.label, box, self.s_air, AIR_TOLERANCE, AIR_SHIFT)
        _evict_from_solids(grid, self, box, self.serial)
        self._transport(grid, dt, box)
        if s.diffusion > 0.0:
            pressure.diffuse(self.rho, self.open_cells, self.dx**2 / (s.diffusion * dt), box)
            # Backward Euler keeps rho >= 0 exactly, an iterative solve only to its tolerance:
            # clamp its round-off (about 1e-19 kg/m^3) and book it, so the total stays exact.
            self.discarded -= float(_clamp_negative(self, self.columns, self.rows, box)) * self.dx**3
        if s.dissipation > 0.0:
            lost = _dissipate(self, math.exp(-s.dissipation * dt), self.columns, self.rows, box)
            self.discarded += float(lost) * self.dx**3
        return iterations

    def _transport(self, grid: MacGrid, dt: float, box) -> None:
        """Eq. 14's advection term, sub-cycled at TRANSPORT_CFL cells per sub-step."""
        self.max_face[None] = 0.0
        _transport_velocity(grid, self, box)
        cells = self.max_face[None] * dt / self.dx
        steps = max(1, math.ceil(cells / TRANSPORT_CFL))
        h = dt / steps
        for _ in range(steps):
            _transport_substep(self, h, box)

    def kick(self, center, strength: float, radius: float) -> None:
        """An explosion's radial impulse on the air."""
        for a in range(3):
            _kick_faces(self, a, ti.math.vec3(*center), strength, radius)

    # -- output and checkpoint ----------------------------------------------------------
    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Density (nx, ny, nz) and cell-centred velocity (nx, ny, nz, 3), float32."""
        _centre_velocity(self)
        return self.rho.to_numpy(), self.centre_velocity.to_numpy()

    def state(self) -> dict:
        """What the next substep reads of this one (the checkpoint's ``cloud_*``): the density,
        the air's velocity and pressure (the solve's warm start), the fastest transport (it
        sizes the next box), whether the cloud steps at all, and the mass discarded so far."""
        return {"rho": self.rho.to_numpy(), "s_air": self.s_air.to_numpy(),
                **{f"u{a}": self.u[a].to_numpy() for a in range(3)},
                "max_face": np.float32(self.max_face[None]), "active": np.bool_(self.active),
                "discarded": np.float64(self.discarded)}

    def restore(self, state: dict) -> None:
        self.rho.from_numpy(state["rho"])
        self.s_air.from_numpy(state["s_air"])
        for a in range(3):
            self.u[a].from_numpy(state[f"u{a}"])
        self.max_face[None] = float(state["max_face"])
        self.discarded = float(state["discarded"])
        self.active = bool(state["active"])


# -- kernels ----------------------------------------------------------------------------------
@ti.func
def deposit(cloud: ti.template(), grid: ti.template(), x, m, v):
    """Splat mass ``m`` (kg) moving at ``v`` into the 8 cells around ``x`` (trilinear
    weights over the non-solid cells, renormalised so that all of ``m`` lands)."""
    g = (x - cloud.origin) / cloud.dx - 0.5
    g = ti.min(ti.max(g, 0.0), ti.Vector(cloud.rho.shape, ti.f32) - 1.0)
    base = ti.min(ti.cast(ti.floor(g), ti.i32), ti.Vector(cloud.rho.shape) - 2)
    f = g - base
    w = ti.Vector([0.0] * 8)  # corner weights, zero in solid cells
    for k in ti.static(range(8)):
        J = base + ti.Vector([k >> 2, (k >> 1) & 1, k & 1])
        if grid.label[J] != SOLID:
            w[k] = corner_weight(f, k >> 2, (k >> 1) & 1, k & 1)
    total = w.sum()
    nearest = ti.cast(ti.round(g), ti.i32)
    for k in ti.static(range(8)):
        J = base + ti.Vector([k >> 2, (k >> 1) & 1, k & 1])
        share = 0.0
        if total > 0.0:
            share = w[k] / total
        elif (J == nearest).all():  # wholly inside a solid: the nearest cell takes it all
            share = 1.0
        if share > 0.0:
            ti.atomic_add(cloud.add_mass[J], share * m)
            ti.atomic_add(cloud.add_momentum[J], share * m * v)


# The cloud's sums go by column, then in a fixed order (reductions.fixed_order_total), so
# that the mass accounting repeats itself to the last bit.
@kernel
def _total(values: cells(ti.f32), columns: cells(ACC, 2), rows: array(dtype=ACC, ndim=1), box: Box) -> ACC:
    """The sum of ``values`` over the box."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        column = ACC(0.0)
        for k in range(box[2], box[5]):
            column += ti.cast(values[i, j, k], ACC)
        columns[i, j] = column
    return fixed_order_total(columns, rows, box, False)


@ti.func
def region_of(cloud: ti.template(), i, j):
    """The k range [lo, hi) of the region's cells in column (i, j) (empty: lo >= hi)."""
    span = cloud.region[i, j]
    return span[0], span[1]


@ti.func
def in_region(cloud: ti.template(), I) -> bool:
    """Whether cell I (inside the grid) belongs to the region."""
    lo, hi = region_of(cloud, I[0], I[1])
    return lo <= I[2] < hi


@ti.func
def region_faces(cloud: ti.template(), a: ti.template(), i, j):
    """The k range [lo, hi) of the axis-``a`` faces of the region's cells in face column
    (i, j), those either of whose cells is in the region (empty: lo >= hi). A z-face column
    is its cell column's range and one more face; an x- or y-face column the hull of the
    two cell columns beside it."""
    n = cloud.rho.shape
    lo, hi = n[2], 0
    if ti.static(a == 2):
        if i < n[0] and j < n[1]:
            c_lo, c_hi = region_of(cloud, i, j)
            if c_lo < c_hi:
                lo, hi = c_lo, c_hi + 1
    else:
        e = ti.Vector.unit(3, a, ti.i32)
        for side in ti.static(range(2)):
            ci, cj = i - side * e[0], j - side * e[1]
            if 0 <= ci < n[0] and 0 <= cj < n[1]:
                lo, hi = grown(cloud.region[ci, cj], lo, hi)
    return lo, hi


@ti.func
def grown(span, lo, hi):
    """The hull of the k range [lo, hi) and a column's ``span`` (an empty span adds nothing)."""
    if span[0] < span[1]:
        lo = ti.min(lo, span[0])
        hi = ti.max(hi, span[1])
    return lo, hi


@kernel
def _mark_region(cloud: CLOUD.type, cutoff: ti.f32, pad: ti.i32, columns: cells(ACC, 2),
                 rows: array(dtype=ACC, ndim=1)) -> ACC:
    """The region (``cloud.region``, per column) and its bounding box (``cloud.bounds``):
    the cells denser than ``cutoff`` x the peak density, grown by ``pad`` cells along each
    axis (per column the hull, so a little more next to a slanted edge); then the dust left
    outside it is dropped. Returns the density dropped (summed per column, then in a fixed
    order). Whole columns at a time: a few atomics per column, not per cell."""
    n = cloud.rho.shape
    cloud.peak[None] = 0.0
    for i, j in ti.ndrange(n[0], n[1]):
        top = 0.0
        for k in range(n[2]):
            top = ti.max(top, cloud.rho[i, j, k])
        ti.atomic_max(cloud.peak[None], top)
    for i, j in ti.ndrange(n[0], n[1]):  # the dense cells' k range
        threshold = cutoff * cloud.peak[None]
        lo, hi = n[2], 0
        for k in range(n[2]):
            if cloud.rho[i, j, k] > threshold:
                lo = ti.min(lo, k)
                hi = k + 1
        cloud.region[i, j] = ti.Vector([lo, hi])
    for i, j in ti.ndrange(n[0], n[1]):  # grown along x, into region_i
        lo, hi = n[2], 0
        for d in range(ti.max(i - pad, 0), ti.min(i + pad + 1, n[0])):
            lo, hi = grown(cloud.region[d, j], lo, hi)
        cloud.region_i[i, j] = ti.Vector([lo, hi])
    cloud.bounds[None] = ti.Vector([n[0], n[1], n[2], 0, 0, 0])
    for i, j in ti.ndrange(n[0], n[1]):  # grown along y, then along z: the region
        lo, hi = n[2], 0
        for d in range(ti.max(j - pad, 0), ti.min(j + pad + 1, n[1])):
            lo, hi = grown(cloud.region_i[i, d], lo, hi)
        span = ti.Vector([0, 0])
        if lo < hi:
            span = ti.Vector([ti.max(lo - pad, 0), ti.min(hi + pad, n[2])])
            ti.atomic_min(cloud.bounds[None][0], i)
            ti.atomic_max(cloud.bounds[None][3], i + 1)
            ti.atomic_min(cloud.bounds[None][1], j)
            ti.atomic_max(cloud.bounds[None][4], j + 1)
            ti.atomic_min(cloud.bounds[None][2], span[0])
            ti.atomic_max(cloud.bounds[None][5], span[1])
        cloud.region[i, j] = span
    for i, j in ti.ndrange(n[0], n[1]):  # the dust outside the region dropped
        lo, hi = region_of(cloud, i, j)
        column = ACC(0.0)
        for k in range(n[2]):
            if (k < lo or k >= hi) and cloud.rho[i, j, k] != 0.0:
                column += ti.cast(cloud.rho[i, j, k], ACC)
                cloud.rho[i, j, k] = 0.0
        columns[i, j] = column
    return fixed_order_total(columns, rows, ti.Vector([0, 0, 0, n[0], n[1], n[2]]), False)


@kernel
def _ambient(cloud: CLOUD.type, forces: AIR_FORCES.type):
    """The old velocity (``u_old``, what Eq. 13's backtrace reads) of every face: outside the
    region's faces the ambient wind, in ``u`` too (they carry no dust), inside it ``u``."""
    for a in ti.static(range(3)):
        u, u_old = ti.static(axis(cloud, "air_u", a), axis(cloud, "u_old", a))
        n = u.shape
        for i, j in ti.ndrange(n[0], n[1]):
            lo, hi = region_faces(cloud, a, i, j)
            for k in range(n[2]):
                I = ti.Vector([i, j, k])
                if k < lo or k >= hi:
                    x = cloud.origin + (I + face_offset(a)) * cloud.dx
                    u[I] = velocity(forces, x)[a]
                u_old[I] = u[I]


@ti.func
def face_value(cloud: ti.template(), a: ti.template(), x):
    """The old axis-``a`` velocity at world point x (trilinear on the face lattice)."""
    g = (x - cloud.origin) / cloud.dx - face_offset(a)
    value, _ = trilinear(ti.static(axis(cloud, "u_old", a)), g)
    return value


@ti.func
def air_velocity(cloud: ti.template(), x):
    return ti.math.vec3(face_value(cloud, 0, x), face_value(cloud, 1, x), face_value(cloud, 2, x))


@ti.func
def advected_face(cloud: ti.template(), a: ti.template(), I, dt):
    """Eq. 13's semi-Lagrangian advection of u_a at face I by the old velocity, midpoint
    backtrace."""
    x = cloud.origin + (I + face_offset(a)) * cloud.dx
    mid = x - 0.5 * dt * face_velocity(cloud, a, I, "u_old")  # at the face itself: exact
    return face_value(cloud, a, x - dt * air_velocity(cloud, mid))


@kernel
def _air_faces(grid: GRID.type, cloud: CLOUD.type, forces: AIR_FORCES.type, dt: ti.f32, blend: ti.f32,
               box: Box):
    """Eq. 13 on the region's faces of the three axes: a face of an obstacle carries its
    velocity (the solid's, or the particles' grid.u); every other face is advected and then
    relaxed toward the wind by air drag, u += (1 - exp(-k dt)) (w - u)."""
    for a in ti.static(range(3)):
        e = ti.Vector.unit(3, a, ti.i32)
        u, grid_u = ti.static(axis(cloud, "air_u", a), axis(grid, "u", a))
        for i, j in ti.ndrange((box[0], box[3] + e[0]), (box[1], box[4] + e[1])):
            k_lo, k_hi = region_faces(cloud, a, i, j)
            for k in range(k_lo, k_hi):
                I = ti.Vector([i, j, k])
                lo, hi = face_neighbour_labels(grid, a, I)
                if lo == SOLID or hi == SOLID:
                    u[I] = solid_face_velocity(grid, a, I, lo, hi)
                elif lo == FLUID or hi == FLUID:
                    u[I] = grid_u[I]
                else:
                    advected = advected_face(cloud, a, I, dt)
                    x = cloud.origin + (I + face_offset(a)) * cloud.dx
                    u[I] = advected + blend * (velocity(forces, x)[a] - advected)


@ti.func
def on_region_edge(cloud: ti.template(), I) -> bool:
    """Whether a neighbour of region cell I inside the grid lies outside the region (the
    floor, outside the grid, is no edge: the walls are the grid's own)."""
    n = cloud.rho.shape
    edge = False
    for q in ti.static(range(6)):
        J = I + ti.Vector(NEIGHBOURS[q])
        if in_bounds(J, n) and not in_region(cloud, J):
            edge = True
    return edge


@kernel
def _air_labels(grid: GRID.type, cloud: CLOUD.type):
    """The air solve's labels (obstacles: solids and cells holding particles; the outer layer
    of air cells on the sides and the top is open, pressure zero), and the cells the dust may
    diffuse through (all non-solid). Outside the region the air is ambient (open) and the
    dust walled off: it holds none. The region's own edge is open too, so that the solve's
    unknowns keep a cell of margin inside it."""
    n = cloud.rho.shape
    for i, j in ti.ndrange(n[0], n[1]):
        for k in range(n[2]):
            I = ti.Vector([i, j, k])
            lab = grid.label[I]
            outer = I[0] == 0 or I[0] == n[0] - 1 or I[1] == 0 or I[1] == n[1] - 1 or I[2] == n[2] - 1
            cloud.air_label[I] = AIR
            cloud.open_cells[I] = SOLID
            if in_region(cloud, I):
                cloud.air_label[I] = SOLID if lab != AIR else (AIR if outer or on_region_edge(cloud, I) else FLUID)
                cloud.open_cells[I] = FLUID if lab != SOLID else SOLID


@kernel
def _evict_from_solids(grid: GRID.type, cloud: CLOUD.type, box: Box, serial: ti.template()):
    """Dust in a cell a collider has moved into goes to the first free cell along the
    collider's outward normal (beyond its depth); it stays put when there is none."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        k_lo, k_hi = region_of(cloud, i, j)
        for k in range(k_lo, k_hi):
            I = ti.Vector([i, j, k])
            if grid.label[I] == SOLID and cloud.rho[I] > 0.0:
                x = cloud.origin + (I + 0.5) * cloud.dx
                out = x + grid.solid_n[I] * (-grid.solid_phi[I] + 0.75 * cloud.dx)
                target = ti.cast(ti.floor((out - cloud.origin) / cloud.dx), ti.i32)
                if in_bounds(target, cloud.rho.shape):
                    if grid.label[target] != SOLID:
                        ti.atomic_add(cloud.rho[target], cloud.rho[I])
                        cloud.rho[I] = 0.0


@ti.func
def transport_velocity(grid: ti.template(), cloud: ti.template(), a: ti.template(), I):
    """The dust's velocity through face I of axis a: the air's, plus settling between two
    air cells; zero at solids and walls."""
    lo, hi = face_neighbour_labels(grid, a, I)
    v = 0.0
    if lo != SOLID and hi != SOLID:
        v = ti.static(axis(cloud, "air_u", a))[I]
        if lo == AIR and hi == AIR:
            v += cloud.settling[a]
    return v


@ti.func
def rho_at(cloud: ti.template(), I):
    """The density of cell I, 0 outside the grid."""
    r = 0.0
    if in_bounds(I, cloud.rho.shape):
        r = cloud.rho[I]
    return r


@kernel
def _transport_velocity(grid: GRID.type, cloud: CLOUD.type, box: Box):
    """v_dust on the region's faces of the three axes, and the fastest next to dust (it sets
    the sub-steps)."""
    for a in ti.static(range(3)):
        e = ti.Vector.unit(3, a, ti.i32)
        v_dust = ti.static(axis(cloud, "v_dust", a))
        for i, j in ti.ndrange((box[0], box[3] + e[0]), (box[1], box[4] + e[1])):
            k_lo, k_hi = region_faces(cloud, a, i, j)
            for k in range(k_lo, k_hi):
                I = ti.Vector([i, j, k])
                v = transport_velocity(grid, cloud, a, I)
                v_dust[I] = v
                if rho_at(cloud, I) > 0.0 or rho_at(cloud, I - e) > 0.0:
                    ti.atomic_max(cloud.max_face[None], ti.abs(v))


@ti.func
def face_flux(cloud: ti.template(), a: ti.template(), h, box):
    """Eq. 14's advective flux through every axis-a face over h, in kg/m^3 of the upwind cell:
    c rho_face with c = v h / dx and the MUSCL face value rho_L + (1 - c)/2 minmod. None
    crosses the region's faces. (A loop: call it at a kernel's top level.)"""
    e = ti.Vector.unit(3, a, ti.i32)
    v_dust, flux = ti.static(axis(cloud, "v_dust", a), axis(cloud, "flux", a))
    for i, j in ti.ndrange((box[0], box[3] + e[0]), (box[1], box[4] + e[1])):
        k_lo, k_hi = region_faces(cloud, a, i, j)
        for k in range(k_lo, k_hi):
            I = ti.Vector([i, j, k])
            v = v_dust[I]
            f = 0.0
            if v != 0.0 and box[a] < I[a] < box[a + 3] and in_region(cloud, I - e) and in_region(cloud, I):
                up, down, far = I - e, I, I - 2 * e  # upwind cell, downwind cell, the one behind
                if v < 0.0:
                    up, down, far = I, I - e, I + e
                r_up = cloud.rho[up]  # inside the grid: both cells are in the region
                if r_up > 0.0:  # (an empty upwind cell sends nothing: its minmod slope is 0)
                    c = ti.abs(v) * h / cloud.dx
                    slope = minmod(r_up - rho_at(cloud, far), rho_at(cloud, down) - r_up)
                    f = ti.math.sign(v) * c * (r_up + 0.5 * (1.0 - c) * slope)
            flux[I] = f


@ti.func
def outflow_limit(cloud: ti.template(), box):
    """Per region cell, the factor (<= 1) that keeps its outflow within what it holds. (A
    loop: call it at a kernel's top level.)"""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        k_lo, k_hi = region_of(cloud, i, j)
        for k in range(k_lo, k_hi):
            I = ti.Vector([i, j, k])
            out = 0.0
            for a in ti.static(range(3)):
                e = ti.Vector.unit(3, a, ti.i32)
                flux = ti.static(axis(cloud, "flux", a))
                out += ti.max(flux[I + e], 0.0) + ti.max(-flux[I], 0.0)
            cloud.outflow[I] = 1.0 if out <= cloud.rho[I] else cloud.rho[I] / out


@ti.func
def limited_flux(cloud: ti.template(), a: ti.template(), I):
    """Flux through face I (positive along +a), scaled by its upwind cell's factor."""
    e = ti.Vector.unit(3, a, ti.i32)
    f = ti.static(axis(cloud, "flux", a))[I]
    result = 0.0
    if f > 0.0:
        result = f * cloud.outflow[I - e]
    elif f < 0.0:
        result = f * cloud.outflow[I]
    return result


@ti.func
def apply_flux(cloud: ti.template(), box):
    """Each region cell gains its limited inflows and loses its limited outflows (every
    face's flux leaves one cell and enters the other). (A loop: call it at a kernel's top
    level.)"""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        k_lo, k_hi = region_of(cloud, i, j)
        for k in range(k_lo, k_hi):
            I = ti.Vector([i, j, k])
            change = 0.0
            for a in ti.static(range(3)):
                e = ti.Vector.unit(3, a, ti.i32)
                change += limited_flux(cloud, a, I) - limited_flux(cloud, a, I + e)
            cloud.rho[I] = ti.max(cloud.rho[I] + change, 0.0)


@kernel
def _transport_substep(cloud: CLOUD.type, h: ti.f32, box: Box):
    """One sub-step of Eq. 14's advection over h, in one launch: the fluxes of the three
    axes, the outflow limits, then the limited fluxes applied (each loop reads what the one
    before wrote at the neighbours, so they run one after another)."""
    for a in ti.static(range(3)):
        face_flux(cloud, a, h, box)
    outflow_limit(cloud, box)
    apply_flux(cloud, box)


@kernel
def _clamp_negative(cloud: CLOUD.type, columns: cells(ACC, 2), rows: array(dtype=ACC, ndim=1), box: Box) -> ACC:
    """rho = max(rho, 0) in the region; returns the density added (summed over cells, >= 0)."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        column = ACC(0.0)
        k_lo, k_hi = region_of(cloud, i, j)
        for k in range(k_lo, k_hi):
            if cloud.rho[i, j, k] < 0.0:
                column += ti.cast(-cloud.rho[i, j, k], ACC)
                cloud.rho[i, j, k] = 0.0
        columns[i, j] = column
    return fixed_order_total(columns, rows, box, False)


@kernel
def _dissipate(cloud: CLOUD.type, factor: ti.f32, columns: cells(ACC, 2), rows: array(dtype=ACC, ndim=1),
               box: Box) -> ACC:
    """rho *= exp(-d dt) in the region; returns the density removed (summed over cells)."""
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        column = ACC(0.0)
        k_lo, k_hi = region_of(cloud, i, j)
        for k in range(k_lo, k_hi):
            lost = cloud.rho[i, j, k] * (1.0 - factor)
            cloud.rho[i, j, k] -= lost
            column += ti.cast(lost, ACC)
        columns[i, j] = column
    return fixed_order_total(columns, rows, box, False)


@kernel
def _mix_momentum(cloud: CLOUD.type):
    """u = (rho u + dp) / (rho + dm) per face, with the deposits averaged onto the face."""
    inv_v = 1.0 / cloud.dx**3
    for a in ti.static(range(3)):
        e = ti.Vector.unit(3, a, ti.i32)
        u = ti.static(axis(cloud, "air_u", a))
        n = u.shape
        for i, j in ti.ndrange(n[0], n[1]):
            for k in range(n[2]):
                I = ti.Vector([i, j, k])
                rho_face, dm, dp = 0.0, 0.0, 0.0  # (rho names the pack's member)
                for side in ti.static(range(2)):
                    J = I - e * side
                    if in_bounds(J, cloud.rho.shape):
                        rho_face += 0.5 * cloud.rho[J]
                        dm += 0.5 * cloud.add_mass[J] * inv_v
                        dp += 0.5 * cloud.add_momentum[J][a] * inv_v
                if dm > 0.0:
                    u[I] = (rho_face * u[I] + dp) / (rho_face + dm)


@kernel
def _add_deposits(cloud: CLOUD.type):
    inv_v = 1.0 / cloud.dx**3
    n = cloud.rho.shape
    for i, j in ti.ndrange(n[0], n[1]):
        for k in range(n[2]):
            cloud.rho[i, j, k] += cloud.add_mass[i, j, k] * inv_v
            cloud.add_mass[i, j, k] = 0.0
            cloud.add_momentum[i, j, k] = ti.math.vec3(0.0)


@kernel
def _kick_faces(cloud: CLOUD.type, a: ti.template(), center: ti.math.vec3, strength: ti.f32, radius: ti.f32):
    u = ti.static(axis(cloud, "air_u", a))
    for I in ti.grouped(ti.ndrange(*u.shape)):
        x = cloud.origin + (I + face_offset(a)) * cloud.dx
        u[I] += explosion_kick(x, center, strength, radius)[a]


@ti.func
def centre_velocity(cloud: ti.template(), I):
    """The air velocity at the centre of cell I: the mean of its two faces per axis."""
    v = ti.math.vec3(0.0)
    for a in ti.static(range(3)):
        e = ti.Vector.unit(3, a, ti.i32)
        u = ti.static(axis(cloud, "air_u", a))
        v[a] = 0.5 * (u[I] + u[I + e])
    return v


@kernel
def _centre_velocity(cloud: CLOUD.type):
    for I in ti.grouped(ti.ndrange(*cloud.rho.shape)):
        cloud.centre_velocity[I] = centre_velocity(cloud, I)
