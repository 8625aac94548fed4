"""Typed reading of a scene's TOML: the parser's errors as one line, the tables' typed
readers, and :class:`SceneError`, the one error every bad input becomes.

An error is one line, ``FILE: KEY: problem; allowed: ...; got: ...`` (docs/scene-format.md,
*Errors*); values are shown as one line of TOML-like text, cut to about 80 characters.
"""

from __future__ import annotations

import json
import math
import re
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from simcore.scene.schema import Key

_DECLARED: Any = object()  # read(): the declared default

Vec3 = tuple[float, float, float]

FLOAT32_MAX = 3.4e38  # the solver computes in 32-bit floats: no number of a scene may be larger
NAME_RE = re.compile(r"[A-Za-z0-9_-]+")  # a bare TOML key (and a material's name)
REQUIRED: Any = object()  # the default of a key that must be written
_NOT_FINITE = f"must be finite (within +-{FLOAT32_MAX:g}, the solver's 32-bit floats)"


class SceneError(ValueError):
    """Bad scene input. ``str(err)`` is one line: ``FILE: KEY: problem; allowed: ...; got: ...``."""

    def __init__(self, path: Path | str, key: str, message: str):
        self.path = str(path)
        self.key = key
        self.message = message
        super().__init__(f"{self.path}: {key}: {message}")




def parse_toml(shown: str, raw: bytes) -> dict:
    """The TOML document in ``raw``; a ``(syntax)`` SceneError with the line for anything else."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SceneError(shown, "(syntax)", f"not UTF-8 text: invalid byte 0x{raw[exc.start]:02x} "
                         f"({_position(raw, exc.start)}); a scene file is UTF-8 encoded TOML") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = one_line(str(exc))
        lines = text.count("\n") + 1
        message = message.replace("(at end of document)", f"(at the end of the document, line {lines})")
        raise SceneError(shown, "(syntax)", message) from None
    except RecursionError:
        deep = _too_deep(text)
        where = f" (at {_position(text, deep)})" if deep is not None else ""
        raise SceneError(shown, "(syntax)", f"arrays or inline tables nested too deeply{where}") from None
    except ValueError as exc:  # the parser's own int(): more digits than Python converts
        digits = re.search(r"[0-9][0-9_]{4000,}", text)
        where = f" (at {_position(text, digits.start())})" if digits else ""
        raise SceneError(shown, "(syntax)", one_line(f"invalid value{where}: {exc}")) from None


def _position(text: str | bytes, index: int) -> str:
    """``line L, column C`` (1-based) of ``index`` in ``text``."""
    newline = "\n" if isinstance(text, str) else b"\n"
    line = text.count(newline, 0, index) + 1
    return f"line {line}, column {index - (text.rfind(newline, 0, index) + 1) + 1}"


def _too_deep(text: str, limit: int = 64) -> int | None:
    """Where brackets first nest deeper than ``limit`` (strings and comments not told apart)."""
    depth = 0
    for i, ch in enumerate(text):
        if ch in "[{":
            depth += 1
            if depth > limit:
                return i
        elif ch in "]}":
            depth = max(0, depth - 1)
    return None


@dataclass(frozen=True)
class Range:
    """A closed, open or half-bounded interval; ``str`` is ``[lo, hi]``, ``(lo, hi]``, ``>= lo``..."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    label: str | None = None  # shown instead of the bounds (``(1/27, 1]`` rather than ``(0.037037..., 1]``)

    def __contains__(self, x: float) -> bool:
        above = self.lo is None or (x > self.lo if self.lo_open else x >= self.lo)
        below = self.hi is None or (x < self.hi if self.hi_open else x <= self.hi)
        return above and below

    def __str__(self) -> str:
        if self.label is not None:
            return self.label
        if self.hi is None:
            return f"{'>' if self.lo_open else '>='} {show(self.lo)}"
        if self.lo is None:
            return f"{'<' if self.hi_open else '<='} {show(self.hi)}"
        return f"{'(' if self.lo_open else '['}{show(self.lo)}, {show(self.hi)}{')' if self.hi_open else ']'}"


