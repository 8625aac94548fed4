"""Scene validation, fuzzed (hypothesis): malformed and extreme scene files are either loaded or
rejected with one ``FILE: KEY: message`` line, never a traceback, and a bake of a hostile but
valid scene either finishes or stops with one ``error:`` line (docs/scene-format.md, *Errors*).

Two properties:

* **validation** (in-process ``load_scene``): a full valid scene (every section, every shape,
  presets, keyframes, forces) mutated by replacing any value with a wrong type, NaN/inf, an
  extreme number, an empty or inverted domain, a resolution of 0 or 10^5, an emitter moved
  out of the domain, unknown keys at any level, deleted keys; plus broken TOML text and raw
  bytes (invalid UTF-8, NUL bytes). Either a :class:`Scene` comes back, whose every number is
  finite and whose every emitter lies in its domain, or a :class:`SceneError` whose text is
  exactly one line, starts with the file's path and names a key that is in the file (or the
  missing key of a table that is), or ``(syntax)`` with the line.
* **bake** (in-process ``simcore.commands.cli.main``): small grids with overlapping emitters and
  colliders, emitters filling the whole domain, zero and large velocities and other extreme
  but allowed values, frames 1-2. Exit 0 with every frame written, or exit 2 with one
  ``error:`` line and no cache, or exit 3 (the solver gave up in a frame) with one line and
  the frames written so far readable.

Both are derandomized and keep no example database, so every run tries the same examples.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import io
import math
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from support import to_toml

from simcore.io.meshfile import load_triangle_mesh
from simcore.scene import Scene, SceneError, load_scene, schema

CUBE_OBJ = (Path(__file__).resolve().parents[1] / "data" / "unit_cube.obj").read_text()
REQUIRED_TOP = ("domain", "materials", "emitters")

REPRODUCIBLE = dict(database=None, derandomize=True, deadline=None, print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])


# --- the scenes ----------------------------------------------------------------------------------


def full_scene() -> dict:
    """A valid scene with every section and shape (domain 2 x 1 x 1 m)."""
    return {
        "scene": {"name": "fuzz", "fps": 24, "frames": 10, "gravity": [0.0, 0.0, -9.81]},
        "domain": {"min": [0.0, 0.0, 0.0], "max": [2.0, 1.0, 1.0], "resolution": 16, "wall_friction": 0.3},
        "solver": {"transfer": "flip", "flip_blend": 0.95, "cfl": 2.0, "max_substeps": 32,
                   "pressure_tolerance": 1e-6, "arch": "cpu"},
        "materials": {
            "water": {"kind": "liquid", "density": 1000.0, "particles_per_cell": 8, "liquid_viscosity": 0.01},
            "sand": {"preset": "dry_sand", "cohesion": 5.0, "grain_radius": 0.01},
            "mud": {"kind": "granular", "preset": "mud", "friction_angle": 25, "moisture": 0.6,
                    "liquid_cohesion": 40.0},
        },
        "emitters": [
            {"material": "water", "shape": "box", "min": [0.1, 0.1, 0.1], "max": [0.5, 0.5, 0.5],
             "velocity": [1.0, 0.0, 0.0], "start_frame": 1, "end_frame": 5, "moisture": 0.5},
            {"material": "sand", "shape": "sphere", "center": [0.0, 0.0, 0.0], "radius": 0.2,
             "location": [1.5, 0.5, 0.3], "rotation_euler": [0.0, 0.0, 0.5], "scale": [1.0, 1.0, 1.0]},
            {"material": "mud", "shape": "mesh", "path": "cube.obj", "location": [1.0, 0.5, 0.5],
             "scale": [0.3, 0.3, 0.3], "keyframes": [{"frame": 1}, {"frame": 5, "location": [0.8, 0.5, 0.5]}]},
        ],
        "colliders": [
            {"shape": "box", "min": [-1.0, -1.0, -1.0], "max": [3.0, 2.0, 0.05], "friction": 0.5},
            {"shape": "sphere", "center": [1.0, 0.5, 0.5], "radius": 0.1,
             "keyframes": [{"frame": 1}, {"frame": 8.5, "location": [0.2, 0.0, 0.0],
                                          "rotation_euler": [0.0, 0.0, 1.0], "scale": [1.0, 1.0, 2.0]}]},
            {"shape": "mesh", "path": "assets/cube.obj", "location": [0.5, 0.5, 0.8], "scale": [0.2, 0.2, 0.2]},
        ],
        "dust": {"enabled": True, "diffusion": 1e-3, "dissipation": 0.0, "air_drag": 2.0, "settling_speed": 0.05},
        "transitions": {"u_max": 2.0, "u_rel": 0.2, "rho_th": 0.02, "u_min": 0.03, "beta": 1.0,
                        "neighbourhood": 27, "alpha_min": 0.25, "alpha_max": 0.5},
        "moisture": {"gamma": 0.01, "threshold": 0.4, "hysteresis": 0.1, "evaporation": 0.0},
        "surface": {"enabled": True, "refinement": 2, "adaptivity": 0.0, "velocity": True},
        "forces": [
            {"kind": "wind", "velocity": [2.0, 0.0, 0.0], "start_frame": 1, "end_frame": 5.5,
             "particle_drag": 1.0},
            {"kind": "vortex", "center": [1.0, 0.5, 0.0], "axis": [0.0, 0.0, 1.0], "speed": 3.0, "radius": 0.25,
             "updraft": 1.0, "inflow": 0.5},
            {"kind": "explosion", "center": [1.0, 0.5, 0.3], "frame": 3, "strength": 5.0, "radius": 0.4},
        ],
    }


def minimal_scene() -> dict:
    return {"domain": {"min": [0, 0, 0], "max": [1, 1, 1]}, "materials": {"w": {"kind": "liquid"}},
            "emitters": [{"material": "w", "shape": "sphere", "center": [0.5, 0.5, 0.5], "radius": 0.25}]}


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """The scene folder, with the meshes the scenes name (and a symlink out of it)."""
    root = tmp_path_factory.mktemp("fuzz")
    (root / "outside.obj").write_text(CUBE_OBJ)
    here = root / "scenes"
    (here / "assets").mkdir(parents=True)
    (here / "cube.obj").write_text(CUBE_OBJ)
    (here / "assets" / "cube.obj").write_text(CUBE_OBJ)
    (here / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (here / "nan.obj").write_text(CUBE_OBJ.replace("v 0.5 0.5 0.5", "v nan 0.5 0.5"))
    (here / "badindex.obj").write_text(CUBE_OBJ + "f 1 2 99\n")
    (here / "empty.obj").write_text("")
    (here / "garbage.stl").write_bytes(b"solid \x00\xff\xfe garbage\n" * 3)
    (here / "folder.obj").mkdir()
    (here / "escape.obj").symlink_to(root / "outside.obj")
    (here / "loop.obj").symlink_to(here / "loop.obj")
    return here


def check_loaded(scene: Scene, folder: Path) -> None:
    """An accepted scene makes sense: finite numbers, a real grid, emitters in the domain,
    meshes inside the scene's folder."""

    def walk(value, where):
        if dataclasses.is_dataclass(value):
            for f in dataclasses.fields(value):
                walk(getattr(value, f.name), f"{where}.{f.name}")
        elif isinstance(value, dict):
            for k, v in value.items():
                walk(v, f"{where}.{k}")
        elif isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                walk(v, f"{where}[{i}]")
        elif isinstance(value, float):
            assert math.isfinite(value), f"{where} = {value}"

    walk(scene, "scene")
    assert min(scene.domain.shape) >= 3 and scene.domain.dx > 0
    for e in scene.emitters:
        assert e.material in scene.materials
    for s in [e.shape for e in scene.emitters] + [c.shape for c in scene.colliders]:
        if s.kind == "mesh":
            assert s.path.is_relative_to(folder.resolve()) and s.path.is_file(), s.path
            points, triangles = load_triangle_mesh(s.path)
            assert np.isfinite(points).all() and points.shape[1] == 3 and len(triangles)
            assert 0 <= triangles.min() and triangles.max() < len(points)


