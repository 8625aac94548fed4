"""The liquid surface (simcore/solver/surface.py) and its files (simcore/io/liquid_mesh.py): closed,
outward meshes of the volume of seeded balls, clipping by colliders and domain walls, vertex
velocities, the PLY layer's layout, errors and atomic writes, and Blender importing the files
(bpy in a subprocess).

Run as a script (``python tests/solver/test_surface.py blender '{json}'``) this file is the Blender
side of the last test: it prints one line ``BLENDER-RESULT {json}``. Taichi is imported only by
the ``surface`` fixture, so that the Blender side never loads it.
"""

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simcore.io.liquid_mesh import LiquidMesh, LiquidMeshFileError, read_liquid_mesh, write_liquid_mesh

DX = 0.05
SHAPE = (32, 32, 32)  # a 1.6 m domain whose min corner is the origin
PPC = 8
RADIUS = (3.0 * DX**3 / (4.0 * math.pi * PPC)) ** (1.0 / 3.0)  # what the bake passes: 0.31 dx
BALL = 8 * DX
CENTRE = np.array([0.813, 0.797, 0.805])
MARKER = "BLENDER-RESULT "

needs_bpy = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")


@pytest.fixture(scope="module")
def surface(taichi_cpu):
    import simcore.solver.surface

    return simcore.solver.surface


# -- particles and solids --------------------------------------------------------------------------
def seeded_ball(centre=CENTRE, radius: float = BALL, seed: int = 0) -> np.ndarray:
    """Particles seeded as the emitters do: one jittered point in each of the 2 x 2 x 2 sub-cells
    of every cell, kept inside the ball (float32, world)."""
    rng = np.random.default_rng(seed)
    lo = np.floor((centre - radius) / DX).astype(int) - 1
    hi = np.ceil((centre + radius) / DX).astype(int) + 1
    cells = np.stack(np.meshgrid(*(np.arange(a, b) for a, b in zip(lo, hi)), indexing="ij"), axis=-1)
    sub = np.stack(np.meshgrid(*[np.arange(2)] * 3, indexing="ij"), axis=-1).reshape(1, -1, 3)
    cells = cells.reshape(-1, 1, 3)
    points = ((cells + (sub + rng.random((len(cells), PPC, 3))) / 2) * DX).reshape(-1, 3)
    return points[np.linalg.norm(points - centre, axis=1) < radius].astype(np.float32)


def cell_centres() -> np.ndarray:
    return (np.stack(np.meshgrid(*(np.arange(n) for n in SHAPE), indexing="ij"), axis=-1) + 0.5) * DX


def wall_distance(x: np.ndarray) -> np.ndarray:
    """Signed distance to the domain walls (positive inside the domain)."""
    return np.minimum(x, np.asarray(SHAPE) * DX - x).min(axis=-1)


BOX_LO, BOX_HI = np.array([1.0, 0.2, 0.2]), np.array([1.5, 1.4, 1.4])  # a collider filling x > 1 m


def box_distance(x: np.ndarray) -> np.ndarray:
    """Exact signed distance to the box collider (negative inside)."""
    q = np.abs(x - (BOX_LO + BOX_HI) / 2) - (BOX_HI - BOX_LO) / 2
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


# -- mesh checks -----------------------------------------------------------------------------------
def assert_closed_manifold(mesh: LiquidMesh) -> None:
    """Every undirected edge in exactly two triangles, every directed edge in one (a consistent
    orientation), no triangle repeating a vertex or of zero area, outward normals."""
    t = mesh.triangles.astype(np.int64)
    assert len(t) > 0
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    _, directed_counts = np.unique(directed, axis=0, return_counts=True)
    _, edge_counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert directed_counts.max() == 1, "an edge is used twice in the same direction"
    assert edge_counts.min() == edge_counts.max() == 2, "an edge is not shared by exactly two triangles"
    assert np.all((t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 2] != t[:, 0]))
    p = mesh.vertices.astype(np.float64)
    area = np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1) / 2
    assert area.min() > 0.0
    assert np.unique(t).size == len(p), "a vertex belongs to no triangle"
    assert mesh.volume() > 0.0  # outward normals


