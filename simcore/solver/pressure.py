"""Free-surface pressure projection solved with multigrid-preconditioned CG (MGPCG).

The projection of paper Eq. 1 (Algorithm 1, line 4) for the kinematic pressure
``s = p dt / (rho dx)``, and the screened Poisson problems of implicit diffusion (``diffuse``:
the dust cloud's Eq. 14, moisture's Eq. 20), preconditioned by one multigrid V-cycle
(McAdams et al. 2010). docs/pressure.md explains the system, the V-cycle and how the loops
follow the fluid; docs/benchmarks.md measures them.
"""

import math

import numpy as np
import taichi as ti

from simcore.solver.allocation import allocate
from simcore.solver.declarations import PRESSURE, multigrid_levels
from simcore.solver.device import run_serially
from simcore.solver.launch import Cells, Layout, cells, kernel, views
from simcore.solver.reductions import ACC, fixed_order_total
from simcore.solver.state import AIR, FLUID, NEIGHBOURS, SOLID, Box, array, box_cells, face_column

SELF_FLUID = 1 << 16  # stencil word flag: the cell itself is fluid

# The solve's arrays (PressureSolver) in two argument packs: ``SOLVER``, level 0's and CG's
# (every launch of the solve takes it), and ``COARSE``, the coarse levels' up to MAX_LEVELS
# (only the V-cycle takes it: each ndarray of a launch costs 1.6 us on the 2-core reference
# VM). A level's arrays are members ``info1``, ``span1``, ``r1``, ``z1``, ...; in a kernel
# ``level(solver, coarse, l)`` gives them. The levels below a grid's depth hold tiny
# placeholders that no kernel reads. The labels travel in no pack: level 0's is the caller's
# (the grid's), given to each solve, and the coarse ones are read only by the per-level
# kernels of ``_levels``, which take them one by one.
MAX_LEVELS = 8  # the depth of a grid of 1024 cells a side, scene.RESOLUTION_RANGE's largest
LEVEL_MEMBERS = ("info", "span", "r", "z")
CELLS = Cells(ti.f32)
LABELS = Cells(ti.i8)
WORDS = Cells(ti.i32)  # stencil words (_stencil_info)
SPAN = ti.types.vector(2, ti.i32)  # a column's fluid k range [lo, hi)
SPANS = Cells(SPAN, 2)
PAIR = ti.types.vector(2, ACC)  # two sums at once: |b|^2 and |r|^2, or r.z and d.q
LEVEL_TYPES = {"info": WORDS, "span": SPANS, "r": CELLS, "z": CELLS}
SOLVER = Layout(info0=WORDS, span0=SPANS, r0=CELLS, z0=CELLS, d=CELLS, q=CELLS, b=CELLS,
                columns=Cells(PAIR, 2), rows=array(dtype=PAIR, ndim=1),
                level_box=array(dtype=Box, ndim=1))
COARSE = Layout(**{f"{name}{l}": LEVEL_TYPES[name] for l in range(1, MAX_LEVELS) for name in LEVEL_MEMBERS})


def level(solver, coarse, l: int) -> tuple:
    """Inside a kernel, with ``ti.static``: level ``l``'s (info, span, r, z), from the
    ``SOLVER`` pack for level 0 and from the ``COARSE`` one for the others."""
    pack = solver if l == 0 else coarse
    return tuple(getattr(pack, f"{name}{l}") for name in LEVEL_MEMBERS)


@ti.func
def label_at(label: ti.template(), I) -> ti.i8:
    """Cell label, with everything outside the grid a solid wall."""
    result = ti.cast(SOLID, ti.i8)
    if 0 <= I[0] < label.shape[0] and 0 <= I[1] < label.shape[1] and 0 <= I[2] < label.shape[2]:
        result = label[I]
    return result


@ti.func
def is_fluid(info: ti.template(), I) -> bool:
    return (info[I] & SELF_FLUID) != 0


