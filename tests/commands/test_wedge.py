"""``simcore wedge`` on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` processes
on 127.0.0.1 bake a 2 x 2 wedge of a collapsing sand column (friction angle x density) and
its contact sheet; a worker killed with SIGKILL mid-bake loses no finished frame; a finished
wedge re-run bakes nothing; a bad ``--vary`` is refused before anything is written."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import REPO, read_png, write_scene

from simcore.commands import cli
from simcore.commands.wedge import cluster
from simcore.commands.wedge.variants import parse_vary, plan
from simcore.io.lock import holder
from simcore.io.manifest import read_manifest
from simcore.io.ply import read_particles
from simcore.io.verify import verify_cache

DASK = Path(sys.executable).parent / "dask"
pytestmark = pytest.mark.skipif(not DASK.is_file(), reason="needs Dask distributed's `dask` command")
needs_bpy = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")

# A column of sand 0.25 m wide and 0.375 m tall in a slab 3 cells thick (16 cells along x) collapses
# onto a rough floor in half a second: the heap it leaves is steeper the larger its friction angle;
# its density does not change its shape (rigid-plastic grains under gravity alone).
FLOOR = 0.0625
SCENE = """
[scene]
name = "column"
fps = 24
frames = 24

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 0.1875, 0.5]
resolution = 16
wall_friction = 0.0

[materials.sand]
kind = "granular"
density = 1600.0
friction_angle = 30.0

[[emitters]]
material = "sand"
shape = "box"
min = [0.375, 0.0, 0.0625]
max = [0.625, 0.1875, 0.4375]

[[colliders]]
shape = "box"
min = [-1.0, -1.0, -1.0]
max = [2.0, 2.0, 0.0625]
friction = 0.6
"""
VARY = ["--vary", "materials.sand.friction_angle=20,45", "--vary", "materials.sand.density=1600,2400"]
NAMES = [f"friction_angle-{phi}_density-{rho}" for phi in (20, 45) for rho in (1600, 2400)]
SHEET = ["--sheet", "24", "--resolution", "160x90", "--samples", "4"]


def wedge(folder: Path, *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simcore", "wedge", "scene.toml", *args, "--progress", "json"],
                          cwd=folder, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker --no-nanny`` processes (one task each at a time);
    yields ``(address, workers)``."""
    folder = tmp_path_factory.mktemp("dask")
    file = folder / "scheduler.json"
    common = dict(cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    scheduler = subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                  "--no-dashboard", "--scheduler-file", str(file)], **common)
    processes = [scheduler]
    try:
        deadline = time.monotonic() + 60
        while not file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(file.read_text())["address"]
        workers = [subprocess.Popen([str(DASK), "worker", address, "--nthreads", "1", "--no-nanny",
                                     "--no-dashboard", "--name", f"w{i}"], **common) for i in range(2)]
        processes += workers
        yield address, workers
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                process.terminate()
                process.wait(timeout=30)


@pytest.fixture(scope="module")
def baked(dask_cluster, tmp_path_factory):
    """The 2 x 2 wedge baked on the cluster, with a contact sheet of frame 24."""
    address, _ = dask_cluster
    folder = tmp_path_factory.mktemp("wedge")
    write_scene(folder, SCENE)
    sheet = SHEET if importlib.util.find_spec("bpy") else []
    return folder, wedge(folder, *VARY, "--out", "out", "--scheduler", address, *sheet)


def index(out: Path) -> dict:
    return json.loads((out / "wedge.json").read_text())


def heap_angle(cache: Path) -> float:
    """The last frame's heap: the angle (degrees) of its height over half its footprint."""
    manifest = read_manifest(cache)
    a = read_particles(cache / "particles" / f"particles_{manifest['last_frame']:04d}.ply")
    height = np.percentile(a["z"], 99) - FLOOR
    left, right = np.percentile(a["x"], [2, 98])
    return float(np.degrees(np.arctan(height / ((right - left) / 2))))


def test_every_variant_is_baked_and_verifies(baked):
    folder, proc = baked
    assert proc.returncode == 0, proc.stderr[-3000:]
    records = index(folder / "out")["variants"]
    assert [r["name"] for r in records] == NAMES
    for record in records:
        assert record["state"] == "done" and record["frames_done"] == 24 and record["wall_seconds"] > 0
        assert (folder / "out" / record["scene"]).is_file()
        assert verify_cache(folder / "out" / record["folder"]).ok, record["name"]
    assert records[1]["values"] == {"materials.sand.friction_angle": 20, "materials.sand.density": 2400}
    events = [json.loads(line) for line in proc.stdout.splitlines()]
    assert {e["variant"] for e in events if e["event"] == "variant" and e["state"] == "done"} == set(NAMES)


