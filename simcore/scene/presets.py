"""Granular material presets: starting values for ``[materials.NAME] preset = "..."``.

A preset sets ``kind = "granular"`` and the defaults of ``density``, ``friction_angle``,
``cohesion``, ``moisture`` and the liquid phase's yield condition (``liquid_*``, paper §4.3);
any of them written in the material table overrides the preset. Friction
angles are typical angles of repose of the bulk material; densities are bulk (poured)
densities. Cohesion ``c`` (Eq. 10) is in pascals; the paper recommends a little of it even
for nominally cohesionless sand, and the values here are small enough not to hold up a pile
steeper than its friction angle (docs/scene-format.md, *Granular materials*).
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class GranularPreset:
    description: str
    density: float  # kg/m^3, bulk
    friction_angle: float  # degrees, Phi of Eq. 8
    cohesion: float  # Pa, c of Eq. 10
    moisture: float = 0.0  # initial moisture, 0..1 (Eq. 19-21)
    liquid_friction_angle: float = 0.0  # degrees: the wet (liquid-phase) particles' Phi
    liquid_cohesion: float = 0.0  # Pa: their yield stress
    liquid_viscosity: float = 0.0  # m^2/s: their kinematic viscosity


PRESETS = {
    "dry_sand": GranularPreset("dry quartz sand", density=1600.0, friction_angle=32.0, cohesion=0.0),
    "fine_powder": GranularPreset("flour or fine powder: steep and a little sticky", density=600.0,
                                  friction_angle=42.0, cohesion=20.0),
    "gravel": GranularPreset("coarse gravel", density=1800.0, friction_angle=40.0, cohesion=0.0),
    "frictionless": GranularPreset("near-frictionless grains (glass beads in a lubricant): flows "
                                   "almost like a liquid but comes to rest", density=1500.0,
                                   friction_angle=5.0, cohesion=0.0),
    "mud": GranularPreset("wet soil: damp clumps that turn to a slow, thick flow where the moisture "
                          "gathers", density=1700.0, friction_angle=20.0, cohesion=100.0, moisture=0.6,
                          liquid_friction_angle=5.0, liquid_cohesion=40.0, liquid_viscosity=0.02),
    "concrete": GranularPreset("fresh concrete mixture: stiff aggregate in a heavy, viscous paste", density=2300.0,
                               friction_angle=35.0, cohesion=200.0, moisture=0.5, liquid_friction_angle=10.0,
                               liquid_cohesion=150.0, liquid_viscosity=0.05),
}
