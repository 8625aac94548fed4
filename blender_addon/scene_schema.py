"""The engine's scene keys as the add-on reads them: ``scene_schema.json``, written by
``python -m simcore.scene.published --write`` out of the engine's one declaration of each key
(the add-on never loads the engine's package). Loaded at import with json alone, so the
property definitions have their defaults and bounds when their classes are made.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

TABLES: dict[str, dict[str, dict]] = json.loads(
    (Path(__file__).with_name("scene_schema.json")).read_text(encoding="utf-8"))["tables"]


def keys(table: str, *leave_out: str) -> tuple[str, ...]:
    """The keys of ``table`` (``"dust"``, ``"materials"``...), in the engine's order."""
    return tuple(name for name in TABLES[table] if name not in leave_out)


def prop(table: str, name: str, open_min: float | None = None, cast=None, **given) -> dict:
    """The keyword arguments of a Blender property for the engine's key ``table.name``: its
    default and bounds, in radians for a key in degrees (Blender's ANGLE subtype).
    ``open_min``: the least value offered where the engine's lower bound is excluded;
    ``cast``: the property's number type (``int`` for an IntProperty of a number key);
    ``given`` replaces any of them (an add-on default that differs on purpose)."""
    key = TABLES[table][name]
    found = {"default": key["default"], "min": key["min"], "max": key["max"]}
    if key["min_open"]:
        if open_min is None:
            raise ValueError(f"{table}.{name}: the engine's lower bound is open; give open_min")
        found["min"] = open_min
    if key["max_open"]:
        found["max"] = None
    found = {k: v for k, v in found.items() if v is not None}
    if key["unit"] == "degrees":
        found = {k: math.radians(v) for k, v in found.items()}
    if cast is not None:
        found = {k: cast(v) for k, v in found.items()}
    return {**found, **given}


def default(table: str, name: str):
    """The engine's default of ``table.name`` (None: required, absent or computed)."""
    return TABLES[table][name]["default"]
