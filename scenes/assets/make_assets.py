"""Build the meshes the shipped scenes use, with Blender (the ``bpy`` wheel), headless.

    python scenes/assets/make_assets.py        # writes scenes/assets/sand_horse.obj

``sand_horse.obj`` stands in for the paper's horse (Fig. 9), which cannot be fetched here: a
body, neck, head and four legs from Blender's primitives, fused by exact boolean unions
into one closed mesh (the solver fills its inside, so it must be watertight). Z is up, the
horse faces +X, its hooves stand on z = 0 and it is about 0.5 m long.
"""

from pathlib import Path

import bpy

HERE = Path(__file__).resolve().parent


def primitive(kind: str, location, scale, rotation=(0.0, 0.0, 0.0), **kwargs):
    getattr(bpy.ops.mesh, f"primitive_{kind}_add")(location=location, rotation=rotation, **kwargs)
    obj = bpy.context.active_object
    obj.scale = scale
    return obj


def horse():
    body = primitive("uv_sphere", (0.0, 0.0, 0.30), (0.24, 0.10, 0.10), segments=32, ring_count=16)
    parts = [
        primitive("cylinder", (0.19, 0.0, 0.42), (0.05, 0.05, 0.12), rotation=(0.0, 0.6, 0.0),
                  vertices=24),  # neck
        primitive("uv_sphere", (0.27, 0.0, 0.52), (0.09, 0.045, 0.045), rotation=(0.0, 0.5, 0.0),
                  segments=24, ring_count=12),  # head
    ]
    for x in (-0.15, 0.15):
        for y in (-0.05, 0.05):
            parts.append(primitive("cylinder", (x, y, 0.13), (0.03, 0.03, 0.13), vertices=16))  # legs
    parts.append(primitive("cylinder", (-0.27, 0.0, 0.27), (0.02, 0.02, 0.08), rotation=(0.0, -0.5, 0.0),
                           vertices=12))  # tail
    bpy.context.view_layer.objects.active = body
    for part in parts:
        union = body.modifiers.new("union", "BOOLEAN")
        union.operation = "UNION"
        union.solver = "EXACT"
        union.object = part
        bpy.ops.object.modifier_apply(modifier=union.name)
        bpy.data.objects.remove(part)
    return body


def main():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = horse()
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    out = HERE / "sand_horse.obj"
    bpy.ops.wm.obj_export(filepath=str(out), export_selected_objects=True, export_materials=False,
                          export_uv=False, export_normals=False, forward_axis="Y", up_axis="Z",
                          apply_modifiers=True)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
