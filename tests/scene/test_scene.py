"""Scene files: loading, defaults, and one test per validation rule (simcore.scene.load_scene)."""

from __future__ import annotations

import copy
import hashlib
import math
from pathlib import Path

import pytest
from support import to_toml

from simcore.scene import (
    DustSettings,
    Explosion,
    Keyframe,
    SceneError,
    Transform,
    TransitionSettings,
    Vortex,
    Wind,
    load_scene,
    schema,
)

REPO = Path(__file__).resolve().parents[2]
# every scene file shipped (the gallery's registry is no scene)
SHIPPED = sorted(p for p in (REPO / "scenes").glob("*.toml") if p.name != "gallery.toml")

CUBE_OBJ = (Path(__file__).resolve().parents[1] / "data" / "unit_cube.obj").read_text()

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
        "scene": {"name": "full", "fps": 25, "frames": 100, "gravity": [0, 0, -9.8], "seed": 2**31 - 1},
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
    assert s.info.seed == 2**31 - 1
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
    assert s.info.seed == 0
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
    (tmp_path / "scenes" / "assets").mkdir(parents=True)
    (tmp_path / "scenes" / "assets" / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "scenes" / "assets" / "CUBE.OBJ").write_text(CUBE_OBJ)  # suffix check is case-insensitive
    (tmp_path / "elsewhere" / "assets").mkdir(parents=True)  # the working directory's are not used
    monkeypatch.chdir(tmp_path / "elsewhere")
    path = scene_with(tmp_path, {
        "emitters[0]": {"material": "water", "shape": "mesh", "path": "assets/cube.obj",
                        "location": [0.5, 0.5, 0.5], "scale": [0.5, 0.5, 0.5]},
        "colliders[0]": {"shape": "mesh", "path": "assets/CUBE.OBJ", "location": [3, 0, 0],
                         "keyframes": [{"frame": 1}, {"frame": 10, "location": [1, 0.5, 0]}]},
    }, name="scenes/s.toml")
    s = load_scene(path)
    assert s.emitters[0].shape.path == (tmp_path / "scenes" / "assets" / "cube.obj").resolve()
    assert s.colliders[0].shape.path == (tmp_path / "scenes" / "assets" / "CUBE.OBJ").resolve()
    assert s.emitters[0].shape.path.is_absolute()
    # an absolute path (inside the scene's folder) is kept as is
    abs_mesh = str(tmp_path / "scenes" / "assets" / "cube.obj")
    path = scene_with(tmp_path, {"emitters[0]": {"material": "water", "shape": "mesh", "path": abs_mesh,
                                                 "location": [0.5, 0.5, 0.5]}}, name="scenes/s.toml")
    assert load_scene(path).emitters[0].shape.path == Path(abs_mesh).resolve()


# --- paths stay inside the scene's folder ------------------------------------------------------


@pytest.fixture
def confined(tmp_path) -> Path:
    """``tmp/scenes/`` (the scene's folder, with ``assets/cube.obj`` and a symlink out of it)
    next to ``tmp/outside.obj`` and ``tmp/elsewhere/cube.obj``."""
    (tmp_path / "outside.obj").write_text(CUBE_OBJ)
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "scenes" / "assets").mkdir(parents=True)
    (tmp_path / "scenes" / "assets" / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "scenes" / "link.obj").symlink_to(tmp_path / "outside.obj")
    (tmp_path / "scenes" / "linked").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    return tmp_path / "scenes"


def _mesh_scene(folder: Path, path: str, collider: bool = False) -> Path:
    table = "colliders[0]" if collider else "emitters[0]"
    mesh = {"shape": "mesh", "path": path, "location": [0.5, 0.5, 0.5], "scale": [0.5, 0.5, 0.5]}
    return scene_with(folder, {table: mesh if collider else {"material": "water", **mesh}})


def _outside(path: Path, key: str, given: str) -> None:
    assert_error(path, key, "resolves outside the scene's folder", f"({path.parent.resolve()})",
                 "allowed: a path inside it, or pass --allow-outside-paths", f'got: "{given}"')


@pytest.mark.parametrize("given", ["../outside.obj", "assets/../../outside.obj", "../elsewhere/cube.obj",
                                   "../scenes/../outside.obj"])
def test_a_path_escaping_with_dotdot_is_refused(confined, given):
    _outside(_mesh_scene(confined, given), "emitters[0].path", given)
    _outside(_mesh_scene(confined, given, collider=True), "colliders[0].path", given)


def test_an_absolute_path_outside_is_refused(confined):
    given = str(confined.parent / "outside.obj")
    _outside(_mesh_scene(confined, given), "emitters[0].path", given)


@pytest.mark.parametrize("given", ["link.obj", "linked/cube.obj"])
def test_a_symlink_inside_pointing_outside_is_refused(confined, given):
    text = assert_error(_mesh_scene(confined, given), "emitters[0].path", "resolves outside")
    assert "resolves to" in text and str(confined.parent) in text


def test_the_path_is_checked_before_the_file_is_looked_for(confined):
    """No probing for files outside the folder: a missing one outside is "outside", not "not found"."""
    _outside(_mesh_scene(confined, "../missing.obj"), "emitters[0].path", "../missing.obj")
    _outside(_mesh_scene(confined, "/no/such/folder/x.obj"), "emitters[0].path", "/no/such/folder/x.obj")


@pytest.mark.parametrize("given", ["assets/cube.obj", "./assets/cube.obj", "assets/../assets/cube.obj",
                                   "ASSETS_ABS"])
def test_a_path_inside_the_folder_is_accepted(confined, given):
    given = str(confined / "assets" / "cube.obj") if given == "ASSETS_ABS" else given
    s = load_scene(_mesh_scene(confined, given))
    assert s.emitters[0].shape.path == (confined / "assets" / "cube.obj").resolve()


