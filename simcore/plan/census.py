"""How many particles a scene's emitters put in, counted on the host without baking.

A one-shot fill is counted the way emitters.EmitterSource seeds it: one jittered point in
each of the ``particles_per_cell = k^3`` sub-cells of every cell (``ppc`` uniform points a
cell when ``ppc`` is not a cube), kept inside the emitter's shape and outside every
collider, both where they are at the emitter's start frame; the jitter has its own fixed
seed, so the count is the bake's to within its sampling noise (well under 1 % for a fill of
10k). An inflow adds, after its first fill, its stream: its shadow along its velocity x its
speed x its active time at the seeding density (memory.stream_particles), times
REFILL_EXCESS, what the shipped inflows measure (an inflow refills the sub-cells its
particles vacate every substep while they move less than a sub-cell a substep, so its box
holds up to twice the seeding density). Overlap between emitters (a fill never doubles
material already there) and the dust particles the transitions make are not counted: this is
the material a scene puts in, the figure of the paper's Table 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    dx, origin, shape = d.dx, np.asarray(d.min, float), np.array(d.shape)
    ppc = scene.materials[emitter.material].particles_per_cell
    k = round(ppc ** (1 / 3))
    k, repeat = (k, 1) if k**3 == ppc else (1, ppc)
    frame = float(emitter.start_frame)
    transform = interpolate_transform(emitter.keyframes, frame) if emitter.keyframes else emitter.shape.transform
    level_set = None
    if emitter.shape.kind == "mesh":  # as EmitterSource: half a cell over its largest scale
        scales = [abs(s) for t in ([x.transform for x in emitter.keyframes] or [transform]) for s in t.scale]
        level_set = mesh_level_set(emitter.shape, dx / max(scales) / 2, role="emitter")
    matrix = transform.matrix()
    to_local = np.linalg.inv(matrix)
    lo, hi = world_bounds(emitter.shape, matrix, level_set)
    cell_lo = np.clip(np.floor((lo - origin) / dx).astype(int), 0, shape - 1)
    cell_hi = np.clip(np.ceil((hi - origin) / dx).astype(int), 1, shape)
    n = (cell_hi - cell_lo) * k  # sub-cells per axis
    solid_locals = [(g, np.linalg.inv(g.matrix_at(frame))) for g in solids]
    rng = np.random.default_rng(0)
    total = 0
    flat = np.arange(int(np.prod(n)))
    for start in range(0, len(flat), CHUNK_POINTS):
        index = np.stack(np.unravel_index(flat[start:start + CHUNK_POINTS], n), axis=1)
        points = origin + (cell_lo * k + index + rng.random(index.shape)) * (dx / k)
        keep = local_sdf(emitter.shape, points @ to_local[:3, :3].T + to_local[:3, 3], level_set) < 0
        for geometry, inverse in solid_locals:
            q = points[keep] @ inverse[:3, :3].T + inverse[:3, 3]
            keep[keep] = local_sdf(geometry.shape, q, geometry.level_set) > 0
        total += int(keep.sum())
    return total * repeat
