"""scenes/render_preview.py renders a tiny fake cache to a PNG (Blender in a subprocess)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support import SCENES, read_png, write_scene

from simcore.io import manifest as mf
from simcore.io.ply import write_particles
from simcore.io.vdb import write_dust

SCRIPT = SCENES / "render_preview.py"

pytestmark = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")


def make_cache(folder: Path, frame: int = 1, count: int = 300, scene: Path | None = None,
               dust: bool = False, liquid: bool = False) -> Path:
    """A manifest and one particle frame: a block of particles in the lower half of a 1 m box.

    ``scene`` is the scene file the manifest names (none when not given); with ``dust`` the
    manifest lists the dust layer (its files are written by :func:`write_cloud`).
    """
    rng = np.random.default_rng(2)
    position = rng.uniform((0.2, 0.2, 0.02), (0.8, 0.8, 0.5), (count, 3))
    phase = np.where(position[:, 0] < 0.5, 0, 2)  # sand on the left, water on the right
    write_particles(mf.layer_path(folder, "particles", frame), {
        "position": position,
        "velocity": rng.normal(0, 1, (count, 3)),
        "radius": np.full(count, 0.02),
        "mass": np.full(count, 1e-3),
        "moisture": np.zeros(count),
        "phase": phase,
        "id": np.arange(count),
    })
    mf.write_manifest(folder, {
        "fps": 24.0, "frame_start": 1, "frame_end": frame, "frames_completed": frame, "last_frame": frame,
        "domain": {"min": [0, 0, 0], "max": [1, 1, 1], "dx": 0.05, "shape": [20, 20, 20]},
        "layers": {"particles": mf.LAYERS["particles"], **({"dust": mf.LAYERS["dust"]} if dust else {}),
                   **({"liquid": mf.LAYERS["liquid"]} if liquid else {})},
        **({"scene": {"name": scene.stem, "path": str(scene), "sha256": "0" * 64}} if scene else {}),
    })
    return folder


SCENE_TOML = """
[domain]
min = [0, 0, 0]
max = [1, 1, 1]

[materials.water]
kind = "liquid"

[[emitters]]
material = "water"
shape = "box"
min = [0.2, 0.2, 0.02]
max = [0.8, 0.8, 0.5]

# scaled first (x: 0.2..0.6), then turned 90 degrees about Z, then moved
[[colliders]]
shape = "box"
min = [0.1, 0.1, 0.0]
max = [0.3, 0.3, 0.2]
location = [0.8, 0.2, 0.0]
rotation_euler = [0.0, 0.0, 1.5707963267948966]
scale = [2.0, 1.0, 1.0]

# moves and grows from frame 1 to 5: at frame 3 centred at (0.4, 0.5, 0.7), radius 0.15
[[colliders]]
shape = "sphere"
center = [0.0, 0.0, 0.0]
radius = 0.1

[[colliders.keyframes]]
frame = 1
location = [0.2, 0.5, 0.5]

[[colliders.keyframes]]
frame = 5
location = [0.6, 0.5, 0.9]
scale = [2.0, 2.0, 2.0]

# an OBJ from the scene's folder, taken with its coordinates as they are (Z up)
[[colliders]]
shape = "mesh"
path = "assets/wedge.obj"
location = [0.0, 0.0, 0.1]
"""

WEDGE_OBJ = """v 0.1 0.6 0.0
v 0.3 0.6 0.0
v 0.1 0.9 0.0
v 0.1 0.6 0.4
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""

EXPECTED_BOUNDS = {  # world-space (min, max) of the colliders at frame 3
    "collider_0": ((0.5, 0.4, 0.0), (0.7, 0.8, 0.2)),
    "collider_1": ((0.25, 0.35, 0.55), (0.55, 0.65, 0.85)),
    "collider_2": ((0.1, 0.6, 0.1), (0.3, 0.9, 0.5)),
}

BOUNDS_SCRIPT = """
import json, sys
import bpy
from mathutils import Vector
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
bounds = {}
for obj in bpy.data.objects:
    if obj.name.startswith("collider_"):
        assert obj.type == "MESH" and len(obj.data.polygons) > 0 and not obj.hide_render, obj.name
        assert [m.name for m in obj.data.materials] == ["simcore_collider"], obj.name
        points = [obj.matrix_world @ Vector(corner) for corner in obj.bound_box]
        bounds[obj.name] = [[min(p[i] for p in points) for i in range(3)],
                            [max(p[i] for p in points) for i in range(3)]]
print("BOUNDS=" + json.dumps(bounds))
"""


