"""Kernels that compile once: state in argument packs of ndarrays, and a lean launch.

Every kernel takes its state as ndarrays grouped in argument packs (a :class:`Layout`), grid
arrays as flat ndarrays read through ``View``s whose shape (and the grid's ``dx`` and origin,
``Constant``s) are constants of the instance, so an instance depends on its template arguments
and the grid's shape only (``SIMCORE_KERNEL_SHAPES=runtime``: run-time values, read once into
locals at the start of each loop body, and one instance for every shape). ``kernel`` plans a
launch once per instance and set of packs; ``COMPILES`` counts the instances prepared.
docs/compilation.md explains the design and its costs.
"""

import ast
import contextlib
import inspect
import math
import os
import textwrap
import time
import weakref

import taichi as ti
from taichi.lang import impl, runtime_ops
from taichi.lang.argpack import ArgPack, ArgPackType, _IntermediateArgPack
from taichi.lang.matrix import MatrixType
from taichi.lang.util import cook_dtype
from taichi.types import ndarray_type, primitive_types
from taichi.types.utils import is_signed

from simcore.solver import taichi_front_end
from simcore.solver.device import is_cpu


class Cells:
    """A Layout member (or, through ``cells``, a kernel parameter) that is a grid array: an
    N-D array of cells or faces, stored as a flat (C-order) ndarray with its shape beside it.
    Inside a kernel it reads as the N-D array (``View``): ``a[I]``, ``a[i, j, k]``, ``a.shape``.
    (Taichi indexes an N-D ndarray by reloading its shape from the launch's argument buffer at
    every access, as it cannot tell that a store does not change it: stencil kernels ran 2-2.6x
    slower than on fields. A flat array indexed with the shape held as a number runs as fast as
    a field: docs/benchmarks.md, "Compile once"; with the shape in locals read once per loop
    body, about 1.5x slower: "Compile once, third pass".)"""

    def __init__(self, dtype, ndim: int = 3):
        self.dtype, self.ndim = dtype, ndim


class Constant:
    """A Layout member that is a number or vector fixed when the pack is made (the grid's dx
    and origin): a literal of the kernel instance, as a grid array's shape is (so that
    ``(x - origin) / dx`` folds and is not reloaded after every store), or under RUNTIME_SHAPES
    a value the pack carries, read once per loop body."""

    def __init__(self, dtype):
        self.dtype = dtype


def element_ndarray(dtype, element: tuple, n: int):
    """An ndarray of ``n`` elements of shape ``element``: () a scalar, (k,) a vector, (k, l) a
    matrix."""
    if len(element) == 1:
        return ti.Vector.ndarray(element[0], dtype, n)
    if len(element) == 2:
        return ti.Matrix.ndarray(element[0], element[1], dtype, n)
    return ti.ndarray(dtype, n)


class CellArray:
    """The host side of a grid array: a flat ndarray and its N-D shape, with the ndarray's
    own host methods in N-D (``to_numpy``, ``from_numpy``, ``fill``, ``shape``)."""

    def __init__(self, dtype, shape, element: tuple = ()):
        self.shape = tuple(int(n) for n in shape)
        self.element = tuple(element)
        self.dtype = dtype
        self.arr = element_ndarray(dtype, self.element, math.prod(self.shape))
        self._packs = {}

    def to_numpy(self):
        return self.arr.to_numpy().reshape(*self.shape, *self.element)

    def from_numpy(self, values) -> None:
        import numpy as np

        self.arr.from_numpy(np.ascontiguousarray(values).reshape(-1, *self.element))

    def fill(self, value) -> None:
        self.arr.fill(value)

    def pack_for(self, pack_type: "_ViewsType") -> ArgPack:
        """This array as the argument pack of a ``cells`` parameter (kept per parameter)."""
        pack = self._packs.get(id(pack_type))
        if pack is None:
            (name,) = pack_type.views
            pack = self._packs[id(pack_type)] = pack_type.make({name: self})
        return pack


_cells_count = [0]


