"""How many particles a scene's emitters put in, counted on the host without baking.

A one-shot fill is counted on the emitter's seeding lattice (geometry/lattice.py) at its
start frame, inside its shape and outside every collider; an inflow adds its stream
(memory.stream_particles) times REFILL_EXCESS. Overlaps and the transitions' dust are not
counted: this is the material a scene puts in, the figure of the paper's Table 1
(docs/memory.md, "The census").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simcore.geometry.lattice import SeedingLattice, emitter_voxel, sub_cells_per_axis
from simcore.geometry.shapes import (
    ColliderGeometry,
    local_sdf,
    mesh_level_set,
    world_bounds,
)
from simcore.geometry.transform import interpolate_transform
from simcore.plan.memory import stream_particles
from simcore.scene import Emitter, Scene

CHUNK_POINTS = 1 << 20  # sample points tested at once (bounds the host memory)
# Particles an inflow adds per particle of its stream at the seeding density, measured
# (docs/memory.md): 2.1 for dust_pour's spout (41.8 kg poured against a 20.0 kg stream), 1.6
# for concrete's chute outlet (131 kg against 81 kg, the chute holding it back): their mean,
# so an inflow's count is good to about 15 %.
REFILL_EXCESS = 1.85


@dataclass(frozen=True)
class Census:
    fills: int  # particles of the emitters' first fills
    inflow: float  # particles the inflows add after their first fill (an estimate)

    @property
    def total(self) -> int:
        return round(self.fills + self.inflow)


def count_particles(scene: Scene) -> Census:
    """The particles ``scene``'s emitters put in (see the module's docstring)."""
    dx = scene.domain.dx
    solids = [ColliderGeometry(c, dx, (scene.domain.min, scene.domain.max)) for c in scene.colliders]
    fills = sum(_fill(scene, e, solids) for e in scene.emitters)
    inflow = REFILL_EXCESS * sum(stream_particles(scene, e) for e in scene.emitters)
    return Census(fills=fills, inflow=inflow)


def _fill(scene: Scene, emitter: Emitter, solids: list[ColliderGeometry]) -> int:
    """Sample points of one fill inside its shape and outside every solid."""
    d = scene.domain
    ppc = scene.materials[emitter.material].particles_per_cell
    # A cube seeds one point a sub-cell; otherwise ppc uniform points a cell, counted as one
    # point a cell, ppc times.
    repeat = 1 if sub_cells_per_axis(ppc) ** 3 == ppc else ppc
    frame = float(emitter.start_frame)
    transform = interpolate_transform(emitter.keyframes, frame) if emitter.keyframes else emitter.shape.transform
    level_set = None
    if emitter.shape.kind == "mesh":  # as EmitterSource
        transforms = [x.transform for x in emitter.keyframes] or [transform]
        level_set = mesh_level_set(emitter.shape, emitter_voxel(transforms, d.dx), role="emitter")
    matrix = transform.matrix()
    to_local = np.linalg.inv(matrix)
    lattice = SeedingLattice.covering([world_bounds(emitter.shape, matrix, level_set)], d.min, d.dx, d.shape, ppc)
    solid_locals = [(g, np.linalg.inv(g.matrix_at(frame))) for g in solids]
    total = 0
    for points in lattice.jittered_sub_cells(np.random.default_rng(0), CHUNK_POINTS):
        keep = local_sdf(emitter.shape, points @ to_local[:3, :3].T + to_local[:3, 3], level_set) < 0
        for geometry, inverse in solid_locals:
            q = points[keep] @ inverse[:3, :3].T + inverse[:3, 3]
            keep[keep] = local_sdf(geometry.shape, q, geometry.level_set) > 0
        total += int(keep.sum())
    return total * repeat
