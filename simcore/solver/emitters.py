"""Emitters: fill shapes with particles, once (a one-shot fill) or every substep (inflow).

Seeding is jittered-stratified: ``particles_per_cell = k^3`` puts one point in each of the
k^3 sub-cells of every grid cell (uniform random points otherwise, with k = 1), keeping those
inside the shape, outside every solid and in sub-cells that no particle occupies yet, up to
``particles_per_cell`` in each cell (a fill never doubles material already there). An inflow
emitter refills its shape that way every substep, so it keeps its volume at the seeding
density and its flux follows how fast the material leaves it; particles inside an active
inflow take its velocity. The jitter is a function of the scene's ``seed``, the emitter's index
and the frame (a fill) or the substep (an inflow) alone, so a resumed bake continues the same
sequence and another seed gives another sample of the same scene (docs/reliability.md). A
keyframed emitter moves like a collider (geometry/transform.py): it seeds where it is at the
time, and its particles add the velocity of its centre's motion to the emitter's own
``velocity``. Its particles start with the emitter's ``moisture``, else the material's.
"""

import math

import numpy as np
import taichi as ti

from simcore.geometry.lattice import SeedingLattice, emitter_voxel
from simcore.geometry.shapes import local_sdf, mesh_level_set, world_bounds
from simcore.geometry.transform import interpolate_transform
from simcore.scene import Emitter, Material
from simcore.solver.allocation import allocate
from simcore.solver.boundary import DeviceShape, shape_sdf, solid_phi_at
from simcore.solver.declarations import OCCUPANCY
from simcore.solver.launch import cells, kernel
from simcore.solver.state import GRANULAR, GRID, LIQUID, PARTICLES, array

PHASE_OF_KIND = {"liquid": LIQUID, "granular": GRANULAR}


def particle_mass(material: Material, dx: float) -> float:
    return material.density * dx**3 / material.particles_per_cell


def particle_radius(material: Material, dx: float) -> float:
    """The material's grain radius, else the radius of the sphere with the particle's share
    of a cell's volume."""
    if material.grain_radius is not None:
        return material.grain_radius
    return (3.0 * dx**3 / (4.0 * math.pi * material.particles_per_cell)) ** (1.0 / 3.0)


class EmitterSource:
    def __init__(self, index: int, emitter: Emitter, material: Material, material_index: int, origin,
                 dx: float, shape, fps: float = 24.0):
        self.index = index
        self.material_index = material_index
        self.emitter = emitter
        self.material = material
        self.dx = dx
        self.fps = fps
        transforms = [k.transform for k in emitter.keyframes] or [emitter.shape.transform]
        self.level_set = None
        if emitter.shape.kind == "mesh":
            self.level_set = mesh_level_set(emitter.shape, emitter_voxel(transforms, dx), role="emitter")
        self.device = DeviceShape(emitter.shape, self.level_set)
        bounds = [world_bounds(emitter.shape, t.matrix(), self.level_set) for t in transforms]
        self.centre_local = self._local_centre()
        self.place(1.0)
        self.lattice = SeedingLattice.covering(bounds, origin, dx, shape, material.particles_per_cell)
        # Sub-cell occupancy and particles per cell over the emitter's cells: a fill never doubles
        # existing material.
        self.sub_origin = ti.math.vec3(*self.lattice.sub_origin)
        self.sub_h = self.lattice.sub_h
        occupancy = allocate(OCCUPANCY, sub_cells=self.lattice.sub_shape, seeded_cells=self.lattice.shape)
        self.occupied, self.held = occupancy["occupied"], occupancy["held"]
        self.max_particles = self.lattice.cells * material.particles_per_cell  # its cells, full
        self.mass = particle_mass(material, dx)
        self.radius = particle_radius(material, dx)
        self.phase = PHASE_OF_KIND[material.kind]
        self.moisture = material.moisture if emitter.moisture is None else emitter.moisture

    def _local_centre(self) -> np.ndarray:
        shape = self.emitter.shape
        if shape.kind == "box":
            return 0.5 * (np.asarray(shape.min) + np.asarray(shape.max))
        if shape.kind == "sphere":
            return np.asarray(shape.center, float)
        return self.level_set.origin + 0.5 * self.level_set.h * (np.array(self.level_set.values.shape) - 1)

    def place(self, frame: float) -> None:
        """Put a keyframed emitter where it is at ``frame``, and measure how fast its centre
        moves there (m/s)."""
        self.motion = np.zeros(3)
        if not self.emitter.animated:
            self.matrix = self.emitter.shape.transform.matrix()
        else:
            keys, step = self.emitter.keyframes, 1e-3  # frames
            self.matrix = interpolate_transform(keys, frame).matrix()
            ahead = interpolate_transform(keys, frame + step).matrix()
            c = np.append(self.centre_local, 1.0)
            self.motion = ((ahead @ c)[:3] - (self.matrix @ c)[:3]) * self.fps / step
        self.to_local = np.linalg.inv(self.matrix)

    @property
    def velocity(self) -> np.ndarray:
        """What its particles start with: the emitter's velocity plus its own motion."""
        return np.asarray(self.emitter.velocity, float) + self.motion

    def constrain_velocity(self, particles) -> None:
        """Particles inside an inflow take its velocity, so that its flux is about |v| A
        (gravity, added right after, drains its lower side a little faster)."""
        scale = float(np.linalg.norm(self.matrix[:3, :3], axis=0).min())
        _constrain_velocity(particles, *self.device.arguments(self.matrix, scale), ti.math.vec3(*self.velocity))

    def active(self, frame: float) -> bool:
        return self.emitter.start_frame <= frame <= self.emitter.end_frame

    def candidates(self, seed: tuple[int, ...], scene_seed: int = 0) -> np.ndarray:
        """Jittered sample points (float32, world) inside the shape, ``ppc`` per grid cell;
        ``seed`` (non-negative integers: the fill or inflow, and its frame or substep) and the
        scene's ``[scene] seed`` pick the jitter. Seed 0 leaves the key as it was before the
        scene had a seed, so its bakes seed the particles they always did."""
        key = [self.index, *seed, scene_seed] if scene_seed else [self.index, *seed]
        points = self.lattice.jittered(np.random.default_rng(key))
        q = points @ self.to_local[:3, :3].T + self.to_local[:3, 3]
        inside = local_sdf(self.emitter.shape, q, self.level_set) < 0
        return points[inside].astype(np.float32)


