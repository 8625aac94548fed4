"""Particle and MAC-grid arrays on the device (the "State").

The arrays are ndarrays, declared once per simulation and grouped in argument packs
(launch.Layout: ``PARTICLES``, ``GRID``) that the kernels in the phase modules (transfer,
pressure, boundary, ...) take as arguments; Python only orchestrates launches. A kernel
compiles once per backend, whatever the grid's shape or the particle count (launch.py).
A per-axis member (the face velocities ``u``) is three arrays, ``u0``, ``u1``, ``u2``; a
kernel names axis ``a``'s with ``ti.static(axis(grid, "u", a))``.

Grid layout (a staggered MAC grid with origin ``o`` = the domain's min corner and cell size
``dx``): cell ``(i, j, k)`` has its centre at ``o + (i + 1/2, j + 1/2, k + 1/2) dx``; the
velocity component along axis ``a`` lives on the faces normal to ``a``, at the cell centre
shifted by ``-dx/2`` along ``a``. ``face_offset(a)`` gives that offset in cell units.
"""

import numpy as np
import taichi as ti

from simcore.solver import declarations
from simcore.solver.allocation import allocate
from simcore.solver.declarations import DTYPES, PARTICLE_STATE
from simcore.solver.launch import Cells, Constant, Layout, kernel

# Particle phases (the cache's ``phase`` property).
GRANULAR, DUST, LIQUID = 0, 1, 2
# Cell labels.
AIR, FLUID, SOLID = 0, 1, 2
# The six face neighbours of a cell.
NEIGHBOURS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))


# A box of cells: (lo x, lo y, lo z, hi x, hi y, hi z), hi exclusive.
Box = ti.types.vector(6, ti.i32)
# Kernel argument types of ndarrays: ``array(dtype, ndim)``; ``array()`` takes any.
array = ti.types.ndarray
AXES = range(3)


def axis(pack, name: str, a: int):
    """Inside a kernel, with ``ti.static``: the axis-``a`` array of the per-axis member
    ``name`` of a pack (``u`` -> ``u0``, ``u1``, ``u2``)."""
    return getattr(pack, f"{name}{a}")


def per_axis(name: str, dtype) -> dict:
    """Layout members for a per-axis grid array: ``name0``, ``name1``, ``name2``."""
    return {f"{name}{a}": Cells(dtype) for a in AXES}


def axis_members(name: str, arrays) -> dict:
    """Pack values for a per-axis member from its three arrays."""
    return {f"{name}{a}": arrays[a] for a in AXES}


def box_cells(box) -> int:
    """The number of cells in a box (lo xyz, hi xyz)."""
    return (box[3] - box[0]) * (box[4] - box[1]) * (box[5] - box[2])


def grown_box(bounds, pad: int, shape) -> tuple[int, ...]:
    """``bounds`` (lo xyz, hi xyz; empty when lo >= hi) grown by ``pad`` cells and clipped to
    a grid of ``shape``; an empty box stays empty (hi = lo)."""
    lo = np.maximum(np.asarray(bounds[:3]) - pad, 0)
    hi = np.minimum(np.asarray(bounds[3:]) + pad, shape)
    return tuple(int(v) for v in (*lo, *np.maximum(hi, lo)))


@ti.func
def face_offset(a: ti.template()) -> ti.math.vec3:
    """Position of the axis-``a`` face (0, 0, 0) in cell units: 1/2 on the other axes."""
    off = ti.math.vec3(0.5, 0.5, 0.5)
    off[a] = 0.0
    return off


@ti.func
def face_column(box, a: ti.template(), i, j):
    """The k range [lo, hi) of the axis-``a`` faces of ``box``'s cells in column (i, j), empty
    (lo = hi) when (i, j) is not one of their columns. A loop over the faces of all three
    axes runs over (i, j) up to box hi + 1 and takes each axis's range here: one parallel
    loop (one wake of the CPU's threads) instead of three."""
    e = ti.Vector.unit(3, a, ti.i32)
    lo, hi = box[2], box[5] + e[2]
    if i >= box[3] + e[0] or j >= box[4] + e[1]:
        hi = lo
    return lo, hi


# The particles' arrays: each particle's state (Particles.LAYOUT, what the cache and the
# checkpoint hold) and the per-particle scratch of the binning (``slot``, ``sorted``) and of
# the transitions (``flag``, ``hole``, ``mover``; ``moves`` counts them).
PARTICLES = Layout(
    x=array(dtype=ti.math.vec3, ndim=1), v=array(dtype=ti.math.vec3, ndim=1), c=array(dtype=ti.math.mat3, ndim=1),
    mass=array(dtype=ti.f32, ndim=1), radius=array(dtype=ti.f32, ndim=1), moisture=array(dtype=ti.f32, ndim=1),
    phase=array(dtype=ti.u8, ndim=1), material=array(dtype=ti.u8, ndim=1), id=array(dtype=ti.i32, ndim=1),
    slot=array(dtype=ti.i32, ndim=1), sorted=array(dtype=ti.i32, ndim=1), flag=array(dtype=ti.i32, ndim=1),
    hole=array(dtype=ti.i32, ndim=1), mover=array(dtype=ti.i32, ndim=1), moves=array(dtype=ti.i32, ndim=1),
    count=array(dtype=ti.i32, ndim=0))


