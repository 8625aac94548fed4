"""The deterministic mode (docs/reliability.md, *Repeatable bakes*): two bakes of a scene with
``--deterministic`` on one machine write the same bytes.

Every shipped scene is baked twice in this process at 12 cells on its longest axis for three
frames, and the caches are compared: every frame file (particles PLY, dust VDB, liquid mesh) byte
for byte, the manifest whole, the stats apart from their wall times. Three scenes go further,
each baked once by a ``simcore bake`` process and once in this one, to where the default mode
was seen to differ between two bakes on the 2-core machine: the dam break at a quarter of its cells (from frame 3:
the order in which threads binned particles into a cell, and the pressure solve's dot
products), a sand block settling into rigid groups (the groups' sums) and the dust pour
(its transitions' appends).
"""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from simcore.commands.bake import bake
from simcore.scene import load_scene

ROOT = Path(__file__).resolve().parents[2]
SCENES = sorted(p for p in (ROOT / "scenes").glob("*.toml") if p.name != "gallery.toml")
CELLS = 12  # on the longest axis
FRAMES = 3
TIMES = ("wall_seconds", "surface_seconds")  # the stats' keys that time the machine, not the bake

SETTLING_SAND = """
[scene]
name = "settling_sand"
frames = 24

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 1.0, 0.5]
resolution = 32
wall_friction = 0.5

[materials.sand]
preset = "dry_sand"

[[emitters]]
material = "sand"
shape = "box"
min = [0.3, 0.3, 0.0]
max = [0.7, 0.7, 0.3]
"""


def contents(cache: Path) -> dict:
    """What two equal bakes must share: every frame file's bytes, the manifest, the stats rows
    without their times. (The checkpoint is a zip archive stamped with the time it was written,
    and the lock is the writer's: neither is part of the result.)"""
    out = {}
    for path in sorted(cache.rglob("*")):
        rel = path.relative_to(cache).as_posix()
        if not path.is_file() or rel.startswith("checkpoint/") or rel in ("manifest.json", "stats.jsonl", ".lock"):
            continue
        out[rel] = path.read_bytes()
    out["manifest.json"] = json.loads((cache / "manifest.json").read_text())
    rows = [json.loads(line) for line in (cache / "stats.jsonl").read_text().splitlines()]
    out["stats.jsonl"] = [{k: v for k, v in row.items() if k not in TIMES} for row in rows]
    return out


def assert_same_caches(a: Path, b: Path) -> None:
    first, second = contents(a), contents(b)
    assert sorted(first) == sorted(second)
    frames = [rel for rel in first if rel not in ("manifest.json", "stats.jsonl")]
    assert frames, "no frame files"
    differing = [rel for rel in first if first[rel] != second[rel]]
    assert not differing, f"differ between two deterministic bakes: {differing}"


def bake_twice(tmp_path: Path, scene_file: Path, scale: float, frames: int, process: bool) -> tuple[Path, Path]:
    """Two deterministic bakes: the first by a ``simcore bake --deterministic`` process when
    ``process``, else in this one; the second in this one."""
    a, b = tmp_path / "a", tmp_path / "b"
    scene = load_scene(scene_file, scale=scale)
    scene = replace(scene, solver=replace(scene.solver, deterministic=True))
    if process:
        command = [sys.executable, "-m", "simcore", "bake", str(scene_file), "--out", str(a), "--scale",
                   repr(scale), "--frames", str(frames), "--deterministic", "--progress", "none"]
        proc = subprocess.run(command, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
    else:
        assert bake(scene, a, frames=(1, frames), progress="none") == 0
    assert bake(scene, b, frames=(1, frames), progress="none") == 0
    return a, b


def small_scale(scene_file: Path) -> float:
    return CELLS / load_scene(scene_file).domain.resolution


@pytest.mark.parametrize("scene_file", SCENES, ids=lambda p: p.stem)
def test_two_deterministic_bakes_of_a_shipped_scene_are_identical(tmp_path, scene_file):
    assert_same_caches(*bake_twice(tmp_path, scene_file, small_scale(scene_file), FRAMES, process=False))


@pytest.mark.parametrize("case", ["dam_break", "settling_sand", "dust_pour"])
def test_two_deterministic_bakes_repeat_where_the_default_mode_differed(tmp_path, case):
    if case == "settling_sand":
        scene_file, scale, frames = tmp_path / "settling_sand.toml", 1.0, 24
        scene_file.write_text(SETTLING_SAND)
    else:
        scene_file = ROOT / "scenes" / f"{case}.toml"
        scale, frames = {"dam_break": (0.25, 8), "dust_pour": (0.5, 8)}[case]
    a, b = bake_twice(tmp_path, scene_file, scale, frames, process=True)
    assert_same_caches(a, b)
    if case == "settling_sand":  # it did settle into rigid groups: the part this case is for
        rows = contents(a)["stats.jsonl"]
        assert rows[-1]["max_speed"] < 0.5, rows[-1]


def test_a_deterministic_bake_resumes_only_as_one(tmp_path):
    """The manifest records the mode; resuming a deterministic cache without --deterministic
    (or the other way round) is refused, naming the flag, and writes nothing."""
    scene_file = ROOT / "scenes" / "still_water.toml"
    out = tmp_path / "cache"
    common = [sys.executable, "-m", "simcore", "bake", str(scene_file), "--out", str(out), "--scale", "0.5",
              "--progress", "none"]
    assert subprocess.run([*common, "--frames", "2", "--deterministic"], capture_output=True).returncode == 0
    assert json.loads((out / "manifest.json").read_text())["deterministic"] is True
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    refused = subprocess.run([*common, "--frames", "3", "--resume"], capture_output=True, text=True)
    assert refused.returncode == 2
    assert "baked with --deterministic" in refused.stderr and "resume with --deterministic" in refused.stderr
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    resumed = subprocess.run([*common, "--frames", "3", "--resume", "--deterministic"], capture_output=True,
                             text=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert json.loads((out / "manifest.json").read_text())["last_frame"] == 3
