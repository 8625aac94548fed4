"""Transitions between grains, dust particles and the dust cloud (paper §5.1-5.3, Eq. 15-18).

Algorithm 1 lines 5-10 (:meth:`Transitions.break_up`: the air-neighbour test, Eq. 16's relative
velocity, grains to cloud and fragmentation, Eq. 15) and lines 21-22 (:meth:`Transitions.condense`:
condensation, Eq. 17-18, and the discarding of thin still cloud), every mass moved counted in
reductions.ACC. docs/dust.md explains the rules, their departures from Algorithm 1 and the bookkeeping.
"""

import math

import numpy as np
import taichi as ti

from simcore.solver.allocation import allocate
from simcore.solver.binning import bin_particles, cell_of, flat
from simcore.solver.declarations import NEIGHBOURS, NO_CLOUD
from simcore.solver.declarations import TRANSITIONS as TRANSITIONS_ARRAYS
from simcore.solver.launch import Cells, Layout, cells, kernel
from simcore.solver.phases.dust import CLOUD, DustCloud, centre_velocity, deposit, region_of
from simcore.solver.reductions import ACC
from simcore.solver.state import (
    DUST,
    GRANULAR,
    GRID,
    LIQUID,
    PARTICLES,
    SOLID,
    Box,
    array,
    copy_particle,
    take_slots,
)
from simcore.solver.transfer import in_bounds

REMOVE = -1  # a particle's flag: it becomes cloud
DISCARD_FRACTION = 1e-3  # still cloud below this fraction of rho_th per cell is dropped
MAX_PIECES = 8  # the most dust particles one condensing neighbourhood makes
CLOUD_CAP = 0.05  # a cell's cloud holds at most this fraction of the material's bulk density
OFF = -1.0  # a threshold that is switched off
QUANTUM_FRACTION = 2.0**-8  # of rho_th dx^3: at most condensation's unit of mass (Transitions.quantum)
# SERIAL_LOOPS: no integer atomic (ti.atomic_add on particles.count, an int ``+=`` into a
# kernel's returned total) sits inside a serial loop with run-time bounds. On Mesa's llvmpipe
# with Taichi 1.7.4's SPIR-V such a loop loses iterations (docs/backends.md, "Measured": the
# fragmenting powder kept 0.197 kg of grains on Vulkan); float atomics there are fine.

# The transitions' arrays (Transitions): the masses moved, the per-cell velocity bounds and the
# condensation's spawns (one cell each when condensation is off).
TRANSITIONS = Layout(
    moved=array(dtype=ACC, ndim=1), v_lo=Cells(ti.math.vec3), v_hi=Cells(ti.math.vec3),
    spawn_mass=Cells(ti.f32), spawn_x=Cells(ti.math.vec3),
    spawn_v=Cells(ti.math.vec3))


CULL_MARGIN = 1e-3  # relative: a cell is skipped only when all of it lies beyond h (f32 round-off)


@ti.func
def within_reach(grid: ti.template(), x, J, h2) -> bool:
    """Whether cell J of the grid comes within h of x (h2 = h^2): the squared distance from x
    to the cell's box, in cells, against h^2 / dx^2. A particle binned in a cell it does not
    lie in (clamped to the grid) is farther from x than the cell, so a cell this rejects holds
    no particle of weight W(d, h) > 0. With h = dx / sqrt(2), 11.4 of the 27 cells around a
    particle on average (the volume of a cell grown by h)."""
    g = (x - grid.origin) / grid.dx
    d2 = 0.0
    for a in ti.static(range(3)):
        d = ti.max(0.0, ti.max(J[a] - g[a], g[a] - (J[a] + 1)))
        d2 += d * d
    return in_bounds(J, grid.label.shape) and d2 * grid.dx**2 <= h2 * (1.0 + CULL_MARGIN)


