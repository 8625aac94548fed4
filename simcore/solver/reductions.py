"""Sums on the device in the widest float it has: the accumulators' type and their sums.

The rigid groups' moments (granular.py), the pressure solve's dot products and residuals
(pressure.py), the cloud's totals (dust.py) and the mass moved by the transitions
(transitions.py) accumulate in ``ACC``: float64 where the device has it, else float32
(device.device_f64: Metal, a Vulkan device without shaderFloat64, SIMCORE_DEVICE_F64=0).
The pressure solve's dot products and the rigid groups' moments are blocked sums: each
thread sums its column (or a column's run of one group's cells) in a local accumulator and
adds it to the total once, so an f32 total of N cells adds N / n_z partial sums of n_z terms
each, and its rounding error grows with those lengths, not with N (Higham, "Accuracy and
Stability of Numerical Algorithms", 2nd ed., sec. 4.2). The cloud's totals and the
transitions' tallies add one value a cell or particle (Taichi reduces them per thread or
per subgroup before the atomic add). docs/backends.md gives the f32 path's measured accuracy.
"""

import taichi as ti

from simcore.solver.device import device_f64

F64 = device_f64()
ACC = ti.f64 if F64 else ti.f32  # the accumulators' float
ACC_NAME = "f64" if F64 else "f32"  # its name in solver/declarations.py's terms