def test_a_scene_reached_through_a_symlinked_folder(confined, tmp_path):
    """The folder is the scene file's (resolved): its meshes are inside it however it is reached."""
    (tmp_path / "via").symlink_to(confined, target_is_directory=True)
    _mesh_scene(confined, "assets/cube.obj")
    s = load_scene(tmp_path / "via" / "scene.toml")
    assert s.emitters[0].shape.path == (confined / "assets" / "cube.obj").resolve()


@pytest.mark.parametrize("given, target", [
    ("../outside.obj", "outside.obj"), ("OUTSIDE_ABS", "outside.obj"), ("link.obj", "outside.obj"),
    ("linked/cube.obj", "elsewhere/cube.obj"),
])
def test_outside_paths_are_accepted_when_allowed(confined, given, target):
    given = str(confined.parent / "outside.obj") if given == "OUTSIDE_ABS" else given
    for collider in (False, True):
        s = load_scene(_mesh_scene(confined, given, collider), allow_outside_paths=True)
        shape = (s.colliders if collider else s.emitters)[0].shape
        assert shape.path == (confined.parent / target).resolve()
    # still checked as a mesh
    assert_error(_mesh_scene(confined, "../missing.obj"), "emitters[0].path", "resolves outside")
    with pytest.raises(SceneError, match="mesh file not found"):
        load_scene(_mesh_scene(confined, "../missing.obj"), allow_outside_paths=True)


def test_cli_validate_refuses_an_outside_path(cli_main, capsys, confined):
    path = _mesh_scene(confined, "../outside.obj")
    assert cli_main(["validate", str(path)]) == 2
    out, err = capsys.readouterr()
    assert err.startswith(f"error: {path}: emitters[0].path: resolves outside") and len(err.splitlines()) == 1


# --- found by the fuzz (tests/scene/test_scene_fuzz.py) -------------------------------------------


@pytest.mark.parametrize("changes, key, fragments", [
    ({"domain.wall_friction": 10**400}, "domain.wall_friction", ["must be finite", "32-bit", "got: 1000"]),
    ({"domain.min": [10**400, 0, 0]}, "domain.min", ["must be finite", "got: [1000"]),
    ({"scene.gravity": [0, 0, -1e300]}, "scene.gravity", ["must be finite", "3.4e+38", "-1e+300"]),
    ({"emitters[0].velocity": [3.5e38, 0, 0]}, "emitters[0].velocity", ["must be finite", "3.5e+38"]),
    ({"colliders[0].radius": 1e39}, "colliders[0].radius", ["must be finite", "1e+39"]),
    ({"domain.min": [-2e9, 0, 0]}, "domain.min", ["out of range", "[-1e+09, 1e+09] m", "[-2e+09, 0, 0]"]),
    ({"domain.max": [1e-3, 1e-3, 1e-3], "domain.resolution": 16, "emitters[0]": {
        "material": "water", "shape": "sphere", "center": [5e-4] * 3, "radius": 1e-4}, "colliders": []},
     "domain.resolution", ["cell size of 6.25e-05 m", "[0.0001, 1e+06] m", "at resolution 16"]),
    ({"domain.max": [1e-300] * 3, "emitters[0].min": [0, 0, 0], "emitters[0].max": [1e-301] * 3,
      "colliders": []}, "domain.max", ["cell size of", "[0.0001, 1e+06] m"]),
    ({"colliders[0]": {"shape": "box", "min": [0, 0, 0], "max": [1e10] * 3, "scale": [1e30] * 3}}, "colliders[0]",
     ["world-space bounds overflow", "32-bit", "1e+40"]),
    ({"colliders[0].keyframes[1].scale": [3e38] * 3}, "colliders[0]", ["overflow", "at keyframe 5"]),
])
def test_numbers_beyond_the_solvers_floats(tmp_path, changes, key, fragments):
    assert_error(scene_with(tmp_path, changes), key, *fragments)


def test_a_cell_size_at_the_limits_loads(tmp_path):
    for hi, resolution in ((1.6e-3, 16), (1.6e7, 16)):
        s = load_scene(scene_with(tmp_path, {"domain.max": [hi] * 3, "domain.resolution": resolution,
                                             "colliders": [], "emitters[0].min": [0, 0, 0],
                                             "emitters[0].max": [hi / 2] * 3}))
        assert s.domain.dx == pytest.approx(hi / resolution)


def test_a_direction_may_be_any_finite_number(tmp_path):
    (vortex,) = load_scene(scene_with(tmp_path, {"forces": [{"kind": "vortex", "axis": [1.7e308] * 3}]})).forces
    assert vortex.axis == pytest.approx((3**-0.5,) * 3)


@pytest.mark.parametrize("name, text, fragment", [
    ("nan.obj", CUBE_OBJ.replace("v 0.5 0.5 0.5", "v nan 0.5 0.5"), "finite"),
    ("badindex.obj", CUBE_OBJ + "f 1 2 99\n", "vert"),
])
def test_a_mesh_with_bad_vertices(tmp_path, name, text, fragment):
    (tmp_path / name).write_text(text)
    assert_error(scene_with(tmp_path, _mesh_emitter(name)), "emitters[0].path", "cannot load mesh", fragment)


def test_unusable_paths(tmp_path):
    (tmp_path / "loop.obj").symlink_to(tmp_path / "loop.obj")
    assert_error(scene_with(tmp_path, _mesh_emitter("loop.obj")), "emitters[0].path", "cannot resolve the path")
    assert_error(scene_with(tmp_path, _mesh_emitter("a\x00b.obj")), "emitters[0].path", "cannot resolve",
                 '"a\\u0000b.obj"')
    assert_error(scene_with(tmp_path, _mesh_emitter("x" * 5000 + ".obj")), "emitters[0].path",
                 "cannot read the mesh file")


