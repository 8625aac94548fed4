"""Every device array of a simulation, declared once: its name, element type and shape.

The solver allocates its ndarrays from these declarations (solver/allocation.py) and the
memory estimate (plan/memory.py) sizes a bake from the same ones, so the two cannot drift.
A shape is a function of one named size (``SIZES``: the particle slots, the grid's cells, the
multigrid levels, ...); this module imports no Taichi. docs/memory.md explains the estimate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Shape = tuple[int, ...]

# Bytes of one component of each element type (Taichi's and numpy's alike). "acc": an
# accumulator, float64 where the device has it, else float32 (solver/reductions.py); the
# estimate counts it at its widest.
DTYPES = {"f32": np.float32, "f64": np.float64, "i32": np.int32, "i8": np.int8, "u8": np.uint8, "acc": np.float64}

# The sizes a shape can follow, and which side of the estimate (memory.Part) each grows with.
SIZES = {
    "slots": "particle",  # particle slots: the particle arrays' capacity
    "sub_cells": "particle",  # an emitter's seeding lattice: its cells' k^3 sub-cells a cell (3-D)
    "seeded_cells": "cell",  # an emitter's seeding lattice: its grid cells (3-D)
    "candidates": "particle",  # the points an emission tests
    "liquid": "particle",  # the liquid particles a frame's surface is built from
    "vertices": "particle",  # the vertices of a frame's liquid mesh
    "cells": "cell",  # the grid's shape (nx, ny, nz)
    "levels": "cell",  # the multigrid's shapes, the grid's own first (multigrid_levels)
    "spawns": "cell",  # the condensation's cells: the grid's shape, or one cell when it is off
    "neighbours": "particle",  # Eq. 16's neighbour table: the particle slots, or one when the test is off
    "level_set": "cell",  # a shape's level-set lattice (3-D)
    "fine": "cell",  # the surface's fine grid (3-D)
    "fine_velocity": "cell",  # the fine grid when the mesh has velocities, else one point
    "blocks": "cell",  # the surface's particle blocks
    "solid_block": "cell",  # the cells around the fine grid (3-D)
    "materials": "fixed",  # Scene.materials
    "winds": "fixed",
    "vortices": "fixed",
}


def faces(cells: Shape) -> list[Shape]:
    """The MAC faces of a grid of ``cells``: one shape per axis, one more along it."""
    return [tuple(n + (a == b) for b, n in enumerate(cells)) for a in range(3)]


def per_item(n: int) -> Shape:
    """One element per item, at least one (an empty list still has its array)."""
    return (max(1, n),)


def flat(cells: Shape) -> Shape:
    """One element per cell, indexed by the flat cell index."""
    return (math.prod(cells),)


def multigrid_levels(cells: Shape) -> list[Shape]:
    """The multigrid's level shapes: the grid's, then halved (rounded up) while the coarsest
    is larger than 8 and thicker than 2 cells; at least two levels."""
    shapes = [tuple(cells)]
    while len(shapes) < 2 or (max(shapes[-1]) > 8 and min(shapes[-1]) > 2):
        shapes.append(tuple(math.ceil(n / 2) for n in shapes[-1]))
    return shapes


@dataclass(frozen=True)
class Array:
    """One declared array: per element ``element`` components of ``dtype`` over ``shape``.

    ``over`` names the size (a key of SIZES) that ``shape`` is a function of; its shape is
    then ``shape(size)``, the size itself by default (an int n is (n,)). Without ``over``,
    ``shape`` is the fixed shape. A function that gives a list of shapes declares one array
    per entry (per axis, per level). ``cells``: a grid array (launch.CellArray, flat on the
    device, N-D on the host); otherwise a plain ndarray of that shape."""

    name: str
    dtype: str
    shape: Shape | Callable[..., Shape | list[Shape]] | None = None
    element: Shape = ()  # () a scalar, (k,) a vector, (k, l) a matrix
    over: str | None = None
    cells: bool = False

    def __post_init__(self):
        assert self.dtype in DTYPES and (self.over is None or self.over in SIZES), self

    def shapes(self, size=None) -> Shape | list[Shape]:
        """The array's shape (or the list of them) at ``size``."""
        if self.over is None:
            return self.shape
        if self.shape is not None:
            return self.shape(size)
        return (int(size),) if np.ndim(size) == 0 else tuple(int(n) for n in size)

    def nbytes(self, size=None) -> int:
        shapes = self.shapes(size)
        per_element = math.prod(self.element) * np.dtype(DTYPES[self.dtype]).itemsize
        return per_element * sum(math.prod(s) for s in (shapes if isinstance(shapes, list) else [shapes]))

    @property
    def side(self) -> str:
        """What its bytes grow with: "particle", "cell" or "fixed"."""
        return SIZES[self.over] if self.over else "fixed"


