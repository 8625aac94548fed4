"""The bake's USD stage (simcore/io/usd_stage.py, ``simcore usd``, ``bake --usd``): usd-core
reads back exactly the cache's files, Blender imports it, a hostile cache leaves no stage.

Run as a script (``python tests/io/test_usd.py blender '{json}'``) this file is the Blender
side of the import test: it prints one line ``BLENDER-RESULT {json}``.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import signal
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


# -- a stopped, killed and resumed bake -----------------------------------------------------------
def bake_until(scene: Path, out: Path, frame: int, signum: int, *extra: str) -> int:
    """Bake (JSON progress) until it reports ``frame``, send it ``signum``; its exit status."""
    proc = subprocess.Popen([sys.executable, "-m", "simcore", "bake", str(scene), "--out", str(out),
                             "--progress", "json", *extra], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)
    try:
        for line in proc.stdout:
            event = json.loads(line)
            assert event["event"] not in ("done", "error"), event
            if event["event"] == "frame" and event["frame"] >= frame:
                break
        proc.send_signal(signum)
        return proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()


def stage_frames(cache: Path) -> int:
    """The stage's last frame, after checking it as usd-core reads it: it starts at frame 1,
    lists one clip a frame up to its end, each a layer on disk, and its particles at the last
    frame are that frame's PLY."""
    from pxr import Sdf, Usd, UsdGeom

    from simcore.io.ply import read_particles
    from simcore.io.usd_stage import PHASE_PRIMS

    stage = open_stage(cache / "stage.usda")
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    assert start == 1.0 and end == int(end), (start, end)
    end = int(end)
    clips = Usd.ClipsAPI(stage.GetPrimAtPath("/World")).GetClipAssetPaths()
    assert [c.path for c in clips] == [f"./stage_clips/frame_{f:04d}.usdc" for f in range(1, end + 1)]
    assert all(Sdf.Layer.FindOrOpen(str(cache / c.path)) is not None for c in clips)
    records = read_particles(cache / f"particles/particles_{end:04d}.ply")
    for code, name in PHASE_PRIMS.items():
        points = UsdGeom.Points(stage.GetPrimAtPath(f"/World/{name}")).GetPointsAttr().Get(end)
        p = records[records["phase"] == code]
        assert np.array_equal(np.asarray(points).reshape(-1, 3), np.stack([p["x"], p["y"], p["z"]], 1)), name
    return end


#: ``python -c KILLED FRAME before|after ARGS...``: ``simcore ARGS...`` that SIGKILLs itself at
#: the manifest's commit of frame FRAME: just before it (every other file of the frame written)
#: or just after it (before the stage's root).
KILLED = """\
import os, signal, sys
import simcore.commands.bake as bake
frame, when, commit = int(sys.argv[1]), sys.argv[2], bake.write_manifest
def write_manifest(out, manifest):
    if manifest["last_frame"] == frame and when == "before":
        os.kill(os.getpid(), signal.SIGKILL)
    commit(out, manifest)
    if manifest["last_frame"] == frame:
        os.kill(os.getpid(), signal.SIGKILL)
bake.write_manifest = write_manifest
from simcore.commands.cli import main
sys.exit(main(sys.argv[3:]))
"""


def killed(frame: int, when: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", KILLED, str(frame), when, *args], capture_output=True,
                          text=True, timeout=600)


def test_a_killed_stopped_and_resumed_bake_keeps_a_stage_of_its_finished_frames(tmp_path):
    """A bake killed (SIGKILL) just before its manifest lists frame 3, whose clip is written:
    the stage reads and covers frames 1-2, the finished ones. Resumed (without ``--usd``: the
    cache keeps its stage) and killed just after the manifest lists frame 3: the stage covers
    1-2, one frame behind, and ``info --verify`` says so. Resumed and stopped by SIGTERM: it
    covers exactly the finished frames and verifies; resumed to the end, all of them."""
    frames = 6
    scene = tmp_path / "shot.toml"
    scene.write_text(SHOT.replace("frames = 4", f"frames = {frames}"))
    cache = tmp_path / "cache"
    bake = ("bake", str(scene), "--out", str(cache), "--progress", "none")
    manifest = lambda: json.loads((cache / "manifest.json").read_text())  # noqa: E731

    proc = killed(3, "before", *bake, "--usd")
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-3000:]
    assert manifest()["last_frame"] == 2 and (cache / "stage_clips/frame_0003.usdc").is_file()
    assert stage_frames(cache) == 2

    proc = killed(3, "after", *bake, "--resume")
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-3000:]
    assert manifest()["last_frame"] == 3 and stage_frames(cache) == 2
    proc = simcore("info", str(cache), "--verify")
    assert proc.returncode != 0 and "covers frames 1-2, the finished frames are 1-3" in proc.stdout + proc.stderr
    assert "--resume rewrites it" in proc.stdout + proc.stderr

    assert bake_until(scene, cache, 4, signal.SIGTERM, "--resume") == 130
    last = manifest()["last_frame"]
    assert 4 <= last < frames and stage_frames(cache) == last
    proc = simcore("info", str(cache), "--verify")
    assert proc.returncode == 0 and proc.stdout.startswith(f"verified: frames 1-{last}"), proc.stdout

    proc = simcore("bake", str(scene), "--out", str(cache), "--resume", "--progress", "none")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert stage_frames(cache) == frames
    proc = simcore("info", str(cache), "--verify")
    assert proc.returncode == 0 and proc.stdout.startswith(f"verified: frames 1-{frames}"), proc.stdout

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


