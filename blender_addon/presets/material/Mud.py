# simcore material preset: mud.
# Transitions are the scene's, set on the domain: its Transition Presets hold Table 1 of
# Gao et al.; "Mudslide" is this material's row.
# Density, friction angle, cohesion, moisture and the liquid phase: simcore's own preset
# "mud" (simcore/scene/presets.py).
import math

import bpy

material = bpy.context.object.simcore.emitter.material

material.kind = 'GRANULAR'
material.density = 1700.0
material.particles_per_cell = 8
material.friction_angle = math.radians(20.0)
material.cohesion = 100.0
material.grain_radius = 0.0
material.moisture = 0.6
# While liquid (wetter than the domain's Liquid Threshold): its yield condition.
material.liquid_friction_angle = math.radians(5.0)
material.liquid_cohesion = 40.0
material.liquid_viscosity = 0.02
