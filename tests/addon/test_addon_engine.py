"""The add-on's Blender-free core against the real engine: the TOML writer, the solver
command and handshake, a bake's progress, cancellation and errors, and Free Bake.

These modules (``blender_addon.engine``, ``.cache``, ``.toml_writer``) import without
bpy, so they run here in the test process; the solver runs as a real subprocess.
"""

from __future__ import annotations

import json
import math
import sys
import time
import tomllib
from pathlib import Path

import pytest
from support import write_scene

import simcore
from blender_addon import cache, engine, toml_writer
from simcore.io.manifest import read_manifest as engine_read_manifest
from simcore.io.ply import read_particles
from simcore.scene import load_scene

# -- TOML -------------------------------------------------------------------------------------------


def test_toml_writer_round_trips_a_scene_shaped_document():
    document = {
        "scene": {"name": 'sand "pour" \\ \t\n\x7f é', "fps": 24.0, "frames": 48, "gravity": [0.0, 0.0, -9.81]},
        "domain": {"min": [-0.5, -0.5, 0.0], "max": [0.5, 0.5, 1.0], "resolution": 32},
        "materials": {"dry-sand": {"kind": "granular", "density": 1600.0}, "water": {"kind": "liquid"}},
        "emitters": [{"material": "dry-sand", "shape": "sphere", "center": [0.0, 0.0, 0.5], "radius": 0.2}],
        "colliders": [{"shape": "box", "min": [0, 0, 0], "max": [1, 1, 1], "friction": 0.5,
                       "keyframes": [{"frame": 1, "location": [0.0, 0.0, 0.0]}, {"frame": 2.5}]},
                      {"shape": "mesh", "path": "meshes/collider_1.obj", "solid": True}],
    }
    text = toml_writer.dumps(document, header="exported\nby a test")
    assert text.startswith("# exported\n# by a test\n")
    assert tomllib.loads(text) == document


def test_toml_writer_floats_are_short_and_stable():
    values = {"a": 0.30000001192092896, "b": 1e-06, "c": -0.0, "d": 123456789.0, "e": 2.0}
    text = toml_writer.dumps(values)
    assert text == "a = 0.3\nb = 1e-06\nc = 0.0\nd = 123456800.0\ne = 2.0\n"
    assert toml_writer.dumps(values) == text
    with pytest.raises(ValueError, match="finite"):
        toml_writer.dumps({"x": math.inf})


def test_the_engine_accepts_the_dust_transition_and_force_tables_as_written(tmp_path):
    """The tables the add-on exports (export.py), through the writer, as ``simcore validate``
    and the engine's reader see them: booleans, an integer neighbourhood, absent thresholds."""
    document = {**SCENE, "scene": {"name": "phases", "frames": 24},
                "dust": {"enabled": True, "diffusion": 0.002, "dissipation": 0.0, "air_drag": 2.0,
                         "settling_speed": 0.05},
                "transitions": {"enabled": True, "u_max": 2.0, "rho_th": 0.02, "u_min": 0.03, "beta": 1.0,
                                "alpha_min": 0.25, "alpha_max": 0.5, "neighbourhood": 27},
                "forces": [{"kind": "wind", "velocity": [3.0, 0.0, -1.311342e-07], "start_frame": 2,
                            "end_frame": 5, "particle_drag": 0.5},
                           {"kind": "vortex", "center": [0.5, 0.5, 0.0], "axis": [0.0, 0.0, -1.0], "speed": 2.0,
                            "radius": 0.2, "updraft": -0.8, "inflow": 0.3, "particle_drag": 1.0},
                           {"kind": "explosion", "center": [0.5, 0.5, 0.3], "frame": 3, "strength": 4.0,
                            "radius": 0.3}]}
    path = addon_scene(tmp_path, document)
    assert engine.validate(engine.solver_command(sys.executable), path).startswith(f"{path}: ok")
    scene = load_scene(path)
    assert scene.dust.enabled and scene.dust.diffusion == 0.002
    assert scene.transitions.enabled and scene.transitions.u_rel is None and scene.transitions.neighbourhood == 27
    assert [type(force).__name__ for force in scene.forces] == ["Wind", "Vortex", "Explosion"]
    off = addon_scene(tmp_path / "off", {**SCENE, "dust": {"enabled": False}, "transitions": {"enabled": False}})
    scene = load_scene(off)
    assert not scene.dust.enabled and not scene.transitions.enabled