@kernel
def _neighbour_table(particles: PARTICLES.type, near_x: array(dtype=ti.math.vec4, ndim=1),
                     near_v: array(dtype=ti.math.vec3, ndim=1)):
    """Row q of the neighbour table is particle sorted[q] (the binned order): its position and
    mass, and its velocity; ``slot[i]`` becomes particle i's row (the binning's scratch, free
    until the next binning). Eq. 16's sums then read a cell's particles as one contiguous run
    of two arrays, without the index through ``sorted`` and the three arrays it leads to
    (docs/benchmarks.md, "Eq. 16 over a neighbour table")."""
    for q in range(particles.count[None]):
        i = particles.sorted[q]
        near_x[q] = ti.math.vec4(particles.x[i], particles.mass[i])
        near_v[q] = particles.v[i]
        particles.slot[i] = q


@ti.func
def relative_velocity(particles: ti.template(), grid: ti.template(), near_x: ti.template(), near_v: ti.template(),
                      p, h2):
    """Eq. 16: u_p minus the m W(d, h)-weighted mean velocity of the other particles around it
    (W = max(0, 1 - d^2 / h^2), over the cells within h of x_p), from the neighbour table
    (``_neighbour_table``: particle p is its row ``slot[p]``). Every particle of those cells is
    summed, with W = 0 for itself and beyond h (an exact zero: the sums are those over the
    particles within h, without a branch)."""
    x = particles.x[p]
    q_p = particles.slot[p]
    c = cell_of(grid, x)
    sw, swv = 0.0, ti.math.vec3(0.0)
    for off in ti.grouped(ti.ndrange((-1, 2), (-1, 2), (-1, 2))):
        J = c + off
        if within_reach(grid, x, J, h2):
            start = grid.cell_start[flat(grid, J)]
            for q in range(start, start + grid.particle_count[J]):
                row = near_x[q]
                d = ti.math.vec3(row[0], row[1], row[2]) - x
                w = ti.max(0.0, 1.0 - d.norm_sqr() / h2)
                if q == q_p:
                    w = 0.0
                sw += row[3] * w
                swv += row[3] * w * near_v[q]
    u_rel = ti.math.vec3(0.0)
    if sw > 0.0:
        u_rel = particles.v[p] - swv / sw
    return u_rel


@kernel
def _velocity_bounds(particles: PARTICLES.type, grid: GRID.type, transitions: TRANSITIONS.type):
    """Per cell, the bounding box of its particles' velocities."""
    n = transitions.v_lo.shape
    for i, j in ti.ndrange(n[0], n[1]):
        for k in range(n[2]):
            transitions.v_lo[i, j, k] = ti.math.vec3(3.0e38)
            transitions.v_hi[i, j, k] = ti.math.vec3(-3.0e38)
    for p in range(particles.count[None]):
        cell = cell_of(grid, particles.x[p])
        ti.atomic_min(transitions.v_lo[cell], particles.v[p])
        ti.atomic_max(transitions.v_hi[cell], particles.v[p])


@ti.func
def relative_speed_bound(grid: ti.template(), v_lo: ti.template(), v_hi: ti.template(), x, c, u, h2):
    """An upper bound of |u_rel| (Eq. 16) for a particle at x, in cell c, of velocity u: the
    farthest corner of the velocity box of the cells within h of it (a weighted mean lies
    inside it). It skips the neighbour sums wherever the material moves as one."""
    lo, hi = u, u
    for off in ti.grouped(ti.ndrange((-1, 2), (-1, 2), (-1, 2))):
        J = c + off
        if within_reach(grid, x, J, h2):
            lo = ti.min(lo, v_lo[J])
            hi = ti.max(hi, v_hi[J])
    return ti.max(u - lo, hi - u).norm()


@ti.func
def pieces(excess, alpha_min, alpha_max) -> ti.i32:
    """Eq. 15's 1/alpha: alpha from alpha_max at the threshold (excess = speed / threshold
    = 1) down to alpha_min at twice it."""
    alpha = alpha_max - (alpha_max - alpha_min) * ti.min(ti.max(excess - 1.0, 0.0), 1.0)
    return ti.max(2, ti.cast(ti.round(1.0 / alpha), ti.i32))


