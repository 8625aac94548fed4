"""The Blender add-on end to end, headless (bpy as a module) and on the CPU.

The extension zip is built with Blender's own builder and installed into a private user
folder; every Blender session is a subprocess (tests/addon/addon_session.py). The main scene
(a sphere of dry sand, a ramp and a keyframed paddle) is exported, validated with
``simcore validate``, baked through the real solver process, loaded, stepped frame by frame
against the PLY files, and rendered with Cycles by a Blender without the add-on. Copies
of it with the dust, the transitions and force fields switched on, and with the moisture, a
liquid, a moving emitter and the liquid surface, are exported and validated; liquid surface
meshes written here load frame by frame.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest
from support import REPO

from simcore.io.liquid_mesh import read_liquid_mesh
from simcore.io.ply import PHASE_GRANULAR, PHASE_LIQUID, read_particles, write_particles
from simcore.io.vdb import write_dust
from simcore.scene.presets import PRESETS

SESSION = Path(__file__).with_name("addon_session.py")
MARKER = "SESSION-RESULT "
EXTENSION = "bl_ext.user_default.simcore"
FRAMES = 6

pytestmark = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")


# -- running Blender --------------------------------------------------------------------------------
def session(home: Path, step: str, expect_error: bool = False, **args) -> dict:
    """Run one step of tests/addon/addon_session.py in a fresh Blender whose user folder is ``home``."""
    proc = subprocess.run([sys.executable, str(SESSION), step, json.dumps(args)], capture_output=True, text=True,
                          env=blender_env(home), timeout=600)
    return session_result(proc.stdout, proc.stderr, expect_error)


def blender_env(home: Path, **extra) -> dict:
    return {**os.environ, "BLENDER_USER_RESOURCES": str(home), **extra}


def session_result(stdout: str, stderr: str, expect_error: bool = False) -> dict:
    lines = [line for line in stdout.splitlines() if line.startswith(MARKER)]
    assert lines, f"no result from Blender:\n{stdout[-3000:]}\n{stderr[-3000:]}"
    result = json.loads(lines[-1].removeprefix(MARKER))
    assert expect_error or "exception" not in result, f"{result.get('exception')}\n{stderr[-3000:]}"
    return result


@pytest.fixture(scope="module")
def zip_path(tmp_path_factory) -> Path:
    """The extension zip, built by the repository's build command."""
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "build_addon.py"), "--output-dir", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return Path(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def home(tmp_path_factory, zip_path) -> Path:
    """A Blender user folder with the extension installed (as Install from Disk does)."""
    folder = tmp_path_factory.mktemp("blender_home")
    script = ("import bpy, sys\n"
              "result = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo='user_default',"
              " enable_on_install=True)\n"
              f"print('{MARKER}' + '{{\"result\": \"%s\"}}' % sorted(result)[0])\n")
    proc = subprocess.run([sys.executable, "-c", script, str(zip_path)], capture_output=True, text=True,
                          env=blender_env(folder), timeout=120)
    assert session_result(proc.stdout, proc.stderr) == {"result": "FINISHED"}
    assert (folder / "extensions" / "user_default" / "simcore" / "blender_manifest.toml").is_file()
    return folder


@pytest.fixture(scope="module")
def baked(home, tmp_path_factory) -> dict:
    """The main scene: built, exported, baked by the blocking operator, saved with the cache loaded."""
    folder = tmp_path_factory.mktemp("shot")
    blend = str(folder / "shot.blend")
    session(home, "build", blend=blend, resolution=14, frames=FRAMES)
    exported = session(home, "export", blend=blend)
    bake = session(home, "bake", blend=blend)
    return {"blend": blend, "cache": folder / "cache", "export": exported, "bake": bake}


# -- packaging --------------------------------------------------------------------------------------
def test_extension_zip_holds_the_manifest_and_the_presets(zip_path):
    with zipfile.ZipFile(zip_path) as archive:
        names = set(archive.namelist())
        manifest = tomllib.loads(archive.read("blender_manifest.toml").decode())
    assert {"__init__.py", "engine.py", "presets/material/Dry_Sand.py"} <= names
    assert not any("__pycache__" in name for name in names)
    assert manifest["id"] == "simcore" and manifest["type"] == "add-on"
    assert manifest["blender_version_min"] == "5.0.0"
    assert set(manifest["permissions"]) == {"files"}
    assert zip_path.name == f"simcore-{manifest['version']}.zip"


def test_installed_extension_registers_and_unregisters(home):
    result = session(home, "register", module=EXTENSION)
    assert result["file"].startswith(str(home / "extensions" / "user_default" / "simcore"))
    assert result["preferences"] == "SimcorePreferences"
    assert {"SIMCORE_OT_bake", "SIMCORE_OT_cancel_bake", "SIMCORE_OT_free_bake", "SIMCORE_OT_load_cache",
            "SIMCORE_PT_physics", "SIMCORE_PT_sidebar", "SIMCORE_MT_material_presets"} <= set(result["registered"])
    assert result["after_disable"] == []


def test_the_same_folder_is_a_legacy_addon(tmp_path):
    """Copied into scripts/addons, it registers through ``bl_info`` under its folder's name."""
    scripts = tmp_path / "scripts"
    shutil.copytree(REPO / "blender_addon", scripts / "addons" / "simcore_legacy",
                    ignore=shutil.ignore_patterns("__pycache__"))
    proc = subprocess.run([sys.executable, str(SESSION), "register", json.dumps({"module": "simcore_legacy"})],
                          capture_output=True, text=True, timeout=120,
                          env=blender_env(tmp_path / "home", BLENDER_USER_SCRIPTS=str(scripts)))
    result = session_result(proc.stdout, proc.stderr)
    assert result["preferences"] == "SimcorePreferences" and result["bl_info"] == [5, 0, 0]
    assert "SIMCORE_OT_bake" in result["registered"]


# -- scene setup and export -------------------------------------------------------------------------
def validated(scene_file: Path) -> dict:
    """An exported scene file that ``simcore validate`` accepts, as TOML."""
    proc = subprocess.run([sys.executable, "-m", "simcore", "validate", str(scene_file)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return tomllib.loads(scene_file.read_text())


def edited_copy(baked, home: Path, folder: Path, name: str, step: str) -> dict:
    """The main scene's file copied to ``folder/name.blend``, changed and exported by the session's
    ``step``: its result and the blend's path."""
    blend = folder / f"{name}.blend"
    shutil.copy(baked["blend"], blend)
    return {"blend": str(blend), **session(home, step, blend=str(blend))}


def test_export_writes_a_scene_that_validates(baked):
    scene_file = Path(baked["export"]["scene"])
    assert scene_file == baked["cache"] / "scene.toml"
    assert baked["export"]["message"] == f"{scene_file}: ok"
    scene = validated(scene_file)
    assert scene["scene"] == {"name": "Domain", "fps": 24.0, "frames": FRAMES, "gravity": [0.0, 0.0, -9.81],
                              "seed": 0}
    assert scene["solver"]["deterministic"] is False  # the engine's defaults
    assert scene["domain"] == {"min": [-0.5, -0.5, 0.0], "max": [0.5, 0.5, 1.0], "resolution": 14,
                               "wall_friction": 0.3}
    assert scene["materials"] == {"Sand": {"kind": "granular", "density": 1600.0, "particles_per_cell": 8,
                                           "moisture": 0.0, "liquid_friction_angle": 0.0, "liquid_cohesion": 0.0,
                                           "liquid_viscosity": 0.0, "friction_angle": 32.0,
                                           "cohesion": 0.0}}  # the Dry Sand preset
    # a new domain's: all off; the surface too, as nothing can be liquid
    assert scene["dust"] == scene["transitions"] == scene["moisture"] == scene["surface"] == {"enabled": False}
    assert "forces" not in scene

    (emitter,) = scene["emitters"]
    assert emitter["shape"] == "mesh" and emitter["velocity"] == [0.6, 0.0, 0.0]
    assert "keyframes" not in emitter and "moisture" not in emitter  # static; the material's moisture
    vertices = obj_vertices(scene_file.parent / emitter["path"])
    assert np.allclose(vertices.min(axis=0), [-0.35, -0.2, 0.42], atol=0.01)  # world space
    assert np.allclose(vertices.max(axis=0), [0.05, 0.2, 0.82], atol=0.01)

    ramp, paddle = scene["colliders"]
    assert ramp["shape"] == "mesh" and ramp["friction"] == 0.5 and "keyframes" not in ramp
    ramp_vertices = obj_vertices(scene_file.parent / ramp["path"])
    tilt = np.ptp(ramp_vertices[:, 2])  # a 20 degree tilt of a 0.6 m long, 0.06 m thick slab
    assert tilt == pytest.approx(0.6 * np.sin(np.radians(20)) + 0.06 * np.cos(np.radians(20)), abs=1e-4)

    assert paddle["shape"] == "box" and paddle["min"] == [-1.0, -1.0, -1.0] and paddle["max"] == [1.0, 1.0, 1.0]
    keys = paddle["keyframes"]
    assert [key["frame"] for key in keys] == list(range(1, FRAMES + 1))  # sampled every frame
    xs = [key["location"][0] for key in keys]
    assert xs[0] == pytest.approx(0.42) and xs[-1] == pytest.approx(0.3)
    assert all(a > b for a, b in zip(xs, xs[1:]))  # Blender's eased keyframes, sampled
    assert paddle["location"] == keys[0]["location"] and keys[0]["scale"] == pytest.approx([0.03, 0.3, 0.1])


@pytest.fixture(scope="module")
def phases(baked, home, tmp_path_factory) -> dict:
    """A copy of the main scene with the dust, transitions and forces on, exported."""
    return edited_copy(baked, home, tmp_path_factory.mktemp("phases"), "phases", "phases")


def test_dust_transitions_and_forces_export_and_validate(phases):
    scene_file = Path(phases["scene"])
    assert (phases["error"], phases["message"]) == ("", f"{scene_file}: ok")  # validated by the engine
    scene = validated(scene_file)
    assert scene["dust"] == {"enabled": True, "diffusion": 0.002, "dissipation": 0.0, "air_drag": 2.0,
                             "settling_speed": 0.05}
    # Table 1, "Interaction 2", from the domain's preset; u_rel switched off, so left out
    assert scene["transitions"] == {"enabled": True, "u_max": 2.0, "rho_th": 0.02, "u_min": 0.03, "beta": 1.0,
                                    "alpha_min": 0.25, "alpha_max": 0.5, "neighbourhood": 27}
    forces = {force["kind"]: force for force in scene["forces"]}
    assert len(scene["forces"]) == len(forces) == 3  # the wind switched off and the turbulence are not
    wind = forces["wind"]
    assert wind["velocity"] == pytest.approx([3.0, 0.0, 0.0], abs=1e-6)  # strength 3 along local +Z = world +X
    assert (wind["start_frame"], wind["end_frame"], wind["particle_drag"]) == (2, 5, 0.5)
    vortex = forces["vortex"]
    assert vortex["center"] == pytest.approx([0.1, -0.1, 0.0])
    assert vortex["axis"] == pytest.approx([0.0, 0.0, -1.0])  # strength -2: clockwise about +Z
    assert (vortex["speed"], vortex["radius"], vortex["updraft"], vortex["inflow"]) == \
        pytest.approx((2.0, 0.2, -0.8, 0.3))  # the updraft still points up the object's +Z
    assert "start_frame" not in vortex and vortex["particle_drag"] == 1.0
    blast = forces["explosion"]
    assert blast["center"] == pytest.approx([0.0, 0.0, 0.3]) and (blast["frame"], blast["strength"]) == (3, 4.0)
    assert blast["radius"] == pytest.approx(0.3)  # size 0.2, scale 1.5
    assert phases["blast_display"] == "SPHERE"
    assert phases["labels"] == ["Wind 3 m/s along the object's +Z", "Vortex 2 m/s clockwise about +Z"]
    assert scene["scene"]["seed"] == 2**31 - 1 and scene["solver"]["deterministic"] is True  # the domain's


@pytest.fixture(scope="module")
def wet(baked, home, tmp_path_factory) -> dict:
    """A copy of the main scene with the moisture on, muddy sand on a keyframed path and a box
    of water, exported."""
    return edited_copy(baked, home, tmp_path_factory.mktemp("wet"), "wet", "moisture")


def test_moisture_liquid_phase_moving_emitters_and_surface_export_and_validate(wet):
    scene_file = Path(wet["scene"])
    assert (wet["error"], wet["message"]) == ("", f"{scene_file}: ok")  # validated by the engine
    scene = validated(scene_file)
    assert scene["moisture"] == {"enabled": True, "gamma": 0.02, "threshold": 0.5, "hysteresis": 0.1,
                                 "evaporation": 0.05}
    assert scene["surface"] == {"enabled": True, "refinement": 3, "adaptivity": 0.25, "velocity": False}
    assert wet["surface off"] == ["", {"enabled": False}]

    mud, water = scene["materials"]["Sand"], scene["materials"]["Water"]
    assert mud == {"kind": "granular", "density": 1700.0, "particles_per_cell": 8, "moisture": 0.6,
                   "liquid_friction_angle": 5.0, "liquid_cohesion": 40.0, "liquid_viscosity": 0.02,
                   "friction_angle": 20.0, "cohesion": 100.0}  # the Mud preset: simcore's "mud"
    assert water == {"kind": "liquid", "density": 1000.0, "particles_per_cell": 8, "moisture": 1.0,
                     "liquid_friction_angle": 0.0, "liquid_cohesion": 0.0, "liquid_viscosity": 0.0}

    sand, box = scene["emitters"]
    assert sand["material"] == "Sand" and sand["moisture"] == 0.7  # its own, over the material's 0.6
    assert sand["shape"] == "mesh" and sand["velocity"] == [0.6, 0.0, 0.0]
    vertices = obj_vertices(scene_file.parent / sand["path"])  # in its own frame: the sphere at its origin
    assert np.allclose(vertices.min(axis=0), [-0.2, -0.2, -0.2], atol=0.01)
    assert np.allclose(vertices.max(axis=0), [0.2, 0.2, 0.2], atol=0.01)
    keys = sand["keyframes"]
    assert [key["frame"] for key in keys] == list(range(1, FRAMES + 1))  # sampled every frame, as a collider
    xs = [key["location"][0] for key in keys]
    assert xs[0] == pytest.approx(-0.15) and xs[-1] == pytest.approx(0.05)
    assert all(a < b for a, b in zip(xs, xs[1:]))
    assert all(key["location"][1:] == pytest.approx([0.0, 0.62]) for key in keys)
    assert all(key["rotation_euler"] == [0.0, 0.0, 0.0] and key["scale"] == pytest.approx([1.0, 1.0, 1.0])
               for key in keys)
    assert sand["location"] == keys[0]["location"]
    assert box["material"] == "Water" and box["shape"] == "box" and "keyframes" not in box
    assert "moisture" not in box


def test_moisture_errors_name_the_domain_and_panels_draw(wet, home):
    scene_file = re.escape(wet["scene"])
    assert re.fullmatch(rf'Error: {scene_file}: moisture \(object "Domain"\)\.hysteresis: .*; got: 0\.5',
                        wet["hysteresis"]), wet["hysteresis"]
    drawn = session(home, "panels", blend=wet["blend"], objects=["Domain", "Sand", "Water"])
    moisture = drawn["Domain"]["SIMCORE_PT_domain_moisture"]
    assert moisture == [["prop", ""], ["prop", "Diffusion"], ["prop", "Liquid Threshold"], ["prop", "Hysteresis"],
                        ["prop", "Evaporation"]]
    assert drawn["Domain"]["SIMCORE_PT_domain_surface"] == [["prop", ""], ["prop", "Refinement"],
                                                            ["prop", "Adaptivity"], ["prop", "Velocity"],
                                                            ["operator", "simcore.rebuild_surface", None]]
    material = drawn["Sand"]["SIMCORE_PT_emitter_material"]
    assert material[-4:] == [["prop", "Moisture"], ["prop", "Liquid Friction Angle"], ["prop", "Liquid Cohesion"],
                             ["prop", "Liquid Viscosity"]]
    emission = drawn["Sand"]["SIMCORE_PT_emitter"]
    assert ["prop", ""] in emission and ["prop", "Moisture"] in emission  # the override's switch and value
    animated = ["label", "Animated: its motion is sampled every frame"]
    assert animated in emission and animated not in drawn["Water"]["SIMCORE_PT_emitter"]


def test_engine_errors_about_forces_and_transitions_name_the_object(phases):
    scene_file = re.escape(phases["scene"])
    assert re.fullmatch(rf'Error: {scene_file}: forces\[\d\] \(object "Blast"\)\.center: must lie within the '
                        r"domain; .*; got: \[0(\.0)?, 0(\.0)?, 1\.5\]", phases["outside"]), phases["outside"]
    assert phases["no thresholds"].startswith(f'Error: {phases["scene"]}: transitions (object "Domain"): enabled, '
                                              "but u_max, u_rel and rho_th are all absent")


def test_force_panels(phases, home):
    drawn = session(home, "panels", blend=phases["blend"], objects=["Breeze", "Twister", "Blast", "Domain"])
    assert sorted(drawn["Breeze"]) == sorted(drawn["Twister"]) == sorted(drawn["Blast"]) == ["SIMCORE_PT_force"]
    assert drawn["Breeze"]["SIMCORE_PT_force"][:2] == [["prop", "Export Wind"],
                                                       ["label", "Wind 3 m/s along the object's +Z"]]
    assert ["prop", "Core Radius"] in drawn["Twister"]["SIMCORE_PT_force"]
    assert ["prop", "Core Radius"] not in drawn["Breeze"]["SIMCORE_PT_force"]
    assert drawn["Blast"]["SIMCORE_PT_force"] == [["prop", "Explosion"], ["prop", "Frame"], ["prop", "Strength"],
                                                  ["label", "Radius 0.3 m: the Empty's size"]]
    transitions = drawn["Domain"]["SIMCORE_PT_domain_transitions"]
    assert transitions[0] == ["prop", ""]  # the header's switch
    assert ["menu", "SIMCORE_MT_transition_presets", "Transition Presets"] in transitions
    assert ["label", "No granular emitter: exported as off"] not in transitions


def obj_vertices(path: Path) -> np.ndarray:
    return np.array([[float(v) for v in line.split()[1:]] for line in path.read_text().splitlines()
                     if line.startswith("v ")])


def test_panels_draw_each_role(baked, home):
    """Every panel that polls true draws with properties, operators and menus that exist."""
    drawn = session(home, "panels", blend=baked["blend"], objects=["Domain", "Sand", "Paddle", "Ramp", "Floor"])
    assert sorted(drawn["Domain"]) == ["SIMCORE_PT_domain_bake", "SIMCORE_PT_domain_display",
                                       "SIMCORE_PT_domain_dust", "SIMCORE_PT_domain_moisture",
                                       "SIMCORE_PT_domain_settings", "SIMCORE_PT_domain_surface",
                                       "SIMCORE_PT_domain_transitions", "SIMCORE_PT_physics",
                                       "SIMCORE_PT_sidebar"]
    surface = drawn["Domain"]["SIMCORE_PT_domain_surface"]
    assert ["label", "No liquid (a Liquid material or Moisture): exported as off"] in surface
    assert ["label", "Cell size 0.0714 m"] in drawn["Domain"]["SIMCORE_PT_domain_settings"]
    assert ["prop", "Seed"] in drawn["Domain"]["SIMCORE_PT_domain_settings"]
    assert ["prop", "Deterministic"] in drawn["Domain"]["SIMCORE_PT_domain_settings"]
    bake = drawn["Domain"]["SIMCORE_PT_domain_bake"]
    assert [entry[2] for entry in bake if entry[:2] == ["operator", "simcore.bake"]] == ["Bake", "Resume"]
    assert ["label", f"Baked: frames 1-{FRAMES}"] in bake
    assert drawn["Domain"]["SIMCORE_PT_domain_display"] == [["prop", "Display Fraction"], ["prop", "Radius Scale"],
                                                            ["prop", "Liquid Particles"]]
    assert drawn["Domain"]["SIMCORE_PT_domain_dust"][0] == ["prop", ""]  # the header's switch
    assert ["prop", "Settling Speed"] in drawn["Domain"]["SIMCORE_PT_domain_dust"]
    assert ["prop", "Lift-Off Speed"] in drawn["Domain"]["SIMCORE_PT_domain_transitions"]
    assert sorted(drawn["Sand"]) == ["SIMCORE_PT_emitter", "SIMCORE_PT_emitter_material", "SIMCORE_PT_physics",
                                     "SIMCORE_PT_sidebar"]
    material = drawn["Sand"]["SIMCORE_PT_emitter_material"]
    assert material[0] == ["menu", "SIMCORE_MT_material_presets", "Material Presets"]  # as Blender labels it
    animated = ["label", "Animated: its motion is sampled every frame"]
    assert animated in drawn["Paddle"]["SIMCORE_PT_collider"]
    assert animated not in drawn["Ramp"]["SIMCORE_PT_collider"]
    assert drawn["Floor"] == {"SIMCORE_PT_physics": [["prop", "Type"]], "SIMCORE_PT_sidebar": [["prop", ""]]}


def test_unsaved_files_cache_in_a_temporary_folder(home, tmp_path):
    result = session(home, "paths", blend=str(tmp_path / "saved.blend"))
    import tempfile

    assert result["unsaved"] == str(Path(tempfile.gettempdir()) / "simcore" / "My_Domain")
    assert result["saved"] == str(tmp_path / "simcore_cache")
    assert result["display"] == ["WIRE", True]  # a domain is drawn as a wireframe, never rendered


def test_presets_fill_materials_and_the_papers_thresholds(home):
    result = session(home, "presets")
    materials = result["material"]
    assert sorted(materials) == ["Concrete", "Dry Sand", "Flour Powder", "Gravel", "Mud", "Wet Sand"]
    assert all(values["kind"] == "GRANULAR" for values in materials.values())
    assert materials["Dry Sand"]["friction_angle"] == pytest.approx(np.radians(32.0), abs=1e-6)
    assert materials["Wet Sand"]["moisture"] > 0 and materials["Dry Sand"]["moisture"] == 0
    for label, key in (("Mud", "mud"), ("Concrete", "concrete")):  # as simcore's own presets of that name
        preset, values = PRESETS[key], materials[label]
        for name in ("density", "friction_angle", "cohesion", "moisture", "liquid_friction_angle",
                     "liquid_cohesion", "liquid_viscosity"):
            value = getattr(preset, name)
            value = np.radians(value) if name.endswith("angle") else value
            assert values[name] == pytest.approx(value, rel=1e-6), (label, name)
    for label in ("Dry Sand", "Flour Powder", "Gravel"):  # dry: a plain liquid, if ever wetted
        assert [materials[label][name] for name in ("liquid_friction_angle", "liquid_cohesion",
                                                    "liquid_viscosity")] == [0.0, 0.0, 0.0]
    wet_sand = materials["Wet Sand"]
    assert wet_sand["liquid_cohesion"] > 0 and wet_sand["liquid_viscosity"] > 0
    table_1 = {  # Gao et al., Table 1: u_max^th, u_rel^th, rho^th, u_min^th (docs/scene-format.md)
        "Interaction 1": (1.0, 0.2, 0.1, 0.03),
        "Interaction 2": (2.0, 0.2, 0.02, 0.03),  # the sand pour of Fig. 6
        "Explosion": (4.0, 0.5, 0.05, 0.05),
        "Sandstorm": (3.5, 0.5, 0.03, 0.05),
        "Horse 1": (1.0, 0.2, 0.05, 0.05),
        "Mudslide": (2.0, 0.2, 0.1, 0.01),
        "Concrete Mixture": (2.0, 0.2, 0.08, 0.02),
    }
    assert sorted(result["transitions"]) == sorted(table_1)
    for name, thresholds in table_1.items():
        values = result["transitions"][name]
        assert (values["u_max"], values["u_rel"], values["rho_th"], values["u_min"]) == \
            pytest.approx(thresholds), name
        assert values["use_u_max"] and values["use_u_rel"] and values["use_rho_th"], name
    name, saved, restored = result["user_material"]
    assert (name, saved, restored) == ("My_Sand.py", [1234.0, 56.0], [1234.0, 56.0])
    name, saved, restored = result["user_transitions"]
    assert (name, saved, restored) == ("My_Storm.py", [7.5, False, "8"], [7.5, False, "8"])


# -- baking and loading -----------------------------------------------------------------------------
def test_bake_loads_every_frame_as_in_the_ply_files(baked, home):
    assert baked["bake"] == {"state": "done", "frame": FRAMES, "error": "", "particles": "Domain Particles",
                             "operator_error": ""}
    frames = [0, 1, 3, FRAMES, FRAMES + 3]
    result = session(home, "inspect", blend=baked["blend"], frames=frames,
                     attributes=["position", "velocity", "radius", "moisture", "id", "phase"])
    assert result["files"] == "//cache/particles/particles_{frame:04d}.ply"  # blend-relative, portable
    for frame in frames:
        shown = result["frames"][str(frame)]
        ply = read_particles(baked["cache"] / "particles" / f"particles_{min(max(frame, 1), FRAMES):04d}.ply")
        assert shown["count"] == len(ply) > 300, frame
        assert [part["materials"] for part in shown["parts"]] == [["simcore Granular"]]  # all phase 0
        assert {"velocity", "radius", "moisture", "id", "phase"} <= set(shown["parts"][0]["attributes"])
        order = np.argsort(shown["id"])
        ply = ply[np.argsort(ply["id"])]
        assert np.array_equal(np.asarray(shown["id"])[order], ply["id"])
        position = np.asarray(shown["position"])[order]
        assert np.allclose(position, np.stack([ply["x"], ply["y"], ply["z"]], axis=1), atol=1e-6)
        velocity = np.asarray(shown["velocity"])[order]
        assert np.allclose(velocity, np.stack([ply["vx"], ply["vy"], ply["vz"]], axis=1), atol=1e-6)
        assert np.allclose(np.asarray(shown["radius"])[order], ply["radius"])
        assert np.allclose(np.asarray(shown["moisture"])[order], ply["moisture"])
        assert np.array_equal(np.asarray(shown["phase"])[order], ply["phase"])
    first, last = (np.asarray(result["frames"][str(f)]["position"]) for f in (1, FRAMES))
    assert last[:, 2].mean() < first[:, 2].mean() - 0.05  # the sand fell


@pytest.fixture(scope="module")
def liquid_baked(home, tmp_path_factory) -> dict:
    """The main scene with water instead of sand, baked with its liquid surface."""
    folder = tmp_path_factory.mktemp("liquid_shot")
    blend = str(folder / "water.blend")
    session(home, "build", blend=blend, resolution=14, frames=3)
    session(home, "liquid", blend=blend)
    return {"blend": blend, "cache": folder / "cache", "bake": session(home, "bake", blend=blend)}


def test_a_liquid_bake_loads_its_surface_and_rebuilds_it(liquid_baked, home):
    blend, cache = liquid_baked["blend"], liquid_baked["cache"]
    assert (liquid_baked["bake"]["state"], liquid_baked["bake"]["error"]) == ("done", "")
    scene = tomllib.loads((cache / "scene.toml").read_text())
    assert scene["surface"] == {"enabled": True, "refinement": 3, "adaptivity": 0.0, "velocity": True}
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["layers"]["liquid"] == "liquid/liquid_{frame:04d}.ply"
    meshes = {frame: read_liquid_mesh(cache / "liquid" / f"liquid_{frame:04d}.ply") for frame in (1, 3)}

    def shown(object_name: str, frames) -> dict:
        result = session(home, "inspect", blend=blend, object=object_name, frames=list(frames), addon=False,
                         attributes=["position", "velocity"])
        return {int(frame): state for frame, state in result["frames"].items()}

    surface = shown("Domain Liquid", meshes)
    for frame, mesh in meshes.items():
        (part,) = surface[frame]["parts"]
        assert (part["count"], part["faces"]) == (len(mesh.vertices), len(mesh.triangles)) and part["count"] > 50
        order = np.lexsort(mesh.vertices.T)  # compared as sets of vertices: Blender may reorder them
        position = np.asarray(surface[frame]["position"])
        assert np.allclose(position[np.lexsort(position.T)], mesh.vertices[order], atol=1e-5)
        velocity = np.asarray(surface[frame]["velocity"])[np.lexsort(position.T)]
        assert np.allclose(velocity, mesh.velocities[order], atol=1e-5)
    assert shown("Domain Particles", [3])[3]["count"] == 0  # all water: the surface shows it, not the points

    rebuilt = session(home, "rebuild", blend=blend, surface={"refinement": 1})
    assert rebuilt == {"state": "done", "frame": 3, "error": "", "particles": "Domain Particles",
                       "operator_error": ""}  # the bake's state as it was
    coarse = read_liquid_mesh(cache / "liquid" / "liquid_0003.ply")
    assert 0 < len(coarse.vertices) < len(meshes[3].vertices)  # a coarser surface, same particles
    assert shown("Domain Liquid", [3])[3]["count"] == len(coarse.vertices)

    scene_file = cache / "scene.toml"
    scene_file.write_text(scene_file.read_text() + "# edited\n")
    refused = session(home, "rebuild", blend=blend, surface={"refinement": 2})
    assert "changed since the bake" in refused["operator_error"] and "\n" not in refused["operator_error"]
    assert (refused["state"], refused["frame"], refused["error"]) == ("done", 3, "")  # the bake untouched


def test_display_fraction_shows_a_stable_subset(baked, home):
    result = session(home, "inspect", blend=baked["blend"], frames=[2, FRAMES], attributes=["id"],
                     inputs={"Display Fraction": 0.5})
    total = len(read_particles(baked["cache"] / "particles" / "particles_0002.ply"))
    shown = [set(result["frames"][str(f)]["id"]) for f in (2, FRAMES)]
    assert 0.4 * total < len(shown[0]) < 0.6 * total
    assert shown[0] == shown[1]  # the same particles on every frame: chosen by id


def test_render_without_the_addon_shows_the_particles(baked, tmp_path):
    """A farm machine: Blender and the cache, no add-on installed, none enabled."""
    bare = tmp_path / "bare_home"
    bare.mkdir()
    result = session(bare, "render", blend=baked["blend"], out=str(tmp_path / "frame.png"), frame=FRAMES,
                     hide=["Domain Particles"])
    assert result["addons"] == [] and not result["registered"] and result["importable"] == []
    with_particles, without = np.asarray(result["with"]), np.asarray(result["without"])
    changed = np.abs(with_particles - without).max(axis=2) > 0.1
    assert changed.mean() > 0.02, changed.mean()
    red, _, blue = with_particles[changed].mean(axis=0)
    assert red > blue + 0.03  # sand (and its shadow) where the sky and floor were


def test_engine_errors_reach_the_ui_as_one_line(home, tmp_path):
    blend = str(tmp_path / "outside.blend")
    session(home, "build", blend=blend, resolution=14, frames=3, emitter_offset=-0.5)
    result = session(home, "bake", blend=blend)
    scene_file = tmp_path / "cache" / "scene.toml"
    expected = f'{scene_file}: emitters[0] (object "Sand"): lies outside the domain; '
    assert result["state"] == "failed" and result["error"].startswith(expected)
    assert "\n" not in result["error"]
    assert result["operator_error"] == f"Error: simcore: {result['error']}"
    assert not (tmp_path / "cache" / "manifest.json").exists()


def test_setups_that_cannot_bake_say_why_in_one_line(home, tmp_path):
    missing = tmp_path / "no" / "python"
    errors = session(home, "errors", cache=str(tmp_path / "cache"), missing_solver=str(missing))
    assert errors["no emitter"] == "Error: no emitter: mark an object as a simcore Emitter (Properties > Physics)"
    assert errors["instant inflow"] == ('Error: emitter "Tap": a continuous emission needs an end frame after its '
                                        "start frame 5; got 5")
    assert errors["flat box"] == ('Error: "Flat": its bounding box is flat; use a solid object or the Mesh shape')
    message, materials, moisture, surface = errors["liquid export"]
    assert message == f"{tmp_path / 'cache' / 'scene.toml'}: ok"
    assert materials == {"Tap": {"kind": "liquid", "density": 1600.0, "particles_per_cell": 8, "moisture": 0.0,
                                 "liquid_friction_angle": 0.0, "liquid_cohesion": 0.0,
                                 "liquid_viscosity": 0.0}}  # no granular keys
    assert moisture == {"enabled": False}  # switched on, but only grains turn liquid
    assert surface == {"enabled": True, "refinement": 3, "adaptivity": 0.0, "velocity": True}  # a liquid
    solver = f"solver not found: {missing} is not a file (see the add-on's preferences)"
    assert errors["no solver"] == f"Error: {solver}"
    assert errors["state"] == ["failed", solver]
    assert errors["check"] == f"Error: {solver}"


def test_background_bake_stops_on_ctrl_c_and_resumes(home, tmp_path):
    """``blender -b``: Ctrl+C (SIGINT to Blender) stops the solver after a written frame."""
    blend = str(tmp_path / "long.blend")
    session(home, "build", blend=blend, resolution=14, frames=400)
    proc = subprocess.Popen([sys.executable, str(SESSION), "bake", json.dumps({"blend": blend})],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=blender_env(home))
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if line.startswith("simcore: Domain: frame ") and int(line.split()[3]) >= 2:
            proc.send_signal(signal.SIGINT)
            break
    stdout, stderr = proc.communicate(timeout=300)
    result = session_result("".join(lines) + stdout, stderr)
    assert result["state"] == "stopped" and result["error"] == "" and 2 <= result["frame"] < 400
    assert "simcore: stopping after the current frame" in stdout
    manifest = json.loads((tmp_path / "cache" / "manifest.json").read_text())
    assert manifest["last_frame"] == result["frame"]

    resumed = session(home, "bake", blend=blend, resume=True, settings={"frame_end": result["frame"] + 2})
    assert (resumed["state"], resumed["frame"]) == ("done", result["frame"] + 2)
    manifest = json.loads((tmp_path / "cache" / "manifest.json").read_text())
    assert (manifest["frame_start"], manifest["last_frame"]) == (1, result["frame"] + 2)


# -- the other layers, from caches written here ----------------------------------------------------
def write_manifest(folder: Path, layers: dict, first: int, last: int, files: list[str]) -> None:
    manifest = {"format": "simcore-cache", "format_version": 1, "frame_start": first, "frame_end": last,
                "last_frame": last, "frames_completed": last - first + 1, "layers": layers, "files": files,
                "fps": 24.0}
    (folder / "manifest.json").write_text(json.dumps(manifest))


def write_dust_frames(cache: Path, frames) -> list[str]:
    """Dust files as the solver writes them, for a 1 m domain of 20^3 cells: a block of dust
    rising frame by frame at 1.2 m/s. Returns their paths relative to the cache."""
    written = []
    for frame in frames:
        density = np.zeros((20, 20, 20), np.float32)
        density[4:16, 4:16, frame + 1:frame + 7] = 0.1 * frame  # kg/m^3
        velocity = np.zeros((20, 20, 20, 3), np.float32)
        velocity[..., 2] = 1.2
        path = write_dust(cache / "dust" / f"dust_{frame:04d}.vdb", density, velocity, (-0.5, -0.5, 0.0), 0.05)
        written.append(path.relative_to(cache).as_posix())
    return written


def test_dust_volume_maps_file_n_to_frame_n_and_renders_without_the_addon(home, tmp_path):
    cache = tmp_path / "dust_cache"
    write_manifest(cache, {"dust": "dust/dust_{frame:04d}.vdb"}, 2, 4, write_dust_frames(cache, (2, 3, 4)))
    blend = str(tmp_path / "dust.blend")
    session(home, "build", blend=blend, frames=4)
    assert session(home, "load", blend=blend, cache=str(cache)) == {"dust": "Domain Dust"}

    result = session(home, "volume", blend=blend, object="Domain Dust", frames=[1, 2, 3, 4, 5])
    files = {int(frame): state["file"] for frame, state in result["frames"].items()}
    assert files == {1: "dust_0002.vdb", 2: "dust_0002.vdb", 3: "dust_0003.vdb", 4: "dust_0004.vdb",
                     5: "dust_0004.vdb"}  # file N at frame N, held before and after
    assert result["frames"]["3"]["grids"] == ["density", "velocity"]
    assert (result["material"], result["density_attribute"], result["velocity"]) == \
        ("simcore Dust", "density", ["velocity", "SECOND"])  # motion blur from the grid, in m/s
    assert result["density_scale"] == 100.0  # m^2/kg: 0.01 kg/m^3 is about one optical depth per meter

    rendered = session(tmp_path / "bare_home", "render", blend=blend, out=str(tmp_path / "dust.png"), frame=3,
                       hide=["Domain Dust"], samples=8)
    assert not rendered["registered"]
    changed = np.abs(np.asarray(rendered["with"]) - np.asarray(rendered["without"])).max(axis=2) > 0.05
    assert changed.mean() > 0.03, changed.mean()


def write_mesh_ply(path: Path, vertices: np.ndarray, faces: list[tuple[int, ...]]) -> None:
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", "property float x",
             "property float y", "property float z", f"element face {len(faces)}",
             "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(f"{c:.6f}" for c in v) for v in vertices]
    lines += [" ".join(map(str, (len(f), *f))) for f in faces]
    path.write_text("\n".join(lines) + "\n")


def write_mesh_obj(path: Path, vertices: np.ndarray, faces: list[tuple[int, ...]]) -> None:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += ["f " + " ".join(str(i + 1) for i in face) for face in faces]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_liquid_meshes_load_per_frame_smooth(home, tmp_path, suffix):
    cache = tmp_path / "liquid_cache"
    (cache / "liquid").mkdir(parents=True)
    writer = write_mesh_ply if suffix == ".ply" else write_mesh_obj
    tetrahedron = np.array([[0, 0, 0.2], [0.3, 0, 0.2], [0, 0.3, 0.2], [0, 0, 0.5]])
    writer(cache / "liquid" / f"liquid_0001{suffix}", tetrahedron, [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)])
    cube = np.array([[x, y, z] for z in (0.1, 0.4) for y in (-0.2, 0.2) for x in (-0.2, 0.2)])
    writer(cache / "liquid" / f"liquid_0002{suffix}", cube,
           [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)])
    write_manifest(cache, {"liquid": f"liquid/liquid_{{frame:04d}}{suffix}"}, 1, 2, [])
    blend = str(tmp_path / "liquid.blend")
    session(home, "build", blend=blend, frames=2)
    assert session(home, "load", blend=blend, cache=str(cache)) == {"liquid": "Domain Liquid"}
    result = session(home, "inspect", blend=blend, object="Domain Liquid", frames=[1, 2], addon=False)
    parts = {frame: state["parts"] for frame, state in result["frames"].items()}
    assert [(p["count"], p["faces"], p["smooth"], p["materials"]) for p in parts["1"]] == \
        [(4, 4, True, ["simcore Liquid"])]
    assert [(p["count"], p["faces"], p["smooth"]) for p in parts["2"]] == [(8, 6, True)]
    assert not any("velocity" in p["attributes"] for p in parts["1"] + parts["2"])  # the files have none


def write_binary_mesh_ply(path: Path, vertices: np.ndarray, velocities: np.ndarray,
                          faces: list[tuple[int, ...]]) -> None:
    """A surface mesh as the solver writes it with ``[surface] velocity``: binary little-endian,
    ``x y z vx vy vz`` floats per vertex, faces as a uchar count and int indices."""
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertices)}",
              *(f"property float {name}" for name in ("x", "y", "z", "vx", "vy", "vz")),
              f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    table = np.concatenate([np.reshape(vertices, (-1, 3)), np.reshape(velocities, (-1, 3))], axis=1)
    body = table.astype("<f4").tobytes()
    body += b"".join(struct.pack(f"<B{len(face)}i", len(face), *face) for face in faces)
    path.write_bytes(("\n".join(header) + "\n").encode("ascii") + body)


