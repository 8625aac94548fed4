"""Solid boundaries: collider SDFs on the grid, unilateral solid faces, Coulomb walls (Eq. 22),
velocity extrapolation and particle projection out of solids.

The solid signed distance ``phi`` (negative inside) is the minimum of the domain walls and
every collider, rasterised at cell centres together with the velocity and friction of the
nearest solid. Domain walls are exact planes; everything outside the grid is solid.
"""

import numpy as np
import taichi as ti

from simcore.geometry.shapes import ColliderGeometry
from simcore.geometry.transform import velocity_matrix
from simcore.solver.allocation import allocate
from simcore.solver.declarations import LEVEL_SET, STAND_IN_LEVEL_SET
from simcore.solver.device import run_serially
from simcore.solver.launch import cells, kernel, views
from simcore.solver.state import (
    AIR,
    FLUID,
    GRID,
    NEIGHBOURS,
    PARTICLES,
    SOLID,
    Box,
    MacGrid,
    axis,
    box_cells,
    face_column,
    grown_box,
)
from simcore.solver.transfer import in_bounds

BOX, SPHERE, MESH = 0, 1, 2
KINDS = {"box": BOX, "sphere": SPHERE, "mesh": MESH}
# The work of a kernel per cell in device.run_serially's unit, a pressure sweep's cell: the
# face kernels visit three faces a cell, each reading the labels of its two cells or more
# (measured on the 2-core VM: the extrapolation and the solid faces of a 50k-cell box run
# faster in parallel, a pressure sweep of it serially); labelling reads two fields a cell.
FACE_WORK, LABEL_WORK = 12, 4


def faces_serially(box) -> bool:
    """run_serially for a face kernel over ``box``."""
    return run_serially(FACE_WORK * box_cells(box))


# -- signed distances -------------------------------------------------------------------------
@ti.func
def box_sdf(q, half):
    """Exact SDF of an axis-aligned box of half extents ``half`` centred at the origin."""
    d = ti.abs(q) - half
    return ti.max(d, 0.0).norm() + ti.min(ti.max(d[0], ti.max(d[1], d[2])), 0.0)


@ti.func
def corner_weight(f, di: ti.template(), dj: ti.template(), dk: ti.template()):
    """The trilinear weight of the stencil corner (di, dj, dk) (each 0 or 1) at fractions f."""
    return (f[0] if di else 1.0 - f[0]) * (f[1] if dj else 1.0 - f[1]) * (f[2] if dk else 1.0 - f[2])


@ti.func
def clamped_stencil(shape, g):
    """The lower corner and fractions of the trilinear stencil at fractional index g, with g
    clamped into a lattice of ``shape`` (so the eight weights always sum to one), and the
    clamped g."""
    gc = ti.min(ti.max(g, 0.0), ti.Vector(shape, ti.f32) - 1.0001)
    base = ti.cast(ti.floor(gc), ti.i32)
    return base, gc - base, gc


@ti.func
def trilinear(values: ti.template(), g):
    """Trilinear interpolation of a 3-D field at fractional index g, clamped into the field;
    returns the value and the clamped index."""
    base, f, gc = clamped_stencil(values.shape, g)
    result = values[base] * 0.0
    for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
        result += corner_weight(f, di, dj, dk) * values[base + ti.Vector([di, dj, dk])]
    return result, gc


@ti.func
def sample_dense(values: ti.template(), origin, h, q):
    """A dense local SDF at local point q; outside its lattice, the distance to it is added."""
    g = (q - origin) / h
    value, gc = trilinear(values, g)
    return value + (g - gc).norm() * h


@ti.func
def wall_phi(grid: ti.template(), x):
    """Distance to the nearest domain wall (positive inside the grid)."""
    lo = (x - grid.origin).min()
    hi = (grid.origin + ti.Vector(grid.label.shape, ti.f32) * grid.dx - x).min()
    return ti.min(lo, hi)


@ti.func
def cell_center(grid: ti.template(), I):
    return grid.origin + (I + 0.5) * grid.dx