@ti.func
def stencil(info: ti.template(), x: ti.template(), I):
    """Diagonal (non-solid neighbours) and the sum of x over the fluid neighbours of cell I,
    from the cell's precomputed stencil word (no label reads, no bounds checks)."""
    code = info[I]
    nsum = 0.0
    for k in ti.static(range(6)):
        if code & (1 << k):
            nsum += x[I + ti.Vector(NEIGHBOURS[k])]
    return ti.cast((code >> 8) & 7, ti.f32), nsum


@ti.func
def column(span: ti.template(), i, j):
    """The k range [lo, hi) of column (i, j) that holds its fluid cells (_stencil_info)."""
    lohi = span[i, j]
    return lohi[0], lohi[1]


@kernel
def _stencil_info(label: cells(ti.i8), info: cells(ti.i32), span: cells(SPAN, 2),
                  box: Box, serial: ti.template()):
    """Per cell: bit k = neighbour k is fluid, bits 8-10 = non-solid neighbours, SELF_FLUID.
    Per column: ``span`` = [lowest, highest + 1) of its SELF_FLUID cells (empty: lo = hi)."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        lo, hi = box[5], box[2]
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            code = 0
            if label[I] == FLUID:
                diag = 0
                for q in ti.static(range(6)):
                    lab = label_at(label, I + ti.Vector(NEIGHBOURS[q]))
                    if lab == FLUID:
                        code |= 1 << q
                    if lab != SOLID:
                        diag += 1
                if diag > 0:  # a fluid cell walled in on all six sides has no unknown
                    code |= (diag << 8) | SELF_FLUID
                    lo = ti.min(lo, k)
                    hi = k + 1
                else:
                    code = 0
            info[I] = code
        span[i, j] = ti.Vector([ti.min(lo, hi), hi])


class PressureSolver:
    def __init__(self, shape: tuple[int, int, int], tolerance: float, max_iterations: int = 400,
                 pre_smooth: int = 2, post_smooth: int = 2, bottom_smooth: int = 16):
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.pre_smooth, self.post_smooth, self.bottom_smooth = pre_smooth, post_smooth, bottom_smooth
        shapes = multigrid_levels(shape)
        if len(shapes) > MAX_LEVELS:
            raise ValueError(f"a grid of {tuple(shape)} cells needs {len(shapes)} multigrid levels; "
                             f"the solver has at most {MAX_LEVELS} (pressure.MAX_LEVELS)")
        self.shapes = shapes
        vars(self).update(allocate(PRESSURE, levels=shapes))
        self.label = [None, *self.label]  # level 0 is the grid's own labels (set in project)
        self.shift = 0.0  # of the solve in progress
        self.serial_levels = (False,) * len(shapes)
        self.boxes = []
        self.last_residual = 0.0
        self.pack = SOLVER.pack(info0=self.info[0], span0=self.span[0], r0=self.r[0], z0=self.z[0], d=self.d,
                                q=self.q, b=self.b, columns=self.columns, rows=self.rows,
                                level_box=self.level_box)
        # The levels below the depth: one placeholder array of each kind.
        unused = {name: getattr(self, f"placeholder_{name}") for name in LEVEL_MEMBERS}
        self.coarse = COARSE.pack(**{f"{name}{l}": getattr(self, name)[l] if l < len(shapes) else unused[name]
                                     for l in range(1, MAX_LEVELS) for name in LEVEL_MEMBERS})

    def project(self, u, label, box, s=None, tolerance: float | None = None, shift: float = 0.0,
                source=None, same_labels: bool = False) -> int:
        """Make the face velocities ``u`` (the three axes' arrays, e.g. a MacGrid's ``u``) of
        the cells labelled ``label`` divergence-free; return the CG iterations.

        ``box`` (lo xyz, hi xyz) must hold every fluid cell with at least one cell of margin.
        ``s`` is the solution array, kept as the next solve's warm start (``self.s`` unless
        given: a second kind of solve keeps its own). ``tolerance`` overrides the relative
        residual the solve stops at. A small ``shift`` regularises a problem that may hold
        regions with no free surface (the air's sealed pockets): their constant pressure mode
        is then finite, and its gradient, which is all the velocities see, is still zero.
        ``source`` (density.DensityCorrection) adds a divergence source to the right-hand side:
        then ``sum_a (u_a[i + e_a] - u_a[i])`` becomes the source's value rather than zero.
        ``same_labels``: ``label`` and ``box`` are the last solve's, unchanged since, so its
        multigrid hierarchy serves again."""
        s = self.s if s is None else s
        if not (same_labels and self.label[0] is label and self.boxes and self.boxes[0] == tuple(box)):
            self._levels(label, box)
        b0, serial = self.boxes[0], self.serial_levels[0]
        _negative_divergence(*u, self.info[0], self.span[0], self.b, b0, serial)
        if source is not None:
            source.add_to(self.b, self.info[0], self.span[0], b0, serial)
        iterations = self._solve(s, shift, self.tolerance if tolerance is None else tolerance)
        _subtract_gradient(*u, label, s, self.span[0], b0, serial)
        return iterations

    def diffuse(self, values, label, shift: float, box) -> int:
        """One backward-Euler diffusion step of the cell array ``values``, in place:
        ``(I - lambda dt laplacian) x = x_old``, scaled by ``shift = dx^2 / (lambda dt)``.
        The FLUID cells of ``label`` are the unknowns; all others are walls (zero flux), so
        the sum of ``values`` is kept up to the solver's tolerance. Returns the CG iterations."""
        self._levels(label, box)
        b0, serial = self.boxes[0], self.serial_levels[0]
        _copy(values, self.x, self.span[0], b0, serial)
        _scaled(values, self.b, shift, self.info[0], b0, serial)
        iterations = self._solve(self.x, shift, self.tolerance)
        _copy_fluid(self.x, values, self.info[0], self.span[0], b0, serial)  # the walls keep what they hold
        return iterations

    def _levels(self, label, box) -> None:
        """The multigrid hierarchy of ``label`` over ``box``: coarse labels and stencil words."""
        self.label[0] = label
        self.boxes = [tuple(box)]
        for l in range(1, len(self.shapes)):
            lo, hi = self.boxes[-1][:3], self.boxes[-1][3:]
            self.boxes.append(tuple(max(v // 2 - 1, 0) for v in lo) +
                              tuple(min((v - 1) // 2 + 2, m) for v, m in zip(hi, self.shapes[l])))
            # Over the whole coarse grid (it is small): its cells outside the box are read as
            # neighbours one level down, so they must not keep labels from earlier solves.
            whole = (0, 0, 0) + self.shapes[l]
            _coarsen_labels(self.label[l - 1], self.label[l], whole, self._serial(whole))
        for l, level_box in enumerate(self.boxes):
            _stencil_info(self.label[l], self.info[l], self.span[l], level_box, self._serial(level_box))
        self.level_box.from_numpy(np.array(self.boxes, np.int32))
        self.serial_levels = tuple(self._serial(b) for b in self.boxes)

    def _solve(self, s, shift: float, tolerance: float) -> int:
        """CG on ``(shift + A) s = b`` (``self.b``), preconditioned by one V-cycle, from the
        warm start ``s``; returns the iterations. Two launches a CG iteration whatever the
        depth (``_precondition``, ``_cg_step``)."""
        self.shift = float(shift)
        serial = self.serial_levels
        b_norm2, r_norm2 = self._start(s, self.shift, serial)
        target = (tolerance**2) * b_norm2
        iterations = 0
        if b_norm2 > 0.0 and r_norm2 > target:
            rz, dq = self._precondition(0.0, self.shift, serial)
            while iterations < self.max_iterations:
                iterations += 1
                r_norm2 = self._cg_step(s, rz / max(dq, 1e-300), self.shift, serial)
                if not math.isfinite(r_norm2):  # a broken system: leave nothing non-finite behind
                    _scaled(s, s, 0.0, self.info[0], self.boxes[0], serial[0])
                    break
                if r_norm2 <= target:
                    break
                rz, dq = self._precondition(rz, self.shift, serial)
        self.last_residual = math.sqrt(r_norm2 / b_norm2) if b_norm2 > 0.0 else 0.0  # inf or nan when broken
        return iterations

    def _serial(self, box) -> bool:
        """Run a box's loops on one thread (device.run_serially)?"""
        return run_serially(box_cells(box))

    # One launch each of the module's kernels of the same names, on this solver's arrays;
    # ``serial`` holds one entry a level (serial_levels).
    def _start(self, s, shift: float, serial) -> tuple[float, float]:
        return _start(self, s, shift, serial[0])

    def _cg_step(self, s, alpha: float, shift: float, serial) -> float:
        return _cg_step(self, s, alpha, shift, serial[0])

    def _precondition(self, rz_old: float, shift: float, serial) -> tuple[float, float]:
        return _precondition(self, self.coarse, rz_old, shift, tuple(serial), self.pre_smooth,
                             self.post_smooth, self.bottom_smooth)


@kernel
def _start(solver: SOLVER.type, s: cells(ti.f32), shift: ti.f32,
           serial: ti.template()) -> ti.types.vector(2, ACC):
    """r = b - (shift + A) s and the first V-cycle's first half sweep; (|b|^2, |r|^2)."""
    return residual(solver.info0, solver.span0, solver.b, s, solver.r0, solver.z0, solver.columns, solver.rows,
                    shift, solver.level_box[0], serial)


@kernel
def _cg_step(solver: SOLVER.type, s: cells(ti.f32), alpha: ACC, shift: ti.f32, serial: ti.template()) -> ACC:
    """s += alpha d, r -= alpha q and the next V-cycle's first half sweep; |r|^2."""
    return cg_update(solver.info0, solver.span0, s, solver.r0, solver.z0, solver.d, solver.q, alpha, shift,
                     solver.columns, solver.rows, solver.level_box[0], serial)


@kernel(cfg_optimization=False)
def _precondition(solver: SOLVER.type, coarse: COARSE.type, rz_old: ACC, shift: ti.f32, serial: ti.template(),
                  pre_smooth: ti.template(), post_smooth: ti.template(),
                  bottom_smooth: ti.template()) -> ti.types.vector(2, ACC):
    """z = M^-1 r by one symmetric V-cycle (McAdams et al. 2010), then CG's next search
    direction d = z + (r.z / rz_old) d (d = z when ``rz_old`` is 0) and q = (shift + A) d;
    returns (r . z, d . q). Level 0's first half sweep is already done (``_start``,
    ``_cg_step``). On the way down and up each coarser level's shift is 4x the finer one's
    (coarse cells are 2x wider). ``serial`` holds one entry a level: its length is the depth."""
    top = ti.static(len(serial) - 1)
    box = ti.static(solver.level_box)
    for l in ti.static(range(top)):
        info, span, r, z = ti.static(level(solver, coarse, l))
        info_coarse, span_coarse, r_coarse, z_coarse = ti.static(level(solver, coarse, l + 1))
        down_level(info, span, r, z, info_coarse, span_coarse, r_coarse, box[l], box[l + 1], pre_smooth,
                   shift * ti.static(4.0**l), ti.static(serial[l]), ti.static(l == 0))
    info_top, span_top, r_top, z_top = ti.static(level(solver, coarse, top))
    bottom_level(info_top, r_top, z_top, box[top], bottom_smooth, shift * ti.static(4.0**top))
    for l in ti.static(range(top - 1, 0, -1)):
        info, span, r, z = ti.static(level(solver, coarse, l))
        info_coarse, span_coarse, r_coarse, z_coarse = ti.static(level(solver, coarse, l + 1))
        prolongate_and_smooth(info, span, r, z, info_coarse, z_coarse, box[l], ti.static(2 * post_smooth),
                              shift * ti.static(4.0**l), ti.static(serial[l]))
    info_1, span_1, r_1, z_1 = ti.static(level(solver, coarse, 1))
    return up_direction(solver.info0, solver.span0, solver.r0, solver.z0, info_1, z_1, solver.d, solver.q,
                        box[0], post_smooth, shift, rz_old, solver.columns, solver.rows, serial[0])


# Each kernel loops over a box of cells: (i, j) in parallel, k serially (contiguous in memory).
@kernel
def _coarsen_labels(fine: cells(ti.i8), coarse: cells(ti.i8), box: Box, serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            has_air, has_fluid = 0, 0
            for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
                J = 2 * I + ti.Vector([di, dj, dk])
                if J[0] < fine.shape[0] and J[1] < fine.shape[1] and J[2] < fine.shape[2]:
                    if fine[J] == AIR:
                        has_air = 1
                    elif fine[J] == FLUID:
                        has_fluid = 1
            coarse[I] = AIR if has_air else (FLUID if has_fluid else SOLID)


@kernel
def _negative_divergence(u0: cells(ti.f32), u1: cells(ti.f32), u2: cells(ti.f32), info: cells(ti.i32),
                         span: cells(SPAN, 2), b: cells(ti.f32), box: Box,
                         serial: ti.template()):
    """b = -div u on the fluid cells (the projection's right-hand side); u0, u1, u2: the
    axes' face velocities."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        lo, hi = column(span, i, j)
        for k in range(lo, hi):
            I = ti.Vector([i, j, k])
            div = 0.0
            if is_fluid(info, I):
                for a in ti.static(range(3)):
                    u = ti.static(views(u0, u1, u2)[a])
                    div += u[I + ti.Vector.unit(3, a, ti.i32)] - u[I]
            b[I] = -div


@kernel
def _scaled(x: cells(ti.f32), b: cells(ti.f32), c: ti.f32, info: cells(ti.i32), box: Box, serial: ti.template()):
    """b = c x on the fluid cells (implicit diffusion's right-hand side), 0 elsewhere."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            b[I] = c * x[I] if is_fluid(info, I) else 0.0


@kernel
def _copy_fluid(src: cells(ti.f32), dst: cells(ti.f32), info: cells(ti.i32), span: cells(SPAN, 2), box: Box,
                serial: ti.template()):
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        lo, hi = column(span, i, j)
        for k in range(lo, hi):
            I = ti.Vector([i, j, k])
            if is_fluid(info, I):
                dst[I] = src[I]


@ti.func
def first_half_sweep(info: ti.template(), r: ti.template(), z: ti.template(), I, shift):
    """The V-cycle's first half sweep at cell I (of a column's span), from z = 0: red fluid
    cells z = r / diag (their neighbours are still 0), every other cell 0."""
    z[I] = 0.0
    if (I[0] + I[1] + I[2]) % 2 == 0 and is_fluid(info, I):
        z[I] = r[I] / (ti.cast((info[I] >> 8) & 7, ti.f32) + shift)


@ti.func
def residual(info: ti.template(), span: ti.template(), b: ti.template(), s: ti.template(), r: ti.template(),
             z: ti.template(), columns: ti.template(), rows: ti.template(), shift, box, serial: ti.template()):
    """r = b - (shift + A) s on fluid cells, and the V-cycle's first half sweep of r into z;
    returns (|b|^2, |r|^2). Zeroes s elsewhere."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        for k in range(box[2], box[5]):
            I = ti.Vector([i, j, k])
            if not is_fluid(info, I):
                s[I] = 0.0
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        b2, r2 = ACC(0.0), ACC(0.0)  # per column, then summed in a fixed order
        lo, hi = column(span, i, j)
        for k in range(lo, hi):
            I = ti.Vector([i, j, k])
            if is_fluid(info, I):
                diag, nsum = stencil(info, s, I)
                res = b[I] - ((diag + shift) * s[I] - nsum)
                r[I] = res
                b2 += ti.cast(b[I], ACC) * ti.cast(b[I], ACC)
                r2 += ti.cast(res, ACC) * ti.cast(res, ACC)
            first_half_sweep(info, r, z, I, shift)
        columns[i, j] = ti.Vector([b2, r2], ACC)
    return fixed_order_total(columns, rows, box, serial)


@ti.func
def relax(info: ti.template(), r: ti.template(), z: ti.template(), I, shift):
    """Gauss-Seidel update of one fluid cell: z_i = (r_i + sum of fluid neighbours' z) / diag."""
    diag, nsum = stencil(info, z, I)
    z[I] = (r[I] + nsum) / (diag + shift)


@ti.func
def relax_column(info: ti.template(), span: ti.template(), r: ti.template(), z: ti.template(), i, j, parity,
                 shift):
    """Column (i, j)'s part of a red-black Gauss-Seidel half sweep: its fluid cells with
    (i + j + k) % 2 == parity."""
    lo, hi = column(span, i, j)
    k0 = lo + (i + j + lo + parity) % 2
    for h in range((hi - k0 + 1) // 2):
        I = ti.Vector([i, j, k0 + 2 * h])
        if is_fluid(info, I):
            relax(info, r, z, I, shift)


@ti.func
def smooth(info: ti.template(), span: ti.template(), r: ti.template(), z: ti.template(), box,
           first: ti.template(), count: ti.template(), shift, serial: ti.template()):
    """``count`` red-black Gauss-Seidel half sweeps, of parities first, first + 1, ... (mod 2).
    In parallel, one loop a half sweep. Serially, one wavefront over the i planes, half sweep
    s running s planes behind the first: when it reaches plane i, planes i - 1 .. i + 1 hold
    half sweep s - 1's values and none yet s + 1's, so the result is the plain sequence's to
    the bit, while a plane's cells stay in cache through every half sweep (3 half sweeps of
    the bench's level 0: 0.37 against 0.46 ms)."""
    if ti.static(serial and count > 1):
        ti.loop_config(serialize=True)
        for t in range(box[0], box[3] + count - 1):
            for s in range(count):  # a loop, not unrolled: a third of the code to compile
                if box[0] <= t - s < box[3]:
                    for j in range(box[1], box[4]):
                        relax_column(info, span, r, z, t - s, j, (first + s) % 2, shift)
    else:
        for s in ti.static(range(count)):
            ti.loop_config(serialize=serial)
            for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
                relax_column(info, span, r, z, i, j, (first + s) % 2, shift)


@ti.func
def in_box(I, box) -> bool:
    return box[0] <= I[0] < box[3] and box[1] <= I[1] < box[4] and box[2] <= I[2] < box[5]


@ti.func
def down_level(info: ti.template(), span: ti.template(), r: ti.template(), z: ti.template(),
               info_coarse: ti.template(), span_coarse: ti.template(), r_coarse: ti.template(),
               box, box_coarse, sweeps: ti.template(), shift, serial: ti.template(), started: ti.template()):
    """Pre-smooth from z = 0 (red then black), then restrict the residual, r_H = 0.5 sum r_h,
    gathered per fluid coarse cell (no atomics, no clearing pass). The last half sweep (black)
    left every black cell's residual at zero (its update solves its own row, and its red
    neighbours have not moved since), so only the red children are summed. ``started``: the
    caller has run the first (red) half sweep (first_half_sweep) with its own loop."""
    if ti.static(not started):
        ti.loop_config(serialize=serial)
        for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
            lo, hi = column(span, i, j)
            for k in range(lo, hi):
                first_half_sweep(info, r, z, ti.Vector([i, j, k]), shift)
    smooth(info, span, r, z, box, 1, ti.static(2 * sweeps - 1), shift, serial)
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box_coarse[0], box_coarse[3]), (box_coarse[1], box_coarse[4])):
        lo, hi = column(span_coarse, i, j)
        for k in range(lo, hi):
            C = ti.Vector([i, j, k])
            res = 0.0
            for di, dj, dk in ti.static(ti.ndrange(2, 2, 2)):
                I = 2 * C + ti.Vector([di, dj, dk])
                if ti.static((di + dj + dk) % 2 == 0) and in_box(I, box):  # red: 2 C is red
                    if is_fluid(info, I):
                        diag, nsum = stencil(info, z, I)
                        res += r[I] - ((diag + shift) * z[I] - nsum)
            if is_fluid(info_coarse, C):
                r_coarse[C] = 0.5 * res


@ti.func
def bottom_level(info: ti.template(), r: ti.template(), z: ti.template(), box, sweeps: ti.template(), shift):
    """Coarsest level: symmetric red-black Gauss-Seidel sweeps from z = 0 (serial; tiny)."""
    ti.loop_config(serialize=True)
    for it in range(2 * sweeps + 1):
        for i, j, k in ti.ndrange((box[0], box[3]), (box[1], box[4]), (box[2], box[5])):
            I = ti.Vector([i, j, k])
            if it == 0:
                z[I] = 0.0
            elif is_fluid(info, I):
                colour = (it - 1) % 2 if it <= sweeps else it % 2  # red-black, then black-red
                if (i + j + k) % 2 == colour:
                    relax(info, r, z, I, shift)


@ti.func
def prolongate_and_smooth(info: ti.template(), span: ti.template(), r: ti.template(), z: ti.template(),
                          info_coarse: ti.template(), z_coarse: ti.template(), box, half_sweeps: ti.template(),
                          shift, serial: ti.template()):
    """Prolongate (z += z_H from a fluid coarse cell; an air one holds 0) and post-smooth:
    ``half_sweeps`` half sweeps, black first. Only the red cells take the correction: the
    black half sweep that follows overwrites every black cell without reading it."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        lo, hi = column(span, i, j)
        k0 = lo + (i + j + lo) % 2
        for h in range((hi - k0 + 1) // 2):
            I = ti.Vector([i, j, k0 + 2 * h])
            if is_fluid(info, I) and is_fluid(info_coarse, I // 2):
                z[I] += z_coarse[I // 2]
    smooth(info, span, r, z, box, 1, half_sweeps, shift, serial)


@ti.func
def up_direction(info: ti.template(), span: ti.template(), r: ti.template(), z: ti.template(),
                 info_coarse: ti.template(), z_coarse: ti.template(), d: ti.template(), q: ti.template(),
                 box, sweeps: ti.template(), shift, rz_old, columns: ti.template(), rows: ti.template(),
                 serial: ti.template()):
    """Level 0 of the V-cycle's way up, then CG's direction: returns (r . z, d . q) with
    d = z + (r . z / rz_old) d (z when rz_old is 0) and q = (shift + A) d. r . z is summed in
    the last (red) half sweep: it writes red cells and reads black ones, which no longer
    change."""
    prolongate_and_smooth(info, span, r, z, info_coarse, z_coarse, box, ti.static(2 * sweeps - 1), shift, serial)
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        rz = ACC(0.0)
        lo, hi = column(span, i, j)
        for k in range(lo, hi):
            I = ti.Vector([i, j, k])
            if is_fluid(info, I):
                if (i + j + k) % 2 == 0:
                    relax(info, r, z, I, shift)
                rz += ti.cast(r[I], ACC) * ti.cast(z[I], ACC)
        columns[i, j] = ti.Vector([rz, 0.0], ACC)
    rz_new = fixed_order_total(columns, rows, box, serial)[0]
    beta = ti.cast(rz_new / rz_old if rz_old > 0.0 else 0.0, ti.f32)
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        lo, hi = column(span, i, j)
        for k in range(lo, hi):
            d[i, j, k] = z[i, j, k] + beta * d[i, j, k]
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        dq = ACC(0.0)
        lo, hi = column(span, i, j)
        for k in range(lo, hi):
            I = ti.Vector([i, j, k])
            if is_fluid(info, I):
                diag, nsum = stencil(info, d, I)
                q[I] = (diag + shift) * d[I] - nsum
                dq += ti.cast(d[I], ACC) * ti.cast(q[I], ACC)
        columns[i, j] = ti.Vector([dq, 0.0], ACC)
    return ti.Vector([rz_new, fixed_order_total(columns, rows, box, serial)[0]], ACC)


@ti.func
def cg_update(info: ti.template(), span: ti.template(), s: ti.template(), r: ti.template(), z: ti.template(),
              d: ti.template(), q: ti.template(), alpha, shift, columns: ti.template(), rows: ti.template(), box,
              serial: ti.template()):
    """s += alpha d; r -= alpha q, and the next V-cycle's first half sweep of r into z (wasted
    work only on the last iteration); returns |r|^2."""
    a = ti.cast(alpha, ti.f32)
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        r2 = ACC(0.0)
        lo, hi = column(span, i, j)
        for k in range(lo, hi):
            I = ti.Vector([i, j, k])
            if is_fluid(info, I):
                s[I] += a * d[I]
                rr = ti.cast(r[I] - a * q[I], ACC)
                r[I] = ti.cast(rr, ti.f32)
                r2 += rr * rr
            first_half_sweep(info, r, z, I, shift)
        columns[i, j] = ti.Vector([r2, 0.0], ACC)
    return fixed_order_total(columns, rows, box, serial)[0]


@kernel
def _copy(src: cells(ti.f32), dst: cells(ti.f32), span: cells(SPAN, 2), box: Box,
          serial: ti.template()):
    """dst = src over the columns' fluid spans."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3]), (box[1], box[4])):
        lo, hi = column(span, i, j)
        for k in range(lo, hi):
            dst[i, j, k] = src[i, j, k]


@ti.func
def span_in_box(span: ti.template(), box, i, j):
    """Column (i, j)'s fluid k range [lo, hi); empty (lo = hi) outside ``box``, where ``span``
    is not kept."""
    lo, hi = box[2], box[2]
    if box[0] <= i < box[3] and box[1] <= j < box[4]:
        lo, hi = column(span, i, j)
    return lo, hi


@ti.func
def span_union(lo, hi, lo2, hi2):
    """The smallest k range holding [lo, hi) and [lo2, hi2); an empty range adds nothing."""
    if hi2 > lo2:
        if hi > lo:
            lo, hi = ti.min(lo, lo2), ti.max(hi, hi2)
        else:
            lo, hi = lo2, hi2
    return lo, hi


@kernel
def _subtract_gradient(u0: cells(ti.f32), u1: cells(ti.f32), u2: cells(ti.f32), label: cells(ti.i8),
                       s: cells(ti.f32), span: cells(SPAN, 2), box: Box,
                       serial: ti.template()):
    """u_a -= s_i - s_{i - e_a} (u0, u1, u2: the axes' face velocities) on faces between two
    non-solid cells next to fluid. A face column visits only the k range of its two cells'
    fluid spans (the cell below a z face is in the same column, one k down)."""
    ti.loop_config(serialize=serial)
    for i, j in ti.ndrange((box[0], box[3] + 1), (box[1], box[4] + 1)):
        for a in ti.static(range(3)):
            u = ti.static(views(u0, u1, u2)[a])
            e = ti.Vector.unit(3, a, ti.i32)
            k_lo, k_hi = face_column(box, a, i, j)
            lo, hi = span_in_box(span, box, i, j)
            lo_below, hi_below = span_in_box(span, box, i - e[0], j - e[1])
            lo, hi = span_union(lo, hi, lo_below + e[2], hi_below + e[2])
            for k in range(ti.max(lo, k_lo), ti.min(hi, k_hi)):
                I = ti.Vector([i, j, k])
                lo_label = label_at(label, I - e)
                hi_label = label_at(label, I)
                if lo_label != SOLID and hi_label != SOLID and (lo_label == FLUID or hi_label == FLUID):
                    ds = 0.0
                    if hi_label == FLUID:
                        ds += s[I]
                    if lo_label == FLUID:
                        ds -= s[I - e]
                    u[I] -= ds
