"""``simcore validate SCENE``: check a scene file and summarise it (grid, particles, memory)."""

from __future__ import annotations

from simcore.commands.arguments import add_allow_outside, add_scale, parse_scale
from simcore.plan.census import count_particles
from simcore.plan.memory import describe, estimate
from simcore.scene import Explosion, Vortex, load_scene

HELP = "check a scene file and summarise it"


def add_arguments(parser) -> None:
    parser.add_argument("scene")
    add_allow_outside(parser)
    add_scale(parser)


def run(args) -> int:
    scene = load_scene(args.scene, allow_outside_paths=args.allow_outside_paths, scale=parse_scale(args.scale))
    print(summary(scene))
    return 0


def summary(scene) -> str:
    d = scene.domain
    lines = [
        f"{scene.path}: ok",
        f"scene {scene.info.name!r}: {scene.info.frames} frames at {scene.info.fps:g} fps",
        f"domain {list(d.min)} .. {list(d.max)}, grid {d.shape[0]}x{d.shape[1]}x{d.shape[2]}, dx {d.dx:.4g} m"
        + (f" (--scale {scene.scale:g}: resolution {d.resolution})" if scene.scale != 1.0 else ""),
        _particles(scene),
        f"solver {scene.solver.transfer}, cfl {scene.solver.cfl:g}, arch {scene.solver.arch}",
        _device(scene.solver.arch),
        f"materials: {', '.join(_material(m) for m in scene.materials.values())}",
        f"emitters: {len(scene.emitters)}, colliders: {len(scene.colliders)}",
        _dust(scene.dust),
        _transitions(scene.transitions, scene.dust.enabled),
        _moisture(scene.moisture),
        _surface(scene.surface),
        f"forces: {len(scene.forces)}",
        *(f"  {_force(f)}" for f in scene.forces),
        describe(estimate(scene)),
    ]
    return "\n".join(lines)


def _device(arch: str) -> str:
    """The device a bake of the scene would run on here (the backend ``arch`` picks)."""
    from simcore.solver.device import ArchError, planned_device

    try:
        return f"device: {planned_device(arch).describe()}"
    except ArchError as exc:
        return f"device: none ({exc})"


def _particles(scene) -> str:
    census = count_particles(scene)
    inflow = f" + about {census.inflow:.0f} by inflow" if census.inflow else ""
    return f"particles: {census.fills} in the first fills{inflow} (without the transitions' dust particles)"


def _dust(d) -> str:
    if not d.enabled:
        return "dust: off"
    return (f"dust: on, diffusion {d.diffusion:g} m^2/s, dissipation {d.dissipation:g} 1/s, "
            f"air drag {d.air_drag:g} 1/s, settling {d.settling_speed:g} m/s")


def _transitions(t, cloud: bool) -> str:
    if not t.enabled:
        return "transitions: off"

    def threshold(value, unit):
        return "off" if value is None else f"{value:g} {unit}"

    text = (f"transitions: u_max {threshold(t.u_max, 'm/s')}, u_rel {threshold(t.u_rel, 'm/s')}, "
            f"rho_th {threshold(t.rho_th, 'kg/m^3')} (beta {t.beta:g}, N {t.neighbourhood}), "
            f"u_min {t.u_min:g} m/s, alpha {t.alpha_min:g}-{t.alpha_max:g}")
    return text if cloud else text + " (no dust cloud: fast grains only break into dust particles)"


def _moisture(m) -> str:
    if not m.enabled:
        return "moisture: off"
    return (f"moisture: on, gamma {m.gamma:g} m^2/s, threshold {m.threshold:g} (hysteresis {m.hysteresis:g}), "
            f"evaporation {m.evaporation:g} 1/s")


def _surface(s) -> str:
    if not s.enabled:
        return "liquid surface: off"
    return (f"liquid surface: on, refinement {s.refinement}, adaptivity {s.adaptivity:g}, "
            f"velocity {'on' if s.velocity else 'off'}")


def _force(f) -> str:
    if isinstance(f, Explosion):
        return f"explosion at {list(f.center)}, frame {f.frame}: {f.strength:g} m/s, radius {f.radius:g} m"
    timing = f"frames {f.start_frame:g}-{f.end_frame:g}, particle drag {f.particle_drag:g} 1/s"
    if isinstance(f, Vortex):
        return (f"vortex at {list(f.center)} axis {[round(a, 4) for a in f.axis]}: {f.speed:g} m/s at r "
                f"{f.radius:g} m, updraft {f.updraft:g} m/s, inflow {f.inflow:g} m/s, {timing}")
    return f"wind {list(f.velocity)} m/s, {timing}"


def _material(m) -> str:
    if m.kind != "granular":
        return f"{m.name} ({m.kind}, {m.density:g} kg/m^3{_wet(m)})"
    preset = f"preset {m.preset}, " if m.preset else ""
    return (f"{m.name} (granular, {preset}{m.density:g} kg/m^3, friction angle {m.friction_angle:g} deg, "
            f"cohesion {m.cohesion:g} Pa{_wet(m)})")


def _wet(m) -> str:
    parts = [f"moisture {m.moisture:g}"] if m.moisture else []
    if m.viscous_liquid:
        parts.append(f"liquid phase: friction angle {m.liquid_friction_angle:g} deg, cohesion "
                     f"{m.liquid_cohesion:g} Pa, viscosity {m.liquid_viscosity:g} m^2/s")
    return "".join(f", {p}" for p in parts)
