"""The Blender side of the Wedge panel's test: one Blender session (bpy as a module).

    python tests/addon/wedge_session.py '{"blend": PATH}'

builds addon_session.py's scene (small), fills the Wedge panel through its operators, bakes the
wedge with the blocking Bake Wedge, loads its variant, and prints ``SESSION-RESULT {json}``:
what the panel drew before and after, the wedge's state and what Load Variant loaded.
"""

from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import addon_session as session  # noqa: E402  (imports bpy)
import bpy  # noqa: E402


class Layout(session.Layout):
    """addon_session's stand-in for UILayout, with the list the Wedge panel draws."""

    def _sub(self, *_args, **_kwargs):
        return Layout(self.log)

    row = column = box = split = _sub

    def template_list(self, list_type, _list_id, data, name, active_data, active_name, **_kwargs):
        assert hasattr(bpy.types, list_type), list_type
        assert name in data.bl_rna.properties and active_name in active_data.bl_rna.properties
        self.log.append(["list", list_type, [[item.key, item.values] for item in getattr(data, name)]])


def draw(domain) -> list:
    import types

    from bl_ext.user_default.simcore import wedge_panel

    bpy.context.view_layer.objects.active = domain
    panel = types.SimpleNamespace(layout=Layout([]))
    assert wedge_panel.SIMCORE_PT_domain_wedge.poll(bpy.context)
    wedge_panel.SIMCORE_PT_domain_wedge.draw(panel, bpy.context)
    return panel.layout.log


def run(args: dict) -> dict:
    session.build_scene(args["blend"], resolution=8, frames=3)
    domain = bpy.data.objects["Domain"]
    settings = domain.simcore_wedge
    before = draw(domain)
    for _ in range(2):
        bpy.ops.simcore.wedge_key(domain="Domain")
    bpy.ops.simcore.wedge_key(domain="Domain", remove=True)
    settings.keys[0].key, settings.keys[0].values = "domain.wall_friction", "0.5"
    settings.folder = "//wedge"
    result = bpy.ops.simcore.bake_wedge(domain="Domain")
    state = [sorted(result), settings.state, settings.message]
    items = [item.identifier for item in settings.bl_rna.properties["variant"].enum_items_static] or None
    settings.variant = "wall_friction-0.5"
    loaded = sorted(bpy.ops.simcore.load_variant(domain="Domain"))
    particles = domain.simcore.domain.particles_object
    return {"before": before, "after": draw(domain), "state": state, "items": items, "loaded": loaded,
            "cache": bpy.path.abspath(domain.simcore.domain.cache_directory),
            "particles": particles.name if particles else None}


if __name__ == "__main__":
    try:
        result = run(json.loads(sys.argv[1]))
    except Exception as exc:
        traceback.print_exc()
        result = {"exception": f"{type(exc).__name__}: {exc}"}
    print(session.MARKER + json.dumps(result), flush=True)
