# simcore transition preset: Table 1 of Gao et al., "Sandstorm" (Fig. 8).
import bpy

transitions = bpy.context.object.simcore.domain.transitions

transitions.use_u_max = True
transitions.u_max = 3.5
transitions.use_u_rel = True
transitions.u_rel = 0.5
transitions.use_rho_th = True
transitions.rho_th = 0.03
transitions.u_min = 0.05