class Arrays(dict):
    """The declared arrays of one part of the solver, by name."""

    def __init__(self, *arrays: Array):
        super().__init__((a.name, a) for a in arrays)

    def nbytes(self, **sizes) -> dict[str, int]:
        """Bytes by side ("particle", "cell", "fixed") at ``sizes`` (one per ``over`` used)."""
        out = {"particle": 0, "cell": 0, "fixed": 0}
        for a in self.values():
            out[a.side] += a.nbytes(sizes[a.over] if a.over else None)
        return out


def _cells(name: str, dtype: str, element: Shape = (), shape=None, over: str = "cells") -> Array:
    """A grid array over the cells (or ``over``): one element per cell unless ``shape`` says."""
    return Array(name, dtype, shape, element, over, cells=True)


def _slots(name: str, dtype: str, element: Shape = ()) -> Array:
    return Array(name, dtype, element=element, over="slots")


# state.py Particles: each particle's state (PARTICLE_STATE: what the cache and the checkpoint
# hold; material indexes Scene.materials) and the scratch of the binning (slot, sorted) and of
# the transitions (flag, hole, mover; moves counts them); count: the live particles.
PARTICLE_STATE = ("x", "v", "c", "mass", "radius", "moisture", "phase", "material", "id")
PARTICLES = Arrays(
    _slots("x", "f32", (3,)), _slots("v", "f32", (3,)), _slots("c", "f32", (3, 3)), _slots("mass", "f32"),
    _slots("radius", "f32"), _slots("moisture", "f32"), _slots("phase", "u8"), _slots("material", "u8"),
    _slots("id", "i32"),
    *(_slots(name, "i32") for name in ("slot", "sorted", "flag", "hole", "mover")),
    Array("moves", "i32", (2,)), Array("count", "i32", ()))

# state.py MacGrid: per axis the face velocity u, the mass m (Eq. 3-4), the P2G velocity kept
# for FLIP and a scratch copy; per cell the label, the particle count, granular (1 where a
# FLUID cell is granular: the yield step and Eq. 22 act there), exposed (1 next to an AIR
# cell: boundary.mark_exposed), the binning's cell_start; the boxes of the FLUID cells and of
# the cells with particles, per column the FLUID k range [lo, hi); the colliders and walls
# rasterised at cell centres: signed distance (negative inside), velocity, outward unit
# normal and friction coefficient (mu of Eq. 22).
GRID = Arrays(
    *(_cells(name, "f32", shape=faces) for name in ("u", "m", "u_p2g", "u_next")),
    _cells("label", "i8"), _cells("particle_count", "i32"), _cells("granular", "i8"), _cells("exposed", "i8"),
    Array("cell_start", "i32", lambda cells: (math.prod(cells) + 1,), over="cells"),
    Array("fluid_box", "i32", (), (6,)), Array("particle_box", "i32", (), (6,)),
    _cells("fluid_span", "i32", (2,), lambda cells: cells[:2]),
    _cells("solid_phi", "f32"), _cells("solid_v", "f32", (3,)), _cells("solid_n", "f32", (3,)),
    _cells("solid_mu", "f32"))

