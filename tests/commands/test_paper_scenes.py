"""The paper's scene gallery (scenes/gallery.toml) and ``--scale``, without baking a scene.

Every registry entry loads, at the paper's scale and at its ``cpu_scale``. Every Table 1 row's
scene has the paper's cells on its longest axis, its particles within 10 % (counted by
simcore.plan.census: the emitters' seeding replayed on the host) and the row's four thresholds.
``--scale 0.5`` halves the cells per axis (to within the rounding up of a snapped axis) and
leaves about 1/8 of the particles (within 5 %: the sampling and the cells cut by a shape's
edge); a bad ``--scale`` is one ``error:`` line with exit status 2 and nothing written; a
``--resume`` at another scale than the bake's is refused.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from simcore.commands.cli import main
from simcore.plan.census import count_particles
from simcore.scene import SCALE_RANGE, SceneError, load_scene
from simcore.scene.gallery_registry import load_gallery

ENTRIES = load_gallery()
TABLE1 = [e for e in ENTRIES if e.table1 is not None]
PARTICLE_TOLERANCE = 0.10  # Table 1's particle counts
EIGHTH_TOLERANCE = 0.05  # particles at --scale 0.5 against 1/8 of those at 1


def test_the_registry_has_every_row_and_comparison_set():
    names = {e.name for e in ENTRIES}
    assert len(TABLE1) == 9
    assert {"throw_a", "throw_b", "throw_c", "throw_d"} <= names
    assert {"hit_flip", "hit_pic", "ablation_a", "ablation_b", "ablation_c"} <= names
    assert {"wet_ablation_a", "wet_ablation_b", "wet_ablation_c"} <= names
    for figure in ("fig12", "fig13", "fig14", "fig15"):
        assert len([e for e in ENTRIES if figure in e.sets]) == (4 if figure == "fig12" else 3), figure


@pytest.mark.parametrize("entry", ENTRIES, ids=lambda e: e.name)
def test_every_entry_loads_at_both_scales(entry):
    scene = load_scene(entry.scene)
    small = load_scene(entry.scene, scale=entry.cpu_scale)
    assert SCALE_RANGE[0] <= entry.cpu_scale <= 1.0
    assert small.domain.resolution == max(round(scene.domain.resolution * entry.cpu_scale), 4)
    assert 1 <= entry.frames <= scene.info.frames


@pytest.mark.parametrize("entry", TABLE1, ids=lambda e: e.name)
def test_table1_rows_have_the_papers_grid_particles_and_thresholds(entry):
    row = entry.table1
    scene = load_scene(entry.scene)
    assert scene.domain.resolution == max(row.grid) == max(scene.domain.shape)
    particles = count_particles(scene).total
    assert particles == pytest.approx(row.particles, rel=PARTICLE_TOLERANCE), f"{particles} particles"
    t = scene.transitions
    if row.thresholds is None:  # the paper's "-": no transitions, so no dust either
        assert not t.enabled and not scene.dust.enabled
    else:
        assert t.enabled and scene.dust.enabled
        assert (t.u_max, t.u_rel, t.rho_th, t.u_min) == pytest.approx(row.thresholds)


@pytest.mark.parametrize("name", ["hit_apic", "horse_b", "explosion"])
def test_half_scale_halves_the_cells_and_leaves_an_eighth_of_the_particles(name):
    path = Path(ENTRIES[0].scene).parent / f"{name}.toml"
    full, half = load_scene(path), load_scene(path, scale=0.5)
    assert half.scale == 0.5 and half.domain.resolution == full.domain.resolution // 2
    for n, m in zip(full.domain.shape, half.domain.shape):
        assert m in (math.ceil(n / 2), math.ceil(n / 2) + 1)
    assert half.domain.dx == pytest.approx(2 * full.domain.dx)
    ratio = count_particles(half).total / count_particles(full).total
    assert ratio == pytest.approx(1 / 8, rel=EIGHTH_TOLERANCE)


def test_a_small_scale_keeps_three_cells_on_the_thinnest_axis(scene_file):
    path = scene_file('[domain]\nmin = [0, 0, 0]\nmax = [1, 1, 0.1]\nresolution = 64\n'
                      '[materials.w]\nkind = "liquid"\n'
                      '[[emitters]]\nmaterial = "w"\nshape = "box"\nmin = [0, 0, 0]\nmax = [0.5, 0.5, 0.05]\n',
                      "slab.toml")
    scene = load_scene(path, scale=0.05)  # 64 x 0.05 = 3 cells on X would leave Z under one
    assert min(scene.domain.shape) == 3 and scene.domain.resolution == 21


# --scale as given -> what the message says was given
BAD_SCALES = {"0": "0.0", "-1": "-1.0", "nan": "nan", "inf": "inf", "4.5": "4.5", "1e9": "1000000000.0",
              "x": "'x'"}


@pytest.mark.parametrize("value", BAD_SCALES)
@pytest.mark.parametrize("command", ["bake", "validate"])
def test_a_bad_scale_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, command, value):
    out = tmp_path / "cache"
    extra = ["--out", str(out)] if command == "bake" else []
    assert main([command, str(ENTRIES[0].scene), *extra, f"--scale={value}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("error: ")
    assert "--scale: " in err and "allowed: 0.05 <= scale <= 4" in err
    assert err.endswith(f"got: {BAD_SCALES[value]}")
    assert not out.exists()


def test_load_scene_refuses_a_bad_scale():
    for value in (0.0, -0.5, float("nan"), 10.0, True, "0.5"):
        with pytest.raises(SceneError, match=r"--scale: out of range; allowed: 0\.05 <= scale <= 4"):
            load_scene(ENTRIES[0].scene, scale=value)


def test_validate_prints_the_scaled_grid_and_particles(capsys):
    horse = Path(ENTRIES[0].scene).parent / "horse_c.toml"
    assert main(["validate", str(horse), "--scale", "0.5"]) == 0
    text = capsys.readouterr().out
    assert "grid 32x32x32" in text and "(--scale 0.5: resolution 32)" in text
    (line,) = [x for x in text.splitlines() if x.startswith("particles: ")]
    assert int(line.split()[1]) == pytest.approx(203_000 / 8, rel=EIGHTH_TOLERANCE)


def test_a_resume_at_another_scale_is_refused(tmp_path):
    """Bake frame 1 (the initial state) at --scale 0.25, then resume at 0.5: refused, exit 2,
    the cache untouched; the manifest records the scale."""
    scene = Path(ENTRIES[0].scene).parent / "horse_c.toml"
    out = tmp_path / "cache"

    def bake(*extra):
        return subprocess.run([sys.executable, "-m", "simcore", "bake", str(scene), "--out", str(out),
                               "--arch", "cpu", "--progress", "none", *extra],
                              capture_output=True, text=True, timeout=300)

    first = bake("--scale", "0.25", "--frames", "1")
    assert first.returncode == 0, first.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["scale"] == 0.25 and manifest["domain"]["shape"] == [16, 16, 16]
    before = sorted(p.name for p in out.rglob("*"))
    again = bake("--scale", "0.5", "--frames", "2", "--resume")
    assert again.returncode == 2
    (line,) = again.stderr.strip().splitlines()
    assert "cannot resume" in line and "--scale 0.25, not 0.5" in line
    assert sorted(p.name for p in out.rglob("*")) == before
