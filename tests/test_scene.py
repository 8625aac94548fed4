"""Scene files: loading, defaults, and one test per validation rule (simcore.scene.load_scene)."""

from __future__ import annotations

import copy
import hashlib
import json
import math
from pathlib import Path

import pytest

from simcore.scene import Keyframe, SceneError, Transform, load_scene

REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted((REPO / "scenes").glob("*.toml"))

CUBE_OBJ = (Path(__file__).parent / "data" / "unit_cube.obj").read_text()

DELETE = object()  # a value for set_key: remove the key


# --- helpers ---------------------------------------------------------------------------------


def base() -> dict:
    """A small valid scene as a dict (domain 2 x 1 x 1 m, 10 frames)."""
    return {
        "scene": {"name": "test", "fps": 30, "frames": 10},
        "domain": {"min": [0, 0, 0], "max": [2, 1, 1]},
        "solver": {"transfer": "apic"},
        "materials": {"water": {"kind": "liquid"}},
        "emitters": [{"material": "water", "shape": "box", "min": [0.1, 0.1, 0.1], "max": [0.5, 0.5, 0.5]}],
        "colliders": [
            {
                "shape": "sphere",
                "center": [1.0, 0.5, 0.5],
                "radius": 0.2,
                "keyframes": [{"frame": 1}, {"frame": 5, "location": [0.0, 0.0, 0.1]}],
            }
        ],
    }


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


def to_toml(d: dict, prefix: str = "") -> str:
    """A minimal TOML writer: scalars and inline values, tables, arrays of tables."""
    out = []
    tables = []
    for k, v in d.items():
        is_aot = isinstance(v, list) and v and all(isinstance(x, dict) for x in v)
        if isinstance(v, dict) or is_aot:
            tables.append((k, v))
        else:
            out.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in tables:
        name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
        for item in v if isinstance(v, list) else [v]:
            out.append(f"\n[[{name}]]" if isinstance(v, list) else f"\n[{name}]")
            out.append(to_toml(item, name))
    return "\n".join(out)


def set_key(d: dict, dotted: str, value) -> None:
    """Set (or with DELETE remove) ``dotted`` (``emitters[0].min``, ``materials.water.kind``) in ``d``."""
    parts = []
    for part in dotted.split("."):
        name, _, index = part.partition("[")
        parts.append(name)
        if index:
            parts.extend(int(i) for i in index.rstrip("]").split("]["))
    node = d
    for p in parts[:-1]:
        node = node[p]
    if value is DELETE:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value


def write(tmp_path: Path, data: dict | str, name: str = "scene.toml") -> Path:
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(data if isinstance(data, str) else to_toml(data))
    return path


def scene_with(tmp_path: Path, changes: dict, name: str = "scene.toml") -> Path:
    """Write base() with ``changes`` ({dotted key: value or DELETE}) applied."""
    data = copy.deepcopy(base())
    for key, value in changes.items():
        set_key(data, key, value)
    return write(tmp_path, data, name)


def assert_error(path: Path, key: str, *fragments: str) -> str:
    """load_scene(path) raises one SceneError line naming the file and ``key`` and holding ``fragments``."""
    with pytest.raises(SceneError) as info:
        load_scene(path)
    err = info.value
    text = str(err)
    assert "\n" not in text and "\r" not in text
    assert text.startswith(f"{path}: {key}: "), text
    assert err.key == key
    for fragment in fragments:
        assert fragment in text, f"{fragment!r} not in {text!r}"
    return text


# --- valid scenes ----------------------------------------------------------------------------