def test_liquid_surface_with_velocity_and_an_empty_frame_loads(home, tmp_path):
    """The solver's surface meshes: a velocity per vertex becomes the ``velocity`` attribute
    (for motion blur); a frame without liquid is a valid PLY of no vertices, and shows nothing."""
    cache = tmp_path / "surface_cache"
    (cache / "liquid").mkdir(parents=True)
    tetrahedron = np.array([[0, 0, 0.2], [0.3, 0, 0.2], [0, 0.3, 0.2], [0, 0, 0.5]])
    velocities = np.array([[0.5, 0.0, -1.0], [0.0, 0.25, -2.0], [-0.5, 0.0, 0.0], [0.0, 0.0, 1.5]])
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    write_binary_mesh_ply(cache / "liquid" / "liquid_0001.ply", tetrahedron, velocities, faces)
    write_binary_mesh_ply(cache / "liquid" / "liquid_0002.ply", np.zeros((0, 3)), np.zeros((0, 3)), [])
    write_binary_mesh_ply(cache / "liquid" / "liquid_0003.ply", tetrahedron + [0.1, 0.0, 0.0], -velocities, faces)
    write_manifest(cache, {"liquid": "liquid/liquid_{frame:04d}.ply"}, 1, 3,
                   [f"liquid/liquid_{frame:04d}.ply" for frame in (1, 2, 3)])
    blend = str(tmp_path / "surface.blend")
    session(home, "build", blend=blend, frames=3)
    assert session(home, "load", blend=blend, cache=str(cache)) == {"liquid": "Domain Liquid"}
    result = session(home, "inspect", blend=blend, object="Domain Liquid", frames=[1, 2, 3], addon=False,
                     attributes=["position", "velocity"])
    shown = {int(frame): state for frame, state in result["frames"].items()}
    assert [(p["count"], p["faces"], p["smooth"], p["materials"]) for p in shown[1]["parts"]] == \
        [(4, 4, True, ["simcore Liquid"])]
    assert "velocity" in shown[1]["parts"][0]["attributes"]
    assert np.allclose(shown[1]["position"], tetrahedron, atol=1e-6)
    assert np.allclose(shown[1]["velocity"], velocities, atol=1e-6)  # m/s, vertex by vertex
    assert shown[2]["count"] == 0 and all(p["count"] == 0 for p in shown[2]["parts"])  # no liquid this frame
    assert np.allclose(shown[3]["velocity"], -velocities, atol=1e-6)
    rendered = session(tmp_path / "bare_home", "render", blend=blend, out=str(tmp_path / "empty.png"), frame=2)
    assert not rendered["registered"] and len(rendered["with"]) == 96  # the empty frame renders