_TOKEN = re.compile(r'\.?(?:"((?:[^"\\]|\\.)*)"|([A-Za-z0-9_-]+))|\[(\d+)\]')


def key_parts(key: str) -> list:
    """``emitters[0].path`` -> ["emitters", 0, "path"]; ``materials."my water"`` -> [..., "my water"]."""
    parts, pos = [], 0
    while pos < len(key):
        m = _TOKEN.match(key, pos)
        assert m, f"cannot parse the key {key!r} at {pos}"
        quoted, bare, index = m.groups()
        parts.append(int(index) if index is not None else bare if bare is not None else unescape(quoted))
        pos = m.end()
    return parts


_ESCAPES = {"n": "\n", "t": "\t", "r": "\r", "b": "\b", "f": "\f", '"': '"', "\\": "\\", "/": "/"}


def unescape(quoted: str) -> str:
    """The text of a quoted key in a message: JSON escapes and TOML's ``\\UXXXXXXXX``."""
    out, i = [], 0
    while i < len(quoted):
        if quoted[i] != "\\":
            out.append(quoted[i])
            i += 1
            continue
        code = quoted[i + 1]
        if code in "uU":
            digits = 4 if code == "u" else 8
            out.append(chr(int(quoted[i + 2: i + 2 + digits], 16)))
            i += 2 + digits
        else:
            out.append(_ESCAPES[code])
            i += 2
    return "".join(out)


