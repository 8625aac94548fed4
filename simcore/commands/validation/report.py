"""docs/validation.md: every experiment over its full grid, a plot each, the commit and the command.

``python -m simcore.commands.validation [--only NAME ...] [--out DIR]`` runs the sections
(slow: the repose grid and the silos take a while on a laptop's CPU), draws each section's
plots into docs/images/validation/ and writes the page. A section is a name, a title, the law it
checks, a function that runs its experiments into a list of Measurements, and its plots; adding
one is a function in experiments.py (or a module beside it, as walls.py) and a Section in
SECTIONS.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simcore.commands.validation import experiments as ex
from simcore.commands.validation import volume, walls
from simcore.commands.validation.experiments import Measurement
from simcore.solver.device import init_taichi

REPO = Path(__file__).resolve().parents[3]
COMMAND = "python -m simcore.commands.validation"

REPOSE_ANGLES = (20.0, 25.0, 30.0, 35.0, 40.0, 45.0)
REPOSE_RESOLUTIONS = (32, 64)
REPOSE_CFLS = (1.0, 2.0)
SILO_OPENINGS = (6, 8, 10, 12, 16)
WATER_OPENING = 8
WALL_RESOLUTIONS = (16, 64)


@dataclass(frozen=True)
class Grid:
    """The configurations the report runs (the command's options narrow them)."""

    angles: tuple[float, ...] = REPOSE_ANGLES
    resolutions: tuple[int, ...] = REPOSE_RESOLUTIONS
    cfls: tuple[float, ...] = REPOSE_CFLS
    openings: tuple[int, ...] = SILO_OPENINGS
    water_opening: int = WATER_OPENING
    wall_resolutions: tuple[int, ...] = WALL_RESOLUTIONS


@dataclass(frozen=True)
class Section:
    name: str
    title: str
    law: str  # the reference and the tolerance, in words (markdown)
    run: Callable[[Path, Grid], tuple[list[Measurement], dict]]  # its measurements and what its plots draw
    plots: tuple[Callable[[list[Measurement], dict, Path], str], ...]  # each draws a PNG, returns its caption


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@contextlib.contextmanager
def _figure(path: Path, xlabel: str, ylabel: str):
    """One plot of the report: an axes to draw on, labelled, with its legend, saved to ``path``
    (PNG) on leaving."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    yield ax
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plain_log_ticks(ax) -> None:
    """Log axes labelled with plain numbers."""
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(ScalarFormatter())
        axis.set_minor_formatter(NullFormatter())


# -- repose -------------------------------------------------------------------------------------
def run_repose(folder: Path, grid: Grid) -> tuple[list[Measurement], dict]:
    runs = []
    for resolution in grid.resolutions:
        for cfl in grid.cfls:
            for phi in grid.angles:
                runs.append(ex.repose(folder, phi, resolution, cfl))
                print(runs[-1], flush=True)
    return runs, {"grid": grid}


def plot_repose(runs: list[Measurement], data: dict, path: Path) -> str:
    with _figure(path, "friction angle Φ (°)", "angle of repose of the poured heap (°)") as ax:
        grid = data["grid"]
        phi = np.array(grid.angles)
        ax.plot(phi, phi, "k-", lw=1, label="angle = Φ")
        ax.fill_between(phi, phi - ex.REPOSE_TOLERANCE, phi + ex.REPOSE_TOLERANCE, color="0.85", label="±3°")
        for (resolution, cfl), marker in zip([(r, c) for r in grid.resolutions for c in grid.cfls], "os^D"):
            chosen = [m for m in runs if m.config["resolution"] == resolution and m.config["cfl"] == cfl]
            ax.plot([m.config["phi"] for m in chosen], [m.value for m in chosen], marker=marker, ls="--",
                    label=f"{resolution} cells, CFL {cfl:g}")
    return "The poured heap's angle of repose (mean of its flanks) against its friction angle Φ."


# -- silo ---------------------------------------------------------------------------------------
def run_silo(folder: Path, grid: Grid) -> tuple[list[Measurement], dict]:
    drains = [ex.discharge(folder, opening) for opening in grid.openings]
    water = ex.discharge(folder, grid.water_opening, kind="liquid")
    runs = [ex.beverloo(drains), *[ex.steady_rate(d) for d in drains], ex.torricelli(water)]
    return runs, {"drains": drains, "water": water}


def plot_beverloo(runs: list[Measurement], data: dict, path: Path) -> str:
    fit = next(m for m in runs if m.experiment == "beverloo")
    openings = np.array(fit.config["openings"], float)
    rates = np.array(fit.details["rates"])
    with _figure(path, "opening D (cells)", "discharge rate (kg/s)") as ax:
        ax.loglog(openings, rates, "o", label=f"simulated (fitted exponent {fit.value:.2f})")
        law = rates[0] * (openings / openings[0]) ** ex.BEVERLOO_EXPONENT
        ax.loglog(openings, law, "k-", lw=1, label="Beverloo, ∝ D^2.5")
        _plain_log_ticks(ax)
    return "The silo's discharge rate against its opening (log-log), with the D^2.5 law through the smallest."


def plot_height(runs: list[Measurement], data: dict, path: Path) -> str:
    with _figure(path, "fill height H / D", "rate / its mean over H > 1.5 D") as ax:
        for drain in data["drains"]:
            head, rate = ex.head_and_rate(drain, deeper_than=0.5)
            steady = drain.rate(deeper_than=ex.SILO_STEADY * drain.opening * drain.dx, after=ex.SILO_START)
            depth = (head / drain.dx - ex.PLATE) / drain.opening
            ax.plot(depth, rate / steady, ".-", ms=3, lw=0.8, label=f"D = {drain.opening} cells")
        ax.axhspan(1 - ex.HEIGHT_TOLERANCE, 1 + ex.HEIGHT_TOLERANCE, color="0.85", label="±10 %")
        ax.axvline(ex.SILO_STEADY, color="k", lw=0.8, ls=":")
    return "The sand's discharge rate against the fill height (each opening's rate over its mean while H > 1.5 D)."


def plot_water(runs: list[Measurement], data: dict, path: Path) -> str:
    water = data["water"]
    head, rate = ex.head_and_rate(water)
    fit = next(m for m in runs if m.experiment == "torricelli")
    with _figure(path, "head over the opening H (m)", "discharge rate (kg/s)") as ax:
        ax.loglog(head, rate, ".", label=f"water, D = {water.opening} cells (fitted exponent {fit.value:.2f})")
        ax.loglog(head, rate[0] * np.sqrt(head / head[0]), "k-", lw=1, label="Torricelli, ∝ √H")
        _plain_log_ticks(ax)
    return "The control: water drains through the same silo as √H."


# -- walls and friction -------------------------------------------------------------------------
def run_walls(folder: Path, grid: Grid) -> tuple[list[Measurement], dict]:
    """Release, sliding and incline at 16 and 64 cells; the traces go to the plots, not the table."""
    runs, traces = [], {}
    for resolution in grid.wall_resolutions:
        chosen = [lambda c=c: walls.release(folder, c, resolution) for c in walls.RELEASE_CASES]
        chosen += [lambda m=m, t=t: walls.sliding(folder, m, t, resolution)
                   for m in walls.SLIDE_MUS for t in walls.SLIDE_THICKNESSES]
        chosen += [lambda a=a: walls.incline(folder, a, resolution)
                   for a in (walls.HELD_ANGLE, walls.SLIDING_ANGLE)]
        for experiment in chosen:
            m = experiment()
            if "trace" in m.details:
                traces[(m.experiment, *m.config.values())] = m.details.pop("trace")
            runs.append(m)
            print(m, flush=True)
    return runs, {"traces": traces, "resolutions": grid.wall_resolutions}


def plot_sliding(runs: list[Measurement], data: dict, path: Path) -> str:
    with _figure(path, "Coulomb's stopping distance v0² / (2 μ g) (m)", "simulated stopping distance (m)") as ax:
        line = np.array([0.0, 0.6])
        ax.plot(line, line, "k-", lw=1, label="Coulomb")
        band = walls.SLIDE_TOLERANCE
        ax.fill_between(line, line * (1 - band), line * (1 + band), color="0.85", label="±15 %")
        configs = [(r, t) for r in data["resolutions"] for t in walls.SLIDE_THICKNESSES]
        for (resolution, thickness), marker in zip(configs, "os^Dvp"):
            chosen = [m for m in runs if m.experiment == "sliding" and m.config["resolution"] == resolution
                      and m.config["thickness"] == thickness]
            ax.plot([m.reference for m in chosen], [m.value for m in chosen], marker=marker, ls="",
                    label=f"{resolution} cells, {thickness} cells thick")
    return ("Slabs launched at 1 m/s along floors of μ = 0.1, 0.3 and 0.6: how far they slide, against "
            "Coulomb's law.")


def plot_incline(runs: list[Measurement], data: dict, path: Path) -> str:
    with _figure(path, "time (s)", "mean speed down the slope (m/s)") as ax:
        for key, trace in data["traces"].items():
            if key[0] != "incline":
                continue
            time, speed = np.array(trace).T
            ax.plot(time, speed, label=f"θ = {key[1]:g}°, {key[3]} cells")
        for theta in (walls.HELD_ANGLE, walls.SLIDING_ANGLE):
            a = walls.incline_acceleration(theta, walls.INCLINE_MU)
            ax.plot([0.0, 0.5], [0.0, 0.5 * a], "k--", lw=1)
    return ("A slab on a floor of μ = 0.5 with gravity tilted by θ: held at 20°, sliding at 35°; dashed, "
            "g (sin θ − μ cos θ).")


# -- volume -------------------------------------------------------------------------------------
def run_volume(folder: Path, grid: Grid) -> tuple[list[Measurement], dict]:
    """Each volume experiment with the correction as the scene has it (the default) and off."""
    scenes = REPO / "scenes"
    bakes = {}
    for correction, key in ((None, "on"), (0.0, "off")):
        bakes["sand", key] = volume.tap(folder / key, "granular", correction=correction)
        bakes["water", key] = volume.tap(folder / key, "liquid", correction=correction)
        bakes["dam break", key] = volume.dam_break(scenes, folder=folder / key, correction=correction)
        bakes["concrete", key] = volume.concrete(scenes, folder=folder / key, correction=correction)
        for name in ("sand", "water", "dam break", "concrete"):
            print(name, key, bakes[name, key].summary(), flush=True)
    runs = []
    for key in ("on", "off"):
        config = {"correction": key}
        sand, water, dam = bakes["sand", key], bakes["water", key], bakes["dam break", key]
        for name, run, tolerance in (("sand", sand, volume.GRANULAR_VOLUME_TOLERANCE),
                                     ("water", water, volume.LIQUID_VOLUME_TOLERANCE)):
            runs.append(Measurement(f"tap {name}: particles a cell (p95)", config, run.crowding[-1], run.seeded,
                                    (volume.CROWDING_TOLERANCE - 1) * run.seeded, {"most": run.most[-1]}))
            runs.append(Measurement(f"tap {name}: volume / (mass / density) - 1", config, run.volume_error[-1],
                                    0.0, tolerance))
        worst = dam.volume_error[np.argmax(np.abs(dam.volume_error))]
        runs.append(Measurement("dam break: worst mesh volume / (mass / density) - 1", config, worst, 0.0, 0.03))
        off = bakes["dam break", "off"]
        for frame in (5, 9) if key == "on" else ():
            front = dict(zip(dam.front_frames, dam.fronts))[frame]
            reference = dict(zip(off.front_frames, off.fronts))[frame]
            runs.append(Measurement(f"dam break: surge front at frame {frame} (m)", config, front, reference,
                                    0.05 * reference))
        concrete = bakes["concrete", key]
        runs.append(Measurement("concrete pool, frame 48: liquid mesh volume / (mass / density) - 1", config,
                                concrete.volume_error[-1], 0.0, 0.10, {"p95": concrete.crowding[-1]}))
    return runs, {"bakes": bakes}


def plot_volume(runs: list[Measurement], data: dict, path: Path) -> str:
    with _figure(path, "frame", "mesh volume / (mass / density) - 1 (%)") as ax:
        for (name, key), run in data["bakes"].items():
            colour = {"sand": "C1", "water": "C0", "dam break": "C2", "concrete": "C3"}[name]
            ax.plot(run.frames, 100 * run.volume_error, ls="-" if key == "on" else "--", marker=".", color=colour,
                    label=f"{name}, correction {key}")
        ax.axhspan(-5, 5, color="0.9", label="±5 %")
    return ("The volume each bake's surface mesh encloses (the grains' for sand) against its mass / density, "
            "frame by frame; solid: the density correction on (the default), dashed: off. Sand and water are "
            "poured from the tap during frames 1-24, the concrete during frames 1-48.")


def plot_crowding(runs: list[Measurement], data: dict, path: Path) -> str:
    with _figure(path, "frame", "particles per occupied cell, 95th percentile") as ax:
        for (name, key), run in data["bakes"].items():
            colour = {"sand": "C1", "water": "C0", "dam break": "C2", "concrete": "C3"}[name]
            ax.plot(run.frames, run.crowding, ls="-" if key == "on" else "--", marker=".", color=colour,
                    label=f"{name}, correction {key}")
        ax.axhline(volume.CROWDING_TOLERANCE * 8, color="k", lw=0.8, ls=":", label="2 × the seeded 8")
    return "How crowded the particles are: the 95th percentile of the particles in a cell that holds any."


def plot_front(runs: list[Measurement], data: dict, path: Path) -> str:
    with _figure(path, "frame", "surge front, 99.9th percentile of x (m)") as ax:
        for key in ("on", "off"):
            run = data["bakes"]["dam break", key]
            ax.plot(run.front_frames, run.fronts, ls="-" if key == "on" else "--", color="C2",
                    label=f"dam break, correction {key}")
    return "The dam break's surge front with the correction and without it."


SECTIONS = (
    Section("repose", "Angle of repose", "A heap poured gently settles at its friction angle Φ, within ±3°, at 32 "
            "and 64 cells and CFL 1 and 2 (experiments.repose).", run_repose, (plot_repose,)),
    Section("silo", "Silo discharge (Beverloo)", "The discharge rate through a square opening of D = 6-16 cells "
            "grows as D^2.5 (fitted exponent 2.5 ± 0.3) and does not depend on the fill height within 10 % while "
            "the fill is above 1.5 D; water, the control, drains as √H (experiments.beverloo, steady_rate, "
            "torricelli).", run_silo, (plot_beverloo, plot_height, plot_water)),
    Section("walls", "Walls and friction", "Material moving off a wall at 1 m/s with μ = 0 keeps ≥ 98 % of its "
            "speed over 0.1 s (a sand slab on a frictionless floor; water and sand in zero gravity); a slab "
            "launched at 1 m/s on a floor of μ = 0.1, 0.3, 0.6 stops within ±15 % of v0² / (2 μ g), 2, 4 and 8 "
            "cells thick; on a floor of μ = 0.5 with gravity tilted by θ, a slab at 20° moves < 0.1 cell in 1 s "
            "and one at 35° accelerates at g (sin θ − μ cos θ) ± 15 % (walls.release, sliding, incline). "
            "Frames of 1/96 s; only the floor (a collider) rubs, the side walls the slabs span are "
            "frictionless; the sliding and inclined slabs have c = 2 kPa, so that they stay one rigid body "
            "and measure the floor's friction, not their ends' slump. The release is the speed at the "
            "first frame past 0.1 s; the details give the slowest and fastest frame on the way.",
            run_walls, (plot_sliding, plot_incline)),
    Section("volume", "Volume", "Poured, piled and splashing material keeps the volume its mass implies "
            "(issue 21, the density correction of docs/pressure.md): sand and water poured from a tap for 1 s and "
            "left for "
            "1 s, at most 2 × the seeded 8 particles in a cell (95th percentile), the grains' occupied volume "
            "within 10 % and the water's surface mesh within 5 % of mass / density; the concrete pool "
            "(scenes/concrete.toml at its cpu_scale 0.5) within 10 % at the end of its pour; the dam break within "
            "3 % over its whole bake, its surge front within 5 % of the solver's without the correction "
            "(volume.py). On: the scenes' defaults (both corrections on; the grains' moves them, "
            "docs/pressure.md); off: both 0, the solver before it, for comparison.",
            run_volume, (plot_volume, plot_crowding, plot_front)),
)


ABOUT = """\
## What CI runs, and what only this page runs

- **repose** (tests/solver/phases/test_granular.py): CI pours the calibration's two heaps,
  Φ = 30° and 40° at 64 cells and CFL 2 (its own pour, asserted within 3° and the flanks within
  6° of each other); this page pours Φ = 20-45° in steps of 5°, at 32 and 64 cells and CFL 1
  and 2, with the pour below (`experiments.poured_heap`). Half of that grid misses the ±3°
  target (the table below), so it is not a CI test yet: it goes into the suite, at 32 cells,
  when the model meets it (issue 20).
- **silo** (tests/solver/phases/test_silo.py): CI drains openings of 6, 8 and 10 cells (each
  until its fill is down to 1.5 D), and water through 6 cells (about 40 s);
  this page openings of 6-16 cells (the command's `--openings`) and water through 8.
- **volume** (tests/solver/test_density.py): CI pours the tap's sand and water (32 cells) and
  bakes the dam break with the correction on; this page adds the concrete pool (scenes/concrete.toml
  at scale 0.5, about a minute) and every bake with the correction off, for comparison.

- **walls** (tests/solver/test_walls.py): CI runs release, sliding and incline at 16 cells; this
  page at 16 and 64 cells (`walls.py`).

No tolerance is wider than the issue's (issue 20); where a target is missed, this page says so
with the measured figure. The bake is not bit-deterministic (issue 26): the 45° heap at 32
cells, CFL 2 measured 44.1-48.1° over runs.

## Adding an experiment

An experiment is a function of `experiments.py`, `(folder, **config) -> Measurement`: it writes
its scene, bakes it in memory, measures one number and returns it with the law's value and the
tolerance (`Measurement.passed`). A test calls it at a small size and asserts `m.passed`; the
report adds a `Section` to `SECTIONS` in `report.py` (its name, title, the law in words, a
function that runs the configurations and returns the measurements, and its plots). The walls'
experiments are in `walls.py` (release, sliding, incline), their section `run_walls`;
`--only NAME` reruns one section and replaces it in this page.
"""


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
        return out + (" (with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _table(runs: list[Measurement]) -> list[str]:
    keys = list(dict.fromkeys(k for m in runs for k in m.config))
    lines = ["| experiment | " + " | ".join(keys) + " | measured | reference | tolerance | result | details |",
             "|" + " --- |" * (len(keys) + 6)]
    for m in runs:
        config = " | ".join(str(m.config.get(k, "")) for k in keys)
        details = ", ".join(f"{k} {v}" for k, v in m.details.items())
        lines.append(f"| {m.experiment} | {config} | {m.value:.3f} | {m.reference:g} | ±{m.tolerance:g} | "
                     f"{'pass' if m.passed else '**fail**'} | {details} |")
    return lines


def _section_text(section, runs, data, images: Path, started: float, commit: str, command: str,
                  partial: bool) -> list[str]:
    lines = [f"## {section.title}", "", section.law, ""]
    if partial:
        lines += [f"(This section: commit `{commit}`, {datetime.date.today().isoformat()}, `{command}`.)", ""]
    lines += [*_table(runs), "", f"({time.time() - started:.0f} s.)", ""]
    for plot in section.plots:
        name = f"{section.name}_{plot.__name__.removeprefix('plot_')}.png"
        caption = plot(runs, data, images / name)
        lines += [f"![{caption}](images/validation/{name})", "", f"*{caption}*", ""]
    return lines


def _replace_section(page: str, title: str, text: str) -> str:
    """``page`` with its section ``## title`` (up to the next ``## `` heading) replaced by
    ``text``, or ``text`` appended."""
    head = f"## {title}\n"
    start = page.find(head)
    if start < 0:
        return page.rstrip("\n") + "\n\n" + text
    end = page.find("\n## ", start + len(head))
    return page[:start] + text + (page[end + 1:] if end >= 0 else "")


def write_report(sections, grid: Grid, out: Path, images: Path, folder: Path, command: str = COMMAND,
                 partial: bool = False) -> Path:
    """Run ``sections`` and write the page; ``partial`` (the command's --only): replace just
    those sections of the page there is, each with its own commit and command."""
    images.mkdir(parents=True, exist_ok=True)
    commit = _commit()
    lines = ["# Validation", "",
             "The solver against laboratory laws, each experiment a scene, a measurement, a reference and a",
             "tolerance (`simcore/commands/validation/experiments.py`, `walls.py`); the tests call the same",
             "functions at small sizes (tests/solver/phases/test_granular.py, test_silo.py,",
             f"tests/solver/test_walls.py). Regenerate this page with `{COMMAND}` (`pip install -e .[validation]`",
             "for matplotlib).", "",
             f"Made at commit `{commit}` on {datetime.date.today().isoformat()}, Taichi's CPU backend, "
             f"{os.cpu_count()} cores, with `{command}`.", "", ABOUT]
    page = out.read_text() if partial and out.exists() else None
    for section in sections:
        start = time.time()
        runs, data = section.run(folder / section.name, grid)
        text = _section_text(section, runs, data, images, start, commit, command, page is not None)
        if page is not None:
            page = _replace_section(page, section.title, "\n".join(text))
        else:
            lines += text
        print(f"{section.name}: {sum(m.passed for m in runs)} of {len(runs)} pass", flush=True)
    out.write_text(page if page is not None else "\n".join(lines))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog=COMMAND, description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", choices=[s.name for s in SECTIONS],
                        help="run only these sections, replacing them in the page there is")
    parser.add_argument("--angles", nargs="*", type=float, help=f"friction angles (default {REPOSE_ANGLES})")
    parser.add_argument("--openings", nargs="*", type=int, help=f"silo openings, cells (default {SILO_OPENINGS})")
    parser.add_argument("--wall-resolutions", nargs="*", type=int,
                        help=f"the walls' resolutions, cells (default {WALL_RESOLUTIONS})")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "validation.md")
    args = parser.parse_args(argv)
    grid = Grid(tuple(args.angles or REPOSE_ANGLES), openings=tuple(args.openings or SILO_OPENINGS),
                wall_resolutions=tuple(args.wall_resolutions or WALL_RESOLUTIONS))
    command = " ".join([COMMAND, *(argv if argv is not None else sys.argv[1:])])
    init_taichi("cpu")
    sections = [s for s in SECTIONS if not args.only or s.name in args.only]
    with tempfile.TemporaryDirectory() as folder:
        write_report(sections, grid, args.out, args.out.parent / "images" / "validation", Path(folder), command,
                     partial=bool(args.only))
    return 0