@ti.func
def sample_cells(field: ti.template(), grid: ti.template(), x):
    """A cell-centred field at world position x (trilinear, clamped to the grid)."""
    value, _ = trilinear(field, (x - grid.origin) / grid.dx - 0.5)
    return value


@ti.func
def solid_phi_at(grid: ti.template(), x):
    """Signed distance to the nearest solid: walls (exact) or colliders (from the grid)."""
    return ti.min(wall_phi(grid, x), sample_cells(grid.solid_phi, grid, x))


# -- rasterising colliders ---------------------------------------------------------------------
@kernel
def _rasterize_walls(grid: GRID.type, mu: ti.f32):
    n = grid.solid_phi.shape
    for i, j in ti.ndrange(n[0], n[1]):
        for k in range(n[2]):
            I = ti.Vector([i, j, k])
            grid.solid_phi[I] = wall_phi(grid, cell_center(grid, I))
            grid.solid_v[I] = ti.math.vec3(0.0)
            grid.solid_mu[I] = mu


@ti.func
def shape_sdf(kind: ti.template(), values: ti.template(), to_local, p0, p1, h, scale, x):
    """World-space signed distance of one shape at x. p0/p1: box centre/half extents,
    sphere centre/radius, or mesh lattice origin; ``scale`` maps local distances to world."""
    q = (to_local @ ti.math.vec4(x, 1.0)).xyz
    d = 0.0
    if ti.static(kind == BOX):
        d = box_sdf(q - p0, p1)
    elif ti.static(kind == SPHERE):
        d = (q - p0).norm() - p1[0]
    else:
        d = sample_dense(values, p0, h, q)
    return d * scale


@kernel
def _rasterize_collider(grid: GRID.type, kind: ti.template(), values: cells(ti.f32),
                        to_local: ti.math.mat4, vel: ti.math.mat4, p0: ti.math.vec3,
                        p1: ti.math.vec3, h: ti.f32, scale: ti.f32, mu: ti.f32):
    """Union (min) of one collider into the cell-centred phi, with its velocity and mu."""
    n = grid.solid_phi.shape
    for i, j in ti.ndrange(n[0], n[1]):
        for k in range(n[2]):
            I = ti.Vector([i, j, k])
            x = cell_center(grid, I)
            d = shape_sdf(kind, values, to_local, p0, p1, h, scale, x)
            if d < grid.solid_phi[I]:
                grid.solid_phi[I] = d
                grid.solid_v[I] = (vel @ ti.math.vec4(x, 1.0)).xyz
                grid.solid_mu[I] = mu


@kernel
def _project_out_of_collider(particles: PARTICLES.type, kind: ti.template(), values: cells(ti.f32),
                             to_local: ti.math.mat4, vel: ti.math.mat4, p0: ti.math.vec3,
                             p1: ti.math.vec3, h: ti.f32, scale: ti.f32, margin: ti.f32):
    """Particles inside the collider (exact SDF, not the grid's) move to its surface along
    the SDF gradient and lose the velocity component into it, relative to the solid."""
    for p in range(particles.count[None]):
        xp = particles.x[p]
        phi = shape_sdf(kind, values, to_local, p0, p1, h, scale, xp)
        for _ in range(3):  # a few Newton steps: one is exact for planes, corners need more
            if phi < margin:
                n = ti.math.vec3(0.0)
                for a in ti.static(range(3)):
                    e = ti.Vector.unit(3, a, ti.f32) * (0.5 * margin)
                    n[a] = shape_sdf(kind, values, to_local, p0, p1, h, scale, xp + e) \
                        - shape_sdf(kind, values, to_local, p0, p1, h, scale, xp - e)
                n = n.normalized(1e-12)
                xp += (margin - phi) * n
                rel = particles.v[p] - (vel @ ti.math.vec4(xp, 1.0)).xyz
                un = rel.dot(n)
                if un < 0.0:
                    particles.v[p] -= un * n
                phi = shape_sdf(kind, values, to_local, p0, p1, h, scale, xp)
        particles.x[p] = xp