class Table:
    """A TOML table at a dotted key; its typed readers raise :class:`SceneError` naming the key."""

    def __init__(self, file: str, folder: Path, key: str, data: dict, allow_outside_paths: bool = False):
        self.file = file  # the scene file as given, for error messages
        self.folder = folder  # the scene file's folder (resolved), for relative mesh paths
        self.key = key
        self.data = data
        self.allow_outside_paths = allow_outside_paths  # may a path leave the folder?

    def child(self, key: str, data: Any) -> Table:
        return Table(self.file, self.folder, key, data, self.allow_outside_paths)

    def dotted(self, name: str | None) -> str:
        if name is None:
            return self.key
        part = name if NAME_RE.fullmatch(name) else _quote(name)
        return f"{self.key}.{part}" if self.key else part

    def error(self, name: str | None, problem: str, allowed: str, got: str) -> SceneError:
        """A SceneError for key ``name`` of this table (``None``: the table itself)."""
        return SceneError(self.file, self.dotted(name), one_line(f"{problem}; allowed: {allowed}; got: {got}"))

    def check_keys(self, allowed: Sequence[str], problem: str = "unknown key", hints: dict | None = None) -> None:
        """Reject keys not in ``allowed``; ``hints`` gives a better problem text for some keys."""
        for name in self.data:
            if name not in allowed:
                raise self.error(name, (hints or {}).get(name, problem), ", ".join(allowed), show(name))

    def _get(self, name: str, default: Any, allowed: str) -> Any:
        if name in self.data:
            return self.data[name]
        if default is REQUIRED:
            raise self.error(name, "missing required key", allowed, "nothing")
        return default

    def number(self, name: str, default: Any = REQUIRED, within: Range | None = None,
               allowed: str | None = None) -> float:
        """``allowed`` replaces the ``a number RANGE`` text of the messages."""
        allowed = allowed or (f"a number {within}" if within else "a number")
        value = self._get(name, default, allowed)
        if not _is_number(value):
            raise self.error(name, "must be a number", allowed, typed(value))
        if not _is_finite(value):
            raise self.error(name, _NOT_FINITE, allowed, show(value))
        if within is not None and value not in within:
            raise self.error(name, "out of range", allowed, show(value))
        return float(value)

    def integer(self, name: str, default: Any = REQUIRED, within: Range | None = None) -> int:
        allowed = f"an integer {within}" if within else "an integer"
        value = self._get(name, default, allowed)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, "must be an integer", allowed, typed(value))
        if within is not None and value not in within:
            raise self.error(name, "out of range", allowed, show(value))
        return value

    def boolean(self, name: str, default: Any = REQUIRED) -> bool:
        value = self._get(name, default, "true, false")
        if not isinstance(value, bool):
            raise self.error(name, "must be true or false", "true, false", typed(value))
        return value

    def string(self, name: str, default: Any = REQUIRED) -> str:
        value = self._get(name, default, "a non-empty string")
        if not isinstance(value, str) or not value:
            raise self.error(name, "must be a non-empty string", "a non-empty string", typed(value))
        return value

    def choice(self, name: str, choices: Sequence[str], default: Any = REQUIRED) -> str:
        allowed = ", ".join(map(show, choices))
        value = self._get(name, default, allowed)
        if not isinstance(value, str) or value not in choices:
            raise self.error(name, "unknown value", allowed, typed(value))
        return value

    def vec3(self, name: str, default: Any = REQUIRED, positive: bool = False, direction: bool = False) -> Vec3:
        """``direction``: only the direction counts (it is made unit length), so any finite
        64-bit float will do."""
        allowed = "an array of 3 numbers" + (", each > 0" if positive else "")
        value = self._get(name, default, allowed)
        if not isinstance(value, (list, tuple)) or len(value) != 3 or not all(map(_is_number, value)):
            raise self.error(name, "must be an array of 3 numbers", allowed, typed(value))
        if not all(_is_finite(v, sys.float_info.max if direction else FLOAT32_MAX) for v in value):
            raise self.error(name, "must be finite" if direction else _NOT_FINITE, allowed, show(value))
        if positive and min(value) <= 0:
            raise self.error(name, "must be > 0 on every axis", allowed, show(value))
        return tuple(float(x) for x in value)

    def read(self, key: Key, default: Any = _DECLARED, within: Range | None = None) -> Any:
        """The value of the declared ``key``, read by its type with its declared default and
        range, unless ``default`` or ``within`` (a range that depends on other keys) is given."""
        default = key.default if default is _DECLARED else default
        within = within or key.range
        if key.type == "number":
            return self.number(key.name, default, within)
        if key.type == "integer":
            return self.integer(key.name, default, within)
        if key.type == "boolean":
            return self.boolean(key.name, default)
        if key.type == "string":
            return self.string(key.name, default)
        if key.type == "choice":
            return self.choice(key.name, key.choices, default)
        if key.type == "vector":
            return self.vec3(key.name, default, positive=within is not None)
        raise TypeError(f"{key.name}: a {key.type} key has no typed reader")

    def table(self, name: str, required: bool = False) -> Table:
        """The sub-table ``[name]``; an empty one when it is optional and absent."""
        value = self._get(name, REQUIRED if required else {}, f"a table [{self.dotted(name)}]")
        if not isinstance(value, dict):
            raise self.error(name, "must be a table", f"a table [{self.dotted(name)}]", typed(value))
        return self.child(self.dotted(name), value)

    def tables(self, name: str, required: bool = False) -> list[Table]:
        """The array of tables ``[[name]]``; at least one when ``required``."""
        allowed = f"one or more [[{self.dotted(name)}]] tables" if required else f"[[{self.dotted(name)}]] tables"
        value = self._get(name, REQUIRED if required else [], allowed)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.error(name, "must be an array of tables", allowed, typed(value))
        if required and not value:
            raise self.error(name, "at least one table required", allowed, "none")
        return [self.child(f"{self.dotted(name)}[{i}]", v) for i, v in enumerate(value)]


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_finite(value: int | float, bound: float = FLOAT32_MAX) -> bool:
    """A number the solver's 32-bit floats hold: not nan, not inf, no larger than ``bound``."""
    try:
        return abs(float(value)) <= bound  # false for nan
    except OverflowError:  # an integer too large for any float
        return False


