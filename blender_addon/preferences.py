"""The add-on's preferences: which program runs the solver, checked with a version
handshake, and the compute backend bakes use by default."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, StringProperty

from . import engine

BACKENDS = [
    ("auto", "Auto", "CUDA, then Vulkan, then Metal, then the CPU: the first this machine has"),
    ("cpu", "CPU", "Taichi's CPU backend (every machine)"),
    ("cuda", "CUDA", "NVIDIA GPUs"),
    ("vulkan", "Vulkan", "Most GPUs on Linux and Windows"),
    ("metal", "Metal", "Apple GPUs"),
]


class SimcorePreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    solver_path: StringProperty(
        name="Solver",
        description="The Python interpreter that has simcore installed (it runs 'python -m simcore'), "
                    "or the simcore executable; empty: the simcore on PATH",
        subtype="FILE_PATH",
    )
    backend: EnumProperty(name="Default Backend", items=BACKENDS, default="auto",
                          description="Compute backend of a bake whose domain does not choose one")
    solver_status: StringProperty(name="Solver Status", options={"SKIP_SAVE"},
                                  description="Result of the last check")

    def draw(self, _context):
        layout = self.layout
        layout.use_property_split = True
        row = layout.row(align=True)
        row.prop(self, "solver_path")
        row.operator("simcore.check_solver", text="", icon="CHECKMARK")
        if self.solver_status:
            layout.label(text=self.solver_status, icon="INFO")
        layout.prop(self, "backend")


def preferences(context=None) -> SimcorePreferences:
    return (context or bpy.context).preferences.addons[__package__].preferences


def solver_command(context=None) -> list[str]:
    """The solver's argument prefix from the preferences (raises engine.SolverError)."""
    return engine.solver_command(bpy.path.abspath(preferences(context).solver_path))


class SIMCORE_OT_check_solver(bpy.types.Operator):
    """Run 'simcore --version' with the chosen solver"""

    bl_idname = "simcore.check_solver"
    bl_label = "Check Solver"

    def execute(self, context):
        prefs = preferences(context)
        try:
            version = engine.handshake(solver_command(context))
        except engine.SolverError as exc:
            prefs.solver_status = f"Error: {exc}"
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        prefs.solver_status = f"simcore {version} found"
        self.report({"INFO"}, prefs.solver_status)
        return {"FINISHED"}


CLASSES = (SimcorePreferences, SIMCORE_OT_check_solver)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
