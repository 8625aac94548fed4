"""The liquid surface (paper §4.3): a signed distance field (SDF) of the liquid particles on a
grid finer than the simulation grid, meshed by OpenVDB's level-set-to-mesh.

The SDF is Zhu & Bridson's (2005, "Animating sand as a fluid", §3.3) averaged-centre level set,
its support calibrated on still balls and clipped against the solids; the grid covers only the
particles' bounding box. docs/surface.md explains the SDF, the fine grid, the scatter and the
calibration.
"""

import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from simcore.io.liquid_mesh import LiquidMesh
from simcore.io.openvdb_shim import import_openvdb
from simcore.solver.allocation import new_array
from simcore.solver.boundary import corner_weight
from simcore.solver.declarations import SURFACE

__all__ = ["SUPPORT_PER_RADIUS", "LiquidMesh", "build_liquid_mesh"]

#: The kernel's support R in surface radii: 3.5 r, about 2.2 particle spacings (1.09 dx at 8
#: particles per cell). Calibrated on seeded still balls (docs/surface.md, "Calibration"): their
#: mesh volume is within 0.5% of the ball's at refinements 2..4 and 3% at refinement 1.
SUPPORT_PER_RADIUS = 3.5

#: Fine grid points beyond the support on every side, so that the grid's border is background.
MARGIN_POINTS = 2

vec3_array = ti.types.ndarray(dtype=ti.math.vec3, ndim=1)
vec3_grid = ti.types.ndarray(dtype=ti.math.vec3, ndim=3)
scalar_grid = ti.types.ndarray(dtype=ti.f32, ndim=3)


# -- kernels (coordinates relative to the fine grid's point 0, so point I is at I h) ------------
@ti.func
def _scatter_particle(x: ti.template(), v: ti.template(), with_velocity: ti.template(), p, h, support,
                      weight: ti.template(), offset: ti.template(), momentum: ti.template()):
    """Zhu & Bridson's kernel sums: particle p adds, at each grid point g within R of it,
    weight[g] += k_p, offset[g] += k_p (x_p - x_g) and (with velocity) momentum[g] += k_p v_p,
    k_p = max(0, 1 - |x_p - x_g|^2 / R^2)^3. Plain read-modify-writes: the caller guarantees
    that no other thread touches these points."""
    reach = support / h
    g = x[p] / h
    for i, j in ti.ndrange((ti.cast(ti.ceil(g[0] - reach), ti.i32), ti.cast(ti.floor(g[0] + reach), ti.i32) + 1),
                           (ti.cast(ti.ceil(g[1] - reach), ti.i32), ti.cast(ti.floor(g[1] + reach), ti.i32) + 1)):
        chord2 = reach * reach - (g[0] - i) ** 2 - (g[1] - j) ** 2  # the row of points within R
        if chord2 > 0.0:
            chord = ti.sqrt(chord2)
            for k in range(ti.cast(ti.ceil(g[2] - chord), ti.i32), ti.cast(ti.floor(g[2] + chord), ti.i32) + 1):
                d = x[p] - ti.Vector([i, j, k], ti.f32) * h
                w = ti.max(1.0 - d.norm_sqr() / (support * support), 0.0) ** 3
                weight[i, j, k] = weight[i, j, k] + w
                offset[i, j, k] = offset[i, j, k] + w * d
                if ti.static(with_velocity):
                    momentum[i, j, k] = momentum[i, j, k] + w * v[p]


