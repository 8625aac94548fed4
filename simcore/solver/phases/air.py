"""The scene's ``[[forces]]``: the ambient air's prescribed motion and explosions.

Winds, the spiral vortex of the paper's Fig. 8 (a Rankine vortex) and explosions' radial
kicks; the air velocity ``w(x)`` that the dust cloud relaxes to (Eq. 13) and that drags surface
grains (Stokes drag). The profiles are in docs/scene-format.md (``[[forces]]``), the drag in
docs/dust.md. Kernels read the forces as data (``AIR_FORCES``, :meth:`AirForces.pack`), so a
scene's forces and materials compile nothing new.
"""

import numpy as np
import taichi as ti

from simcore.scene import Explosion, Vortex, Wind
from simcore.solver.allocation import allocate
from simcore.solver.binning import cell_of
from simcore.solver.declarations import AIR
from simcore.solver.launch import Layout, kernel
from simcore.solver.state import GRID, LIQUID, PARTICLES, array


@ti.func
def rankine_profile(r, core):
    """r / R inside the core, R / r outside: the tangential speed of a Rankine vortex over
    its peak speed."""
    return r / core if r < core else core / r


# The forces as kernels see them (AirForces.pack): per wind (at least one entry) its velocity,
# whether it blows (set_frame) and its particle drag; per vortex (at least one) its centre and
# axis (``vortex[i, 0]``, ``vortex[i, 1]``), (speed, radius, updraft, inflow), on and drag;
# r_material per material; the numbers of winds and vortices.
AIR_FORCES = Layout(
    wind_v=array(dtype=ti.math.vec3, ndim=1), wind_on=array(dtype=ti.f32, ndim=1),
    wind_drag=array(dtype=ti.f32, ndim=1), vortex=array(dtype=ti.math.vec3, ndim=2),
    vortex_shape=array(dtype=ti.math.vec4, ndim=1), vortex_on=array(dtype=ti.f32, ndim=1),
    vortex_drag=array(dtype=ti.f32, ndim=1), radius_of=array(dtype=ti.f32, ndim=1),
    n_winds=ti.i32, n_vortices=ti.i32)


class AirForces:
    """The winds, vortices and explosions of a scene, switched on and off by frame. Kernels
    take it as an ``AIR_FORCES.type`` argument (its ``pack``)."""

    def __init__(self, forces, materials: dict, particle_radius_of):
        winds = [f for f in forces if isinstance(f, Wind)]
        vortices = [f for f in forces if isinstance(f, Vortex)]
        self.explosions = [f for f in forces if isinstance(f, Explosion)]
        self.winds, self.vortices = winds, vortices
        n_w, n_v = max(1, len(winds)), max(1, len(vortices))
        vars(self).update(allocate(AIR, winds=len(winds), vortices=len(vortices), materials=len(materials)))
        wind_v, wind_drag = np.zeros((n_w, 3), np.float32), np.zeros(n_w, np.float32)
        vortex, vortex_shape = np.zeros((n_v, 2, 3), np.float32), np.zeros((n_v, 4), np.float32)
        vortex_drag = np.zeros(n_v, np.float32)
        for i, w in enumerate(winds):
            wind_v[i] = w.velocity
            wind_drag[i] = w.particle_drag
        for i, v in enumerate(vortices):
            vortex[i, 0] = v.center
            vortex[i, 1] = v.axis
            vortex_shape[i] = (v.speed, v.radius, v.updraft, v.inflow)
            vortex_drag[i] = v.particle_drag
        for array_, values in ((self.wind_v, wind_v), (self.wind_drag, wind_drag), (self.vortex, vortex),
                               (self.vortex_shape, vortex_shape), (self.vortex_drag, vortex_drag)):
            array_.from_numpy(values)
        self.n_winds, self.n_vortices = len(winds), len(vortices)
        self.wind_on.fill(0.0)  # all off until the first set_frame
        self.vortex_on.fill(0.0)
        self._on = None  # the on flags set_frame last wrote (winds, vortices)
        # r_material per material (Scene.materials order), for the drag law.
        self.radius_of.from_numpy(np.array([particle_radius_of(m) for m in materials.values()] or [1.0],
                                           np.float32))
        self.pack = AIR_FORCES.pack(**{name: getattr(self, name) for name in AIR_FORCES.members})

    @property
    def max_speed(self) -> float:
        """An upper bound of |w(x)| over all times: the winds and vortices together."""
        return (sum(float(np.linalg.norm(w.velocity)) for w in self.winds)
                + sum(abs(v.speed) + abs(v.updraft) + abs(v.inflow) for v in self.vortices))

    @property
    def any_air_motion(self) -> bool:
        return bool(self.winds or self.vortices)

    def set_frame(self, frame: float) -> None:
        """Switch each wind and vortex on for ``start_frame <= frame < end_frame``."""
        on = tuple(np.array([1.0 if f.start_frame <= frame < f.end_frame else 0.0 for f in forces] or [0.0],
                            np.float32) for forces in (self.winds, self.vortices))
        if self._on is None or any((a != b).any() for a, b in zip(on, self._on)):
            self.wind_on.from_numpy(on[0])
            self.vortex_on.from_numpy(on[1])
            self._on = on

    def explosions_between(self, frame_old: float, frame_new: float) -> list[Explosion]:
        """The explosions whose frame falls in ``[frame_old, frame_new)``: each fires once."""
        return [e for e in self.explosions if frame_old <= e.frame < frame_new]


