"""Sums on the device in the widest float it has: the accumulators' type and their sums.

The rigid groups' moments (granular.py), the pressure solve's dot products and residuals
(pressure.py), the cloud's totals (dust.py) and the mass moved by the transitions
(transitions.py) accumulate in ``ACC``: float64 where the device has it, else float32
(device.device_f64: Metal, a Vulkan device without shaderFloat64, SIMCORE_DEVICE_F64=0).
The pressure solve's dot products, the cloud's totals and the rigid groups' moments are
blocked sums: each thread sums its column (or a column's run of one group's cells) in a local
accumulator, so an f32 total of N cells adds N / n_z partial sums of n_z terms each, and its
rounding error grows with those lengths, not with N (Higham, "Accuracy and Stability of
Numerical Algorithms", 2nd ed., sec. 4.2). The solve's and the cloud's column sums are then
added in a fixed order (``fixed_order_total``), so they repeat to the last bit; a group's
runs are added to it with one atomic each (in one order only in the deterministic mode,
which runs those loops on one thread), as are the transitions' tallies, one value a
particle. docs/backends.md gives the f32 path's measured accuracy, docs/reliability.md what
repeats.
"""

import taichi as ti

from simcore.solver.device import device_f64

F64 = device_f64()
ACC = ti.f64 if F64 else ti.f32  # the accumulators' float
ACC_NAME = "f64" if F64 else "f32"  # its name in solver/declarations.py's terms



@ti.func
def fixed_order_total(columns: ti.template(), rows: ti.template(), box, serial: ti.template()):
    """The sum of the column partials ``columns[i, j]`` over the box's columns, added in one
    order in every run: each row's partials in j order (a thread a row), then the rows' sums
    in i order (one thread). An atomic add per column would add them in the order the threads
    happen to finish, so a sum, and all that follows from it (CG's step lengths, a rigid
    group's motion), would differ in its last bits from run to run (docs/reliability.md,
    *Repeatable bakes*). Call it at a kernel's top level: its loops run after the loop that
    filled ``columns`` and before the next, within one launch."""
    ti.loop_config(serialize=serial)
    for i in range(box[0], box[3]):
        row = ti.zero(rows[i])
        for j in range(box[1], box[4]):
            row += columns[i, j]
        rows[i] = row
    total = ti.zero(rows[0])
    ti.loop_config(serialize=True)
    for i in range(box[0], box[3]):
        total += rows[i]
    return total
