"""The paper's Table 1 and its comparison figures (Figs. 12-15) as scenes of ``scenes/``.

``scenes/gallery.toml`` is the registry: one ``[[scene]]`` per gallery entry, naming its
scene file, the figure it reproduces, the sets it belongs to (``table1``, ``fig12`` ..
``fig15``), the scale that makes it bake in minutes on 2 CPU cores, how to render it and, for
a Table 1 row, the paper's grid, particle count, time per frame (GTX 1080) and the four
transition thresholds. ``simcore bench --paper`` and ``simcore gallery`` read it; so does
the Blender-side renderer (with ``tomllib``: this module imports neither Taichi nor bpy).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

SCENES = Path(__file__).resolve().parents[2] / "scenes"
GALLERY = SCENES / "gallery.toml"

#: The ``[scene.render]`` keys, each with its default; ``stills`` defaults to the entry's last
#: frame, and None means: the renderer's own (camera/target: a 3/4 view from -Y framing the
#: domain; dust_color, liquid_color: the add-on's materials, a tan cloud and clear water).
RENDER_DEFAULTS = {
    "camera": None,  # [x, y, z] (m): where the camera is
    "target": None,  # [x, y, z] (m): the point it looks at (given together with camera)
    "lens": 35.0,  # focal length (mm, 36 mm sensor)
    "stills": None,  # the frames rendered, 1..frames
    "dust_density": 100.0,  # the dust volume's Density: m^2/kg of the grid "density" (kg/m^3)
    "dust_color": None,  # [r, g, b] 0..1: the cloud's scattering colour
    "radius_scale": 1.0,  # every particle's radius times this
    "liquid_color": None,  # [r, g, b] 0..1: an opaque glossy liquid surface (mud, concrete)
    "floor": True,  # a floor at the domain's bottom
    "box": False,  # the domain box as a thin wireframe
    "exposure": 0.0,  # the film's exposure (stops)
}
LENS_RANGE = (5.0, 300.0)
EXPOSURE_RANGE = (-10.0, 10.0)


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
                render=render_settings(item.get("render", {}), int(item["frames"]), f"{where} ({name}): render"),
                table1=None if row is None else PaperRow(
                    title=str(row["title"]), grid=tuple(int(n) for n in row["grid"]),
                    particles=int(row["particles"]), ms_per_frame=float(row["ms_per_frame"]),
                    thresholds=(tuple(float(v) for v in row["thresholds"]) if "thresholds" in row else None)))
        except GalleryError:
            raise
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


def render_settings(table, frames: int, where: str = "render") -> dict:
    """The ``[scene.render]`` table checked against RENDER_DEFAULTS, with the defaults filled in
    (``stills`` sorted, each once); GalleryError naming ``where.KEY`` for an unknown key or a
    bad value."""
    if not isinstance(table, dict):
        raise GalleryError(f"{where}: expected a table; got: {table!r}")
    unknown = sorted(set(table) - set(RENDER_DEFAULTS))
    if unknown:
        raise GalleryError(f"{where}.{unknown[0]}: unknown key; allowed: {', '.join(RENDER_DEFAULTS)}")
    settings = {**RENDER_DEFAULTS, **table}

    def fail(key: str, allowed: str):
        raise GalleryError(f"{where}.{key}: {allowed}; got: {table[key]!r}")

    def number(value) -> bool:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)

    def vector(key: str, lo: float = -math.inf, hi: float = math.inf, allowed: str = "[x, y, z] in meters"):
        value = table.get(key)
        if value is None:
            return None
        if not (isinstance(value, list) and len(value) == 3 and all(number(v) and lo <= v <= hi for v in value)):
            fail(key, f"allowed: {allowed}")
        return [float(v) for v in value]

    def scalar(key: str, lo: float, hi: float, open_low: bool = False):
        value = settings[key]
        if not (number(value) and (lo < value if open_low else lo <= value) and value <= hi):
            fail(key, f"allowed: {lo:g} {'<' if open_low else '<='} {key} <= {hi:g}")
        return float(value)

    settings["camera"], settings["target"] = vector("camera"), vector("target")
    if (settings["camera"] is None) != (settings["target"] is None):
        missing = "target" if settings["target"] is None else "camera"
        raise GalleryError(f"{where}.{missing}: missing; camera and target go together (or neither, for the "
                           "default view)")
    if settings["camera"] is not None and settings["camera"] == settings["target"]:
        fail("target", "allowed: a point other than the camera's")
    for key in ("dust_color", "liquid_color"):
        settings[key] = vector(key, 0.0, 1.0, "[r, g, b], each 0..1")
    settings["lens"] = scalar("lens", *LENS_RANGE)
    settings["dust_density"] = scalar("dust_density", 0.0, math.inf)
    settings["radius_scale"] = scalar("radius_scale", 0.0, 100.0, open_low=True)
    settings["exposure"] = scalar("exposure", *EXPOSURE_RANGE)
    for key in ("floor", "box"):
        if not isinstance(settings[key], bool):
            fail(key, "allowed: true, false")
    stills = table.get("stills", [frames])
    if not (isinstance(stills, list) and stills and all(isinstance(f, int) and not isinstance(f, bool)
                                                         and 1 <= f <= frames for f in stills)):
        fail("stills", f"allowed: a list of frames 1..{frames} (the entry's frames)")
    settings["stills"] = sorted(set(stills))
    return settings