def test_the_engine_accepts_the_moisture_surface_and_moving_emitter_tables_as_written(tmp_path):
    """The moisture phase as the add-on exports it: every material with its moisture and
    liquid-phase keys (a liquid's without the granular ones), an emitter with its own moisture
    and keyframes (a moving emitter, like a collider's), ``[moisture]`` and ``[surface]``."""
    liquid_phase = {"liquid_friction_angle": 5.0, "liquid_cohesion": 40.0, "liquid_viscosity": 0.02}
    keys = [{"frame": frame, "location": [0.4 + 0.04 * (frame - 1), 0.5, 0.6], "rotation_euler": [0.0, 0.0, 0.0],
             "scale": [1.0, 1.0, 1.0]} for frame in range(1, 7)]
    document = {**SCENE, "scene": {"name": "moisture", "frames": 6},
                "materials": {"mud": {"kind": "granular", "density": 1700.0, "particles_per_cell": 8,
                                      "moisture": 0.6, **liquid_phase, "friction_angle": 20.0, "cohesion": 100.0},
                              "water": {"kind": "liquid", "density": 1000.0, "particles_per_cell": 8,
                                        "moisture": 1.0, "liquid_friction_angle": 0.0, "liquid_cohesion": 0.0,
                                        "liquid_viscosity": 0.0}},
                "emitters": [{"material": "mud", "shape": "sphere", "center": [0.0, 0.0, 0.0], "radius": 0.15,
                              **{key: keys[0][key] for key in ("location", "rotation_euler", "scale")},
                              "velocity": [0.6, 0.0, 0.0], "start_frame": 1, "moisture": 0.7, "keyframes": keys},
                             {"material": "water", "shape": "box", "min": [0.6, 0.6, 0.6], "max": [0.8, 0.8, 0.8],
                              "velocity": [0.0, 0.0, 0.0], "start_frame": 1}],
                "dust": {"enabled": False}, "transitions": {"enabled": False},
                "moisture": {"enabled": True, "gamma": 0.02, "threshold": 0.5, "hysteresis": 0.1,
                             "evaporation": 0.05},
                "surface": {"enabled": True, "refinement": 3, "adaptivity": 0.25, "velocity": False}}
    path = addon_scene(tmp_path, document)
    assert engine.validate(engine.solver_command(sys.executable), path).startswith(f"{path}: ok")
    scene = load_scene(path)
    mud, water = scene.materials["mud"], scene.materials["water"]
    assert (mud.moisture, mud.liquid_friction_angle, mud.liquid_cohesion, mud.liquid_viscosity) == (0.6, 5.0, 40.0,
                                                                                                    0.02)
    assert water.kind == "liquid" and water.moisture == 1.0 and not water.viscous_liquid
    moving, box = scene.emitters
    assert moving.moisture == 0.7 and moving.animated and len(moving.keyframes) == 6
    assert moving.keyframes[-1].transform.location == pytest.approx((0.6, 0.5, 0.6))
    assert box.moisture is None and not box.animated
    assert (scene.moisture.enabled, scene.moisture.gamma, scene.moisture.threshold, scene.moisture.hysteresis,
            scene.moisture.evaporation) == (True, 0.02, 0.5, 0.1, 0.05)
    assert (scene.surface.enabled, scene.surface.refinement, scene.surface.adaptivity, scene.surface.velocity) == \
        (True, 3, 0.25, False)
    off = addon_scene(tmp_path / "off", {**SCENE, "moisture": {"enabled": False}, "surface": {"enabled": False}})
    scene = load_scene(off)
    assert not scene.moisture.enabled and not scene.surface.enabled