# pressure.py PressureSolver over multigrid_levels: the coarse levels' labels (level 0 is the
# grid's own), per level the stencil words (_stencil_info), the fluid k range per column, the
# residual and the correction; on the grid the solution s (kept as the warm start), the CG
# direction d, q = A d, the right-hand side b and diffuse's unknowns x; the reductions'
# accumulators, per column and per row of level 0 (reductions.fixed_order_total); the level
# boxes the kernels read; one placeholder of each per-level array for the levels below the depth.
PRESSURE = Arrays(
    _cells("label", "i8", shape=lambda levels: levels[1:], over="levels"),
    _cells("info", "i32", shape=list, over="levels"),
    _cells("span", "i32", (2,), lambda levels: [s[:2] for s in levels], "levels"),
    _cells("r", "f32", shape=list, over="levels"), _cells("z", "f32", shape=list, over="levels"),
    *(_cells(name, "f32", shape=lambda levels: levels[0], over="levels") for name in "sdqbx"),
    Array("level_box", "i32", lambda levels: (len(levels),), (6,), "levels"),
    _cells("columns", "acc", (2,), lambda levels: levels[0][:2], "levels"),
    Array("rows", "acc", lambda levels: levels[0][:1], (2,), "levels"),
    _cells("placeholder_info", "i32", shape=(1, 1, 1), over=None),
    _cells("placeholder_span", "i32", (2,), (1, 1), over=None),
    _cells("placeholder_r", "f32", shape=(1, 1, 1), over=None),
    _cells("placeholder_z", "f32", shape=(1, 1, 1), over=None))

# granular.py GranularSolver: per material and phase slot the yield parameters; per cell
# supported, the mass-weighted k, c / rho and viscosity of the yielding particles, the
# particle mass, the rigid flag and nu = |sigma| / |D|; the velocities before the first
# projection (u_star); the second projection's pressure (s_flow); the rigid groups by flat
# cell index (union-find parent, the accumulators' sums, held flags); the flowing cells' components
# and whether each touches air; per group its contacts with solids (load-weighted normal and solid
# velocity, their mean mu, the push of the solids it leaves, the walls' impulse); the rigid counts.
GRANULAR = Arrays(
    Array("yield_of", "f32", lambda n: (max(1, n), 2), (4,), "materials"),
    _cells("supported", "i8"),
    *(_cells(name, "f32") for name in ("friction_slope", "cohesion", "viscosity", "cell_mass")),
    _cells("rigid", "i8"), _cells("nu", "f32"), _cells("u_star", "f32", shape=faces), _cells("s_flow", "f32"),
    Array("parent", "i32", flat, over="cells"), Array("g_mass", "acc", flat, over="cells"),
    *(Array(name, "acc", flat, (3,), "cells") for name in ("g_mr", "g_mu", "g_mrxu")),
    Array("g_mrr", "acc", flat, (3, 3), "cells"),
    *(Array(name, "i32", flat, over="cells") for name in ("g_held", "pocket", "vented")),
    Array("g_normal", "acc", flat, (4,), "cells"),
    *(Array(name, "acc", flat, (3,), "cells") for name in ("g_vsolid", "g_push", "g_impulse", "g_grip")),
    Array("rigid_count", "i32", (2,)))

# dust.py DustCloud: the density, per axis the air's velocity, its previous value, the
# flux and the dust's transport velocity; the air projection's labels (FLUID = air, an
# unknown; SOLID = obstacle; AIR = sky), its pressure (the
# warm start), the cells where dust may diffuse, the positivity factor; the substep's mass
# and momentum deposits, the centre velocity for export; the sums per column and row, the fastest
# transport of the last substep, the dust's box, its peak density, and per column the k range
# of the cloud's region (and the region grown along x only, on the way to it).
DUST = Arrays(
    _cells("rho", "f32"), *(_cells(name, "f32", shape=faces) for name in ("u", "u_old", "flux", "v_dust")),
    _cells("label", "i8"), _cells("s_air", "f32"), _cells("open_cells", "i8"), _cells("outflow", "f32"),
    _cells("add_mass", "f32"), _cells("add_momentum", "f32", (3,)), _cells("centre_velocity", "f32", (3,)),
    _cells("columns", "acc", shape=lambda cells: cells[:2]),
    Array("rows", "acc", lambda cells: cells[:1], over="cells"), Array("max_face", "f32", ()),
    Array("bounds", "i32", (), (6,)), Array("peak", "f32", ()),
    *(_cells(name, "i32", (2,), lambda cells: cells[:2]) for name in ("region", "region_i")))

