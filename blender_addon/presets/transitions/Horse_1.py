# simcore transition preset: Table 1 of Gao et al., "Horse 1" (Fig. 9 a).
import bpy

transitions = bpy.context.object.simcore.domain.transitions

transitions.use_u_max = True
transitions.u_max = 1.0
transitions.use_u_rel = True
transitions.u_rel = 0.2
transitions.use_rho_th = True
transitions.rho_th = 0.05
transitions.u_min = 0.05
