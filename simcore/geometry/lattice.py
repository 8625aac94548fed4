"""The emitters' seeding lattice: the grid cells a shape covers and their jittered sub-cells.

``particles_per_cell = k^3`` puts one jittered point in each of the k^3 sub-cells of a cell
(``ppc`` uniform points a cell, k = 1, when it is not a cube). The emitters seed with it,
the particle census and the memory estimate count with it (docs/memory.md).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np


def sub_cells_per_axis(particles_per_cell: int) -> int:
    """k, when ``particles_per_cell`` is k^3; 1 otherwise."""
    k = round(particles_per_cell ** (1.0 / 3.0))
    return k if k**3 == particles_per_cell else 1


def emitter_voxel(transforms, dx: float) -> float:
    """The voxel of an emitter mesh's level set: half a cell over its largest scale."""
    return dx / max(abs(s) for t in transforms for s in t.scale) / 2


@dataclass(frozen=True)
class SeedingLattice:
    """The grid cells ``cell_lo`` .. ``cell_hi`` (hi exclusive) of a grid with min corner
    ``origin`` and cell ``dx``, seeded at ``particles_per_cell``."""

    origin: np.ndarray
    dx: float
    cell_lo: np.ndarray
    cell_hi: np.ndarray
    particles_per_cell: int

    @classmethod
    def covering(cls, bounds, origin, dx: float, shape, particles_per_cell: int) -> SeedingLattice:
        """The cells of a grid of ``shape`` that the world boxes ``bounds`` ((lo, hi) each:
        the poses of a shape) touch, at least one."""
        lo = np.min([b[0] for b in bounds], axis=0)
        hi = np.max([b[1] for b in bounds], axis=0)
        origin, shape = np.asarray(origin, float), np.asarray(shape)
        cell_lo = np.clip(np.floor((lo - origin) / dx).astype(int), 0, shape - 1)
        cell_hi = np.clip(np.ceil((hi - origin) / dx).astype(int), 1, shape)
        return cls(origin, dx, cell_lo, cell_hi, particles_per_cell)

    @property
    def k(self) -> int:
        """Sub-cells per axis of a cell."""
        return sub_cells_per_axis(self.particles_per_cell)

    @property
    def cells(self) -> int:
        return int(np.prod(self.cell_hi - self.cell_lo))

    @property
    def shape(self) -> tuple[int, ...]:
        """The grid cells along each axis."""
        return tuple(int(n) for n in self.cell_hi - self.cell_lo)

    @property
    def sub_shape(self) -> tuple[int, ...]:
        """The sub-cells along each axis."""
        return tuple(int(n) for n in (self.cell_hi - self.cell_lo) * self.k)

    @property
    def sub_origin(self) -> np.ndarray:
        """The corner of sub-cell (0, 0, 0)."""
        return self.origin + self.cell_lo * self.dx

    @property
    def sub_h(self) -> float:
        return self.dx / self.k

    def points(self, cells: np.ndarray, local: np.ndarray) -> np.ndarray:
        """World points at cell units ``local`` (in [0, 1)^3) inside grid cells ``cells``."""
        return self.origin + (cells + local) * self.dx

    def jittered(self, rng: np.random.Generator) -> np.ndarray:
        """``particles_per_cell`` points (N, 3) in every cell, cell by cell: one in each
        sub-cell, uniform in the cell when k = 1."""
        ppc, k = self.particles_per_cell, self.k
        cells = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(self.cell_lo, self.cell_hi)],
                                     indexing="ij"), axis=-1).reshape(-1, 1, 3)
        if k > 1:
            sub = np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), axis=-1).reshape(1, -1, 3)
            local = (sub + rng.random((len(cells), ppc, 3))) / k
        else:
            local = rng.random((len(cells), ppc, 3))
        return self.points(cells, local).reshape(-1, 3)

    def jittered_sub_cells(self, rng: np.random.Generator, chunk: int) -> Iterator[np.ndarray]:
        """One point in every sub-cell, ``chunk`` at a time (N, 3), in the sub-cells' flat order."""
        k, n = self.k, self.sub_shape
        flat = np.arange(int(np.prod(n)))
        for start in range(0, len(flat), chunk):
            index = np.stack(np.unravel_index(flat[start:start + chunk], n), axis=1)
            yield self.points(self.cell_lo + index // k, (index % k + rng.random(index.shape)) / k)
