"""The dust cloud: an Eulerian density field with its own velocity (paper §4.2, Eq. 13-14).

State on the simulation's grid: the cloud density ``rho`` (kg/m^3, cell centres) and the
velocity ``u`` of the dust-laden air (MAC faces, like the particles' grid). Each substep
(Algorithm 1, lines 19-20), after the particles:

1. Eq. 13, the air: ``u`` is advected semi-Lagrangian (RK2 backtrace), relaxes toward the
   ambient wind ``w(x)`` at the ``air_drag`` rate, ``u += (1 - exp(-k dt)) (w - u)``, and is
   projected to be divergence free with granular/liquid cells and colliders as obstacles
   moving with their own velocity (to a relative residual of AIR_TOLERANCE: the air only
   carries the dust, and a visual cloud needs no more). The outer layer of cells is
   open air (pressure zero) on the sides and at the top, so a wind blows through the box and
   a vortex can draw air in and lift it; the floor, the colliders and the material are
   closed. Air sealed in by material has no open boundary; a tiny diagonal shift (AIR_SHIFT)
   keeps its pressure problem solvable. The dust itself never crosses a wall; dust that a
   moving collider sweeps over is pushed out of it along the collider's normal.
2. Eq. 14, the dust: ``rho`` is transported by ``u`` plus the settling velocity (along
   gravity, between air cells only) with a finite-volume MUSCL scheme (minmod slopes, the
   upwind face value ``rho_L + (1 - c)/2 minmod``). Every face flux leaves one cell and
   enters the next, so the transport conserves mass exactly; it is bounded (TVD slopes) and
   positive (a cell's outflow is scaled down to what it holds), sub-cycled at half a cell
   per step. No flux crosses a solid or a wall. Then implicit diffusion,
   ``(I - lambda dt laplacian) rho' = rho`` with zero flux through solids, solved by the
   project's MGPCG (pressure.PressureSolver.diffuse), and dissipation ``rho *= exp(-d dt)``,
   whose loss is counted in ``discarded``.

Grains become cloud through :meth:`DustCloud.deposit` (transitions.py): mass splatted
trilinearly into the non-solid cells around the particle, momentum mixed into ``u``.
"""

import math

import numpy as np
import taichi as ti

from .boundary import copy_faces, corner_weight, face_neighbour_labels, solid_face_velocity, trilinear
from .state import AIR, FLUID, SOLID, Box, MacGrid, face_offset
from .transfer import in_bounds
from .wind import explosion_kick

TRANSPORT_CFL = 0.5  # cells per transport sub-step
BOX_MARGIN = 4  # cells around the dust (plus its travel) that the cloud's steps cover
AIR_TOLERANCE = 1e-3  # relative residual of the air's projection: it only carries dust
AIR_SHIFT = 1e-4  # the air solve's regularisation (pressure.PressureSolver.project's shift)


@ti.func
def minmod(a, b):
    r = 0.0
    if a * b > 0.0:
        r = a if ti.abs(a) < ti.abs(b) else b
    return r