@kernel
def _solid_normals(grid: GRID.type):
    """Outward unit normals of the solids at cell centres: central differences of phi."""
    n = grid.label.shape
    for i, j in ti.ndrange(n[0], n[1]):
        for k in range(n[2]):
            I = ti.Vector([i, j, k])
            g = ti.math.vec3(0.0)
            for a in ti.static(range(3)):
                e = ti.Vector.unit(3, a, ti.i32)
                hi = ti.min(I + e, ti.Vector([n[0], n[1], n[2]]) - 1)
                lo = ti.max(I - e, 0)
                g[a] = (grid.solid_phi[hi] - grid.solid_phi[lo]) / ti.max(hi[a] - lo[a], 1)
            grid.solid_n[I] = g.normalized(1e-12)


class DeviceShape:
    """A shape's SDF for the kernels: its kind, its mesh level set on the device (a tiny
    stand-in for analytic shapes) and the pose-dependent arguments of ``shape_sdf``."""

    def __init__(self, shape, level_set=None):
        self.shape = shape
        self.level_set = level_set
        values = level_set.values if level_set is not None else np.zeros(STAND_IN_LEVEL_SET, np.float32)
        self.values = allocate(LEVEL_SET, level_set=values.shape)["values"]
        self.values.from_numpy(values.astype(np.float32))

    def arguments(self, matrix: np.ndarray, scale: float, velocity: np.ndarray | None = None):
        """(kind, values, to_local, vel, p0, p1, h, scale) at world matrix ``matrix``;
        ``velocity`` is the affine map x -> v(x) of the moving shape (zero if omitted)."""
        shape = self.shape
        p0 = p1 = (0.0, 0.0, 0.0)
        h = 1.0
        if shape.kind == "box":
            lo, hi = np.asarray(shape.min), np.asarray(shape.max)
            p0, p1 = tuple((lo + hi) / 2), tuple((hi - lo) / 2)
        elif shape.kind == "sphere":
            p0, p1 = shape.center, (shape.radius, 0.0, 0.0)
        else:
            p0, h = tuple(self.level_set.origin), self.level_set.h
        vel = np.zeros((4, 4)) if velocity is None else velocity
        return (KINDS[shape.kind], self.values, ti.math.mat4(np.linalg.inv(matrix).tolist()),
                ti.math.mat4(vel.tolist()), ti.math.vec3(*p0), ti.math.vec3(*p1), h, float(scale))


class ColliderSet:
    """All colliders of a scene, rasterised onto one grid."""

    def __init__(self, colliders, grid: MacGrid, wall_friction: float):
        self.grid = grid
        self.wall_friction = float(wall_friction)
        origin = np.asarray(grid.origin.to_numpy(), float)
        domain = (origin, origin + np.asarray(grid.shape) * grid.dx)  # a mesh's SDF covers only this
        self.geometry = [ColliderGeometry(c, grid.dx, domain) for c in colliders]
        self.device = [DeviceShape(g.shape, g.level_set) for g in self.geometry]
        self.rasterized = False
        self._motion = (0.0, 0.0, 0.0)

    @property
    def animated(self) -> bool:
        return any(g.animated for g in self.geometry)

    def _arguments(self, i: int, frame_old: float, frame_new: float, dt: float):
        """Kernel arguments of collider i at frame_new, moving since frame_old."""
        geo = self.geometry[i]
        m_new = geo.matrix_at(frame_new)
        scale = min(abs(s) for s in geo.transform_at(frame_new).scale)
        return self.device[i].arguments(m_new, scale, velocity_matrix(geo.matrix_at(frame_old), m_new, dt))

    def update(self, frame_old: float, frame_new: float, dt: float) -> None:
        """Rasterise walls and colliders at ``frame_new``; velocities from the motion over dt."""
        self._motion = (frame_old, frame_new, dt)
        if self.rasterized and not self.animated:
            return
        _rasterize_walls(self.grid, self.wall_friction)
        for i, geo in enumerate(self.geometry):
            _rasterize_collider(self.grid, *self._arguments(i, frame_old, frame_new, dt), geo.friction)
        _solid_normals(self.grid)
        self.rasterized = True

    def project_particles(self, particles) -> None:
        """Keep particles out of every collider (at the pose of the last update) and inside
        the domain walls."""
        frame_old, frame_new, dt = self._motion
        margin = 0.02 * self.grid.dx
        for i in range(len(self.geometry)):
            _project_out_of_collider(particles, *self._arguments(i, frame_old, frame_new, dt), margin)
        _clamp_to_walls(particles, self.grid, margin)


