"""Find OpenVDB's Python bindings: a standalone ``openvdb``/``pyopenvdb``, or the copy
inside the ``bpy`` wheel (Blender as a Python module), located without importing bpy."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

_MODULE: ModuleType | None = None

_HOW_TO_GET_IT = (
    "OpenVDB's Python bindings were not found: install the Blender module "
    "(pip install bpy==5.0.1, which ships them) or an OpenVDB build with Python "
    "bindings that provides 'import openvdb'"
)


def _bpy_openvdb_folders() -> list[Path]:
    """Folders inside an installed ``bpy`` package that hold an ``openvdb`` extension."""
    try:
        spec = importlib.util.find_spec("bpy")
    except (ImportError, ValueError):
        return []
    if spec is None:
        return []
    roots = list(spec.submodule_search_locations or [])
    if not roots and spec.origin:
        roots = [str(Path(spec.origin).parent)]
    found = []
    for root in roots:
        for lib in sorted(Path(root).glob("*/python/lib/python3.*/site-packages/openvdb*.so")):
            if lib.parent not in found:
                found.append(lib.parent)
    return found


def import_openvdb() -> ModuleType:
    """Return the OpenVDB Python module (cached); raise ImportError saying how to get it."""
    global _MODULE
    if _MODULE is not None:
        return _MODULE
    errors = []
    for name in ("openvdb", "pyopenvdb"):
        try:
            _MODULE = importlib.import_module(name)
            return _MODULE
        except ImportError as exc:
            errors.append(f"{name}: {exc}")
    for folder in _bpy_openvdb_folders():
        if str(folder) not in sys.path:
            sys.path.append(str(folder))
        try:
            _MODULE = importlib.import_module("openvdb")
            return _MODULE
        except ImportError as exc:
            errors.append(f"{folder}: {exc}")
    raise ImportError(f"{_HOW_TO_GET_IT} (tried {'; '.join(errors)})")
