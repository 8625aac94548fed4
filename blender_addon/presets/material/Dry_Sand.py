# simcore material preset: dry sand.
# Transitions are the scene's, set on the domain: its Transition Presets hold Table 1 of
# Gao et al.; "Interaction 2" is this material's row.
import math

import bpy

material = bpy.context.object.simcore.emitter.material

material.kind = 'GRANULAR'
material.density = 1600.0
material.particles_per_cell = 8
material.friction_angle = math.radians(32.0)
material.cohesion = 0.0
material.grain_radius = 0.0
material.moisture = 0.0
# While liquid (only once wetted past the domain's Liquid Threshold): a plain liquid.
material.liquid_friction_angle = math.radians(0.0)
material.liquid_cohesion = 0.0
material.liquid_viscosity = 0.0