@kernel
def _classify_cells(grid: GRID.type, serial: ti.template()):
    n = grid.label.shape
    grid.fluid_box[None] = ti.Vector([n[0], n[1], n[2], 0, 0, 0])
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange(n[0], n[1]):
        k_lo, k_hi = n[2], 0  # this column's fluid extent
        for k in range(n[2]):
            I = ti.Vector([i, j, k])
            if grid.solid_phi[I] < 0.0:
                grid.label[I] = SOLID
            elif grid.particle_count[I] > 0:
                grid.label[I] = FLUID
                k_lo = ti.min(k_lo, k)
                k_hi = k + 1
            else:
                grid.label[I] = AIR
        grid.fluid_span[i, j] = ti.Vector([k_lo, k_hi])
        if k_hi > 0:
            ti.atomic_min(grid.fluid_box[None][0], i)
            ti.atomic_min(grid.fluid_box[None][1], j)
            ti.atomic_min(grid.fluid_box[None][2], k_lo)
            ti.atomic_max(grid.fluid_box[None][3], i + 1)
            ti.atomic_max(grid.fluid_box[None][4], j + 1)
            ti.atomic_max(grid.fluid_box[None][5], k_hi)


def classify_cells(grid: MacGrid, pad: int = 2):
    """Label a cell SOLID inside a solid, else FLUID when it holds a particle, else AIR, and
    record each column's k range of FLUID cells (``grid.fluid_span``). Returns the fluid
    cells' bounding box grown by ``pad`` cells (lo xyz, hi xyz), within which every later
    phase of the substep works."""
    _classify_cells(grid, run_serially(LABEL_WORK * box_cells((0, 0, 0) + grid.shape)))
    return grown_box(grid.fluid_box.to_numpy(), pad, grid.shape)


# -- velocity boundary conditions --------------------------------------------------------------
@ti.func
def face_neighbour_labels(grid: ti.template(), a: ti.template(), I):
    """Labels of the two cells that share face I of axis a (outside the grid: SOLID)."""
    e = ti.Vector.unit(3, a, ti.i32)
    lo, hi = ti.cast(SOLID, ti.i8), ti.cast(SOLID, ti.i8)
    n = grid.label.shape
    if I[a] - 1 >= 0:
        lo = grid.label[I - e]
    if I[a] < n[a]:
        hi = grid.label[I]
    return lo, hi


def enforce_solid_faces(grid: MacGrid, box) -> None:
    """Faces touching a solid cell or a wall carry the solid's velocity component along the
    face's axis where the material would move into the solid (no flux through it); where it
    moves away from the solid, the face keeps the material's velocity: a solid pushes but
    never pulls (a unilateral contact), so material leaves walls, floors and colliders
    freely. A face between two solids takes their velocity."""
    _enforce_solid_faces(grid, box, faces_serially(box))


@kernel
def _enforce_solid_faces(grid: GRID.type, box: Box, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3] + 1), (box[1], box[4] + 1)):
        for a in ti.static(range(3)):
            u = ti.static(axis(grid, "u", a))
            k_lo, k_hi = face_column(box, a, i, j)
            for k in range(k_lo, k_hi):
                I = ti.Vector([i, j, k])
                lo, hi = face_neighbour_labels(grid, a, I)
                if lo == SOLID or hi == SOLID:
                    vs = solid_face_velocity(grid, a, I, lo, hi)
                    # The material's side is hi when the solid is lo: it leaves at u > vs.
                    leaving = (lo == SOLID and hi != SOLID and u[I] > vs) or \
                        (hi == SOLID and lo != SOLID and u[I] < vs)
                    if not leaving:
                        u[I] = vs