def cells(dtype, ndim: int = 3) -> "_ViewsType":
    """The type of a kernel parameter that takes one grid array (a CellArray). Each call makes
    a type of its own: a pack member's name must not repeat among a kernel's packs (Taichi
    1.7 declares the arrays of its top-level packs by member name alone)."""
    _cells_count[0] += 1
    return _ViewsType({f"cells_{_cells_count[0]}": Cells(dtype, ndim)})


def views(*arrays) -> tuple:
    """Inside a kernel: ``cells`` parameters (or Views) as Views, for ``ti.static`` to bind
    (``u = ti.static(views(u0, u1, u2)[a])``)."""
    return tuple(a if isinstance(a, View) else a[a._sole()] for a in arrays)


class View(tuple):
    """Inside a kernel: a flat ndarray ``arr`` seen as an N-D array of shape ``dims``: Python
    ints where the kernel instance is compiled for the grid's shape (the index arithmetic then
    folds as a field's does), else the pack's shape values bound to locals of the loop body
    (RUNTIME_SHAPES). A tuple, so that ``ti.static`` binds it to a name."""

    def __new__(cls, arr, dims):
        view = tuple.__new__(cls, (arr,))
        view.arr, view._dims = arr, dims if callable(dims) else tuple(dims)
        return view

    @property
    def dims(self):
        """The shape: ints, or the run-time values as bound in the block being built (a view
        made at the kernel's top level and used in a loop reads the loop body's locals)."""
        return self._dims() if callable(self._dims) else self._dims

    @property
    def shape(self):
        return self.dims

    def __getitem__(self, index):
        dims = self.dims
        ndim = len(dims)
        if not isinstance(index, (tuple, list)):
            index = [impl.subscript(None, index, a) for a in range(ndim)]  # a vector index
        flat = index[0]
        for a in range(1, ndim):
            flat = flat * dims[a] + index[a]
        return impl.subscript(None, self.arr, flat)


# While a kernel instance is compiled: the shapes of its packs' grid arrays and the values of
# their Constants, by pack type (empty under RUNTIME_SHAPES); its packs as the kernel sees
# them; the member names its code (and the ti.funcs it calls) reads.
_compiling_statics: dict = {}
_compiling_packs: list = []
_compiling_members: set = set()
_SHAPE = "__shape"  # a Cells member's shape, beside it in the pack (what RUNTIME_SHAPES reads)


class _ViewPack(_IntermediateArgPack):
    """A kernel's view of a pack whose grid arrays read as ``View``s; a one-array pack (a
    ``cells`` parameter) reads as the array itself."""

    def __getitem__(self, key):
        if not isinstance(key, str):
            return self[self._sole()][key]
        if key in self._simcore_constants:
            value = self._simcore_statics.get(key)
            if value is not None:  # a literal of this instance
                return ti.Vector(list(value)) if isinstance(value, tuple) else value
            return self._bound(key, lambda: [super(_ViewPack, self).__getitem__(key)])[0]
        entry = super().__getitem__(key)
        ndim = self._simcore_views.get(key)
        if ndim is None or entry is None:
            return entry
        dims = self._simcore_statics.get(key)
        if dims is None:  # RUNTIME_SHAPES: the shape as the pack holds it, bound where used
            if taichi_front_end.innermost_block() is None:
                self._simcore_touched.add(key)  # bind it in the loops that follow
            dims = lambda: self._bound(key + _SHAPE, lambda: self._shape_values(key, ndim))  # noqa: E731
        return View(entry, dims)

    def _shape_values(self, key, ndim):
        shape = super().__getitem__(key + _SHAPE)
        return [impl.subscript(None, shape, a) for a in range(ndim)]

    def _bound(self, member, load):
        """Run-time values of the pack (a shape, a Constant) as local variables of the
        innermost block being built, read from the launch's arguments once there (``load``)
        and reused by the block's later statements. Read at each use instead, they would be
        loaded again after every store, which LLVM cannot tell apart from the argument
        buffer: stencils ran 2-2.6x slower (docs/benchmarks.md, "Compile once, third pass").
        At the kernel's top level (serial code) they are read where used."""
        block = taichi_front_end.innermost_block()
        if block is None:
            return load()
        bound = taichi_front_end.visible((id(self), member))
        if bound is None:
            bound = block[(id(self), member)] = (self, [impl.expr_init(v) for v in load()])
        return bound[1]

    def _bind_members(self, names) -> None:
        """Bind (``_bound``) the run-time shapes and Constants among ``names`` or read so far
        at the kernel's top level (``level``'s ``getattr``); every one of a one-array pack (a
        ``cells`` parameter, read by its parameter's name)."""
        sole = len(self._simcore_views) == 1 and not self._simcore_constants
        for key, ndim in self._simcore_views.items():
            named = key in names or key.rstrip("012") in names  # a per-axis member: u0 for "u"
            if key not in self._simcore_statics and (sole or named or key in self._simcore_touched):
                self._bound(key + _SHAPE, lambda: self._shape_values(key, ndim))
        for key in self._simcore_constants:
            if key not in self._simcore_statics and key in names:
                self._bound(key, lambda: [super(_ViewPack, self).__getitem__(key)])

    def _sole(self) -> str:
        (name,) = self._simcore_views
        return name

    @property
    def shape(self):
        return self[self._sole()].shape