@kernel
def _decide(particles: PARTICLES.type, grid: GRID.type, transitions: TRANSITIONS.type,
            near_x: array(dtype=ti.math.vec4, ndim=1), near_v: array(dtype=ti.math.vec3, ndim=1),
            cloud_rho: cells(ti.f32), rho_cap: ti.f32, cloud_on: ti.template(), u_max: ti.f32,
            u_rel: ti.f32, h2: ti.f32, alpha_min: ti.f32, alpha_max: ti.f32) -> ti.i32:
    """Lines 5-9 per particle: flag = REMOVE (to the cloud), n >= 2 (fragments) or 0.
    Returns the particles the fragments add. ``cloud_rho`` is the cloud's density (read only
    when ``cloud_on``); ``near_x``, ``near_v`` the neighbour table and ``slot`` each particle's
    row of it (``_neighbour_table``; read only when ``u_rel`` > 0)."""
    added = 0
    for p in range(particles.count[None]):
        # (Locals are not named like a pack's members, c, phase, exposed: Taichi forbids that.)
        fate = 0
        phase_p = particles.phase[p]
        if phase_p != LIQUID:
            speed = particles.v[p].norm()
            fast = u_max > 0.0 and speed > u_max
            cell = cell_of(grid, particles.x[p])
            room = False  # is the cloud here thinner than the cap?
            if ti.static(cloud_on):
                room = cloud_rho[cell] < rho_cap
            to_cloud = grid.exposed[cell] == 1 and room  # where a fast particle goes to the cloud
            excess = 0.0
            # Eq. 16 only where it can change the fate: a dust particle away from the air stays
            # what it is (in a settled pile, most of them: it skips their neighbour sums).
            if u_rel > 0.0 and not fast and (to_cloud or phase_p == GRANULAR):
                if relative_speed_bound(grid, transitions.v_lo, transitions.v_hi, particles.x[p], cell,
                                        particles.v[p], h2) > u_rel:
                    excess = relative_velocity(particles, grid, near_x, near_v, p, h2).norm() / u_rel
            if excess > 1.0 or fast:
                if to_cloud:
                    fate = REMOVE
                elif phase_p == GRANULAR:
                    fate = pieces(ti.max(excess, speed / u_max if fast else 0.0), alpha_min, alpha_max)
        particles.flag[p] = fate
        if fate > 0:
            added += fate - 1
    return added


@ti.func
def pcg_hash(x):
    """A well-mixed u32 of the u32 x: the PCG hash of Jarzynski & Olano, "Hash Functions for
    GPU Rendering", JCGT 9(3), 2020 (``- 1403630843`` is their ``+ 2891336453`` mod 2^32)."""
    state = x * ti.cast(747796405, ti.u32) - ti.cast(1403630843, ti.u32)
    word = (ti.bit_shr(state, ti.bit_shr(state, 28) + 4) ^ state) * ti.cast(277803737, ti.u32)
    return ti.bit_shr(word, 22) ^ word


@ti.func
def scattered_in_ball(r, a, b, c, seed):
    """A point uniform in the ball of radius r about 0, a function of the integer keys
    (a, b, c) and the scene's ``seed`` alone (rejection from the cube, each try three more
    hashes). Not ti.random(): its streams are per thread, so which thread took a particle
    moved its pieces, and a bake did not repeat itself, on the CPU nor from backend to
    backend (docs/backends.md). The seed is xor'd into the keys' hash: seed 0 leaves it as
    it was before scenes had a seed, another seed moves every piece (docs/reliability.md)."""
    h = pcg_hash(ti.cast(a, ti.u32) ^ pcg_hash(ti.cast(b, ti.u32) ^ pcg_hash(ti.cast(c, ti.u32))))
    h ^= ti.cast(seed, ti.u32)
    d = ti.math.vec3(1.0)
    while d.norm_sqr() > 1.0:
        for q in ti.static(range(3)):
            h = pcg_hash(h)
            d[q] = 2.0 * ti.cast(ti.bit_shr(h, 8), ti.f32) / 16777216.0 - 1.0
    return r * d


