"""``simcore warmup``: compile the solver's kernels ahead of any bake.

Kernels do not depend on the scene (launch.py), so what one bake compiles every later bake on
the machine loads from Taichi's offline cache. ``warmup`` bakes a few tiny scenes that together
reach every phase, on a CPU with the loops forced serial and then parallel, and reports the
kernels it compiled and those the scenes did not reach (docs/compilation.md, "The compile, made
visible").
"""

from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from simcore.commands.arguments import usage_errors
from simcore.commands.bake import bake
from simcore.scene import ARCHES, load_scene
from simcore.solver import device
from simcore.solver.device import ArchError

FRAMES = 6

_LIQUID = """
[scene]
name = "warmup_liquid"
frames = 6
[domain]
min = [0.0, 0.0, 0.0]
max = [0.6, 0.4, 0.4]
resolution = 15
[materials.water]
kind = "liquid"
[[emitters]]
material = "water"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.2, 0.4, 0.25]
[[emitters]]
material = "water"
shape = "sphere"
center = [0.45, 0.2, 0.3]
radius = 0.04
velocity = [0.0, 0.0, -0.5]
start_frame = 1
end_frame = 6
[[colliders]]
shape = "sphere"
center = [0.4, 0.2, 0.05]
radius = 0.06
[[colliders]]
shape = "box"
min = [-0.03, -0.03, -0.03]
max = [0.03, 0.03, 0.03]
location = [0.3, 0.1, 0.1]
[[colliders.keyframes]]
frame = 1
location = [0.3, 0.1, 0.1]
[[colliders.keyframes]]
frame = 6
location = [0.3, 0.3, 0.1]
[surface]
enabled = true
"""

_SAND = """
[scene]
name = "warmup_sand"
frames = 6
[domain]
min = [0.0, 0.0, 0.0]
max = [0.4, 0.4, 0.4]
resolution = 14
[materials.sand]
preset = "dry_sand"
[[emitters]]
material = "sand"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.4, 0.4, 0.05]
[[emitters]]
material = "sand"
shape = "box"
min = [0.12, 0.12, 0.2]
max = [0.26, 0.26, 0.34]
velocity = [0.0, 0.0, -2.0]
[[colliders]]
shape = "mesh"
path = "ramp.obj"
[[forces]]
kind = "wind"
velocity = [1.0, 0.0, 0.0]
[[forces]]
kind = "vortex"
center = [0.2, 0.2, 0.0]
speed = 2.0
radius = 0.1
[[forces]]
kind = "explosion"
center = [0.19, 0.19, 0.22]
frame = 2
strength = 6.0
radius = 0.15
[dust]
[transitions]
u_max = 0.5
u_rel = 0.05
rho_th = 0.0001
u_min = 0.05
"""

_MUD = """
[scene]
name = "warmup_mud"
frames = 6
[domain]
min = [0.0, 0.0, 0.0]
max = [0.4, 0.3, 0.3]
resolution = 14
[materials.mud]
preset = "mud"
[materials.concrete]
preset = "concrete"
[[emitters]]
material = "mud"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.15, 0.3, 0.15]
moisture = 0.6
[[emitters]]
material = "concrete"
shape = "box"
min = [0.25, 0.0, 0.0]
max = [0.4, 0.3, 0.12]
moisture = 0.3
[moisture]
evaporation = 0.01
[surface]
enabled = true
[dust]
[transitions]
u_max = 1.0
"""

# A ramp: one tetrahedron, as OBJ (the mesh collider's OpenVDB level set).
_RAMP = """v 0.05 0.05 0.0
v 0.35 0.05 0.0
v 0.05 0.35 0.0
v 0.05 0.05 0.15
f 1 3 2
f 1 2 4
f 2 3 4
f 3 1 4
"""

SCENES = {"liquid": _LIQUID, "sand": _SAND, "mud": _MUD}
TRANSFERS = {"liquid": ("apic", "pic", "flip"), "sand": ("apic",), "mud": ("apic",)}


def warmup(arch: str = "auto", report=print) -> dict:
    """Bake the warmup scenes; return what was compiled (kernels, seconds, not reached)."""
    from simcore.solver.launch import COMPILES, KERNELS

    name = device.init_taichi(arch)
    started = time.perf_counter()
    kernels_before, seconds_before = COMPILES.kernels, COMPILES.seconds
    variants = (True, False) if device.is_cpu() else (None,)
    with tempfile.TemporaryDirectory(prefix="simcore-warmup-") as tmp:
        folder = Path(tmp)
        (folder / "ramp.obj").write_text(_RAMP)
        for scene_name, text in SCENES.items():
            path = folder / f"{scene_name}.toml"
            path.write_text(text)
            scene = load_scene(path)
            for transfer in TRANSFERS[scene_name]:
                for serial in variants:
                    variant = replace(scene, solver=replace(scene.solver, transfer=transfer))
                    loops = "" if serial is None else "/serial" if serial else "/parallel"
                    tag = f"{scene_name}/{transfer}{loops}"
                    start = time.perf_counter()
                    with device.serial_loops(serial):
                        bake(variant, folder / "cache" / tag.replace("/", "_"), frames=(1, FRAMES), arch=arch,
                             progress="none")
                    report(f"  {tag}: {time.perf_counter() - start:.1f} s")
    reached = [k for k in KERNELS if k.instances]
    missing = sorted(k.__name__ for k in KERNELS if not k.instances)
    return {"arch": name, "kernels": COMPILES.kernels - kernels_before, "seconds": time.perf_counter() - started,
            "compile_seconds": COMPILES.seconds - seconds_before, "reached": len(reached), "of": len(KERNELS),
            "not_reached": missing}


HELP = "compile the solver's kernels ahead of any bake (once per machine and Taichi version)"


def add_arguments(parser) -> None:
    parser.add_argument("--arch", choices=ARCHES, default="auto", help="compute backend (default: auto)")


@usage_errors(ArchError)
def run(args) -> int:
    """The command: print the figures (docs/benchmarks.md, "Compilation")."""
    print(f"simcore warmup: compiling the solver's kernels on {args.arch}", file=sys.stderr, flush=True)
    result = warmup(args.arch, report=lambda text: print(text, file=sys.stderr, flush=True))
    print(f"warmup on {result['arch']}: {result['kernels']} kernel instances in {result['seconds']:.1f} s "
          f"({result['compile_seconds']:.1f} s compiling or loading them); {result['reached']} of {result['of']} "
          "kernels reached")
    if result["not_reached"]:
        print(f"not reached (compiled by the first bake that needs them): {', '.join(result['not_reached'])}")
    return 0
