"""Taichi 1.7's Python front end: work it repeats, done once, and the blocks it opens.

The front end runs for every kernel instance in every process, even when the offline cache
holds the compiled kernel. Importing this module remembers two things it redoes for nothing
(``_remember_source_positions``: the source excerpts of AST nodes; ``_remember_sources``: each
``ti.func``'s source), wraps an excerpt's short lines without textwrap's chunking
(``ShortLineWrapper``) and reads the one source line ``ti.kernel`` and ``ti.func`` look at when
they decorate a function without ``inspect.getframeinfo`` (``_look_up_decorating_lines``);
the results are the same objects or text as before, so cache keys and error messages do not
change. What they cost: docs/compilation.md, "The first frame".

``follow_blocks()`` makes it follow the blocks of the kernel being built (``innermost_block``:
a body of a non-static ``for``, ``while`` or ``if``), so that a value computed once in a block
can be reused wherever that block's statements can see it (launch.py's bound views).
"""

import functools
import inspect
import linecache
import sys
import textwrap
import types

from taichi.lang import kernel_impl
from taichi.lang.ast import ast_transformer, ast_transformer_utils


def _remember_source_positions() -> None:
    context = ast_transformer_utils.ASTTransformerContext
    formatted = context.get_pos_info
    memo = {}

    def get_pos_info(self, node):
        body = getattr(node, "body", None)
        key = (self.file, self.lineno_offset, self.indent, self.func.func.__name__, type(node).__name__,
               node.lineno, node.end_lineno, node.col_offset, node.end_col_offset,
               body[0].lineno if isinstance(body, list) and body else None)
        text = memo.get(key)
        if text is None:
            text = memo[key] = formatted(self, node)
        return text

    context.get_pos_info = get_pos_info


def _remember_sources() -> None:
    source_file, source_lines = kernel_impl.getsourcefile, kernel_impl.getsourcelines
    files, lines = {}, {}

    def getsourcefile(fn):
        if fn not in files:
            files[fn] = source_file(fn)
        return files[fn]

    def getsourcelines(fn):
        if fn not in lines:
            lines[fn] = source_lines(fn)
        src, start = lines[fn]
        return list(src), start

    kernel_impl.getsourcefile, kernel_impl.getsourcelines = getsourcefile, getsourcelines
    kernel_impl.textwrap = _TextwrapWithMemory()


def _look_up_decorating_lines() -> None:
    """``kernel_impl._inside_class`` (is a function being decorated in a class body?) with the
    line read from ``linecache``: ``inspect.getframeinfo`` finds the frame's module by scanning
    ``sys.modules`` for every decorated function, 1.3 s of a mudslide's first frame."""
    patterns = kernel_impl._KERNEL_CLASS_STACKFRAME_STMT_RES

    def _inside_class(level_of_class_stackframe):
        try:
            frame = sys._getframe(level_of_class_stackframe)
        except ValueError:
            return False
        lineno = inspect._get_code_position(frame.f_code, frame.f_lasti)[0] or frame.f_lineno
        first_statement = linecache.getline(frame.f_code.co_filename, lineno).strip()
        return any(pattern.match(first_statement) for pattern in patterns)

    kernel_impl._inside_class = _inside_class


_OTHER_WHITESPACE = frozenset("\t\n\x0b\x0c\r")  # textwrap's whitespace other than the space


class ShortLineWrapper(textwrap.TextWrapper):
    """``TextWrapper`` whose ``wrap`` of a line no wider than ``width``, in ASCII with spaces for
    its only whitespace, is computed directly: such a line is one chunk of output with its
    trailing spaces dropped (none when it is blank), which is what textwrap's chunking gives
    it. Every other text goes through textwrap. The source excerpt of each AST node is two
    such wraps (the code, the caret line): 33k of them, 0.5 s of a mudslide's first frame."""

    def wrap(self, text):
        if len(text) <= self.width and text.isascii() and _OTHER_WHITESPACE.isdisjoint(text):
            line = text.rstrip(" ")
            return [line] if line else []
        return super().wrap(text)


def _wrap_short_lines_directly() -> None:
    ast_transformer_utils.TextWrapper = ShortLineWrapper


class _TextwrapWithMemory(types.ModuleType):
    """``textwrap`` for kernel_impl, whose ``fill`` of each source line is remembered; every
    other name is textwrap's own."""

    fill = staticmethod(functools.lru_cache(maxsize=None)(textwrap.fill))

    def __init__(self):
        super().__init__("textwrap")

    def __getattr__(self, name):
        return getattr(textwrap, name)


# The statement lists being built, innermost last: (a block of its own?, values kept there).
# A list is a block of its own where it is the body of a non-static for, while or if (an
# IR block); the kernel's and a ti.func's bodies, a static for's iterations and a static
# if's branch are built into the block around them.
_frames: list = []
_block_bodies: set = set()  # ids of the statement lists that open a block


def innermost_block() -> dict | None:
    """The values kept in the innermost block being built below the kernel's top level (a
    dict to fill), or None at the top level or outside a kernel."""
    for opens, kept in reversed(_frames):
        if opens:
            return kept
    return None


def visible(key):
    """A value kept under ``key`` in a block around the statement being built, or None."""
    for _, kept in reversed(_frames):
        if key in kept:
            return kept[key]
    return None


_top_block_callbacks: list = []


def at_each_top_block(callback) -> None:
    """``callback()`` as each block directly below a kernel's top level opens (the body of a
    top-level loop: an offloaded task), before its first statement."""
    _top_block_callbacks.append(callback)


def follow_blocks() -> None:
    """Follow the front end's blocks (``innermost_block``, ``at_each_top_block``); once."""
    if getattr(ast_transformer, "_simcore_blocks", False):
        return
    ast_transformer._simcore_blocks = True
    transformer = ast_transformer.ASTTransformer
    build_stmts = ast_transformer.build_stmts

    def build_stmts_in_frame(ctx, stmts):
        opens = id(stmts) in _block_bodies
        top = opens and innermost_block() is None
        _frames.append((opens, {}))
        try:
            if top:
                for callback in _top_block_callbacks:
                    callback()
            return build_stmts(ctx, stmts)
        finally:
            _frames.pop()

    def opening(build, is_static):
        def build_with_blocks(ctx, node):
            if is_static(ctx, node):
                return build(ctx, node)
            bodies = (id(node.body), id(node.orelse))
            _block_bodies.update(bodies)
            try:
                return build(ctx, node)
            finally:
                _block_bodies.difference_update(bodies)

        return staticmethod(build_with_blocks)

    def static_for(ctx, node):
        return transformer.get_decorator(ctx, node.iter) == "static"

    def static_if(ctx, node):
        return transformer.get_decorator(ctx, node.test) == "static"

    build_while = transformer.build_While

    def while_in_frame(ctx, node):  # its test too is built inside the loop's block
        _frames.append((True, {}))
        try:
            return build_while(ctx, node)
        finally:
            _frames.pop()

    ast_transformer.build_stmts = build_stmts_in_frame
    transformer.build_For = opening(transformer.build_For, static_for)
    transformer.build_While = opening(while_in_frame, lambda ctx, node: False)
    transformer.build_If = opening(transformer.build_If, static_if)


if not getattr(kernel_impl, "_simcore_front_end", False):
    _remember_source_positions()
    _remember_sources()
    _look_up_decorating_lines()
    _wrap_short_lines_directly()
    kernel_impl._simcore_front_end = True