@kernel
def _to_cloud(particles: PARTICLES.type, grid: GRID.type, cloud: CLOUD.type, n: ti.i32,
              transitions: TRANSITIONS.type, serial: ti.template()) -> ti.i32:
    """Line 8: the mass and momentum of the REMOVE particles go to the cloud; returns 1 when
    there were some (a plain store of 1, not a count: no integer atomic in a loop that may be
    serial, SERIAL_LOOPS). ``serial`` (the deterministic mode, as for the kernels below): on
    one thread, so the float atomic adds come in the particles' order."""
    removed = 0
    ti.loop_config(serialize=serial)
    for p in range(n):
        if particles.flag[p] == REMOVE:
            deposit(cloud, grid, particles.x[p], particles.mass[p], particles.v[p])
            transitions.moved[0] += ti.cast(particles.mass[p], ACC)
            removed = 1
    return removed


@kernel
def _fragment(particles: PARTICLES.type, n: ti.i32, first_id: ti.i32, transitions: TRANSITIONS.type,
              seed: ti.u32, serial: ti.template()):
    """Line 10, Eq. 15: a particle flagged n >= 2 becomes n dust particles of mass m / n and
    radius r n^(-1/3), scattered inside its radius (keyed by its id, the piece and ``seed``)
    with its velocity (it is the first). Its n - 1 slots are taken with one atomic, outside
    the loop over them (SERIAL_LOOPS); with ``serial``, in the particles' order
    (state.take_slots), so the pieces' slots and ids are the same in every run."""
    ti.loop_config(serialize=serial)
    for p in range(n):
        fate = particles.flag[p]
        if fate >= 2:
            m = particles.mass[p]
            m_child = m / fate
            r_child = particles.radius[p] * ti.pow(ti.cast(fate, ti.f32), -1.0 / 3.0)
            first = take_slots(particles.count, None, fate - 1, serial)
            for c in range(fate - 1):
                q = first + c
                copy_particle(particles, p, q)
                particles.x[q] += scattered_in_ball(particles.radius[p], particles.id[p], c, 0, seed)
                particles.mass[q] = m_child
                particles.radius[q] = r_child
                particles.phase[q] = ti.cast(DUST, ti.u8)
                particles.id[q] = first_id + q - n
                particles.flag[q] = 0
            particles.mass[p] = m - (fate - 1) * m_child
            particles.radius[p] = r_child
            particles.phase[p] = ti.cast(DUST, ti.u8)
            transitions.moved[1] += ti.cast(m, ACC)


@ti.func
def neighbourhood(cloud: ti.template(), I, reach: ti.template()):
    """Eq. 17's N cells around I (reach 1: the 27 cells I +- 1; reach 0: the 8 cells I + {0, 1}^3),
    as (sum of rho, sum of rho times the cell centre in cells)."""
    lo = 0 if ti.static(reach == 0) else -1
    total, moment = 0.0, ti.math.vec3(0.0)
    for off in ti.grouped(ti.ndrange((lo, 2), (lo, 2), (lo, 2))):
        J = I + off
        if in_bounds(J, cloud.rho.shape):
            total += cloud.rho[J]
            moment += cloud.rho[J] * (J + 0.5)
    return total, moment


@ti.func
def piece_count(m, m_piece) -> ti.i32:
    """How many dust particles condensed mass m becomes: none heavier than a grain, at most
    MAX_PIECES."""
    return ti.min(MAX_PIECES, ti.cast(ti.ceil(m / m_piece), ti.i32))


