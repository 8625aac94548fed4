"""Geometry Nodes that load one cache file per frame with Blender's own import nodes.

The file of frame N is ``Files`` with ``{frame:04d}`` replaced by N (a Format String node
fed by the scene's frame, clamped to the baked frames), so nothing but built-in nodes runs
at render time: a .blend renders on a machine without the add-on. Each group is built
once per .blend and shared; the objects' modifiers hold their own inputs.

* ``simcore Particles``: Import PLY, then points of the ``radius`` attribute (times
  Radius Scale), a vector ``velocity`` attribute from ``vx vy vz`` (m/s, which Cycles uses
  for motion blur), a stable random subset of Display Fraction by particle ``id``, and one
  point cloud instance per ``phase`` (0 granular, 1 dust, 2 liquid), each with its material
  (a point cloud holds a single material); Liquid Particles off leaves phase 2 out (where
  the liquid surface mesh shows the liquid instead).
* ``simcore Liquid`` (``.ply``) / ``simcore Liquid OBJ``: the liquid surface mesh, smooth
  shaded, with the liquid material; from a PLY with per-vertex ``vx vy vz`` (the solver's
  ``[surface] velocity``) a vector ``velocity`` attribute for motion blur, as on the particles.
  A frame whose mesh is empty (no vertices) shows nothing.
"""

from __future__ import annotations

import bpy

PARTICLES = "simcore Particles"
LIQUID = {".ply": "simcore Liquid", ".obj": "simcore Liquid OBJ"}
PHASE_MATERIALS = ("Granular Material", "Dust Material", "Liquid Material")  # by phase 0, 1, 2
#: Stamped on the groups; a file holding an older group gets a new one next to it.
VERSION = 1
#: The groups changed since VERSION: the liquid's 2 has the velocity attribute, the
#: particles' 2 the Liquid Particles switch.
VERSIONS = {LIQUID[".ply"]: 2, PARTICLES: 2}


def input_identifier(group, name: str) -> str:
    """The key of the group's input ``name`` on a modifier (``modifier[key]``)."""
    return group.interface.items_tree[name].identifier


def has_input(group, name: str) -> bool:
    """Whether the group has the input ``name`` (an older version of it may not)."""
    item = group.interface.items_tree.get(name)
    return item is not None and getattr(item, "in_out", None) == "INPUT"


def set_inputs(modifier, **values) -> None:
    """Set a modifier's group inputs by their names (underscores for spaces)."""
    for name, value in values.items():
        modifier[input_identifier(modifier.node_group, name.replace("_", " "))] = value
    modifier.id_data.update_tag()  # setting an ID property does not re-evaluate by itself