# -- the SDF and the mesh --------------------------------------------------------------------------
@pytest.mark.parametrize("refinement, adaptivity, tolerance", [
    (1, 0.0, 0.05), (2, 0.0, 0.05), (2, 0.2, 0.05), (2, 0.5, 0.10), (1, 0.5, 0.15),
])
def test_a_still_ball_gives_a_closed_mesh_of_its_volume(surface, refinement, adaptivity, tolerance):
    points = seeded_ball()
    mesh = surface.build_liquid_mesh(points, None, RADIUS, (0, 0, 0), DX, SHAPE, refinement=refinement,
                                     adaptivity=adaptivity)
    assert mesh.vertices.dtype == np.float32 and mesh.triangles.dtype == np.int32 and mesh.velocities is None
    assert_closed_manifold(mesh)
    ball = 4.0 / 3.0 * math.pi * BALL**3
    assert mesh.volume() == pytest.approx(ball, rel=tolerance)
    # The surface is the ball's: every vertex within a cell of the sphere.
    distance = np.linalg.norm(mesh.vertices - CENTRE, axis=1)
    assert np.abs(distance - BALL).max() < DX


def test_adaptivity_keeps_the_surface_with_fewer_triangles(surface):
    points = seeded_ball()
    fine, coarse = (surface.build_liquid_mesh(points, None, RADIUS, (0, 0, 0), DX, SHAPE, adaptivity=a)
                    for a in (0.0, 0.5))
    assert len(coarse.triangles) < 0.3 * len(fine.triangles)


def test_refinement_resolves_the_surface_finer(surface):
    points = seeded_ball()
    counts = [len(surface.build_liquid_mesh(points, None, RADIUS, (0, 0, 0), DX, SHAPE, refinement=n).triangles)
              for n in (1, 2, 3)]
    assert counts[0] < counts[1] < counts[2]
    assert counts[2] / counts[0] == pytest.approx(9.0, rel=0.2)  # triangles scale with h^-2


def test_the_mesh_is_deterministic(surface):
    points = seeded_ball()
    velocities = np.random.default_rng(3).normal(size=points.shape).astype(np.float32)
    first, second = (surface.build_liquid_mesh(points, velocities, RADIUS, (0, 0, 0), DX, SHAPE) for _ in range(2))
    for a, b in [(first.vertices, second.vertices), (first.triangles, second.triangles),
                 (first.velocities, second.velocities)]:
        np.testing.assert_array_equal(a, b)


def test_particle_order_does_not_change_the_surface(surface):
    points = seeded_ball()
    shuffled = points[np.random.default_rng(7).permutation(len(points))]
    a, b = (surface.build_liquid_mesh(p, None, RADIUS, (0, 0, 0), DX, SHAPE) for p in (points, shuffled))
    assert len(a.vertices) == len(b.vertices) and len(a.triangles) == len(b.triangles)
    assert a.volume() == pytest.approx(b.volume(), rel=1e-5)


def test_a_collider_clips_the_surface(surface):
    centre = np.array([1.0 - 0.6 * BALL, 0.8, 0.8])  # the ball overlaps the box by 0.4 of its radius
    points = seeded_ball(centre)
    points = points[box_distance(points) > -0.5 * DX]  # particles at most half a cell inside, as after a step
    solid = np.minimum(wall_distance(cell_centres()), box_distance(cell_centres())).astype(np.float32)
    for refinement in (1, 2):
        h = DX / refinement
        unclipped = surface.build_liquid_mesh(points, None, RADIUS, (0, 0, 0), DX, SHAPE, refinement=refinement)
        mesh = surface.build_liquid_mesh(points, None, RADIUS, (0, 0, 0), DX, SHAPE, solid_phi=solid,
                                         refinement=refinement)
        assert box_distance(unclipped.vertices.astype(np.float64)).min() < -0.5 * h  # it would poke in
        assert box_distance(mesh.vertices.astype(np.float64)).min() > -0.1 * h
        assert_closed_manifold(mesh)
        # The clipped side is flat on the box's face: many vertices lie on it.
        assert np.count_nonzero(np.abs(mesh.vertices[:, 0] - BOX_LO[0]) < 0.25 * h) > 50