@ti.func
def condense_at(cloud: ti.template(), grid: ti.template(), transitions: ti.template(), I, reach: ti.template(),
                beta, rho_th, u_min, quantum):
    """Eq. 17-18 at cell I: rho_c = beta sum_N rho; when rho_c >= rho_th and |u_d| < u_min,
    take beta of each of the N cells (Eq. 18) into a spawn at their centre of mass. The spawn
    takes a whole number of mass quanta (Transitions.quantum); the rest, less than one, goes
    back to the cell I."""
    lo = 0 if ti.static(reach == 0) else -1
    v = centre_velocity(cloud, I)  # (the cheap tests first: most cells fail one)
    if grid.label[I] != SOLID and v.norm() < u_min:
        total, moment = neighbourhood(cloud, I, reach)
        if beta * total >= rho_th:
            taken = 0.0
            for off in ti.grouped(ti.ndrange((lo, 2), (lo, 2), (lo, 2))):
                J = I + off
                if in_bounds(J, cloud.rho.shape):
                    dm = beta * cloud.rho[J]
                    cloud.rho[J] -= dm
                    taken += dm
            m_taken = taken * cloud.dx**3
            m_spawn = ti.floor(m_taken / quantum) * quantum
            cloud.rho[I] += (m_taken - m_spawn) / cloud.dx**3
            transitions.spawn_mass[I] = m_spawn
            transitions.spawn_x[I] = cloud.origin + moment / total * cloud.dx
            transitions.spawn_v[I] = v


@kernel
def _condense(cloud: CLOUD.type, grid: GRID.type, reach: ti.template(), beta: ti.f32, rho_th: ti.f32,
              u_min: ti.f32, quantum: ti.f32, transitions: TRANSITIONS.type, box: Box):
    """Eq. 17-18 in 27 (reach 1; reach 0: 8) ordered passes, one launch: pass ``colour``
    visits the cells I = colour + span B of the box grown by one cell, whose neighbourhoods
    are disjoint, and each pass sees the ones before it."""
    span = ti.static(2 if reach == 0 else 3)
    lo = ti.max(ti.Vector([box[0], box[1], box[2]]) - 1, 0)
    hi = ti.min(ti.Vector([box[3], box[4], box[5]]) + 1, ti.Vector(cloud.rho.shape))
    m = (hi - lo + span - 1) // span
    for colour in ti.static(list(np.ndindex((span,) * 3))):
        for B in ti.grouped(ti.ndrange(m[0], m[1], m[2])):
            I = lo + ti.Vector(colour) + span * B
            if (I < hi).all():
                condense_at(cloud, grid, transitions, I, reach, beta, rho_th, u_min, quantum)


@kernel
def _any_condensing(cloud: CLOUD.type, rho_th: ti.f32, beta: ti.f32, u_min: ti.f32,
                    reach: ti.template(), box: Box) -> ti.i32:
    """Whether some still cell's neighbourhood holds rho_th / beta: one launch that lets
    the 27 (or 8) ordered passes be skipped when none does."""
    found = 0
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        k_lo, k_hi = region_of(cloud, i, j)
        for k in range(k_lo, k_hi):
            I = ti.Vector([i, j, k])
            if centre_velocity(cloud, I).norm() < u_min:
                total, _ = neighbourhood(cloud, I, reach)
                if beta * total >= rho_th:
                    found = 1
    return found


@kernel
def _count_pieces(transitions: TRANSITIONS.type, m_piece: ti.f32) -> ti.i32:
    """How many dust particles _spawn makes (a thread a cell: SERIAL_LOOPS)."""
    n = transitions.spawn_mass.shape
    total = 0
    for i, j, k in ti.ndrange(n[0], n[1], n[2]):
        if transitions.spawn_mass[i, j, k] > 0.0:
            total += piece_count(transitions.spawn_mass[i, j, k], m_piece)
    return total


