"""simcore for Blender: set up granular simulations (sand, powder, dust, mud), bake them
with the simcore solver in a separate process, and load the caches render-safe.

Both a Blender extension (``blender_manifest.toml``) and a legacy add-on (``bl_info``).
The solver runs outside Blender (``engine.py``): taichi is never imported here, and the
modules that do not touch Blender (``engine``, ``wedge``, ``cache``, ``toml_writer``) import without
``bpy``, which is why the Blender modules are imported in :func:`register`.
User guide: docs/blender-addon.md.
"""

bl_info = {
    "name": "simcore Granular Materials",
    "author": "simcore developers",
    "version": (0, 1, 0),
    "blender": (5, 0, 0),
    "location": "Properties > Physics > simcore; 3D View > Sidebar > simcore",
    "description": "Sand, powder, dust and mud: bake with the simcore solver and render the cache",
    "category": "Physics",
}


def _modules():
    from . import operators, preferences, presets, properties, ui, wedge_panel

    return (preferences, properties, presets, operators, ui, wedge_panel)


def register():
    for module in _modules():
        module.register()


def unregister():
    for module in reversed(_modules()):
        module.unregister()