def _bind_at_top_block() -> None:
    """At the start of each top-level loop body of the kernel being compiled: its packs'
    run-time shapes and Constants that its code names, bound before any store (a use in an
    inner loop or a branch then reads the loop body's locals, loop-invariant for LLVM)."""
    for pack in _compiling_packs:
        pack._bind_members(_compiling_members)


_names_of: dict = {}  # a function -> _member_names (each ti.func read once a process)


def _member_names(fn) -> frozenset:
    """The attribute names and strings in ``fn``'s source and in the ti.funcs it calls,
    transitively (the pack members a kernel may read: ``grid.u0``, ``axis(grid, "u", a)``)."""
    names = _names_of.get(fn)
    if names is not None:
        return names
    _names_of[fn] = frozenset()  # while it is read (a ti.func cannot recurse)
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    except (OSError, TypeError, SyntaxError):
        return frozenset()
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            found.add(node.attr)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            found.add(node.value)  # state.axis(grid, "u", a) reads u0, u1, u2
        elif isinstance(node, ast.Call):
            callee = _resolve(node.func, fn)
            if getattr(callee, "_is_taichi_function", False):
                found |= _member_names(getattr(callee, "__wrapped__", callee))
    names = _names_of[fn] = frozenset(found)
    return names


def _resolve(node, fn):
    """The object a call's ``name`` or ``module.name`` refers to in ``fn``'s globals and
    closure, or None."""
    if isinstance(node, ast.Name):
        scope = dict(fn.__globals__)
        if fn.__closure__:
            scope.update(zip(fn.__code__.co_freevars, (c.cell_contents for c in fn.__closure__ if c)))
        return scope.get(node.id)
    if isinstance(node, ast.Attribute):
        base = _resolve(node.value, fn)
        return getattr(base, node.attr, None) if base is not None else None
    return None


