"""The bake's USD stage (simcore/io/usd_stage.py, ``simcore usd``, ``bake --usd``): usd-core
reads back exactly the cache's files, Blender imports it, a hostile cache leaves no stage.

Run as a script (``python tests/io/test_usd.py blender '{json}'``) this file is the Blender
side of the import test: it prints one line ``BLENDER-RESULT {json}``.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

MARKER = "BLENDER-RESULT "
FRAMES = 4

SHOT = """\
[scene]
name = "usd_shot"
fps = 24
frames = 4

[domain]
min = [0.0, 0.0, 0.0]
max = [0.5, 0.5, 0.5]
resolution = 16

[materials.powder]
preset = "fine_powder"

[materials.water]
kind = "liquid"

[[emitters]]
material = "powder"
shape = "box"
min = [0.05, 0.15, 0.05]
max = [0.2, 0.3, 0.2]
velocity = [2.0, 1.0, 1.5]

[[emitters]]   # pours for three frames: the liquid's count changes
material = "water"
shape = "box"
min = [0.3, 0.3, 0.3]
max = [0.4, 0.4, 0.4]
start_frame = 1
end_frame = 3

[dust]
diffusion = 0.0005

[transitions]
u_max = 1.0
u_rel = 0.2
rho_th = 0.03
u_min = 0.03

[[colliders]]
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.1, 0.1, 0.1]
location = [0.35, 0.05, 0.0]

[[colliders]]
shape = "sphere"
center = [0.0, 0.0, 0.0]
radius = 0.05

[[colliders.keyframes]]
frame = 1
location = [0.1, 0.4, 0.3]

