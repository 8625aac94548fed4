"""Faults never lose a finished frame (docs/reliability.md): the folder's lock, kill -9 and
resume over and over, a full disk, `simcore info --verify`, `simcore free` and its
symlinks, checkpoints that are data and not pickles, and a blow-up that names its cause.

The bakes are the small dam break of test_bake.py (same grid, so Taichi's kernels come
from its offline cache), run as subprocesses the way the add-on runs them, except the
full-disk injections, which run in this process to fail one chosen write.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from support import CUBE_OBJ
from test_bake import (
    FRAMES,
    PARTICLES,
    SCENE,
    Bake,
    assert_complete,
    assert_one_error_line,
    bake,
    copy_cache,
    edited,
    manifest,
    simcore,
    stats,
    tiny_scene,
    total_mass,
    tree,
)

from simcore.io.lock import LOCK_NAME, CacheLock
from simcore.io.manifest import write_manifest


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """(scene, cache, process) of a full bake of the small dam break; copy it to change it."""
    root = tmp_path_factory.mktemp("reliable")
    scene = tiny_scene(root)
    proc = bake(scene, root / "cache")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return scene, root / "cache", proc


# --- the folder's lock -----------------------------------------------------------------------


def test_a_second_writer_is_refused_while_a_bake_runs(tmp_path):
    """While a bake runs, another bake, `simcore mesh` and `simcore free` into the same folder
    are refused in one line naming the running bake; the first goes on untouched, and
    stopped, leaves a cache that verifies and no lock file."""
    scene = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    first = Bake(scene, out, "--frames", "1-2000")  # long enough to outlive the other commands
    first.read_until("frame", 2)
    pid = first.proc.pid
    second = bake(scene, out)
    assert second.returncode == 2
    assert_one_error_line(second, f"{out} is in use by simcore bake (pid {pid} on ", "another --out folder")
    for command in (("mesh", out), ("free", out), ("bake", scene, "--out", out, "--resume", "--arch", "cpu")):
        proc = simcore(*command)
        assert proc.returncode == 2, proc.stderr
        assert_one_error_line(proc, f"is in use by simcore bake (pid {pid}")
    assert first.proc.poll() is None, "the first bake should still be running"
    first.proc.send_signal(signal.SIGTERM)
    assert first.finish() == 130, first.stderr_text[-2000:]
    assert not (out / LOCK_NAME).exists()
    verified = simcore("info", out, "--verify")
    assert verified.returncode == 0, verified.stdout


def test_a_lock_held_in_this_process_refuses_a_bake_and_dies_with_its_holder(tmp_path):
    """The lock is the operating system's: while held, a bake is refused; a process killed
    with the lock held leaves the file, and the next bake takes it over."""
    scene = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    out.mkdir()
    with CacheLock(out, "mesh"):
        proc = bake(scene, out)
        assert proc.returncode == 2
        assert_one_error_line(proc, "is in use by simcore mesh (pid")
    assert list(out.iterdir()) == []  # refused: nothing written, and the lock file went with its holder

    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from simcore.io.lock import CacheLock
        CacheLock({str(out)!r}, "bake").acquire()
        print("locked", flush=True)
        time.sleep(600)
        """)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    assert bake(scene, out).returncode == 2
    holder.kill()  # SIGKILL: no clean-up runs
    holder.wait()
    assert (out / LOCK_NAME).exists(), "the dead process's lock file should still be there"
    proc = bake(scene, out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert_complete(out, scene)


# --- kill -9, again and again ----------------------------------------------------------------


def test_kill_9_at_random_points_then_resume_until_done(tmp_path):
    """Kill a 40-frame bake with SIGKILL at random moments (during start-up, between frames,
    in the middle of writing one) and resume, until it finishes. Every frame finished before
    a kill stays byte-identical; the end result is complete and verifies."""
    scene = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    last = 40
    rng = np.random.default_rng(7)
    kept: dict[str, str] = {}
    kills = 0
    while True:
        resume = (out / "manifest.json").is_file()
        done = manifest(out)["last_frame"] if resume else 0
        run = Bake(scene, out, "--frames", f"1-{last}", *(("--resume",) if resume else ()))
        if kills == 6 or done >= last - 8:
            assert run.finish() == 0, run.stderr_text[-2000:]
            break
        if rng.random() < 0.25:
            time.sleep(rng.uniform(0.0, 2.0))  # likely still starting up
        else:
            run.read_until("frame", done + 1 + int(rng.integers(0, 6)))
            time.sleep(rng.uniform(0.0, 0.3))  # likely in the next frame's step or its writes
        run.proc.send_signal(signal.SIGKILL)
        kills += 1
        run.finish()
        if (out / "manifest.json").is_file():
            now = {rel: digest for rel, digest in tree(out).items() if rel.startswith("particles/")}
            for rel, digest in kept.items():
                assert now.get(rel) == digest, f"{rel} changed after kill {kills}"
            finished = {PARTICLES.format(f) for f in range(1, (manifest(out)["last_frame"] or 0) + 1)}
            kept = {rel: now[rel] for rel in finished}
    assert kills >= 3
    assert_complete(out, scene, last=last)
    for rel, digest in kept.items():
        assert tree(out)[rel] == digest
    verified = simcore("info", out, "--verify")
    assert verified.returncode == 0, verified.stdout + verified.stderr
    assert verified.stdout.startswith(f"verified: frames 1-{last}, ")


# --- a full disk ---------------------------------------------------------------------------------


def _fail_the_nth_file_sync(monkeypatch, n: int, error: int = errno.ENOSPC) -> list[str]:
    """Make the n-th fsync of a file (not a folder) fail as a full disk does; return the log
    of the files synced so far."""
    import simcore.io.atomic as atomic

    real, synced = os.fsync, []

    def fsync(fd):
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            return real(fd)
        synced.append(os.readlink(f"/proc/self/fd/{fd}") if os.path.exists("/proc/self/fd") else "?")
        if len(synced) == n:
            raise OSError(error, os.strerror(error))
        return real(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    return synced


@pytest.mark.parametrize("nth", [6, 7, 8, 9, 10, 16])
def test_a_full_disk_stops_with_one_line_and_a_valid_cache(tmp_path, monkeypatch, nth):
    """A write that fails (ENOSPC) in any file of a frame (its particles, its liquid mesh,
    the stats, the checkpoint or the manifest) stops the bake with exit 3 and one line naming
    the frame and the cause; what is left verifies, no temporary is left, and once there is
    room again `--resume` finishes the bake."""
    from simcore.commands.bake import BakeError
    from simcore.commands.bake import bake as bake_in_process
    from simcore.io.verify import verify_cache
    from simcore.scene import load_scene

    scene_path = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    synced = _fail_the_nth_file_sync(monkeypatch, nth)
    with pytest.raises(BakeError) as failure:
        bake_in_process(load_scene(scene_path), out, arch="cpu", progress="none")
    message = str(failure.value)
    assert failure.value.exit_code == 3 and len(message.splitlines()) == 1
    frame = (nth - 1) // 5 + 1  # 5 files a frame: particles, liquid mesh, stats, checkpoint, manifest
    assert f"cannot write frame {frame} to {out}: No space left on device" in message, (message, synced)
    assert f"frames up to {frame - 1} are kept" in message
    assert not list(out.rglob("*.tmp")) and not (out / LOCK_NAME).exists()
    report = verify_cache(out)
    assert report.ok, report.problems
    assert report.frames == (1, frame - 1)
    monkeypatch.undo()
    assert bake_in_process(load_scene(scene_path), out, arch="cpu", progress="none", resume=True) == 0
    assert_complete(out, scene_path)
    assert verify_cache(out).ok


def test_a_full_disk_in_the_first_frame_leaves_no_cache(tmp_path, monkeypatch):
    """Without a single committed frame there is no cache: the files the bake wrote go."""
    from simcore.commands.bake import BakeError
    from simcore.commands.bake import bake as bake_in_process
    from simcore.scene import load_scene

    scene_path = tiny_scene(tmp_path)
    out = tmp_path / "cache"
    _fail_the_nth_file_sync(monkeypatch, 3)  # frame 1's stats, after its particles and liquid mesh
    with pytest.raises(BakeError) as failure:
        bake_in_process(load_scene(scene_path), out, arch="cpu", progress="none")
    assert str(failure.value).endswith("cannot write frame 1 to " + str(out) +
                                       ": No space left on device (nothing was kept)")
    assert not out.exists()  # the folder it made goes too


def test_a_real_full_disk(tmp_path):
    """The same on a real 1.5 MiB tmpfs (in a user and mount namespace; skipped where the
    machine allows neither): the bake fills it and stops in one line; the cache verifies."""
    probe = subprocess.run(["unshare", "-rm", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("no unprivileged mount namespace here (unshare -rm)")
    scene = tiny_scene(tmp_path)
    disk, copy = tmp_path / "disk", tmp_path / "copy"
    disk.mkdir()
    script = (f"mount -t tmpfs -o size=1536k none {disk} && "
              f"{sys.executable} -m simcore bake {scene} --out {disk}/cache --arch cpu --progress none; "
              f"echo rc=$?; {sys.executable} -m simcore info {disk}/cache --verify; cp -a {disk}/cache {copy}")
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, timeout=300)
    assert "rc=3" in proc.stdout, proc.stdout + proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "No space left on device" in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert "verified: frames 1-" in proc.stdout, proc.stdout
    m = manifest(copy)
    assert 1 <= m["last_frame"] < FRAMES
    frames = [r["frame"] for r in stats(copy)]  # the frame whose manifest failed may have its row
    assert frames in (list(range(1, m["last_frame"] + 1)), list(range(1, m["last_frame"] + 2)))


# --- simcore info --verify -------------------------------------------------------------------


def test_verify_a_good_cache(baked):
    _, out, _ = baked
    proc = simcore("info", out, "--verify")
    assert proc.returncode == 0, proc.stdout
    # 8 particle files, 8 liquid meshes and the checkpoint
    assert proc.stdout.splitlines()[0] == f"verified: frames 1-{FRAMES}, {2 * FRAMES + 1} files ok"


def test_verify_reports_missing_and_corrupt_frames(baked, tmp_path):
    _, out = copy_cache(baked, tmp_path)
    (out / PARTICLES.format(3)).unlink()
    liquid = out / "liquid" / "liquid_0005.ply"
    liquid.write_bytes(liquid.read_bytes()[:-7])
    particles = out / PARTICLES.format(6)
    data = bytearray(particles.read_bytes())
    data[-5] = 7  # the last particle's phase: 7 is no phase, so the counts no longer match stats.jsonl
    particles.write_bytes(bytes(data))
    (out / "checkpoint" / "state.npz").write_bytes(b"PK\x03\x04 truncated")
    proc = simcore("info", out, "--verify")
    assert proc.returncode == 1
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("NOT OK: 4 problems in ") and "bad frames: 3, 5, 6)" in lines[0], lines
    text = proc.stdout
    assert "frame 3: particles/particles_0003.ply: missing" in text
    assert "frame 5: liquid/liquid_0005.ply: corrupt (" in text
    assert "frame 6: particles/particles_0006.ply: corrupt (particle counts" in text
    assert "checkpoint/state.npz: corrupt (" in text
    assert "Traceback" not in proc.stdout + proc.stderr


def test_verify_refuses_a_folder_without_a_cache(tmp_path):
    proc = simcore("info", tmp_path, "--verify")
    assert proc.returncode == 2
    assert_one_error_line(proc, "no cache manifest")


# --- simcore free ----------------------------------------------------------------------------


def test_free_deletes_only_the_caches_own_files_and_never_leaves_the_folder(baked, tmp_path):
    """A manifest that lists a user's file, a path out of the folder, an absolute path and a
    file behind a symlinked folder: free deletes only the cache's own files."""
    _, out = copy_cache(baked, tmp_path)
    outside = tmp_path / "outside"
    outside.mkdir()
    victims = [outside / "particles_0001.ply", outside / "keep.txt", out / "notes.txt"]
    for victim in victims:
        victim.write_text("not the cache's")
    (out / "linked").symlink_to(outside, target_is_directory=True)
    m = manifest(out)
    m["files"] += ["notes.txt", "../outside/keep.txt", str(outside / "keep.txt"), "linked/particles_0001.ply"]
    write_manifest(out, m)
    # the dust layer's folder is a symlink out of the cache, holding a file named like a frame
    (out / "dust").symlink_to(outside, target_is_directory=True)
    (outside / "dust_0001.vdb").write_text("not the cache's")
    m["files"].append("dust/dust_0001.vdb")
    write_manifest(out, m)

    proc = simcore("free", out)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == f"{out}: deleted {2 * FRAMES + 2} files and the manifest"
    left = [line.split(": ", 1)[1] for line in proc.stdout.splitlines()[1:]]
    assert sorted(left) == sorted(["notes.txt", "../outside/keep.txt", str(outside / "keep.txt"),
                                   "linked/particles_0001.ply", "dust/dust_0001.vdb"])
    for victim in [*victims, outside / "dust_0001.vdb"]:
        assert victim.read_text() == "not the cache's"
    assert sorted(p.name for p in out.iterdir()) == ["dust", "linked", "notes.txt"]
    assert not (out / "particles").exists() and not (out / "manifest.json").exists()


# --- checkpoints are data --------------------------------------------------------------------


class _Canary:
    """Unpickling this creates a file: the proof that a pickle ran."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_checkpoint_holding_a_pickle_is_refused_and_never_run(baked, tmp_path):
    scene, out = copy_cache(baked, tmp_path)
    checkpoint = out / "checkpoint" / "state.npz"
    canary = tmp_path / "pickle-ran"
    with np.load(checkpoint) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["particle_x"] = np.array([_Canary(str(canary))], dtype=object)
    with open(checkpoint, "wb") as handle:
        np.savez(handle, **arrays)
    m = manifest(out)
    m["frame_end"] = FRAMES + 2
    write_manifest(out, m)
    before = tree(out)
    proc = bake(scene, out, "--resume", "--frames", f"1-{FRAMES + 2}")
    assert proc.returncode == 2
    assert_one_error_line(proc, f"cannot resume: the checkpoint in {out} is unreadable",
                          "allow_pickle=False")
    assert not canary.exists()
    assert tree(out) == before
    verified = simcore("info", out, "--verify")
    assert verified.returncode == 1 and "checkpoint/state.npz: corrupt (Object arrays" in verified.stdout
    assert not canary.exists()


# --- a blow-up names its cause ---------------------------------------------------------------


def test_an_explosion_that_blows_up_is_named_with_its_frame(tmp_path):
    """10 km/s of explosion at frame 4: the bake stops in frame 4 (or 5), names the runaway
    particles and suspects the explosion first; frames 1-3, the checkpoint and the stats stay
    valid and a resume from there is possible."""
    text = SCENE + textwrap.dedent("""
        [[forces]]
        kind = "explosion"
        center = [0.12, 0.12, 0.06]
        frame = 4
        strength = 10000.0
        radius = 0.3
        """)
    scene = tiny_scene(tmp_path, text)
    out = tmp_path / "cache"
    proc = bake(scene, out, "--no-surface")
    assert proc.returncode == 3, proc.stderr[-2000:]
    err = assert_one_error_line(proc, "the simulation became unstable in frame", "particles of 'water' are",
                                "likely cause: forces[0].strength (10000 m/s, fired in this frame); or the "
                                "time step: lower solver.cfl (now 2) or raise solver.max_substeps (now 64)")
    frame = int(err.split("unstable in frame ")[1].split(" ")[0])
    assert frame in (4, 5)
    assert f"frames up to {frame - 1} are kept" in err
    assert manifest(out)["last_frame"] == frame - 1
    verified = simcore("info", out, "--verify")
    assert verified.returncode == 0, verified.stdout
    rows = stats(out)
    assert all(total_mass(r) == pytest.approx(total_mass(rows[0])) for r in rows)


def test_refused_bake_writes_nothing_when_memory_would_not_fit(tmp_path):
    """A domain of 1024 cells a side full of water needs far more memory than any machine
    here: refused before anything is written, with the estimate and the keys to change."""
    scene = tiny_scene(tmp_path, edited(("resolution = 16", "resolution = 1024"),
                                         ("max = [0.25, 0.25, 0.125]", "max = [0.5, 0.5, 0.5]")))
    out = tmp_path / "cache"
    proc = bake(scene, out)
    assert proc.returncode == 2
    assert_one_error_line(proc, "needs about", "GiB", "domain.resolution")
    assert not out.exists()


def test_a_scene_mesh_outside_the_scene_folder_needs_the_flag(tmp_path):
    """A mesh path that climbs out of the scene's folder is refused unless the command line
    allows it (`--allow-outside-paths`)."""
    assets = tmp_path / "assets"
    assets.mkdir()
    shutil.copy(CUBE_OBJ, assets / "cube.obj")
    scene = tiny_scene(tmp_path / "scenes", SCENE + textwrap.dedent("""
        [[colliders]]
        shape = "mesh"
        path = "../assets/cube.obj"
        location = [0.4, 0.4, 0.1]
        scale = [0.1, 0.1, 0.1]
        """))
    out = tmp_path / "cache"
    refused = bake(scene, out, "--frames", "2")
    assert refused.returncode == 2
    assert_one_error_line(refused, "colliders[0].path", "outside", "--allow-outside-paths")
    assert not out.exists()
    assert simcore("validate", scene, "--allow-outside-paths").returncode == 0
    allowed = bake(scene, out, "--frames", "2", "--allow-outside-paths")
    assert allowed.returncode == 0, allowed.stderr[-2000:]
    assert json.loads((out / "manifest.json").read_text())["last_frame"] == 2
