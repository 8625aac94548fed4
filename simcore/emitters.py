"""Emitters: fill shapes with particles, once (a one-shot fill) or every substep (inflow).

Seeding is jittered-stratified: ``particles_per_cell = k^3`` puts one point in each of the
k^3 sub-cells of every grid cell (uniform random points otherwise), keeping those inside the
shape and outside every solid. An inflow emitter refills only the cells of its shape that
hold no particle. The jitter is seeded by the emitter's index and the substep, so a bake is
reproducible and a resumed bake continues the same sequence.
"""

import math

import numpy as np
import taichi as ti

from .binning import cell_of
from .boundary import solid_phi_at
from .scene import Emitter, Material
from .shapes import local_sdf, matrix_world, mesh_level_set, world_bounds
from .state import GRANULAR, LIQUID

PHASE_OF_KIND = {"liquid": LIQUID, "granular": GRANULAR}


def particle_mass(material: Material, dx: float) -> float:
    return material.density * dx**3 / material.particles_per_cell


def particle_radius(material: Material, dx: float) -> float:
    """Radius of the sphere with the particle's share of a cell's volume."""
    return (3.0 * dx**3 / (4.0 * math.pi * material.particles_per_cell)) ** (1.0 / 3.0)


class EmitterSource:
    def __init__(self, index: int, emitter: Emitter, material: Material, origin, dx: float, shape):
        self.index = index
        self.emitter = emitter
        self.material = material
        self.dx = dx
        self.matrix = matrix_world(emitter.shape.transform)
        self.to_local = np.linalg.inv(self.matrix)
        self.level_set = None
        if emitter.shape.kind == "mesh":
            scale = max(abs(s) for s in emitter.shape.transform.scale)
            self.level_set = mesh_level_set(emitter.shape, dx / scale / 2)
        lo, hi = world_bounds(emitter.shape, self.matrix, self.level_set)
        origin = np.asarray(origin, float)
        self.cell_lo = np.clip(np.floor((lo - origin) / dx).astype(int), 0, np.array(shape) - 1)
        self.cell_hi = np.clip(np.ceil((hi - origin) / dx).astype(int), 1, np.array(shape))
        self.origin = origin
        self.mass = particle_mass(material, dx)
        self.radius = particle_radius(material, dx)
        self.phase = PHASE_OF_KIND[material.kind]

    def active(self, frame: float) -> bool:
        return self.emitter.start_frame <= frame <= self.emitter.end_frame

    def candidates(self, seed: tuple[int, ...]) -> np.ndarray:
        """Jittered sample points (float32, world) inside the shape, ``ppc`` per grid cell;
        ``seed`` (non-negative integers) picks the jitter."""
        rng = np.random.default_rng([self.index, *seed])
        ppc = self.material.particles_per_cell
        k = round(ppc ** (1.0 / 3.0))
        cells = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(self.cell_lo, self.cell_hi)],
                                     indexing="ij"), axis=-1).reshape(-1, 1, 3)
        if k**3 == ppc:
            sub = np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), axis=-1).reshape(1, -1, 3)
            local = (sub + rng.random((len(cells), ppc, 3))) / k
        else:
            local = rng.random((len(cells), ppc, 3))
        points = (self.origin + (cells + local) * self.dx).reshape(-1, 3)
        q = points @ self.to_local[:3, :3].T + self.to_local[:3, 3]
        inside = local_sdf(self.emitter.shape, q, self.level_set) < 0
        return points[inside].astype(np.float32)


@ti.kernel
def emission_mask(grid: ti.template(), points: ti.types.ndarray(), mask: ti.types.ndarray(),
                  only_empty_cells: ti.i32):
    """mask[i] = 1 where point i is outside every solid (and, for inflow, in an empty cell)."""
    for i in range(points.shape[0]):
        x = ti.math.vec3(points[i, 0], points[i, 1], points[i, 2])
        ok = solid_phi_at(grid, x) > 0.0
        if only_empty_cells:
            ok = ok and grid.particle_count[cell_of(grid, x)] == 0
        mask[i] = 1 if ok else 0


@ti.kernel
def append_particles(particles: ti.template(), points: ti.types.ndarray(), velocity: ti.math.vec3,
                     mass: ti.f32, radius: ti.f32, phase: ti.i32, first_id: ti.i32):
    start = particles.count[None]
    for i in range(points.shape[0]):
        p = start + i
        particles.x[p] = ti.math.vec3(points[i, 0], points[i, 1], points[i, 2])
        particles.v[p] = velocity
        particles.c[p] = ti.math.mat3(0.0)
        particles.mass[p] = mass
        particles.radius[p] = radius
        particles.moisture[p] = 0.0
        particles.phase[p] = ti.cast(phase, ti.u8)
        particles.id[p] = first_id + i
    particles.count[None] = start + points.shape[0]

