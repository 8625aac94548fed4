"""Free-surface pressure projection solved with multigrid-preconditioned CG (MGPCG).

Projection (paper Eq. 1, Algorithm 1 line 4): find ``p`` so that
``u <- u - dt/rho grad p`` is divergence free in fluid cells, with ``p = 0`` in air
(free surface, Dirichlet) and no flux through solid faces (Neumann; their velocity is the
solid's, set by boundary.py). We solve for the kinematic pressure ``s = p dt / (rho dx)``,
which turns the system into the integer 7-point stencil

    sum_{n not solid} (s_i - s_n) = -sum_a (u_a[i + e_a] - u_a[i])        (A s = b)

and the update into ``u_a -= s_i - s_{i - e_a}``. The preconditioner is one multigrid
V-cycle (McAdams et al. 2010): coarse cells are air if any child is air, else fluid if any
child is fluid, else solid; symmetric red-black Gauss-Seidel smoothing; restriction
``0.5 * sum of children`` and piecewise-constant prolongation, so the V-cycle is symmetric
and CG stays valid. Dot products accumulate in float64. The previous solution warm-starts
the next solve.
"""

import math

import taichi as ti

from .state import AIR, FLUID, NEIGHBOURS, SOLID, MacGrid


@ti.func
def label_at(label: ti.template(), I) -> ti.i8:
    """Cell label, with everything outside the grid a solid wall."""
    result = ti.cast(SOLID, ti.i8)
    if 0 <= I[0] < label.shape[0] and 0 <= I[1] < label.shape[1] and 0 <= I[2] < label.shape[2]:
        result = label[I]
    return result


@ti.func
def stencil(label: ti.template(), x: ti.template(), I):
    """Diagonal (non-solid neighbours) and the sum of x over fluid neighbours of cell I."""
    diag = 0.0
    nsum = 0.0
    for k in ti.static(range(6)):
        J = I + ti.Vector(NEIGHBOURS[k])
        lab = label_at(label, J)
        if lab != SOLID:
            diag += 1.0
        if lab == FLUID:
            nsum += x[J]
    return diag, nsum


@ti.data_oriented
class PressureSolver:
    def __init__(self, shape: tuple[int, int, int], tolerance: float, max_iterations: int = 400,
                 pre_smooth: int = 2, post_smooth: int = 2, bottom_smooth: int = 32):
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.pre_smooth, self.post_smooth, self.bottom_smooth = pre_smooth, post_smooth, bottom_smooth
        shapes = [tuple(shape)]
        while max(shapes[-1]) > 8 and min(shapes[-1]) > 2:
            shapes.append(tuple(math.ceil(n / 2) for n in shapes[-1]))
        self.shapes = shapes
        self.label = [ti.field(ti.i8, shape=s) for s in shapes]
        self.r = [ti.field(ti.f32, shape=s) for s in shapes]
        self.z = [ti.field(ti.f32, shape=s) for s in shapes]
        self.s = ti.field(ti.f32, shape=shape)  # solution, kept between solves (warm start)
        self.d = ti.field(ti.f32, shape=shape)  # CG search direction
        self.q = ti.field(ti.f32, shape=shape)  # A d
        self.acc = ti.field(ti.f64, shape=2)  # float64 reduction accumulators
        self.last_iterations = 0
        self.last_residual = 0.0

    # -- the solve ---------------------------------------------------------------------
    def project(self, grid: MacGrid) -> int:
        """Make the face velocities of ``grid`` divergence-free; return the CG iterations."""
        _copy_labels(grid.label, self.label[0])
        for l in range(len(self.shapes) - 1):
            _coarsen_labels(self.label[l], self.label[l + 1])
        b_norm2 = _rhs_and_residual(grid, self.label[0], self.s, self.r[0], self.acc)
        iterations = 0
        r_norm2 = self._dot(self.r[0], self.r[0])
        if b_norm2 > 0.0 and r_norm2 > (self.tolerance**2) * b_norm2:
            self._v_cycle()
            _copy(self.z[0], self.d)
            rz = self._dot(self.r[0], self.z[0])
            while iterations < self.max_iterations:
                iterations += 1
                _apply_a(self.label[0], self.d, self.q)
                alpha = rz / max(self._dot(self.d, self.q), 1e-300)
                r_norm2 = _cg_update(self.label[0], self.s, self.r[0], self.d, self.q, alpha, self.acc)
                if r_norm2 <= (self.tolerance**2) * b_norm2:
                    break
                self._v_cycle()
                rz_new = self._dot(self.r[0], self.z[0])
                _cg_direction(self.z[0], self.d, rz_new / rz)
                rz = rz_new
        self.last_iterations = iterations
        self.last_residual = math.sqrt(r_norm2 / b_norm2) if b_norm2 > 0.0 else 0.0
        _subtract_gradient(grid, self.label[0], self.s)
        return iterations

    def _dot(self, a, b) -> float:
        return float(_dot(self.label[0], a, b, self.acc))

    def _v_cycle(self) -> None:
        """z[0] = M^-1 r[0]: one symmetric multigrid V-cycle."""
        top = len(self.shapes) - 1
        for l in range(top):
            self.z[l].fill(0.0)
            for _ in range(self.pre_smooth):
                _smooth(self.label[l], self.r[l], self.z[l], 0)
                _smooth(self.label[l], self.r[l], self.z[l], 1)
            self.r[l + 1].fill(0.0)
            _restrict(self.label[l], self.r[l], self.z[l], self.r[l + 1])
        self.z[top].fill(0.0)
        for _ in range(self.bottom_smooth):
            _smooth(self.label[top], self.r[top], self.z[top], 0)
            _smooth(self.label[top], self.r[top], self.z[top], 1)
        for l in reversed(range(top)):
            _prolongate(self.label[l], self.z[l + 1], self.z[l])
            for _ in range(self.post_smooth):
                _smooth(self.label[l], self.r[l], self.z[l], 1)
                _smooth(self.label[l], self.r[l], self.z[l], 0)