@ti.func
def solid_face_velocity(grid: ti.template(), a: ti.template(), I, lo, hi):
    """The axis-``a`` velocity of face I next to a solid: the mean of its solid cells'
    velocity (a domain wall is still)."""
    e = ti.Vector.unit(3, a, ti.i32)
    v = 0.0
    if 0 < I[a] < grid.label.shape[a]:
        vs = 0.0
        cnt = 0.0
        if lo == SOLID:
            vs += grid.solid_v[I - e][a]
            cnt += 1.0
        if hi == SOLID:
            vs += grid.solid_v[I][a]
            cnt += 1.0
        v = vs / cnt
    return v


@ti.func
def face_velocity(grid: ti.template(), a: ti.template(), I, name: ti.template()):
    """Full velocity vector at face I of axis a: own component, others averaged from the 4
    faces around it inside the grid (the trilinear interpolant there). ``name``: the pack's
    per-axis face members to read (a MacGrid's ``u``, a dust cloud's ``u_old``)."""
    v = ti.math.vec3(0.0)
    v[a] = ti.static(axis(grid, name, a))[I]
    for b in ti.static(range(3)):
        if ti.static(b != a):
            ub = ti.static(axis(grid, name, b))
            eb = ti.Vector.unit(3, b, ti.i32)
            ea = ti.Vector.unit(3, a, ti.i32)
            s = 0.0
            cnt = 0.0
            for da, db in ti.static(ti.ndrange(2, 2)):
                J = I - ea * (1 - da) + eb * db
                if 0 <= J[0] < ub.shape[0] and 0 <= J[1] < ub.shape[1] and 0 <= J[2] < ub.shape[2]:
                    s += ub[J]
                    cnt += 1.0
            if cnt > 0:
                v[b] = s / cnt
    return v


@ti.func
def solid_or_outside(grid: ti.template(), J) -> bool:
    """Cell J is a SOLID cell or outside the grid (behind a domain wall)."""
    n = ti.Vector(grid.label.shape)
    return not in_bounds(J, n) or grid.label[ti.min(ti.max(J, 0), n - 1)] == SOLID


@ti.func
def approach_removed(grid: ti.template(), u_star0: ti.template(), u_star1: ti.template(), u_star2: ti.template(),
                     I):
    """How much approach velocity the solids took off cell I's faces on them (enforce_solid_faces,
    from the velocities before it, u_star): sum over its faces on a solid of
    max(0, u_star - u) toward the solid. A grain lying alone on a floor has g dt of it a
    substep, a landing one its whole approach."""
    removed = 0.0
    for b in ti.static(range(3)):
        u, u_star = ti.static(axis(grid, "u", b), views(u_star0, u_star1, u_star2)[b])
        e = ti.Vector.unit(3, b, ti.i32)
        for side in ti.static(range(2)):  # 0: the low face, the solid below; 1: the high face
            F = I + e * side
            J = I + e * (2 * side - 1)
            if solid_or_outside(grid, J):
                toward = -1.0 if side == 0 else 1.0
                removed += ti.max(0.0, (u_star[F] - u[F]) * toward)
    return removed


