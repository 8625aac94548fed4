"""The paper's Table 1 and its comparison figures (Figs. 12-15) as scenes of ``scenes/``.

``scenes/gallery.toml`` is the registry: one ``[[scene]]`` per gallery entry, naming its
scene file, the figure it reproduces, the sets it belongs to (``table1``, ``fig12`` ..
``fig15``), the scale that makes it bake in minutes on 2 CPU cores, how to render it and, for
a Table 1 row, the paper's grid, particle count, time per frame (GTX 1080) and the four
transition thresholds. ``simcore bench --paper`` and ``simcore gallery`` read it; so does
the Blender-side renderer (with ``tomllib``: this module imports neither Taichi nor bpy).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

SCENES = Path(__file__).resolve().parent.parent / "scenes"
GALLERY = SCENES / "gallery.toml"


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table 1."""

    title: str  # the paper's name for the scene, e.g. "Interaction 1"
    grid: tuple[int, int, int]  # the paper's resolution
    particles: int
    ms_per_frame: float  # "Time/Frame" on a GTX 1080
    thresholds: tuple[float, float, float, float] | None  # u_max, u_rel, rho_th, u_min; None: "-"


@dataclass(frozen=True)
class Entry:
    name: str  # unique key
    scene: Path  # the scene file, at the paper's scale
    figure: str  # e.g. "Fig. 13 (a)"
    caption: str
    sets: tuple[str, ...]
    cpu_scale: float  # the --scale that bakes it in minutes on 2 CPU cores
    frames: int  # frames baked for the gallery
    render: dict = field(default_factory=dict)  # camera, stills, look (read by the renderer)
    table1: PaperRow | None = None


class GalleryError(ValueError):
    pass


def load_gallery(path: Path = GALLERY) -> list[Entry]:
    """Every entry of the registry, in file order."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise GalleryError(f"{path}: cannot read the gallery registry: {exc}") from None
    entries, seen = [], set()
    for i, item in enumerate(data.get("scene", [])):
        where = f"{path}: scene[{i}]"
        try:
            name = str(item["name"])
            row = item.get("table1")
            entry = Entry(
                name=name, scene=Path(path).parent / item["file"], figure=str(item["figure"]),
                caption=str(item.get("caption", "")), sets=tuple(item.get("sets", ())),
                cpu_scale=float(item.get("cpu_scale", 1.0)), frames=int(item["frames"]),
                render=dict(item.get("render", {})),
                table1=None if row is None else PaperRow(
                    title=str(row["title"]), grid=tuple(int(n) for n in row["grid"]),
                    particles=int(row["particles"]), ms_per_frame=float(row["ms_per_frame"]),
                    thresholds=(tuple(float(v) for v in row["thresholds"]) if "thresholds" in row else None)))
        except (KeyError, TypeError, ValueError) as exc:
            raise GalleryError(f"{where}: bad or missing key {exc}") from None
        if name in seen:
            raise GalleryError(f"{where}.name: {name!r} is listed twice")
        seen.add(name)
        entries.append(entry)
    return entries


def select(entries: list[Entry], wanted: list[str]) -> list[Entry]:
    """The entries named by ``wanted`` (entry names or set names, e.g. ``table1``, ``fig13``;
    ``all`` for every entry), each once, in registry order."""
    if not wanted or "all" in wanted:
        return list(entries)
    names = {e.name for e in entries}
    sets = {s for e in entries for s in e.sets}
    unknown = [w for w in wanted if w not in names and w not in sets]
    if unknown:
        raise GalleryError(f"unknown gallery entry or set {', '.join(unknown)}; allowed: all, "
                           f"{', '.join(sorted(sets))}, {', '.join(e.name for e in entries)}")
    return [e for e in entries if e.name in wanted or set(e.sets) & set(wanted)]