@ti.kernel
def _copy_labels(src: ti.template(), dst: ti.template()):
    for I in ti.grouped(src):
        dst[I] = src[I]


@ti.kernel
def _coarsen_labels(fine: ti.template(), coarse: ti.template()):
    for I in ti.grouped(coarse):
        has_air, has_fluid = 0, 0
        for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
            J = 2 * I + ti.Vector([di, dj, dk])
            if 0 <= J[0] < fine.shape[0] and 0 <= J[1] < fine.shape[1] and 0 <= J[2] < fine.shape[2]:
                if fine[J] == AIR:
                    has_air = 1
                elif fine[J] == FLUID:
                    has_fluid = 1
        coarse[I] = AIR if has_air else (FLUID if has_fluid else SOLID)


@ti.kernel
def _rhs_and_residual(grid: ti.template(), label: ti.template(), s: ti.template(),
                      r: ti.template(), acc: ti.template()) -> ti.f64:
    """r = b - A s with b = -div u (fluid cells); returns |b|^2. Zeroes s outside the fluid."""
    acc[0] = 0.0
    for I in ti.grouped(label):
        if label[I] != FLUID:
            s[I] = 0.0
    for I in ti.grouped(label):
        r[I] = 0.0
        if label[I] == FLUID:
            div = 0.0
            for a in ti.static(range(3)):
                e = ti.Vector.unit(3, a, ti.i32)
                div += grid.u[a][I + e] - grid.u[a][I]
            diag, nsum = stencil(label, s, I)
            r[I] = -div - (diag * s[I] - nsum)
            acc[0] += ti.cast(div, ti.f64) ** 2
    return acc[0]


@ti.kernel
def _apply_a(label: ti.template(), x: ti.template(), out: ti.template()):
    for I in ti.grouped(label):
        out[I] = 0.0
        if label[I] == FLUID:
            diag, nsum = stencil(label, x, I)
            out[I] = diag * x[I] - nsum


@ti.kernel
def _dot(label: ti.template(), a: ti.template(), b: ti.template(), acc: ti.template()) -> ti.f64:
    acc[1] = 0.0
    for I in ti.grouped(label):
        if label[I] == FLUID:
            acc[1] += ti.cast(a[I], ti.f64) * ti.cast(b[I], ti.f64)
    return acc[1]


@ti.kernel
def _cg_update(label: ti.template(), s: ti.template(), r: ti.template(), d: ti.template(),
               q: ti.template(), alpha: ti.f64, acc: ti.template()) -> ti.f64:
    """s += alpha d; r -= alpha q; returns |r|^2."""
    acc[0] = 0.0
    for I in ti.grouped(label):
        if label[I] == FLUID:
            s[I] += ti.cast(alpha * d[I], ti.f32)
            r[I] -= ti.cast(alpha * q[I], ti.f32)
            acc[0] += ti.cast(r[I], ti.f64) ** 2
    return acc[0]


@ti.kernel
def _cg_direction(z: ti.template(), d: ti.template(), beta: ti.f64):
    for I in ti.grouped(z):
        d[I] = z[I] + ti.cast(beta, ti.f32) * d[I]


@ti.kernel
def _copy(src: ti.template(), dst: ti.template()):
    for I in ti.grouped(src):
        dst[I] = src[I]


@ti.kernel
def _smooth(label: ti.template(), r: ti.template(), z: ti.template(), parity: ti.i32):
    """One red-black Gauss-Seidel half sweep on cells with (i + j + k) % 2 == parity."""
    for I in ti.grouped(label):
        if (I[0] + I[1] + I[2]) & 1 == parity and label[I] == FLUID:
            diag, nsum = stencil(label, z, I)
            if diag > 0.0:
                z[I] = (r[I] + nsum) / diag


@ti.kernel
def _restrict(label: ti.template(), r: ti.template(), z: ti.template(), r_coarse: ti.template()):
    for I in ti.grouped(label):
        if label[I] == FLUID:
            diag, nsum = stencil(label, z, I)
            r_coarse[I // 2] += 0.5 * (r[I] - (diag * z[I] - nsum))


@ti.kernel
def _prolongate(label: ti.template(), z_coarse: ti.template(), z: ti.template()):
    for I in ti.grouped(label):
        if label[I] == FLUID:
            z[I] += z_coarse[I // 2]


@ti.kernel
def _subtract_gradient(grid: ti.template(), label: ti.template(), s: ti.template()):
    """u_a -= s_i - s_{i - e_a} on faces between two non-solid cells next to fluid."""
    for a in ti.static(range(3)):
        for I in ti.grouped(grid.u[a]):
            e = ti.Vector.unit(3, a, ti.i32)
            lo = label_at(label, I - e)
            hi = label_at(label, I)
            if lo != SOLID and hi != SOLID and (lo == FLUID or hi == FLUID):
                ds = 0.0
                if hi == FLUID:
                    ds += s[I]
                if lo == FLUID:
                    ds -= s[I - e]
                grid.u[a][I] -= ds