@ti.func
def velocity(forces: ti.template(), x):
    """The ambient air velocity w(x) of the forces switched on."""
    w = ti.math.vec3(0.0)
    for i in range(forces.n_winds):
        w += forces.wind_on[i] * forces.wind_v[i]
    for i in range(forces.n_vortices):
        if forces.vortex_on[i] > 0.0:
            c, axis = forces.vortex[i, 0], forces.vortex[i, 1]
            speed, core, updraft, inflow = forces.vortex_shape[i]
            q = x - c
            radial = q - q.dot(axis) * axis
            r = radial.norm()
            if r > 1e-6 * core:
                e_r = radial / r
                profile = rankine_profile(r, core)
                w += speed * profile * axis.cross(e_r) - inflow * profile * e_r
            w += updraft * ti.exp(-((r / core) ** 2)) * axis
    return w


@ti.func
def drag_rate(forces: ti.template(), material, radius):
    """The rate (1/s) at which a surface particle relaxes to the wind (Stokes drag)."""
    rate = 0.0
    for i in range(forces.n_winds):
        rate = ti.max(rate, forces.wind_on[i] * forces.wind_drag[i])
    for i in range(forces.n_vortices):
        rate = ti.max(rate, forces.vortex_on[i] * forces.vortex_drag[i])
    r_ref = forces.radius_of[ti.cast(material, ti.i32)]
    return rate * (r_ref / ti.max(radius, 1e-9)) ** 2


@ti.func
def explosion_kick(x, center, strength, radius):
    """The radial velocity an explosion gives at x: strength (1 - d / radius) outward."""
    q = x - center
    d = q.norm()
    kick = ti.math.vec3(0.0)
    if d < radius and d > 1e-9:
        kick = strength * (1.0 - d / radius) * q / d
    return kick


@kernel
def kick_particles(particles: PARTICLES.type, center: ti.math.vec3, strength: ti.f32, radius: ti.f32):
    """An explosion's impulse on every particle within its radius."""
    for p in range(particles.count[None]):
        particles.v[p] += explosion_kick(particles.x[p], center, strength, radius)


@kernel
def drag_particles(particles: PARTICLES.type, grid: GRID.type, forces: AIR_FORCES.type, dt: ti.f32):
    """Surface particles (next to an air cell) relax toward the wind: v += (1 - exp(-k dt)) (w - v)
    with k = drag_rate (Stokes). Liquid is left to the pressure of the air it displaces."""
    for p in range(particles.count[None]):
        if particles.phase[p] != LIQUID and grid.exposed[cell_of(grid, particles.x[p])] == 1:
            k = drag_rate(forces, particles.material[p], particles.radius[p])
            if k > 0.0:  # (x, a member of the particles' pack, cannot name a local)
                x_p = particles.x[p]
                particles.v[p] += (1.0 - ti.exp(-k * dt)) * (velocity(forces, x_p) - particles.v[p])
