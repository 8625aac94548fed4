"""The moisture scenes (docs/moisture-scenes.md) on Taichi's CPU backend.

Every shipped scene of that page passes ``simcore validate``. The mudslide runs for a few
frames at a coarse grid (scenes/mudslide.toml at --scale 36/128, copied with 8 particles a
cell as it was tuned with, and its mountain next to it): nothing blows up, no particle
enters the mountain, the mass across every phase is kept, the wet mud turns liquid, moisture
stays in [0, 1] and the mud moves down the slope.
"""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support import SCENES, write_scene

from simcore.geometry.shapes import ColliderGeometry, local_sdf
from simcore.scene import load_scene
from simcore.solver.simulation import Simulation
from simcore.solver.state import GRANULAR, LIQUID

MOISTURE_SCENES = ["mudslide", "concrete", "wet_ablation_a", "wet_ablation_b", "wet_ablation_c"]
RESOLUTION = 36  # cells along X (the scene ships at the paper's 128; loaded at --scale 36/128): dx = 5.6 cm
PARTICLES_PER_CELL = 8  # the scene ships with 64 (the paper's 300k particles at 128 cells)
FRAMES = 12  # half a second: the slide is running down the valley by then
SCALE = RESOLUTION / 128  # --scale from the paper's 128 cells along X


@pytest.mark.parametrize("name", MOISTURE_SCENES)
def test_the_scene_validates(name):
    result = subprocess.run([sys.executable, "-m", "simcore", "validate", str(SCENES / f"{name}.toml")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.splitlines()[0].endswith(": ok")


def small_mudslide(tmp_path) -> Path:
    """scenes/mudslide.toml with FRAMES frames and PARTICLES_PER_CELL, written into tmp_path
    (load it at SCALE)."""
    text = (SCENES / "mudslide.toml").read_text()
    for key, value in (("particles_per_cell", PARTICLES_PER_CELL), ("frames", FRAMES)):
        text, n = re.subn(rf"^{key} = \d+", f"{key} = {value}", text, count=1, flags=re.M)
        assert n == 1, key
    (tmp_path / "assets").mkdir(exist_ok=True)  # mesh paths stay inside the scene's folder
    shutil.copy(SCENES / "assets" / "mountain.obj", tmp_path / "assets" / "mountain.obj")
    return write_scene(tmp_path, text, "mudslide_small.toml")


def test_a_short_mudslide(taichi_cpu, tmp_path):
    scene = load_scene(small_mudslide(tmp_path), scale=SCALE)
    assert scene.domain.resolution == RESOLUTION
    assert scene.moisture.enabled and scene.dust.enabled and scene.transitions.enabled
    threshold = scene.moisture.threshold
    sim = Simulation(scene)
    dx = sim.dx
    (mountain,) = [ColliderGeometry(c, dx) for c in scene.colliders if c.shape.kind == "mesh"]
    to_local = np.linalg.inv(mountain.matrix_at(1.0))

    def solid_distance(x: np.ndarray) -> np.ndarray:
        """Signed distance (m) of world points to the mountain (unscaled: its scale is 1)."""
        return local_sdf(mountain.shape, x @ to_local[:3, :3].T + to_local[:3, 3], mountain.level_set)

    def totals():
        arrays = sim.particle_arrays()
        counts, masses = sim.phase_totals(arrays)
        return arrays, counts, masses

    arrays, counts, masses = totals()
    total0 = sum(masses.values())
    start = arrays["position"].astype(np.float64).mean(axis=0)
    n0 = counts["granular"]
    assert n0 > 200 and counts["liquid"] == 0 and total0 > 0
    for _ in range(FRAMES - 1):
        sim.advance_frame()
        arrays, counts, masses = totals()
        frame = sim.frame
        x, v, m = arrays["position"], arrays["velocity"], arrays["moisture"]
        assert np.isfinite(x).all() and np.isfinite(v).all(), f"frame {frame}: NaN or inf"
        assert np.isfinite(m).all() and m.min() >= 0.0 and m.max() <= 1.0, f"frame {frame}: moisture out of [0, 1]"
        d = solid_distance(x.astype(np.float64))
        assert d.min() >= -0.5 * dx, f"frame {frame}: a particle {-d.min() / dx:.2f} dx inside the mountain"
        total = sum(masses.values())  # grains + dust particles + liquid + cloud + discarded
        assert total == pytest.approx(total0, rel=1e-4), f"frame {frame}: mass {total} kg, started with {total0}"
        # Eq. 21 (no hysteresis): liquid at or above the threshold, grains below it.
        phase = arrays["phase"]
        assert (m[phase == LIQUID] >= threshold - 1e-6).all()
        assert (m[phase == GRANULAR] < threshold + 1e-6).all()
    assert counts["liquid"] > 0.3 * n0, f"only {counts['liquid']} of {n0} particles turned liquid"
    assert counts["granular"] + counts["dust_particles"] > 0  # the drier front stays particles
    # It slides down the +X flank: the mud's centre of mass moves downhill and down.
    end = arrays["position"].astype(np.float64)[arrays["phase"] != 1].mean(axis=0)
    assert end[0] > start[0] + 0.5 * dx and end[2] < start[2] - 0.5 * dx, (start, end)
