"""``simcore bench --paper``: the Table 1 comparison on a tiny registry entry (one frame, in
its own process, as every entry runs), its memory table, its errors and the scaling ratios.
No assertion on speed."""

import subprocess
import sys

import pytest
from support import write_scene

from simcore.commands.bench.paper import format_scaling
from simcore.commands.bench.substep import bench_scene_text

GALLERY = """
[[scene]]
name = "tiny_block"
file = "tiny_block.toml"
figure = "Fig. 0"
sets = ["table1"]
cpu_scale = 0.5
frames = 4
table1 = { title = "Tiny block", grid = [32, 32, 32], particles = 4000, ms_per_frame = 12.5 }

[[scene]]
name = "not_in_table1"
file = "tiny_block.toml"
figure = "Fig. 1"
sets = ["fig14"]
frames = 4
"""


def bench(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "simcore", "bench", "--paper", *args], capture_output=True,
                          text=True, timeout=240, cwd=cwd)


def cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The table for a 32^3 water block at its cpu_scale (0.5: 16^3), one timed frame."""
    folder = tmp_path_factory.mktemp("paper")
    write_scene(folder, bench_scene_text(4000, 32, 4, "apic", 2.0), "tiny_block.toml")
    (folder / "gallery.toml").write_text(GALLERY)
    proc = bench("--gallery", str(folder / "gallery.toml"), "--frames", "1", "--arch", "cpu")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_the_cpu_header_says_reduced_scale(tiny):
    header = tiny.splitlines()[0]
    assert "CPU backend" in header and "REDUCED SCALE" in header and "cpu_scale" in header
    assert "1 timed frame per scene" in header


def test_the_row_holds_consistent_figures(tiny):
    lines = tiny.splitlines()
    columns = cells(next(line for line in lines if line.startswith("| scene ")))
    rows = [cells(line) for line in lines if line.startswith("| Tiny block")]
    assert len(rows) == 1  # the Table 1 entry only, not the fig14 one
    row = dict(zip(columns, rows[0]))
    assert row["scene"] == "Tiny block (Fig. 0)"
    assert row["our grid"] == "16x16x16 (scale 0.5)" and row["paper grid"] == "32x32x32"
    assert row["particles (paper)"] == "4.0k"
    assert float(row["particles (ours)"].removesuffix("k")) * 1e3 == pytest.approx(4000 / 8, rel=0.3)
    per_substep, substeps, per_frame = (float(row[k]) for k in ("ms / substep", "substeps / frame", "ms / frame"))
    assert per_substep > 0 and substeps >= 1 and per_frame > 0
    # within the rounding of the printed figures (0.05 ms, 0.005 substeps, 0.05 ms)
    assert abs(per_frame - per_substep * substeps) <= 0.05 * substeps + 0.005 * per_substep + 0.05 + 1e-9
    assert float(row["paper ms / frame"]) == 12.5
    # the ratio has 3 significant digits and comes from the unrounded ms / frame (+-0.05 here)
    assert float(row["paper / ours"]) == pytest.approx(12.5 / per_frame, rel=0.05 / per_frame + 5e-3)


def test_the_memory_lines_are_there_and_positive(tiny):
    lines = tiny.splitlines()
    assert any(line.startswith("Device memory") for line in lines)
    columns = cells(next(line for line in lines if line.startswith("| scene ") and "B / slot" in line))
    row = dict(zip(columns, cells(next(line for line in lines if line.startswith("| tiny_block")))))
    numbers = {k: float(v.removesuffix(" MiB")) for k, v in row.items() if k != "scene"}
    assert all(v > 0 for v in numbers.values())
    assert numbers["B / slot (Taichi)"] == numbers["B / slot (est.)"]  # Particles' fields, 98 B a slot
    assert numbers["B / cell (Taichi)"] == pytest.approx(numbers["B / cell (est.)"], rel=0.01)
    assert numbers["B / particle at peak (est.)"] >= numbers["B / slot (est.)"]


def test_an_unknown_name_is_one_line_and_exit_2():
    proc = bench("--only", "horse_9")
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --only: ") and "horse_9" in lines[0]
    assert "horse_3" in lines[0]  # the allowed names


def test_an_entry_outside_table1_is_unknown(tmp_path):
    (tmp_path / "gallery.toml").write_text(GALLERY)
    proc = bench("--gallery", str(tmp_path / "gallery.toml"), "--only", "not_in_table1")
    assert proc.returncode == 2 and "not_in_table1" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_scaling_prints_the_ratios_of_time_particles_and_cells():
    runs = [{"grid": [32, 32, 32], "cells": 32768, "particles": p, "ms_per_substep": t, "substeps_per_frame": 2.0}
            for p, t in ((1000, 10.0), (4000, 30.0))]
    runs += [{"grid": list(g), "cells": g[0] * g[1] * g[2], "particles": p, "ms_per_substep": t,
              "substeps_per_frame": 3.0} for g, p, t in (((32, 32, 32), 2000, 20.0), ((51, 51, 51), 8000, 88.0))]
    text = format_scaling(["a", "b", "c", "d"], runs)
    rows = [cells(line) for line in text.splitlines()]
    pairs = {row[0]: row[1:] for row in rows if row[0].startswith(("particles,", "cells,"))}
    assert pairs["particles, same grid"] == ["4.00", "1.00", "3.00", "0.75"]
    assert pairs["cells, same particles per cell"] == ["4.00", "4.05", "4.40", "1.09"]