def wedge_scene(folder: Path) -> Path:
    """SCENE_TOML in ``folder``, its wedge in ``folder/assets``."""
    (folder / "assets").mkdir(parents=True)
    (folder / "assets" / "wedge.obj").write_text(WEDGE_OBJ)
    return write_scene(folder, SCENE_TOML)


def collider_bounds(blend: Path) -> dict:
    """The world-space bounds of the ``collider_*`` objects in ``blend`` (bpy in a subprocess).

    Also checks that each is a rendered mesh with faces and the grey collider material.
    """
    proc = subprocess.run([sys.executable, "-c", BOUNDS_SCRIPT, str(blend)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(line for line in proc.stdout.splitlines() if line.startswith("BOUNDS="))
    return json.loads(line.removeprefix("BOUNDS="))


# cells of the 20^3 grid: x 0.2..0.6, y 0.05..0.3, z 0.05..0.45, in front of the particles (seen from -Y)
CLOUD = (slice(4, 12), slice(1, 6), slice(1, 9))


def write_cloud(cache: Path, frame: int, density: float = 0.1) -> None:
    """The frame's dust file: a block of dust (kg/m^3) rising off the particles."""
    cells = np.zeros((20, 20, 20), np.float32)
    cells[CLOUD] = density
    velocity = np.zeros((20, 20, 20, 3), np.float32)
    velocity[..., 2] = 0.3
    write_dust(mf.layer_path(cache, "dust", frame), cells, velocity, (0, 0, 0), 0.05)


def run_preview(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=120)


def test_render_preview_writes_a_png(tmp_path):
    cache = make_cache(tmp_path / "cache", frame=3)
    output = tmp_path / "out" / "preview.png"
    proc = run_preview(str(cache), "--frame", "3", "--output", str(output), "--resolution", "160x90",
                       "--samples", "4")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == str(output)
    image = read_png(output)
    assert image.shape[:2] == (90, 160)
    rgb = image[..., :3].reshape(-1, 3).astype(int)
    assert len(np.unique(rgb, axis=0)) > 50 and rgb.std(axis=0).max() > 10
    blue = rgb[:, 2] - rgb[:, 0]  # liquid particles show up as strongly blue pixels,
    assert (blue > 60).sum() > 100
    assert (-blue > 30).sum() > 50  # granular ones as sand (more red than blue)


@pytest.mark.parametrize("frame, message", [("9", "frame 9 is not in the cache"), (None, "no simcore cache")])
def test_render_preview_reports_missing_inputs(tmp_path, frame, message):
    cache = make_cache(tmp_path / "cache") if frame else tmp_path / "nothing"
    args = [str(cache), "--output", str(tmp_path / "x.png")] + (["--frame", frame] if frame else [])
    proc = run_preview(*args)
    assert proc.returncode == 1
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "x.png").exists()


def test_render_preview_draws_the_scene_colliders(tmp_path):
    cache = make_cache(tmp_path / "cache", frame=3, scene=wedge_scene(tmp_path / "scene"))
    output, blend = tmp_path / "preview.png", tmp_path / "preview.blend"
    proc = run_preview(str(cache), "--frame", "3", "--output", str(output), "--resolution", "160x90",
                       "--samples", "4", "--save-blend", str(blend))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "warning" not in proc.stderr
    bounds = collider_bounds(blend)
    assert sorted(bounds) == sorted(EXPECTED_BOUNDS)
    for name, expected in EXPECTED_BOUNDS.items():
        np.testing.assert_allclose(bounds[name], expected, atol=1e-4, err_msg=name)
    assert read_png(output).shape[:2] == (90, 160)


def test_render_preview_without_colliders(tmp_path):
    cache = make_cache(tmp_path / "cache", scene=wedge_scene(tmp_path / "scene"))
    blend = tmp_path / "preview.blend"
    proc = run_preview(str(cache), "--output", str(tmp_path / "x.png"), "--resolution", "32x18", "--samples", "1",
                       "--no-colliders", "--save-blend", str(blend))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert collider_bounds(blend) == {}


def test_render_preview_warns_about_a_missing_scene_file(tmp_path):
    cache = make_cache(tmp_path / "cache", scene=tmp_path / "gone.toml")
    proc = run_preview(str(cache), "--output", str(tmp_path / "x.png"), "--resolution", "32x18", "--samples", "1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    warnings = [line for line in proc.stderr.splitlines() if "render_preview: warning" in line]
    assert len(warnings) == 1 and "gone.toml" in warnings[0] and "Traceback" not in proc.stderr
    assert (tmp_path / "x.png").is_file()


PROJECT_SCRIPT = """
import json, sys
import bpy
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
scene = bpy.context.scene
points = [world_to_camera_view(scene, scene.camera, Vector(p)) for p in json.loads(sys.argv[2])]
print("UV=" + json.dumps([[p.x, p.y] for p in points]))
"""


def covered_pixels(blend: Path, low, high, size: tuple[int, int], steps: int = 12) -> np.ndarray:
    """A (height, width) mask, rows from the top, of the pixels that see the box ``low..high``
    through the camera of ``blend`` (bpy in a subprocess)."""
    axes = [np.linspace(lo, hi, steps) for lo, hi in zip(low, high)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    proc = subprocess.run([sys.executable, "-c", PROJECT_SCRIPT, str(blend), json.dumps(points.tolist())],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    uv = np.asarray(json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("UV="))[3:]))
    width, height = size
    mask = np.zeros((height, width), bool)
    mask[((1.0 - uv[:, 1]) * height).astype(int), (uv[:, 0] * width).astype(int)] = True
    return mask


def test_render_preview_shows_the_dust_cloud(tmp_path):
    """With the dust layer the cloud appears, tan and brighter than the particles it hides;
    without its file the preview warns and renders the particles alone."""
    cache = make_cache(tmp_path / "cache", frame=2, count=1500, dust=True)  # dense: the cloud hides sand
    args = ["--frame", "2", "--resolution", "96x54", "--samples", "4", "--no-colliders"]
    proc = run_preview(str(cache), *args, "--output", str(tmp_path / "no_file.png"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "dust layer but" in proc.stderr and "dust_0002.vdb is missing" in proc.stderr

    write_cloud(cache, 2, density=0.2)
    blend = tmp_path / "dust.blend"
    proc = run_preview(str(cache), *args, "--output", str(tmp_path / "dust.png"), "--save-blend", str(blend))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "warning" not in proc.stderr
    without, with_dust = (read_png(tmp_path / name)[..., :3].astype(int) for name in ("no_file.png", "dust.png"))
    # the pixels that see the middle of the cloud (its block shrunk by a quarter on each side)
    inner = covered_pixels(blend, (0.3, 0.1125, 0.15), (0.5, 0.2375, 0.35), (96, 54))
    assert inner.sum() > 30
    gain = (with_dust - without)[inner].mean(axis=0)  # per channel, 0..255; measured about (18, 33, 41)
    assert gain.min() > 10 and gain.mean() > 20, gain
    red, _, blue = with_dust[inner].mean(axis=0)
    assert red > blue + 10, (red, blue)  # tan (measured about 173 against 154)


def test_render_preview_draws_the_liquid_surface_instead_of_liquid_particles(tmp_path):
    """With the liquid layer the frame's mesh is drawn (blue) and the liquid particles are left
    out; an empty mesh (a frame without liquid) renders the rest without complaint."""
    from simcore.io.liquid_mesh import LiquidMesh, write_liquid_mesh

    cache = make_cache(tmp_path / "cache", frame=2, liquid=True)
    args = ["--frame", "2", "--resolution", "96x54", "--samples", "4", "--no-colliders"]
    write_liquid_mesh(mf.layer_path(cache, "liquid", 2), LiquidMesh.empty(with_velocity=True))
    proc = run_preview(str(cache), *args, "--output", str(tmp_path / "empty.png"))
    assert proc.returncode == 0 and "warning" not in proc.stderr, proc.stderr[-3000:]
    empty = read_png(tmp_path / "empty.png")[..., :3].reshape(-1, 3).astype(int)
    assert ((empty[:, 2] - empty[:, 0]) > 60).sum() < 5, "liquid particles drawn despite the liquid layer"
    # A closed box of "water" on the right, where the liquid particles were.
    corners = np.array([[(0.5, 0.8)[i >> 0 & 1], (0.2, 0.8)[i >> 1 & 1], (0.02, 0.5)[i >> 2 & 1]]
                        for i in range(8)], np.float32)
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    triangles = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], np.int32)
    write_liquid_mesh(mf.layer_path(cache, "liquid", 2), LiquidMesh(corners, triangles, None))
    proc = run_preview(str(cache), *args, "--output", str(tmp_path / "box.png"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    rgb = read_png(tmp_path / "box.png")[..., :3].reshape(-1, 3).astype(int)
    assert ((rgb[:, 2] - rgb[:, 0]) > 60).sum() > 100, "the liquid surface shows up blue"
