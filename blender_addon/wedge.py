"""A wedge as Blender sees it: ``simcore wedge`` run in the background like a bake.

The argument list of ``simcore wedge --progress json``, its progress (one ``variant`` event
per change of a variant's state or frames, see docs/wedge.md), and the variants its
``wedge.json`` lists, whose caches the Wedge panel loads. Plain Python: no ``bpy`` here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from . import engine

INDEX = "wedge.json"


def wedge_arguments(command: list[str], scene: Path, out: Path, varies: list[tuple[str, str]],
                    frames: tuple[int, int], arch: str | None = None, scheduler: str = "",
                    sheet: int = 0) -> list[str]:
    """``simcore wedge`` with JSON progress; ``varies``: ``(KEY, "V1,V2,...")`` pairs, the empty
    ones left out; ``sheet``: the contact sheet's frame (0: none)."""
    args = [*command, "wedge", str(scene), "--out", str(out), "--frames", f"{frames[0]}-{frames[1]}",
            "--progress", "json"]
    for key, values in varies:
        if key.strip() and values.strip():
            args += ["--vary", f"{key.strip()}={values.strip()}"]
    if arch:
        args += ["--arch", arch]
    if scheduler.strip():
        args += ["--scheduler", scheduler.strip()]
    if sheet:
        args += ["--sheet", str(sheet)]
    return args


@dataclass
class WedgeStatus(engine.BakeStatus):
    """A bake's status (state, message, error, exit code) with each variant's progress."""

    variants: dict = field(default_factory=dict)  # name -> {"state", "frames_done", "of"}

    @property
    def fraction(self) -> float:
        if self.state == "done":
            return 1.0
        if not self.variants:
            return 0.0
        return sum(v["frames_done"] / max(v["of"], 1) for v in self.variants.values()) / len(self.variants)

    def apply(self, event: dict) -> None:
        if event.get("event") == "variant" and "variant" in event:
            self.state = "running"
            self.variants[str(event["variant"])] = {"state": str(event.get("state", "")),
                                                    "frames_done": int(event.get("frames_done", 0)),
                                                    "of": int(event.get("of", 0))}
            done = sum(v["state"] in ("done", "skipped") for v in self.variants.values())
            self.message = f"{done} of {len(self.variants)} variants baked"
        else:
            super().apply(event)


class WedgeProcess(engine.BakeProcess):
    """``simcore wedge --progress json`` in the background; :meth:`cancel` (SIGINT) stops every
    bake of the wedge after its frame."""

    def __init__(self, args: list[str], frames: tuple[int, int], cwd: str | Path | None = None):
        super().__init__(args, frames, cwd)
        self.status = WedgeStatus(*frames)


def read_variants(out: Path) -> list[dict]:
    """The variants ``out/wedge.json`` lists (name, values, folder, state, ...); none when it is
    missing or unreadable."""
    try:
        variants = json.loads((Path(out) / INDEX).read_text(encoding="utf-8")).get("variants", [])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        return []
    if not isinstance(variants, list):
        return []
    return [v for v in variants if isinstance(v, dict) and isinstance(v.get("folder"), str) and "name" in v]


def variant_cache(out: Path, variant: dict) -> Path:
    """A variant's cache folder (inside the wedge's folder)."""
    return Path(out) / Path(variant["folder"]).name