def test_the_domain_walls_clip_the_surface(surface):
    points = seeded_ball(np.array([0.8, 0.8, 0.5 * BALL]))
    points[:, 2] = np.maximum(points[:, 2], 0.02 * DX)  # pressed onto the floor, as the walls keep them
    walls = wall_distance(cell_centres()).astype(np.float32)
    h = DX / 2
    unclipped = surface.build_liquid_mesh(points, None, RADIUS, (0, 0, 0), DX, SHAPE)
    mesh = surface.build_liquid_mesh(points, None, RADIUS, (0, 0, 0), DX, SHAPE, solid_phi=walls)
    assert unclipped.vertices[:, 2].min() < -0.5 * h
    assert mesh.vertices[:, 2].min() > -0.1 * h
    assert_closed_manifold(mesh)


def test_a_moving_ball_carries_its_velocity_to_the_vertices(surface):
    points = seeded_ball()
    velocity = np.array([0.3, -1.2, 2.5], np.float32)
    mesh = surface.build_liquid_mesh(points, np.tile(velocity, (len(points), 1)), RADIUS, (0, 0, 0), DX, SHAPE)
    assert mesh.velocities.dtype == np.float32 and mesh.velocities.shape == mesh.vertices.shape
    assert np.abs(mesh.velocities - velocity).max() < 1e-5


def test_a_rotating_ball_gives_the_rigid_velocity_at_its_surface(surface):
    points = seeded_ball()
    omega = np.array([0.0, 0.0, 2.0])
    velocities = np.cross(omega, points - CENTRE).astype(np.float32)
    mesh = surface.build_liquid_mesh(points, velocities, RADIUS, (0, 0, 0), DX, SHAPE)
    expected = np.cross(omega, mesh.vertices - CENTRE)
    # A kernel-weighted average of a linear field, taken up to R inside: off by at most |omega| R.
    assert np.abs(mesh.velocities - expected).max() < np.linalg.norm(omega) * surface.SUPPORT_PER_RADIUS * RADIUS


def test_no_liquid_gives_the_empty_mesh(surface):
    for velocities in (None, np.zeros((0, 3), np.float32)):
        mesh = surface.build_liquid_mesh(np.zeros((0, 3), np.float32), velocities, RADIUS, (0, 0, 0), DX, SHAPE)
        assert mesh.vertices.shape == (0, 3) and mesh.triangles.shape == (0, 3) and mesh.volume() == 0.0
        assert (mesh.velocities is None) == (velocities is None)


def test_the_fine_grid_covers_only_the_particles(surface):
    points = seeded_ball(np.array([3.0, 3.0, 0.4]), radius=3 * DX)  # a drop in a 128^3 domain
    grid = surface.FineGrid.around(points, surface.SUPPORT_PER_RADIUS * RADIUS, (0, 0, 0), DX / 2)
    reach = surface.SUPPORT_PER_RADIUS * RADIUS / (DX / 2) + surface.MARGIN_POINTS + 1
    extent = (points.max(axis=0) - points.min(axis=0)) / (DX / 2)
    assert np.all(np.asarray(grid.shape) <= extent + 2 * reach + 1)
    assert np.prod(grid.shape) < 30**3  # the whole domain at refinement 2 would be 256^3
    # Voxel I's centre is the lattice point domain_min + (I + 0.5) h.
    np.testing.assert_allclose(grid.origin, (np.asarray(grid.lo) + 0.5) * DX / 2)
    mesh = surface.build_liquid_mesh(points, None, RADIUS, (0, 0, 0), DX, (128, 128, 128))
    assert_closed_manifold(mesh)


