"""Taichi ndarrays from their declarations (solver/declarations.py): no array without one."""

import taichi as ti

from simcore.solver.declarations import Array, Arrays
from simcore.solver.launch import CellArray, element_ndarray
from simcore.solver.reductions import ACC

TAICHI_TYPES = {"f32": ti.f32, "f64": ti.f64, "i32": ti.i32, "i8": ti.i8, "u8": ti.u8, "acc": ACC}


def new_array(array: Array, size=None):
    """The ndarray of ``array`` at ``size`` (a CellArray for a grid array), or the list of
    them when its shape is one per axis or per level."""
    shapes = array.shapes(size)
    if isinstance(shapes, list):
        return [_new(array, s) for s in shapes]
    return _new(array, shapes)


def _new(array: Array, shape):
    dtype = TAICHI_TYPES[array.dtype]
    if array.cells:
        return CellArray(dtype, shape, array.element)
    return element_ndarray(dtype, array.element, shape)


def allocate(arrays: Arrays, **sizes) -> dict:
    """Every array of ``arrays`` at ``sizes`` (one per ``over`` they use), by name."""
    return {name: new_array(a, sizes[a.over] if a.over else None) for name, a in arrays.items()}
