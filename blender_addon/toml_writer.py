"""Write the TOML subset a scene file uses (docs/scene-format.md).

Python reads TOML (``tomllib``) but does not write it, and Blender's Python has no TOML
writer either. A scene needs only: tables, nested tables (``[materials.NAME]``), arrays of
tables (``[[emitters]]``, ``[[colliders.keyframes]]``), strings, booleans, integers,
floats and arrays of numbers. Floats are written with 7 significant digits (Blender's
single-precision values), so exporting an unchanged scene gives the same bytes again.
"""

from __future__ import annotations

import math
import re

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def dumps(document: dict, header: str = "") -> str:
    """The TOML text of ``document``; ``header`` becomes leading ``#`` comment lines."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    _table(lines, (), document)
    return "\n".join(lines).lstrip("\n") + "\n"


def _table(lines: list[str], path: tuple[str, ...], table: dict) -> None:
    """Append ``table``'s plain keys, then its sub-tables and arrays of tables."""
    nested = []
    for key, value in table.items():
        if isinstance(value, dict) or _is_table_array(value):
            nested.append((key, value))
        else:
            lines.append(f"{_key(key)} = {_value(value)}")
    for key, value in nested:
        name = ".".join(_key(part) for part in (*path, key))
        if isinstance(value, dict):
            if any(not isinstance(v, dict) and not _is_table_array(v) for v in value.values()) or not value:
                lines += ["", f"[{name}]"]
            _table(lines, (*path, key), value)
        else:
            for item in value:
                lines += ["", f"[[{name}]]"]
                _table(lines, (*path, key), item)


def _is_table_array(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(item, dict) for item in value)


def _key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _string(key)


def _value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"TOML scene values must be finite; got {value}")
        return repr(float(f"{value:.7g}") + 0.0)  # + 0.0 turns -0.0 into 0.0
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(item) for item in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} {value!r} to TOML")


def _string(text: str) -> str:
    """A TOML basic string: quote, backslash and control characters escaped."""
    escaped = []
    for char in text:
        if char in '"\\':
            escaped.append("\\" + char)
        elif ord(char) < 0x20 or ord(char) == 0x7F:
            escaped.append(f"\\u{ord(char):04X}")
        else:
            escaped.append(char)
    return '"' + "".join(escaped) + '"'