@ti.data_oriented
class DustCloud:
    """The cloud's fields on a grid of ``grid.shape`` cells; ``u`` and ``label`` make it a
    grid the pressure solver can project (the air's own MAC grid)."""

    def __init__(self, grid: MacGrid, settings, gravity):
        self.settings = settings
        self.shape = grid.shape
        self.dx = grid.dx
        self.origin = grid.origin
        nx, ny, nz = self.shape
        face_shapes = [(nx + 1, ny, nz), (nx, ny + 1, nz), (nx, ny, nz + 1)]
        self.rho = ti.field(ti.f32, shape=self.shape)
        self.u = [ti.field(ti.f32, shape=s) for s in face_shapes]
        self.u_old = [ti.field(ti.f32, shape=s) for s in face_shapes]
        self.flux = [ti.field(ti.f32, shape=s) for s in face_shapes]
        self.v_dust = [ti.field(ti.f32, shape=s) for s in face_shapes]  # the dust's transport velocity
        # The air projection's labels: FLUID = air (an unknown), SOLID = obstacle, AIR = sky.
        self.label = ti.field(ti.i8, shape=self.shape)
        self.s_air = ti.field(ti.f32, shape=self.shape)  # its pressure, the next warm start
        self.open_cells = ti.field(ti.i8, shape=self.shape)  # FLUID where dust may diffuse
        self.outflow = ti.field(ti.f32, shape=self.shape)  # per cell: the positivity factor
        # Deposits of the substep: mass (kg) and momentum (kg m/s) per cell.
        self.add_mass = ti.field(ti.f32, shape=self.shape)
        self.add_momentum = ti.Vector.field(3, ti.f32, shape=self.shape)
        self.centre_velocity = ti.Vector.field(3, ti.f32, shape=self.shape)  # for export
        self.acc = ti.field(ti.f64, shape=2)
        self.max_face = ti.field(ti.f32, shape=())  # the fastest transport of the last substep
        self.bounds = ti.Vector.field(6, ti.i32, shape=())
        self.last_box = (0, 0, 0) + self.shape  # of the last step: all the dust lies in it
        g = np.asarray(gravity, float)
        down = g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.zeros(3)
        self.settling = ti.math.vec3(*(settings.settling_speed * down))
        self.discarded = 0.0  # kg removed by dissipation and by transitions.discard (float64)
        self.active = False  # whether the cloud holds mass (else its steps are skipped)

    # -- mass ---------------------------------------------------------------------------
    def mass(self) -> float:
        """The cloud's total mass, kg (summed in float64)."""
        return float(_total(self.rho, self.acc)) * self.dx**3

    @ti.func
    def deposit(self, grid: ti.template(), x, m, v):
        """Splat mass ``m`` (kg) moving at ``v`` into the 8 cells around ``x`` (trilinear
        weights over the non-solid cells, renormalised so that all of ``m`` lands)."""
        g = (x - self.origin) / self.dx - 0.5
        g = ti.min(ti.max(g, 0.0), ti.Vector(self.shape, ti.f32) - 1.0)
        base = ti.min(ti.cast(ti.floor(g), ti.i32), ti.Vector(self.shape) - 2)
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
                ti.atomic_add(self.add_mass[J], share * m)
                ti.atomic_add(self.add_momentum[J], share * m * v)

    def absorb_deposits(self) -> None:
        """Add the substep's deposits to the cloud: u takes the mass-weighted mean of its
        velocity and the deposits' (Eq. 13's initial value), then rho grows."""
        _mix_momentum(self)
        _add_deposits(self)
        self.active = True

    # -- Eq. 13-14 ----------------------------------------------------------------------
    def box(self, forces, dt: float) -> tuple[int, ...]:
        """The cells the cloud's steps work in: those holding dust, grown by as many cells as
        it can travel this substep (at the fastest of its last speed and the winds) plus
        BOX_MARGIN for the stencils. Outside it the air is the ambient wind and holds no dust."""
        _cloud_bounds(self.rho, self.bounds)
        b = self.bounds[None]
        speed = max(self.max_face[None], forces.max_speed)
        pad = BOX_MARGIN + math.ceil(speed * dt / self.dx)
        lo = [max(int(b[a]) - pad, 0) for a in range(3)]
        hi = [min(int(b[a + 3]) + pad, self.shape[a]) for a in range(3)]
        return tuple(lo + [max(h, l) for h, l in zip(hi, lo)])

    def step(self, grid: MacGrid, pressure, forces, dt: float) -> int:
        """Lines 19-20 of Algorithm 1 in the cloud's box; returns the air solve's CG iterations."""
        s = self.settings
        box = self.last_box = self.box(forces, dt)
        _ambient(self, forces, box)
        whole = (0, 0, 0) + self.shape  # the backtrace may read outside the box
        for a in range(3):
            copy_faces(self.u[a], self.u_old[a], a, whole)
        for a in range(3):
            _advect_face(self, a, dt, box)
        _relax_to_wind(self, forces, 1.0 - math.exp(-s.air_drag * dt), box)
        _air_labels(grid, self.label, self.open_cells, box)
        for a in range(3):
            _obstacle_faces(grid, self, a, box)
        iterations = pressure.project(self, box, self.s_air, AIR_TOLERANCE, AIR_SHIFT)
        _evict_from_solids(grid, self, box)
        self._transport(grid, dt, box)
        if s.diffusion > 0.0:
            pressure.diffuse(self.rho, self.open_cells, self.dx**2 / (s.diffusion * dt), box)
            # Backward Euler keeps rho >= 0 exactly, an iterative solve only to its tolerance:
            # clamp its round-off (about 1e-19 kg/m^3) and book it, so the total stays exact.
            self.discarded -= float(_clamp_negative(self.rho, self.acc, box)) * self.dx**3
        if s.dissipation > 0.0:
            lost = _dissipate(self.rho, math.exp(-s.dissipation * dt), self.acc, box)
            self.discarded += float(lost) * self.dx**3
        return iterations

    def _transport(self, grid: MacGrid, dt: float, box) -> None:
        """Eq. 14's advection term, sub-cycled at TRANSPORT_CFL cells per sub-step."""
        self.max_face[None] = 0.0
        for a in range(3):
            _transport_velocity(grid, self, a, box)
        cells = self.max_face[None] * dt / self.dx
        steps = max(1, math.ceil(cells / TRANSPORT_CFL))
        h = dt / steps
        for _ in range(steps):
            for a in range(3):
                _face_flux(grid, self, a, h, box)
            _outflow_limit(self, box)
            _apply_flux(self, box)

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
        return {"rho": self.rho.to_numpy(), "s_air": self.s_air.to_numpy(),
                **{f"u{a}": self.u[a].to_numpy() for a in range(3)},
                "discarded": np.float64(self.discarded)}

    def restore(self, state: dict) -> None:
        self.rho.from_numpy(state["rho"])
        self.s_air.from_numpy(state["s_air"])
        for a in range(3):
            self.u[a].from_numpy(state[f"u{a}"])
        self.discarded = float(state["discarded"])
        self.active = self.mass() > 0.0