def _quote(text: str) -> str:
    """``text`` as a double-quoted string on one line: JSON escapes, and ``\\uXXXX`` for any
    other character that is not printable (line and paragraph separators...)."""
    quoted = json.dumps(text, ensure_ascii=False)
    if quoted.isprintable():
        return quoted
    return "".join(ch if ch.isprintable() else
                   (f"\\u{ord(ch):04x}" if ord(ch) < 0x10000 else f"\\U{ord(ch):08x}") for ch in quoted)


def show(value: Any, limit: int = 80) -> str:
    """``value`` as one line of TOML-like text, cut to about ``limit`` characters."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = _quote(value[: 2 * limit])
    elif isinstance(value, float) and not math.isfinite(value):
        text = "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    elif isinstance(value, int) and abs(value) >= 10**limit:
        try:
            text = f"{str(value)[:limit]}..."
        except ValueError:  # str() refuses integers of more than 4300 digits
            text = f"an integer of {int(math.log10(abs(value))) + 1} digits"
    elif isinstance(value, (list, tuple, dict)):
        items = value.items() if isinstance(value, dict) else value
        parts, length = [], 0
        for item in items:  # stop once the text is long enough: the array may be huge
            if isinstance(value, dict):
                k, v = item
                part = f"{k if NAME_RE.fullmatch(k) else _quote(k)} = {show(v, limit)}"
            else:
                part = show(item, limit)
            parts.append(part)
            length += len(part) + 2
            if length > limit:
                break
        text = ", ".join(parts)
        text = f"[{text}]" if not isinstance(value, dict) else f"{{{text}}}"
        if len(parts) < len(value):
            text = text[:-1] + ", ...]" if not isinstance(value, dict) else text[:-1] + ", ...}"
    else:
        text = str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def typed(value: Any) -> str:
    """``value`` followed by its TOML type, for wrong-type messages."""
    kinds = {bool: "boolean", int: "integer", float: "float", str: "string", list: "array", dict: "table"}
    return f"{show(value)} ({kinds.get(type(value), 'date/time')})"


def show_vector(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{float(x):.6g}" for x in v) + "]"


def one_line(text: str) -> str:
    return " ".join(text.split())