@ti.kernel
def _scatter_colour(x: vec3_array, v: vec3_array, with_velocity: ti.template(), h: ti.f32, support: ti.f32,
                    start: ti.types.ndarray(dtype=ti.i32, ndim=1), blocks: ti.types.vector(3, ti.i32),
                    colour: ti.types.vector(3, ti.i32), weight: scalar_grid, offset: vec3_grid,
                    momentum: vec3_grid):
    """Scatter the particles of every block B with B % 2 == colour, one thread a block; the
    particles of flat block b are x[start[b] : start[b + 1]]. Blocks are wider than 2 R, so two
    blocks of one colour never reach the same grid point: no atomics, and the sums are
    deterministic."""
    for i, j, k in ti.ndrange((blocks[0] + 1 - colour[0]) // 2, (blocks[1] + 1 - colour[1]) // 2,
                              (blocks[2] + 1 - colour[2]) // 2):
        b = 2 * ti.Vector([i, j, k]) + colour
        flat = (b[0] * blocks[1] + b[1]) * blocks[2] + b[2]
        for p in range(start[flat], start[flat + 1]):
            _scatter_particle(x, v, with_velocity, p, h, support, weight, offset, momentum)


@ti.kernel
def _form_level_set(weight: scalar_grid, offset: vec3_grid, radius: ti.f32, band: ti.f32, phi: scalar_grid):
    """phi = |x - xbar| - r = |sum k_i (x_i - x) / sum k_i| - r where a particle reaches,
    the background ``band`` elsewhere; capped at ``band``."""
    for I in ti.grouped(phi):
        value = band
        if weight[I] > 0.0:
            value = ti.min((offset[I] / weight[I]).norm() - radius, band)
        phi[I] = value


@ti.func
def _extrapolated_trilinear(values: ti.template(), g):
    """Trilinear interpolation of a 3-D array at fractional index g, extended linearly past its
    outer samples (exact for a plane, such as the distance to a domain wall)."""
    top = ti.Vector(values.shape, ti.i32) - 1
    base = ti.min(ti.max(ti.cast(ti.floor(g), ti.i32), 0), ti.max(top - 1, 0))
    f = g - base
    result = 0.0
    for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
        result += corner_weight(f, di, dj, dk) * values[ti.min(base + ti.Vector([di, dj, dk]), top)]
    return result


@ti.kernel
def _clip_to_solids(phi: scalar_grid, solid_phi: scalar_grid, h: ti.f32, cell0: ti.math.vec3, dx: ti.f32,
                    band: ti.f32):
    """phi = min(max(phi, -phi_solid), band), phi_solid interpolated from the cell centres
    (``cell0``: where solid_phi[0, 0, 0] is)."""
    for I in ti.grouped(phi):
        solid = _extrapolated_trilinear(solid_phi, (I * h - cell0) / dx)
        phi[I] = ti.min(ti.max(phi[I], -solid), band)


@ti.kernel
def _vertex_velocities(points: vec3_array, h: ti.f32, weight: scalar_grid, momentum: vec3_grid, out: vec3_array):
    """The kernel-weighted particle velocity at each vertex: trilinear(sum k_i v_i) /
    trilinear(sum k_i) over the fine grid (0 where no particle reaches)."""
    top = ti.Vector(weight.shape, ti.i32) - 1
    for p in range(points.shape[0]):
        g = points[p] / h
        base = ti.min(ti.max(ti.cast(ti.floor(g), ti.i32), 0), top - 1)
        f = ti.min(ti.max(g - base, 0.0), 1.0)
        total = 0.0
        carried = ti.Vector([0.0, 0.0, 0.0])
        for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
            w = corner_weight(f, di, dj, dk)
            J = base + ti.Vector([di, dj, dk])
            total += w * weight[J]
            carried += w * momentum[J]
        out[p] = carried / total if total > 0.0 else ti.Vector([0.0, 0.0, 0.0])


# -- the fine grid ------------------------------------------------------------------------------
@dataclass(frozen=True)
class FineGrid:
    """The block of the fine lattice the SDF lives on: points ``lo .. lo + shape - 1``."""

    lo: tuple[int, int, int]  # global lattice index of the block's first point
    shape: tuple[int, int, int]
    h: float
    domain_min: np.ndarray  # float64 (3,)

    @classmethod
    def around(cls, positions: np.ndarray, support: float, domain_min, h: float) -> "FineGrid":
        """The block holding every point within ``support`` of a particle, plus the margin."""
        domain_min = np.asarray(domain_min, np.float64)
        g_lo = (positions.min(axis=0) - domain_min) / h - 0.5
        g_hi = (positions.max(axis=0) - domain_min) / h - 0.5
        lo = np.floor(g_lo - support / h).astype(np.int64) - MARGIN_POINTS
        hi = np.ceil(g_hi + support / h).astype(np.int64) + MARGIN_POINTS
        return cls(tuple(int(i) for i in lo), tuple(int(n) for n in hi - lo + 1), h, domain_min)

    @property
    def origin(self) -> np.ndarray:
        """World position (float64) of the block's first point."""
        return self.domain_min + (np.asarray(self.lo) + 0.5) * self.h

    def local(self, world: np.ndarray) -> np.ndarray:
        """World points as float32 offsets from the block's first point (full precision near it)."""
        return (np.asarray(world, np.float64) - self.origin).astype(np.float32)

    def vdb_transform(self, vdb):
        """OpenVDB's index-to-world map: voxel I's centre at ``domain_min + (I + 0.5) h``."""
        transform = vdb.createLinearTransform(self.h)
        transform.postTranslate(tuple(float(o) + 0.5 * self.h for o in self.domain_min))
        return transform


# -- the mesh -----------------------------------------------------------------------------------
def build_liquid_mesh(positions, velocities, radius: float, domain_min, dx: float, shape,
                      solid_phi=None, refinement: int = 2, adaptivity: float = 0.0) -> LiquidMesh:
    """The closed, outward-oriented surface mesh of the liquid particles.

    ``positions`` float32 (N, 3) (world, m); ``velocities`` (N, 3) or None (then the mesh has no
    velocities); ``radius`` the particles' surface radius (m); ``domain_min``, ``dx``, ``shape``
    the simulation grid (cell (i, j, k)'s centre at ``domain_min + (i + 0.5, j + 0.5, k + 0.5) dx``);
    ``solid_phi`` None or a float32 array of ``shape``: the signed distance to the solids (colliders
    and domain walls, negative inside) at the cell centres, which clips the liquid's SDF;
    ``refinement`` fine grid points per cell along an axis (1..4); ``adaptivity`` OpenVDB's
    mesh adaptivity (0..1). No particles give :meth:`LiquidMesh.empty`.
    """
    positions = np.asarray(positions, np.float32).reshape(-1, 3)
    with_velocity = velocities is not None
    _check_arguments(positions, velocities, radius, dx, shape, solid_phi, refinement, adaptivity)
    if not len(positions):
        return LiquidMesh.empty(with_velocity)
    h = float(dx) / int(refinement)
    support = SUPPORT_PER_RADIUS * float(radius)
    band = support  # above every phi a particle's support can give (R - r)
    grid = FineGrid.around(positions, support, domain_min, h)

    weight, offset, momentum = _kernel_sums(grid, positions, velocities, support)
    phi = new_array(SURFACE["phi"], grid.shape)
    _form_level_set(weight, offset, float(radius), band, phi)
    del offset
    if solid_phi is not None:
        _clip(phi, np.asarray(solid_phi, np.float32), grid, domain_min, float(dx), band)

    points, triangles = _mesh_level_set(phi.to_numpy(), grid, band, adaptivity)
    del phi
    if not with_velocity:
        return LiquidMesh(points, triangles, None)
    out = new_array(SURFACE["vertex_velocities"], len(points))
    if len(points):
        vertices = _vec3_ndarray(SURFACE["vertex_positions"], grid.local(points))
        _vertex_velocities(vertices, h, weight, momentum, out)
    return LiquidMesh(points, triangles, out.to_numpy()[:len(points)])


def _kernel_sums(grid: FineGrid, positions: np.ndarray, velocities, support: float):
    """The kernel sums (weight, offset, momentum: ``ti.ndarray``s over the fine block; momentum
    is a 1-point dummy without velocities), scattered block colour by block colour: the
    particles are binned into cubic blocks of more than 2 R, ordered by block (stable), and
    each of the 8 colours is one parallel pass."""
    with_velocity = velocities is not None
    local = grid.local(positions)
    size = math.ceil(2.0 * support / grid.h) + 1  # points along a block's edge
    blocks = -(-np.asarray(grid.shape) // size)
    block = (local / np.float32(size * grid.h)).astype(np.int64)
    flat = (block[:, 0] * blocks[1] + block[:, 1]) * blocks[2] + block[:, 2]
    order = np.argsort(flat, kind="stable")
    start = np.zeros(int(np.prod(blocks)) + 1, np.int32)
    np.cumsum(np.bincount(flat, minlength=len(start) - 1), out=start[1:])
    x = _vec3_ndarray(SURFACE["positions"], local[order])
    v = _vec3_ndarray(SURFACE["velocities"],
                      np.asarray(velocities, np.float32)[order] if with_velocity else np.zeros((1, 3)))
    starts = new_array(SURFACE["starts"], len(start))
    starts.from_numpy(start)
    weight = new_array(SURFACE["weight"], grid.shape)
    offset = new_array(SURFACE["offset"], grid.shape)
    momentum = new_array(SURFACE["momentum"], grid.shape if with_velocity else (1, 1, 1))
    for array in (weight, offset, momentum):
        array.fill(0.0)
    extent = ti.Vector([int(n) for n in blocks], ti.i32)
    for colour in np.ndindex(2, 2, 2):
        _scatter_colour(x, v, with_velocity, grid.h, support, starts, extent, ti.Vector(colour, ti.i32),
                        weight, offset, momentum)
    return weight, offset, momentum


def _clip(phi, solid_phi: np.ndarray, grid: FineGrid, domain_min, dx: float, band: float) -> None:
    """Clip by the solids, passing only the cells around the fine block (their linear extension
    past the slice is then used only past the domain's own walls)."""
    first = grid.origin
    last = first + (np.asarray(grid.shape) - 1) * grid.h
    cell_lo = np.floor((first - np.asarray(domain_min)) / dx - 0.5).astype(np.int64)
    cell_hi = np.floor((last - np.asarray(domain_min)) / dx - 0.5).astype(np.int64) + 1
    top = np.asarray(solid_phi.shape) - 1
    cell_lo = np.clip(cell_lo, 0, top)
    cell_hi = np.clip(cell_hi, cell_lo, top)
    block = np.ascontiguousarray(solid_phi[tuple(slice(a, b + 1) for a, b in zip(cell_lo, cell_hi))])
    solid = new_array(SURFACE["solid"], block.shape)
    solid.from_numpy(block)
    cell0 = grid.local(np.asarray(domain_min, np.float64) + (cell_lo + 0.5) * dx)
    _clip_to_solids(phi, solid, grid.h, ti.math.vec3(*cell0), dx, band)


def _mesh_level_set(phi: np.ndarray, grid: FineGrid, band: float, adaptivity: float):
    """OpenVDB's level-set-to-mesh of ``phi`` (its zero crossing); quads split in two and the
    faces reversed, as OpenVDB orders them clockwise seen from outside (inward normals)."""
    vdb = import_openvdb()
    level_set = vdb.FloatGrid(background=band)
    level_set.copyFromArray(phi, ijk=grid.lo, tolerance=0.0)
    level_set.gridClass = vdb.GridClass.LEVEL_SET
    level_set.transform = grid.vdb_transform(vdb)
    points, triangles, quads = level_set.convertToPolygons(isovalue=0.0, adaptivity=float(adaptivity))
    faces = np.concatenate([triangles.reshape(-1, 3), quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return np.asarray(points, np.float32).reshape(-1, 3), faces[:, ::-1].astype(np.int32)


def _vec3_ndarray(declaration, values: np.ndarray):
    array = new_array(declaration, len(values))
    array.from_numpy(np.ascontiguousarray(values, dtype=np.float32))
    return array


def _check_arguments(positions, velocities, radius, dx, shape, solid_phi, refinement, adaptivity) -> None:
    """ValueError, one line, for arguments :func:`build_liquid_mesh` cannot use."""
    if velocities is not None and np.shape(velocities) != positions.shape:
        raise ValueError(f"velocities must have the positions' shape {positions.shape}, "
                         f"got {np.shape(velocities)}")
    if not np.all(np.isfinite(positions)):
        raise ValueError("liquid particle positions must be finite")
    if not (math.isfinite(radius) and radius > 0 and math.isfinite(dx) and dx > 0):
        raise ValueError(f"radius and dx must be positive numbers (m); got {radius}, {dx}")
    if int(refinement) != refinement or not 1 <= refinement <= 4:
        raise ValueError(f"refinement must be an integer 1..4, got {refinement}")
    if not 0.0 <= adaptivity <= 1.0:
        raise ValueError(f"adaptivity must be in 0..1, got {adaptivity}")
    if solid_phi is not None and np.shape(solid_phi) != tuple(shape):
        raise ValueError(f"solid_phi must have the grid's shape {tuple(shape)}, got {np.shape(solid_phi)}")
