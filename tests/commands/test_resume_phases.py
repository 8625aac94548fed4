"""Complete checkpoints (docs/reliability.md, "Complete checkpoints"): a deterministic bake
killed with SIGKILL in the middle of a frame and resumed writes every later frame's files
byte for byte as the uninterrupted deterministic bake does, for each phase that carries
state from one substep to the next: water, dry sand held as a rigid group, powder that
turns to cloud and dust particles (the transitions), and mud (moisture, rigid groups and
the liquid's surface mesh); the water's inflow grows the particle arrays.

Each scene is a 16-cell cube of a few frames (the grid of test_bake.py, so Taichi's kernels
come from its offline cache): about 50 ms a frame once started, so the kill, a random fraction of a
frame after the progress line of a random frame (a fixed seed per scene), lands in the
next frame's substeps or its writes. The stats are compared without their times.

When one fails, run it with TI_CPU_MAX_NUM_THREADS=1 (Taichi's ti.init reads it): on one
thread every sum runs in one order whatever the deterministic mode does, so a difference
that remains is state the checkpoint lacks, and one that goes away is an order of sums.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from support import write_scene
from test_bake import Bake, bake, manifest, stats, tree

from simcore.io.ply import read_particles

FRAMES = 8
BOX = """\
[scene]
name = "{name}"
fps = 24
frames = 8

[domain]
min = [0.0, 0.0, 0.0]
max = [0.5, 0.5, 0.5]
resolution = 16
"""

SCENES = {
    # A shallow dam break with a jet of water poured onto it: the inflow is seeded every
    # substep (by the substep count) and grows the particle arrays (ensure_capacity) from
    # 2 200 slots to 17 600 by frame 8, so a resume must come back with the capacity too.
    "water": BOX + """
[materials.water]
kind = "liquid"

[[emitters]]
material = "water"
shape = "box"
min = [0.0, 0.0, 0.0]
max = [0.25, 0.25, 0.0625]

[[emitters]]
material = "water"
shape = "box"
min = [0.1, 0.16, 0.38]
max = [0.29, 0.35, 0.44]
velocity = [0.0, 0.0, -3.0]
end_frame = 8
""",
    # A slightly cohesive block of sand sliding on the floor: it stops and is held as one
    # rigid group (its grains at rest exactly, granular.coulomb), which line 1 of the next
    # substep moves the particles with.
    "sand": BOX + """
wall_friction = 0.5

[materials.sand]
kind = "granular"
density = 1600.0
friction_angle = 35.0
cohesion = 200.0

[[emitters]]
material = "sand"
shape = "box"
min = [0.12, 0.12, 0.06]
max = [0.38, 0.38, 0.25]
velocity = [0.3, 0.0, 0.0]
""",
    # The dust bake of test_bake.py: thrown powder turns to cloud (u_max, u_rel) and to dust
    # particles, and the cloud condenses (rho_th).
    "dust": BOX + """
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
""",
    # Wet mud (liquid from the first substep, its surface meshed) against drier debris that
    # stays granular until the moisture diffusing into it (Eq. 19-20) turns it liquid.
    "mud": BOX + """
wall_friction = 0.4

[materials.mud]
preset = "mud"

[[emitters]]
material = "mud"
shape = "box"
min = [0.0, 0.1, 0.0]
max = [0.15, 0.4, 0.3]

[[emitters]]
material = "mud"
shape = "box"
min = [0.15, 0.1, 0.0]
max = [0.3, 0.4, 0.12]
moisture = 0.25

[moisture]
gamma = 0.01
threshold = 0.4
evaporation = 0.1

[surface]
enabled = true
""",
}
SEEDS = {"water": 1, "sand": 2, "dust": 3, "mud": 4}
LAYERS = ("particles/", "dust/", "liquid/")


def without_times(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if not k.endswith("_seconds")} for row in rows]


def frame_files(out) -> dict[str, str]:
    """{relative path: SHA-256} of the frames' files."""
    return {rel: digest for rel, digest in tree(out).items() if rel.startswith(LAYERS)}


def assert_exercised(phase: str, out) -> None:
    """The bake does what the scene is for (else a byte-identical resume proves little)."""
    last = read_particles(out / f"particles/particles_{FRAMES:04d}.ply")
    row = stats(out)[-1]
    if phase == "sand":
        speed = np.linalg.norm(np.stack([last["vx"], last["vy"], last["vz"]], axis=1), axis=1)
        assert (speed == 0.0).mean() > 0.3, "the block should be held at rest as a rigid group"
    elif phase == "dust":
        assert row["moved_kg"]["to_cloud"] > 0 and row["moved_kg"]["fragmented"] > 0
        assert row["mass_kg"]["cloud"] > 0 and row["counts"]["dust_particles"] > 0
    elif phase == "mud":
        assert row["counts"]["liquid"] > 0 and row["counts"]["granular"] > 0
        assert any(rel.startswith("liquid/") for rel in tree(out))


@pytest.mark.parametrize("phase", list(SCENES))
def test_a_deterministic_bake_killed_mid_frame_resumes_byte_for_byte(tmp_path, phase):
    scene = write_scene(tmp_path, SCENES[phase].format(name=phase), f"{phase}.toml")
    reference = tmp_path / "reference"
    proc = bake(scene, reference, "--deterministic", progress="none")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert_exercised(phase, reference)

    rng = np.random.default_rng(SEEDS[phase])
    out = tmp_path / "killed"
    run = Bake(scene, out, "--deterministic")
    run.read_until("frame", int(rng.integers(3, FRAMES - 2)))
    time.sleep(rng.uniform(0.0, 0.06))  # into the next frame's substeps (about 50 ms a frame)
    run.proc.send_signal(signal.SIGKILL)
    assert run.finish() == -signal.SIGKILL
    done = manifest(out)["last_frame"]
    assert 3 <= done < FRAMES, f"the kill should leave frames to resume (last frame {done})"

    proc = bake(scene, out, "--resume", "--deterministic", progress="none")
    assert proc.returncode == 0, proc.stderr[-3000:]
    expected, got = frame_files(reference), frame_files(out)
    assert sorted(got) == sorted(expected)
    differ = [rel for rel in expected if got[rel] != expected[rel]]
    assert not differ, f"resumed after frame {done}, these differ from the uninterrupted bake: {differ}"
    assert without_times(stats(out)) == without_times(stats(reference))