def names_a_key(key: str, data: dict | None) -> None:
    """``key`` is in ``data``, or is the missing key of a table that is."""
    if data is None:
        return
    node = data
    parts = key_parts(key)
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(part, int):
            assert isinstance(node, list) and part < len(node), key
        elif last:
            assert isinstance(node, dict), key  # the key or a missing key of this table
            return
        else:
            assert isinstance(node, dict) and part in node, key
        node = node[part]


def check(path: Path, folder: Path, data: dict | None = None) -> str:
    """load_scene(path) returns a sane scene or raises one good SceneError line; which one."""
    try:
        scene = load_scene(path)
    except SceneError as err:
        text = str(err)
        assert len(text.splitlines()) == 1 and "\n" not in text and "\r" not in text, repr(text)
        assert text == f"{path}: {err.key}: {err.message}", repr(text)
        assert err.key and err.message.strip(), repr(text)
        if err.key == "(syntax)":
            assert "line" in err.message, repr(text)
        elif err.key != "(file)":
            names_a_key(err.key, data)
        return "rejected"
    check_loaded(scene, folder)
    return "loaded"


def test_the_base_scenes_load(folder):
    for data in (full_scene(), minimal_scene()):
        path = folder / "scene.toml"
        path.write_text(to_toml(data))
        assert check(path, folder, data) == "loaded"


# --- mutations ---------------------------------------------------------------------------------

NASTY_FLOATS = [math.nan, math.inf, -math.inf, 0.0, -0.0, 5e-324, 1e-300, -1e-300, 1e-9, 0.5, -1.0, 1.0,
                3.0, 1e5, 1e9, 3.4e38, 3.5e38, -3.5e38, 1e300, -1e300, 1.7976931348623157e308]
NASTY_INTS = [0, -1, 1, 2, 3, 4, 8, 27, 64, 1025, 10**5, 2**31, 2**63 - 1, -(2**63), 10**30, -(10**30), 10**400]
NASTY_STRINGS = ["", " ", "box", "sphere", "mesh", "liquid", "granular", "dry_sand", "mud", "wind", "vortex",
                 "explosion", "apic", "cuda", "water", "sand", "cube.obj", "assets/cube.obj", "../outside.obj",
                 "assets/../../outside.obj", "/etc/passwd", "escape.obj", "loop.obj", "flat.obj", "nan.obj",
                 "badindex.obj", "empty.obj", "garbage.stl", "folder.obj", "nope.obj", "a\x00b.obj",
                 "x" * 5000 + ".obj", "line\nbreak", "\u2028", "caf\u00e9", "\U0001f600", "nan", "inf", "1e3"]
NASTY_KEYS = ["x", "", " ", "Kind", "radius", "min", "path", "frame", "keyframes", "enabled", "emitters",
              "a.b", "\u2028", "\x85", "\x1f", "\U0001f600", "k" * 200]

