"""Material presets through Blender's preset mechanism.

The presets shipped with the add-on (``presets/material/*.py``: dry sand, flour, gravel,
wet sand, mud, concrete) are Python preset files like Blender's own, run by
``script.execute_preset`` on the active emitter's material. Their transition thresholds
are those of Table 1 of Gao et al. where the paper has the material, and each file says
where its numbers come from. Presets an artist saves go to the user's
``scripts/presets/simcore/material`` folder, as for any Blender preset.
"""

from __future__ import annotations

from pathlib import Path

import bpy
from bl_operators.presets import AddPresetBase

PRESET_SUBDIR = "simcore/material"
BUNDLED = Path(__file__).parent / "presets" / "material"


def _display_name(path: str) -> str:
    return bpy.path.display_name(path, title_case=False)


class SIMCORE_MT_material_presets(bpy.types.Menu):
    bl_label = "Material Presets"
    preset_subdir = PRESET_SUBDIR
    preset_operator = "script.execute_preset"
    preset_add_operator = "simcore.material_preset_add"

    def draw(self, _context):
        """The shipped presets (which cannot be removed), then the user's, then "save as"."""
        self.path_menu([str(BUNDLED)], self.preset_operator, filter_ext=lambda ext: ext.lower() == ".py",
                       display_name=_display_name)
        user = bpy.utils.preset_paths(self.preset_subdir)
        self.layout.separator()
        if user:
            self.path_menu(user, self.preset_operator, filter_ext=lambda ext: ext.lower() == ".py",
                           display_name=_display_name, add_operator=self.preset_add_operator)
        else:
            row = self.layout.row()
            row.prop(bpy.data.window_managers[0], "preset_name", text="")
            row.operator(self.preset_add_operator, text="", icon="ADD").name = \
                bpy.data.window_managers[0].preset_name


class SIMCORE_OT_material_preset_add(AddPresetBase, bpy.types.Operator):
    """Save the emitter's material settings as a preset, or remove a saved one"""

    bl_idname = "simcore.material_preset_add"
    bl_label = "Add Material Preset"
    preset_menu = "SIMCORE_MT_material_presets"
    preset_subdir = PRESET_SUBDIR
    preset_defines = ["material = bpy.context.object.simcore.emitter.material"]
    preset_values = [f"material.{name}" for name in (
        "kind", "density", "particles_per_cell", "friction_angle", "cohesion", "grain_radius", "moisture",
        "u_max_th", "u_rel_th", "rho_th", "u_min_th")]


CLASSES = (SIMCORE_MT_material_presets, SIMCORE_OT_material_preset_add)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