def test_the_liquid_surface_takes_over_from_the_liquid_particles(home, tmp_path):
    """Loading a liquid surface switches the particles' liquid phase off (the mesh shows it);
    the particle object's Liquid Particles input shows them again."""
    cache = tmp_path / "mixed_cache"
    (cache / "liquid").mkdir(parents=True)
    phase = np.array([PHASE_GRANULAR] * 3 + [PHASE_LIQUID] * 4, np.uint8)
    count = len(phase)
    position = np.column_stack([np.linspace(-0.3, 0.3, count), np.zeros(count), np.full(count, 0.3)])
    write_particles(cache / "particles" / "particles_0001.ply",
                    {"position": position, "velocity": np.zeros((count, 3)), "radius": np.full(count, 0.01),
                     "mass": np.ones(count), "moisture": np.where(phase == PHASE_LIQUID, 0.8, 0.1), "phase": phase,
                     "id": np.arange(count)})
    tetrahedron = np.array([[0, 0, 0.2], [0.3, 0, 0.2], [0, 0.3, 0.2], [0, 0, 0.5]])
    write_binary_mesh_ply(cache / "liquid" / "liquid_0001.ply", tetrahedron, np.zeros((4, 3)),
                          [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)])
    write_manifest(cache, {"particles": "particles/particles_{frame:04d}.ply",
                           "liquid": "liquid/liquid_{frame:04d}.ply"}, 1, 1, [])
    blend = str(tmp_path / "mixed.blend")
    session(home, "build", blend=blend, frames=1)
    assert session(home, "load", blend=blend, cache=str(cache)) == {"particles": "Domain Particles",
                                                                     "liquid": "Domain Liquid"}
    hidden = session(home, "inspect", blend=blend, frames=[1], attributes=["phase"])["frames"]["1"]
    assert (hidden["count"], hidden["phase"]) == (3, [PHASE_GRANULAR] * 3)
    assert [part["materials"] for part in hidden["parts"]] == [["simcore Granular"]]
    shown = session(home, "inspect", blend=blend, frames=[1], attributes=["phase"],
                    inputs={"Liquid Particles": True})["frames"]["1"]
    assert shown["count"] == count and sorted(shown["phase"]) == sorted(phase.tolist())
    assert sorted(part["materials"][0] for part in shown["parts"]) == ["simcore Granular",
                                                                         "simcore Liquid Particles"]
    drawn = session(home, "panels", blend=blend, objects=["Domain"])
    assert drawn["Domain"]["SIMCORE_PT_domain_display"] == [["prop", "Display Fraction"], ["prop", "Radius Scale"],
                                                            ["prop", "Liquid Particles"]]