def test_the_heaps_follow_their_friction_angles(baked):
    """At both densities the 45-degree sand stands at least 10 degrees steeper than the
    20-degree sand, and density changes the heap by less than that (3 degrees)."""
    folder, _ = baked
    angle = {name: heap_angle(folder / "out" / name) for name in NAMES}
    for rho in (1600, 2400):
        assert angle[f"friction_angle-45_density-{rho}"] - angle[f"friction_angle-20_density-{rho}"] >= 10, angle
    for phi in (20, 45):
        light, heavy = angle[f"friction_angle-{phi}_density-1600"], angle[f"friction_angle-{phi}_density-2400"]
        assert abs(light - heavy) <= 3, angle


@needs_bpy
def test_the_contact_sheet_shows_four_labelled_tiles(baked):
    folder, _ = baked
    sheets = index(folder / "out")["sheets"]
    assert [s["frame"] for s in sheets] == [24] and sheets[0]["image"] == "sheet_0024.png"
    rgb = read_png(folder / "out" / "sheet_0024.png")[..., :3].astype(int)
    tiles = sheets[0]["tiles"]
    assert [t["variant"] for t in tiles] == NAMES
    assert rgb.shape[1] == 2 * 160 and len({tuple(t["image"][:2]) for t in tiles}) == 4
    for tile in tiles:
        x0, y0, x1, y1 = tile["image"]
        assert (x1 - x0, y1 - y0) == (160, 90)
        image = rgb[y0:y1, x0:x1]
        sand = (image[..., 0] - image[..., 2]) > 15  # the add-on's grains: redder than blue, the floor is not
        assert sand.sum() > 20, (tile["variant"], sand.sum())
        x0, y0, x1, y1 = tile["label_box"]
        ink = (rgb[y0:y1, x0:x1].max(axis=-1) < 180).sum()  # dark text on the white strip
        assert ink > 30, (tile["variant"], ink)
        phi, rho = tile["variant"].removeprefix("friction_angle-").split("_density-")
        assert tile["label"] == f"friction_angle {phi}, density {rho}"


def test_a_finished_wedge_run_again_bakes_nothing(baked, dask_cluster):
    folder, _ = baked
    out = folder / "out"
    files = sorted(p for p in out.rglob("*") if p.is_file() and p.name != "wedge.json")
    before = {p: p.stat().st_mtime_ns for p in files}
    proc = wedge(folder, *VARY, "--out", "out", "--scheduler", dask_cluster[0])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "all 4 variants are baked already" in proc.stdout
    assert {p: p.stat().st_mtime_ns for p in files} == before
    assert [r["state"] for r in index(out)["variants"]] == ["skipped"] * 4


@pytest.mark.parametrize("vary, said", [
    ("materials.sand.friction_angle=30,95", "--vary materials.sand.friction_angle=95: scene.toml: "
                                            "materials.sand.friction_angle: out of range"),
    ("materials.sand.frction_angle=30", "--vary materials.sand.frction_angle=30: scene.toml: "),
    ("domain.resolution=16,two", "--vary domain.resolution=two: scene.toml: domain.resolution: must be"),
    ("friction_angle", "--vary: expected KEY=V1,V2,..."),
])
def test_a_bad_vary_is_refused_and_nothing_is_written(tmp_path, vary, said):
    write_scene(tmp_path, SCENE)
    proc = subprocess.run([sys.executable, "-m", "simcore", "wedge", "scene.toml", "--vary", vary, "--out", "out"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: " + said), lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.toml"]


def finished_frames(cache: Path) -> dict[str, tuple[int, int]]:
    """The particle files of the frames the manifest lists as finished: inode and mtime."""
    try:
        manifest = read_manifest(cache)
    except Exception:
        return {}
    last = manifest["last_frame"] or 0
    files = [cache / "particles" / f"particles_{f:04d}.ply" for f in range(1, last + 1)]
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in files}


