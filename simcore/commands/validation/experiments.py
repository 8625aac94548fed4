"""Experiments against laboratory laws: each a scene, a measurement, a reference and a tolerance.

An experiment is a function ``(folder, **config) -> Measurement``: it writes its scene into
``folder``, bakes it in memory, measures one number and compares it with the law. The tests
(tests/solver/phases/test_granular.py, test_silo.py) call them at small sizes, the report
(``report.py``) over the full grid. docs/validation.md lists them and how to add one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simcore.scene import load_scene
from simcore.solver.simulation import Simulation


@dataclass(frozen=True)
class Measurement:
    """One run of an experiment: what was measured against what the law says."""

    experiment: str
    config: dict
    value: float
    reference: float
    tolerance: float  # |value - reference| allowed
    details: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return bool(abs(self.value - self.reference) <= self.tolerance)

    def __str__(self) -> str:
        config = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.config.items())
        return (f"{self.experiment}({config}): {self.value:.3f} against {self.reference:.3f} "
                f"+- {self.tolerance:g} ({'pass' if self.passed else 'FAIL'}) {self.details}")


def bake(folder: Path, text: str, name: str) -> Simulation:
    """A simulation of the scene ``text``, written to ``folder/name.toml``."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.toml"
    path.write_text(text)
    return Simulation(load_scene(path))


def run(sim: Simulation, frames: int) -> dict:
    for _ in range(frames):
        sim.advance_frame()
    return sim.particle_arrays()


# -- the angle of repose ------------------------------------------------------------------------
# A quasi-2-D pour: a slab an eighth of a meter thick between frictionless side walls, a rough
# floor, and sand fed gently just above the top of the growing heap, so that the heap's slope is
# set by avalanches on its flanks, not by the impact of a fast stream. The amount poured grows
# with tan(Phi), so that the heap's foot lies REPOSE_FOOT from its centre whatever the angle.
POUR = """
[scene]
name = "pour"
fps = {fps}
frames = {frames}

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 0.125, 0.5625]
resolution = {resolution}
wall_friction = 0.0

[solver]
cfl = {cfl}

[materials.sand]
kind = "granular"
density = 1600.0
friction_angle = {phi}

[[emitters]]
material = "sand"
shape = "box"
min = [0.45, 0.0, {spout}]
max = [0.55, 0.125, {spout_top}]
velocity = [0.0, 0.0, -{speed}]
end_frame = {pour_frames}

[[colliders]]
shape = "box"
min = [-1.0, -1.0, -1.0]
max = [2.0, 2.0, {floor}]
friction = 0.6
"""
FLOOR = 0.03  # m, the floor's top
REPOSE_FOOT = 0.36  # m from the heap's centre to its foot
SPOUT_GAP = 0.06  # m between the heap's top and the spout
SPOUT_SPEED = 0.5  # m/s; the spout is 0.1 m wide: 0.05 m^2/s of the slab's cross-section
FPS = 24
SETTLE_FRAMES = 24
REPOSE_TOLERANCE = 3.0  # degrees, the target


def pour_scene(phi: float, resolution: int = 64, cfl: float = 2.0) -> tuple[str, int]:
    """The pour's scene for friction angle ``phi`` (degrees) and its frames (pour, then 1 s to settle)."""
    slope = math.tan(math.radians(phi))
    height = REPOSE_FOOT * slope  # of the heap to be poured
    pour_frames = round(REPOSE_FOOT ** 2 * slope / (0.1 * SPOUT_SPEED) * FPS)  # its area / the spout's flux
    spout = FLOOR + height + SPOUT_GAP
    frames = pour_frames + SETTLE_FRAMES
    return POUR.format(fps=FPS, frames=frames, resolution=resolution, cfl=cfl, phi=phi, spout=round(spout, 4),
                       spout_top=round(spout + 0.05, 4), speed=SPOUT_SPEED, pour_frames=pour_frames,
                       floor=FLOOR), frames


def heap_slope(position: np.ndarray, dx: float, min_columns: int = 3) -> tuple[float, float]:
    """The slope angles (degrees) of the heap's two flanks: the surface height of each
    column of cells (the 98th percentile of its particles' heights) fitted by a line
    between a quarter and three quarters of the heap's height, over at least ``min_columns``
    columns a flank (else ValueError)."""
    x, z = position[:, 0], position[:, 2]
    columns = np.floor(x / dx).astype(int)
    centres = (np.arange(columns.max() + 1) + 0.5) * dx
    height = np.full(len(centres), FLOOR)
    for c in np.unique(columns):
        height[c] = np.percentile(z[columns == c], 98)
    top = height.max()
    peak = centres[np.argmax(height)]
    band = (height > FLOOR + 0.25 * (top - FLOOR)) & (height < FLOOR + 0.75 * (top - FLOOR))
    angles = []
    for flank in (centres < peak, centres > peak):
        chosen = flank & band
        if chosen.sum() < min_columns:
            raise ValueError(f"the heap's flank is too short to measure ({chosen.sum()} columns)")
        slope = np.polyfit(centres[chosen], height[chosen], 1)[0]
        angles.append(float(np.degrees(np.arctan(abs(slope)))))
    return angles[0], angles[1]