class Particles:
    """Lagrangian particles. ``c[p]`` holds the APIC affine vectors c_a (row ``a``), Eq. 4-6.
    Kernels take it as a ``PARTICLES.type`` argument (its ``pack``)."""

    LAYOUT = {name: (declarations.PARTICLES[name].element, DTYPES[declarations.PARTICLES[name].dtype])
              for name in PARTICLE_STATE}  # name -> (element shape, numpy dtype)

    def __init__(self, capacity: int):
        self.capacity = capacity
        vars(self).update(allocate(declarations.PARTICLES, slots=capacity))
        self.count[None] = 0
        self.pack = PARTICLES.pack(**{name: getattr(self, name) for name in PARTICLES.members})
        # Host-side counter of ids handed out; stable across frames and resumes.
        self.next_id = 0

    @property
    def n(self) -> int:
        return int(self.count[None])

    def to_numpy(self) -> dict:
        """Live particles as host arrays (the checkpoint and the cache read these), copied
        out by one kernel launch, in the order of their ids: P2G keeps the device arrays
        sorted by cell (binning.sort_particles), but a frame's particles keep the order of
        the last frame's (equal ids keep their device order)."""
        n = self.n
        out = {name: np.empty((n, *shape), dtype) for name, (shape, dtype) in self.LAYOUT.items()}
        if n:
            # Dense ids (none ever removed, the common case): particle p goes straight to row
            # id - lowest id, no sort on the host. Otherwise (or should two ids be equal, when
            # some rows stay unwritten) a stable argsort of the rows in device order.
            lowest, highest = (int(v) for v in _id_range(self))
            dense = highest - lowest + 1 == n
            out["id"][:] = lowest - 1  # no particle's: marks a row the export leaves unwritten
            _export(self, *out.values(), lowest if dense else 0, int(dense))
            ids = out["id"]
            if dense and np.array_equal(ids, np.arange(lowest, lowest + n, dtype=ids.dtype)):
                return out
            if dense:
                _export(self, *out.values(), 0, 0)
            if not np.all(ids[1:] >= ids[:-1]):
                order = np.argsort(ids, kind="stable")
                out = {name: values[order] for name, values in out.items()}
        return out

    def device_ids(self) -> np.ndarray:
        """The live particles' ids in device order, the order :meth:`to_numpy` sorts away (P2G's
        binning and the transitions' removals leave it; the next substep's sums follow it)."""
        return self.id.to_numpy()[:self.n]

    def from_numpy(self, arrays: dict, device_ids: np.ndarray | None = None) -> None:
        """Replace the live particles with ``arrays`` (as produced by :meth:`to_numpy`), in
        their order or, given ``device_ids`` (:meth:`device_ids` of the same particles), in
        the device order those ids were in."""
        if device_ids is not None:
            arrays = in_device_order(arrays, device_ids)
        n = len(arrays["x"])
        if n > self.capacity:
            raise ValueError(f"{n} particles exceed the capacity {self.capacity}")
        for name, values in arrays.items():
            field = getattr(self, name)
            full = field.to_numpy()
            full[:n] = values
            field.from_numpy(full)
        self.count[None] = n


    def remove_flagged(self, serial: bool = False) -> int:
        """Delete the particles whose ``flag`` is negative, keeping the rest packed at the
        front (the order changes; ids do not). Returns how many were removed. ``serial``: the
        moves are found on one thread, so the order is the same in every run (the
        deterministic mode)."""
        removed = _count_removed(self)
        if removed:
            _find_moves(self, self.n - removed, serial)
            _move(self)
            self.count[None] = self.n - removed
        return removed


def in_device_order(arrays: dict, device_ids: np.ndarray) -> dict:
    """The rows of ``arrays`` (Particles.to_numpy: the device rows sorted stably by id) back
    in the device order whose ids were ``device_ids``: row ``order[i]`` of the device held
    row i, ``order`` the stable argsort of ``device_ids``. ValueError when the ids differ."""
    device_ids = np.asarray(device_ids)
    order = np.argsort(device_ids, kind="stable")
    if not np.array_equal(np.asarray(arrays["id"]), device_ids[order]):
        raise ValueError("the device order's ids are not those of the particles")
    out = {}
    for name, values in arrays.items():
        rows = np.empty_like(values)
        rows[order] = values
        out[name] = rows
    return out


@kernel
def _count_removed(particles: PARTICLES.type) -> ti.i32:
    n = 0
    for p in range(particles.count[None]):
        if particles.flag[p] < 0:
            n += 1
    return n