@pytest.mark.parametrize("change, message", [
    ({"refinement": 5}, "refinement must be an integer 1..4"),
    ({"adaptivity": 1.5}, "adaptivity must be in 0..1"),
    ({"solid_phi": np.zeros((4, 4, 4), np.float32)}, r"solid_phi must have the grid's shape \(32, 32, 32\)"),
    ({"velocities": np.zeros((3, 3), np.float32)}, "velocities must have the positions' shape"),
    ({"radius": 0.0}, "radius and dx must be positive"),
])
def test_bad_arguments_are_refused(surface, change, message):
    arguments = dict(positions=seeded_ball(), velocities=None, radius=RADIUS, domain_min=(0, 0, 0), dx=DX,
                     shape=SHAPE) | change
    with pytest.raises(ValueError, match=message):
        surface.build_liquid_mesh(**arguments)


def test_both_modules_share_the_mesh_type(surface):
    assert surface.LiquidMesh is LiquidMesh


def test_the_volume_is_signed_by_the_orientation():
    corners = np.array([[0, 0, 0], [2, 0, 0], [0, 3, 0], [0, 0, 4]], np.float32)
    outward = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert LiquidMesh(corners + 10.0, outward).volume() == pytest.approx(4.0, rel=1e-6)  # 2 * 3 * 4 / 6
    assert LiquidMesh(corners, outward[:, ::-1]).volume() == pytest.approx(-4.0, rel=1e-6)


# -- files -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ball_mesh(surface) -> LiquidMesh:
    points = seeded_ball()
    velocities = np.cross([0.0, 0.0, 2.0], points - CENTRE).astype(np.float32)
    return surface.build_liquid_mesh(points, velocities, RADIUS, (0, 0, 0), DX, SHAPE)


def test_the_file_round_trip_is_exact_and_deterministic(tmp_path, ball_mesh):
    path = write_liquid_mesh(tmp_path / "liquid" / "liquid_0003.ply", ball_mesh)
    assert path == tmp_path / "liquid" / "liquid_0003.ply"
    back = read_liquid_mesh(path)
    for a, b in [(back.vertices, ball_mesh.vertices), (back.triangles, ball_mesh.triangles),
                 (back.velocities, ball_mesh.velocities)]:
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    again = write_liquid_mesh(tmp_path / "again.ply", read_liquid_mesh(path))
    assert again.read_bytes() == path.read_bytes()
    without = LiquidMesh(ball_mesh.vertices, ball_mesh.triangles)
    assert read_liquid_mesh(write_liquid_mesh(tmp_path / "plain.ply", without)).velocities is None


def test_the_file_layout(tmp_path, ball_mesh):
    data = write_liquid_mesh(tmp_path / "liquid_0001.ply", ball_mesh).read_bytes()
    V, T = len(ball_mesh.vertices), len(ball_mesh.triangles)
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {V}\nproperty float x\nproperty float y\nproperty float z\n"
              "property float vx\nproperty float vy\nproperty float vz\n"
              f"element face {T}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    assert data.startswith(header) and len(data) == len(header) + 24 * V + 13 * T
    first_face = data[len(header) + 24 * V:][:13]
    assert first_face[0] == 3 and np.frombuffer(first_face[1:], "<i4").tolist() == ball_mesh.triangles[0].tolist()


def test_meshio_reads_the_file(tmp_path, ball_mesh):
    import meshio

    read = meshio.read(write_liquid_mesh(tmp_path / "liquid_0001.ply", ball_mesh))
    np.testing.assert_array_equal(np.asarray(read.points, np.float32), ball_mesh.vertices)
    (block,) = read.cells
    assert block.type == "triangle"
    np.testing.assert_array_equal(block.data, ball_mesh.triangles)
    for axis, name in enumerate(("vx", "vy", "vz")):
        np.testing.assert_array_equal(read.point_data[name], ball_mesh.velocities[:, axis])


