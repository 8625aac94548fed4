"""`simcore bake / validate / info` end to end on the CPU: the cache, progress, resume, stopping.

Every bake runs in a subprocess (`python -m simcore ... --arch cpu`), as the Blender add-on
runs it. All bakes share one small scene (one grid shape), so Taichi compiles its kernels
once (about 20 s the first time, then they come from Taichi's offline cache); a bake of
the 8 frames then takes a few seconds.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest
from support import write_scene

from simcore.io.ply import read_particles
from simcore.solver.device import device_name

TIMEOUT = 300  # seconds for any one simcore process
FRAMES = 8
FPS = 24.0
PARTICLES = "particles/particles_{:04d}.ply"
LIQUID = "liquid/liquid_{:04d}.ply"

# 0.5 m cube at resolution 16 (dx = 1/32 m); a 0.25 x 0.25 x 0.125 m block of water in a
# corner (8 x 8 x 4 cells x 8 particles per cell = about 2000 particles) collapses.
SCENE = """\
# A small dam break for the bake tests.
[scene]
name = "tiny"
fps = 24
frames = 8

[domain]
min = [0.0, 0.0, 0.0]
max = [0.5, 0.5, 0.5]
resolution = 16

[materials.water]
kind = "liquid"

[[emitters]]
material = "water"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.25, 0.25, 0.125]
velocity = [0.0, 0.0, 0.0]
"""

EVENTS = {"message", "start", "compile", "frame", "done", "stopped", "error"}


# --- helpers ---------------------------------------------------------------------------------


def tiny_scene(folder: Path, text: str = SCENE) -> Path:
    """The small dam break (or ``text``, an edit of it) as ``folder/tiny.toml``."""
    return write_scene(folder, text, "tiny.toml")


def edited(*replacements: tuple[str, str]) -> str:
    text = SCENE
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    return text


def simcore(*args, cwd: Path | None = None, timeout: float = TIMEOUT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simcore", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


def bake(scene: Path, out: Path, *extra, progress: str = "json") -> subprocess.CompletedProcess:
    return simcore("bake", scene, "--out", out, "--arch", "cpu", "--progress", progress, *extra,
                   cwd=scene.parent)


def events(stdout: str) -> list[dict]:
    """Every stdout line is one JSON object with a known ``event``; nothing else is printed."""
    out = []
    for line in stdout.splitlines():
        event = json.loads(line)
        assert isinstance(event, dict) and event.get("event") in EVENTS, line
        out.append(event)
    return out


def frame_events(evs: list[dict]) -> list[int]:
    return [e["frame"] for e in evs if e["event"] == "frame"]


def assert_one_error_line(proc: subprocess.CompletedProcess, *fragments: str) -> str:
    err = proc.stderr.strip()
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    assert len(err.splitlines()) == 1 and err.startswith("error: "), proc.stderr
    for fragment in fragments:
        assert fragment in err, f"{fragment!r} not in {err!r}"
    return err


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def tree(folder: Path) -> dict[str, str]:
    """{relative path: SHA-256} of every file under ``folder``."""
    return {p.relative_to(folder).as_posix(): sha(p) for p in sorted(folder.rglob("*")) if p.is_file()}


def manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


def stats(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "stats.jsonl").read_text().splitlines() if line.strip()]


def total_mass(row: dict) -> float:
    return sum(row["mass_kg"].values())


def assert_complete(out: Path, scene: Path, first: int = 1, last: int = FRAMES) -> None:
    """``out`` holds a finished bake of frames first..last of ``scene`` and nothing of another."""
    m = manifest(out)
    assert m["format"] == "simcore-cache" and m["format_version"] == 1
    assert (m["frame_start"], m["frame_end"], m["last_frame"]) == (first, last, last)
    assert m["frames_completed"] == last - first + 1
    assert m["scene"]["name"] == "tiny" and m["scene"]["sha256"] == sha(scene)
    assert m["fps"] == FPS and m["arch"] == "x64"
    assert m["domain"]["shape"] == [16, 16, 16] and m["domain"]["dx"] == pytest.approx(1 / 32)
    assert m["layers"] == {"particles": "particles/particles_{frame:04d}.ply",
                           "liquid": "liquid/liquid_{frame:04d}.ply"}  # a liquid scene: its surface too
    assert (m["stats"], m["checkpoint"]) == ("stats.jsonl", "checkpoint/state.npz")

    # the files list: no duplicates, all exist, and it covers every file of the bake
    files = m["files"]
    assert len(files) == len(set(files))
    for rel in files:
        assert (out / rel).is_file(), rel
    expected = {PARTICLES.format(f) for f in range(first, last + 1)}
    surfaces = {LIQUID.format(f) for f in range(first, last + 1)}
    assert expected | surfaces | {"stats.jsonl", "checkpoint/state.npz"} <= set(files)
    on_disk = {p.relative_to(out).as_posix() for p in (out / "particles").iterdir()}
    assert on_disk == expected, "particle files outside the frame range (or missing)"
    on_disk = {p.relative_to(out).as_posix() for p in (out / "liquid").iterdir()}
    assert on_disk == surfaces, "liquid meshes outside the frame range (or missing)"
    assert not list(out.rglob("*.tmp")), "stale temporaries left behind"

    # particles: a constant count and the same (unique) ids every frame
    ids = None
    for f in range(first, last + 1):
        records = read_particles(out / PARTICLES.format(f))
        assert 1500 < len(records) < 2600, (f, len(records))
        assert np.all(np.isfinite(records["x"])) and np.all(records["phase"] == 2)
        assert len(np.unique(records["id"])) == len(records)
        if ids is None:
            ids = np.sort(records["id"])
            mass = records["mass"].astype(np.float64).sum()
        np.testing.assert_array_equal(np.sort(records["id"]), ids, err_msg=f"ids of frame {f}")
    # stats: one row per frame in order, mass conserved, counts match the files
    rows = stats(out)
    assert [r["frame"] for r in rows] == list(range(first, last + 1))
    for r in rows:
        assert r["time"] == pytest.approx((r["frame"] - first) / FPS)
        assert r["counts"] == {"granular": 0, "dust_particles": 0, "liquid": len(ids)}
        assert total_mass(r) == pytest.approx(total_mass(rows[0]), rel=1e-6)
        assert (r["substeps"] == 0) if r["frame"] == first else (r["substeps"] >= 1)
    assert total_mass(rows[0]) == pytest.approx(mass, rel=1e-5)
    assert (out / "checkpoint" / "state.npz").stat().st_size > 0


class Bake:
    """A bake in the background, its JSON progress read line by line."""

    def __init__(self, scene: Path, out: Path, *extra):
        self.stderr = open(out.parent / f"{out.name}.stderr", "w+")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "simcore", "bake", str(scene), "--out", str(out), "--arch", "cpu",
             "--progress", "json", *extra],
            stdout=subprocess.PIPE, stderr=self.stderr, text=True, cwd=scene.parent)
        self.watchdog = threading.Timer(TIMEOUT, self.proc.kill)
        self.watchdog.start()
        self.events: list[dict] = []

    def read_until(self, event: str, frame: int | None = None) -> dict:
        for line in self.proc.stdout:
            self.events.extend(events(line))
            e = self.events[-1]
            if e["event"] == event and (frame is None or e["frame"] >= frame):
                return e
            assert e["event"] not in ("done", "error"), self.events
        raise AssertionError(f"the bake ended before {event} {frame}: {self.events}, rc {self.proc.wait()}")

    def finish(self) -> int:
        self.events.extend(events(self.proc.stdout.read()))
        rc = self.proc.wait()
        self.watchdog.cancel()
        self.proc.stdout.close()
        self.stderr.seek(0)
        self.stderr_text = self.stderr.read()
        self.stderr.close()
        return rc


# --- one shared bake (frames 1..8) -----------------------------------------------------------


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """(scene, cache, completed process) of a full bake; read only: copy it to change it."""
    root = tmp_path_factory.mktemp("baked")
    scene = tiny_scene(root)
    out = root / "cache"
    proc = bake(scene, out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return scene, out, proc


def copy_cache(baked, tmp_path: Path) -> tuple[Path, Path]:
    """A private copy of the shared bake and its scene file (same bytes, so same SHA-256)."""
    scene, out, _ = baked
    new_scene = tiny_scene(tmp_path, scene.read_text())
    new_out = tmp_path / "cache"
    shutil.copytree(out, new_out)
    return new_scene, new_out


# --- 1. a full bake --------------------------------------------------------------------------


def test_full_bake_progress_and_cache(baked):
    scene, out, proc = baked
    evs = events(proc.stdout)
    kinds = [e["event"] for e in evs if e["event"] not in ("message", "compile")]
    assert kinds == ["start"] + ["frame"] * FRAMES + ["done"]
    # Kernels compile (or load from the offline cache) in frame 1's set-up and frame 2's first
    # substep, each burst closed by a "done" compile event before its frame.
    compiled = [i for i, e in enumerate(evs) if e["event"] == "compile" and e.get("done")]
    second = next(i for i, e in enumerate(evs) if e["event"] == "frame" and e["frame"] == 2)
    assert compiled and compiled[-1] < second
    start = next(e for e in evs if e["event"] == "start")
    assert start.pop("device") == {"backend": "x64", "name": device_name("cpu"), "floats": "f64"}
    assert start == {"event": "start", "arch": "x64", "frame_start": 1, "frame_end": FRAMES}
    frames = [e for e in evs if e["event"] == "frame"]
    assert [e["frame"] for e in frames] == list(range(1, FRAMES + 1))
    for e in frames:
        assert set(e) == {"event", "frame", "of", "substeps", "eta_s"}
        assert e["of"] == FRAMES and isinstance(e["substeps"], int)
        assert e["eta_s"] is None or e["eta_s"] >= 0
    assert frames[0]["substeps"] == 0 and all(e["substeps"] >= 1 for e in frames[1:])
    assert frames[-1]["eta_s"] == 0
    assert "Traceback" not in proc.stderr and "error" not in proc.stderr
    assert_complete(out, scene)
    # the water moved (it is a dam break, not a still frame copied 8 times)
    first, last = (read_particles(out / PARTICLES.format(f)) for f in (1, FRAMES))
    assert not np.array_equal(first["z"], last["z"])
    assert stats(out)[-1]["max_speed"] > 0.1


def test_progress_none_prints_nothing_on_stdout(tmp_path):
    scene = tiny_scene(tmp_path)
    proc = bake(scene, tmp_path / "cache", "--frames", "2", progress="none")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout == ""
    assert_complete(tmp_path / "cache", scene, 1, 2)


# --- 2. stopping and resuming ----------------------------------------------------------------


def test_resume_after_kill(tmp_path):
    scene = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    run = Bake(scene, out)
    run.read_until("frame", 3)
    run.proc.send_signal(signal.SIGKILL)  # a crash
    assert run.finish() == -signal.SIGKILL

    m = manifest(out)
    assert 3 <= m["last_frame"] < FRAMES, "pick a later kill frame or a longer scene"
    finished = {f: sha(out / PARTICLES.format(f)) for f in range(1, m["last_frame"] + 1)}
    rows_before = stats(out)
    assert [r["frame"] for r in rows_before][: m["last_frame"]] == list(finished)

    proc = bake(scene, out, "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    evs = events(proc.stdout)
    assert frame_events(evs) == list(range(m["last_frame"] + 1, FRAMES + 1))
    assert evs[-1]["event"] == "done"
    assert {f: sha(out / PARTICLES.format(f)) for f in finished} == finished
    assert stats(out)[: m["last_frame"]] == rows_before[: m["last_frame"]]
    assert_complete(out, scene)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_stop_by_signal_then_resume(tmp_path, signum):
    scene = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    run = Bake(scene, out)
    reported = run.read_until("frame", 3)["frame"]
    run.proc.send_signal(signum)
    assert run.finish() == 130, run.stderr_text[-3000:]
    assert "Traceback" not in run.stderr_text

    m = manifest(out)
    last = m["last_frame"]
    assert reported <= last < FRAMES
    assert m["frames_completed"] == last
    stopped = run.events[-1]
    assert stopped["event"] == "stopped" and stopped["frame"] == last
    assert frame_events(run.events) == list(range(1, last + 1))
    assert [r["frame"] for r in stats(out)] == list(range(1, last + 1))
    assert not list(out.rglob("*.tmp"))
    finished = {f: sha(out / PARTICLES.format(f)) for f in range(1, last + 1)}

    proc = bake(scene, out, "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert frame_events(events(proc.stdout)) == list(range(last + 1, FRAMES + 1))
    assert {f: sha(out / PARTICLES.format(f)) for f in finished} == finished
    assert_complete(out, scene)


def test_stop_during_startup_exits_130(tmp_path):
    scene = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    run = Bake(scene, out)
    run.read_until("start")
    run.proc.send_signal(signal.SIGTERM)
    assert run.finish() == 130
    assert run.events[-1]["event"] == "stopped"


def test_resume_of_a_finished_bake_changes_nothing(baked, tmp_path):
    scene, out = copy_cache(baked, tmp_path)
    before = tree(out)
    proc = bake(scene, out, "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert frame_events(events(proc.stdout)) == []
    after = tree(out)
    del before["manifest.json"], after["manifest.json"]  # rewritten with the same content
    assert after == before
    assert_complete(out, scene)


def test_resume_extends_the_frame_range(baked, tmp_path):
    scene, out = copy_cache(baked, tmp_path)
    before = tree(out)
    proc = bake(scene, out, "--resume", "--frames", str(FRAMES + 2))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert frame_events(events(proc.stdout)) == [FRAMES + 1, FRAMES + 2]
    after = tree(out)
    for f in range(1, FRAMES + 1):
        assert after[PARTICLES.format(f)] == before[PARTICLES.format(f)]
    assert_complete(out, scene, 1, FRAMES + 2)


def test_resume_after_crash_between_checkpoint_and_manifest(tmp_path):
    scene = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    assert bake(scene, out, "--frames", "4").returncode == 0
    committed = manifest(out)  # frames 1..4
    assert bake(scene, out, "--resume", "--frames", "5").returncode == 0
    # Exactly what a crash just before the manifest write of frame 5 (of 8) leaves on disk:
    # particles_0005.ply, stats rows 1..5 and the checkpoint of frame 5, the manifest of frame 4.
    committed["frame_end"] = FRAMES
    (out / "manifest.json").write_text(json.dumps(committed, indent=2, sort_keys=True) + "\n")
    proc = bake(scene, out, "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert_complete(out, scene)


# --- 3. resume refusals ----------------------------------------------------------------------


@pytest.mark.parametrize("change", ["fps = 25", "fps = 24\nseed = 7"])  # another seed is another scene
def test_resume_refused_when_the_scene_changed(baked, tmp_path, change):
    scene, out = copy_cache(baked, tmp_path)
    # an interrupted bake: roll the manifest back to frame 5 so that there is work to resume
    m = manifest(out)
    m.update(last_frame=5, frames_completed=5)
    (out / "manifest.json").write_text(json.dumps(m, indent=2, sort_keys=True) + "\n")
    scene.write_text(SCENE.replace("fps = 24", change))
    before = tree(out)
    proc = bake(scene, out, "--resume")
    assert proc.returncode == 2
    err = assert_one_error_line(proc, "cannot resume", str(scene), "changed", "SHA-256", "without --resume")
    assert sha(scene)[:12] in err and m["scene"]["sha256"][:12] in err
    assert events(proc.stdout)[-1] == {"event": "error", "message": err[len("error: "):]}
    assert tree(out) == before


def test_resume_refused_without_a_cache(tmp_path):
    scene = tiny_scene(tmp_path)
    out = tmp_path / "nothing-here"
    proc = bake(scene, out, "--resume", progress="none")
    assert proc.returncode == 2
    assert_one_error_line(proc, "cannot resume", "manifest")
    assert not out.exists()


def test_resume_refused_for_another_start_frame(baked, tmp_path):
    scene, out = copy_cache(baked, tmp_path)
    before = tree(out)
    proc = bake(scene, out, "--resume", "--frames", "2-8", progress="none")
    assert proc.returncode == 2
    assert_one_error_line(proc, "cannot resume", "frame 1")
    assert tree(out) == before


# --- 4. a fresh bake over an old cache -------------------------------------------------------


def test_rebake_frees_only_the_old_caches_files(baked, tmp_path):
    scene, out = copy_cache(baked, tmp_path)
    (out / "notes.txt").write_text("my notes")
    (out / "particles" / "README.txt").write_text("not a frame")
    (out / "renders").mkdir()
    (out / "renders" / "frame_0001.png").write_bytes(b"\x89PNG")
    proc = bake(scene, out, "--frames", "3")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert frame_events(events(proc.stdout)) == [1, 2, 3]
    assert (out / "notes.txt").read_text() == "my notes"
    assert (out / "renders" / "frame_0001.png").read_bytes() == b"\x89PNG"
    assert (out / "particles" / "README.txt").read_text() == "not a frame"
    for f in range(4, FRAMES + 1):
        assert not (out / PARTICLES.format(f)).exists(), f
    (out / "particles" / "README.txt").unlink()
    assert_complete(out, scene, 1, 3)
    assert "notes.txt" not in manifest(out)["files"]


# --- 5. frame ranges -------------------------------------------------------------------------


def test_frame_range(tmp_path):
    scene = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    proc = bake(scene, out, "--frames", "3-5")
    assert proc.returncode == 0, proc.stderr[-3000:]
    evs = events(proc.stdout)
    assert next(e for e in evs if e["event"] == "start")["frame_start"] == 3
    assert frame_events(evs) == [3, 4, 5]
    assert all(e["of"] == 5 for e in evs if e["event"] == "frame")
    assert_complete(out, scene, 3, 5)


@pytest.mark.parametrize("frames", ["0", "5-2", "abc", "0-3", "-3", "3-", "1.5", ""])
def test_bad_frames_write_nothing(tmp_path, frames):
    scene = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    proc = bake(scene, out, "--frames", frames, progress="none")
    assert proc.returncode == 2
    assert_one_error_line(proc, "--frames", repr(frames))
    assert not out.exists()


def test_unavailable_arch_writes_nothing(tmp_path):
    scene = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    proc = simcore("bake", scene, "--out", out, "--arch", "metal", "--progress", "none")
    assert proc.returncode == 2
    assert_one_error_line(proc, "metal", "not available")
    assert proc.stdout == ""
    assert not out.exists()


# --- 6. bad scenes ---------------------------------------------------------------------------

BAD_SCENES = {
    "unknown-key": ([('name = "tiny"', 'name = "tiny"\ncolour = "red"')], "scene.colour", "unknown key"),
    "wrong-type": ([("resolution = 16", 'resolution = "16"')], "domain.resolution", "must be an integer"),
    "out-of-range": ([("fps = 24", "fps = 0")], "scene.fps", "out of range"),
    "missing-mesh": ([('shape = "box"\nmin = [0.0, 0.0, 0.0]\nmax = [0.25, 0.25, 0.125]',
                       'shape = "mesh"\npath = "nope.obj"')], "emitters[0].path", "mesh file not found"),
    "outside-domain": ([("max = [0.25, 0.25, 0.125]", "max = [0.25, 0.25, 0.75]")], "emitters[0]",
                       "lies outside the domain"),
    "undefined-material": ([('material = "water"', 'material = "mud"')], "emitters[0].material",
                           "undefined material"),
    "syntax": ([("[domain]", "[domain")], "(syntax)", ""),
}


@pytest.mark.parametrize("case", list(BAD_SCENES))
@pytest.mark.parametrize("progress", ["bar", "json"])
def test_bad_scene_bake_writes_nothing(tmp_path, case, progress):
    replacements, key, problem = BAD_SCENES[case]
    scene = write_scene(tmp_path, edited(*replacements), "bad_scene.toml")
    out = tmp_path / "cache"
    proc = bake(scene, out, progress=progress)
    assert proc.returncode == 2
    err = assert_one_error_line(proc, "bad_scene.toml", f": {key}: ", problem)
    if progress == "json":
        assert events(proc.stdout) == [{"event": "error", "message": err[len("error: "):]}]
    else:
        assert proc.stdout == ""
    assert not out.exists()
    # validate agrees, with the same line
    check = simcore("validate", scene)
    assert check.returncode == 2 and check.stderr.strip() == err and check.stdout == ""


def test_missing_scene_file(tmp_path):
    out = tmp_path / "cache"
    proc = bake(tmp_path / "nope.toml", out, progress="none")
    assert proc.returncode == 2
    assert_one_error_line(proc, "nope.toml", "(file)", "not found")
    assert not out.exists()


def test_validate_good_scene(tmp_path):
    proc = simcore("validate", tiny_scene(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "tiny" in proc.stdout and "8 frames" in proc.stdout and "16x16x16" in proc.stdout
    device = next(line for line in proc.stdout.splitlines() if line.startswith("device: "))
    assert device.endswith((", device floats: f64", ", device floats: f32 only")), device
    assert proc.stderr == ""


# --- 7. simcore info -------------------------------------------------------------------------


def test_info(baked):
    scene, out, _ = baked
    proc = simcore("info", out)
    assert proc.returncode == 0, proc.stderr
    assert "'tiny'" in proc.stdout and f"frames 1-{FRAMES}" in proc.stdout
    assert f"completed {FRAMES}" in proc.stdout and "16x16x16" in proc.stdout
    as_json = simcore("info", out, "--json")
    assert as_json.returncode == 0, as_json.stderr
    assert json.loads(as_json.stdout) == manifest(out)


@pytest.mark.parametrize("content", [None, "", "{not json", '{"format": "other"}'],
                         ids=["no-folder", "empty-folder", "bad-json", "other-format"])
def test_info_on_a_folder_that_is_not_a_cache(tmp_path, content):
    folder = tmp_path / "folder"
    if content is not None:
        folder.mkdir()
        (folder / "notes.txt").write_text("hello")
        if content:
            (folder / "manifest.json").write_text(content)
    proc = simcore("info", folder)
    assert proc.returncode == 2
    assert_one_error_line(proc, "manifest.json")
    assert proc.stdout == ""


# --- 8. other readers: meshio and Blender ----------------------------------------------------


def test_meshio_reads_a_baked_frame(baked):
    meshio = pytest.importorskip("meshio")
    _, out, _ = baked
    path = out / PARTICLES.format(FRAMES)
    mesh = meshio.read(path)
    records = read_particles(path)
    np.testing.assert_array_equal(mesh.points, np.stack([records["x"], records["y"], records["z"]], 1))
    np.testing.assert_array_equal(mesh.point_data["id"], records["id"])
    np.testing.assert_array_equal(mesh.point_data["radius"], records["radius"])


BLENDER_IMPORT = textwrap.dedent(
    """
    import json, sys
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.ply_import(filepath=sys.argv[1])
    mesh = bpy.context.selected_objects[0].data
    out = {"vertices": len(mesh.vertices), "edges": len(mesh.edges), "faces": len(mesh.polygons),
           "attributes": {a.name: [a.domain, a.data_type] for a in mesh.attributes}}
    for name in ("radius", "id"):
        out[name] = [d.value for d in mesh.attributes[name].data]
    out["position"] = [list(v.co) for v in mesh.vertices]
    print("RESULT" + json.dumps(out))
    """
)


@pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")
def test_blender_imports_a_baked_frame(baked, tmp_path):
    _, out, _ = baked
    path = out / PARTICLES.format(FRAMES)
    proc = subprocess.run([sys.executable, "-c", BLENDER_IMPORT, str(path)], capture_output=True, text=True,
                          timeout=TIMEOUT, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.split("RESULT", 1)[1])
    records = read_particles(path)
    assert (result["vertices"], result["edges"], result["faces"]) == (len(records), 0, 0)
    assert result["attributes"]["radius"] == ["POINT", "FLOAT"]
    assert result["attributes"]["id"] == ["POINT", "FLOAT"]
    np.testing.assert_array_equal(np.float32(result["radius"]), records["radius"])
    np.testing.assert_array_equal(np.float32(result["id"]), records["id"].astype(np.float32))
    np.testing.assert_array_equal(np.float32(result["position"]),
                                  np.stack([records["x"], records["y"], records["z"]], 1))


# --- 9. a simulation that fails --------------------------------------------------------------


def test_blow_up_exits_3_and_keeps_the_frames_written(tmp_path):
    # 1e4 m/s is far past the blow-up guard (1000 domain lengths per second = 500 m/s here)
    scene = tiny_scene(tmp_path, edited(("velocity = [0.0, 0.0, 0.0]", "velocity = [10000.0, 0.0, 0.0]")))
    out = tmp_path / "cache"
    proc = bake(scene, out)
    assert proc.returncode == 3, proc.stderr[-3000:]
    err = assert_one_error_line(proc, "unstable", "frame 2", "frames up to 1 are kept")
    evs = events(proc.stdout)
    assert frame_events(evs) == [1]
    assert evs[-1] == {"event": "error", "message": err[len("error: "):]}
    m = manifest(out)
    assert (m["last_frame"], m["frames_completed"], m["frame_end"]) == (1, 1, FRAMES)
    assert [r["frame"] for r in stats(out)] == [1]
    records = read_particles(out / PARTICLES.format(1))
    assert len(records) > 1500 and np.allclose(records["vx"], 1e4)
    for rel in m["files"]:
        assert (out / rel).is_file(), rel


# --- the dust layer --------------------------------------------------------------------------
DUST_SCENE = """\
# Powder thrown at a wall: cloud, dust particles and condensation in a few frames.
[scene]
name = "dusty"
fps = 24
frames = 6

