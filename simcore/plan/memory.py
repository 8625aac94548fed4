"""How much memory a bake needs, and whether the machine has it (docs/memory.md).

:func:`estimate` sizes a scene without allocating anything or importing Taichi: the particles
it reaches, its cells, the device bytes of the arrays the solver declares
(solver/declarations.py) and the host's numpy copies. :func:`check` refuses a bake that would
not fit (:class:`MemoryRefusal`, one line); :func:`describe` is ``simcore validate``'s line.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from simcore.geometry.lattice import SeedingLattice, emitter_voxel
from simcore.geometry.shapes import collider_voxel, local_bounds, plan_lattice
from simcore.geometry.transform import box_corners, transformed_bounds
from simcore.scene import Emitter, Scene, Shape, Transform, Vortex, Wind
from simcore.solver import declarations as declared

# The surface's fine grid (surface.py imports Taichi, so its constants are repeated; a test checks them).
SUPPORT_PER_RADIUS, MARGIN_POINTS = 3.5, 2  # surface.SUPPORT_PER_RADIUS and surface.MARGIN_POINTS
LEVEL_SET_BAND = 3  # shapes.mesh_level_set's exterior_band: the lattice reaches band + 1 voxels out
SLOT_BYTES = declared.PARTICLES.nbytes(slots=1)["particle"]  # a particle slot's bytes on the device

# -- host copies (numpy), per frame and per transient ---------------------------------------------
LAYOUT_BYTES = sum(declared.PARTICLES[n].nbytes(1) for n in declared.PARTICLE_STATE)  # Particles.to_numpy
PLY_BYTES = 41  # io/ply.py PARTICLE_DTYPE
# bake._write: the raw arrays, phase_totals' float64 masses and masks, and the PLY body
# (the structured array, its tobytes and the header joined to it: three copies).
FRAME_PARTICLE_BYTES = LAYOUT_BYTES + 8 + 3 + 3 * PLY_BYTES
# Simulation.checkpoint_bytes: np.savez into a BytesIO, then getvalue: the particle arrays twice
# more, and their ids in device order (Particles.device_ids: a slot's id, then the two
# copies); the grid arrays (pressure, the cloud's rho, s_air and u, the granular solver's
# rigid and support flags and s_flow) three times (to_numpy, the buffer, the bytes).
CHECKPOINT_PARTICLE_BYTES = 2 * LAYOUT_BYTES + 3 * 4
CHECKPOINT_COPIES = 3
# DustCloud.arrays (rho, centre velocity) and io/vdb.write_dust (the masked velocity copy, the
# mask, the two OpenVDB grids at worst dense).
DUST_HOST_CELL_BYTES = 4 + 12 + 12 + 1 + 4 + 12
# meshing.frame_mesh / surface.py on the host: per fine point the phi copy and OpenVDB's grid
# (about 5 bytes a voxel with its tree); per cell solid_phi.to_numpy and the clipped block;
# per liquid particle the selected arrays, their float64 and float32 local copies, the block
# index, the sort order and the sorted copies.
SURFACE_HOST_POINT_BYTES, SURFACE_HOST_CELL_BYTES = 4 + 5, 4 + 4
SURFACE_HOST_PARTICLE_BYTES = 12 + 12 + 24 + 12 + 24 + 8 + 8 + 12 + 12
# EmitterSource.candidates: numpy float64 temporaries (random offsets, cell positions, world and
# local points, the SDF) per candidate point of the emitter's cells, at their peak.
EMISSION_HOST_BYTES = 168  # 163 measured (tracemalloc) for the silo's box
# Simulation.ensure_capacity: old.to_numpy (LAYOUT) and, per field in turn, the full new array
# (the largest, c, 36 bytes a slot).
GROWTH_HOST_BYTES = LAYOUT_BYTES
GROWTH_HOST_SLOT_BYTES = max(declared.PARTICLES[n].nbytes(1) for n in declared.PARTICLE_STATE)
# Python, numpy, Taichi's runtime and LLVM with the compiled kernels: a bake of sand_pour at
# 54 x 54 x 64 holds 0.43 GB after two frames (measured), of which 62 MB are its fields.
HOST_RUNTIME_BYTES = 512 * 2**20
# On CUDA, Taichi's runtime pool (device_memory_GB = 1 GiB by default) and its context come on
# top of the fields.
CUDA_RESERVE_BYTES = 2**30

ENV_LIMIT = "SIMCORE_MEMORY_LIMIT"
HOST_ARCHES = ("cpu", "x64", "arm64", "host")


class MemoryRefusal(ValueError):
    """The bake would not fit in memory; ``str(err)`` is one line with the estimate."""


@dataclass(frozen=True)
class Part:
    """Bytes of one part: those that grow with the particles, with the cells, and neither."""

    particle: int = 0
    cell: int = 0
    fixed: int = 0

    @property
    def total(self) -> int:
        return self.particle + self.cell + self.fixed


@dataclass(frozen=True)
class MemoryEstimate:
    name: str  # the scene file, for messages
    particles: int  # live particles at the most (one-shot fills, inflows, transitions' dust)
    capacity: int  # the particle arrays' last capacity (Simulation.ensure_capacity doubles it)
    slots: int  # the most particle slots allocated at once: the last capacity and, while growing, the one before
    cells: int
    device: dict[str, Part]  # Taichi fields (and ndarrays), by part
    host: dict[str, Part]  # numpy copies on the host, by part
    host_counted: tuple[str, ...]  # the host parts at the host's peak (the others never coexist with it)
    device_at_start: int  # the fields a freshly built Simulation holds (before any growth or meshing)
    suggestions: tuple[str, ...] = field(default=())  # the scene keys that shrink it most, in order

    @property
    def device_bytes(self) -> int:
        return sum(p.total for p in self.device.values())

    @property
    def host_bytes(self) -> int:
        return sum(self.host[name].total for name in self.host_counted)

    @property
    def bytes_per_particle(self) -> float:
        """Device bytes per live particle (every slot allocated on the way included)."""
        return sum(p.particle for p in self.device.values()) / max(self.particles, 1)

    @property
    def bytes_per_cell(self) -> float:
        """Device bytes per grid cell (the grid, the solvers, the surface's fine grid, the level sets)."""
        return sum(p.cell for p in self.device.values()) / max(self.cells, 1)

    def split(self, host_too: bool) -> tuple[float, float, int]:
        """(bytes per particle, bytes per cell, fixed bytes) of the device, plus the host's
        counted parts when ``host_too`` (a CPU bake, where both live in the same memory)."""
        parts = list(self.device.values()) + ([self.host[n] for n in self.host_counted] if host_too else [])
        return (sum(p.particle for p in parts) / max(self.particles, 1), sum(p.cell for p in parts)
                / max(self.cells, 1), sum(p.fixed for p in parts))


# -- geometry ------------------------------------------------------------------------------------
def _box_triangles(lo, hi) -> np.ndarray:
    """The 12 outward triangles (12, 3, 3) of an axis-aligned box."""
    c = np.array([[(lo, hi)[(i >> a) & 1][a] for a in range(3)] for i in range(8)], float)
    quads = ((0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5))
    return np.array([c[[q[0], q[i], q[i + 1]]] for q in quads for i in (1, 2)])


def _mesh_triangles(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    from simcore.io.meshfile import load_triangle_mesh

    points, triangles = load_triangle_mesh(shape.path)
    return points, points[triangles]


def _transformed(triangles: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    return triangles @ matrix[:3, :3].T + matrix[:3, 3]


def _volume(triangles: np.ndarray) -> float:
    """The enclosed volume of a closed triangle mesh (divergence theorem)."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    return abs(float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0)


def _projected_area(triangles: np.ndarray, direction: np.ndarray) -> float:
    """The area of the shadow along unit ``direction`` (exact for convex shapes, an upper
    bound otherwise): half the sum of |n . d| over the faces."""
    n = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]) / 2.0
    return 0.5 * float(np.abs(n @ direction).sum())


class _ShapeGeometry:
    """Volume, shadow areas and extents of a placed shape, and the local bounds of the lattice
    a mesh's level set gets (shapes.mesh_level_set) for ``voxel``."""

    def __init__(self, shape: Shape, transform: Transform):
        self.shape = shape
        self.matrix = transform.matrix()
        self.scale = np.asarray(transform.scale, float)
        self.points = None
        if shape.kind == "box":
            self.triangles = _box_triangles(shape.min, shape.max)
        elif shape.kind == "mesh":
            self.points, self.triangles = _mesh_triangles(shape)
        else:
            self.triangles = None
        self.world = None if self.triangles is None else _transformed(self.triangles, self.matrix)

    def volume(self) -> float:
        if self.shape.kind == "sphere":
            return 4.0 / 3.0 * math.pi * self.shape.radius**3 * abs(float(np.prod(self.scale)))
        return _volume(self.world)

    def area(self, direction: np.ndarray) -> float:
        if self.shape.kind == "sphere":
            return math.pi * (self.shape.radius * float(np.abs(self.scale).max())) ** 2
        return _projected_area(self.world, direction)

    def extent(self, direction: np.ndarray) -> float:
        """The shape's length along unit ``direction``."""
        if self.shape.kind == "sphere":
            return 2.0 * self.shape.radius * float(np.abs(self.scale).max())
        d = self.world.reshape(-1, 3) @ direction
        return float(d.max() - d.min())

    def local_bounds(self, voxel: float | None) -> tuple[np.ndarray, np.ndarray]:
        """shapes.local_bounds; for a mesh the bounds of its level-set lattice at ``voxel``."""
        if self.shape.kind != "mesh":
            return local_bounds(self.shape)
        lo, hi = _lattice(self.points, voxel)
        return lo * voxel, hi * voxel


def _lattice(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """shapes.mesh_level_set's lattice indices (lo, hi) around ``points`` (uncut)."""
    return plan_lattice(points, voxel, LEVEL_SET_BAND).lattice


def _level_set_bytes(lattice: tuple[np.ndarray, np.ndarray] | None) -> int:
    """Bytes of a device level set (boundary.DeviceShape) on ``lattice`` (lo, hi inclusive),
    the stand-in's when None."""
    shape = declared.STAND_IN_LEVEL_SET if lattice is None else tuple(lattice[1] - lattice[0] + 1)
    return _part(declared.LEVEL_SET, level_set=shape).total


# -- the particle count ---------------------------------------------------------------------------
@dataclass
class _EmitterSize:
    fill: float  # particles of one fill of its shape
    inflow: float  # particles an inflow adds after its first fill
    box_cells: int  # cells of its seeding lattice (EmitterSource.lattice)
    occupancy: Part  # its sub-cell occupancy (grows with ppc) and particles per cell
    level_set: int  # bytes of its device level set (mesh) or the stand-in
    granular: bool  # its particles are grains (which the transitions can break up)


def _emitter_size(scene: Scene, e: Emitter) -> _EmitterSize:
    """One emitter, mirroring emitters.EmitterSource.__init__ for its cells and level set."""
    d = scene.domain
    dx = d.dx
    material = scene.materials[e.material]
    ppc = material.particles_per_cell
    transforms = [k.transform for k in e.keyframes] or [e.shape.transform]
    poses = [_ShapeGeometry(e.shape, t) for t in transforms]
    geometry = max(poses, key=lambda g: g.volume())  # a keyframed emitter may scale
    voxel, lattice = None, None
    if e.shape.kind == "mesh":
        voxel = emitter_voxel(transforms, dx)
        lattice = _lattice(geometry.points, voxel)
    lo, hi = geometry.local_bounds(voxel)
    bounds = [transformed_bounds(box_corners(lo, hi), t.matrix()) for t in transforms]
    seeding = SeedingLattice.covering(bounds, d.min, dx, d.shape, ppc)
    occupancy = _part(declared.OCCUPANCY, sub_cells=seeding.sub_shape, seeded_cells=seeding.shape)
    per_m3 = ppc / dx**3
    domain_volume = float(np.prod(np.subtract(d.max, d.min)))
    fill = min(geometry.volume(), domain_volume) * per_m3
    inflow = 0.0
    if e.continuous:
        inflow = _inflow_volume(scene, e, geometry) * per_m3
    moisture = material.moisture if e.moisture is None else e.moisture
    starts_liquid = scene.moisture.enabled and moisture >= scene.moisture.threshold
    grains = material.kind == "granular" and not starts_liquid
    return _EmitterSize(fill, inflow, seeding.cells, occupancy, _level_set_bytes(lattice), grains)


def stream_particles(scene: Scene, e: Emitter) -> float:
    """Particles an inflow's stream carries at the seeding density over its active frames at
    its own speed (its shadow along its velocity x |v|), without the gravity drain that the
    estimate's upper bound adds; 0 for a one-shot fill. simcore/plan/census.py counts with it."""
    if not e.continuous:
        return 0.0
    material = scene.materials[e.material]
    transforms = [k.transform for k in e.keyframes] or [e.shape.transform]
    geometry = max((_ShapeGeometry(e.shape, t) for t in transforms), key=lambda g: g.volume())
    volume = _inflow_volume(scene, e, geometry, drain=False)
    return volume * material.particles_per_cell / scene.domain.dx**3


def _inflow_volume(scene: Scene, e: Emitter, geometry: _ShapeGeometry, drain: bool = True) -> float:
    """The volume an inflow adds over its active frames: the flux through its shape's shadow
    at its speed, plus (``drain``) the gravity drain of a column its height (sqrt(2 g H))."""
    frames = min(e.end_frame, scene.info.frames) - e.start_frame + 1
    seconds = max(frames, 0) / scene.info.fps
    v = np.asarray(e.velocity, float)
    g = np.asarray(scene.info.gravity, float)
    flux = 0.0
    if np.linalg.norm(v) > 0:
        flux += geometry.area(v / np.linalg.norm(v)) * float(np.linalg.norm(v))
    if drain and np.linalg.norm(g) > 0:
        down = g / np.linalg.norm(g)
        flux += geometry.area(down) * math.sqrt(2.0 * float(np.linalg.norm(g)) * geometry.extent(down))
    return flux * seconds


# Transitions: the dust particles condensation makes, per grain emitted. The explosion at 64^3
# holds 3.3 particles per grain emitted at frame 40 and gains about 0.05 per frame after
# (docs/dust-scenes.md, "Measured short bakes"): about 6 by its frame 96.
CONDENSED_PER_GRAIN = 3


def _dust_per_grain(scene: Scene) -> int:
    """Room for the dust particles the transitions make, per grain emitted: a grain breaks
    into at most round(1 / alpha_min) of them (Eq. 15), so round(1 / alpha_min) - 1 more when a
    speed test (u_max, u_rel) is on; condensation (rho_th with the cloud on) makes many light
    ones from the cloud, CONDENSED_PER_GRAIN per grain (calibrated on the shipped scenes)."""
    t = scene.transitions
    if not t.enabled:
        return 0
    extra = round(1.0 / t.alpha_min) - 1 if (t.u_max is not None or t.u_rel is not None) else 0
    return extra + (CONDENSED_PER_GRAIN if scene.dust.enabled and t.rho_th is not None else 0)


# -- sizes of the parts ---------------------------------------------------------------------------
def _part(arrays: declared.Arrays, **sizes) -> Part:
    """Bytes of the declared ``arrays`` at ``sizes``, by what they grow with."""
    return Part(**arrays.nbytes(**sizes))


def _surface_points(scene: Scene) -> int:
    """Points of the liquid's fine grid at its largest: the whole domain at the refinement,
    with the kernel's support and the margin around it (surface.FineGrid.around)."""
    d, s = scene.domain, scene.surface
    liquid = [m for m in scene.materials.values() if m.kind == "liquid" or scene.moisture.enabled]
    ppc = max((m.particles_per_cell for m in liquid), default=8)
    radius = (3.0 * d.dx**3 / (4.0 * math.pi * ppc)) ** (1.0 / 3.0)  # meshing.surface_radius
    h = d.dx / s.refinement
    pad = 2 * (math.ceil(SUPPORT_PER_RADIUS * radius / h) + MARGIN_POINTS) + 1
    return math.prod(n * s.refinement + pad for n in d.shape)


def _slots(first: int, peak: int) -> tuple[int, int]:
    """(last capacity, the capacity before it or 0) when the arrays start at ``first`` and
    double until they hold ``peak``. While they grow the old arrays and the new are both
    allocated; the old ones are freed once copied (Simulation.ensure_capacity)."""
    capacity = first
    while capacity < peak:
        capacity *= 2
    return capacity, capacity // 2 if capacity > first else 0


def estimate(scene: Scene) -> MemoryEstimate:
    """The memory a bake of ``scene`` needs (docs/memory.md); allocates nothing."""
    d = scene.domain
    nx, ny, nz = d.shape
    cells = nx * ny * nz
    faces = (nx + 1) * ny * nz + nx * (ny + 1) * nz + nx * ny * (nz + 1)
    materials = list(scene.materials.values())

    # The particles: every fill and inflow (at most the domain full), and the transitions' dust.
    sizes = [_emitter_size(scene, e) for e in scene.emitters]
    ppc = [scene.materials[e.material].particles_per_cell for e in scene.emitters]
    full = float(cells * max(m.particles_per_cell for m in materials))
    emitted = min(sum(s.fill + s.inflow for s in sizes), full)
    grains = min(sum(s.fill + s.inflow for s in sizes if s.granular), emitted)
    particles = math.ceil(emitted + grains * _dust_per_grain(scene))
    first = max(1024, sum(s.box_cells * n for s, n in zip(sizes, ppc)))  # Simulation._initial_capacity
    capacity, previous = _slots(first, particles)
    slots = capacity + previous

    relative = scene.transitions.enabled and scene.transitions.u_rel is not None

    def neighbour_table(slots: int) -> Part:  # Eq. 16's: a row per slot, one when the test is off
        return _part(declared.NEIGHBOURS, neighbours=slots if relative else 1)

    device: dict[str, Part] = {}
    device["particles"] = _part(declared.PARTICLES, slots=capacity)
    if previous:  # the arrays before the last growth, while it copies them
        device["growth"] = _part(declared.PARTICLES, slots=previous)
    device["grid"] = _part(declared.GRID, cells=d.shape)
    device["pressure"] = _part(declared.PRESSURE, levels=declared.multigrid_levels(d.shape))
    if scene.corrects_density:
        device["density"] = _part(declared.DENSITY, cells=d.shape, materials=len(materials))
    if any(m.kind == "granular" or m.viscous_liquid for m in materials):
        device["granular"] = _part(declared.GRANULAR, cells=d.shape, materials=len(materials))
    if scene.dust.enabled:
        device["dust"] = _part(declared.DUST, cells=d.shape)
    if scene.moisture.enabled:
        device["moisture"] = _part(declared.MOISTURE, cells=d.shape, materials=len(materials))
    if scene.transitions.enabled:
        condenses = scene.dust.enabled and scene.transitions.rho_th is not None
        spawns = d.shape if condenses else (1, 1, 1)
        device["transitions"] = _part(declared.TRANSITIONS, cells=d.shape, spawns=spawns)
        if not scene.dust.enabled:
            device["transitions"] = _added(device["transitions"], _part(declared.NO_CLOUD))
        device["neighbours"] = neighbour_table(capacity)
    device["forces"] = _part(declared.AIR, winds=sum(isinstance(f, Wind) for f in scene.forces),
                             vortices=sum(isinstance(f, Vortex) for f in scene.forces), materials=len(materials))
    device["emitters"] = Part(particle=sum(s.occupancy.particle for s in sizes),
                              cell=sum(s.occupancy.cell + s.level_set for s in sizes))
    collider_sets = [_collider_level_set(c, d) for c in scene.colliders]
    device["colliders"] = Part(cell=sum(collider_sets))
    device_at_start = (_part(declared.PARTICLES, slots=first).total
                       + sum(part.total for name, part in device.items()
                             if name not in ("particles", "growth", "neighbours")))
    if scene.transitions.enabled:
        device_at_start += neighbour_table(first).total

    # Transients on the device: the surface's ndarrays while a frame is meshed, or the largest
    # emission's candidate points (never both at once).
    liquid = particles if scene.moisture.enabled else math.ceil(sum(
        s.fill + s.inflow for s, e in zip(sizes, scene.emitters) if scene.materials[e.material].kind == "liquid"))
    points = _surface_points(scene) if scene.surface.enabled and liquid > 0 else 0
    surface = Part()
    if points:  # the block starts and the vertices' arrays are not counted (known only once meshed)
        surface = _part(declared.SURFACE, fine=points, fine_velocity=points if scene.surface.velocity else 1,
                        blocks=0, solid_block=d.shape, liquid=liquid, vertices=0)
    candidates = max((s.box_cells * n for s, n in zip(sizes, ppc)), default=0)
    emission = _part(declared.EMISSION, candidates=candidates)
    if surface.total >= emission.total:
        device["surface"] = surface
    else:
        device["emission"] = emission

    host = _host_parts(scene, particles, capacity, cells, faces, liquid, points, candidates,
                       sum(b for b, c in zip(collider_sets, scene.colliders) if c.shape.kind == "mesh")
                       + sum(s.level_set for s, e in zip(sizes, scene.emitters) if e.shape.kind == "mesh"))
    phases = (("particles", "checkpoint", "dust", "surface"), ("emission",), ("growth",))
    peak = max(phases, key=lambda names: sum(host[n].total for n in names if n in host))
    counted = ("runtime", "level_sets") + tuple(n for n in peak if n in host)
    return MemoryEstimate(name=str(scene.path), particles=particles, capacity=capacity, slots=slots, cells=cells,
                          device=device, host=host, host_counted=counted, device_at_start=device_at_start,
                          suggestions=_suggestions(scene, sizes, surface, device))


def _added(a: Part, b: Part) -> Part:
    return Part(a.particle + b.particle, a.cell + b.cell, a.fixed + b.fixed)


def _collider_level_set(collider, domain) -> int:
    """Bytes of a collider's device level set (boundary.DeviceShape): a mesh is sampled at
    dx over its largest scale (shapes.ColliderGeometry), on the lattice shapes.plan_lattice
    cuts to the part that can reach the domain."""
    if collider.shape.kind != "mesh":
        return _level_set_bytes(None)
    points, _ = _mesh_triangles(collider.shape)
    lo = np.asarray(domain.min, float)
    voxel, reach = collider_voxel(collider, domain.dx, (lo, lo + np.asarray(domain.shape) * domain.dx))
    return _level_set_bytes(plan_lattice(points, voxel, LEVEL_SET_BAND, reach).lattice)


def _host_parts(scene: Scene, particles: int, capacity: int, cells: int, faces: int, liquid: int, points: int,
                candidates: int, level_sets: int) -> dict[str, Part]:
    """The host's numpy copies, by part; the bake's frame write (particles, checkpoint, dust,
    surface), an emission and a growth of the arrays happen at different times."""
    host = {"runtime": Part(fixed=HOST_RUNTIME_BYTES),
            "level_sets": Part(cell=level_sets),  # the meshes' level sets, kept as numpy arrays too
            "particles": Part(particle=particles * FRAME_PARTICLE_BYTES)}
    grid = 4 * cells  # the pressure solution
    if scene.dust.enabled:
        grid += 8 * cells + 4 * faces  # the cloud's rho, s_air and u
    if any(m.kind == "granular" or m.viscous_liquid for m in scene.materials.values()):
        grid += 6 * cells  # GranularSolver.state: rigid, supported (i8), s_flow (f32)
    host["checkpoint"] = Part(particle=particles * CHECKPOINT_PARTICLE_BYTES, cell=CHECKPOINT_COPIES * grid)
    if scene.dust.enabled:
        host["dust"] = Part(cell=DUST_HOST_CELL_BYTES * cells)
    if points:
        host["surface"] = Part(particle=liquid * SURFACE_HOST_PARTICLE_BYTES,
                               cell=points * SURFACE_HOST_POINT_BYTES + cells * SURFACE_HOST_CELL_BYTES)
    host["emission"] = Part(particle=candidates * EMISSION_HOST_BYTES)
    host["growth"] = Part(particle=particles * GROWTH_HOST_BYTES + capacity * GROWTH_HOST_SLOT_BYTES)
    return host


def _suggestions(scene: Scene, sizes: list[_EmitterSize], surface: Part, device: dict) -> tuple[str, ...]:
    """The keys to lower, the one that saves most first: domain.resolution always; the
    materials' particles_per_cell; surface.refinement when the fine grid is a large share;
    a long inflow's end_frame when inflows bring most of the particles."""
    keys = ["domain.resolution"]
    keys += [f"materials.{name}.particles_per_cell" for name in scene.materials]
    total = sum(p.total for p in device.values())
    if surface.cell > 0.25 * total:
        keys.insert(1, "surface.refinement")
    inflow = sum(s.inflow for s in sizes)
    if inflow > 0.5 * sum(s.fill + s.inflow for s in sizes):
        i = max(range(len(sizes)), key=lambda j: sizes[j].inflow)
        keys.append(f"emitters[{i}].end_frame")
    return tuple(keys)


# -- what the machine has ------------------------------------------------------------------------
def parse_size(text: str) -> int:
    """Bytes from ``"2GiB"``, ``"512 MiB"``, ``"3e9"``, ``"1.5GB"`` (k/M/G/T decimal, Ki/Mi/Gi/Ti
    binary, an optional trailing B); ValueError otherwise."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKMGT]i?)?[bB]?\s*", text)
    if not m:
        raise ValueError(f"{ENV_LIMIT}: not a size: {text!r} (e.g. 2GiB, 512MiB, 3e9)")
    unit = m[2] or ""
    power = "kMGT".index(unit[0].replace("K", "k")) + 1 if unit else 0
    base = 1024 if unit.endswith("i") else 1000
    return int(float(m[1]) * base**power)


def _override() -> int | None:
    text = os.environ.get(ENV_LIMIT)
    return parse_size(text) if text else None


def host_available() -> int | None:
    """MemAvailable of /proc/meminfo, else the free physical pages (os.sysconf), else None."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def cuda_available() -> int | None:
    """Free memory of CUDA device 0 (cuMemGetInfo through the driver, libcuda), None when
    there is no driver or device or it cannot tell. It uses the calling thread's current
    context when there is one (Taichi's, once it runs on CUDA), else the device's primary
    context, retained for the query and released."""
    import ctypes

    try:
        cuda = ctypes.CDLL("libcuda.so.1" if os.name == "posix" else "nvcuda.dll")
    except OSError:
        return None

    def call(names: str, *args) -> bool:
        """Call the first of ``names`` (space-separated, newest first) that the driver has;
        True on CUDA_SUCCESS."""
        function = next((getattr(cuda, n) for n in names.split() if hasattr(cuda, n)), None)
        return function is not None and function(*args) == 0

    try:
        free, total = ctypes.c_size_t(), ctypes.c_size_t()
        current, context, device = ctypes.c_void_p(), ctypes.c_void_p(), ctypes.c_int()
        if not call("cuInit", 0):
            return None
        if call("cuCtxGetCurrent", ctypes.byref(current)) and current.value:
            ok = call("cuMemGetInfo_v2 cuMemGetInfo", ctypes.byref(free), ctypes.byref(total))
            return int(free.value) if ok else None
        if not (call("cuDeviceGet", ctypes.byref(device), 0)
                and call("cuDevicePrimaryCtxRetain", ctypes.byref(context), device)):
            return None
        try:
            if not call("cuCtxPushCurrent_v2 cuCtxPushCurrent", context):
                return None
            try:
                ok = call("cuMemGetInfo_v2 cuMemGetInfo", ctypes.byref(free), ctypes.byref(total))
            finally:
                call("cuCtxPopCurrent_v2 cuCtxPopCurrent", ctypes.byref(ctypes.c_void_p()))
        finally:
            call("cuDevicePrimaryCtxRelease_v2 cuDevicePrimaryCtxRelease", device)
        return int(free.value) if ok else None
    except (OSError, ValueError, TypeError, ctypes.ArgumentError):  # a driver that misbehaves
        return None


def _device_kind(arch: str) -> str | None:
    """"host", "cuda" or None (a device whose free memory cannot be asked: Vulkan, Metal)."""
    arch = (arch or "auto").lower()
    if arch in HOST_ARCHES:
        return "host"
    if arch == "cuda":
        return "cuda"
    if arch == "auto":  # device.init_taichi tries CUDA first; without a CUDA driver, the CPU here
        return "cuda" if cuda_available() is not None else "host"
    return None


def _available(kind: str | None) -> int | None:
    forced = _override()
    if forced is not None:
        return forced
    if kind == "host":
        return host_available()
    if kind == "cuda":
        return cuda_available()
    return None


def available_bytes(arch: str) -> int | None:
    """Free memory of the device ``arch`` runs on (a device.init_taichi name: "cpu", "x64",
    "arm64", "cuda", "auto", ...): the host's MemAvailable for the CPU, the CUDA device's free
    memory for CUDA, None when it cannot tell (Vulkan, Metal, no driver). SIMCORE_MEMORY_LIMIT
    (bytes, or "2GiB", "512MiB", "3e9") overrides it for every arch, the host included."""
    return _available(_device_kind(arch))


# -- the check and the summary -------------------------------------------------------------------
def _gib(n: float) -> str:
    if n >= 2**30:
        return f"{n / 2**30:.1f} GiB"
    if n >= 2**20:
        return f"{n / 2**20:.0f} MiB"
    return f"{n / 2**10:.0f} KiB"


def _count(n: float) -> str:
    if n >= 1e9:
        return f"{n / 1e9:.1f} G"
    if n >= 1e6:
        return f"{n / 1e6:.1f} M"
    if n >= 1e4:
        return f"{n / 1e3:.0f} k"
    return f"{n:.0f}"


def _breakdown(e: MemoryEstimate, host_too: bool) -> str:
    per_particle, per_cell, fixed = e.split(host_too)
    text = f"{_count(e.particles)} particles x {per_particle:.0f} B, {_count(e.cells)} cells x {per_cell:.0f} B"
    return text + (f", {_gib(fixed)} fixed" if fixed >= 2**20 else "")


def check(scene: Scene, arch: str, available: int | None = None) -> MemoryEstimate:
    """The estimate of ``scene``; MemoryRefusal (one line) when it would not fit on ``arch``.

    ``available``: the device's free bytes (default: :func:`available_bytes`). On the CPU the
    fields and the host copies share the host's memory and are compared together with it; on
    CUDA the fields plus CUDA_RESERVE_BYTES are compared with the device's free memory (on
    another GPU, the fields with ``available`` when given) and the host copies with the
    host's. What cannot be measured is not checked."""
    e = estimate(scene)
    kind = _device_kind(arch)
    if available is None:
        available = _available(kind)
    keys = " or ".join(e.suggestions[:3])
    if kind == "host":
        need = e.device_bytes + e.host_bytes
        if available is not None and need > available:
            raise MemoryRefusal(f"{e.name}: the bake needs about {_gib(need)} ({_breakdown(e, True)}) "
                                f"but the host has {_gib(available)} free; lower {keys}")
        return e
    if available is not None:  # a GPU: CUDA, or one whose free memory the caller gave
        reserve = CUDA_RESERVE_BYTES if kind == "cuda" else 0
        need = e.device_bytes + reserve
        if need > available:
            runtime = f", {_gib(reserve)} for Taichi's runtime" if reserve else ""
            raise MemoryRefusal(f"{e.name}: the bake needs about {_gib(need)} on the GPU ({_breakdown(e, False)}"
                                f"{runtime}) but {arch if kind != 'cuda' else 'cuda'} has {_gib(available)} free; "
                                f"lower {keys}")
    host = _available("host")
    if host is not None and e.host_bytes > host:
        raise MemoryRefusal(f"{e.name}: the bake needs about {_gib(e.host_bytes)} of host memory for its "
                            f"frame copies ({_count(e.particles)} particles, {_count(e.cells)} cells) but the "
                            f"host has {_gib(host)} free; lower {keys}")
    return e


def describe(e: MemoryEstimate) -> str:
    """One line for ``simcore validate``."""
    return (f"memory: about {_gib(e.device_bytes)} on the device ({_breakdown(e, False)}), "
            f"{_gib(e.host_bytes)} on the host")


def table(paths) -> str:
    """The Markdown table of docs/memory.md for the scene files ``paths``."""
    from simcore.scene import load_scene

    rows = ["| scene | grid | particles | device | particles' arrays | per particle | per cell | host |",
            "|---|---|---|---|---|---|---|---|"]
    for path in paths:
        scene = load_scene(path)
        e = estimate(scene)
        per_particle, per_cell, _ = e.split(False)
        rows.append(f"| {scene.path.stem} | {'x'.join(map(str, scene.domain.shape))} | {_count(e.particles)} | "
                    f"{e.device_bytes / 2**20:.0f} MiB | {e.device['particles'].total / 2**20:.0f} MiB | "
                    f"{per_particle:.0f} B | {per_cell:.0f} B | {e.host_bytes / 2**20:.0f} MiB |")
    return "\n".join(rows)


if __name__ == "__main__":  # python -m simcore.plan.memory scenes/*.toml: the table of docs/memory.md
    import sys
    from pathlib import Path

    from simcore.scene.gallery_registry import GALLERY

    # scenes/gallery.toml, which the glob takes too, lists the gallery's bakes: it is no scene.
    print(table([p for p in sys.argv[1:] if Path(p).resolve() != GALLERY.resolve()]))
