"""The soak test (slow; left out of the default run): a scene with every phase baked for
many frames through stops, kills and resumes, then checked for mass, counts and files.

Run it with ``python -m pytest -m slow tests/commands/test_soak.py`` (about 3 minutes on 2 cores;
docs/reliability.md). SIMCORE_SOAK_FRAMES sets the length (default 120 frames).
"""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest
from support import write_scene
from test_bake import Bake, manifest, simcore, stats, total_mass

from simcore.io.ply import read_particles

FRAMES = int(os.environ.get("SIMCORE_SOAK_FRAMES", "120"))

# Dry powder thrown at a wall (granular, dust cloud, dust particles, the three transitions)
# while water pours onto sand beside it (moisture, the liquid phase and its surface mesh).
SCENE = f"""\
[scene]
name = "soak"
fps = 24
frames = {FRAMES}

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 0.5, 0.5]
resolution = 24

[materials.powder]
preset = "fine_powder"

[materials.sand]
preset = "dry_sand"

[materials.water]
kind = "liquid"

[[emitters]]
material = "powder"
shape = "box"
min = [0.1, 0.15, 0.05]
max = [0.3, 0.35, 0.25]
velocity = [2.5, 0.0, 1.5]

[[emitters]]
material = "sand"
shape = "box"
min = [0.55, 0.05, 0.0]
max = [0.95, 0.45, 0.1]

[[emitters]]
material = "water"
shape = "sphere"
center = [0.75, 0.25, 0.4]
radius = 0.05
velocity = [0.0, 0.0, -1.0]
start_frame = 1
end_frame = 24

[dust]
diffusion = 0.0005

[transitions]
u_max = 1.5
u_rel = 0.5
rho_th = 0.03

[moisture]
gamma = 0.001
"""

PHASES = {"granular": 0, "dust_particles": 1, "liquid": 2}


@pytest.mark.slow
def test_soak_every_phase_through_stops_kills_and_resumes(tmp_path):
    scene = write_scene(tmp_path, SCENE, "soak.toml")
    out = tmp_path / "cache"
    rng = np.random.default_rng(11)
    interruptions = 0
    while True:
        resume = (out / "manifest.json").is_file()
        run = Bake(scene, out, *(("--resume",) if resume else ()))
        done = manifest(out)["last_frame"] if resume else 0
        target = done + int(rng.integers(8, 25))
        if target >= FRAMES:
            assert run.finish() == 0, run.stderr_text[-3000:]
            break
        run.read_until("frame", target)
        run.proc.send_signal(signal.SIGKILL if interruptions % 3 == 2 else signal.SIGTERM)
        rc = run.finish()
        assert rc in (130, -signal.SIGKILL), run.stderr_text[-3000:]
        interruptions += 1
    assert interruptions >= 3

    verified = simcore("info", out, "--verify", timeout=900)
    assert verified.returncode == 0, verified.stdout
    m = manifest(out)
    assert m["last_frame"] == FRAMES and set(m["layers"]) == {"particles", "dust", "liquid"}
    rows = stats(out)
    assert [r["frame"] for r in rows] == list(range(1, FRAMES + 1))
    # Mass: everything emitted is accounted for in one phase or another (the water inflow
    # adds mass until frame 24; from then on the total is constant).
    settled = [total_mass(r) for r in rows if r["frame"] >= 25]
    assert max(settled) - min(settled) <= 1e-4 * settled[0], (min(settled), max(settled))
    last = rows[-1]
    assert last["counts"]["dust_particles"] > 0 or last["mass_kg"]["cloud"] > 0, "no transition happened"
    assert last["counts"]["liquid"] > 0
    # the counts and masses in the stats are those of the files
    for frame in (1, FRAMES // 2, FRAMES):
        records = read_particles(out / f"particles/particles_{frame:04d}.ply")
        row = rows[frame - 1]
        for name, code in PHASES.items():
            mine = records["phase"] == code
            assert int(mine.sum()) == row["counts"][name]
            assert records["mass"][mine].astype(np.float64).sum() == pytest.approx(row["mass_kg"][name], rel=1e-5)
        assert len(np.unique(records["id"])) == len(records)
