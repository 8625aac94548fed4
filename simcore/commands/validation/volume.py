"""Volume experiments: does poured, piled and splashing material keep the volume its mass implies?

Each bakes a scene in memory and measures, against the rest volume ``mass / density`` of the
material in it:

- the particles per occupied cell (their 95th percentile against the seeded count);
- the volume the material takes: the enclosed volume of the surface mesh the bake writes for
  a liquid (simcore/solver/surface.py through commands.mesh.frame_mesh), and the same mesh
  built over the grains for a granular material (its occupied volume);
- for the dam break, the surge front (the 99.9th percentile of x) frame by frame.

The tests (tests/solver/test_density.py) run them at small sizes; the validation report
(report.py, docs/validation.md "Volume") at the issue's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simcore.scene import load_scene
from simcore.solver.simulation import Simulation
from simcore.solver.state import GRANULAR, LIQUID

# Sand or water from a tap: a 10 x 10 cm inflow 40 cm above the floor of a 0.6 m box, open for
# POUR_SECONDS, then left to settle for SETTLE_SECONDS (issue 21's "as a new user would").
TAP = """
[scene]
name = "tap_{kind}"
fps = 24
frames = {frames}

[domain]
min = [0.0, 0.0, 0.0]
max = [0.6, 0.6, 0.6]
resolution = {resolution}
wall_friction = 0.3

[materials.m]
kind = "{kind}"
density = {density}

[[emitters]]
material = "m"
shape = "box"
min = [0.25, 0.25, 0.40]
max = [0.35, 0.35, 0.46]
velocity = [0.0, 0.0, -1.0]
start_frame = 1
end_frame = {pour_frames}
"""
POUR_SECONDS = 1.0
SETTLE_SECONDS = 1.0
DENSITY = {"granular": 1600.0, "liquid": 1000.0}
CROWDING_TOLERANCE = 2.0  # the 95th percentile of particles per occupied cell, in seeded counts
GRANULAR_VOLUME_TOLERANCE = 0.10  # relative, the targets
LIQUID_VOLUME_TOLERANCE = 0.05


@dataclass
class VolumeRun:
    """One bake's volume measurements, frame by frame (``frames``: the frame numbers)."""

    name: str
    dx: float
    seeded: int  # particles per cell at seeding
    frames: list = field(default_factory=list)
    rest_volume: list = field(default_factory=list)  # m^3: mass / density of the measured phase
    volume: list = field(default_factory=list)  # m^3: the surface mesh's enclosed volume
    crowding: list = field(default_factory=list)  # the 95th percentile of particles per occupied cell
    most: list = field(default_factory=list)  # the most particles in one cell
    front: list = field(default_factory=list)  # m: the 99.9th percentile of x
    front_frames: list = field(default_factory=list)  # the frames of ``fronts`` (bake_measured's front_every)
    fronts: list = field(default_factory=list)  # m: the 99.9th percentile of x, without a mesh
    seconds: float = 0.0  # of wall time

    @property
    def volume_error(self) -> np.ndarray:
        """Relative error of the mesh volume against the rest volume, per frame."""
        return np.asarray(self.volume) / np.maximum(np.asarray(self.rest_volume), 1e-30) - 1.0

    def summary(self) -> dict:
        err = self.volume_error
        return {"crowding_p95": float(self.crowding[-1]) if self.crowding else 0.0,
                "most": int(self.most[-1]) if self.most else 0,
                "volume_error_end": float(err[-1]) if len(err) else 0.0,
                "volume_error_worst": float(err[np.argmax(np.abs(err))]) if len(err) else 0.0,
                "seconds": round(self.seconds, 1)}


def occupancy(position: np.ndarray, origin, dx: float) -> np.ndarray:
    """The particle count of every cell that holds at least one particle."""
    cells = np.floor((position - np.asarray(origin)) / dx).astype(np.int64)
    _, counts = np.unique(cells, axis=0, return_counts=True)
    return counts


def phase_volume(sim: Simulation, arrays: dict, phase: int) -> float:
    """The enclosed volume (m^3) of the surface mesh of the particles of ``phase``, built as the
    bake builds the liquid's (commands.mesh.frame_mesh: its radius, refinement, solid clipping)."""
    from simcore.commands.mesh import frame_mesh

    as_liquid = dict(arrays, phase=np.where(np.asarray(arrays["phase"]) == phase, LIQUID, 255))
    return frame_mesh(as_liquid, sim.scene, sim.state.grid.solid_phi.to_numpy(), sim.scene.surface).volume()