# -- the solver command -----------------------------------------------------------------------------


def test_solver_command_forms(tmp_path):
    assert engine.solver_command(sys.executable) == [sys.executable, "-m", "simcore"]
    executable = tmp_path / "simcore.exe"
    executable.write_text("")
    assert engine.solver_command(str(executable)) == [str(executable)]
    with pytest.raises(engine.SolverError, match="solver not found: .*nowhere"):
        engine.solver_command(str(tmp_path / "nowhere" / "python"))


def test_handshake_returns_the_solver_version():
    assert engine.handshake(engine.solver_command(sys.executable)) == simcore.__version__


def test_handshake_rejects_a_python_without_simcore(tmp_path):
    fake = tmp_path / "python"
    fake.write_text("#!/bin/sh\necho 'No module named simcore' >&2\nexit 1\n")
    fake.chmod(0o755)
    with pytest.raises(engine.SolverError, match="is not a working simcore: No module named simcore"):
        engine.handshake(engine.solver_command(str(fake)))


# -- a bake -----------------------------------------------------------------------------------------
SCENE = {
    "scene": {"name": "engine_test", "frames": 400},
    "domain": {"min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0], "resolution": 12},
    "solver": {"cfl": 0.5},
    "materials": {"sand": {"kind": "granular"}},
    "emitters": [{"material": "sand", "shape": "box", "min": [0.3, 0.3, 0.4], "max": [0.7, 0.7, 0.8]}],
}


def addon_scene(folder: Path, document: dict) -> Path:
    """``document`` written by the add-on's TOML writer where its engine looks for the scene."""
    return write_scene(folder, toml_writer.dumps(document), cache.SCENE_NAME)


def start_bake(folder: Path, frames: tuple[int, int], resume: bool = False) -> engine.BakeProcess:
    args = engine.bake_arguments(engine.solver_command(sys.executable), folder / cache.SCENE_NAME, folder,
                                 frames, arch="cpu", resume=resume)
    return engine.BakeProcess(args, frames, cwd=folder)


def wait_for(process: engine.BakeProcess, condition, timeout: float = 240.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition(process.status):
        assert time.monotonic() < deadline, f"timed out; status {process.status}"
        process.poll()
        time.sleep(0.02)


def test_cancel_stops_after_a_written_frame_and_resume_finishes(tmp_path):
    addon_scene(tmp_path, SCENE)
    assert load_scene(tmp_path / cache.SCENE_NAME).info.frames == 400
    bake = start_bake(tmp_path, (1, 400))
    wait_for(bake, lambda s: s.frame is not None and s.frame >= 2)
    assert bake.status.state == "running" and bake.status.arch == "x64"
    bake.cancel()
    status = bake.wait(timeout=120)
    assert (status.state, status.exit_code, status.error) == ("stopped", engine.EXIT_STOPPED, "")
    stopped = status.frame
    assert 2 <= stopped < 400 and status.fraction == pytest.approx(stopped / 400)
    manifest = cache.read_manifest(tmp_path)
    assert cache.completed_frames(manifest) == (1, stopped)
    counts = {len(read_particles(tmp_path / manifest["layers"]["particles"].format(frame=f)))
              for f in range(1, stopped + 1)}
    assert len(counts) == 1 and counts.pop() > 0

    resumed = start_bake(tmp_path, (1, stopped + 2), resume=True).wait(timeout=240)
    assert (resumed.state, resumed.exit_code, resumed.frame) == ("done", engine.EXIT_OK, stopped + 2)
    assert resumed.fraction == 1.0
    assert engine_read_manifest(tmp_path)["last_frame"] == stopped + 2


def test_mesh_process_rebuilds_the_surface_frame_by_frame(tmp_path):
    """``simcore mesh`` as the add-on's Rebuild Surface runs it: its report lines are frame
    events, and its errors the engine's one line."""
    water = {**SCENE, "scene": {"name": "water", "frames": 2}, "materials": {"water": {"kind": "liquid"}},
             "emitters": [{**SCENE["emitters"][0], "material": "water"}]}
    addon_scene(tmp_path, water)
    assert start_bake(tmp_path, (1, 2)).wait(timeout=240).state == "done"
    assert cache.layer_pattern(cache.read_manifest(tmp_path), "liquid") == "liquid/liquid_{frame:04d}.ply"
    command = engine.solver_command(sys.executable)
    args = engine.mesh_arguments(command, tmp_path, refinement=1, adaptivity=0.5, arch="cpu")
    assert args == [*command, "mesh", str(tmp_path), "--refinement", "1", "--adaptivity", "0.5", "--arch", "cpu"]
    process = engine.MeshProcess(args, (1, 2), cwd=tmp_path)
    frames = []
    while not process.status.finished:
        frames += [event["frame"] for event in process.poll() if event.get("event") == "frame"]
        time.sleep(0.02)
    assert (process.status.state, process.status.frame, frames) == ("done", 2, [1, 2])
    refused = engine.MeshProcess(engine.mesh_arguments(command, tmp_path, refinement=9), (1, 2)).wait(timeout=120)
    assert (refused.state, refused.exit_code) == ("failed", engine.EXIT_BAD_INPUT)
    assert refused.error == "--refinement: allowed 1..4; got 9"


def test_engine_error_is_its_one_line_message(tmp_path):
    outside = json.loads(json.dumps(SCENE))
    outside["emitters"][0]["max"] = [0.7, 0.7, 1.3]
    addon_scene(tmp_path, outside)
    status = start_bake(tmp_path, (1, 3)).wait(timeout=120)
    assert (status.state, status.exit_code) == ("failed", engine.EXIT_BAD_INPUT)
    assert status.error.startswith(f"{tmp_path / cache.SCENE_NAME}: emitters[0]: lies outside the domain; ")
    assert "\n" not in status.error
    assert not (tmp_path / cache.MANIFEST_NAME).exists()


def test_a_missing_solver_program_is_one_line(tmp_path):
    with pytest.raises(engine.SolverError, match="cannot start"):
        engine.BakeProcess([str(tmp_path / "gone")], (1, 2))


def test_exit_codes_without_an_error_line_are_explained():
    status = engine.BakeStatus(1, 10)
    status.end(-9, ["Traceback (most recent call last):", "MemoryError"])
    assert (status.state, status.error) == ("failed", "the solver was killed by signal 9")
    status = engine.BakeStatus(1, 10)
    status.end(1, ["", "ModuleNotFoundError: No module named 'taichi'", ""])
    assert status.error == "the solver exited with status 1: ModuleNotFoundError: No module named 'taichi'"
    status = engine.BakeStatus(1, 10)
    status.end(3, ["error: the simulation blew up at frame 4 (frames up to 3 are kept)"])
    assert status.error == "the simulation blew up at frame 4 (frames up to 3 are kept)"


def test_the_status_shows_the_solver_compiling_until_the_first_frame():
    status = engine.BakeStatus(1, 10)
    status.apply({"event": "start", "arch": "x64", "frame_start": 1, "frame_end": 10})
    status.apply({"event": "compile", "kernels": 12, "seconds": 8.4, "kernel": "_g2p"})
    assert (status.compiling, status.message) == (12, "compiling the solver's kernels (12, 8 s)")
    status.apply({"event": "compile", "kernels": 31, "seconds": 20.2, "done": True})
    assert (status.compiling, status.message) == (0, "compiled 31 kernels in 20 s")
    status.apply({"event": "frame", "frame": 2, "of": 10, "substeps": 3, "eta_s": 4.0})
    assert (status.compiling, status.frame) == (0, 2)


# -- the cache --------------------------------------------------------------------------------------


def test_free_bake_deletes_only_the_listed_files(tmp_path):
    """The add-on frees through `simcore free` (an argument list): the listed files go, the
    exported scene and a user's notes stay, and a second free is a one-line error."""
    addon_scene(tmp_path, SCENE)
    assert start_bake(tmp_path, (1, 2)).wait(timeout=120).state == "done"
    notes = tmp_path / "particles" / "notes.txt"
    notes.write_text("mine")
    listed = cache.read_manifest(tmp_path)["files"]
    assert "particles/particles_0002.ply" in listed
    said = engine.free(engine.solver_command(sys.executable), tmp_path)
    assert said == f"{tmp_path}: deleted {len(listed)} files and the manifest"
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file()) == \
        ["particles/notes.txt", "scene.toml"]
    assert not (tmp_path / "checkpoint").exists()
    with pytest.raises(engine.SolverError, match="no cache manifest"):
        engine.free(engine.solver_command(sys.executable), tmp_path)


def test_the_engine_runs_an_argument_list_never_a_shell(tmp_path, monkeypatch):
    """Paths full of shell syntax reach simcore verbatim: nothing is interpreted, and every
    process the add-on starts gets a list of arguments and no shell."""
    monkeypatch.chdir(tmp_path)  # where a shell would have run `touch pwned`
    canary = tmp_path / "pwned"
    name = "scene; touch pwned; $(touch pwned) `touch pwned`.toml"
    hostile = write_scene(tmp_path, '[scene]\nname = "x"\n', name)
    command = engine.solver_command(sys.executable)
    with pytest.raises(engine.SolverError, match=r"domain"):  # simcore read the file: it lacks a domain
        engine.validate(command, hostile)
    with pytest.raises(engine.SolverError, match="no cache manifest"):
        engine.free(command, tmp_path / "x && touch pwned")
    assert not canary.exists()

    calls = []
    real_run, real_popen = engine.subprocess.run, engine.subprocess.Popen
    monkeypatch.setattr(engine.subprocess, "run", lambda *a, **k: calls.append((a, k)) or real_run(*a, **k))
    monkeypatch.setattr(engine.subprocess, "Popen", lambda *a, **k: calls.append((a, k)) or real_popen(*a, **k))
    engine.handshake(command)
    process = engine.BakeProcess(engine.bake_arguments(command, hostile, tmp_path / "c", (1, 1), arch="cpu"),
                                 (1, 1), cwd=tmp_path)
    process.wait(timeout=120)
    assert len(calls) >= 2  # subprocess.run goes through Popen: both are seen
    for args, kwargs in calls:
        assert isinstance(args[0], list) and all(isinstance(a, str) for a in args[0])
        assert not kwargs.get("shell", False)
    assert not canary.exists()


def test_manifest_reader_refuses_other_formats(tmp_path):
    (tmp_path / cache.MANIFEST_NAME).write_text(json.dumps({"format": "simcore-cache", "format_version": 2}))
    with pytest.raises(cache.CacheError, match="format version 2; this add-on reads version 1"):
        cache.read_manifest(tmp_path)
    (tmp_path / cache.MANIFEST_NAME).write_text("{")
    with pytest.raises(cache.CacheError, match="unreadable"):
        cache.read_manifest(tmp_path)


def test_the_addon_never_imports_taichi_or_simcore():
    """The solver is a separate process: Blender's Python never loads it."""
    for source in Path(engine.__file__).parent.rglob("*.py"):
        text = source.read_text(encoding="utf-8")
        imports = [f"{verb} {name}" for verb in ("import", "from") for name in ("taichi", "simcore")]
        assert not any(line in text for line in imports), source
