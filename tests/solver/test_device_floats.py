"""The f32-only device path (SIMCORE_DEVICE_F64=0; automatic on Metal and on a Vulkan device
without 64-bit floats): no float64 anywhere on the device.

A subprocess bakes the parity tests' scenes with every phase and transition (sand's rigid
groups, the cloud and its three transitions, moisture turning sand to mud, the liquid mesh)
and then lists what it made: every Taichi ndarray alive and every compiled kernel's argument
and return types. In that mode none is float64; in the default mode the same listing finds
them (so it does look).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_backends import SCENES

INSPECT = """
import gc, json, sys
from pathlib import Path
sys.path[:0] = {paths!r}
from support import write_scene
from simcore.commands.bake import bake
from simcore.scene import load_scene
from simcore.solver.device import init_taichi
from simcore.solver.simulation import Simulation
import taichi as ti
from taichi.lang import kernel_impl
from taichi.lang._ndarray import Ndarray

init_taichi("cpu")
folder = Path({folder!r})
kept = []  # the simulations stay alive, and with them their arrays
for name in ("sand", "dust", "mud"):
    scene = load_scene(write_scene(folder, {scenes!r}[name], name + ".toml"))
    assert bake(scene, folder / name, frames=(1, 2), progress="none") == 0
    sim = Simulation(scene)
    sim.advance_frame()
    kept.append(sim)

def types(t, seen=()):
    '''Every Taichi type inside annotation t (an argpack's members, an ndarray's dtype, ...).'''
    if id(t) in seen or t is None:
        return
    seen = seen + (id(t),)
    yield t
    for name in ("dtype", "element_type"):
        inner = getattr(t, name, None)
        if inner is not None and inner is not t:
            yield from types(inner, seen)
    members = getattr(t, "members", None)
    if isinstance(members, dict):
        for m in members.values():
            yield from types(m, seen)
    if isinstance(t, (list, tuple)):
        for m in t:
            yield from types(m, seen)

arrays, arguments, kernels = [], [], 0
for o in gc.get_objects():
    if isinstance(o, Ndarray) and o.dtype == ti.f64:
        arrays.append(str(o.shape))
    elif isinstance(o, kernel_impl.Kernel):
        kernels += 1
        for arg in o.arguments:
            if any(t == ti.f64 for t in types(arg.annotation)):
                arguments.append(o.func.__name__ + "." + arg.name)
        if any(t == ti.f64 for t in types(o.return_type)):
            arguments.append(o.func.__name__ + " -> return")
print(json.dumps({{"f64_arrays": arrays, "f64_arguments": sorted(set(arguments)), "kernels": kernels}}))
"""


def inspect_device_floats(folder: Path, f64: str) -> dict:
    tests = Path(__file__).resolve().parents[1]
    script = INSPECT.format(paths=[str(tests), str(tests / "solver")], folder=str(folder), scenes=SCENES)
    proc = subprocess.run([sys.executable, "-c", script], env={**os.environ, "SIMCORE_DEVICE_F64": f64},
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_f32_only_mode_has_no_float64_on_the_device(tmp_path):
    found = inspect_device_floats(tmp_path, "0")
    assert found["kernels"] > 50
    assert found["f64_arrays"] == [] and found["f64_arguments"] == []


def test_the_default_mode_keeps_its_float64_sums(tmp_path):
    """The same listing in the default mode finds the f64 accumulators (the rigid groups'
    sums, the pressure solve's dot products)."""
    found = inspect_device_floats(tmp_path, "1")
    assert found["f64_arrays"] and any("_cg_step" in a for a in found["f64_arguments"])


@pytest.mark.parametrize("value", ["2", "yes"])
def test_a_bad_setting_is_one_line(tmp_path, value):
    """SIMCORE_DEVICE_F64 is 0 or 1; anything else stops the bake with one line naming it."""
    scene = tmp_path / "water.toml"
    scene.write_text(SCENES["water"])
    proc = subprocess.run([sys.executable, "-m", "simcore", "bake", str(scene), "--arch", "cpu", "--out",
                           str(tmp_path / "out")], env={**os.environ, "SIMCORE_DEVICE_F64": value},
                          capture_output=True, text=True)
    assert proc.returncode != 0
    assert f"SIMCORE_DEVICE_F64={value!r}: use 0" in proc.stderr and "Traceback" not in proc.stderr
