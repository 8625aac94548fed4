"""Presets through Blender's preset mechanism: an emitter's material, and the domain's
transition thresholds.

The presets shipped with the add-on are Python preset files like Blender's own, run by
``script.execute_preset`` on the active object:

* ``presets/material/*.py`` (dry sand, flour, gravel, wet sand, mud, concrete) fill in the
  active emitter's material;
* ``presets/transitions/*.py`` fill in the active domain's transition thresholds with a row
  of Table 1 of Gao et al. (the transitions are global to a scene, so they live on the
  domain, not on a material); each file names its row.

Presets an artist saves go to the user's ``scripts/presets/simcore/material`` and
``scripts/presets/simcore/transitions`` folders, as for any Blender preset.
"""

from __future__ import annotations

from pathlib import Path

import bpy
from bl_operators.presets import AddPresetBase

from . import scene_schema

FOLDER = Path(__file__).parent / "presets"
MATERIAL_PRESETS = FOLDER / "material"
TRANSITION_PRESETS = FOLDER / "transitions"
#: The transition settings a preset holds: each ``[transitions]`` key, after its switch
#: (``use_u_max``) for a threshold that may be absent.
TRANSITION_VALUES = tuple(value for name in scene_schema.keys("transitions", "enabled") for value in (
    (f"use_{name}", name) if scene_schema.default("transitions", name) is None else (name,)))


def _display_name(path: str) -> str:
    return bpy.path.display_name(path, title_case=False)


def _is_python(ext: str) -> bool:
    return ext.lower() == ".py"


class _PresetMenu:
    """A preset menu: the shipped presets of ``bundled`` (which cannot be removed), then the
    user's, then "save as"."""

    preset_operator = "script.execute_preset"
    bundled: Path

    def draw(self, _context):
        self.path_menu([str(self.bundled)], self.preset_operator, filter_ext=_is_python,
                       display_name=_display_name)
        user = bpy.utils.preset_paths(self.preset_subdir)
        self.layout.separator()
        if user:
            self.path_menu(user, self.preset_operator, filter_ext=_is_python, display_name=_display_name,
                           add_operator=self.preset_add_operator)
        else:
            manager = bpy.data.window_managers[0]
            row = self.layout.row()
            row.prop(manager, "preset_name", text="")
            row.operator(self.preset_add_operator, text="", icon="ADD").name = manager.preset_name


class SIMCORE_MT_material_presets(_PresetMenu, bpy.types.Menu):
    bl_label = "Material Presets"
    preset_subdir = "simcore/material"
    preset_add_operator = "simcore.material_preset_add"
    bundled = MATERIAL_PRESETS


class SIMCORE_MT_transition_presets(_PresetMenu, bpy.types.Menu):
    bl_label = "Transition Presets"
    preset_subdir = "simcore/transitions"
    preset_add_operator = "simcore.transition_preset_add"
    bundled = TRANSITION_PRESETS


class SIMCORE_OT_material_preset_add(AddPresetBase, bpy.types.Operator):
    """Save the emitter's material settings as a preset, or remove a saved one"""

    bl_idname = "simcore.material_preset_add"
    bl_label = "Add Material Preset"
    preset_menu = SIMCORE_MT_material_presets.__name__
    preset_subdir = SIMCORE_MT_material_presets.preset_subdir
    preset_defines = ["material = bpy.context.object.simcore.emitter.material"]
    preset_values = [f"material.{name}" for name in scene_schema.keys("materials", "preset")]


class SIMCORE_OT_transition_preset_add(AddPresetBase, bpy.types.Operator):
    """Save the domain's transition thresholds as a preset, or remove a saved one"""

    bl_idname = "simcore.transition_preset_add"
    bl_label = "Add Transition Preset"
    preset_menu = SIMCORE_MT_transition_presets.__name__
    preset_subdir = SIMCORE_MT_transition_presets.preset_subdir
    preset_defines = ["transitions = bpy.context.object.simcore.domain.transitions"]
    preset_values = [f"transitions.{name}" for name in TRANSITION_VALUES]


CLASSES = (SIMCORE_MT_material_presets, SIMCORE_MT_transition_presets, SIMCORE_OT_material_preset_add,
           SIMCORE_OT_transition_preset_add)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
