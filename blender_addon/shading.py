"""The materials of a loaded cache: grains, dust particles, liquid and the dust cloud.

They are plain node materials that read the cache's attributes by name (``moisture``,
``velocity``, ``id``, ``phase`` on the particles; ``density`` in the dust grids), so they
render without the add-on. Each is found by name and only created when missing: a
re-loaded cache keeps an artist's edits.
"""

from __future__ import annotations

import bpy

GRANULAR = "simcore Granular"
DUST_PARTICLES = "simcore Dust Particles"
LIQUID_PARTICLES = "simcore Liquid Particles"
LIQUID_SURFACE = "simcore Liquid"
DUST_VOLUME = "simcore Dust"
DUST_NODE = "Dust"  # the Principled Volume node whose colour and density the panel shows

DRY_SAND = (0.62, 0.47, 0.28, 1.0)
WET_SAND = (0.22, 0.15, 0.09, 1.0)
DUST = (0.78, 0.70, 0.56, 1.0)
WATER = (0.08, 0.28, 0.55, 1.0)
#: The dust volume's Density: m^2/kg, the extinction per meter of 1 kg/m^3 of dust (the grid
#: ``density`` is in kg/m^3). About that of 10 micron mineral dust: 3 Q / (2 rho_p d) with
#: Q = 2, rho_p = 2650 kg/m^3, d = 10 micron gives 113 m^2/kg (scenes/render_preview.py's too).
DUST_DENSITY_SCALE = 100.0


def _new(name: str):
    """A new node material with its Principled BSDF, or None when ``name`` already exists."""
    if name in bpy.data.materials:
        return None
    return bpy.data.materials.new(name)


def granular():
    """Sand coloured by moisture: dry at 0, darkest from 0.5 on."""
    material = _new(GRANULAR)
    if material is None:
        return bpy.data.materials[GRANULAR]
    nodes, links = material.node_tree.nodes, material.node_tree.links
    bsdf = nodes["Principled BSDF"]
    bsdf.inputs["Roughness"].default_value = 0.9
    moisture = nodes.new("ShaderNodeAttribute")
    moisture.attribute_name = "moisture"
    ramp = nodes.new("ShaderNodeValToRGB")
    dry, wet = ramp.color_ramp.elements
    dry.color, wet.color = DRY_SAND, WET_SAND
    wet.position = 0.5
    links.new(moisture.outputs["Fac"], ramp.inputs["Fac"])
    links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    return material


def plain(name: str, color, roughness: float, transmission: float = 0.0):
    """A Principled BSDF of one colour."""
    material = _new(name)
    if material is None:
        return bpy.data.materials[name]
    bsdf = material.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = color
    bsdf.inputs["Roughness"].default_value = roughness
    if transmission:
        bsdf.inputs["Transmission Weight"].default_value = transmission
        bsdf.inputs["IOR"].default_value = 1.33
    return material


def dust_particles():
    return plain(DUST_PARTICLES, DUST, 0.95)


def liquid_particles():
    return plain(LIQUID_PARTICLES, WATER, 0.25)


def liquid_surface():
    return plain(LIQUID_SURFACE, (0.8, 0.9, 1.0, 1.0), 0.02, transmission=1.0)


def dust_volume():
    """A Principled Volume whose density is the grid ``density`` (kg/m^3) times the node's
    Density, DUST_DENSITY_SCALE."""
    material = _new(DUST_VOLUME)
    if material is None:
        return bpy.data.materials[DUST_VOLUME]
    nodes, links = material.node_tree.nodes, material.node_tree.links
    nodes.remove(nodes["Principled BSDF"])
    volume = nodes.new("ShaderNodeVolumePrincipled")
    volume.name = volume.label = DUST_NODE
    volume.inputs["Color"].default_value = DUST
    volume.inputs["Density"].default_value = DUST_DENSITY_SCALE
    volume.inputs["Density Attribute"].default_value = "density"
    links.new(volume.outputs["Volume"], nodes["Material Output"].inputs["Volume"])
    return material


def dust_node(material):
    """The node holding the dust's colour and density scale (None if an artist removed it)."""
    return material.node_tree.nodes.get(DUST_NODE) if material and material.node_tree else None