def particles_group():
    group = _existing(PARTICLES)
    if group is not None:
        return group
    group = _new_group(PARTICLES)
    interface = group.interface
    _socket(interface, "Display Fraction", "NodeSocketFloat", 1.0, 0.0, 1.0, subtype="FACTOR",
            description="The share of particles shown: the same ones on every frame")
    _socket(interface, "Radius Scale", "NodeSocketFloat", 1.0, 0.0, 100.0,
            description="Scales each particle's radius attribute")
    for name in PHASE_MATERIALS:
        _socket(interface, name, "NodeSocketMaterial")
    _socket(interface, "Liquid Particles", "NodeSocketBool", True,
            description="Show the particles in the liquid phase (off where the liquid surface mesh shows them)")
    build = _Builder(group)
    mesh = build.frame_file("GeometryNodeImportPLY", "Mesh")

    store = build.velocity(mesh)

    keep = build.node("FunctionNodeRandomValue", data_type="BOOLEAN")
    build.link(build.group_in["Display Fraction"], build.enabled(keep.inputs, "Probability"))
    build.link(build.attribute("id"), keep.inputs["ID"])
    keep.inputs["Seed"].default_value = 7
    drop = build.node("FunctionNodeBooleanMath", operation="NOT")
    build.link(build.enabled(keep.outputs, "Value"), drop.inputs[0])
    delete = build.node("GeometryNodeDeleteGeometry", domain="POINT")
    build.link(store.outputs["Geometry"], delete.inputs["Geometry"])
    build.link(drop.outputs[0], delete.inputs["Selection"])

    radius = build.node("ShaderNodeMath", operation="MULTIPLY")
    build.link(build.attribute("radius"), radius.inputs[0])
    build.link(build.group_in["Radius Scale"], radius.inputs[1])
    points = build.node("GeometryNodeMeshToPoints", mode="VERTICES")
    build.link(delete.outputs["Geometry"], points.inputs["Mesh"])
    build.link(radius.outputs[0], points.inputs["Radius"])

    # A point cloud has one material, so each phase becomes its own instance.
    instances = build.node("GeometryNodeGeometryToInstance")
    phase = build.attribute("phase")
    for number, name in enumerate(PHASE_MATERIALS):
        other = build.node("FunctionNodeCompare", data_type="FLOAT", operation="NOT_EQUAL")
        build.link(phase, other.inputs["A"])
        other.inputs["B"].default_value = float(number)
        other.inputs["Epsilon"].default_value = 0.5
        drop_phase = other.outputs["Result"]
        if name == "Liquid Material":  # all of them, when the liquid particles are switched off
            hidden = build.node("FunctionNodeBooleanMath", operation="NOT")
            build.link(build.group_in["Liquid Particles"], hidden.inputs[0])
            either = build.node("FunctionNodeBooleanMath", operation="OR")
            build.link(drop_phase, either.inputs[0])
            build.link(hidden.outputs[0], either.inputs[1])
            drop_phase = either.outputs[0]
        only = build.node("GeometryNodeDeleteGeometry", domain="POINT")
        build.link(points.outputs["Points"], only.inputs["Geometry"])
        build.link(drop_phase, only.inputs["Selection"])
        material = build.node("GeometryNodeSetMaterial")
        build.link(only.outputs["Geometry"], material.inputs["Geometry"])
        build.link(build.group_in[name], material.inputs["Material"])
        build.link(material.outputs["Geometry"], instances.inputs["Geometry"])
    build.output(instances.outputs["Instances"])
    return group


def liquid_group(suffix: str):
    """The liquid surface group for ``.ply`` or ``.obj`` files."""
    name = LIQUID[suffix]
    group = _existing(name)
    if group is not None:
        return group
    group = _new_group(name)
    _socket(group.interface, "Liquid Material", "NodeSocketMaterial")
    build = _Builder(group)
    if suffix == ".obj":
        realize = build.node("GeometryNodeRealizeInstances")
        build.link(build.frame_file("GeometryNodeImportOBJ", "Instances"), realize.inputs["Geometry"])
        mesh = realize.outputs["Geometry"]
    else:
        mesh = build.frame_file("GeometryNodeImportPLY", "Mesh")
        # The velocity only where the file has it: a mesh without vx vy vz gets no velocity
        # attribute, rather than one of zeros that would switch motion blur off.
        vx = build.node("GeometryNodeInputNamedAttribute", data_type="FLOAT")
        vx.inputs["Name"].default_value = "vx"
        exists = build.node("GeometryNodeAttributeStatistic", data_type="FLOAT", domain="POINT")
        build.link(mesh, exists.inputs["Geometry"])
        build.link(vx.outputs["Exists"], build.enabled(exists.inputs, "Attribute"))
        with_velocity = build.node("GeometryNodeSwitch", input_type="GEOMETRY")
        build.link(build.enabled(exists.outputs, "Max"), with_velocity.inputs["Switch"])  # 1: it exists
        build.link(mesh, with_velocity.inputs["False"])
        build.link(build.velocity(mesh).outputs["Geometry"], with_velocity.inputs["True"])
        mesh = with_velocity.outputs["Output"]
    smooth = build.node("GeometryNodeSetShadeSmooth")
    build.link(mesh, smooth.inputs[0])
    material = build.node("GeometryNodeSetMaterial")
    build.link(smooth.outputs[0], material.inputs["Geometry"])
    build.link(build.group_in["Liquid Material"], material.inputs["Material"])
    build.output(material.outputs["Geometry"])
    return group


def _existing(name: str):
    """The group this version of the add-on built as ``name`` (an artist may have edited it)."""
    return next((group for group in bpy.data.node_groups if group.get("simcore") == _stamp(name)), None)


def _stamp(name: str) -> str:
    return f"{name} v{VERSIONS.get(name, VERSION)}"