text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=12)
scalars = st.one_of(
    st.booleans(),
    st.sampled_from(NASTY_INTS),
    st.integers(),
    st.sampled_from(NASTY_FLOATS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(NASTY_STRINGS),
    text,
    st.datetimes(timezones=st.just(datetime.timezone.utc)),
    st.dates(),
    st.times(),
)
numbers = st.one_of(st.sampled_from(NASTY_FLOATS), st.sampled_from(NASTY_INTS), st.floats(-10, 10))
vectors = st.lists(numbers, min_size=0, max_size=5)
values = st.one_of(
    scalars,
    vectors,
    st.lists(numbers, min_size=3, max_size=3),
    st.recursive(scalars, lambda inner: st.lists(inner, max_size=3) | st.dictionaries(text, inner, max_size=3),
                 max_leaves=6),
)


def all_paths(node, prefix=()):
    """Every place in the document: (path, value)."""
    if prefix:
        yield prefix, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from all_paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from all_paths(v, prefix + (i,))


def parent_of(data, path):
    node = data
    for p in path[:-1]:
        node = node[p]
    return node


def perturbed(value, draw):
    """A value near ``value``: the same type, extreme."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        factor = draw(st.sampled_from([-1, 0, 1e-9, 1e5, 1e300, math.nan, math.inf, -1e-300]))
        if isinstance(value, int) and draw(st.booleans()):
            return draw(st.sampled_from([0, -1, value + 1, value - 1, value * 10**5, 10**5, 2**63 - 1]))
        return value * factor if value else factor
    if isinstance(value, list) and value and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                 for x in value):
        out = list(value)
        out[draw(st.integers(0, len(out) - 1))] = draw(numbers)
        return out
    return draw(values)


SPECIALS = [
    ("domain.max", lambda d: d["domain"]["min"]),  # an empty domain
    ("domain", lambda d: {**d["domain"], "min": d["domain"]["max"], "max": d["domain"]["min"]}),  # inverted
    ("domain.resolution", lambda d: 0),
    ("domain.resolution", lambda d: 10**5),
    ("domain.resolution", lambda d: 3),
    ("domain.max", lambda d: [1e300, 1e300, 1e300]),
    ("domain.min", lambda d: [-1e308, -1e308, -1e308]),
    ("domain.max", lambda d: [1e-300, 1e-300, 1e-300]),
    ("emitters.0.location", lambda d: [10.0, 10.0, 10.0]),  # outside the domain
    ("emitters.0.location", lambda d: [-0.1, 0.0, 0.0]),
    ("emitters.0.scale", lambda d: [1e300, 1e300, 1e300]),
    ("emitters.0", lambda d: {"material": "water", "shape": "box", "min": [-1e308] * 3, "max": [1e308] * 3,
                              "scale": [2.0, 2.0, 2.0], "rotation_euler": [0.0, 0.0, 0.5]}),
    ("emitters.1", lambda d: {"material": "sand", "shape": "box", "min": d["domain"]["min"],
                              "max": d["domain"]["max"]}),  # fills everything
    ("emitters.1.radius", lambda d: 1e300),
    ("emitters.2.path", lambda d: "escape.obj"),
    ("emitters.2.path", lambda d: "nan.obj"),
    ("emitters.2.keyframes.1.location", lambda d: [10.0, 0.5, 0.5]),
    ("colliders.0.scale", lambda d: [1e300, 1e300, 1e300]),
    ("colliders.0.location", lambda d: [1e300, 0.0, 0.0]),
    ("colliders.1.keyframes.1.frame", lambda d: 1),
    ("colliders.1.keyframes.1.frame", lambda d: math.nan),
    ("colliders.2", lambda d: {"shape": "box", "min": d["domain"]["min"], "max": d["domain"]["max"]}),
    ("forces.1.axis", lambda d: [0.0, 0.0, 0.0]),
    ("forces.1.axis", lambda d: [1e300, 1e300, 1e300]),
    ("forces.1.axis", lambda d: [5e-324, 0.0, 0.0]),
    ("forces.2.center", lambda d: [-1.0, 0.5, 0.5]),
    ("transitions.neighbourhood", lambda d: 8),
    ("scene.frames", lambda d: 1),
    ("materials", lambda d: {}),
    ("emitters", lambda d: []),
]


#: The declared sections a top-level table's keys come from (the shape and transform keys too).
DECLARED = {"scene": [schema.SCENE], "domain": [schema.DOMAIN], "solver": [schema.SOLVER],
            "materials": [schema.MATERIAL], "dust": [schema.DUST], "transitions": [schema.TRANSITIONS],
            "moisture": [schema.MOISTURE], "surface": [schema.SURFACE], "forces": list(schema.FORCES.values()),
            **{table: [section, schema.TRANSFORM, *schema.SHAPES.values()]
               for table, section in (("emitters", schema.EMITTER), ("colliders", schema.COLLIDER))}}


def declared_range(path):
    """The declared range of the key at ``path``, if it has bounds."""
    for section in DECLARED.get(path[0], ()):
        if isinstance(path[-1], str) and path[-1] in section.names:
            within = section[path[-1]].range
            return within if within is not None and (within.lo is not None or within.hi is not None) else None
    return None


def edges(within) -> list:
    """A declared range's bounds and the numbers just beyond them."""
    out = []
    for bound, outward in ((within.lo, -math.inf), (within.hi, math.inf)):
        if bound is not None:
            out += [bound, math.nextafter(bound, outward), bound + (1 if outward > 0 else -1)]
    return out


@st.composite
def mutated_scene(draw) -> dict:
    data = draw(st.sampled_from([full_scene, full_scene, minimal_scene]))()
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p, _ in all_paths(data)]
        op = draw(st.sampled_from(["replace", "perturb", "delete", "unknown", "special", "special", "number",
                                   "number", "shape", "mesh", "edge", "edge"]))
        if op == "edge":  # a declared key at a bound of its declared range, or just beyond it
            leaves = [(p, r) for p, _ in all_paths(data) if (r := declared_range(p)) is not None]
            if leaves:
                path, within = draw(st.sampled_from(leaves))
                parent_of(data, path)[path[-1]] = draw(st.sampled_from(edges(within)))
            continue
        if op == "number":  # a number, or one of a vector's, made extreme
            leaves = [p for p, v in all_paths(data) if isinstance(v, (int, float)) and not isinstance(v, bool)]
            if leaves:
                path = draw(st.sampled_from(leaves))
                parent_of(data, path)[path[-1]] = draw(st.sampled_from(NASTY_FLOATS + NASTY_INTS))
            continue
        shapes = [v for _, v in all_paths(data) if isinstance(v, dict) and "shape" in v]
        if op in ("shape", "mesh") and shapes:
            table = draw(st.sampled_from(shapes))
            if op == "shape":  # another kind of shape, with the keys of the old one
                table["shape"] = draw(st.sampled_from(["box", "sphere", "mesh", "cone", "BOX"]))
            else:
                table["shape"], table["path"] = "mesh", draw(st.sampled_from(NASTY_STRINGS))
                for key in ("min", "max", "center", "radius"):
                    table.pop(key, None)
            continue
        if op == "special":
            dotted, make = draw(st.sampled_from(SPECIALS))
            path = tuple(int(p) if p.isdigit() else p for p in dotted.split("."))
            try:
                parent_of(data, path)[path[-1]] = make(data)
            except (KeyError, IndexError, TypeError):
                pass  # not in this scene (or mutated away)
            continue
        path = draw(st.sampled_from(paths))
        parent, last = parent_of(data, path), path[-1]
        if op == "replace":
            parent[last] = draw(values)
        elif op == "perturb":
            parent[last] = perturbed(parent[last], draw)
        elif op == "delete":
            del parent[last]
        else:  # an unknown (or misplaced) key in a table on the way
            tables = [p for p, v in all_paths(data) if isinstance(v, dict)] + [()]
            where = draw(st.sampled_from(tables))
            node = parent_of(data, where + ("",)) if where else data
            node[draw(st.one_of(st.sampled_from(NASTY_KEYS), text))] = draw(values)
    return data


