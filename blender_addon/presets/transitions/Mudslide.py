# simcore transition preset: Table 1 of Gao et al., "Mudslide" (Fig. 10).
import bpy

transitions = bpy.context.object.simcore.domain.transitions

transitions.use_u_max = True
transitions.u_max = 2.0
transitions.use_u_rel = True
transitions.u_rel = 0.2
transitions.use_rho_th = True
transitions.rho_th = 0.1
transitions.u_min = 0.01