[domain]
min = [0.0, 0.0, 0.0]
max = [0.5, 0.5, 0.5]
resolution = 16

[materials.powder]
preset = "fine_powder"

[[emitters]]
material = "powder"
shape = "box"
min = [0.15, 0.15, 0.05]
max = [0.3, 0.3, 0.2]
velocity = [2.0, 1.0, 1.5]

[dust]
diffusion = 0.0005

[transitions]
u_max = 1.0
u_rel = 0.2
rho_th = 0.03
u_min = 0.03
"""


def test_dust_bake_writes_a_cloud_per_frame_and_resumes(tmp_path):
    """With [dust] on, every frame has a VDB whose density holds the cloud mass stats.jsonl
    reports (to 1e-5), the manifest lists the layer, and a bake killed and resumed keeps its
    finished frames and ends with the same total mass (1e-6 of it)."""
    from simcore.io.vdb import read_dust

    scene = write_scene(tmp_path, DUST_SCENE, "dusty.toml")
    out = tmp_path / "cache"
    run = Bake(scene, out)
    run.read_until("frame", 3)
    run.proc.send_signal(signal.SIGKILL)
    run.finish()
    done = manifest(out)["last_frame"]
    kept = {f: sha(out / f"dust/dust_{f:04d}.vdb") for f in range(1, done + 1)}
    proc = bake(scene, out, "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = manifest(out)
    assert m["layers"]["dust"] == "dust/dust_{frame:04d}.vdb" and m["last_frame"] == 6
    assert {f: sha(out / f"dust/dust_{f:04d}.vdb") for f in kept} == kept
    rows = stats(out)
    dx = m["domain"]["dx"]
    for row in rows:
        rel = f"dust/dust_{row['frame']:04d}.vdb"
        assert rel in m["files"]
        grids = read_dust(out / rel, tuple(m["domain"]["shape"]))
        assert grids["density"].sum(dtype=np.float64) * dx**3 == pytest.approx(row["mass_kg"]["cloud"], rel=1e-5,
                                                                             abs=1e-12)
    assert total_mass(rows[-1]) == pytest.approx(total_mass(rows[0]), rel=1e-6)
    assert rows[-1]["moved_kg"]["to_cloud"] > 0 and rows[-1]["mass_kg"]["dust_particles"] > 0
    info = simcore("info", str(out))
    assert "cloud" in info.stdout and info.returncode == 0