@settings(max_examples=1000, **REPRODUCIBLE)
@given(mutated_scene())
def test_fuzzed_scene_values(folder, data):
    path = folder / "scene.toml"
    path.write_text(to_toml(data), encoding="utf-8")
    check(path, folder, data)


# --- broken text and bytes ---------------------------------------------------------------------

JUNK = ["[", "]", "[[", "]]", "{", "}", "=", '"', "'", '"""', "\n", ",", ".", "#", "\\", "\\u", "nan", "inf",
        "-", "+", "_", "0x", "1979-05-27", "\t", "\x00", "\x7f", "\ufeff", "\u2028", "a.b", "[domain]", "x = 1\n",
        "[[emitters]]\n", "emitters = 3\n", "[materials]\nw.kind = 1\n"]


@st.composite
def broken_text(draw) -> bytes:
    text = to_toml(draw(st.sampled_from([full_scene, minimal_scene]))())
    raw = text.encode()
    kind = draw(st.sampled_from(["cut", "delete", "insert", "dup", "bytes", "binary", "deep", "digits",
                                 "invalid-utf8", "nul"]))
    i = draw(st.integers(0, len(raw)))
    j = draw(st.integers(i, min(len(raw), i + 40)))
    if kind == "cut":
        return raw[:i]
    if kind == "delete":
        return raw[:i] + raw[j:]
    if kind == "insert":
        return raw[:i] + draw(st.sampled_from(JUNK)).encode() + raw[i:]
    if kind == "dup":  # a duplicated line: a key or table defined twice
        lines = text.splitlines(keepends=True)
        k = draw(st.integers(0, len(lines) - 1))
        return "".join(lines[: k + 1] + lines[k:]).encode()
    if kind == "bytes":
        return raw[:i] + draw(st.binary(min_size=1, max_size=8)) + raw[j:]
    if kind == "binary":
        return draw(st.binary(max_size=200))
    if kind == "deep":  # nesting deeper than the parser's recursion
        depth = draw(st.sampled_from([50, 500, 5000]))
        return raw[:i] + b"\nx = " + b"[" * depth + b"\n" + raw[i:]
    if kind == "digits":  # an integer longer than Python converts
        return raw + b"\n[unknown]\nbig = 1" + b"0" * draw(st.sampled_from([20, 400, 5000])) + b"\n"
    if kind == "invalid-utf8":
        return raw[:i] + draw(st.sampled_from([b"\xff", b"\xc3", b"\xed\xa0\x80", b"\xf4\x90\x80\x80"])) + raw[i:]
    return raw[:i] + b"\x00" + raw[i:]


