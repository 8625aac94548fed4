# simcore material preset: wet sand.
# Transitions are the scene's, set on the domain (Transition Presets: Table 1 of Gao et al.,
# which has no row for this material; "Interaction 2", the sand pour's, suits it).
import math

import bpy

material = bpy.context.object.simcore.emitter.material

material.kind = 'GRANULAR'
material.density = 1900.0
material.particles_per_cell = 8
material.friction_angle = math.radians(36.0)
material.cohesion = 300.0
material.grain_radius = 0.0
material.moisture = 0.3
# While liquid (wetter than the domain's Liquid Threshold): its yield condition.
material.liquid_friction_angle = math.radians(15.0)
material.liquid_cohesion = 50.0
material.liquid_viscosity = 0.01