# -- kernels ----------------------------------------------------------------------------------
@ti.kernel
def _total(values: ti.template(), acc: ti.template()) -> ti.f64:
    acc[0] = 0.0
    for I in ti.grouped(values):
        acc[0] += ti.cast(values[I], ti.f64)
    return acc[0]


@ti.kernel
def _cloud_bounds(rho: ti.template(), bounds: ti.template()):
    """The bounding box of the cells holding dust (lo xyz, hi xyz exclusive; empty: lo > hi),
    one column at a time (a few atomics per column, not per cell)."""
    n = rho.shape
    bounds[None] = ti.Vector([n[0], n[1], n[2], 0, 0, 0])
    for i, j in ti.ndrange(n[0], n[1]):
        k_lo, k_hi = n[2], 0
        for k in range(n[2]):
            if rho[i, j, k] > 0.0:
                k_lo = ti.min(k_lo, k)
                k_hi = k + 1
        if k_hi > 0:
            ti.atomic_min(bounds[None][0], i)
            ti.atomic_max(bounds[None][3], i + 1)
            ti.atomic_min(bounds[None][1], j)
            ti.atomic_max(bounds[None][4], j + 1)
            ti.atomic_min(bounds[None][2], k_lo)
            ti.atomic_max(bounds[None][5], k_hi)


@ti.kernel
def _ambient(cloud: ti.template(), forces: ti.template(), box: Box):
    """Faces outside the box hold the ambient wind (they carry no dust)."""
    for a in ti.static(range(3)):
        e = ti.Vector.unit(3, a, ti.i32)
        for I in ti.grouped(cloud.u[a]):
            inside = True
            for b in ti.static(range(3)):
                if I[b] < box[b] or I[b] > box[b + 3] - 1 + e[b]:
                    inside = False
            if not inside:
                x = cloud.origin + (I + face_offset(a)) * cloud.dx
                cloud.u[a][I] = forces.velocity(x)[a]