def _new_group(name: str):
    group = bpy.data.node_groups.new(name, "GeometryNodeTree")
    group["simcore"] = _stamp(name)  # what built it, for _existing
    interface = group.interface
    interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    _socket(interface, "Files", "NodeSocketString",
            description="The cache files: {frame:04d} stands for the frame number ('//' is the .blend's folder)")
    _socket(interface, "First Frame", "NodeSocketInt", 1, description="The first baked frame")
    _socket(interface, "Last Frame", "NodeSocketInt", 0,
            description="The last baked frame; below First Frame nothing is loaded")
    return group


def _socket(interface, name, socket_type, default=None, low=None, high=None, subtype=None, description=""):
    socket = interface.new_socket(name, in_out="INPUT", socket_type=socket_type)
    socket.description = description
    if subtype:
        socket.subtype = subtype
    if default is not None:
        socket.default_value = default
    if low is not None:
        socket.min_value, socket.max_value = low, high
    return socket


class _Builder:
    """Adds nodes and links to a group whose interface is already declared."""

    def __init__(self, group):
        self.group = group
        self.group_in = group.nodes.new("NodeGroupInput").outputs
        self.group_out = group.nodes.new("NodeGroupOutput")

    def node(self, kind: str, **settings):
        node = self.group.nodes.new(kind)
        for key, value in settings.items():
            setattr(node, key, value)
        return node

    def link(self, source, target) -> None:
        self.group.links.new(source, target)

    @staticmethod
    def enabled(sockets, name: str):
        """The socket ``name`` of the node's current data type (several share a name)."""
        return next(socket for socket in sockets if socket.name == name and socket.enabled)

    def attribute(self, name: str):
        node = self.node("GeometryNodeInputNamedAttribute", data_type="FLOAT")
        node.inputs["Name"].default_value = name
        return self.enabled(node.outputs, "Attribute")

    def velocity(self, geometry):
        """A Store Named Attribute node giving ``geometry`` the vector ``velocity`` (m/s) from its
        point attributes ``vx vy vz``, which Cycles uses for motion blur."""
        velocity = self.node("ShaderNodeCombineXYZ")
        for axis, name in zip("XYZ", ("vx", "vy", "vz")):
            self.link(self.attribute(name), velocity.inputs[axis])
        store = self.node("GeometryNodeStoreNamedAttribute", data_type="FLOAT_VECTOR", domain="POINT")
        store.inputs["Name"].default_value = "velocity"
        self.link(geometry, store.inputs["Geometry"])
        self.link(velocity.outputs["Vector"], self.enabled(store.inputs, "Value"))
        return store

    def frame_file(self, importer: str, output: str):
        """The geometry of this frame's file, or nothing when no frame is baked."""
        time = self.node("GeometryNodeInputSceneTime")
        clamp = self.node("ShaderNodeClamp")
        self.link(time.outputs["Frame"], clamp.inputs["Value"])
        self.link(self.group_in["First Frame"], clamp.inputs["Min"])
        self.link(self.group_in["Last Frame"], clamp.inputs["Max"])
        frame = self.node("FunctionNodeFloatToInt", rounding_mode="ROUND")
        self.link(clamp.outputs["Result"], frame.inputs[0])
        path = self.node("FunctionNodeFormatString")
        path.format_items.new("INT", "frame")
        self.link(self.group_in["Files"], path.inputs["Format"])
        self.link(frame.outputs[0], path.inputs["frame"])
        reader = self.node(importer)
        self.link(path.outputs["String"], reader.inputs["Path"])
        baked = self.node("FunctionNodeCompare", data_type="INT", operation="GREATER_EQUAL")
        self.link(self.group_in["Last Frame"], self.enabled(baked.inputs, "A"))
        self.link(self.group_in["First Frame"], self.enabled(baked.inputs, "B"))
        switch = self.node("GeometryNodeSwitch", input_type="GEOMETRY")
        self.link(baked.outputs["Result"], switch.inputs["Switch"])
        self.link(reader.outputs[output], switch.inputs["True"])
        return switch.outputs["Output"]

    def output(self, geometry) -> None:
        self.link(geometry, self.group_out.inputs["Geometry"])
