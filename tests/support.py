"""What many test files share and that is not a fixture: the repository's paths, the suite's one
TOML writer, its scene-file builder (``conftest.py`` offers it as the ``scene_file`` fixture
too) and a PNG reader for the rendered images.

The writer writes anything a test or hypothesis makes, hostile values included (``nan``,
``inf``, control characters in strings, inline tables, dates), exactly (``repr`` of every
float): the add-on's ``blender_addon/toml_writer.py`` rounds floats to Blender's precision and
refuses what a scene may not hold, so it cannot write the bad files the tests need.
"""

from __future__ import annotations

import datetime
import math
import re
import struct
import textwrap
import zlib
from pathlib import Path

import numpy as np

from simcore.scene import Scene, load_scene

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"
SCENES = REPO / "scenes"
CUBE_OBJ = DATA / "unit_cube.obj"


# Powder thrown into a corner with Table 2 (d)'s thresholds: its fast grains fragment in the
# first substep, and by frame 2 part of it is cloud and part has condensed into dust particles.
# The Vulkan tier's dust scene (solver/test_backends.py) and the seed's (solver/test_seed.py).
THROWN_POWDER = """
[scene]
frames = 2
[domain]
min = [0.0, 0.0, 0.0]
max = [0.6, 0.6, 0.6]
resolution = 12
[materials.powder]
preset = "fine_powder"
[[emitters]]
material = "powder"
shape = "box"
min = [0.2, 0.2, 0.05]
max = [0.35, 0.35, 0.2]
velocity = [2.0, 1.2, 2.0]
[dust]
diffusion = 0.0005
settling_speed = 0.1
[transitions]
u_max = 1.0
u_rel = 0.2
rho_th = 0.03
u_min = 0.03
"""


def toml_string(s: str) -> str:
    """A TOML basic string: quote, backslash and control characters escaped."""
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else toml_string(k)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        text = repr(v)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (datetime.datetime, datetime.date, datetime.time)):
        return v.isoformat()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(d: dict, prefix: str = "") -> str:
    """Scalars and inline values first, then sub-tables and arrays of tables."""
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict) or (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
            tables.append((k, v))
        else:
            lines.append(f"{toml_key(k)} = {toml_value(v)}")
    for k, v in tables:
        name = f"{prefix}.{toml_key(k)}" if prefix else toml_key(k)
        for item in v if isinstance(v, list) else [v]:
            lines.append(f"\n[[{name}]]" if isinstance(v, list) else f"\n[{name}]")
            lines.append(to_toml(item, name).rstrip("\n"))
    return "\n".join(lines) + "\n"


def write_scene(folder: Path, scene: dict | str, name: str = "scene.toml", **fill) -> Path:
    """Write a scene file into ``folder``: a dict through :func:`to_toml`, or TOML text
    (dedented; ``fill`` is substituted with ``str.format`` when given). Returns its path."""
    path = Path(folder) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(scene, dict):
        text = to_toml(scene)
    else:
        text = textwrap.dedent(scene)
        if fill:
            text = text.format(**fill)
    path.write_text(text)
    return path


def make_scene(folder: Path, scene: dict | str, name: str = "scene.toml", **fill) -> Scene:
    """The scene of a file written by :func:`write_scene`, as ``load_scene`` reads it."""
    return load_scene(write_scene(folder, scene, name, **fill))


def read_png(path: Path) -> np.ndarray:
    """Decode an 8-bit non-interlaced RGB/RGBA PNG into (height, width, channels) uint8."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    offset, chunks = 8, {}
    while offset < len(data):
        (length,), kind = struct.unpack(">I", data[offset:offset + 4]), data[offset + 4:offset + 8]
        chunks.setdefault(kind, []).append(data[offset + 8:offset + 8 + length])
        offset += 12 + length
    width, height, depth, color, _, _, interlace = struct.unpack(">IIBBBBB", chunks[b"IHDR"][0])
    assert (depth, interlace) == (8, 0) and color in (2, 6), "expected 8-bit RGB(A)"
    channels = 3 if color == 2 else 4
    raw = np.frombuffer(zlib.decompress(b"".join(chunks[b"IDAT"])), np.uint8).reshape(height, -1)
    image = np.zeros((height, width * channels), np.int32)
    for y in range(height):
        kind, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        above = image[y - 1] if y else np.zeros_like(line)
        if kind in (0, 2):
            image[y] = (line + (above if kind == 2 else 0)) % 256
            continue
        row = image[y]  # Sub, Average and Paeth depend on the left neighbour: go pixel by pixel
        for x in range(line.size):
            left = row[x - channels] if x >= channels else 0
            corner = above[x - channels] if x >= channels else 0
            if kind == 1:
                guess = left
            elif kind == 3:
                guess = (left + above[x]) // 2
            else:
                p = left + above[x] - corner
                guess = min((abs(p - left), 0, left), (abs(p - above[x]), 1, above[x]),
                            (abs(p - corner), 2, corner))[2]
            row[x] = (line[x] + guess) % 256
    return image.reshape(height, width, channels).astype(np.uint8)
