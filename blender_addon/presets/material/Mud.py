# simcore material preset: mud.
# Transition thresholds: Table 1 of Gao et al., "Mudslide".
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
material.u_max_th = 2.0
material.u_rel_th = 0.2
material.rho_th = 0.1
material.u_min_th = 0.01
