# simcore material preset: flour or a fine powder.
# Transition thresholds: Table 1 of Gao et al., "Horse 1".
import math

import bpy

material = bpy.context.object.simcore.emitter.material

material.kind = 'GRANULAR'
material.density = 600.0
material.particles_per_cell = 8
material.friction_angle = math.radians(42.0)
material.cohesion = 20.0
material.grain_radius = 0.0
material.moisture = 0.0
material.u_max_th = 1.0
material.u_rel_th = 0.2
material.rho_th = 0.05
material.u_min_th = 0.05