def poured_heap(folder: Path, phi: float, resolution: int = 64, cfl: float = 2.0) -> Simulation:
    """The settled heap of ``pour_scene`` (its Simulation, to be measured or run on)."""
    text, frames = pour_scene(phi, resolution, cfl)
    sim = bake(folder, text, f"pour_{phi:g}_{resolution}_{cfl:g}")
    run(sim, frames - 1)
    return sim


def repose_angle(sim: Simulation, phi: float, resolution: int, cfl: float) -> Measurement:
    """A heap's angle of repose (the mean of its flanks) against its friction angle, +- 3 degrees."""
    a = sim.particle_arrays()
    left, right = heap_slope(a["position"], sim.dx)
    still = float(np.median(np.linalg.norm(a["velocity"], axis=1)))
    return Measurement("repose", {"phi": phi, "resolution": resolution, "cfl": cfl}, (left + right) / 2, phi,
                       REPOSE_TOLERANCE, {"left": round(left, 2), "right": round(right, 2),
                                          "median_speed": round(still, 4)})


def repose(folder: Path, phi: float, resolution: int = 64, cfl: float = 2.0) -> Measurement:
    """Pour a heap of friction angle ``phi`` and measure its angle of repose."""
    return repose_angle(poured_heap(folder, phi, resolution, cfl), phi, resolution, cfl)


# -- the silo (Beverloo) ------------------------------------------------------------------------
# A square silo with a square opening of D cells in the middle of its floor plate, simulated as
# one quarter: the opening's corner sits in the corner of the domain, whose frictionless walls
# are its planes of mirror symmetry (a quarter of the cells for the same opening). The bin is
# 1.25 D wide (its full width 2.5 D: Beverloo's law holds beyond about 2 D), filled 2.5 D deep (water 5 D),
# and drains into a pit deep enough to hold what leaves it until the fill is down to 1.5 D (water:
# all of it).
SILO = """
[scene]
name = "silo"
fps = {fps}
frames = {frames}

[domain]
min = [0.0, 0.0, 0.0]
max = [{width}, {width}, {top}]
resolution = {resolution}
wall_friction = 0.0

[solver]
cfl = {cfl}

[materials.fill]
kind = "{kind}"
density = 1600.0
{friction}

[[emitters]]
material = "fill"
shape = "box"
min = [0.0, 0.0, {plate_top}]
max = [{width}, {width}, {fill_top}]

[[colliders]]
shape = "box"
min = [{half}, -1.0, {plate}]
max = [2.0, 2.0, {plate_top}]
friction = 0.5

[[colliders]]
shape = "box"
min = [-1.0, {half}, {plate}]
max = [{half}, 2.0, {plate_top}]
friction = 0.5
"""
SILO_DX = 0.01  # m: the law is in cells, the size only sets the time scale
SILO_FPS = 48
SILO_FILL = 2.5  # the fill's starting depth, in openings
WATER_FILL = 5.0  # deeper: water takes longer to reach its steady outflow than sand
SILO_STEADY = 1.5  # the law holds while the fill is deeper than this, in openings
BEVERLOO_EXPONENT = 2.5
BEVERLOO_TOLERANCE = 0.3  # the target, on the fitted exponent
HEIGHT_TOLERANCE = 0.10  # relative change of the rate over the fill's height, the target
TORRICELLI_EXPONENT = 0.5


@dataclass(frozen=True)
class Discharge:
    """A silo's drain: the time of each frame, the mass above the plate and the fill's depth."""

    opening: int  # cells
    kind: str
    dx: float
    time: np.ndarray
    mass: np.ndarray  # kg above the plate, of the whole (four-quarter) silo
    depth: np.ndarray  # m, the fill's mean depth above the plate

    def rate(self, deeper_than: float | None = None, shallower_than: float | None = None,
             after: float = 0.0) -> float:
        """The discharge rate (kg/s, the whole silo) fitted over the frames whose fill lies in the band."""
        chosen = self.time >= after
        if deeper_than is not None:
            chosen &= self.depth > deeper_than
        if shallower_than is not None:
            chosen &= self.depth <= shallower_than
        if chosen.sum() < 3:
            raise ValueError(f"too few frames ({chosen.sum()}) in the fill's band to fit a rate")
        return float(-np.polyfit(self.time[chosen], self.mass[chosen], 1)[0])