@settings(max_examples=400, **REPRODUCIBLE)
@given(broken_text())
def test_fuzzed_scene_text(folder, raw):
    path = folder / "scene.toml"
    path.write_bytes(raw)
    check(path, folder)


@pytest.mark.parametrize("raw", [
    b"", b"\x00", b"\xff\xfe\x00\x00", b"\xef\xbb\xbf[domain]\n", "x = \u2028\n".encode(), b"[domain]\n" * 2,
    b"x = " + b"[" * 100000, b"x = " + b"{a = " * 10000, b"x = 1" + b"0" * 5000, b"x = 1" + b"_0" * 5000,
    b'"\\u2028" = 1\n', b'[materials."\\u2028"]\nkind = "liquid"\n',
], ids=lambda raw: repr(raw[:12]))
def test_known_nasty_files(folder, raw):
    path = folder / "scene.toml"
    path.write_bytes(raw)
    check(path, folder)


# --- the bake ----------------------------------------------------------------------------------


@st.composite
def hostile_scene(draw) -> dict:
    """A valid scene on a small grid that is hard on the solver. Cubes at two resolutions
    only: each new grid shape costs the kernels' compilation (some 20 s)."""
    hi = [draw(st.sampled_from([0.5, 10.0, 1e-3, 1000.0]))] * 3
    lo = [0.0, 0.0, 0.0]
    mid = [h / 2 for h in hi]
    speed = draw(st.sampled_from([0.0, 0.0, 5.0, 50.0, 1000.0]))
    data = {
        "scene": {"fps": draw(st.sampled_from([24, 1, 1000])), "frames": 2,
                  "gravity": draw(st.sampled_from([[0.0, 0.0, -9.81], [0.0, 0.0, 0.0], [0.0, 0.0, -1000.0]]))},
        "domain": {"min": lo, "max": hi, "resolution": draw(st.sampled_from([6, 8])),
                   "wall_friction": draw(st.sampled_from([0.0, 0.3, 10.0]))},
        "solver": {"transfer": draw(st.sampled_from(["apic", "flip", "pic"])), "arch": "cpu",
                   "cfl": draw(st.sampled_from([0.5, 2.0, 10.0])),
                   "max_substeps": draw(st.sampled_from([1, 4, 16]))},
        "materials": {
            "water": {"kind": "liquid", "particles_per_cell": draw(st.sampled_from([1, 8])),
                      "density": draw(st.sampled_from([1e-3, 1000.0, 100000.0]))},
            "sand": {"preset": draw(st.sampled_from(["dry_sand", "fine_powder", "gravel", "frictionless",
                                                     "mud", "concrete"])),
                     "cohesion": draw(st.sampled_from([0.0, 1e6]))},
        },
        "emitters": [
            # the whole domain, touching every wall
            {"material": draw(st.sampled_from(["water", "sand"])), "shape": "box", "min": lo, "max": hi,
             "velocity": [speed, -speed, 0.0]},
            # a sphere over it, continuous
            {"material": "sand", "shape": "sphere", "center": mid, "radius": min(mid),
             "start_frame": 1, "end_frame": 2},
        ],
        "colliders": [
            # a collider over everything, or a moving one through the middle
            draw(st.sampled_from([
                {"shape": "sphere", "center": mid, "radius": min(mid) / 2, "friction": 10.0,
                 "keyframes": [{"frame": 1}, {"frame": 2, "location": [h / 4 for h in hi]}]},
                {"shape": "mesh", "path": "cube.obj", "location": mid, "scale": [h / 3 for h in hi]},
                {"shape": "box", "min": [-h for h in hi], "max": [2 * h for h in hi]},  # no room left
            ])),
        ],
    }
    if draw(st.booleans()):
        data["dust"] = {"diffusion": draw(st.sampled_from([0.0, 10.0])), "air_drag": 1000.0}
        data["transitions"] = {"u_max": 1e-3, "u_rel": 1e-3, "rho_th": 1e-3, "u_min": 1e-4}
    if draw(st.booleans()):
        data["moisture"] = {"gamma": 10.0, "threshold": 1e-3, "evaporation": 1000.0}
        data["surface"] = {"refinement": 1, "adaptivity": 1.0}
    if draw(st.booleans()):
        data["forces"] = [{"kind": "explosion", "center": mid, "frame": 1, "strength": 10000.0, "radius": 1e9},
                          {"kind": "vortex", "center": lo, "axis": [1e-300, 0.0, 0.0], "speed": 10000.0}]
    if draw(st.integers(0, 3)) == 0:  # a near miss: refused before anything is written (and quick)
        dotted, value = draw(st.sampled_from([
            ("emitters.1.radius", min(mid) * 1.01),  # pokes out of the domain
            ("domain.resolution", 2),
            ("materials.sand.cohesion", 1e6 + 1),
            ("colliders.0.friction", math.nan),
        ]))
        *path, last = [int(p) if p.isdigit() else p for p in dotted.split(".")]
        parent_of(data, (*path, last))[last] = value
    return data


