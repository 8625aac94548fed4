"""The scene schema as files: the add-on's ``blender_addon/scene_schema.json`` and the key
tables of docs/scene-format.md, both written from :mod:`simcore.scene.schema`.

    python -m simcore.scene.published --write   # rewrite both
    python -m simcore.scene.published --check   # exit 1 if either is stale

A docs table lies between ``<!-- schema:NAME -->`` and ``<!-- /schema:NAME -->``, NAME a key
of :data:`DOCS_TABLES`; the text around it is hand-written.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

from simcore.scene.schema import FORCES, SECTIONS, SHAPE, SHAPES, TIMING, TOP_TABLES, Key, Section

ROOT = Path(__file__).resolve().parents[2]
ADDON_SCHEMA = ROOT / "blender_addon" / "scene_schema.json"
DOCS = ROOT / "docs" / "scene-format.md"
_MARKED = re.compile(r"(<!-- schema:([\w.]+) -->\n)(.*?)(<!-- /schema:\2 -->)", re.S)


# --- the add-on's JSON ------------------------------------------------------------------------

def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def key_json(key: Key) -> dict:
    """One key as the add-on reads it: what it is, its default (null: required, absent or
    computed) and its bounds (null: unbounded)."""
    within = key.range
    return {
        "type": key.type,
        "default": None if key.required else _plain(key.default),
        "required": key.required,
        "min": within.lo if within else None,
        "min_open": bool(within and within.lo_open),
        "max": within.hi if within else None,
        "max_open": bool(within and within.hi_open),
        "unit": key.unit,
        "choices": list(key.choices),
        "granular": key.granular,
        "meaning": key.meaning,
    }


def schema_json() -> str:
    """The text of ``blender_addon/scene_schema.json``."""
    document = {
        "about": "The simcore scene file's keys, written by `python -m simcore.scene.published --write` from "
                 "simcore/scene/schema.py; do not edit (docs/scene-format.md).",
        "top_tables": list(TOP_TABLES),
        "tables": {name: {key.name: key_json(key) for key in section.keys} for name, section in SECTIONS.items()},
    }
    return json.dumps(document, indent=1, ensure_ascii=False) + "\n"


# --- the docs' tables -------------------------------------------------------------------------

_TYPES = {"choice": "string", "vector": "3 numbers", "tables": "array of tables"}
#: The docs' tables: the sections, the shape kinds' keys in one table, and each force kind's
#: own keys (the timing keys have the table of ``[[forces]]``).
DOCS_TABLES = {
    **SECTIONS,
    "shapes": Section("shapes", SHAPE.keys + tuple(key for section in SHAPES.values() for key in section.keys)),
    **{f"forces.{kind}": Section(section.name, tuple(key for key in section.keys if key not in TIMING.keys))
       for kind, section in FORCES.items()},
}


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return re.sub(r"e([+-])0*(\d)", lambda m: "e" + m[1].strip("+") + m[2], f"{value:g}")
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(map(_value, value)) + "]"
    return str(value)


def _default(key: Key) -> str:
    if key.default_doc is not None:
        return key.default_doc
    if key.required:
        return "required"
    return "none" if key.default is None else f"`{_value(key.default)}`"


def _range(key: Key) -> str:
    if key.range_doc is not None:
        return key.range_doc
    if key.choices:
        return ", ".join(f"`{_value(c)}`" for c in key.choices)
    if key.type == "boolean":
        return "`true`, `false`"
    if key.range is None:
        return "any" if key.type in ("number", "integer", "vector") else ""
    return f"each `{key.range}`" if key.type == "vector" else f"`{key.range}`"


def markdown_table(section: Section) -> str:
    """A section's keys as a Markdown table: key, type, default, range, unit, meaning."""
    rows = [("key", "type", "default", "range", "unit", "meaning"), ("---",) * 6]
    for key in section.keys:
        meaning = ("Granular only. " if key.granular else "") + key.meaning
        rows.append((f"`{key.name}`", _TYPES.get(key.type, key.type), _default(key), _range(key), key.unit,
                     meaning))
    return "".join("| " + " | ".join(row) + " |\n" for row in rows)


def docs_text(text: str) -> str:
    """``text`` (docs/scene-format.md) with every marked table rewritten from the schema."""
    return _MARKED.sub(lambda m: m[1] + markdown_table(DOCS_TABLES[m[2]]) + m[4], text)


# --- the command ------------------------------------------------------------------------------

def stale() -> list[Path]:
    """The files that differ from what ``--write`` would write."""
    docs = DOCS.read_text(encoding="utf-8")
    wanted = {ADDON_SCHEMA: schema_json(), DOCS: docs_text(docs)}
    return [path for path, text in wanted.items()
            if not path.is_file() or path.read_text(encoding="utf-8") != text]


def write() -> None:
    ADDON_SCHEMA.write_text(schema_json(), encoding="utf-8")
    DOCS.write_text(docs_text(DOCS.read_text(encoding="utf-8")), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--write", action="store_true", help="rewrite the schema file and the docs' tables")
    action.add_argument("--check", action="store_true", help="exit 1 if either is stale")
    args = parser.parse_args(argv)
    if args.write:
        write()
        return 0
    old = stale()
    for path in old:
        print(f"{path}: stale; run python -m simcore.scene.published --write", file=sys.stderr)
    return 1 if old else 0


if __name__ == "__main__":
    sys.exit(main())