def silo_scene(opening: int, kind: str = "granular", cfl: float = 2.0) -> tuple[str, float, float]:
    """The quarter silo's scene for an opening of ``opening`` cells (full width), its duration (s)
    and the height of its plate's top (m)."""
    dx = SILO_DX
    half = opening / 2  # the quarter opening, in cells
    width = math.ceil(1.25 * opening)
    fill = WATER_FILL if kind == "liquid" else SILO_FILL
    drained = fill if kind == "liquid" else fill - SILO_STEADY  # water drains to the end
    pit = math.ceil(drained * opening) + 4
    plate = pit
    plate_top = plate + 2
    fill_top = plate_top + math.ceil(fill * opening)
    top = fill_top + 2
    # Beverloo, W = 0.58 rho sqrt(g) D^2.5, drains the band in this time; water faster
    duration = 1.2 * drained * opening * width ** 2 * 4 / (0.58 * math.sqrt(9.81 / dx)
                                                                            * opening ** 2.5)
    friction = 'friction_angle = 30.0' if kind == "granular" else ""
    frames = max(4, math.ceil(duration * SILO_FPS))
    text = SILO.format(fps=SILO_FPS, frames=frames, width=width * dx, top=round(top * dx, 6), resolution=top,
                       cfl=cfl, kind=kind, friction=friction, plate=round(plate * dx, 6),
                       plate_top=round(plate_top * dx, 6), fill_top=round(fill_top * dx, 6),
                       half=round(half * dx, 6))
    return text, frames / SILO_FPS, plate_top * dx


def discharge(folder: Path, opening: int, kind: str = "granular", cfl: float = 2.0,
              duration: float | None = None) -> Discharge:
    """Drain the quarter silo and record, every frame, the mass above its plate and its fill's depth."""
    text, planned, plate_top = silo_scene(opening, kind, cfl)
    sim = bake(folder, text, f"silo_{kind}_{opening}_{cfl:g}")
    frames = math.ceil((duration or planned) * SILO_FPS)
    area = 4 * (sim.scene.domain.max[0] - sim.scene.domain.min[0]) ** 2
    times, masses, depths = [], [], []
    for frame in range(frames + 1):
        a = sim.particle_arrays() if frame == 0 else run(sim, 1)
        above = a["position"][:, 2] > plate_top
        mass = 4 * float(a["mass"][above].astype(np.float64).sum())
        times.append(frame / SILO_FPS)
        masses.append(mass)
        depths.append(mass / (1600.0 * area))
    return Discharge(opening, kind, sim.dx, np.array(times), np.array(masses), np.array(depths))



SILO_START = 0.1  # s: the flow's start-up, left out of the fits
PLATE = 2  # cells: the plate's thickness (the head over the opening's exit is the fill's depth plus it)


def steady_rate(drain: Discharge) -> Measurement:
    """Beverloo: the rate does not depend on the fill's height while it is above 1.5 D. The rate in
    the upper half of that band against the lower half: their relative difference, within 10 %."""
    low = SILO_STEADY * drain.opening * drain.dx
    high = drain.depth[drain.time >= SILO_START].max()
    middle = 0.5 * (low + high)
    upper = drain.rate(deeper_than=middle, after=SILO_START)
    lower = drain.rate(deeper_than=low, shallower_than=middle, after=SILO_START)
    change = (upper - lower) / (0.5 * (upper + lower))
    return Measurement("silo_height", {"opening": drain.opening, "kind": drain.kind}, change, 0.0,
                       HEIGHT_TOLERANCE, {"upper_rate": round(upper, 4), "lower_rate": round(lower, 4)})


def beverloo(drains: list[Discharge]) -> Measurement:
    """Beverloo: the rate grows as D^2.5; the exponent fitted to the rates over the band, +- 0.3."""
    openings = np.array([d.opening for d in drains], float)
    rates = np.array([d.rate(deeper_than=SILO_STEADY * d.opening * d.dx, after=SILO_START) for d in drains])
    exponent = float(np.polyfit(np.log(openings), np.log(rates), 1)[0])
    return Measurement("beverloo", {"openings": tuple(int(o) for o in openings)}, exponent, BEVERLOO_EXPONENT,
                       BEVERLOO_TOLERANCE, {"rates": tuple(round(float(r), 4) for r in rates)})


def head_and_rate(drain: Discharge, deeper_than: float = SILO_STEADY, frames: int = 3) -> tuple[np.ndarray, ...]:
    """The head over the opening's exit (m) and the rate (kg/s), by centred differences over ``frames``,
    while the fill is deeper than ``deeper_than`` openings."""
    t, m = drain.time, drain.mass
    rate = (m[:-2 * frames] - m[2 * frames:]) / (t[2 * frames:] - t[:-2 * frames])
    head = drain.depth[frames:-frames] + PLATE * drain.dx
    depth = drain.depth[frames:-frames]
    chosen = (t[frames:-frames] >= SILO_START) & (depth > deeper_than * drain.opening * drain.dx) & (rate > 0)
    return head[chosen], rate[chosen]


def torricelli(drain: Discharge) -> Measurement:
    """The control: water drains as sqrt(H) (Torricelli); the exponent of the rate against the head,
    fitted while the water is deeper than 1.5 D (the sand's band; Torricelli wants H >> D), +- 0.1
    (our tolerance: the issue states none)."""
    head, rate = head_and_rate(drain)
    exponent = float(np.polyfit(np.log(head), np.log(rate), 1)[0])
    return Measurement("torricelli", {"opening": drain.opening, "kind": drain.kind}, exponent, TORRICELLI_EXPONENT,
                       0.1, {"samples": int(len(head))})