@kernel(cfg_optimization=False)
def _coulomb_friction(grid: GRID.type, s: cells(ti.f32), rigid: cells(ti.i8), u_star0: cells(ti.f32),
                      u_star1: cells(ti.f32), u_star2: cells(ti.f32), box: Box, serial: ti.template()):
    """Coulomb friction (Eq. 22 with the wall's normal force) on the faces of flowing granular
    cells within one cell of a solid. The solid pushes the cells beside it: in one substep it
    changes their velocity along the normal by the projection's pressure s (pressure.py's
    kinematic pressure, m/s: the weight of the material above, in a layer), or at least by
    the approach it took off their faces on it (approach_removed: a sparse layer, a single
    grain, whose pressure is weak); friction takes at most mu times that load off the
    tangential velocity relative to the solid: u_T <- max(0, 1 - mu load / |u_T|) u_T. A
    cell the solid does not push (it is leaving, or weightless) feels no friction. Rigid
    cells are left to their group (granular._rigid_motion), liquid slides freely (the paper
    applies the frictional condition to sand cells only). Writes u_next; the caller copies
    it back."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3] + 1), (box[1], box[4] + 1)):
        for a in ti.static(range(3)):
            u, u_next = ti.static(axis(grid, "u", a), axis(grid, "u_next", a))
            e = ti.Vector.unit(3, a, ti.i32)
            k_lo, k_hi = face_column(box, a, i, j)
            for k in range(k_lo, k_hi):
                I = ti.Vector([i, j, k])
                u_next[I] = u[I]
                lo, hi = face_neighbour_labels(grid, a, I)
                if lo != SOLID and hi != SOLID and (lo == FLUID or hi == FLUID):  # both inside the grid
                    c0, c1 = I - e, I
                    flowing = rigid[c0] == 0 and rigid[c1] == 0 and (grid.granular[c0] | grid.granular[c1]) == 1
                    # The face sees the solid through its two cells (their mean; the load, the
                    # mean of its FLUID cells').
                    if flowing and 0.5 * (grid.solid_phi[c0] + grid.solid_phi[c1]) < grid.dx:
                        load = 0.0
                        if lo == FLUID:
                            load += ti.max(s[c0], approach_removed(grid, u_star0, u_star1, u_star2, c0))
                        if hi == FLUID:
                            load += ti.max(s[c1], approach_removed(grid, u_star0, u_star1, u_star2, c1))
                        if lo == FLUID and hi == FLUID:
                            load *= 0.5
                        n = (grid.solid_n[c0] + grid.solid_n[c1]).normalized(1e-12)
                        vs = 0.5 * (grid.solid_v[c0] + grid.solid_v[c1])
                        mu = 0.5 * (grid.solid_mu[c0] + grid.solid_mu[c1])
                        rel = face_velocity(grid, a, I, "u") - vs
                        ut = rel - rel.dot(n) * n
                        ut_norm = ut.norm()
                        if load > 0.0 and ut_norm > 1e-12:
                            scale = ti.max(0.0, 1.0 - mu * load / ut_norm)
                            u_next[I] = u[I] - (1.0 - scale) * ut[a]


def apply_friction(grid: MacGrid, box, s, rigid, u_star) -> None:
    """Coulomb friction at solids on the flowing granular cells (``_coulomb_friction``), with
    ``s`` the pressure that carries them (cells, kinematic), ``rigid`` the rigid cells (int8
    cells, 1: left alone) and ``u_star`` the three axes' face velocities before the walls."""
    _coulomb_friction(grid, s, rigid, *u_star, box, faces_serially(box))
    copy_faces(grid.u_next, grid.u, box)


def mark_exposed(grid: MacGrid, box) -> None:
    """grid.exposed = 1 where the cell or one of its 26 neighbours is an AIR cell: particles
    there are at the material's surface (the transitions' air-neighbour test, and where the
    wind reaches)."""
    _mark_exposed(grid, box, faces_serially(box))


@kernel
def _mark_exposed(grid: GRID.type, box: Box, serial: ti.template()):
    n = grid.label.shape
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            found = 0
            for off in ti.static(ti.grouped(ti.ndrange((-1, 2), (-1, 2), (-1, 2)))):
                J = I + off
                if 0 <= J[0] < n[0] and 0 <= J[1] < n[1] and 0 <= J[2] < n[2]:
                    if grid.label[J] == AIR:
                        found = 1
            grid.exposed[I] = found


# -- extrapolation ----------------------------------------------------------------------------
@ti.func
def next_to_fluid(grid: ti.template(), a: ti.template(), I) -> bool:
    lo, hi = face_neighbour_labels(grid, a, I)
    return lo == FLUID or hi == FLUID


def extrapolate_velocity(grid: MacGrid, box) -> None:
    """Faces not next to a fluid cell take the mean of their face neighbours that are. G2P
    runs on particles in fluid cells (a particle in a solid-labelled cell is pushed out the
    next substep), whose stencils reach one face beyond them, so one layer is what it needs.
    In place: it writes only faces it never reads. A face column visits only the k range
    that a FLUID cell can reach (``reach``)."""
    _extrapolate_velocity(grid, box, faces_serially(box))