def test_a_worker_killed_mid_bake_loses_no_finished_frame(dask_cluster, tmp_path):
    """SIGKILL the worker running the bake once it has finished 3 frames: the scheduler runs the
    task on the other worker, which resumes from the checkpoint; the frames finished before
    the kill are the same files (inode and mtime), and the cache verifies."""
    address, workers = dask_cluster
    write_scene(tmp_path, SCENE.replace("frames = 24", "frames = 32"))
    proc = subprocess.Popen([sys.executable, "-m", "simcore", "wedge", "scene.toml", "--vary",
                             "materials.sand.friction_angle=35", "--out", "out", "--scheduler", address,
                             "--progress", "json"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    cache = tmp_path / "out" / "friction_angle-35"
    worker_pids = {w.pid: w for w in workers if w.poll() is None}
    victim, frames, deadline = None, {}, time.monotonic() + 600
    while victim is None and time.monotonic() < deadline and proc.poll() is None:
        held, frames = holder(cache), finished_frames(cache)
        if held and len(frames) >= 3:
            parent = int(Path(f"/proc/{held['pid']}/stat").read_text().rsplit(")", 1)[1].split()[1])
            victim = worker_pids.get(parent)
            if victim is not None:
                os.kill(victim.pid, signal.SIGKILL)
        time.sleep(0.2)
    assert victim is not None, "the bake reached frame 3 on no worker"
    _, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 0, stderr[-3000:]
    now = finished_frames(cache)
    assert {name: now[name] for name in frames} == frames  # not one finished frame rewritten
    assert verify_cache(cache).ok and read_manifest(cache)["last_frame"] == 32
    assert "resuming after frame" in cache.with_suffix(".log").read_text()


NODE = shutil.which("node")
JOB_TYPE = REPO / "scripts" / "flamenco" / "test_simcore_wedge.js"


# CI installs Node (.ci/run): there the test runs or fails, never skips.
@pytest.mark.skipif(NODE is None and not os.environ.get("CI"), reason="needs Node.js (apt-get install nodejs)")
def test_the_flamenco_job_type_compiles_a_task_per_variant_in_simcores_order(tmp_path):
    """The job type's compileJob (run under Node with stand-ins for Flamenco's objects) gives
    one task per variant, whose arguments simcore's parser reads as that variant, and a
    contact-sheet task after them."""
    proc = subprocess.run([NODE, str(JOB_TYPE)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-3000:]
    tasks = json.loads(proc.stdout)
    parser, _ = cli._parser()
    parsed = [parser.parse_args(task["args"]) for task in tasks]
    assert [args.command for args in parsed] == ["wedge"] * 7
    variants = plan(Path(parsed[0].scene), [parse_vary(text) for text in parsed[0].vary], tmp_path)
    assert [args.variant for args in parsed[:6]] == list(range(1, 7)) and parsed[6].sheet == "24"
    for task, args in zip(tasks[:6], parsed):
        values = variants[args.variant - 1].values
        phi, velocity = values["materials.sand.friction_angle"], values["emitters.0.velocity"]
        assert task["name"] == f"bake {args.variant}: friction_angle={phi}, velocity={velocity}"


def test_the_variants_are_the_product_named_after_their_values(tmp_path):
    """The last key varies fastest; two keys ending alike keep their whole dotted names; a
    vector's value names its folder by its components; bakes ask for a GPU only on a cluster
    that has GPU workers, and not for the CPU backend."""
    varies = [parse_vary("materials.sand.friction_angle=30,40"), parse_vary("materials.dust.friction_angle=10"),
              parse_vary("emitters.0.velocity=[0, 0, -1],[0,0,-2.5]")]
    variants = plan(tmp_path / "scene.toml", varies, tmp_path / "out")
    assert [v.name for v in variants] == [
        f"materials-sand-friction_angle-{a}_materials-dust-friction_angle-10_velocity-{v}"
        for a in (30, 40) for v in ("0x0x-1", "0x0x-2.5")]
    assert variants[1].values == {"materials.sand.friction_angle": 30, "materials.dust.friction_angle": 10,
                                  "emitters.0.velocity": [0, 0, -2.5]}
    assert variants[1].scene == tmp_path / "out" / f"{variants[1].name}.toml"
    assert variants[1].label() == "friction_angle 30, friction_angle 10, velocity 0x0x-2.5"
    assert cluster._resources(True, None) == {"resources": {"GPU": 1}} == cluster._resources(True, "cuda")
    assert cluster._resources(True, "cpu") == {} == cluster._resources(False, None)