@ti.func
def face_value(cloud: ti.template(), a: ti.template(), x):
    """The old axis-``a`` velocity at world point x (trilinear on the face lattice)."""
    g = (x - cloud.origin) / cloud.dx - face_offset(a)
    value, _ = trilinear(cloud.u_old[a], g)
    return value


@ti.func
def air_velocity(cloud: ti.template(), x):
    return ti.math.vec3(face_value(cloud, 0, x), face_value(cloud, 1, x), face_value(cloud, 2, x))


@ti.kernel
def _advect_face(cloud: ti.template(), a: ti.template(), dt: ti.f32, box: Box):
    """Semi-Lagrangian advection of u_a by the old velocity, midpoint backtrace."""
    e = ti.Vector.unit(3, a, ti.i32)
    for I in ti.grouped(ti.ndrange((box[0], box[3] + e[0]), (box[1], box[4] + e[1]), (box[2], box[5] + e[2]))):
        x = cloud.origin + (I + face_offset(a)) * cloud.dx
        mid = x - 0.5 * dt * air_velocity(cloud, x)
        cloud.u[a][I] = face_value(cloud, a, x - dt * air_velocity(cloud, mid))


@ti.kernel
def _relax_to_wind(cloud: ti.template(), forces: ti.template(), blend: ti.f32, box: Box):
    """Air drag: u += (1 - exp(-k dt)) (w - u), per face."""
    for a in ti.static(range(3)):
        e = ti.Vector.unit(3, a, ti.i32)
        for I in ti.grouped(ti.ndrange((box[0], box[3] + e[0]), (box[1], box[4] + e[1]), (box[2], box[5] + e[2]))):
            x = cloud.origin + (I + face_offset(a)) * cloud.dx
            cloud.u[a][I] += blend * (forces.velocity(x)[a] - cloud.u[a][I])


@ti.kernel
def _air_labels(grid: ti.template(), label: ti.template(), open_cells: ti.template(), box: Box):
    """The air solve's labels (obstacles: solids and cells holding particles; the outer layer
    of air cells on the sides and the top is open, pressure zero), and the cells the dust may
    diffuse through (all non-solid). Outside the box the air is ambient (open) and the dust
    walled off: it holds none. The box's own outer layer is open too, except on the floor,
    so that the solve's unknowns keep a cell of margin inside it."""
    n = label.shape
    for I in ti.grouped(label):
        lab = grid.label[I]
        inside = box[0] <= I[0] < box[3] and box[1] <= I[1] < box[4] and box[2] <= I[2] < box[5]
        edge = (I[0] == box[0] or I[0] == box[3] - 1 or I[1] == box[1] or I[1] == box[4] - 1
                or I[2] == box[5] - 1 or (I[2] == box[2] and box[2] > 0))
        outer = I[0] == 0 or I[0] == n[0] - 1 or I[1] == 0 or I[1] == n[1] - 1 or I[2] == n[2] - 1
        label[I] = AIR
        open_cells[I] = SOLID
        if inside:
            label[I] = SOLID if lab != AIR else (AIR if outer or edge else FLUID)
            open_cells[I] = FLUID if lab != SOLID else SOLID


@ti.kernel
def _obstacle_faces(grid: ti.template(), cloud: ti.template(), a: ti.template(), box: Box):
    """Faces of an obstacle carry its velocity: the solid's, or the particles' (grid.u)."""
    e = ti.Vector.unit(3, a, ti.i32)
    for I in ti.grouped(ti.ndrange((box[0], box[3] + e[0]), (box[1], box[4] + e[1]), (box[2], box[5] + e[2]))):
        lo, hi = face_neighbour_labels(grid, a, I)
        if lo == SOLID or hi == SOLID:
            cloud.u[a][I] = solid_face_velocity(grid, a, I, lo, hi)
        elif lo == FLUID or hi == FLUID:
            cloud.u[a][I] = grid.u[a][I]


