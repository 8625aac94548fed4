# simcore material preset: wet sand.
# Transition thresholds: not in Table 1; the sand pour's ("Interaction 2").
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
material.u_max_th = 2.0
material.u_rel_th = 0.2
material.rho_th = 0.02
material.u_min_th = 0.03
