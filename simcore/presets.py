"""Granular material presets: starting values for ``[materials.NAME] preset = "..."``.

A preset sets ``kind = "granular"`` and the defaults of ``density``, ``friction_angle`` and
``cohesion``; any of them written in the material table overrides the preset. Friction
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


PRESETS = {
    "dry_sand": GranularPreset("dry quartz sand", density=1600.0, friction_angle=32.0, cohesion=0.0),
    "fine_powder": GranularPreset("flour or fine powder: steep and a little sticky", density=600.0,
                                  friction_angle=42.0, cohesion=20.0),
    "gravel": GranularPreset("coarse gravel", density=1800.0, friction_angle=40.0, cohesion=0.0),
    "frictionless": GranularPreset("near-frictionless grains (glass beads in a lubricant): flows "
                                   "almost like a liquid but comes to rest", density=1500.0,
                                   friction_angle=5.0, cohesion=0.0),
}