@ti.kernel
def _evict_from_solids(grid: ti.template(), cloud: ti.template(), box: Box):
    """Dust in a cell a collider has moved into goes to the first free cell along the
    collider's outward normal (beyond its depth); it stays put when there is none."""
    for I in ti.grouped(ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5]))):
        if grid.label[I] == SOLID and cloud.rho[I] > 0.0:
            x = cloud.origin + (I + 0.5) * cloud.dx
            target = ti.cast(ti.floor((x + grid.solid_n[I] * (-grid.solid_phi[I] + 0.75 * cloud.dx) - cloud.origin)
                                      / cloud.dx), ti.i32)
            if in_bounds(target, cloud.shape):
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
        v = cloud.u[a][I]
        if lo == AIR and hi == AIR:
            v += cloud.settling[a]
    return v


@ti.func
def rho_at(cloud: ti.template(), I):
    """The density of cell I, 0 outside the grid."""
    r = 0.0
    if in_bounds(I, cloud.shape):
        r = cloud.rho[I]
    return r


@ti.kernel
def _transport_velocity(grid: ti.template(), cloud: ti.template(), a: ti.template(), box: Box):
    """v_dust on the box's axis-a faces, and the fastest next to dust (it sets the sub-steps)."""
    e = ti.Vector.unit(3, a, ti.i32)
    for I in ti.grouped(ti.ndrange((box[0], box[3] + e[0]), (box[1], box[4] + e[1]), (box[2], box[5] + e[2]))):
        v = transport_velocity(grid, cloud, a, I)
        cloud.v_dust[a][I] = v
        if rho_at(cloud, I) > 0.0 or rho_at(cloud, I - e) > 0.0:
            ti.atomic_max(cloud.max_face[None], ti.abs(v))


@ti.kernel
def _face_flux(grid: ti.template(), cloud: ti.template(), a: ti.template(), h: ti.f32, box: Box):
    """Eq. 14's advective flux through every axis-a face over h, in kg/m^3 of the upwind cell:
    c rho_face with c = v h / dx and the MUSCL face value rho_L + (1 - c)/2 minmod. None
    crosses the box's faces."""
    e = ti.Vector.unit(3, a, ti.i32)
    for I in ti.grouped(ti.ndrange((box[0], box[3] + e[0]), (box[1], box[4] + e[1]), (box[2], box[5] + e[2]))):
        v = cloud.v_dust[a][I]
        f = 0.0
        if v != 0.0 and box[a] < I[a] < box[a + 3]:
            up, down, far = I - e, I, I - 2 * e  # upwind cell, downwind cell, the one behind
            if v < 0.0:
                up, down, far = I, I - e, I + e
            r_up = cloud.rho[up]  # inside the grid: the face is inside the box
            if r_up > 0.0:  # (an empty upwind cell sends nothing: its minmod slope is 0)
                c = ti.abs(v) * h / cloud.dx
                slope = minmod(r_up - rho_at(cloud, far), rho_at(cloud, down) - r_up)
                f = ti.math.sign(v) * c * (r_up + 0.5 * (1.0 - c) * slope)
        cloud.flux[a][I] = f


@ti.kernel
def _outflow_limit(cloud: ti.template(), box: Box):
    """Per cell, the factor (<= 1) that keeps its outflow within what it holds."""
    for I in ti.grouped(ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5]))):
        out = 0.0
        for a in ti.static(range(3)):
            e = ti.Vector.unit(3, a, ti.i32)
            out += ti.max(cloud.flux[a][I + e], 0.0) + ti.max(-cloud.flux[a][I], 0.0)
        cloud.outflow[I] = 1.0 if out <= cloud.rho[I] else cloud.rho[I] / out