def measure(sim: Simulation, run: VolumeRun, phase: int, densities: np.ndarray) -> None:
    """Append the current frame's measurements of ``phase`` to ``run``."""
    a = sim.particle_arrays()
    mine = np.asarray(a["phase"]) == phase
    run.frames.append(sim.frame)
    material = sim.state.particles.to_numpy()["material"][mine]
    run.rest_volume.append(float(np.sum(a["mass"][mine].astype(np.float64) / densities[material])))
    run.volume.append(phase_volume(sim, a, phase) if mine.any() else 0.0)
    counts = occupancy(a["position"][mine], sim.scene.domain.min, sim.dx) if mine.any() else np.zeros(1)
    run.crowding.append(float(np.percentile(counts, 95)))
    run.most.append(int(counts.max()))
    run.front.append(float(np.percentile(a["position"][mine, 0], 99.9)) if mine.any() else 0.0)


def bake_measured(path: Path, phase: int, every: int = 1, frames: int | None = None, scale: float = 1.0,
                  last: bool = True, front_every: int | None = None) -> VolumeRun:
    """Bake the scene file ``path`` in memory (at ``scale``, ``frames`` of it or all) and measure
    ``phase`` every ``every`` frames (and at the last frame when ``last``), and its front alone
    every ``front_every`` frames."""
    import time

    scene = load_scene(path, scale=scale) if scale != 1.0 else load_scene(path)
    sim = Simulation(scene)
    frames = scene.info.frames if frames is None else frames
    densities = np.array([m.density for m in scene.materials.values()], np.float64)
    seeded = max(m.particles_per_cell for m in scene.materials.values())
    run = VolumeRun(scene.info.name, sim.dx, seeded)
    start = time.perf_counter()
    for f in range(1, frames):
        sim.advance_frame()
        if f % every == 0 or (last and f == frames - 1):
            measure(sim, run, phase, densities)
        if front_every and f % front_every == 0:
            a = sim.particle_arrays()
            x = a["position"][np.asarray(a["phase"]) == phase, 0]
            run.front_frames.append(sim.frame)
            run.fronts.append(float(np.percentile(x, 99.9)) if len(x) else 0.0)
    run.seconds = time.perf_counter() - start
    return run


def tap_scene(kind: str, resolution: int = 32, correction: float | None = None) -> str:
    pour = round(POUR_SECONDS * 24)
    text = TAP.format(kind=kind, frames=1 + pour + round(SETTLE_SECONDS * 24), resolution=resolution,
                      density=DENSITY[kind], pour_frames=pour)
    return text if correction is None else with_correction(text, correction)


def tap(folder: Path, kind: str, resolution: int = 32, correction: float | None = None) -> VolumeRun:
    """Sand (``kind`` "granular") or water ("liquid") poured from a tap and left to settle; measured
    at the end. ``correction`` sets both strengths (None: the scene's defaults, grains off)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"tap_{kind}_{resolution}.toml"
    path.write_text(tap_scene(kind, resolution, correction))
    phase = GRANULAR if kind == "granular" else LIQUID
    return bake_measured(path, phase, every=6)


def with_correction(text: str, correction: float) -> str:
    """A scene file's ``text`` with ``solver.density_correction`` and
    ``granular_density_correction`` set to ``correction``."""
    keys = f"density_correction = {correction}\ngranular_density_correction = {correction}"
    if "[solver]" in text:
        return text.replace("[solver]", f"[solver]\n{keys}", 1)
    return text.replace("[materials.", f"[solver]\n{keys}\n\n[materials.", 1)


def shipped(scenes: Path, name: str, folder: Path | None, correction: float | None) -> Path:
    """scenes/NAME.toml, or a copy of it in ``folder`` with the correction set."""
    path = scenes / f"{name}.toml"
    if correction is None:
        return path
    folder.mkdir(parents=True, exist_ok=True)
    copy = folder / f"{name}_{correction:g}.toml"
    copy.write_text(with_correction(path.read_text(), correction))
    return copy


def dam_break(scenes: Path, every: int = 4, frames: int | None = None, front_every: int | None = 1,
              folder: Path | None = None, correction: float | None = None) -> VolumeRun:
    """The shipped dam break (scenes/dam_break.toml; with ``correction``, a copy in ``folder``
    with it): mesh volume and surge front."""
    return bake_measured(shipped(scenes, "dam_break", folder, correction), LIQUID, every=every, frames=frames,
                         front_every=front_every)


def concrete(scenes: Path, scale: float = 0.5, frames: int = 48, folder: Path | None = None,
             correction: float | None = None) -> VolumeRun:
    """The concrete pool (scenes/concrete.toml at its cpu_scale) to the end of its pour (frame
    48): the liquid concrete's mesh volume."""
    return bake_measured(shipped(scenes, "concrete", folder, correction), LIQUID, every=12, frames=frames,
                         scale=scale)


