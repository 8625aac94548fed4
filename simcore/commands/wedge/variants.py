"""A wedge's variants: the ``--vary KEY=V1,V2,...`` options, their cartesian product, and each
variant's scene file, checked by the scene reader before anything is written.

A variant is the base scene file with some dotted keys set (``materials.sand.friction_angle``,
``transitions.u_rel``, ``emitters.0.velocity``: tables by name, arrays of tables by index).
Its name comes from its values (``friction_angle-30_u_rel-0.2``); its scene file is
``DIR/NAME.toml`` and its cache ``DIR/NAME/``.
"""

from __future__ import annotations

import copy
import itertools
import re
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from simcore.commands.arguments import UsageError
from simcore.scene import SceneError, load_scene

_SAFE = re.compile(r"[^A-Za-z0-9.+-]+")


@dataclass(frozen=True)
class Vary:
    """One ``--vary``: a dotted scene key and the values it takes."""

    key: str
    values: tuple[Any, ...]
    texts: tuple[str, ...]  # the values as written on the command line (for names and messages)


@dataclass(frozen=True)
class Variant:
    """One point of the product: its values, its name, its scene file and its cache folder."""

    name: str
    values: dict[str, Any]  # dotted key -> value
    scene: Path  # DIR/NAME.toml
    cache: Path  # DIR/NAME

    def label(self) -> str:
        """The values, for the contact sheet: ``friction_angle 30, u_rel 0.2``."""
        return ", ".join(f"{key.rsplit('.', 1)[-1]} {_text(value)}" for key, value in self.values.items())


def split_values(text: str) -> list[str]:
    """``a,b,[1, 2, 3]`` -> ``["a", "b", "[1, 2, 3]"]``: commas inside brackets or quotes stay."""
    parts, depth, quote, current = [], 0, "", ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(current.strip())
            current = ""
            continue
        current += ch
    parts.append(current.strip())
    return parts


def parse_value(text: str) -> Any:
    """A value as TOML reads it (``30``, ``0.2``, ``true``, ``[0, 0, -1]``, ``"cpu"``); a bare word
    that is not TOML is a string (``cuda``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_vary(text: str) -> Vary:
    """``KEY=V1,V2,...`` -> Vary; UsageError for a malformed option."""
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)+|[A-Za-z_]\w*", key):
        raise UsageError(f"--vary: expected KEY=V1,V2,... with a dotted scene key "
                         f"(e.g. materials.sand.friction_angle=30,40); got {text!r}")
    texts = split_values(values)
    if not values.strip() or any(not t for t in texts):
        raise UsageError(f"--vary {key}: expected one or more comma-separated values; got {values!r}")
    if len(set(texts)) != len(texts):
        raise UsageError(f"--vary {key}: a value is given twice; got {values!r}")
    return Vary(key, tuple(parse_value(t) for t in texts), tuple(texts))


def set_key(data: dict, key: str, value: Any) -> None:
    """Set the dotted ``key`` in the TOML table ``data`` (missing tables are made; a number
    indexes an array of tables); KeyError with the reason when the path cannot be followed."""
    *parents, last = key.split(".")
    node: Any = data
    for part in parents:
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise KeyError(f"{part!r}: the array has {len(node)} tables (indices 0-{len(node) - 1})")
            node = node[int(part)]
        else:
            node = node.setdefault(part, {})
        if not isinstance(node, dict | list):
            raise KeyError(f"{part!r} is a value, not a table")
    if isinstance(node, list):
        raise KeyError(f"{last!r}: an array of tables needs an index")
    node[last] = value


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return "x".join(_text(v) for v in value)
    return str(value).lower() if isinstance(value, bool) else str(value)


def variant_names(varies: list[Vary]) -> list[list[str]]:
    """The short name of each key (its last part, the whole key where two would clash)."""
    short = [v.key.rsplit(".", 1)[-1] for v in varies]
    return [v.key.replace(".", "-") if short.count(s) > 1 else s for v, s in zip(varies, short)]


def plan(base: Path, varies: list[Vary], out: Path) -> list[Variant]:
    """The variants of ``base`` (the cartesian product of ``varies``) under ``out``."""
    keys = variant_names(varies)
    variants = []
    for combo in itertools.product(*(range(len(v.values)) for v in varies)):
        values = {v.key: v.values[i] for v, i in zip(varies, combo)}
        name = "_".join(f"{k}-{_SAFE.sub('', _text(v.values[i])) or i}" for k, v, i in zip(keys, varies, combo))
        variants.append(Variant(name, values, out / f"{name}.toml", out / name))
    return variants


def _absolute_mesh_paths(data: dict, folder: Path) -> bool:
    """Make the relative mesh ``path`` of every emitter and collider absolute (the variant's
    scene file lives elsewhere); return whether the scene has any."""
    found = False
    for group in ("emitters", "colliders"):
        for table in data.get(group, []) if isinstance(data.get(group), list) else []:
            if isinstance(table, dict) and isinstance(table.get("path"), str):
                table["path"] = str((folder / table["path"]).resolve())
                found = True
    return found


@dataclass(frozen=True)
class Texts:
    """The variants' scene files, checked, ready to be written."""

    texts: dict[str, str]  # variant name -> TOML text
    frames: dict[str, int]  # variant name -> its scene's frames
    meshes: bool  # the scenes name mesh files (absolute now): bake with --allow-outside-paths


def check(base: Path, variants: list[Variant], scale: float, allow_outside_paths: bool) -> Texts:
    """Read the base scene, set each variant's keys and read the result with the scene reader
    (in a temporary folder: nothing is written under the wedge's folder); UsageError naming
    the key and value of the first variant that is refused."""
    load_scene(base, allow_outside_paths=allow_outside_paths, scale=scale)  # the base itself, as given
    data = tomllib.loads(base.read_text(encoding="utf-8"))
    meshes = _absolute_mesh_paths(data, base.absolute().parent)
    texts, frames = {}, {}
    with tempfile.TemporaryDirectory(prefix="simcore-wedge-") as tmp:
        for variant in variants:
            table = copy.deepcopy(data)
            for key, value in variant.values.items():
                try:
                    set_key(table, key, value)
                except KeyError as exc:
                    raise UsageError(f"--vary {key}={_text(value)}: {base}: no such key: {exc.args[0]}") from None
            text = tomli_w.dumps(table)
            trial = Path(tmp) / variant.scene.name
            trial.write_text(text, encoding="utf-8")
            try:
                frames[variant.name] = load_scene(trial, allow_outside_paths=True, scale=scale).info.frames
            except SceneError as exc:
                key = _blamed_key(str(exc), variant.values)
                reason = str(exc).splitlines()[0].replace(f"{trial}: ", "")
                raise UsageError(f"--vary {key}={_text(variant.values[key])}: {base}: {reason}") from None
            texts[variant.name] = text
    return Texts(texts, frames, meshes)


def _blamed_key(message: str, values: dict[str, Any]) -> str:
    """The varied key the reader's message names (the first varied key when it names none)."""
    named = [key for key in values if re.sub(r"\.(\d+)", r"[\1]", key) in message or key in message]
    return (named or list(values))[0]