class _ViewsType(ArgPackType):
    """An argpack type whose Cells members are flat ndarrays with their shapes beside them;
    a pack made by ``make`` records the shapes and Constants (``simcore_statics``) that kernel
    instances are compiled for."""

    def __init__(self, members: dict):
        self.views = {k: m.ndim for k, m in members.items() if isinstance(m, Cells)}
        self.constants = {k: m.dtype for k, m in members.items() if isinstance(m, Constant)}
        flat = {}
        for k, m in members.items():
            if isinstance(m, Cells):
                flat[k] = ti.types.ndarray(dtype=m.dtype, ndim=1)
                flat[k + _SHAPE] = ti.types.vector(m.ndim, ti.i32)
            else:
                flat[k] = m.dtype if isinstance(m, Constant) else m
        super().__init__(**flat)

    def make(self, values: dict) -> ArgPack:
        """A pack from ``values``: CellArrays for the Cells members."""
        flat, shapes = {}, {}
        for k, v in values.items():
            if k in self.views:
                if not isinstance(v, CellArray) or len(v.shape) != self.views[k]:
                    raise TypeError(f"pack member {k}: expected a {self.views[k]}-D CellArray, got {v!r}")
                flat[k], flat[k + _SHAPE], shapes[k] = v.arr, ti.Vector(list(v.shape), ti.i32), v.shape
            elif k in self.constants:
                flat[k] = v
                shapes[k] = self._literal(self.constants[k], v)
            else:
                flat[k] = v
        pack = self(**flat)
        pack.simcore_statics = tuple(sorted(shapes.items()))
        return pack

    @staticmethod
    def _literal(dtype, value):
        """A Constant's value as the instance's literal: rounded to the member's precision
        (an f32 literal then equals the value the pack would carry), a tuple for a vector."""
        import numpy as np

        vector = isinstance(dtype, MatrixType)
        scalar = dtype.dtype if vector else dtype
        cast = {ti.f32: np.float32, ti.f64: np.float64}.get(scalar, np.int64)
        values = tuple(cast(x).item() for x in (value if vector else [value]))
        return values if vector else values[0]

    def from_taichi_object(self, arg_load_dict: dict):
        pack = _ViewPack(self.members, self.dtype, {name: arg_load_dict[name] for name in self.members})
        pack._ArgPack__dtype = self.dtype
        pack._simcore_views = self.views
        pack._simcore_constants = self.constants
        pack._simcore_statics = _compiling_statics.get(id(self), {})
        pack._simcore_touched = set()  # views made at the kernel's top level
        _compiling_packs.append(pack)
        return pack


class Layout:
    """A named group of arrays (and numbers fixed with them) that kernels take as one
    argument: ``type`` is its argpack type; ``pack(**members)`` makes an instance. Members:
    ``ti.types.ndarray`` types, ``Cells`` (grid arrays, given as CellArrays), ``Constant``s
    and other numbers or vectors fixed when the pack is made."""

    def __init__(self, **members):
        self.members = members
        self.type = _ViewsType(members)

    def pack(self, **values) -> ArgPack:
        missing = set(self.members) - set(values)
        if missing:
            raise TypeError(f"argument pack without {', '.join(sorted(missing))}")
        return self.type.make(values)


class CompileLog:
    """Kernel instances prepared by this process, and the wall seconds that took."""

    def __init__(self):
        self.kernels = 0
        self.seconds = 0.0
        self._listeners = []

    def listen(self, callback) -> None:
        """``callback(name, seconds)`` after each kernel instance is prepared."""
        self._listeners.append(callback)

    def forget(self, callback) -> None:
        self._listeners.remove(callback)

    def record(self, name: str, seconds: float) -> None:
        self.kernels += 1
        self.seconds += seconds
        for callback in list(self._listeners):
            callback(name, seconds)


COMPILES = CompileLog()

# Kernels are compiled for the shapes of the grid arrays they are given (one instance per
# grid shape: index arithmetic with constant strides, as fast as Taichi's fields). With
# SIMCORE_KERNEL_SHAPES=runtime they read the shapes (and the Constants) at run time, once per
# loop body (``_ViewPack._bound``), and one instance serves every shape: nothing compiles for a
# new resolution, but stencils run about 1.5x slower on the CPU and a substep 5-30 % (the
# remaining index arithmetic: docs/benchmarks.md, "Compile once, third pass"). The test suite
# runs that way.
_SHAPE_MODES = ("static", "runtime")
_mode = os.environ.get("SIMCORE_KERNEL_SHAPES", "static")
if _mode not in _SHAPE_MODES:
    raise ValueError(f"SIMCORE_KERNEL_SHAPES: allowed: {', '.join(_SHAPE_MODES)}; got: {_mode!r}")
RUNTIME_SHAPES = _mode == "runtime"
if RUNTIME_SHAPES:
    taichi_front_end.follow_blocks()
    taichi_front_end.at_each_top_block(_bind_at_top_block)