@kernel
def _spawn(particles: PARTICLES.type, transitions: TRANSITIONS.type, m_piece: ti.f32, r_piece: ti.f32,
           material: ti.i32, first_id: ti.i32, n: ti.i32, dx: ti.f32, quantum: ti.f32, seed: ti.u32,
           serial: ti.template()):
    """Line 22: the condensed mass of each cell becomes dust particles (at most MAX_PIECES,
    none heavier than a grain unless capped), scattered within half a cell of its centre of
    mass (keyed by ``first_id``, the cell, the piece and ``seed``), with the cloud's velocity,
    each a whole number of mass quanta. A thread a cell, taking its k slots with one atomic
    (SERIAL_LOOPS; with ``serial`` in the cells' order)."""
    cells = transitions.spawn_mass.shape
    ti.loop_config(serialize=serial)
    for ci, cj, ck in ti.ndrange(cells[0], cells[1], cells[2]):
        I = ti.Vector([ci, cj, ck])
        m = transitions.spawn_mass[I]
        if m > 0.0:
            k = piece_count(m, m_piece)
            m_each = ti.floor(m / k / quantum) * quantum
            first = take_slots(particles.count, None, k, serial)
            cell = (ci * cells[1] + cj) * cells[2] + ck
            for j in range(k):
                q = first + j
                particles.x[q] = transitions.spawn_x[I] + scattered_in_ball(0.5 * dx, first_id, cell, j, seed)
                particles.v[q] = transitions.spawn_v[I]
                particles.c[q] = ti.math.mat3(0.0)
                particles.mass[q] = m - (k - 1) * m_each if j == 0 else m_each
                particles.radius[q] = r_piece * ti.pow(m_each / m_piece, 1.0 / 3.0)
                particles.moisture[q] = 0.0
                particles.phase[q] = ti.cast(DUST, ti.u8)
                particles.material[q] = ti.cast(material, ti.u8)
                particles.id[q] = first_id + q - n
                particles.flag[q] = 0
            transitions.moved[2] += ti.cast(m, ACC)
            transitions.spawn_mass[I] = 0.0


@kernel
def _discard(cloud: CLOUD.type, floor: ti.f32, u_min: ti.f32, box: Box, serial: ti.template()) -> ACC:
    """Still cloud too thin to ever condense is dropped; returns the density removed."""
    lost = ACC(0.0)
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        k_lo, k_hi = region_of(cloud, i, j)
        for k in range(k_lo, k_hi):
            I = ti.Vector([i, j, k])
            r = cloud.rho[I]
            if 0.0 < r < floor:
                if centre_velocity(cloud, I).norm() < u_min:
                    lost += ti.cast(r, ACC)
                    cloud.rho[I] = 0.0
    return lost