# moisture.py Moisture: sum W V M then M_g (Eq. 19), M_g before Eq. 20, Eq. 20's change per
# unit of filled fraction, sum W V / dx^3, the labels (FLUID: an unknown of Eq. 20); per
# material its density and whether it turns liquid (the granular ones).
MOISTURE = Arrays(
    *(_cells(name, "f32") for name in ("water", "before", "gain", "filled")), _cells("label", "i8"),
    Array("density_of", "f32", per_item, over="materials"),
    Array("turns_liquid", "i8", per_item, over="materials"))

# density.py DensityCorrection: per cell the particles' volume fraction sum W V / dx^3 (V = m / rho,
# rho the material's rest density), whether grains carry most of its mass and the potential of
# the grains' displacement (the warm start of its solve); per material that
# density (indexed by a particle's ``material``).
DENSITY = Arrays(_cells("fraction", "f32"), _cells("grains", "i8"), _cells("potential", "f32"),
                 Array("rest_density_of", "f32", per_item, over="materials"))

# transitions.py Transitions: the kg moved (to the cloud, fragmented, condensed), the per cell
# velocity bounds, the condensation's spawns (over "spawns").
TRANSITIONS = Arrays(
    Array("moved", "acc", (3,)), _cells("v_lo", "f32", (3,)), _cells("v_hi", "f32", (3,)),
    _cells("spawn_mass", "f32", over="spawns"), _cells("spawn_x", "f32", (3,), over="spawns"),
    _cells("spawn_v", "f32", (3,), over="spawns"))
# transitions.py Transitions, while Eq. 16's relative test is on: the particles in the binned
# order, per slot the position and mass and the velocity (the neighbour sums read them
# contiguously); one slot when the test is off. Reallocated when the particle arrays grow.
NEIGHBOURS = Arrays(Array("near_x", "f32", element=(4,), over="neighbours"),
                    Array("near_v", "f32", element=(3,), over="neighbours"))
# Without a cloud, the density the transitions read: a cell they never read.
NO_CLOUD = Arrays(_cells("cloud_rho", "f32", shape=(1, 1, 1), over=None))

# air.py AirForces: per wind its velocity, on flag and drag; per vortex its centre and axis,
# its speed, radius, updraft and inflow, on flag and drag; per material the drag's radius.
AIR = Arrays(
    Array("wind_v", "f32", per_item, (3,), "winds"), Array("wind_on", "f32", per_item, over="winds"),
    Array("wind_drag", "f32", per_item, over="winds"),
    Array("vortex", "f32", lambda n: (max(1, n), 2), (3,), "vortices"),
    Array("vortex_shape", "f32", per_item, (4,), "vortices"), Array("vortex_on", "f32", per_item, over="vortices"),
    Array("vortex_drag", "f32", per_item, over="vortices"), Array("radius_of", "f32", per_item, over="materials"))

# boundary.py DeviceShape: a mesh's level set on the device, a stand-in lattice for the
# analytic shapes.
LEVEL_SET = Arrays(_cells("values", "f32", over="level_set"))
STAND_IN_LEVEL_SET: Shape = (2, 2, 2)

# emitters.py EmitterSource: 1 where a sub-cell of its seeding lattice holds a particle.
OCCUPANCY = Arrays(_cells("occupied", "i8", over="sub_cells"), _cells("held", "i32", over="seeded_cells"))

# simulation.py Simulation._emit: the candidate points and the mask emission_mask writes (numpy
# arrays; on a GPU copied to the device for the launch).
EMISSION = Arrays(Array("points", "f32", element=(3,), over="candidates"), Array("mask", "i32", over="candidates"))

# surface.py build_liquid_mesh, while a frame is meshed: the kernel sums over the fine grid
# (weight, offset, momentum: one point without velocities), phi, the block starts, the solid
# cells around it; the liquid particles' local positions and velocities; the vertices' local
# positions and velocities.
SURFACE = Arrays(
    Array("weight", "f32", over="fine"), Array("offset", "f32", element=(3,), over="fine"),
    Array("momentum", "f32", element=(3,), over="fine_velocity"), Array("phi", "f32", over="fine"),
    Array("starts", "i32", over="blocks"), Array("solid", "f32", over="solid_block"),
    Array("positions", "f32", element=(3,), over="liquid"),
    Array("velocities", "f32", element=(3,), over="liquid"),
    Array("vertex_positions", "f32", per_item, (3,), "vertices"),
    Array("vertex_velocities", "f32", per_item, (3,), "vertices"))