@ti.func
def reach(grid: ti.template(), i, j):
    """The k range [lo, hi) of the faces in column (i, j), of any axis, that the extrapolation
    can change: a face takes a value only from a neighbour face next to a FLUID cell C, so
    C - I lies within [-2, 1] along the face's axis and [-1, 1] across it; over the FLUID
    spans of columns i - 2 .. i + 1, j - 2 .. j + 1 (classify_cells), k from lo - 1 to hi + 1."""
    n = grid.label.shape
    lo, hi = n[2] + 1, 0
    for di, dj in ti.static(ti.ndrange((-2, 2), (-2, 2))):
        if 0 <= i + di < n[0] and 0 <= j + dj < n[1]:
            span = grid.fluid_span[i + di, j + dj]
            if span[1] > span[0]:
                lo = ti.min(lo, span[0] - 1)
                hi = ti.max(hi, span[1] + 2)
    return lo, hi


@kernel(cfg_optimization=False)
def _extrapolate_velocity(grid: GRID.type, box: Box, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3] + 1), (box[1], box[4] + 1)):
        lo, hi = reach(grid, i, j)  # the same for every axis
        for a in ti.static(range(3)):
            u = ti.static(axis(grid, "u", a))
            k_lo, k_hi = face_column(box, a, i, j)
            for k in range(ti.max(lo, k_lo), ti.min(hi, k_hi)):
                I = ti.Vector([i, j, k])
                if not next_to_fluid(grid, a, I):
                    s = 0.0
                    cnt = 0
                    for q in ti.static(range(6)):
                        J = I + ti.Vector(NEIGHBOURS[q])
                        if 0 <= J[0] < u.shape[0] and 0 <= J[1] < u.shape[1] and 0 <= J[2] < u.shape[2]:
                            if next_to_fluid(grid, a, J):
                                s += u[J]
                                cnt += 1
                    if cnt > 0:
                        u[I] = s / cnt


def copy_faces(src, dst, box) -> None:
    """dst = src on the faces of the cells of ``box``, of the three axes (``src`` and ``dst``:
    the axes' face arrays, e.g. a MacGrid's ``u``), in one launch."""
    _copy_faces(*src, *dst, box, run_serially(3 * box_cells(box)), False)


def clear_faces(faces, box) -> None:
    """faces = 0 on the faces of the cells of ``box``, of the three axes, in one launch."""
    _copy_faces(*faces, *faces, box, run_serially(3 * box_cells(box)), True)


@ti.func
def copy_axis_faces(src: ti.template(), dst: ti.template(), a: ti.template(), box, serial: ti.template(),
                    clear: ti.template()):
    """dst = src (or 0, with ``clear``) on the axis-``a`` faces of the cells of ``box`` (a
    loop: call it at a kernel's top level)."""
    e = ti.Vector.unit(3, a, ti.i32)
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3] + e[0]), (box[1], box[4] + e[1])):
        for k in range(box[2], box[5] + e[2]):
            dst[i, j, k] = 0.0 if ti.static(clear) else src[i, j, k]


@kernel
def _copy_faces(src0: cells(ti.f32), src1: cells(ti.f32), src2: cells(ti.f32), dst0: cells(ti.f32),
                dst1: cells(ti.f32), dst2: cells(ti.f32), box: Box, serial: ti.template(), clear: ti.template()):
    for a in ti.static(range(3)):
        src, dst = ti.static(views(src0, src1, src2)[a], views(dst0, dst1, dst2)[a])
        copy_axis_faces(src, dst, a, box, serial, clear)


# -- particles --------------------------------------------------------------------------------
@kernel
def _clamp_to_walls(particles: PARTICLES.type, grid: GRID.type, margin: ti.f32):
    """Particles stay inside the domain; velocity into a wall is removed."""
    lo = grid.origin + margin
    hi = grid.origin + ti.Vector(grid.label.shape, ti.f32) * grid.dx - margin
    for p in range(particles.count[None]):
        xp = particles.x[p]
        for a in ti.static(range(3)):
            if xp[a] < lo[a]:
                xp[a] = lo[a]
                particles.v[p][a] = ti.max(particles.v[p][a], 0.0)
            elif xp[a] > hi[a]:
                xp[a] = hi[a]
                particles.v[p][a] = ti.min(particles.v[p][a], 0.0)
        particles.x[p] = xp