def test_full_scene_loads_with_values(tmp_path):
    (tmp_path / "cube.obj").write_text(CUBE_OBJ)
    data = {
        "scene": {"name": "full", "fps": 25, "frames": 100, "gravity": [0, 0, -9.8]},
        "domain": {"min": [-1, -1, 0], "max": [1, 1, 2.0], "resolution": 32, "wall_friction": 0.5},
        "solver": {
            "transfer": "flip",
            "flip_blend": 0.9,
            "cfl": 1.5,
            "max_substeps": 16,
            "pressure_tolerance": 1e-5,
            "arch": "cpu",
        },
        "materials": {
            "water": {"kind": "liquid", "density": 998.0, "particles_per_cell": 4},
            "sand-1": {"kind": "granular", "density": 1600, "particles_per_cell": 16},
        },
        "emitters": [
            {
                "material": "sand-1",
                "shape": "sphere",
                "center": [0, 0, 0.3],
                "radius": 0.25,
                "velocity": [1, 0, 0],
                "start_frame": 3,
                "end_frame": 20,
                "location": [0.1, 0.2, 0.3],
                "rotation_euler": [0, 0, 1.5],
                "scale": [2, 2, 2],
            },
            {"material": "water", "shape": "mesh", "path": "cube.obj", "location": [0, 0, 1]},
        ],
        "colliders": [
            {
                "shape": "box",
                "min": [-0.1, -0.1, 0],
                "max": [0.1, 0.1, 0.5],
                "friction": 1.0,
                "location": [5, 0, 0],
                "keyframes": [
                    {"frame": 1},
                    {"frame": 12.5, "location": [0, 0, 0], "scale": [1, 1, 2]},
                    {"frame": 24, "rotation_euler": [0, 0, 3.14]},
                ],
            }
        ],
    }
    path = write(tmp_path, data)
    s = load_scene(path)

    assert s.path == path.absolute() and s.path.is_absolute()
    assert s.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert (s.info.name, s.info.fps, s.info.frames, s.info.gravity) == ("full", 25.0, 100, (0.0, 0.0, -9.8))
    assert isinstance(s.info.fps, float)
    assert s.domain.min == (-1.0, -1.0, 0.0) and s.domain.max == (1.0, 1.0, 2.0)
    assert all(isinstance(x, float) for x in s.domain.min)
    assert (s.domain.resolution, s.domain.wall_friction) == (32, 0.5)
    assert s.domain.dx == pytest.approx(2.0 / 32)
    sv = s.solver
    assert (sv.transfer, sv.flip_blend, sv.cfl, sv.max_substeps, sv.pressure_tolerance, sv.arch) == (
        "flip", 0.9, 1.5, 16, 1e-5, "cpu")
    assert list(s.materials) == ["water", "sand-1"]
    sand = s.materials["sand-1"]
    assert (sand.name, sand.kind, sand.density, sand.particles_per_cell) == ("sand-1", "granular", 1600.0, 16)

    sphere, mesh = s.emitters
    assert sphere.material == "sand-1" and sphere.shape.kind == "sphere"
    assert sphere.shape.center == (0.0, 0.0, 0.3) and sphere.shape.radius == 0.25
    assert sphere.shape.transform == Transform((0.1, 0.2, 0.3), (0.0, 0.0, 1.5), (2.0, 2.0, 2.0))
    assert (sphere.velocity, sphere.start_frame, sphere.end_frame) == ((1.0, 0.0, 0.0), 3, 20)
    assert sphere.continuous
    assert mesh.shape.kind == "mesh" and mesh.shape.path == (tmp_path / "cube.obj").resolve()
    assert (mesh.start_frame, mesh.end_frame) == (1, 1) and not mesh.continuous

    (col,) = s.colliders
    assert col.shape.kind == "box" and col.friction == 1.0 and col.animated
    own = Transform((5.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    assert col.shape.transform == own
    assert col.keyframes == (
        Keyframe(1.0, own),
        Keyframe(12.5, Transform((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 1.0, 2.0))),
        Keyframe(24.0, Transform((5.0, 0.0, 0.0), (0.0, 0.0, 3.14), (1.0, 1.0, 1.0))),
    )


def test_minimal_scene_gets_defaults(tmp_path):
    path = write(tmp_path, """
[domain]
min = [0, 0, 0]
max = [1, 1, 1]

[materials.water]
kind = "liquid"

[[emitters]]
material = "water"
shape = "box"
min = [0, 0, 0]
max = [1, 1, 0.5]
""", name="my_tank.toml")
    s = load_scene(path)
    assert (s.info.name, s.info.fps, s.info.frames, s.info.gravity) == ("my_tank", 24.0, 48, (0.0, 0.0, -9.81))
    assert (s.domain.resolution, s.domain.wall_friction) == (64, 0.3)
    sv = s.solver
    assert (sv.transfer, sv.flip_blend, sv.cfl, sv.max_substeps, sv.pressure_tolerance, sv.arch) == (
        "apic", 0.97, 2.0, 64, 1e-6, "auto")
    water = s.materials["water"]
    assert (water.density, water.particles_per_cell) == (1000.0, 8)
    (e,) = s.emitters
    assert e.shape.transform == Transform() and e.velocity == (0.0, 0.0, 0.0)
    assert (e.start_frame, e.end_frame) == (1, 1)
    assert s.colliders == ()


def test_collider_defaults_and_outside_domain(tmp_path):
    path = scene_with(tmp_path, {"colliders[0]": {"shape": "box", "min": [-5, -5, -1], "max": [5, 5, 0]}})
    (col,) = load_scene(path).colliders
    assert (col.friction, col.keyframes, col.animated) == (0.3, (), False)


def test_relative_path_is_made_absolute(tmp_path, monkeypatch):
    write(tmp_path, base())
    monkeypatch.chdir(tmp_path)
    s = load_scene("scene.toml")
    assert s.path == tmp_path / "scene.toml"


def test_mesh_paths_resolve_against_the_scene_folder(tmp_path, monkeypatch):
    (tmp_path / "assets").mkdir()
    (tmp_path / "assets" / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "assets" / "CUBE.OBJ").write_text(CUBE_OBJ)  # suffix check is case-insensitive
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    path = scene_with(tmp_path, {
        "emitters[0]": {"material": "water", "shape": "mesh", "path": "../assets/cube.obj",
                        "location": [0.5, 0.5, 0.5], "scale": [0.5, 0.5, 0.5]},
        "colliders[0]": {"shape": "mesh", "path": "../assets/CUBE.OBJ", "location": [3, 0, 0],
                         "keyframes": [{"frame": 1}, {"frame": 10, "location": [1, 0.5, 0]}]},
    }, name="scenes/s.toml")
    s = load_scene(path)
    assert s.emitters[0].shape.path == (tmp_path / "assets" / "cube.obj").resolve()
    assert s.colliders[0].shape.path == (tmp_path / "assets" / "CUBE.OBJ").resolve()
    assert s.emitters[0].shape.path.is_absolute()
    # an absolute path is kept as is
    abs_mesh = str(tmp_path / "assets" / "cube.obj")
    path = scene_with(tmp_path, {"emitters[0]": {"material": "water", "shape": "mesh", "path": abs_mesh,
                                                 "location": [0.5, 0.5, 0.5]}})
    assert load_scene(path).emitters[0].shape.path == Path(abs_mesh).resolve()


def test_rotation_is_blender_xyz_order(tmp_path):
    """A bar along Y, 1.6 m long, only fits the 2 x 1 x 1 m domain when turned onto X."""
    bar = {"material": "water", "shape": "box", "min": [-0.1, -0.8, -0.1], "max": [0.1, 0.8, 0.1],
           "location": [1.0, 0.5, 0.5]}
    # R = Rz @ Ry @ Rx: Ry(90 deg) keeps Y, then Rz(90 deg) takes Y onto X: fits.
    turned = dict(bar, rotation_euler=[0.0, math.pi / 2, math.pi / 2])
    load_scene(scene_with(tmp_path, {"emitters[0]": turned}))
    # Unrotated it sticks out of the domain along Y.
    assert_error(scene_with(tmp_path, {"emitters[0]": bar}), "emitters[0]", "lies outside the domain")
    # The other order (Ry @ Rz) would stand it along Z, like this turn about X: outside too.
    up = dict(bar, rotation_euler=[math.pi / 2, 0.0, 0.0])
    assert_error(scene_with(tmp_path, {"emitters[0]": up}), "emitters[0]", "lies outside the domain")


@pytest.mark.parametrize("scene", SHIPPED, ids=lambda p: p.name)
def test_shipped_scenes_load(scene):
    s = load_scene(scene)
    assert s.info.name == scene.stem
    assert s.emitters and s.materials


def test_shipped_scenes_exist_with_expected_values():
    names = {p.name for p in SHIPPED}
    assert {"dam_break.toml", "still_water.toml"} <= names
    dam = load_scene(REPO / "scenes" / "dam_break.toml")
    assert (dam.info.fps, dam.info.frames) == (24.0, 48)
    assert (dam.domain.min, dam.domain.max, dam.domain.resolution) == ((0, 0, 0), (2.0, 1.0, 1.0), 48)
    assert dam.domain.wall_friction == 0.1
    assert dam.materials["water"].kind == "liquid"
    assert dam.emitters[0].shape.min == (0.02, 0.02, 0.02) and dam.emitters[0].shape.max == (0.6, 0.98, 0.6)
    (obstacle,) = dam.colliders
    assert obstacle.shape.min == (1.2, 0.4, 0.0) and obstacle.shape.max == (1.4, 0.6, 0.35)
    assert obstacle.friction == 0.2 and not obstacle.animated
    still = load_scene(REPO / "scenes" / "still_water.toml")
    assert (still.domain.max, still.domain.resolution, still.info.frames) == ((1.0, 1.0, 1.0), 32, 24)
    assert still.emitters[0].shape.max == (1.0, 1.0, 0.4)


# --- one test per rule -----------------------------------------------------------------------

ALLOWED_TOP = "scene, domain, solver, materials, emitters, colliders"


@pytest.mark.parametrize("changes, key, fragments", [
    ({"scene.fsp": 30}, "scene.fsp", ["unknown key", "name, fps, frames, gravity", '"fsp"']),
    ({"domain.size": 1}, "domain.size", ["unknown key", "min, max, resolution, wall_friction", '"size"']),
    ({"solver.substeps": 1}, "solver.substeps", ["unknown key", "max_substeps", '"substeps"']),
    ({"materials.water.viscosity": 1}, "materials.water.viscosity",
     ["unknown key", "kind, preset, density, particles_per_cell, friction_angle, cohesion, grain_radius",
      '"viscosity"']),
    ({"emitters[0].colour": "red"}, "emitters[0].colour", ["unknown key", "material", '"colour"']),
    ({"colliders[0].velocity": [0, 0, 0]}, "colliders[0].velocity", ["unknown key", "friction", '"velocity"']),
    ({"colliders[0].keyframes[1].value": 1}, "colliders[0].keyframes[1].value",
     ["unknown key", "frame, location, rotation_euler, scale", '"value"']),
])
def test_unknown_key(tmp_path, changes, key, fragments):
    assert_error(scene_with(tmp_path, changes), key, *fragments)


@pytest.mark.parametrize("changes, key, fragments", [
    ({"emitters[0].radius": 0.1}, "emitters[0].radius", ["not a key of a box shape", "min, max", '"radius"']),
    ({"colliders[0].min": [0, 0, 0]}, "colliders[0].min", ["not a key of a sphere shape", "center, radius"]),
    ({"emitters[0].path": "a.obj"}, "emitters[0].path", ["not a key of a box shape", '"path"']),
])
def test_key_of_another_shape_kind(tmp_path, changes, key, fragments):
    assert_error(scene_with(tmp_path, changes), key, *fragments)


@pytest.mark.parametrize("table", ["dust", "transitions", "moisture", "forces"])
def test_unknown_table(tmp_path, table):
    value = [{"kind": "wind"}] if table == "forces" else {"amount": 1}
    assert_error(scene_with(tmp_path, {table: value}), table, "unknown top-level table", ALLOWED_TOP, f'"{table}"')


def test_unknown_top_level_key(tmp_path):
    assert_error(scene_with(tmp_path, {"fps": 24}), "fps", ALLOWED_TOP, '"fps"')


@pytest.mark.parametrize("changes, key, fragments", [
    ({"scene.fps": "24"}, "scene.fps", ["must be a number", '"24" (string)', "(0, 1000]"]),
    ({"scene.frames": 10.0}, "scene.frames", ["must be an integer", "10.0 (float)", "[1, 100000]"]),
    ({"scene.name": 5}, "scene.name", ["string", "5 (integer)"]),
    ({"scene.name": ""}, "scene.name", ["non-empty string", '""']),
    ({"scene.gravity": -9.81}, "scene.gravity", ["array of 3 numbers", "-9.81 (float)"]),
    ({"domain.min": [0, 0]}, "domain.min", ["array of 3 numbers", "[0, 0] (array)"]),
    ({"domain.max": [1, 1, 1, 1]}, "domain.max", ["array of 3 numbers", "[1, 1, 1, 1]"]),
    ({"domain.max": [2, "1", 1]}, "domain.max", ["array of 3 numbers", '[2, "1", 1]']),
    ({"domain.resolution": "64"}, "domain.resolution", ["must be an integer", '"64" (string)', "[4, 1024]"]),
    ({"solver.transfer": 1}, "solver.transfer", ['"apic", "flip", "pic"', "1 (integer)"]),
    ({"solver": 3}, "solver", ["must be a table", "3 (integer)"]),
    ({"scene": [1, 2]}, "scene", ["must be a table", "[1, 2]"]),
    ({"emitters": {"material": "water"}}, "emitters", ["must be an array of tables", "[[emitters]]"]),
    ({"colliders[0].keyframes": [1, 5]}, "colliders[0].keyframes", ["array of tables", "[1, 5]"]),
    ({"emitters[0].material": ["water"]}, "emitters[0].material", ["string", '["water"] (array)']),
    ({"materials.water": "liquid"}, "materials.water", ["must be a table", '"liquid" (string)']),
])
def test_wrong_type(tmp_path, changes, key, fragments):
    assert_error(scene_with(tmp_path, changes), key, *fragments)


@pytest.mark.parametrize("changes, key, fragments", [
    ({"scene.fps": True}, "scene.fps", ["must be a number", "true (boolean)", "(0, 1000]"]),
    ({"scene.frames": True}, "scene.frames", ["must be an integer", "true (boolean)", "[1, 100000]"]),
    ({"domain.max": [2, True, 1]}, "domain.max", ["array of 3 numbers", "[2, true, 1]"]),
    ({"domain.wall_friction": False}, "domain.wall_friction", ["false (boolean)", "[0, 10]"]),
    ({"materials.water.particles_per_cell": True}, "materials.water.particles_per_cell",
     ["true (boolean)", "[1, 64]"]),
    ({"colliders[0].radius": True}, "colliders[0].radius", ["true (boolean)", "> 0"]),
])
def test_bool_is_not_a_number(tmp_path, changes, key, fragments):
    assert_error(scene_with(tmp_path, changes), key, *fragments)


@pytest.mark.parametrize("changes, key, fragments", [
    ({"scene.fps": math.nan}, "scene.fps", ["must be finite", "nan", "(0, 1000]"]),
    ({"scene.gravity": [0, 0, -math.inf]}, "scene.gravity", ["must be finite", "-inf"]),
    ({"colliders[0].keyframes[1].frame": math.inf}, "colliders[0].keyframes[1].frame", ["finite", "inf"]),
])
def test_nan_and_inf_are_rejected(tmp_path, changes, key, fragments):
    assert_error(scene_with(tmp_path, changes), key, *fragments)


@pytest.mark.parametrize("key, value, allowed", [
    ("scene.fps", 0, "(0, 1000]"),
    ("scene.fps", 1000.5, "(0, 1000]"),
    ("scene.frames", 0, "[1, 100000]"),
    ("scene.frames", 100001, "[1, 100000]"),
    ("domain.resolution", 3, "[4, 1024]"),
    ("domain.resolution", 1025, "[4, 1024]"),
    ("domain.wall_friction", -0.1, "[0, 10]"),
    ("domain.wall_friction", 10.5, "[0, 10]"),
    ("solver.flip_blend", 1.5, "[0, 1]"),
    ("solver.cfl", 0, "(0, 10]"),
    ("solver.cfl", 11, "(0, 10]"),
    ("solver.max_substeps", 0, "[1, 10000]"),
    ("solver.pressure_tolerance", 0, "(0, 0.1]"),
    ("solver.pressure_tolerance", 0.5, "(0, 0.1]"),
    ("materials.water.density", 0, "(0, 100000]"),
    ("materials.water.density", 200000, "(0, 100000]"),
    ("materials.water.particles_per_cell", 0, "[1, 64]"),
    ("materials.water.particles_per_cell", 65, "[1, 64]"),
    ("emitters[0].start_frame", 0, "[1, 10]"),
    ("emitters[0].start_frame", 11, "[1, 10]"),  # the scene has 10 frames
    ("colliders[0].friction", 11, "[0, 10]"),
    ("colliders[0].friction", -1, "[0, 10]"),
    ("colliders[0].radius", 0, "> 0"),
    ("colliders[0].radius", -0.5, "> 0"),
])
def test_out_of_range(tmp_path, key, value, allowed):
    assert_error(scene_with(tmp_path, {key: value}), key, "out of range", allowed, f"got: {value}")


@pytest.mark.parametrize("key", ["emitters[0].scale", "colliders[0].keyframes[1].scale"])
def test_scale_must_be_positive(tmp_path, key):
    assert_error(scene_with(tmp_path, {key: [1, 0, 1]}), key, "each > 0", "[1, 0, 1]")


@pytest.mark.parametrize("key, value, allowed", [
    ("solver.transfer", "mpm", '"apic", "flip", "pic"'),
    ("solver.arch", "tpu", '"auto", "cpu", "cuda", "vulkan", "metal"'),
    ("materials.water.kind", "sand", '"liquid", "granular"'),
    ("emitters[0].shape", "cone", '"box", "sphere", "mesh"'),
    ("colliders[0].shape", "Box", '"box", "sphere", "mesh"'),
])
def test_bad_enum(tmp_path, key, value, allowed):
    assert_error(scene_with(tmp_path, {key: value}), key, "unknown value", allowed, f'"{value}"')


@pytest.mark.parametrize("key, allowed", [
    ("domain", "a table [domain]"),
    ("domain.min", "array of 3 numbers"),
    ("domain.max", "array of 3 numbers"),
    ("materials", "a table [materials]"),
    ("materials.water.kind", '"liquid", "granular"'),
    ("emitters", "[[emitters]]"),
    ("emitters[0].material", "string"),
    ("emitters[0].shape", '"box", "sphere", "mesh"'),
    ("emitters[0].max", "array of 3 numbers"),
    ("colliders[0].radius", "> 0"),
    ("colliders[0].keyframes[0].frame", "a number"),
])
def test_missing_required_key(tmp_path, key, allowed):
    assert_error(scene_with(tmp_path, {key: DELETE}), key, "missing required key", allowed, "got: nothing")


def test_missing_mesh_path(tmp_path):
    path = scene_with(tmp_path, {"emitters[0]": {"material": "water", "shape": "mesh"}})
    assert_error(path, "emitters[0].path", "missing required key", "string")


def test_at_least_one_material_and_emitter(tmp_path):
    assert_error(scene_with(tmp_path, {"materials": {}}), "materials", "at least one material", "got: none")
    assert_error(scene_with(tmp_path, {"emitters": []}), "emitters", "at least one", "[[emitters]]", "got: none")


def test_bad_material_name(tmp_path):
    path = scene_with(tmp_path, {"materials": {"my water": {"kind": "liquid"}}})
    assert_error(path, 'materials."my water"', "invalid material name", "letters, digits", '"my water"')


def test_domain_max_must_exceed_min(tmp_path):
    path = scene_with(tmp_path, {"domain.max": [2, 0, 1]})
    assert_error(path, "domain.max", "greater than domain.min", "[0, 0, 0]", "got: [2, 0, 1]")


def test_box_max_must_exceed_min(tmp_path):
    path = scene_with(tmp_path, {"emitters[0].max": [0.5, 0.05, 0.5]})
    assert_error(path, "emitters[0].max", "greater than min", "[0.1, 0.1, 0.1]", "got: [0.5, 0.05, 0.5]")


def _mesh_emitter(path: str) -> dict:
    return {"emitters[0]": {"material": "water", "shape": "mesh", "path": path, "location": [0.5, 0.5, 0.5]}}


def test_missing_mesh_file(tmp_path):
    path = scene_with(tmp_path, _mesh_emitter("nope.obj"))
    assert_error(path, "emitters[0].path", "mesh file not found", ".obj/.ply/.stl", str(tmp_path / "nope.obj"))


@pytest.mark.parametrize("name", ["cube.fbx", "cube", "cube.obj.txt"])
def test_bad_mesh_suffix(tmp_path, name):
    (tmp_path / name).write_text(CUBE_OBJ)
    path = scene_with(tmp_path, _mesh_emitter(name))
    assert_error(path, "emitters[0].path", "unsupported mesh file type", ".obj, .ply, .stl", f'"{name}"')


@pytest.mark.parametrize("name, text", [("points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"), ("junk.stl", "junk\n")])
def test_unloadable_mesh(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    path = scene_with(tmp_path, {"colliders[0]": {"shape": "mesh", "path": name}})
    assert_error(path, "colliders[0].path", "cannot load mesh", "with faces", str(tmp_path / name))


@pytest.mark.parametrize("emitter", [
    {"shape": "box", "min": [1.5, 0.5, 0.5], "max": [2.5, 0.9, 0.9]},
    {"shape": "box", "min": [-0.2, -0.2, -0.2], "max": [0.2, 0.2, 0.2], "location": [0.3, 0.5, 0.5],
     "scale": [2, 1, 1]},  # fits unscaled; the scale takes it past x = 0
    {"shape": "box", "min": [-0.2, -0.2, -0.2], "max": [0.2, 0.2, 0.2], "location": [0.25, 0.5, 0.5],
     "rotation_euler": [0, 0, math.pi / 4]},  # fits unrotated; the 45 degree turn takes it past x = 0
    {"shape": "sphere", "center": [0.3, 0.5, 0.5], "radius": 0.2, "scale": [1, 1.6, 1]},
    {"shape": "sphere", "center": [0, 0, 0], "radius": 0.2, "location": [1, 0.5, 0.9]},
    {"shape": "mesh", "path": "cube.obj", "location": [1, 0.5, 0.5], "scale": [1, 1.2, 1]},
], ids=["box", "scaled-box", "rotated-box", "scaled-sphere", "moved-sphere", "scaled-mesh"])
def test_emitter_outside_domain(tmp_path, emitter):
    (tmp_path / "cube.obj").write_text(CUBE_OBJ)
    path = scene_with(tmp_path, {"emitters[0]": {"material": "water", **emitter}})
    assert_error(path, "emitters[0]", "lies outside the domain", "within the domain [0, 0, 0] .. [2, 1, 1]",
                 "got: bounds [")


def test_emitter_inside_domain_before_transform(tmp_path):
    """The un-transformed versions of the rotated and scaled boxes above do fit."""
    box = {"material": "water", "shape": "box", "min": [-0.2, -0.2, -0.2], "max": [0.2, 0.2, 0.2]}
    load_scene(scene_with(tmp_path, {"emitters[0]": dict(box, location=[0.25, 0.5, 0.5])}))
    load_scene(scene_with(tmp_path, {"emitters[0]": dict(box, location=[0.3, 0.5, 0.5])}))


def test_emitter_may_touch_domain_walls(tmp_path):
    path = scene_with(tmp_path, {"emitters[0].min": [0, 0, 0], "emitters[0].max": [2, 1, 1 + 1e-7]})
    load_scene(path)


def test_undefined_material(tmp_path):
    path = scene_with(tmp_path, {"materials.sand": {"kind": "granular"}, "emitters[0].material": "mud"})
    assert_error(path, "emitters[0].material", "undefined material", '"water", "sand"', 'got: "mud"')


def test_end_frame_before_start_frame(tmp_path):
    path = scene_with(tmp_path, {"emitters[0].start_frame": 5, "emitters[0].end_frame": 3})
    assert_error(path, "emitters[0].end_frame", "out of range", ">= 5", "got: 3")


@pytest.mark.parametrize("frames", [[1, 5, 5], [1, 5, 2]])
def test_keyframes_must_increase(tmp_path, frames):
    path = scene_with(tmp_path, {"colliders[0].keyframes": [{"frame": f} for f in frames]})
    assert_error(path, "colliders[0].keyframes[2].frame", "strictly increasing", "> 5", f"got: {frames[2]}")


def test_syntax_error(tmp_path):
    path = write(tmp_path, "[domain\nmin = [0, 0, 0]\n")
    text = assert_error(path, "(syntax)", "line 1")
    assert text.startswith(f"{path}: (syntax): ")


def test_invalid_utf8(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_bytes(b'[scene]\nname = "\xff"\n')
    assert_error(path, "(syntax)")


def test_file_not_found(tmp_path):
    path = tmp_path / "missing.toml"
    assert assert_error(path, "(file)", "not found") == f"{path}: (file): not found"


def test_directory_is_not_a_scene(tmp_path):
    assert_error(tmp_path, "(file)")


def test_documented_example_scene_loads(tmp_path):
    """The complete example at the end of docs/scene-format.md is a valid scene."""
    text = (REPO / "docs" / "scene-format.md").read_text()
    example = text.rsplit("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "assets").mkdir()
    (tmp_path / "assets" / "paddle.obj").write_text(CUBE_OBJ.replace("0.5", "0.1"))
    s = load_scene(write(tmp_path, example, "tap.toml"))
    assert s.info.name == "tap" and set(s.materials) == {"water", "sand"}
    assert s.emitters[1].continuous and s.colliders[0].animated


# --- CLI (simcore.cli; its contract is tested here, it may land later) -----------------------


@pytest.fixture
def cli_main():
    from simcore.cli import main

    return main


def _expected_error(path: Path) -> str:
    with pytest.raises(SceneError) as info:
        load_scene(path)
    return f"error: {info.value}"


def _bad_scenes(tmp_path: Path) -> list[Path]:
    return [
        scene_with(tmp_path / "a", {"scene.fps": 0}),
        scene_with(tmp_path / "b", {"emitters[0].material": "mud"}),
        write(tmp_path / "c", "[domain\n"),
        tmp_path / "missing.toml",
    ]


def test_cli_validate_good_scene(cli_main, capsys):
    rc = cli_main(["validate", str(REPO / "scenes" / "dam_break.toml")])
    out, err = capsys.readouterr()
    assert rc == 0
    assert out.strip() and len(out.splitlines()) <= 40
    assert "Traceback" not in out + err and "error" not in err


def test_cli_validate_bad_scene(cli_main, capsys, tmp_path):
    for path in _bad_scenes(tmp_path):
        expected = _expected_error(path)
        rc = cli_main(["validate", str(path)])
        out, err = capsys.readouterr()
        assert rc == 2, path
        assert err.strip() == expected
        assert "Traceback" not in out + err


def test_cli_bake_bad_scene_creates_nothing(cli_main, capsys, tmp_path):
    for i, path in enumerate(_bad_scenes(tmp_path)):
        out_dir = tmp_path / f"out{i}"
        expected = _expected_error(path)
        rc = cli_main(["bake", str(path), "--out", str(out_dir)])
        out, err = capsys.readouterr()
        assert rc == 2, path
        assert err.strip() == expected
        assert "Traceback" not in out + err
        assert not out_dir.exists()


def test_a_grid_too_thin_for_the_solver(tmp_path):
    """1 x 1 x 0.05 m at 16 cells on the longest axis is one cell thick: refused."""
    path = scene_with(tmp_path, {"domain.max": [1, 1, 0.05], "domain.min": [0, 0, 0], "domain.resolution": 16,
                                 "emitters": [{"material": "water", "shape": "box", "min": [0.1, 0.1, 0.0],
                                               "max": [0.5, 0.5, 0.05]}], "colliders": DELETE})
    assert_error(path, "domain.resolution", "16x16x1 cells", "at least 3", "got: 16")


# --- granular materials ----------------------------------------------------------------------


def test_granular_preset_sets_defaults_and_keys_override(tmp_path):
    from simcore.presets import PRESETS

    s = load_scene(scene_with(tmp_path, {"materials.sand": {"preset": "gravel", "cohesion": 7.5}}))
    sand = s.materials["sand"]
    gravel = PRESETS["gravel"]
    assert (sand.kind, sand.preset) == ("granular", "gravel")
    assert (sand.density, sand.friction_angle, sand.cohesion) == (gravel.density, gravel.friction_angle, 7.5)
    assert sand.grain_radius is None


def test_granular_keys_and_their_defaults(tmp_path):
    s = load_scene(scene_with(tmp_path, {"materials.sand": {"kind": "granular", "friction_angle": 40,
                                                            "grain_radius": 0.002}}))
    sand = s.materials["sand"]
    assert (sand.friction_angle, sand.cohesion, sand.grain_radius, sand.density) == (40.0, 0.0, 0.002, 1000.0)


@pytest.mark.parametrize("changes, key, fragments", [
    ({"materials.water.friction_angle": 30}, "materials.water.friction_angle",
     ["only granular materials have it (this one is liquid)", 'kind = "granular"', "friction_angle = 30"]),
    ({"materials.water.cohesion": 1}, "materials.water.cohesion", ["only granular materials"]),
    ({"materials.sand": {"preset": "wet_clay"}}, "materials.sand.preset",
     ["unknown value", '"dry_sand", "fine_powder", "gravel", "frictionless"', '"wet_clay" (string)']),
    ({"materials.sand": {"preset": "dry_sand", "kind": "liquid"}}, "materials.sand.kind",
     ["a preset is a granular material", '"liquid"']),
    ({"materials.sand": {"kind": "granular", "friction_angle": 90}}, "materials.sand.friction_angle",
     ["out of range", "[0, 89]", "90"]),
    ({"materials.sand": {"kind": "granular", "friction_angle": -1}}, "materials.sand.friction_angle",
     ["out of range", "[0, 89]"]),
    ({"materials.sand": {"kind": "granular", "cohesion": -5}}, "materials.sand.cohesion",
     ["out of range", "[0, 1000000]"]),
    ({"materials.sand": {"kind": "granular", "grain_radius": 0}}, "materials.sand.grain_radius",
     ["out of range", "(0, 1]"]),
    ({"materials.sand": {"kind": "granular", "friction_angle": "steep"}}, "materials.sand.friction_angle",
     ["must be a number", '"steep" (string)']),
])
def test_bad_granular_values(tmp_path, changes, key, fragments):
    assert_error(scene_with(tmp_path, changes), key, *fragments)


def test_shipped_granular_scenes_are_valid():
    for name in ("sand_horse", "sand_pour", "silo"):
        scene = load_scene(Path(__file__).parent.parent / "scenes" / f"{name}.toml")
        assert any(m.kind == "granular" for m in scene.materials.values())