@pytest.mark.parametrize("raw, fragments", [
    (b'[scene]\nname = "a"\nfps = \xff\n', ["not UTF-8", "0xff", "line 3, column 7"]),
    (b"x = " + b"[" * 5000, ["nested too deeply", "line 1"]),
    (b"[scene]\nframes = 1" + b"0" * 5000, ["invalid value", "line 2, column 10", "4300 digits"]),
    (b"[scene]\nframes = [1,", ["Invalid value", "end of the document, line 2"]),
])
def test_syntax_errors_give_the_line(tmp_path, raw, fragments):
    path = tmp_path / "scene.toml"
    path.write_bytes(raw)
    assert_error(path, "(syntax)", *fragments)


def test_unprintable_keys_are_escaped(tmp_path):
    path = write(tmp_path, '"a\\u2028b" = 1\n')
    assert_error(path, '"a\\u2028b"', "unknown top-level table", 'got: "a\\u2028b"')
    path = scene_with(tmp_path, {"materials.water.\x85": 1})
    assert_error(path, 'materials.water."\\u0085"', "unknown key")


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

ALLOWED_TOP = "scene, domain, solver, materials, emitters, colliders, dust, transitions, forces, moisture, surface"


def listed(*names: str) -> str:
    """Keys as an unknown-key error lists them."""
    return ", ".join(names)