@ti.func
def limited_flux(cloud: ti.template(), a: ti.template(), I):
    """Flux through face I (positive along +a), scaled by its upwind cell's factor."""
    e = ti.Vector.unit(3, a, ti.i32)
    f = cloud.flux[a][I]
    result = 0.0
    if f > 0.0:
        result = f * cloud.outflow[I - e]
    elif f < 0.0:
        result = f * cloud.outflow[I]
    return result


@ti.kernel
def _apply_flux(cloud: ti.template(), box: Box):
    for I in ti.grouped(ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5]))):
        change = 0.0
        for a in ti.static(range(3)):
            e = ti.Vector.unit(3, a, ti.i32)
            change += limited_flux(cloud, a, I) - limited_flux(cloud, a, I + e)
        cloud.rho[I] = ti.max(cloud.rho[I] + change, 0.0)


@ti.kernel
def _clamp_negative(rho: ti.template(), acc: ti.template(), box: Box) -> ti.f64:
    """rho = max(rho, 0); returns the density added (summed over cells, >= 0)."""
    acc[1] = 0.0
    for I in ti.grouped(ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5]))):
        if rho[I] < 0.0:
            acc[1] += ti.cast(-rho[I], ti.f64)
            rho[I] = 0.0
    return acc[1]


@ti.kernel
def _dissipate(rho: ti.template(), factor: ti.f32, acc: ti.template(), box: Box) -> ti.f64:
    """rho *= exp(-d dt); returns the density removed (summed over cells)."""
    acc[1] = 0.0
    for I in ti.grouped(ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5]))):
        lost = rho[I] * (1.0 - factor)
        rho[I] -= lost
        acc[1] += ti.cast(lost, ti.f64)
    return acc[1]


@ti.kernel
def _mix_momentum(cloud: ti.template()):
    """u = (rho u + dp) / (rho + dm) per face, with the deposits averaged onto the face."""
    inv_v = 1.0 / cloud.dx**3
    for a in ti.static(range(3)):
        e = ti.Vector.unit(3, a, ti.i32)
        for I in ti.grouped(cloud.u[a]):
            rho, dm, dp = 0.0, 0.0, 0.0
            for side in ti.static(range(2)):
                J = I - e * side
                if in_bounds(J, cloud.shape):
                    rho += 0.5 * cloud.rho[J]
                    dm += 0.5 * cloud.add_mass[J] * inv_v
                    dp += 0.5 * cloud.add_momentum[J][a] * inv_v
            if dm > 0.0:
                cloud.u[a][I] = (rho * cloud.u[a][I] + dp) / (rho + dm)


@ti.kernel
def _add_deposits(cloud: ti.template()):
    inv_v = 1.0 / cloud.dx**3
    for I in ti.grouped(cloud.rho):
        cloud.rho[I] += cloud.add_mass[I] * inv_v
        cloud.add_mass[I] = 0.0
        cloud.add_momentum[I] = ti.math.vec3(0.0)


@ti.kernel
def _kick_faces(cloud: ti.template(), a: ti.template(), center: ti.math.vec3, strength: ti.f32, radius: ti.f32):
    for I in ti.grouped(cloud.u[a]):
        x = cloud.origin + (I + face_offset(a)) * cloud.dx
        cloud.u[a][I] += explosion_kick(x, center, strength, radius)[a]


@ti.func
def centre_velocity(cloud: ti.template(), I):
    """The air velocity at the centre of cell I: the mean of its two faces per axis."""
    v = ti.math.vec3(0.0)
    for a in ti.static(range(3)):
        e = ti.Vector.unit(3, a, ti.i32)
        v[a] = 0.5 * (cloud.u[a][I] + cloud.u[a][I + e])
    return v


@ti.kernel
def _centre_velocity(cloud: ti.template()):
    for I in ti.grouped(cloud.rho):
        cloud.centre_velocity[I] = centre_velocity(cloud, I)