@pytest.mark.parametrize("with_velocity", [False, True])
def test_an_empty_mesh_is_a_valid_file(tmp_path, with_velocity):
    import meshio

    path = write_liquid_mesh(tmp_path / "liquid_0001.ply", LiquidMesh.empty(with_velocity))
    back = read_liquid_mesh(path)
    assert back.vertices.shape == (0, 3) and back.triangles.shape == (0, 3)
    assert (back.velocities is not None) == with_velocity
    read = meshio.read(path)
    assert len(read.points) == 0 and sum(len(block.data) for block in read.cells) == 0


def test_writes_go_through_a_temporary_in_the_same_folder(tmp_path, monkeypatch, ball_mesh):
    real_replace, renamed = os.replace, []

    def recording_replace(source, target):
        renamed.append((Path(source), Path(target)))
        assert not Path(target).exists()  # nothing under the final name yet
        real_replace(source, target)

    monkeypatch.setattr(os, "replace", recording_replace)
    write_liquid_mesh(tmp_path / "liquid_0002.ply", ball_mesh)
    ((temporary, final),) = renamed
    assert final == tmp_path / "liquid_0002.ply" and temporary.parent == tmp_path
    assert temporary.name.startswith(".liquid_0002.ply.") and temporary.name.endswith(".tmp")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["liquid_0002.ply"]


def test_a_failed_write_keeps_the_previous_file_and_leaves_no_temporary(tmp_path, monkeypatch, ball_mesh):
    path = write_liquid_mesh(tmp_path / "liquid_0002.ply", ball_mesh)
    before = path.read_bytes()

    def crashing_replace(source, target):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", crashing_replace)
    with pytest.raises(OSError, match="disk full"):
        write_liquid_mesh(path, LiquidMesh.empty(False))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["liquid_0002.ply"]


def _ours(path: Path) -> bytes:
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    triangles = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return write_liquid_mesh(path, LiquidMesh(vertices, triangles)).read_bytes()


@pytest.mark.parametrize("make, message", [
    (None, "liquid mesh file not found: {path}"),
    (lambda data: b"solid stl\n" + data, "{path} is not a PLY file"),
    (lambda data: data.replace(b"binary_little_endian", b"ascii"),
     "{path} is not a simcore liquid mesh PLY (unexpected header)"),
    (lambda data: data.replace(b"property float z\n", b"property float z\nproperty float w\n"),
     "{path} is not a simcore liquid mesh PLY (unexpected header)"),
    (lambda data: data[:-5], "{path}: 4 vertices and 4 faces need 100 bytes after the header, found 95"),
    (lambda data: data + b"\0", "{path}: 4 vertices and 4 faces need 100 bytes after the header, found 101"),
    (lambda data: data[:-13] + b"\x04" + data[-12:], "{path}: a face is not a triangle"),
    (lambda data: data[:-4] + np.int32(9).tobytes(), "{path}: a face indexes a vertex outside 0..3"),
])
def test_read_errors_are_one_line_naming_the_file(tmp_path, make, message):
    path = tmp_path / "liquid_0001.ply"
    if make is not None:
        path.write_bytes(make(_ours(path)))
    with pytest.raises(LiquidMeshFileError) as raised:
        read_liquid_mesh(path)
    assert str(raised.value) == message.format(path=path)
    assert isinstance(raised.value, ValueError)


