"""Work that Taichi 1.7's Python front end repeats, done once.

The front end runs for every kernel instance in every process, even when the offline cache
holds the compiled kernel. Importing this module remembers two things it redoes for nothing
(``_remember_source_positions``: the source excerpts of AST nodes; ``_remember_sources``: each
``ti.func``'s source); the results are the same objects or text as before, so cache keys and
error messages do not change. What they cost: docs/compilation.md, "The first frame".
"""

import functools
import textwrap
import types

from taichi.lang import kernel_impl
from taichi.lang.ast import ast_transformer_utils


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


class _TextwrapWithMemory(types.ModuleType):
    """``textwrap`` for kernel_impl, whose ``fill`` of each source line is remembered; every
    other name is textwrap's own."""

    fill = staticmethod(functools.lru_cache(maxsize=None)(textwrap.fill))

    def __init__(self):
        super().__init__("textwrap")

    def __getattr__(self, name):
        return getattr(textwrap, name)


if not getattr(kernel_impl, "_simcore_front_end", False):
    _remember_source_positions()
    _remember_sources()
    kernel_impl._simcore_front_end = True