[[colliders.keyframes]]
frame = 4
location = [0.2, 0.4, 0.35]
"""


def simcore(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simcore.commands.cli", *args], capture_output=True, text=True,
                          timeout=600)


@pytest.fixture(scope="module")
def baked(tmp_path_factory) -> Path:
    """A four-frame bake with --usd: powder turning to dust, pouring water, two colliders."""
    folder = tmp_path_factory.mktemp("usd")
    (folder / "shot.toml").write_text(SHOT)
    proc = simcore("bake", str(folder / "shot.toml"), "--out", str(folder / "cache"), "--usd",
                   "--progress", "none")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return folder / "cache"


def open_stage(path: Path):
    from pxr import Usd

    return Usd.Stage.Open(str(path))


# -- usd-core reads back the cache ---------------------------------------------------------------
def test_the_stage_holds_exactly_the_particle_files(baked):
    from pxr import UsdGeom

    from simcore.io.ply import read_particles
    from simcore.io.usd_stage import PHASE_PRIMS

    stage = open_stage(baked / "stage.usda")
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == "Z"
    assert stage.GetTimeCodesPerSecond() == 24.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, FRAMES)
    counts = set()
    for frame in range(1, FRAMES + 1):
        records = read_particles(baked / f"particles/particles_{frame:04d}.ply")
        for code, name in PHASE_PRIMS.items():
            p = records[records["phase"] == code]
            points = UsdGeom.Points(stage.GetPrimAtPath(f"/World/{name}"))
            primvars = UsdGeom.PrimvarsAPI(points)
            got = lambda attr: np.asarray(attr.Get(frame))  # noqa: E731
            counts.add((name, len(p)))
            assert np.array_equal(got(points.GetPointsAttr()).reshape(-1, 3),
                                  np.stack([p["x"], p["y"], p["z"]], 1))
            assert np.array_equal(got(points.GetVelocitiesAttr()).reshape(-1, 3),
                                  np.stack([p["vx"], p["vy"], p["vz"]], 1))
            assert got(points.GetWidthsAttr()).dtype == np.float32
            assert np.array_equal(got(points.GetWidthsAttr()), 2 * p["radius"])  # float32 exact
            assert np.array_equal(got(points.GetIdsAttr()), p["id"])
            for field in ("mass", "moisture", "phase", "id"):
                assert np.array_equal(got(primvars.GetPrimvar(field)), p[field]), (frame, name, field)
            assert primvars.GetPrimvar("mass").GetInterpolation() == "vertex"
    assert len(counts) > 6, "the point counts change from frame to frame"


def test_the_liquid_mesh_and_the_dust_volume_follow_the_layers(baked):
    from pxr import UsdGeom, UsdVol

    from simcore.io.liquid_mesh import read_liquid_mesh

    stage = open_stage(baked / "stage.usda")
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/LiquidSurface"))
    volume = UsdVol.Volume(stage.GetPrimAtPath("/World/DustCloud"))
    assert sorted(volume.GetFieldPaths()) == ["density", "velocity"]
    for frame in range(1, FRAMES + 1):
        ply = read_liquid_mesh(baked / f"liquid/liquid_{frame:04d}.ply")
        assert np.array_equal(np.asarray(mesh.GetPointsAttr().Get(frame)).reshape(-1, 3), ply.vertices)
        assert np.array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get(frame)), ply.triangles.ravel())
        assert set(np.asarray(mesh.GetFaceVertexCountsAttr().Get(frame))) == {3}
        for name in ("density", "velocity"):
            asset = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(f"/World/DustCloud/{name}"))
            assert asset.GetFieldNameAttr().Get() == name
            path = asset.GetFilePathAttr().Get(frame)
            assert not Path(path.path).is_absolute()  # relative, resolved against its clip
            assert Path(path.resolvedPath) == (baked / f"dust/dust_{frame:04d}.vdb").resolve()


def test_colliders_are_meshes_and_the_moving_one_is_animated(baked):
    from pxr import UsdGeom

    stage = open_stage(baked / "stage.usda")
    box, sphere = (UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/Colliders/collider_{i}")) for i in (0, 1))
    world = lambda mesh, frame: np.asarray(mesh.ComputeLocalToWorldTransform(frame)).T  # noqa: E731
    lo = np.asarray(box.GetPointsAttr().Get()).min(axis=0) + world(box, 3)[:3, 3]
    assert lo == pytest.approx((0.35, 0.05, 0.0))
    for frame, centre in ((1, (0.1, 0.4, 0.3)), (3, (0.1 + 0.2 / 3, 0.4, 0.3 + 0.1 / 3)), (4, (0.2, 0.4, 0.35))):
        assert world(sphere, frame)[:3, 3] == pytest.approx(centre)
    radius = np.linalg.norm(np.asarray(sphere.GetPointsAttr().Get()), axis=1)
    assert radius == pytest.approx(0.05, rel=1e-6)


def test_the_stage_is_one_clip_a_frame_and_verifies(baked):
    from pxr import Usd

    stage = open_stage(baked / "stage.usda")
    clips = Usd.ClipsAPI(stage.GetPrimAtPath("/World"))
    assert [p.path for p in clips.GetClipAssetPaths()] == [f"./stage_clips/frame_{f:04d}.usdc"
                                                          for f in range(1, FRAMES + 1)]
    manifest = json.loads((baked / "manifest.json").read_text())
    assert manifest["stage"] == "stage.usda" and "stage_clips/frame_0004.usdc" in manifest["files"]
    proc = simcore("info", str(baked), "--verify")
    assert proc.returncode == 0 and proc.stdout.startswith("verified: frames 1-4"), proc.stdout


def test_simcore_usd_writes_a_stage_for_a_frame_range_in_either_format(baked, tmp_path):
    """``--frames 1-2`` ends the stage at frame 2; a ``.usdc`` root covers every finished frame."""
    out = simcore("usd", str(baked), "--out", str(tmp_path / "short.usda"), "--frames", "1-2")
    assert out.returncode == 0, out.stderr
    assert open_stage(tmp_path / "short.usda").GetEndTimeCode() == 2.0
    proc = simcore("usd", str(baked), "--out", str(tmp_path / "all.usdc"))
    assert proc.returncode == 0, proc.stderr
    assert open_stage(tmp_path / "all.usdc").GetEndTimeCode() == FRAMES


# -- a hostile cache ---------------------------------------------------------------------------
@pytest.mark.parametrize("damage, message", [
    (lambda c: (c / "particles/particles_0003.ply").unlink(), "particles_0003.ply"),
    (lambda c: (c / "particles/particles_0002.ply").write_bytes(
        (c / "particles/particles_0002.ply").read_bytes()[:700]), "particles_0002.ply"),
    (lambda c: (c / "dust/dust_0004.vdb").unlink(), "dust_0004.vdb"),
])
def test_a_hostile_cache_is_one_line_and_no_stage(baked, tmp_path, damage, message):
    cache = tmp_path / "cache"
    shutil.copytree(baked, cache)
    damage(cache)
    out = tmp_path / "out" / "shot.usda"
    proc = simcore("usd", str(cache), "--out", str(out))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], proc.stderr
    assert not out.exists() and not (tmp_path / "out" / "shot_clips").exists()


# -- Blender imports the stage ------------------------------------------------------------------
needs_bpy = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")


@needs_bpy
def test_blender_imports_points_with_their_attributes_and_the_volume_sequence(baked, tmp_path):
    from simcore.io.ply import read_particles
    from simcore.io.usd_stage import PHASE_PRIMS

    args = {"stage": str(baked / "stage.usda"), "frames": [1, 2, 4]}
    proc = subprocess.run([sys.executable, __file__, "blender", json.dumps(args)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(next(line for line in proc.stdout.splitlines() if line.startswith(MARKER))[len(MARKER):])
    for frame in args["frames"]:
        records = read_particles(baked / f"particles/particles_{frame:04d}.ply")
        for code, name in PHASE_PRIMS.items():
            p = records[records["phase"] == code]
            got = result["points"][str(frame)][name]
            assert got["count"] == len(p), (frame, name)
            if len(p):
                assert np.array_equal(np.asarray(got["id"]), p["id"])
                assert np.array_equal(np.asarray(got["radius"], np.float32), p["radius"])
                assert np.array_equal(np.asarray(got["mass"], np.float32), p["mass"])
                assert np.array_equal(np.asarray(got["velocity"], np.float32).reshape(-1, 3),
                                      np.stack([p["vx"], p["vy"], p["vz"]], 1))
                assert np.array_equal(np.asarray(got["position"], np.float32).reshape(-1, 3),
                                      np.stack([p["x"], p["y"], p["z"]], 1))
        assert Path(result["volume"][str(frame)]).resolve() == (baked / f"dust/dust_{frame:04d}.vdb").resolve()
    assert result["volume_sequence"] == [True, 1, FRAMES]
    assert result["grids"] == ["density", "velocity"]


def blender_session(args: dict) -> dict:
    """Import the stage and read every frame's evaluated point clouds and volume file."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=args["stage"], set_frame_range=True)
    scene = bpy.context.scene
    objects = {obj.name: obj for obj in scene.objects}
    result = {"points": {}, "volume": {}}
    for frame in args["frames"]:
        scene.frame_set(frame)
        graph = bpy.context.evaluated_depsgraph_get()
        frame_points = result["points"][str(frame)] = {}
        for name in ("Grains", "DustParticles", "LiquidParticles"):
            cloud = objects[name].evaluated_get(graph).data
            count = len(cloud.points)
            entry = {"count": count}
            for attr, width in (("id", 1), ("radius", 1), ("mass", 1), ("velocity", 3), ("position", 3)):
                if count and attr in cloud.attributes:
                    kind = cloud.attributes[attr].data_type
                    values = np.zeros(count * width, np.int32 if kind == "INT" else np.float32)
                    cloud.attributes[attr].data.foreach_get("vector" if width == 3 else "value", values)
                    entry[attr] = values.tolist()
            frame_points[name] = entry
        volume = objects["DustCloud"].evaluated_get(graph).data
        volume.grids.load()
        result["volume"][str(frame)] = bpy.path.abspath(volume.grids.frame_filepath)
        result["grids"] = sorted(g.name for g in volume.grids)
    volume = objects["DustCloud"].data
    result["volume_sequence"] = [bool(volume.is_sequence), volume.frame_start, volume.frame_duration]
    return result


if __name__ == "__main__":
    if sys.argv[1:2] != ["blender"]:
        sys.exit("usage: python tests/io/test_usd.py blender '{json arguments}'")
    print(MARKER + json.dumps(blender_session(json.loads(sys.argv[2]))), flush=True)
