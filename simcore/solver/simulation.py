"""A simulation built from a scene: state, phases and the frame loop (the "Integrator").

``Simulation`` owns the device state and the phase objects that step.py calls; it knows
frames and emission, and hands plain numpy arrays to the cache writer and the checkpoint.
Taichi must be initialised (device.init_taichi) before one is built.
"""

import io
import time
from dataclasses import dataclass

import numpy as np
import taichi as ti

from simcore.scene import Scene
from simcore.solver import step, timestep
from simcore.solver.boundary import ColliderSet
from simcore.solver.density import DensityCorrection
from simcore.solver.emitters import (
    EmitterSource,
    append_particles,
    emission_mask,
    mark_occupied,
    particle_mass,
    particle_radius,
)
from simcore.solver.phases.air import AirForces
from simcore.solver.phases.dust import DustCloud
from simcore.solver.phases.granular import GranularSolver
from simcore.solver.phases.moisture import Moisture
from simcore.solver.phases.transitions import Transitions
from simcore.solver.pressure import PressureSolver
from simcore.solver.profiling import PhaseTimers
from simcore.solver.state import DUST, GRANULAR, LIQUID, MacGrid, Particles, State
from simcore.solver.transfer import Transfer

# 2: particles carry their material index; 3: the dust cloud; 4: complete (the particles'
# device order, the rigid groups and the second projection's warm start, the cloud's last
# transport speed and on flag, the moisture's last box); 5: the grains' displacement potential
# (the warm start of the density correction's second solve).
CHECKPOINT_VERSION = 5


class SimulationError(RuntimeError):
    """The simulation cannot go on (for instance it blew up); the message is one line."""


@dataclass
class FrameStats:
    frame: int
    time: float
    substeps: int = 0
    wall_seconds: float = 0.0
    pressure_iterations: int = 0
    pressure_iterations_max: int = 0
    max_speed: float = 0.0