KERNELS: list = []  # every @kernel of the solver, in the order their modules define them


def _set_ndarray(ctx, slot, v):
    ctx.set_arg_ndarray(slot, v.arr)


def _set_host_array(ctx, slot, v):
    """An ndarray by its host address (CPU backends). Taichi's CPU launcher turns an ndarray
    slot's device allocation into the address in place at the first launch, so a context
    written with ``_set_ndarray`` serves one launch only; one written this way serves any
    number (a plan keeps it: ``_Launch.context``)."""
    a = v.arr
    ptr = impl.get_runtime().prog.get_ndarray_data_ptr_as_int(a)
    ctx.set_arg_external_array_with_shape(slot, ptr, a.element_size() * a.nelement(), list(a.shape), 0)


def _set_pack(ctx, slot, pack):
    ctx.set_arg_argpack(slot, pack._ArgPack__argpack)


def _plain_setter(anno):
    """How a non-template, non-pack argument is written into a launch context (None: not
    handled here)."""
    if id(anno) in primitive_types.real_type_ids:
        return lambda ctx, slot, v: ctx.set_arg_float(slot, float(v))
    if id(anno) in primitive_types.integer_type_ids:
        if is_signed(cook_dtype(anno)):
            return lambda ctx, slot, v: ctx.set_arg_int(slot, int(v))
        return lambda ctx, slot, v: ctx.set_arg_uint(slot, int(v))
    if isinstance(anno, MatrixType):
        return _vector_setter(anno)
    if isinstance(anno, ndarray_type.NdarrayType):
        return _set_ndarray
    return None


def _vector_setter(anno):
    """A vector or matrix argument written component by component into its struct slots
    (what ``MatrixType.set_kernel_struct_args`` does, without building a Taichi Matrix first:
    that took 70 us a launch, the box argument of most of the cloud's kernels)."""
    if anno.dtype in primitive_types.real_types:
        cast, name = float, "set_struct_arg_float"
    elif is_signed(cook_dtype(anno.dtype)):
        cast, name = int, "set_struct_arg_int"
    else:
        cast, name = int, "set_struct_arg_uint"
    if anno.ndim == 1:
        entries = [(i, (i,)) for i in range(anno.n)]
    else:
        entries = [((i, j), (i * anno.m + j,)) for i in range(anno.n) for j in range(anno.m)]

    def setter(ctx, slot, v):
        put = getattr(ctx, name)
        if anno.ndim == 1 and isinstance(v, (tuple, list)):
            for i, x in enumerate(v):
                put(slot + (i,), cast(x))
        else:
            for index, sub in entries:
                put(slot + sub, cast(v[index]))

    return setter


class _Launch:
    """One kernel instance with one set of packs and ndarrays: its compiled code, the
    arguments written once a context (``fixed``) and those written every launch (``plain``:
    slot, setter, position in the call)."""

    def __init__(self, prog, primal, compiled, t_kernel, refs, fixed, plain):
        self.prog = prog  # a ti.reset() makes a new program, and this launch stale
        self.primal, self.compiled, self.t_kernel = primal, compiled, t_kernel
        self.refs, self.plain = refs, plain
        self.reusable = is_cpu()
        self.fixed = [(slot, _set_host_array if self.reusable and setter is _set_ndarray else setter, ref)
                      for slot, setter, ref in fixed]
        self._ctx = None

    def live(self, prog) -> bool:
        return self.prog is prog and all(ref() is not None for ref in self.refs)

    def context(self, args):
        """A launch context with every argument. On the CPU the plan keeps one, whose packs
        and arrays are written once (the arrays by address, ``_set_host_array``), and a launch
        writes only its numbers: a launch with the grid's pack costs 18 us instead of 62 us.
        Elsewhere each launch takes a new context (Taichi's launchers rewrite the array slots)."""
        ctx = self._ctx
        if ctx is None:
            ctx = self.t_kernel.make_launch_context()
            for slot, setter, ref in self.fixed:
                setter(ctx, slot, ref())
            if self.reusable:
                self._ctx = ctx
        for slot, setter, i in self.plain:
            setter(ctx, slot, args[i])
        return ctx