#: The render comparison: per pixel the largest of |R|, |G|, |B| differences, 0..1 (8-bit PNG).
RENDER = {"frame": FRAMES, "size": [96, 72], "samples": 16, "dust_density": 0.5}
MEAN_BOUND, P99_BOUND = 0.004, 0.05
CELL = 0.5 / 16  # the shot's dx, m


def pixel_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """The mean and the 99th percentile over the image of each pixel's largest channel difference."""
    d = np.abs(a - b).max(axis=-1)
    return float(d.mean()), float(np.percentile(d, 99))


@needs_bpy
def test_a_cycles_render_of_the_imported_stage_matches_the_native_loaders(baked, tmp_path):
    """Frame 4 (the dust cloud, its particles, the liquid surface) in Cycles, once from the stage
    through Blender's USD importer and once from the cache through the add-on's loader, with
    one camera, sun, diffuse grey for every surface and a Principled Volume of the grid
    ``density``: the images differ by at most MEAN_BOUND on average and P99_BOUND at the 99th
    percentile of pixels.

    Measured (96x72, 16 samples; frames 2-4, seeds 0-2): mean 0.0007-0.0011, 99th percentile
    0.012-0.016 (3-4 levels of 255), all of it the volume's sampling noise (the points and the
    mesh render identically); the bounds leave a margin of 3-4x. At frame 4, moving the imported
    stage by one cell (1/32 m) gives mean 0.011, 99th percentile 0.25; moving the dust cloud
    alone by two cells 0.010 and 0.12 (by one cell still 0.0057 and 0.067): both moves fail the
    bounds, which this test checks too. The liquid particles and the colliders are left out of
    the stage's image, as the loader does not show them (the surface shows the liquid; the
    artist has the colliders); the usd-core tests above check them.
    """
    manifest = json.loads((baked / "manifest.json").read_text())
    d = manifest["domain"]
    domain = [d["min"], [lo + n * d["dx"] for lo, n in zip(d["min"], d["shape"])]]
    assert d["dx"] == CELL
    args = {**RENDER, "stage": str(baked / "stage.usda"), "cache": str(baked), "domain": domain,
            "out": str(tmp_path), "moves": {"stage_moved": ["World", CELL],
                                            "cloud_moved": ["DustCloud", 2 * CELL]}}
    proc = subprocess.run([sys.executable, __file__, "render", json.dumps(args)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and MARKER in proc.stdout, proc.stderr[-3000:]
    image = {name: np.load(tmp_path / f"{name}.npy") for name in ("imported", "native", *args["moves"])}
    assert image["native"].shape == (72, 96, 3) and image["native"].std() > 0.05, "an empty picture"
    mean, p99 = pixel_difference(image["imported"], image["native"])
    assert mean < MEAN_BOUND and p99 < P99_BOUND, (mean, p99)
    for moved in args["moves"]:
        mean, p99 = pixel_difference(image[moved], image["native"])
        assert mean > MEAN_BOUND and p99 > P99_BOUND, (moved, mean, p99)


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


# -- the render comparison (Blender side) ---------------------------------------------------------
def _look(scene, domain: tuple, size, samples: int) -> None:
    """The render both scenes share: Cycles on the CPU, a fixed seed, a sun, a grey sky and a
    camera on the domain from the front left; the Standard view transform (no tone curve)."""
    import bpy
    from mathutils import Vector

    lo, hi = Vector(domain[0]), Vector(domain[1])
    centre = (lo + hi) / 2
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples, scene.cycles.seed = samples, 0
    scene.cycles.use_adaptive_sampling = scene.cycles.use_denoising = False
    scene.cycles.max_bounces = 2
    scene.cycles.volume_biased = True  # ray marching, as before Blender 5.0: a tenth of the time
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.render.image_settings.file_format = "PNG"
    world = bpy.data.worlds.new("Sky")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.05, 0.05, 0.05, 1.0)
    scene.world = world
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (0.6, 0.25, -0.7)
    scene.collection.objects.link(sun)
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.location = centre + (hi - lo).length * Vector((0.45, -0.85, 0.6))
    camera.rotation_euler = (centre - camera.location).to_track_quat("-Z", "Y").to_euler()
    camera.data.lens = 40.0
    scene.collection.objects.link(camera)
    scene.camera = camera


def _materials(density: float):
    """One diffuse grey for every surface; the dust a Principled Volume of the grid
    ``density`` times ``density``."""
    import bpy

    plain = bpy.data.materials.new("Plain")
    nodes = plain.node_tree.nodes
    nodes.remove(nodes["Principled BSDF"])
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (0.7, 0.7, 0.7, 1.0)
    plain.node_tree.links.new(diffuse.outputs["BSDF"], nodes["Material Output"].inputs["Surface"])
    dust = bpy.data.materials.new("Dust")
    nodes = dust.node_tree.nodes
    nodes.remove(nodes["Principled BSDF"])
    volume = nodes.new("ShaderNodeVolumePrincipled")
    volume.inputs["Density"].default_value = density
    volume.inputs["Density Attribute"].default_value = "density"
    dust.node_tree.links.new(volume.outputs["Volume"], nodes["Material Output"].inputs["Volume"])
    return plain, dust


def _render(scene, path: Path) -> np.ndarray:
    """Render the scene's frame to ``path`` (PNG) and return its RGB pixels, 0..1, rows from the bottom."""
    import bpy

    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(str(path))
    pixels = np.empty(len(image.pixels), np.float32)
    image.pixels.foreach_get(pixels)
    return pixels.reshape(image.size[1], image.size[0], 4)[..., :3]


def _imported_stage(args: dict, plain, dust) -> None:
    """The stage through Blender's USD importer, its liquid particles and colliders hidden
    (the native loader shows the liquid as its surface and leaves the colliders to the artist)."""
    import bpy

    bpy.ops.wm.usd_import(filepath=args["stage"], set_frame_range=True)
    hidden = [bpy.data.objects[name] for name in ("LiquidParticles", "Colliders")]
    for obj in bpy.context.scene.objects:
        if any(obj == h or obj in h.children_recursive for h in hidden):
            obj.hide_render = True
        elif obj.type in ("MESH", "POINTCLOUD"):
            obj.data.materials.clear()
            obj.data.materials.append(plain)
        elif obj.type == "VOLUME":
            obj.data.materials.clear()
            obj.data.materials.append(dust)


def _native_cache(args: dict, plain, dust) -> None:
    """The cache through the add-on's loader (blender_addon/loader.py), the add-on's
    materials swapped for the shared ones."""
    import bpy

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from blender_addon import geometry_nodes, loader, properties

    properties.register()
    domain = bpy.data.objects.new("Domain", None)
    bpy.context.scene.collection.objects.link(domain)
    domain.simcore.role = "DOMAIN"
    settings = domain.simcore.domain
    settings.cache_directory = args["cache"]
    loader.load_cache(bpy.context, domain)
    geometry_nodes.set_inputs(loader._cache_modifier(settings.particles_object), Granular_Material=plain,
                              Dust_Material=plain, Liquid_Material=plain)
    geometry_nodes.set_inputs(loader._cache_modifier(settings.liquid_object), Liquid_Material=plain)
    settings.dust_object.data.materials.clear()
    settings.dust_object.data.materials.append(dust)


def render_session(args: dict) -> dict:
    """Render frame ``frame`` of the stage imported (``imported``), then with each of the
    ``moves`` ``{image: [object, meters along x]}`` applied in turn, then of the cache
    loaded by the add-on (``native``): one camera, light and shading; each image goes to
    ``out/IMAGE.npy``."""
    import bpy

    out = Path(args["out"])
    for source in ("imported", "native"):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        _look(scene, args["domain"], args["size"], args["samples"])
        plain, dust = _materials(args["dust_density"])
        (_imported_stage if source == "imported" else _native_cache)(args, plain, dust)
        scene.frame_set(args["frame"])
        np.save(out / f"{source}.npy", _render(scene, out / f"{source}.png"))
        for image, (name, dx) in (args["moves"].items() if source == "imported" else ()):
            bpy.data.objects[name].location.x += dx
            scene.frame_set(args["frame"])
            np.save(out / f"{image}.npy", _render(scene, out / f"{image}.png"))
            bpy.data.objects[name].location.x -= dx
    return {"images": ["imported", *args["moves"], "native"]}

if __name__ == "__main__":
    sessions = {"blender": blender_session, "render": render_session}
    if sys.argv[1:2] not in ([name] for name in sessions):
        sys.exit("usage: python tests/io/test_usd.py blender|render '{json arguments}'")
    print(MARKER + json.dumps(sessions[sys.argv[1]](json.loads(sys.argv[2]))), flush=True)