@kernel
def _find_moves(particles: PARTICLES.type, kept: ti.i32, serial: ti.template()):
    """Holes: removed particles below ``kept``; movers: kept particles at or above it. There
    are as many of each, and moving mover k into hole k packs the array."""
    particles.moves[0] = 0
    particles.moves[1] = 0
    ti.loop_config(serialize=serial)
    for p in range(particles.count[None]):
        if p < kept and particles.flag[p] < 0:
            particles.hole[take_slots(particles.moves, 0, 1, serial)] = p
        elif p >= kept and particles.flag[p] >= 0:
            particles.mover[take_slots(particles.moves, 1, 1, serial)] = p


@ti.func
def take_slots(counters: ti.template(), c: ti.template(), k, serial: ti.template()) -> ti.i32:
    """The first of ``k`` slots taken from the counter ``counters[c]`` (which grows by k). In
    parallel an atomic add; in a serialised loop (``serial``, the deterministic mode: the
    slots then follow the loop's order) a plain read and store, because an integer atomic in
    a serial loop with run-time bounds loses iterations on Mesa's llvmpipe
    (transitions.SERIAL_LOOPS). ``c = None`` for a 0-d counter (``particles.count``)."""
    first = 0
    if ti.static(serial):
        first = counters[c]
        counters[c] = first + k
    else:
        first = ti.atomic_add(counters[c], k)
    return first


@kernel
def _move(particles: PARTICLES.type):
    for k in range(particles.moves[0]):
        copy_particle(particles, particles.mover[k], particles.hole[k])


@ti.func
def copy_particle(particles: ti.template(), src, dst):
    """Particle ``dst`` becomes a copy of ``src`` (every field of Particles.LAYOUT)."""
    for name in ti.static(tuple(Particles.LAYOUT)):
        field = ti.static(getattr(particles, name))
        field[dst] = field[src]
    particles.flag[dst] = particles.flag[src]


@kernel
def _id_range(particles: PARTICLES.type) -> ti.types.vector(2, ti.i32):
    """The lowest and the highest id of the live particles."""
    lowest, highest = particles.id[0], particles.id[0]
    for p in range(particles.count[None]):
        ti.atomic_min(lowest, particles.id[p])
        ti.atomic_max(highest, particles.id[p])
    return ti.Vector([lowest, highest])


@kernel
def _export(particles: PARTICLES.type, x: array(), v: array(), c: array(), mass: array(), radius: array(),
            moisture: array(), phase: array(), material: array(), pid: array(),
            lowest: ti.i32, by_id: ti.i32):
    """Particle p to row p, or to row id - lowest when ``by_id``."""
    for p in range(particles.count[None]):
        row = particles.id[p] - lowest if by_id else p
        for a in ti.static(range(3)):
            x[row, a] = particles.x[p][a]
            v[row, a] = particles.v[p][a]
            for b in ti.static(range(3)):
                c[row, a, b] = particles.c[p][a, b]
        mass[row] = particles.mass[p]
        radius[row] = particles.radius[p]
        moisture[row] = particles.moisture[p]
        phase[row] = particles.phase[p]
        material[row] = particles.material[p]
        pid[row] = particles.id[p]


# The MAC grid's arrays (MacGrid) and its placement.
GRID = Layout(
    **per_axis("u", ti.f32), **per_axis("m", ti.f32), **per_axis("u_p2g", ti.f32), **per_axis("u_next", ti.f32),
    label=Cells(ti.i8), particle_count=Cells(ti.i32),
    granular=Cells(ti.i8), exposed=Cells(ti.i8), cell_start=array(dtype=ti.i32, ndim=1),
    fluid_box=array(dtype=Box, ndim=0), fluid_span=Cells(ti.types.vector(2, ti.i32), 2),
    particle_box=array(dtype=Box, ndim=0), solid_phi=Cells(ti.f32),
    solid_v=Cells(ti.math.vec3), solid_n=Cells(ti.math.vec3),
    solid_mu=Cells(ti.f32), origin=Constant(ti.math.vec3), dx=Constant(ti.f32))


class MacGrid:
    """Face velocities, transfer weights, cell labels and the collider description. Kernels
    take it as a ``GRID.type`` argument (its ``pack``)."""

    def __init__(self, shape: tuple[int, int, int], origin, dx: float):
        self.shape = tuple(int(s) for s in shape)
        self.origin = ti.math.vec3(*origin)
        self.dx = float(dx)
        vars(self).update(allocate(declarations.GRID, cells=self.shape))
        self.pack = GRID.pack(
            **axis_members("u", self.u), **axis_members("m", self.m), **axis_members("u_p2g", self.u_p2g),
            **axis_members("u_next", self.u_next),
            **{name: getattr(self, name) for name in GRID.members if not name[-1].isdigit()})


class State:
    """Everything that evolves: particles, grid and the simulation clock."""

    def __init__(self, particles: Particles, grid: MacGrid):
        self.particles = particles
        self.grid = grid
        self.time = 0.0
        self.substep = 0  # substeps taken since the start (seeds the inflow jitter)