class Transitions:
    """The transition thresholds of a scene and the masses moved so far. Kernels take its
    arrays as a ``TRANSITIONS.type`` argument (its ``pack``)."""

    def __init__(self, settings, grid, cloud: DustCloud | None, dust_material: int, grain_mass: float,
                 grain_radius: float, bulk_density: float, slots: int, seed: int = 0, deterministic: bool = False):
        """``slots``: the particle arrays' capacity (the neighbour table's rows); ``seed``: the
        scene's [scene] seed, a run-time argument (one compile serves every seed);
        ``deterministic``: the kernels that append particles or add floats from many threads
        into one place run on one thread (docs/reliability.md, *Repeatable bakes*)."""
        self.settings = settings
        self.seed = seed
        self.serial = bool(deterministic)
        self.cloud = cloud
        self.dx = grid.dx
        self.h2 = 0.5 * grid.dx**2  # h = dx / sqrt(2)
        self.dust_material = dust_material
        self.grain_mass, self.grain_radius = float(grain_mass), float(grain_radius)
        # Condensation takes whole quanta of mass: a power of two at most QUANTUM_FRACTION of
        # the least mass that can condense (rho_th dx^3). Exact in f32 whatever the order and
        # rounding of the cloud sums the mass came from, so a bake on any backend and precision
        # gives its dust particles the same masses (docs/dust.md).
        least = (settings.rho_th or 1.0) * float(grid.dx) ** 3
        self.quantum = 2.0 ** math.floor(math.log2(least * QUANTUM_FRACTION))
        self.rho_cap = CLOUD_CAP * float(bulk_density)
        # The condensation's spawns: one cell (never used) unless the cloud condenses.
        spawns = grid.shape if cloud is not None and settings.rho_th is not None else (1, 1, 1)
        vars(self).update(allocate(TRANSITIONS_ARRAYS, cells=grid.shape, spawns=spawns))
        self.moved.fill(0.0)
        self.spawn_mass.fill(0.0)
        # _decide reads the cloud's density; without a cloud, a cell it never reads.
        self.cloud_rho = cloud.rho if cloud is not None else allocate(NO_CLOUD)["cloud_rho"]
        self.pack = TRANSITIONS.pack(**{name: getattr(self, name) for name in TRANSITIONS.members})
        self.near_x = self.near_v = None
        self.neighbour_table(slots)

    @property
    def masses(self) -> dict:
        to_cloud, fragmented, condensed = (float(m) for m in self.moved.to_numpy())
        return {"to_cloud": to_cloud, "fragmented": fragmented, "condensed": condensed}

    def break_up(self, state, grid, ensure_capacity) -> None:
        """Lines 5-10 on the particles after G2P (binned by this substep's P2G, which their
        positions still match): grains and dust to the cloud, grains to dust particles."""
        s = self.settings
        cloud_on = self.cloud is not None
        if s.u_max is None and s.u_rel is None:
            return
        thresholds = (self.cloud_rho, self.rho_cap, cloud_on, s.u_max or OFF, s.u_rel or OFF,
                      self.h2, s.alpha_min, s.alpha_max)
        added = self._decide(state.particles, grid, thresholds)
        if state.particles.n + added > state.particles.capacity:
            ensure_capacity(state.particles.n + added)  # a new arrays object: bin and decide again
            bin_particles(state.particles, grid)
            self._decide(state.particles, grid, thresholds)
        p = state.particles
        n = p.n
        if cloud_on and _to_cloud(p, grid, self.cloud, n, self, self.serial):
            self.cloud.absorb_deposits()
        _fragment(p, n, p.next_id, self, self.seed, self.serial)
        p.next_id += p.n - n
        p.remove_flagged(self.serial)

    def _decide(self, particles, grid, thresholds) -> int:
        """``_decide`` on the binned particles, with Eq. 16's velocity bounds and neighbour table
        when the relative test is on; the particles the fragments will add."""
        if self.settings.u_rel is not None:
            _velocity_bounds(particles, grid, self)
            _neighbour_table(particles, self.near_x, self.near_v)
        return _decide(particles, grid, self, self.near_x, self.near_v, *thresholds)

    def neighbour_table(self, slots: int) -> tuple:
        """``near_x``, ``near_v`` (declarations.NEIGHBOURS) with a row for each of ``slots``
        particle slots while the relative test is on (one row when it is off), made again when
        the particle arrays have outgrown them (Simulation._take_particles), the old table
        released first."""
        rows = slots if self.settings.u_rel is not None else 1
        if self.near_x is None or self.near_x.shape[0] < rows:
            self.near_x = self.near_v = None
            vars(self).update(allocate(NEIGHBOURS, neighbours=rows))
        return self.near_x, self.near_v

    def condense(self, state, grid, ensure_capacity) -> None:
        """Lines 21-22, then drop the still cloud too thin to ever condense."""
        s, cloud = self.settings, self.cloud
        if s.rho_th is None:
            return
        reach = 1 if s.neighbourhood == 27 else 0
        if _any_condensing(cloud, s.rho_th, s.beta, s.u_min, reach, cloud.last_box):
            _condense(cloud, grid, reach, s.beta, s.rho_th, s.u_min, self.quantum, self, cloud.last_box)
            self._spawn_pieces(state, ensure_capacity)
        lost = _discard(cloud, DISCARD_FRACTION * s.rho_th, s.u_min, cloud.last_box, self.serial)
        cloud.discarded += float(lost) * self.dx**3
        cloud.active = cloud.mass() > 0.0

    def _spawn_pieces(self, state, ensure_capacity) -> None:
        """Line 22: the passes' spawns become dust particles."""
        count = _count_pieces(self, self.grain_mass)
        if count:
            ensure_capacity(state.particles.n + count)
            p = state.particles
            n = p.n
            _spawn(p, self, self.grain_mass, self.grain_radius, self.dust_material, p.next_id, n, self.dx,
                   self.quantum, self.seed, self.serial)
            p.next_id += p.n - n

    def state(self) -> dict:
        return {"moved": self.moved.to_numpy()}

    def restore(self, state: dict) -> None:
        self.moved.from_numpy(state["moved"])