class Kernel:
    """A ``ti.kernel`` launched through plans (module docstring). Where an argument is
    annotated with a Layout's type, any object with a ``pack`` attribute may be passed.
    Its instances are compiled per shape of the grid arrays its packs carry (one Taichi
    kernel a shape) and, within a shape, per template value."""

    def __init__(self, fn, compile_options: dict | None = None):
        self.fn = fn
        self.compile_options = dict(compile_options or {})
        self.__name__, self.__doc__, self.__wrapped__ = fn.__name__, fn.__doc__, fn
        self._by_shapes = {}  # the grid shapes of the packs -> the ti.kernel compiled for them
        self.primal = self._taichi_kernel(())._primal  # the arguments' annotations
        self._launches = {}
        self._kinds = None
        KERNELS.append(self)

    @property
    def instances(self) -> int:
        """How many instances (grid shapes x template values) this process has compiled."""
        return sum(len(k._primal.compiled_kernels) for k in self._by_shapes.values())

    def _taichi_kernel(self, shapes: tuple):
        kernel = self._by_shapes.get(shapes)
        if kernel is None:
            kernel = self._by_shapes[shapes] = ti.kernel(self.fn)
        return kernel

    def _argument_kinds(self):
        """Per argument: ("template" | "pack" | "plain" | None for Taichi's path, detail)."""
        kinds = []
        for arg in self.primal.arguments:
            anno = arg.annotation
            if isinstance(anno, ti.template):
                kinds.append(("template", None))
            elif isinstance(anno, ArgPackType):
                flat = all(isinstance(m, ndarray_type.NdarrayType) or _plain_setter(m)
                           for m in anno.members.values())
                kinds.append(("pack", anno) if flat else (None, None))
            else:
                setter = _plain_setter(anno)
                kinds.append(("plain", setter) if setter else (None, None))
        return kinds

    def __call__(self, *args):
        if self._kinds is None:
            self._kinds = self._argument_kinds()
        kinds = self._kinds
        args = tuple(_as_pack(a, how) if kind == "pack" else a for (kind, how), a in zip(kinds, args))
        key = []
        for (kind, how), a in zip(kinds, args):
            if kind is None or (how is _set_ndarray and not isinstance(a, ti.Ndarray)):
                return self._taichi_launch(args)  # e.g. a numpy array, which Taichi copies
            if kind == "template":
                key.append(a if isinstance(a, (int, float, bool, str, tuple)) else id(a))
            elif kind == "pack" or how is _set_ndarray:
                key.append(id(a))
        key = tuple(key)
        prog = impl.get_runtime().prog
        launch = self._launches.get(key)
        if launch is None or not launch.live(prog):
            if len(self._launches) > 64:  # forget the plans of packs that are gone
                self._launches = {k: v for k, v in self._launches.items() if v.live(prog)}
            launch = self._launches[key] = self._plan(args, prog)
        ctx = launch.context(args)
        prog.launch_kernel(launch.compiled, ctx)
        primal = launch.primal
        if primal.return_type is None:
            return None
        runtime_ops.sync()
        values = [primal.construct_kernel_ret(ctx, t, (i,)) for i, t in enumerate(primal.return_type)]
        return values[0] if len(values) == 1 else values

    def _compiling(self, args):
        """The Taichi kernel for the grid shapes of ``args``' packs, with those shapes set
        for a compile (``_compiling_statics``); under RUNTIME_SHAPES, the one kernel."""
        shapes = []
        _compiling_statics.clear()
        _compiling_packs.clear()
        if RUNTIME_SHAPES:
            _compiling_members.clear()
            _compiling_members.update(_member_names(self.fn))
            return self._taichi_kernel(())
        for (kind, how), a in zip(self._kinds, args):
            if kind == "pack" and isinstance(how, _ViewsType) and (how.views or how.constants):
                recorded = getattr(a, "simcore_statics", None)
                if recorded is None:
                    raise TypeError(f"{self.__name__}: a pack of grid arrays must be made by its Layout")
                _compiling_statics[id(how)] = dict(recorded)
                shapes.append(recorded)
        return self._taichi_kernel(tuple(shapes))

    def _taichi_launch(self, args):
        kernel = self._compiling(args)
        instances = len(kernel._primal.compiled_kernels)
        start = time.perf_counter()
        try:
            with _compile_config(impl.get_runtime().prog.config(), self.compile_options):
                result = kernel(*args)
        finally:
            _compiling_packs.clear()  # Taichi's own kernels (to_numpy, fill) bind nothing
        if len(kernel._primal.compiled_kernels) > instances:
            COMPILES.record(self.__name__, time.perf_counter() - start)
        return result

    def _plan(self, args, prog) -> _Launch:
        """Compile (or fetch) the instance for ``args`` and plan its launches."""
        primal = self._compiling(args)._primal
        instances = len(primal.compiled_kernels)
        start = time.perf_counter()
        try:
            t_kernel = primal.compiled_kernels[primal.ensure_compiled(*args)]
        finally:
            _compiling_packs.clear()  # Taichi's own kernels (to_numpy, fill) bind nothing
        with _compile_config(prog.config(), self.compile_options):
            compiled = prog.compile_kernel(prog.config(), prog.get_device_caps(), t_kernel)
        if len(primal.compiled_kernels) > instances:
            COMPILES.record(self.__name__, time.perf_counter() - start)
        refs, fixed, plain, pack_arrays = [], [], [], []
        slot = 0
        for i, ((kind, how), a) in enumerate(zip(self._kinds, args)):
            if kind == "template":
                continue
            if kind == "pack":
                if not isinstance(a, ArgPack):
                    raise TypeError(f"{self.__name__}: argument {i} must be an argument pack, "
                                    f"got {type(a).__name__}")
                refs.append(weakref.ref(a))
                fixed.append(((slot,), _set_pack, refs[-1]))
                pack_arrays += [a[name] for name, m in how.members.items()
                                if isinstance(m, ndarray_type.NdarrayType)]
            elif how is _set_ndarray:
                refs.append(weakref.ref(a))
                fixed.append(((slot,), _set_ndarray, refs[-1]))
            else:
                plain.append(((slot,), how, i))
            slot += 1
        # Taichi passes a pack's ndarrays after every other argument, in the packs' order.
        # Only weak references: a plan must not keep arrays alive (the particles' old arrays
        # after a growth); a plan whose packs are gone is stale (``live``).
        fixed += [((slot + j,), _set_ndarray, weakref.ref(array)) for j, array in enumerate(pack_arrays)]
        refs += [ref for _, _, ref in fixed[len(fixed) - len(pack_arrays):]]
        return _Launch(prog, primal, compiled, t_kernel, refs, fixed, plain)


@contextlib.contextmanager
def _compile_config(config, options: dict):
    """Taichi's compile configuration with a kernel's ``compile_options`` set while it
    compiles (they are part of the offline cache's key, so every process agrees)."""
    saved = {name: getattr(config, name) for name in options}
    try:
        for name, value in options.items():
            setattr(config, name, value)
        yield
    finally:
        for name, value in saved.items():
            setattr(config, name, value)


def _as_pack(value, pack_type):
    """The argument pack for a pack parameter: a CellArray for a ``cells`` parameter, an
    object's ``pack`` (Particles, MacGrid, a phase), or the pack itself."""
    if isinstance(value, CellArray):
        return value.pack_for(pack_type)
    return getattr(value, "pack", value)


def kernel(fn=None, **compile_options):
    """``@kernel``: the solver's ``ti.kernel`` (module docstring). ``@kernel(name=value)``
    sets fields of Taichi's compile configuration for this kernel alone (e.g.
    ``cfg_optimization=False`` where a kernel's compile time outweighs what the pass buys)."""
    if fn is None:
        return lambda f: Kernel(f, compile_options)
    return Kernel(fn, compile_options)