# -- Blender -----------------------------------------------------------------------------------------
@needs_bpy
def test_blender_imports_the_mesh_files(tmp_path, ball_mesh):
    path = write_liquid_mesh(tmp_path / "liquid_0001.ply", ball_mesh)
    empty = write_liquid_mesh(tmp_path / "liquid_0002.ply", LiquidMesh.empty(True))
    args = {"ply": str(path), "empty": str(empty)}
    proc = subprocess.run([sys.executable, __file__, "blender", json.dumps(args)], capture_output=True, text=True,
                          timeout=240)
    lines = [line for line in proc.stdout.splitlines() if line.startswith(MARKER)]
    assert proc.returncode == 0 and lines, proc.stdout[-2000:] + proc.stderr[-3000:]
    result = json.loads(lines[-1].removeprefix(MARKER))

    assert result["counts"] == [len(ball_mesh.vertices), len(ball_mesh.triangles)]
    np.testing.assert_array_equal(np.asarray(result["vertices"], np.float32), ball_mesh.vertices[:10])
    assert result["faces"] == ball_mesh.triangles[:10].tolist()  # same order, same winding
    np.testing.assert_array_equal(np.asarray(result["vx"], np.float32), ball_mesh.velocities[:10, 0])
    assert result["matrix_world"] == np.eye(4).tolist()  # world coordinates, Z up: no axis conversion
    assert result["outward"] == result["counts"][1]  # Blender's face normals point out of the ball
    # The empty frame: the Import PLY node (what the add-on's Geometry Nodes use) gives an empty mesh;
    # the import operator refuses a PLY with no vertices, and that is its only complaint.
    assert result["empty_counts"] == [0, 0]
    assert result["empty_operator"] in ("FINISHED", "Error: PLY Importer: failed importing, no vertices")


def blender_session(args: dict) -> dict:
    """In Blender: import the mesh with the PLY import operator and report its counts, first
    vertices, faces and vx; load the empty file through a Geometry Nodes Import PLY node."""
    import bpy
    import mathutils

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.ply_import(filepath=args["ply"])
    (liquid,) = bpy.context.scene.objects
    mesh = liquid.data
    vx = np.zeros(len(mesh.vertices), np.float32)
    mesh.attributes["vx"].data.foreach_get("value", vx)
    result = {"counts": [len(mesh.vertices), len(mesh.polygons)],
              "vertices": [list(v.co) for v in mesh.vertices[:10]],
              "faces": [list(p.vertices) for p in mesh.polygons[:10]],
              "vx": vx[:10].tolist(),
              "matrix_world": [list(row) for row in liquid.matrix_world]}
    centre = sum((v.co for v in mesh.vertices), mathutils.Vector()) / len(mesh.vertices)
    result["outward"] = sum(1 for p in mesh.polygons if p.normal.dot(p.center - centre) > 0.0)
    try:
        result["empty_operator"] = sorted(bpy.ops.wm.ply_import(filepath=args["empty"]))[0]
    except RuntimeError as exc:
        result["empty_operator"] = str(exc).strip().rstrip(".")
    result["empty_counts"] = import_ply_node(bpy, args["empty"])
    return result


def import_ply_node(bpy, path: str) -> list[int]:
    """Vertex and face counts of ``path`` loaded by a Geometry Nodes Import PLY node."""
    holder = bpy.data.objects.new("Holder", bpy.data.meshes.new("Holder"))
    bpy.context.scene.collection.objects.link(holder)
    group = bpy.data.node_groups.new("Import", "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    node = group.nodes.new("GeometryNodeImportPLY")
    node.inputs["Path"].default_value = path
    group.links.new(node.outputs[0], group.nodes.new("NodeGroupOutput").inputs[0])
    holder.modifiers.new("Import", "NODES").node_group = group
    evaluated = holder.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    return [len(evaluated.vertices), len(evaluated.polygons)]


if __name__ == "__main__":
    if sys.argv[1:2] != ["blender"]:
        sys.exit("usage: python tests/solver/test_surface.py blender '{json arguments}'")
    print(MARKER + json.dumps(blender_session(json.loads(sys.argv[2]))), flush=True)