@ti.func
def sub_cell(x, origin, h, shape):
    s = ti.floor((x - origin) / h, ti.i32)
    inside = 0 <= s[0] < shape[0] and 0 <= s[1] < shape[1] and 0 <= s[2] < shape[2]
    return s, inside


# A sub-cell's state while an emission is tested (emission_mask): a particle is in it, or
# one of the candidate points would go there.
FREE, OCCUPIED, WANTED = 0, 1, 2


@kernel
def mark_occupied(particles: PARTICLES.type, occupied: cells(ti.i8), held: cells(ti.i32), origin: ti.math.vec3,
                  h: ti.f32, k: ti.i32):
    """occupied[s] = OCCUPIED for every sub-cell s of the emitter that holds a particle, and
    held[c] = the particles in each of its grid cells c (``k`` sub-cells a cell per axis)."""
    for I in ti.grouped(ti.ndrange(*occupied.shape)):
        occupied[I] = FREE
    for I in ti.grouped(ti.ndrange(*held.shape)):
        held[I] = 0
    for p in range(particles.count[None]):
        s, inside = sub_cell(particles.x[p], origin, h, occupied.shape)
        if inside:
            occupied[s] = OCCUPIED
            held[s // k] += 1


@kernel
def emission_mask(grid: GRID.type, points: array(), mask: array(), occupied: cells(ti.i8), held: cells(ti.i32),
                  origin: ti.math.vec3, h: ti.f32, k: ti.i32, ppc: ti.i32):
    """mask[i] = 1 where point i is outside every solid, its sub-cell holds no particle, and
    its grid cell, counting the points of the cell's earlier sub-cells (in their flat order),
    still holds fewer than ``ppc`` particles: a refill tops each cell up to the seeding
    density and no further. (Particles drift between sub-cells, so a cell holding ppc of them
    can still have free sub-cells: filling those alone put 35 % too many particles into an
    inflow's jet.) Deterministic: a point's rank depends on the sub-cells, not on threads."""
    for i in range(points.shape[0]):
        x = ti.math.vec3(points[i, 0], points[i, 1], points[i, 2])
        s, inside = sub_cell(x, origin, h, occupied.shape)
        ok = solid_phi_at(grid, x) > 0.0
        if inside:  # nested, not `and`: Taichi evaluates both operands of `and`
            if occupied[s] == OCCUPIED:
                ok = False
        else:
            ok = False
        mask[i] = 1 if ok else 0
        if ok:
            occupied[s] = WANTED
    for i in range(points.shape[0]):
        if mask[i] == 1:
            x = ti.math.vec3(points[i, 0], points[i, 1], points[i, 2])
            s, _ = sub_cell(x, origin, h, occupied.shape)
            base = (s // k) * k
            d = s - base
            me = (d[0] * k + d[1]) * k + d[2]
            rank = 0  # WANTED sub-cells before this one in its cell
            for t in range(me):
                if occupied[base + ti.Vector([t // (k * k), (t // k) % k, t % k])] == WANTED:
                    rank += 1
            if rank >= ppc - held[s // k]:
                mask[i] = 0


@kernel
def append_particles(particles: PARTICLES.type, points: array(), velocity: ti.math.vec3,
                     mass: ti.f32, radius: ti.f32, moisture: ti.f32, phase: ti.i32, material: ti.i32,
                     first_id: ti.i32):
    start = particles.count[None]
    for i in range(points.shape[0]):
        p = start + i
        particles.x[p] = ti.math.vec3(points[i, 0], points[i, 1], points[i, 2])
        particles.v[p] = velocity
        particles.c[p] = ti.math.mat3(0.0)
        particles.mass[p] = mass
        particles.radius[p] = radius
        particles.moisture[p] = moisture
        particles.phase[p] = ti.cast(phase, ti.u8)
        particles.material[p] = ti.cast(material, ti.u8)
        particles.id[p] = first_id + i
    particles.count[None] = start + points.shape[0]



@kernel
def _constrain_velocity(particles: PARTICLES.type, kind: ti.template(), values: cells(ti.f32),
                        to_local: ti.math.mat4, vel: ti.math.mat4, p0: ti.math.vec3, p1: ti.math.vec3,
                        h: ti.f32, scale: ti.f32, velocity: ti.math.vec3):
    for p in range(particles.count[None]):
        if shape_sdf(kind, values, to_local, p0, p1, h, scale, particles.x[p]) < 0.0:
            particles.v[p] = velocity
            particles.c[p] = ti.math.mat3(0.0)
