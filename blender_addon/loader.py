"""Loading a cache: the objects that show a domain's bake, render-safe.

For each layer the manifest lists (docs/cache-format.md) one object in the collection
``simcore DOMAIN``:

* ``particles``: a mesh object whose Geometry Nodes modifier imports this frame's PLY
  (``geometry_nodes.particles_group``);
* ``dust``: a Volume object reading the VDB sequence, file N at scene frame N, with the
  grid ``density`` shaded by a Principled Volume and the grid ``velocity`` (m/s) for
  motion blur;
* ``liquid``: a mesh object whose modifier imports this frame's surface mesh, smooth, with
  the per-vertex ``vx vy vz`` of a PLY as the ``velocity`` attribute (motion blur); a frame
  whose file has no vertices shows nothing. When it is first made, the particles object stops
  showing the liquid-phase particles (its Liquid Particles input), which the surface shows.

Reloading reuses the objects, their modifiers and materials, and only updates the paths
and the frame range, so an artist's look development survives a re-bake.
"""

from __future__ import annotations

from pathlib import PurePosixPath

import bpy

from . import cache, geometry_nodes, paths, shading

MODIFIER = "simcore Cache"


def load_cache(context, domain) -> list[str]:
    """Create or update the objects of every layer of ``domain``'s cache; return the layers."""
    settings = domain.simcore.domain
    folder = paths.cache_folder(domain)
    manifest = cache.read_manifest(folder)
    frames = cache.completed_frames(manifest) or (manifest["frame_start"], manifest["frame_start"] - 1)
    root = paths.blend_relative(folder, settings.cache_directory)
    collection = _collection(context.scene, f"simcore {domain.name}")
    loaded = []
    if pattern := cache.layer_pattern(manifest, "particles"):
        obj = _object(settings, "particles_object", f"{domain.name} Particles", "MESH", collection)
        modifier, created = _modifier(obj, geometry_nodes.particles_group())
        if created:
            geometry_nodes.set_inputs(modifier, Granular_Material=shading.granular(),
                                      Dust_Material=shading.dust_particles(),
                                      Liquid_Material=shading.liquid_particles())
        geometry_nodes.set_inputs(modifier, Files=_files(root, pattern))
        loaded.append("particles")
    if pattern := cache.layer_pattern(manifest, "dust"):
        obj = _object(settings, "dust_object", f"{domain.name} Dust", "VOLUME", collection)
        volume = obj.data
        volume.filepath = f"{root}/{pattern.format(frame=frames[0])}"
        volume.is_sequence = True
        volume.sequence_mode = "EXTEND"
        volume.velocity_unit = "SECOND"  # the grid "velocity" (Blender's default name) is in m/s
        if not volume.materials:
            volume.materials.append(shading.dust_volume())
        loaded.append("dust")
    if pattern := cache.layer_pattern(manifest, "liquid"):
        suffix = PurePosixPath(pattern).suffix.lower()
        if suffix not in geometry_nodes.LIQUID:
            raise cache.CacheError(f"the liquid layer's files {pattern!r} are neither .ply nor .obj")
        obj = _object(settings, "liquid_object", f"{domain.name} Liquid", "MESH", collection)
        modifier, created = _modifier(obj, geometry_nodes.liquid_group(suffix))
        if created:
            geometry_nodes.set_inputs(modifier, Liquid_Material=shading.liquid_surface())
            particles = _cache_modifier(settings.particles_object)
            if particles is not None and geometry_nodes.has_input(particles.node_group, "Liquid Particles"):
                # the surface shows the liquid now (Domain > Display shows both again)
                geometry_nodes.set_inputs(particles, Liquid_Particles=False)
        geometry_nodes.set_inputs(modifier, Files=_files(root, pattern))
        loaded.append("liquid")
    show_frames(domain, frames)
    return loaded


def _cache_modifier(obj):
    """The object's cache modifier with its group, or None."""
    modifier = obj.modifiers.get(MODIFIER) if obj else None
    return modifier if modifier is not None and modifier.node_group is not None else None


def show_frames(domain, frames: tuple[int, int]) -> None:
    """Show the frames ``first..last`` of the cache (none when ``last < first``): frames
    before and after show the first and the last one."""
    settings = domain.simcore.domain
    first, last = frames
    for obj in (settings.particles_object, settings.liquid_object):
        modifier = _cache_modifier(obj)
        if modifier is not None:
            geometry_nodes.set_inputs(modifier, First_Frame=first, Last_Frame=last)
    if settings.dust_object is not None and settings.dust_object.type == "VOLUME":
        volume = settings.dust_object.data
        volume.frame_start = first
        volume.frame_offset = first - 1  # shows file N at scene frame N
        volume.frame_duration = max(0, last - first + 1)


def _files(root: str, pattern: str) -> str:
    """The Format String of a layer's files: the folder, braces escaped, then its pattern."""
    return root.replace("{", "{{").replace("}", "}}").rstrip("/") + "/" + pattern


def _collection(scene, name: str):
    collection = bpy.data.collections.get(name) or bpy.data.collections.new(name)
    if collection not in scene.collection.children_recursive:
        scene.collection.children.link(collection)
    return collection


def _object(settings, attribute: str, name: str, kind: str, collection):
    """The domain's object for a layer, made when missing (or replaced if of another type)."""
    obj = getattr(settings, attribute)
    if obj is None or obj.type != kind:
        data = bpy.data.volumes.new(name) if kind == "VOLUME" else bpy.data.meshes.new(name)
        obj = bpy.data.objects.new(name, data)
        setattr(settings, attribute, obj)
    if not obj.users_collection:
        collection.objects.link(obj)
    return obj


def _modifier(obj, group):
    """The object's cache modifier running ``group``, and whether it was just made."""
    modifier = obj.modifiers.get(MODIFIER)
    created = modifier is None or modifier.type != "NODES"
    if created:
        modifier = obj.modifiers.new(MODIFIER, "NODES")
    modifier.node_group = group
    return modifier, created
