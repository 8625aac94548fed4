"""Walls and friction against mechanics: material leaving a wall, Coulomb sliding, an incline.

Each experiment is a function ``(folder, **config) -> Measurement`` like those of
experiments.py: tests/solver/test_walls.py runs them at 16 cells, the report
(``report.py``'s *Walls and friction*) at 16 and 64. The scenes are a box 1 m long, 1/4 m
deep, with frictionless domain walls and, where friction is asked for, a floor collider one
sixteenth of a metre thick with its own μ (so that only the floor rubs: the side walls,
which the slab spans, are frictionless).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from simcore.commands.validation.experiments import Measurement, bake

G = 9.81
FLOOR = 0.0625  # m, the floor collider's top
DEPTH = 0.25  # m, the box across (y): the slabs span it
SLAB_LENGTH = 0.25  # m along x
FPS = 96

SCENE = """
[scene]
name = "{name}"
fps = {fps}
frames = {frames}
gravity = [{gx}, 0.0, {gz}]

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, {depth}, 0.75]
resolution = {resolution}
wall_friction = 0.0

[materials.stuff]
kind = "{kind}"
density = {density}
{angle}
{cohesion}

[[emitters]]
material = "stuff"
shape = "box"
min = [{x0}, 0.0, {z0}]
max = [{x1}, {depth}, {z1}]
velocity = [{v0}, 0.0, 0.0]
{floor}"""

FLOOR_COLLIDER = """
[[colliders]]
shape = "box"
min = [-1.0, -1.0, -1.0]
max = [2.0, 2.0, {floor}]
friction = {mu}
"""

# -- release -------------------------------------------------------------------------------------
RELEASE_TIME = 0.1  # s
RELEASE_FRACTION = 0.98  # of the starting speed kept, the target
RELEASE_CASES = ("slab", "water", "sand")  # sand on a frictionless floor; water and sand in zero gravity


def slab_scene(name: str, resolution: int, thickness: int, *, kind: str = "granular", x0: float = 0.0,
               v0: float = 1.0, mu: float | None = None, gravity: tuple[float, float] = (0.0, -G),
               frames: int = FPS, floor: bool = True, friction_angle: float = 40.0, cohesion: float = 0.0) -> str:
    """A slab ``thickness`` cells thick and SLAB_LENGTH long, spanning the box across, starting
    at x = ``x0`` with speed ``v0`` along x, on the floor collider of friction ``mu`` (none:
    no floor, the slab floats half way up)."""
    dx = 1.0 / resolution
    z0 = FLOOR if floor else 0.375 - 0.5 * thickness * dx
    return SCENE.format(
        name=name, fps=FPS, frames=frames, gx=gravity[0], gz=gravity[1], depth=DEPTH, resolution=resolution,
        kind=kind, density=1600.0 if kind == "granular" else 1000.0,
        angle=f"friction_angle = {friction_angle}" if kind == "granular" else "",
        cohesion=f"cohesion = {cohesion}" if cohesion else "",
        x0=x0, x1=x0 + SLAB_LENGTH, z0=z0, z1=z0 + thickness * dx, v0=v0,
        floor=FLOOR_COLLIDER.format(floor=FLOOR, mu=mu if mu is not None else 0.0) if floor else "")


def mean_velocity(sim) -> np.ndarray:
    a = sim.particle_arrays()
    return a["velocity"].mean(axis=0)


def release(folder: Path, case: str, resolution: int = 16) -> Measurement:
    """A block touching the x = 0 wall, moving away from it at 1 m/s with μ = 0 everywhere:
    ``slab``, a 2-cell slab of sand on a frictionless floor under gravity; ``water`` and
    ``sand``, a 4-cell block in zero gravity. After 0.1 s (the first frame at or past it) its
    mean speed is >= 98 % of that (nothing holds it back: the wall must not pull); the
    details give the slowest and fastest frame on the way."""
    if case not in RELEASE_CASES:
        raise ValueError(f"release: case {case!r} not one of {RELEASE_CASES}")
    slab = case == "slab"
    frames = math.ceil(RELEASE_TIME * FPS - 1e-9)
    text = slab_scene(f"release_{case}_{resolution}", resolution, 2 if slab else 4,
                      kind="liquid" if case == "water" else "granular", mu=0.0,
                      gravity=(0.0, -G) if slab else (0.0, 0.0), floor=slab, frames=frames)
    sim = bake(folder, text, f"release_{case}_{resolution}")
    speeds = []
    for _ in range(frames):
        sim.advance_frame()
        speeds.append(float(mean_velocity(sim)[0]))
    return Measurement("release", {"case": case, "resolution": resolution}, speeds[-1], 1.0,
                       1.0 - RELEASE_FRACTION, {"at_s": round(sim.state.time, 4), "slowest": round(min(speeds), 4),
                                                "fastest": round(max(speeds), 4)})


# The sliding and inclined slabs are cohesive enough to stay one rigid body (Eq. 10: c / rho above
# g dx at 16 cells), so that what they measure is the wall's friction alone: a cohesionless slab's
# ends slump as any vertical face of dry sand does, and the slump, not the floor, sets how far its
# grains move.
SLAB_COHESION = 2000.0  # Pa

# -- sliding -------------------------------------------------------------------------------------
SLIDE_TOLERANCE = 0.15  # relative, on the stopping distance (the target)
SLIDE_MUS = (0.1, 0.3, 0.6)
SLIDE_THICKNESSES = (2, 4, 8)  # cells


def stopping_distance(v0: float, mu: float, g: float = G) -> float:
    """Coulomb friction decelerates a body sliding on a floor at mu g: it stops after v0^2 / (2 mu g)."""
    return v0 * v0 / (2.0 * mu * g)


def sliding(folder: Path, mu: float, thickness: int, resolution: int = 16, v0: float = 1.0) -> Measurement:
    """A slab sliding at v0 on a floor of friction mu: the distance its centre of mass travels
    before it stops, against v0^2 / (2 mu g), within 15 %."""
    dx = 1.0 / resolution
    reference = stopping_distance(v0, mu)
    stop_time = v0 / (mu * G)
    frames = math.ceil(2.0 * stop_time * FPS) + 2
    name = f"slide_{mu:g}_{thickness}_{resolution}"
    sim = bake(folder, slab_scene(name, resolution, thickness, x0=dx, v0=v0, mu=mu, frames=frames,
                                     cohesion=SLAB_COHESION), name)
    x_start = float(sim.particle_arrays()["position"][:, 0].mean())
    trace = []
    for _ in range(frames):
        sim.advance_frame()
        a = sim.particle_arrays()
        x, v = float(a["position"][:, 0].mean()), float(a["velocity"][:, 0].mean())
        trace.append((sim.state.time, x - x_start, v))
        if abs(trace[-1][2]) < 1e-3 and sim.state.time > 0.5 * stop_time:
            break
    time, distance, speed = np.array(trace).T
    config = {"mu": mu, "thickness": thickness, "resolution": resolution}
    return Measurement("sliding", config, float(distance[-1]), reference, SLIDE_TOLERANCE * reference,
                       {"stopped_at_s": round(float(time[-1]), 3), "speed": round(float(speed[-1]), 4),
                        "trace": trace})


# -- incline -------------------------------------------------------------------------------------
INCLINE_MU = 0.5
HELD_ANGLE, SLIDING_ANGLE = 20.0, 35.0
HELD_CELLS = 0.1  # the most a held slab may move in 1 s, in cells
ACCELERATION_TOLERANCE = 0.15  # relative (the target)


def incline_acceleration(theta: float, mu: float, g: float = G) -> float:
    """A block on a slope theta with Coulomb friction mu: g (sin theta - mu cos theta) where positive."""
    t = math.radians(theta)
    return max(0.0, g * (math.sin(t) - mu * math.cos(t)))


def incline(folder: Path, theta: float, resolution: int = 16, mu: float = INCLINE_MU,
            thickness: int = 2) -> Measurement:
    """A slab at rest on a floor of friction mu, with gravity tilted by theta (the floor a slope).
    Below the friction angle (tan theta <= mu) it stays put: the most any grain moves in 1 s,
    in cells, against 0 within HELD_CELLS. Above it, it accelerates down the slope at
    g (sin theta - mu cos theta), within 15 % (the slope of its mean speed over time, fitted
    from 0.1 s to 0.5 s)."""
    t = math.radians(theta)
    held = math.tan(t) <= mu
    frames = FPS if held else FPS // 2
    name = f"incline_{theta:g}_{resolution}"
    dx = 1.0 / resolution
    gravity = (G * math.sin(t), -G * math.cos(t))
    text = slab_scene(name, resolution, thickness, x0=dx, v0=0.0, mu=mu, gravity=gravity, frames=frames,
                      cohesion=SLAB_COHESION)
    sim = bake(folder, text, name)
    start = sim.particle_arrays()["position"]
    trace = []
    for _ in range(frames):
        sim.advance_frame()
        a = sim.particle_arrays()
        trace.append((sim.state.time, float(a["velocity"][:, 0].mean())))
    config = {"theta": theta, "mu": mu, "resolution": resolution}
    if held:
        moved = float(np.linalg.norm(sim.particle_arrays()["position"] - start, axis=1).max() / sim.dx)
        return Measurement("incline", config, moved, 0.0, HELD_CELLS, {"trace": trace})
    time, speed = np.array(trace).T
    chosen = time >= 0.1 - 1e-9
    slope = float(np.polyfit(time[chosen], speed[chosen], 1)[0])
    reference = incline_acceleration(theta, mu)
    return Measurement("incline", config, slope, reference, ACCELERATION_TOLERANCE * reference, {"trace": trace})
