# simcore material preset: fresh concrete.
# Transitions are the scene's, set on the domain: its Transition Presets hold Table 1 of
# Gao et al.; "Concrete Mixture" is this material's row.
# Density, friction angle, cohesion, moisture and the liquid phase: simcore's own preset
# "concrete" (simcore/scene/presets.py).
import math

import bpy

material = bpy.context.object.simcore.emitter.material

material.kind = 'GRANULAR'
material.density = 2300.0
material.particles_per_cell = 8
material.friction_angle = math.radians(35.0)
material.cohesion = 200.0
material.grain_radius = 0.0
material.moisture = 0.5
# While liquid (wetter than the domain's Liquid Threshold): its yield condition.
material.liquid_friction_angle = math.radians(10.0)
material.liquid_cohesion = 150.0
material.liquid_viscosity = 0.05