class Simulation:
    def __init__(self, scene: Scene, frame_start: int = 1, max_speed_limit: float | None = None,
                 profile: bool = False):
        self.scene = scene
        self.timers = PhaseTimers(profile)
        self.frame_start = frame_start
        domain = scene.domain
        self.dx = domain.dx
        self.fps = scene.info.fps
        self.gravity = ti.math.vec3(*scene.info.gravity)
        self.gravity_norm = float(np.linalg.norm(scene.info.gravity))
        # A speed no physical scene reaches in this domain: 1000 domain lengths per second.
        self.max_speed_limit = max_speed_limit or 1000.0 * max(np.subtract(domain.max, domain.min))
        grid = MacGrid(domain.shape, domain.min, self.dx)
        order = list(scene.materials)
        self.emitters = [EmitterSource(i, e, scene.materials[e.material], order.index(e.material), domain.min,
                                       self.dx, domain.shape, self.fps) for i, e in enumerate(scene.emitters)]
        self.state = State(Particles(self._initial_capacity()), grid)
        self.colliders = ColliderSet(scene.colliders, grid, domain.wall_friction)
        self.transfer = Transfer(scene.solver.transfer, scene.solver.flip_blend)
        self.pressure = PressureSolver(domain.shape, scene.solver.pressure_tolerance)
        materials = list(scene.materials.values())
        solver = scene.solver
        self.density = (DensityCorrection(solver.density_correction if scene.can_be_liquid else 0.0,
                                          solver.granular_density_correction, materials, grid,
                                          only_grains=not scene.can_be_liquid)
                        if scene.corrects_density else None)
        deterministic = solver.deterministic
        self.granular = (GranularSolver(grid, materials, domain.wall_friction, scene.info.gravity, deterministic)
                         if any(m.kind == "granular" or m.viscous_liquid for m in materials) else None)
        self.air = AirForces(scene.forces, scene.materials, lambda m: particle_radius(m, self.dx))
        self.moisture = (Moisture(scene.moisture, materials, grid, deterministic) if scene.moisture.enabled
                         else None)
        self.cloud = DustCloud(grid, scene.dust, scene.info.gravity, deterministic) if scene.dust.enabled else None
        self.transitions = self._transitions(scene)
        self.frame = frame_start
        self.colliders.update(frame_start, frame_start, 0.0)
        self._emit_starting(frame_start, first=True)

    def _transitions(self, scene: Scene) -> Transitions | None:
        """The transitions, with the first granular material as the one the cloud condenses
        into (the cloud does not remember which material it came from)."""
        if not scene.transitions.enabled:
            return None
        index, material = next((i, m) for i, m in enumerate(scene.materials.values()) if m.kind == "granular")
        return Transitions(scene.transitions, self.state.grid, self.cloud, index,
                           particle_mass(material, self.dx), particle_radius(material, self.dx), material.density,
                           self.state.particles.capacity, seed=scene.info.seed,
                           deterministic=scene.solver.deterministic)

    # -- clock --------------------------------------------------------------------------
    def frame_at(self, t: float) -> float:
        return self.frame_start + t * self.fps

    def time_of(self, frame: int) -> float:
        return (frame - self.frame_start) / self.fps

    # -- emission -----------------------------------------------------------------------
    def _initial_capacity(self) -> int:
        """Room for one full seeding of every emitter's cells; inflows grow it as they run
        (ensure_capacity doubles it)."""
        return max(1024, sum(e.max_particles for e in self.emitters))

    def ensure_capacity(self, n: int) -> None:
        """Grow the particle arrays (doubling) to hold ``n``; a new Particles object."""
        old = self.state.particles
        if n <= old.capacity:
            return
        grown = Particles(max(n, 2 * old.capacity))
        grown.from_numpy(old.to_numpy())
        grown.next_id = old.next_id
        self._take_particles(grown)

    def _take_particles(self, particles: Particles) -> None:
        """New particle arrays (a growth, a checkpoint's capacity), and with them Eq. 16's
        neighbour table, a row per slot (Transitions.neighbour_table)."""
        self.state.particles = particles
        if self.transitions is not None:
            self.transitions.neighbour_table(particles.capacity)

    def _emit(self, source: EmitterSource, seed: tuple) -> None:
        """Fill the sub-cells of the source's shape that no particle occupies, each cell up
        to the seeding density."""
        points = source.candidates(seed, self.scene.info.seed)
        if len(points) == 0:
            return
        mask = np.zeros(len(points), dtype=np.int32)
        k, ppc = source.lattice.k, source.material.particles_per_cell
        mark_occupied(self.state.particles, source.occupied, source.held, source.sub_origin, source.sub_h, k)
        emission_mask(self.state.grid, points, mask, source.occupied, source.held, source.sub_origin, source.sub_h,
                      k, ppc)
        points = np.ascontiguousarray(points[mask == 1])
        if len(points) == 0:
            return
        p = self.state.particles
        self.ensure_capacity(p.n + len(points))
        p = self.state.particles
        append_particles(p, points, ti.math.vec3(*source.velocity), source.mass, source.radius, source.moisture,
                         source.phase, source.material_index, p.next_id)
        p.next_id += len(points)

    def _emit_starting(self, frame: int, first: bool = False) -> None:
        """Fill the emitters that start at ``frame``; the first frame also fills those that
        started earlier and are still due (a one-shot fill, or an inflow still running)."""
        for source in self.emitters:
            e = source.emitter
            due = e.start_frame == frame or (
                first and e.start_frame < frame and (not e.continuous or frame <= e.end_frame))
            if due:
                source.place(frame)
                self._emit(source, seed=(0, frame))

    def emit_inflow(self, frame: float) -> None:
        """Continuous emitters refill the free sub-cells of their shape, up to the seeding
        density in each cell."""
        for source in self.emitters:
            if source.emitter.continuous and source.active(frame):
                source.place(frame)
                self._emit(source, seed=(1, self.state.substep))
                source.constrain_velocity(self.state.particles)

    # -- the frame loop -----------------------------------------------------------------
    def max_speed(self) -> float:
        return float(timestep.max_speed(self.state.particles))

    def _check_stable(self, v: float) -> float:
        """``v`` (the largest particle speed) unless it is NaN or beyond any physical speed;
        then SimulationError naming the frame, what ran away and the likely causes."""
        if v < self.max_speed_limit:
            return v
        raise SimulationError(f"the simulation became unstable in frame {self.frame + 1} "
                              f"({self._runaway(v)}); likely cause: {'; or '.join(self._suspects())}")

    def _runaway(self, v: float) -> str:
        """Which particles ran away: how many, of which materials, NaN or too fast."""
        a = self.state.particles.to_numpy()
        finite = np.isfinite(a["x"]).all(axis=1) & np.isfinite(a["v"]).all(axis=1)
        speed = np.linalg.norm(np.where(finite[:, None], a["v"], 0.0), axis=1)
        bad = ~finite | (speed >= self.max_speed_limit)
        names = list(self.scene.materials)
        materials = sorted({names[i] for i in np.unique(a["material"][bad]) if i < len(names)})
        kind = "non-finite (NaN/inf)" if not finite.all() else f"faster than {self.max_speed_limit:g} m/s"
        return (f"max speed {v:.3g} m/s: {int(bad.sum())} of {len(bad)} particles of "
                f"{', '.join(map(repr, materials)) or 'no material'} are {kind}")

    def _suspects(self) -> list[str]:
        """The scene's settings that most often make a run blow up, most likely first."""
        solver, suspects = self.scene.solver, []
        for i, e in enumerate(self.scene.emitters):
            if np.linalg.norm(e.velocity) * 10 >= self.max_speed_limit:
                suspects.append(f"emitters[{i}].velocity ({np.linalg.norm(e.velocity):g} m/s)")
        for i, f in enumerate(self.scene.forces):
            fires = getattr(f, "frame", None)
            if fires is not None and self.frame <= fires <= self.frame + 1:
                suspects.append(f"forces[{i}].strength ({f.strength:g} m/s, fired in this frame)")
        suspects.append(f"the time step: lower solver.cfl (now {solver.cfl:g}) or raise "
                        f"solver.max_substeps (now {solver.max_substeps})")
        return suspects

    def initial_stats(self) -> FrameStats:
        """Statistics of the current state, for the first frame (no substeps taken)."""
        return FrameStats(frame=self.frame, time=self.state.time, max_speed=self.max_speed())

    def advance_frame(self) -> FrameStats:
        """Substep to the next frame; return its statistics."""
        t_end = self.time_of(self.frame + 1)
        frame_dt = 1.0 / self.fps
        stats = FrameStats(frame=self.frame + 1, time=t_end)
        start = time.perf_counter()
        while t_end - self.state.time > 1e-9 * frame_dt:
            v = self._check_stable(self.max_speed())
            dt = timestep.cfl_substep(v, self.dx, self.gravity_norm, self.scene.solver.cfl,
                             t_end - self.state.time, frame_dt / self.scene.solver.max_substeps)
            iterations = step.substep(self, dt)
            stats.substeps += 1
            stats.pressure_iterations += iterations
            stats.pressure_iterations_max = max(stats.pressure_iterations_max, iterations)
        stats.max_speed = self._check_stable(self.max_speed())  # also after the last substep
        self.state.time = t_end
        self.frame += 1
        self._emit_starting(self.frame)
        stats.wall_seconds = time.perf_counter() - start
        return stats

    # -- output -------------------------------------------------------------------------
    def particle_arrays(self, raw: dict | None = None) -> dict:
        """The cache layer's arrays (simcore.io.ply.write_particles), from ``raw``
        (Particles.to_numpy) when the caller already has it."""
        a = raw if raw is not None else self.state.particles.to_numpy()
        return {"position": a["x"], "velocity": a["v"], "radius": a["radius"], "mass": a["mass"],
                "moisture": a["moisture"], "phase": a["phase"], "id": a["id"]}

    def phase_totals(self, arrays: dict) -> tuple[dict, dict]:
        """Particle counts and masses (kg, summed in float64) per phase, the cloud's mass and
        the cloud mass discarded so far."""
        phase, mass = arrays["phase"], arrays["mass"].astype(np.float64)
        names = {"granular": GRANULAR, "dust_particles": DUST, "liquid": LIQUID}
        counts = {k: int(np.count_nonzero(phase == v)) for k, v in names.items()}
        masses = {k: float(mass[phase == v].sum()) for k, v in names.items()}
        masses.update(cloud=self.cloud.mass() if self.cloud else 0.0,
                      discarded=self.cloud.discarded if self.cloud else 0.0)
        return counts, masses

    # -- checkpoint ---------------------------------------------------------------------
    # Everything a substep reads of the one before it (docs/reliability.md, "Complete
    # checkpoints"), so that a resumed bake repeats the uninterrupted one: the clock and the
    # substep count, the next id, the particle arrays' capacity, the particles (in id order,
    # from ``raw`` when the caller has it, plus their ids in device order), the pressure's
    # warm start, and each phase's own ``state()`` (keyed ``<phase>_*``).
    def _stateful_phases(self) -> tuple:
        return (("cloud", self.cloud), ("transitions", self.transitions), ("granular", self.granular),
                ("moisture", self.moisture), ("density", self.density))

    def checkpoint_bytes(self, raw: dict | None = None) -> bytes:
        p = self.state.particles
        raw = raw if raw is not None else p.to_numpy()
        buf = io.BytesIO()
        np.savez(buf, version=CHECKPOINT_VERSION, frame=self.frame, time=self.state.time,
                 substep=self.state.substep, next_id=p.next_id, capacity=p.capacity,
                 pressure=self.pressure.s.to_numpy(),
                 particle_order=p.device_ids(), **{f"particle_{k}": v for k, v in raw.items()},
                 **self._phase_states())
        return buf.getvalue()

    def _phase_states(self) -> dict:
        return {f"{name}_{k}": v for name, part in self._stateful_phases() if part is not None
                for k, v in part.state().items()}

    def restore(self, data: bytes) -> None:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:  # data, never a pickle
            if int(z["version"]) != CHECKPOINT_VERSION:
                raise SimulationError("the checkpoint was written by another simcore version")
            arrays = {k[len("particle_"):]: z[k] for k in z.files if k.startswith("particle_")}
            order = arrays.pop("order")
            # The capacity too: a growth (ensure_capacity) reorders the particles, so it must
            # come at the substep it came at in the bake that wrote the checkpoint. A fresh
            # simulation has the scene's initial capacity, at most the checkpoint's; arrays
            # already larger are kept (bench's rehearse goes back with the grown arrays).
            capacity = max(int(z["capacity"]), len(arrays["x"]))
            if capacity > self.state.particles.capacity:
                self._take_particles(Particles(capacity))
            self.state.particles.from_numpy(arrays, device_ids=order)
            self.state.particles.next_id = int(z["next_id"])
            self.pressure.s.from_numpy(z["pressure"])
            self.frame = int(z["frame"])
            self.state.time = float(z["time"])
            self.state.substep = int(z["substep"])
            for name, part in self._stateful_phases():
                if part is not None:
                    part.restore({k[len(name) + 1:]: z[k] for k in z.files if k.startswith(name + "_")})
        self.colliders.rasterized = False
        self.colliders.update(self.frame_at(self.state.time), self.frame_at(self.state.time), 0.0)
