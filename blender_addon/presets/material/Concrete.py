# simcore material preset: fresh concrete.
# Transitions are the scene's, set on the domain: its Transition Presets hold Table 1 of
# Gao et al.; "Concrete Mixture" is this material's row.
import math

import bpy

material = bpy.context.object.simcore.emitter.material

material.kind = 'GRANULAR'
material.density = 2400.0
material.particles_per_cell = 8
material.friction_angle = math.radians(25.0)
material.cohesion = 400.0
material.grain_radius = 0.0
material.moisture = 0.5