def blow_up() -> dict:
    """A scene the solver gives up on in frame 2: 1000 m/s in 0.5 m with one substep a second."""
    return {"scene": {"fps": 1, "frames": 2},
            "domain": {"min": [0, 0, 0], "max": [0.5, 0.5, 0.5], "resolution": 6},
            "solver": {"max_substeps": 1, "arch": "cpu"}, "materials": {"water": {"kind": "liquid"}},
            "emitters": [{"material": "water", "shape": "box", "min": [0, 0, 0], "max": [0.5, 0.5, 0.5],
                          "velocity": [1000.0, -1000.0, 0.0]}]}


def readable_frames(out: Path) -> list[int]:
    from simcore.io.ply import read_particles

    frames = []
    for f in sorted((out / "particles").glob("particles_*.ply")):
        read_particles(f)
        frames.append(int(f.stem.split("_")[1]))
    return frames


# Each bake initialises Taichi and loads its kernels again (some 10-20 s on a small machine):
# a few examples here; SIMCORE_FUZZ_BAKES=N runs N of them.
@settings(max_examples=int(os.environ.get("SIMCORE_FUZZ_BAKES", "6")), **REPRODUCIBLE)
@given(hostile_scene())
@example(blow_up())
def test_fuzzed_bakes(folder, data):
    from simcore.commands.cli import main

    path = folder / "bake.toml"
    path.write_text(to_toml(data))
    out = folder / "out"
    shutil.rmtree(out, ignore_errors=True)
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        rc = main(["bake", str(path), "--out", str(out), "--frames", "1-2", "--progress", "none"])
    err = stderr.getvalue()
    assert "Traceback" not in err and stdout.getvalue() == "", err
    if rc == 0:
        assert err == ""
        assert readable_frames(out) == [1, 2]
        return
    assert rc in (2, 3), (rc, err)
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    if rc == 2:  # bad input: nothing written
        assert not out.exists() or not any(out.iterdir()), sorted(out.rglob("*"))
    else:  # 3: the solver gave up in a frame; the frames before it are kept and readable
        assert readable_frames(out) in ([], [1]), err