@pytest.mark.parametrize("changes, key, fragments", [
    ({"scene.fsp": 30}, "scene.fsp", ["unknown key", listed(*schema.SCENE.names), '"fsp"']),
    ({"domain.size": 1}, "domain.size", ["unknown key", listed(*schema.DOMAIN.names), '"size"']),
    ({"solver.substeps": 1}, "solver.substeps", ["unknown key", "max_substeps", '"substeps"']),
    ({"materials.water.viscosity": 1}, "materials.water.viscosity",
     ["unknown key", listed(*schema.MATERIAL.names), '"viscosity"']),
    ({"emitters[0].colour": "red"}, "emitters[0].colour", ["unknown key", "material", '"colour"']),
    ({"colliders[0].velocity": [0, 0, 0]}, "colliders[0].velocity", ["unknown key", "friction", '"velocity"']),
    ({"colliders[0].keyframes[1].value": 1}, "colliders[0].keyframes[1].value",
     ["unknown key", listed(*schema.KEYFRAME.names), '"value"']),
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


@pytest.mark.parametrize("table", ["mud", "force", "wind"])
def test_unknown_table(tmp_path, table):
    value = [{"kind": "wind"}] if table == "force" else {"amount": 1}
    assert_error(scene_with(tmp_path, {table: value}), table, "unknown top-level table", ALLOWED_TOP, f'"{table}"')


def test_unknown_top_level_key(tmp_path):
    assert_error(scene_with(tmp_path, {"fps": 24}), "fps", ALLOWED_TOP, '"fps"')


@pytest.mark.parametrize("changes, key, fragments", [
    ({"scene.fps": "24"}, "scene.fps", ["must be a number", '"24" (string)', "(0, 1000]"]),
    ({"scene.frames": 10.0}, "scene.frames", ["must be an integer", "10.0 (float)", "[1, 100000]"]),
    ({"scene.seed": 1.5}, "scene.seed", ["must be an integer", "1.5 (float)", "[0, 2147483647]"]),
    ({"scene.seed": "a"}, "scene.seed", ["must be an integer", '"a" (string)', "[0, 2147483647]"]),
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
    ({"scene.seed": True}, "scene.seed", ["must be an integer", "true (boolean)", "[0, 2147483647]"]),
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
    ("scene.seed", -1, "[0, 2147483647]"),
    ("scene.seed", 2**31, "[0, 2147483647]"),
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
    assert s.dust.enabled and s.dust.diffusion == 1e-3
    t = s.transitions
    assert t.enabled and (t.u_max, t.u_rel, t.rho_th, t.u_min) == TABLE_1["interaction-2"]
    assert s.forces == (Wind(velocity=(0.5, 0.0, 0.0), start_frame=48.0, end_frame=96.0, particle_drag=1.0),)


# --- CLI (simcore.commands.cli; its contract is tested here, it may land later) -----------------------


@pytest.fixture
def cli_main():
    from simcore.commands.cli import main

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
    from simcore.scene.presets import PRESETS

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
        scene = load_scene(Path(__file__).resolve().parents[2] / "scenes" / f"{name}.toml")
        assert any(m.kind == "granular" for m in scene.materials.values())


# --- dust, transitions and forces ([dust], [transitions], [[forces]]) --------------------------

SAND = {"materials.sand": {"preset": "dry_sand"}}  # transitions need a granular material

# Gao et al., Table 1: u_th^max, u_p^rel, rho_th, u_th^min per scene ("-": None, the test off).
TABLE_1 = {
    "interaction-1": (1.0, 0.2, 0.1, 0.03),
    "interaction-2": (2.0, 0.2, 0.02, 0.03),
    "explosion": (4.0, 0.5, 0.05, 0.05),
    "sandstorm": (3.5, 0.5, 0.03, 0.05),
    "horse-1": (1.0, 0.2, 0.05, 0.05),
    "mudslide": (2.0, 0.2, 0.1, 0.01),
    "concrete": (2.0, 0.2, 0.08, 0.02),
}
# Table 2 (Fig. 12): (b) u_max = 100 and nothing else; (c), (d) every threshold.
TABLE_2 = {
    "b": (100.0, None, None, None),
    "c": (4.0, 0.5, 0.03, 0.03),
    "d": (1.0, 0.2, 0.03, 0.03),
}


def _thresholds(row) -> dict:
    return {k: v for k, v in zip(("u_max", "u_rel", "rho_th", "u_min"), row) if v is not None}


def test_no_dust_transitions_or_forces_by_default(tmp_path):
    s = load_scene(scene_with(tmp_path, {}))
    assert s.dust == DustSettings() and not s.dust.enabled
    assert s.transitions == TransitionSettings() and not s.transitions.enabled
    assert s.forces == ()


@pytest.mark.parametrize("row", list(TABLE_1.values()) + list(TABLE_2.values()),
                         ids=[f"table1-{k}" for k in TABLE_1] + [f"table2-{k}" for k in TABLE_2])
def test_paper_threshold_sets(tmp_path, row):
    s = load_scene(scene_with(tmp_path, {**SAND, "dust": {}, "transitions": _thresholds(row)}))
    t = s.transitions
    u_max, u_rel, rho_th, u_min = row
    assert t.enabled and s.dust.enabled
    assert (t.u_max, t.u_rel, t.rho_th) == (u_max, u_rel, rho_th)
    assert t.u_min == (TransitionSettings.u_min if u_min is None else u_min)
    assert (t.beta, t.neighbourhood, t.alpha_min, t.alpha_max) == (1.0, 27, 0.25, 0.5)  # the paper's beta = 1


def test_table_2_b_has_only_the_absolute_test(tmp_path):
    t = load_scene(scene_with(tmp_path, {**SAND, "transitions": {"u_max": 100}})).transitions
    assert t.enabled and t.u_max == 100.0 and isinstance(t.u_max, float)
    assert t.u_rel is None and t.rho_th is None


@pytest.mark.parametrize("changes", [{}, {"transitions": {"enabled": False}},
                                     {"transitions": {"enabled": False, "u_max": 2.0, "beta": 0.5}}],
                         ids=["absent", "disabled", "disabled-with-values"])
def test_table_1_horse_2_and_3_have_no_transitions(tmp_path, changes):
    """Table 1's all-"-" rows (Fig. 9 b, c): no table, or enabled = false (even with only liquids)."""
    t = load_scene(scene_with(tmp_path, changes)).transitions
    assert not t.enabled
    if "transitions" in changes and "u_max" in changes["transitions"]:
        assert (t.u_max, t.beta) == (2.0, 0.5)


def test_transitions_without_dust_is_allowed(tmp_path):
    """Fig. 14 (b): grains fragment into dust particles, but no cloud forms or condenses."""
    for dust in ({}, {"dust": {"enabled": False, "diffusion": 0.01}}):
        changes = {**SAND, **dust, "transitions": _thresholds(TABLE_1["interaction-2"])}
        s = load_scene(scene_with(tmp_path, changes))
        assert s.transitions.enabled and not s.dust.enabled
        assert (s.transitions.u_max, s.transitions.u_rel, s.transitions.rho_th) == (2.0, 0.2, 0.02)


def test_all_transition_keys(tmp_path):
    t = load_scene(scene_with(tmp_path, {**SAND, "transitions": {
        "enabled": True, "u_max": 3.5, "u_rel": 0.5, "rho_th": 0.03, "u_min": 0.05, "beta": 0.2,
        "neighbourhood": 8, "alpha_min": 0.125, "alpha_max": 0.125}})).transitions
    assert t == TransitionSettings(True, 3.5, 0.5, 0.03, 0.05, 0.2, 8, 0.125, 0.125)


def test_dust_keys_and_defaults(tmp_path):
    assert load_scene(scene_with(tmp_path, {"dust": {}})).dust == DustSettings(enabled=True)
    d = load_scene(scene_with(tmp_path, {"dust": {"enabled": True, "diffusion": 0.01, "dissipation": 0,
                                                  "air_drag": 5, "settling_speed": 0.1}})).dust
    assert d == DustSettings(True, 0.01, 0.0, 5.0, 0.1)
    assert isinstance(d.air_drag, float)
    assert load_scene(scene_with(tmp_path, {"dust": {"enabled": False}})).dust == DustSettings(enabled=False)


def test_force_defaults(tmp_path):
    """Domain 2 x 1 x 1 m, 10 frames: centres in the middle (a vortex on the floor), radius 1/4 m."""
    s = load_scene(scene_with(tmp_path, {"forces": [{"kind": "wind"}, {"kind": "vortex"}, {"kind": "explosion"}]}))
    wind, vortex, explosion = s.forces
    assert wind == Wind(velocity=(2.0, 0.0, 0.0), start_frame=1.0, end_frame=10.0, particle_drag=1.0)
    assert vortex == Vortex(center=(1.0, 0.5, 0.0), axis=(0.0, 0.0, 1.0), speed=3.0, radius=0.25, updraft=1.0,
                            inflow=0.5, start_frame=1.0, end_frame=10.0, particle_drag=1.0)
    assert explosion == Explosion(center=(1.0, 0.5, 0.5), frame=1, strength=5.0, radius=0.25)


def test_force_keys(tmp_path):
    s = load_scene(scene_with(tmp_path, {"forces": [
        {"kind": "wind", "velocity": [0, -1.5, 0], "start_frame": 2.5, "end_frame": 40, "particle_drag": 0},
        {"kind": "vortex", "center": [0.5, 0.5, 0.2], "axis": [0, 3, 4], "speed": 4, "radius": 0.3,
         "updraft": -1, "inflow": 0, "start_frame": 3, "end_frame": 3, "particle_drag": 2.5},
        {"kind": "explosion", "center": [2, 1, 1], "frame": 10, "strength": 8, "radius": 0.5},
    ]}))
    wind, vortex, explosion = s.forces
    assert wind == Wind((0.0, -1.5, 0.0), 2.5, 40.0, 0.0)
    assert vortex.axis == pytest.approx((0.0, 0.6, 0.8)) and math.hypot(*vortex.axis) == pytest.approx(1.0)
    assert (vortex.center, vortex.speed, vortex.radius, vortex.updraft, vortex.inflow) == (
        (0.5, 0.5, 0.2), 4.0, 0.3, -1.0, 0.0)
    assert (vortex.start_frame, vortex.end_frame, vortex.particle_drag) == (3.0, 3.0, 2.5)
    assert explosion == Explosion((2.0, 1.0, 1.0), 10, 8.0, 0.5)  # a centre on the domain's corner is inside


@pytest.mark.parametrize("axis", [[1e-200, 0, 0], [1e200, 1e200, 0]])
def test_vortex_axis_of_extreme_length_is_normalised(tmp_path, axis):
    (vortex,) = load_scene(scene_with(tmp_path, {"forces": [{"kind": "vortex", "axis": axis}]})).forces
    assert math.hypot(*vortex.axis) == pytest.approx(1.0)


_DUST_KEYS = listed(*schema.DUST.names)
_TRANSITION_KEYS = listed(*schema.TRANSITIONS.names)
_WIND_KEYS = listed("kind", *schema.FORCES["wind"].names)
_VORTEX_KEYS = listed("kind", *schema.FORCES["vortex"].names)
_EXPLOSION_KEYS = listed("kind", *schema.FORCES["explosion"].names)


def _t(**keys) -> dict:
    """A valid [transitions] table (Table 1, Interaction 2) with ``keys`` changed."""
    return {**SAND, "transitions": {**_thresholds(TABLE_1["interaction-2"]), **keys}}


def _f(kind: str, **keys) -> dict:
    return {"forces": [{"kind": kind, **keys}]}


BAD_DUST_TRANSITIONS_FORCES = [
    # [dust]
    ({"dust": 3}, "dust", ["must be a table", "3 (integer)"]),
    ({"dust": {"amount": 1}}, "dust.amount", ["unknown key", _DUST_KEYS, '"amount"']),
    ({"dust": {"enabled": 1}}, "dust.enabled", ["must be true or false", "true, false", "1 (integer)"]),
    ({"dust": {"enabled": "yes"}}, "dust.enabled", ["must be true or false", '"yes" (string)']),
    ({"dust": {"diffusion": "0.1"}}, "dust.diffusion", ["must be a number", '"0.1" (string)', "[0, 10]"]),
    ({"dust": {"diffusion": True}}, "dust.diffusion", ["must be a number", "true (boolean)"]),
    ({"dust": {"diffusion": math.nan}}, "dust.diffusion", ["must be finite", "nan"]),
    ({"dust": {"air_drag": math.inf}}, "dust.air_drag", ["must be finite", "inf"]),
    ({"dust": {"diffusion": -0.1}}, "dust.diffusion", ["out of range", "[0, 10]", "got: -0.1"]),
    ({"dust": {"diffusion": 11}}, "dust.diffusion", ["out of range", "[0, 10]", "got: 11"]),
    ({"dust": {"dissipation": -1}}, "dust.dissipation", ["out of range", "[0, 1000]"]),
    ({"dust": {"air_drag": -1}}, "dust.air_drag", ["out of range", "[0, 1000]"]),
    ({"dust": {"settling_speed": 101}}, "dust.settling_speed", ["out of range", "[0, 100]"]),
    ({"dust": {"settling_speed": -0.01}}, "dust.settling_speed", ["out of range", "[0, 100]"]),
    # [transitions]: types, NaN/inf, ranges
    ({"transitions": [1]}, "transitions", ["must be a table", "[1] (array)"]),
    (_t(u_maximum=2), "transitions.u_maximum", ["unknown key", _TRANSITION_KEYS, '"u_maximum"']),
    (_t(enabled="true"), "transitions.enabled", ["must be true or false", '"true" (string)']),
    (_t(u_max="2.0"), "transitions.u_max", ["must be a number", '"2.0" (string)', "(0, 10000]",
                                            "or no u_max key (that test off)"]),
    (_t(u_rel="-"), "transitions.u_rel", ["must be a number", '"-" (string)', "or no u_rel key"]),
    (_t(rho_th=False), "transitions.rho_th", ["must be a number", "false (boolean)"]),
    (_t(u_max=math.nan), "transitions.u_max", ["must be finite", "nan"]),
    (_t(u_rel=math.inf), "transitions.u_rel", ["must be finite", "inf"]),
    (_t(rho_th=-math.inf), "transitions.rho_th", ["must be finite", "-inf"]),
    (_t(u_max=0), "transitions.u_max", ["out of range", "(0, 10000]", "got: 0"]),
    (_t(u_max=10001), "transitions.u_max", ["out of range", "(0, 10000]", "got: 10001"]),
    (_t(u_rel=-0.2), "transitions.u_rel", ["out of range", "(0, 10000]", "got: -0.2"]),
    (_t(rho_th=0), "transitions.rho_th", ["out of range", "(0, 100000]", "got: 0"]),
    (_t(u_min=0), "transitions.u_min", ["out of range", "(0, 10000]", "got: 0"]),
    (_t(u_min=math.nan), "transitions.u_min", ["must be finite", "nan"]),
    (_t(beta=1 / 27), "transitions.beta", ["out of range", "(1/27, 1]", "N = neighbourhood"]),
    (_t(beta=0.02), "transitions.beta", ["out of range", "(1/27, 1]", "got: 0.02"]),
    (_t(beta=0.125, neighbourhood=8), "transitions.beta", ["out of range", "(1/8, 1]", "got: 0.125"]),
    (_t(beta=1.5), "transitions.beta", ["out of range", "(1/27, 1]", "got: 1.5"]),
    (_t(beta=math.nan), "transitions.beta", ["must be finite", "nan"]),
    (_t(neighbourhood=9), "transitions.neighbourhood", ["must be 8 or 27", "allowed: 8, 27", "got: 9"]),
    (_t(neighbourhood=0), "transitions.neighbourhood", ["must be 8 or 27", "got: 0"]),
    (_t(neighbourhood=27.0), "transitions.neighbourhood", ["must be an integer", "8 or 27", "27.0 (float)"]),
    (_t(neighbourhood=True), "transitions.neighbourhood", ["must be an integer", "true (boolean)"]),
    (_t(alpha_min=0), "transitions.alpha_min", ["out of range", "(0, 0.5]", "got: 0"]),
    (_t(alpha_min=0.6), "transitions.alpha_min", ["out of range", "(0, 0.5]", "got: 0.6"]),
    (_t(alpha_max=0.75), "transitions.alpha_max", ["out of range", "(0, 0.5]", "got: 0.75"]),
    (_t(alpha_max="half"), "transitions.alpha_max", ["must be a number", '"half" (string)']),
    (_t(alpha_min=0.4, alpha_max=0.3), "transitions.alpha_max",
     ["must not be less than alpha_min", "[0.4, 0.5]", "got: 0.3"]),
    (_t(alpha_max=0.2), "transitions.alpha_max", ["must not be less than alpha_min", "[0.25, 0.5]", "got: 0.2"]),
    # [transitions]: rules between keys and tables
    (_t(u_min=2.0), "transitions.u_min", ["must be below u_max", "(0, 2.0)", "got: 2.0"]),
    (_t(u_min=3), "transitions.u_min", ["must be below u_max", "got: 3"]),
    ({**SAND, "transitions": {"u_max": 0.04, "rho_th": 0.02}}, "transitions.u_min",
     ["must be below u_max", "(0, 0.04)", "got: 0.05 (the default)"]),
    ({**SAND, "transitions": {}}, "transitions",
     ["u_max, u_rel and rho_th are all absent", "at least one of u_max, u_rel, rho_th, or enabled = false"]),
    ({**SAND, "transitions": {"enabled": True, "beta": 0.5}}, "transitions", ["all absent"]),
    ({"transitions": {"u_max": 2.0}}, "transitions",
     ["enabled, but no material is granular", 'kind = "granular", or enabled = false', "got: water (liquid)"]),
    ({"transitions": {"enabled": True, "u_max": 2.0}}, "transitions.enabled",
     ["enabled, but no material is granular", "got: water (liquid)"]),
    # [[forces]]
    ({"forces": {"kind": "wind"}}, "forces", ["must be an array of tables", "[[forces]] tables"]),
    ({"forces": [{"velocity": [1, 0, 0]}]}, "forces[0].kind",
     ["missing required key", '"wind", "vortex", "explosion"', "got: nothing"]),
    (_f("tornado"), "forces[0].kind", ["unknown value", '"wind", "vortex", "explosion"', '"tornado" (string)']),
    (_f("wind", strength=5), "forces[0].strength", ["not a key of a wind force", _WIND_KEYS, '"strength"']),
    (_f("wind", center=[1, 0.5, 0.5]), "forces[0].center", ["not a key of a wind force", '"center"']),
    (_f("wind", frame=3), "forces[0].frame", ["not a key of a wind force", _WIND_KEYS]),
    (_f("vortex", strength=5), "forces[0].strength", ["not a key of a vortex force", _VORTEX_KEYS]),
    (_f("vortex", velocity=[1, 0, 0]), "forces[0].velocity", ["not a key of a vortex force"]),
    (_f("explosion", velocity=[1, 0, 0]), "forces[0].velocity",
     ["not a key of an explosion force", _EXPLOSION_KEYS]),
    (_f("explosion", start_frame=2), "forces[0].start_frame", ["not a key of an explosion force"]),
    (_f("explosion", particle_drag=1), "forces[0].particle_drag", ["not a key of an explosion force"]),
    (_f("wind", gust=1), "forces[0].gust", ["unknown key", _WIND_KEYS, '"gust"']),
    (_f("wind", velocity=2), "forces[0].velocity", ["must be an array of 3 numbers", "2 (integer)"]),
    (_f("wind", velocity=[1, math.inf, 0]), "forces[0].velocity", ["must be finite", "inf"]),
    (_f("wind", velocity=[1, math.nan, 0]), "forces[0].velocity", ["must be finite", "nan"]),
    (_f("wind", start_frame=0), "forces[0].start_frame", ["out of range", "[1, 10]", "got: 0"]),
    (_f("wind", start_frame=10.5), "forces[0].start_frame", ["out of range", "[1, 10]", "got: 10.5"]),
    (_f("wind", start_frame="1"), "forces[0].start_frame", ["must be a number", '"1" (string)']),
    (_f("wind", start_frame=5, end_frame=3), "forces[0].end_frame",
     ["out of range", ">= start_frame (5)", "got: 3"]),
    (_f("vortex", start_frame=2.5, end_frame=2), "forces[0].end_frame",
     ["out of range", ">= start_frame (2.5)", "got: 2"]),
    (_f("wind", end_frame=0.5), "forces[0].end_frame", ["out of range", ">= start_frame (1)", "got: 0.5"]),
    (_f("wind", end_frame=math.inf), "forces[0].end_frame", ["must be finite", "inf"]),
    (_f("wind", particle_drag=-1), "forces[0].particle_drag", ["out of range", "[0, 1000]", "got: -1"]),
    (_f("vortex", particle_drag=1001), "forces[0].particle_drag", ["out of range", "[0, 1000]"]),
    (_f("vortex", axis=[0, 0, 0]), "forces[0].axis", ["must have a non-zero length", "not all 0", "[0, 0, 0]"]),
    (_f("vortex", axis=[0.0, -0.0, 0.0]), "forces[0].axis", ["non-zero length"]),
    (_f("vortex", axis=[0, 1]), "forces[0].axis", ["must be an array of 3 numbers", "[0, 1] (array)"]),
    (_f("vortex", center=[1, 0.5, -0.1]), "forces[0].center",
     ["must lie within the domain", "within the domain [0, 0, 0] .. [2, 1, 1]", "got: [1, 0.5, -0.1]"]),
    (_f("vortex", center=[2.5, 0.5, 0]), "forces[0].center", ["must lie within the domain", "[2.5, 0.5, 0]"]),
    (_f("explosion", center=[1, 1.01, 0.5]), "forces[0].center", ["must lie within the domain"]),
    (_f("explosion", center=[1, 0.5, math.nan]), "forces[0].center", ["must be finite"]),
    (_f("vortex", radius=0), "forces[0].radius", ["out of range", "> 0", "got: 0"]),
    (_f("explosion", radius=-0.5), "forces[0].radius", ["out of range", "> 0", "got: -0.5"]),
    (_f("vortex", speed=-1), "forces[0].speed", ["out of range", "[0, 10000]"]),
    (_f("vortex", speed=math.nan), "forces[0].speed", ["must be finite", "nan"]),
    (_f("vortex", updraft=20000), "forces[0].updraft", ["out of range", "[-10000, 10000]"]),
    (_f("vortex", inflow="in"), "forces[0].inflow", ["must be a number", '"in" (string)']),
    (_f("explosion", frame=11), "forces[0].frame", ["out of range", "an integer [1, 10]", "got: 11"]),
    (_f("explosion", frame=0), "forces[0].frame", ["out of range", "[1, 10]", "got: 0"]),
    (_f("explosion", frame=2.5), "forces[0].frame", ["must be an integer", "2.5 (float)"]),
    (_f("explosion", strength=-1), "forces[0].strength", ["out of range", "[0, 10000]", "got: -1"]),
    (_f("explosion", strength=math.inf), "forces[0].strength", ["must be finite", "inf"]),
    ({"forces": [{"kind": "wind"}, {"kind": "explosion", "frame": 20}]}, "forces[1].frame",
     ["out of range", "[1, 10]", "got: 20"]),
]


@pytest.mark.parametrize("changes, key, fragments", BAD_DUST_TRANSITIONS_FORCES,
                         ids=[k for _, k, _ in BAD_DUST_TRANSITIONS_FORCES])
def test_bad_dust_transitions_and_forces(tmp_path, changes, key, fragments):
    assert_error(scene_with(tmp_path, changes), key, *fragments)


@pytest.mark.parametrize("changes, key", [
    ({"dust": {"diffusion": -1}}, "dust.diffusion"),
    (_t(alpha_min=0.4, alpha_max=0.3), "transitions.alpha_max"),
    ({"transitions": {"u_max": 2.0}}, "transitions"),
    (_f("wind", strength=5), "forces[0].strength"),
    (_f("explosion", frame=11), "forces[0].frame"),
    (_f("vortex", center=[1, 0.5, -0.1]), "forces[0].center"),
])
def test_cli_validate_bad_dust_transitions_and_forces(cli_main, capsys, tmp_path, changes, key):
    path = scene_with(tmp_path, changes)
    expected = _expected_error(path)
    assert expected.startswith(f"error: {path}: {key}: ")
    rc = cli_main(["validate", str(path)])
    out, err = capsys.readouterr()
    assert rc == 2
    assert err.strip() == expected
    assert "Traceback" not in out + err


def test_cli_validate_scene_with_dust_transitions_and_forces(cli_main, capsys, tmp_path):
    path = scene_with(tmp_path, {**_t(), "dust": {}, "forces": [{"kind": "wind"}, {"kind": "vortex"},
                                                             {"kind": "explosion", "frame": 5}]})
    rc = cli_main(["validate", str(path)])
    out, err = capsys.readouterr()
    assert rc == 0 and out.strip() and "error" not in err


def _doc_blocks(heading: str) -> list[str]:
    """The ```toml blocks of the docs/scene-format.md section that starts with ``heading``."""
    text = (REPO / "docs" / "scene-format.md").read_text()
    section = text.split(f"\n{heading}\n", 1)[1].split("\n## ", 1)[0]
    return [b.split("```", 1)[0] for b in section.split("```toml\n")[1:]]


def test_documented_paper_threshold_examples(tmp_path):
    """The worked examples in the [transitions] section are Table 1 (Interaction 2) and Table 2."""
    blocks = _doc_blocks("## `[transitions]` (optional)")
    assert len(blocks) == 4
    head = to_toml({k: v for k, v in base().items() if k != "colliders"})
    head += '\n[materials.sand]\npreset = "dry_sand"\n'
    got = []
    for i, block in enumerate(blocks):
        t = load_scene(write(tmp_path, head + "\n" + block, f"doc{i}.toml")).transitions
        assert t.enabled
        got.append((t.u_max, t.u_rel, t.rho_th, t.u_min if t.rho_th is not None else None))
    assert got == [TABLE_1["interaction-2"], *TABLE_2.values()]


def test_documented_force_examples(tmp_path):
    blocks = _doc_blocks("## `[[forces]]` (optional)")
    assert blocks
    head = to_toml({k: v for k, v in base().items() if k != "colliders"})
    for i, block in enumerate(blocks):
        head_i = head.replace("frames = 10", "frames = 96")
        assert load_scene(write(tmp_path, head_i + "\n" + block, f"doc{i}.toml")).forces


# --- moisture, the liquid phase and the surface (paper §4.3, §5.4) ------------------------------
def sand_base() -> dict:
    data = base()
    data["materials"] = {"sand": {"kind": "granular"}, "water": {"kind": "liquid"}}
    return data


def test_moisture_and_surface_defaults(tmp_path):
    dry = load_scene(scene_with(tmp_path, {"materials": {"sand": {"kind": "granular"}},
                                           "emitters[0].material": "sand"}))
    assert not dry.moisture.enabled and not dry.surface.enabled  # nothing can be liquid
    assert dry.materials["sand"].moisture == 0.0 and not dry.materials["sand"].viscous_liquid
    water = load_scene(scene_with(tmp_path, {}))
    assert water.surface.enabled and water.surface.refinement == 3 and water.surface.velocity
    wet = load_scene(scene_with(tmp_path, {"materials": {"sand": {"kind": "granular"}},
                                           "emitters[0].material": "sand", "moisture": {}}))
    assert wet.moisture.enabled and wet.moisture.threshold == 0.4 and wet.moisture.gamma == 0.01
    assert wet.surface.enabled  # wet grains can turn liquid


def test_moisture_keys(tmp_path):
    data = sand_base()
    data["materials"]["sand"].update(moisture=0.3, liquid_friction_angle=5, liquid_cohesion=40,
                                     liquid_viscosity=0.02)
    data["emitters"][0].update(material="sand", moisture=0.7)
    data["moisture"] = {"gamma": 0.05, "threshold": 0.5, "hysteresis": 0.1, "evaporation": 0.2}
    data["surface"] = {"refinement": 3, "adaptivity": 0.25, "velocity": False}
    path = tmp_path / "s.toml"
    path.write_text(to_toml(data))
    scene = load_scene(path)
    sand = scene.materials["sand"]
    assert (sand.moisture, sand.liquid_friction_angle, sand.liquid_cohesion, sand.liquid_viscosity) == (
        0.3, 5.0, 40.0, 0.02)
    assert sand.viscous_liquid and scene.emitters[0].moisture == 0.7
    m = scene.moisture
    assert (m.enabled, m.gamma, m.threshold, m.hysteresis, m.evaporation) == (True, 0.05, 0.5, 0.1, 0.2)
    s = scene.surface
    assert (s.enabled, s.refinement, s.adaptivity, s.velocity) == (True, 3, 0.25, False)


def test_mud_and_concrete_presets(tmp_path):
    scene = load_scene(scene_with(tmp_path, {"materials": {"mud": {"preset": "mud"},
                                                           "wet": {"preset": "concrete", "liquid_viscosity": 0.1}},
                                             "emitters[0].material": "mud"}))
    mud, concrete = scene.materials["mud"], scene.materials["wet"]
    assert mud.kind == "granular" and mud.moisture == 0.6 and mud.liquid_cohesion == 40.0
    assert concrete.density == 2300.0 and concrete.liquid_viscosity == 0.1  # the key overrides the preset


def test_moving_emitter_keyframes(tmp_path):
    keys = [{"frame": 1}, {"frame": 8, "location": [1.0, 0.0, 0.0]}]
    path = scene_with(tmp_path, {"emitters[0].end_frame": 8, "emitters[0].keyframes": keys})
    emitter = load_scene(path).emitters[0]
    assert emitter.animated and emitter.keyframes[1].transform.location == (1.0, 0.0, 0.0)


@pytest.mark.parametrize("changes, key, fragments", [
    ({"materials.water.moisture": 1.5}, "materials.water.moisture", ["[0, 1]", "1.5"]),
    ({"materials.water.liquid_viscosity": -1}, "materials.water.liquid_viscosity", ["[0, 10]"]),
    ({"materials.water.liquid_friction_angle": 90}, "materials.water.liquid_friction_angle", ["[0, 89]"]),
    ({"emitters[0].moisture": "wet"}, "emitters[0].moisture", ["must be a number"]),
    ({"moisture": {"amount": 1}}, "moisture.amount", ["unknown key", "gamma, threshold"]),
    ({"moisture": {}}, "moisture", ["no material is granular"]),
    ({"moisture": {"enabled": False, "threshold": 0}}, "moisture.threshold", ["(0, 1]"]),
    ({"moisture": {"enabled": False, "threshold": 0.4, "hysteresis": 0.4}}, "moisture.hysteresis",
     ["[0, threshold = 0.4)"]),
    ({"surface": {"refinement": 8}}, "surface.refinement", ["[1, 4]", "8"]),
    ({"surface": {"adaptivity": 2}}, "surface.adaptivity", ["[0, 1]"]),
    ({"surface": {"enabled": "yes"}}, "surface.enabled", ["true or false"]),
    ({"emitters[0].keyframes": [{"frame": 1}, {"frame": 5, "location": [5.0, 0.0, 0.0]}]}, "emitters[0]",
     ["outside the domain at keyframe 5"]),
    ({"emitters[0].keyframes": [{"frame": 3}, {"frame": 2}]}, "emitters[0].keyframes[1].frame",
     ["strictly increasing"]),
])
def test_bad_moisture_and_surface_values(tmp_path, changes, key, fragments):
    assert_error(scene_with(tmp_path, changes), key, *fragments)
