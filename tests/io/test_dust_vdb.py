"""The dust layer's files (simcore/io/vdb.py): values, sparsity, transform, atomic writes,
read errors, and Blender reading and rendering them (bpy in a subprocess).

Run as a script (``python tests/io/test_dust_vdb.py blender '{json}'``) this file is the
Blender side of the last test: it prints one line ``BLENDER-RESULT {json}``.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simcore.io.atomic import remove_stale_temporaries
from simcore.io.openvdb_shim import import_openvdb
from simcore.io.vdb import DustFileError, dust_transform, read_dust, write_dust

ORIGIN = (-0.5, -0.25, 0.1)
DX = 0.05
SHAPE = (20, 16, 12)
MARKER = "BLENDER-RESULT "

needs_bpy = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")


def cloud(seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A random cloud over part of the grid: about a fifth of the cells, with a few exactly zero
    velocities inside it and non-zero velocities outside it (which must not be written)."""
    rng = np.random.default_rng(seed)
    density = np.where(rng.random(SHAPE) < 0.2, rng.uniform(1e-4, 3.0, SHAPE), 0.0).astype(np.float32)
    velocity = rng.normal(0.0, 2.0, (*SHAPE, 3)).astype(np.float32)
    velocity[tuple(np.argwhere(density)[:5].T)] = 0.0
    return density, velocity


def grids(path: Path) -> dict:
    vdb = import_openvdb()
    return {grid.name: grid for grid in vdb.readAll(str(path))[0]}


# -- values and layout ---------------------------------------------------------------------------
def test_round_trip_keeps_density_and_velocity_exactly(tmp_path):
    density, velocity = cloud()
    path = write_dust(tmp_path / "dust" / "dust_0007.vdb", density, velocity, ORIGIN, DX)
    assert path == tmp_path / "dust" / "dust_0007.vdb" and path.is_file()
    frame = read_dust(path, SHAPE)
    np.testing.assert_array_equal(frame["density"], density)  # float32 in, float32 out: bit for bit
    inside = (density > 0)[..., None]
    np.testing.assert_array_equal(frame["velocity"], np.where(inside, velocity, 0.0))
    np.testing.assert_allclose(frame["origin"], ORIGIN, rtol=0, atol=1e-12)
    assert frame["dx"] == pytest.approx(DX, rel=1e-12)
    # Without a shape, the arrays end just past the last active voxel.
    last = np.argwhere(density).max(axis=0) + 1
    assert read_dust(path)["density"].shape == tuple(last)


def test_only_the_cloud_is_active_and_the_tree_is_pruned(tmp_path):
    density, velocity = cloud()
    path = write_dust(tmp_path / "dust_0001.vdb", density, velocity, ORIGIN, DX)
    found = grids(path)
    assert sorted(found) == ["density", "velocity"]
    dens, vel = found["density"], found["velocity"]
    assert (type(dens).__name__, type(vel).__name__) == ("FloatGrid", "Vec3SGrid")
    assert dens.gridClass == "fog volume" and dens.background == 0.0 and vel.background == (0.0, 0.0, 0.0)
    assert dens.activeVoxelCount() == np.count_nonzero(density) > 0
    moving = (density > 0) & np.any(velocity != 0, axis=-1)  # zero velocities read as the background
    assert vel.activeVoxelCount() == np.count_nonzero(moving) == np.count_nonzero(density) - 5


def test_a_small_cloud_in_a_large_domain_is_a_few_leaves(tmp_path):
    density = np.zeros((128, 128, 128), np.float32)
    density[40:44, 60:64, 3:5] = 0.5  # 32 voxels, inside one 8^3 leaf
    velocity = np.zeros((*density.shape, 3), np.float32)
    velocity[..., 0] = 1.0  # everywhere: only the cloud's voxels are kept
    found = grids(write_dust(tmp_path / "dust_0001.vdb", density, velocity, (0, 0, 0), 0.01))
    assert found["density"].activeVoxelCount() == found["velocity"].activeVoxelCount() == 32
    assert found["density"].leafCount() == found["velocity"].leafCount() == 1
    assert (tmp_path / "dust_0001.vdb").stat().st_size < 100_000  # the dense density alone is 8 MB


def test_voxel_centres_are_the_cell_centres(tmp_path):
    density, velocity = cloud()
    found = grids(write_dust(tmp_path / "dust_0001.vdb", density, velocity, ORIGIN, DX))
    for grid in found.values():
        transform = grid.transform
        np.testing.assert_allclose(transform.voxelSize(), (DX, DX, DX), rtol=1e-12)
        for ijk in [(0, 0, 0), (3, 7, 11), (19, 15, 0)]:
            centre = np.asarray(ORIGIN) + (np.asarray(ijk) + 0.5) * DX
            np.testing.assert_allclose(transform.indexToWorld(ijk), centre, rtol=0, atol=1e-12)
            # a voxel spans exactly its cell: the cell's corners are half a voxel from the centre
            corner = np.asarray(ORIGIN) + np.asarray(ijk) * DX
            np.testing.assert_allclose(transform.worldToIndex(tuple(corner)), np.asarray(ijk) - 0.5, atol=1e-9)
    low, high = found["density"].evalActiveVoxelBoundingBox()
    assert (low, high) == (tuple(np.argwhere(density).min(axis=0)), tuple(np.argwhere(density).max(axis=0)))
    assert dust_transform(ORIGIN, DX).indexToWorld((0, 0, 0)) == pytest.approx(np.add(ORIGIN, DX / 2))


def test_an_empty_cloud_is_a_valid_file_with_two_empty_grids(tmp_path):
    path = write_dust(tmp_path / "dust_0003.vdb", np.zeros(SHAPE, np.float32), np.zeros((*SHAPE, 3), np.float32),
                      ORIGIN, DX)
    found = grids(path)
    assert sorted(found) == ["density", "velocity"]
    assert found["density"].activeVoxelCount() == found["velocity"].activeVoxelCount() == 0
    assert found["density"].gridClass == "fog volume"
    frame = read_dust(path)
    assert frame["density"].shape == (0, 0, 0) and frame["velocity"].shape == (0, 0, 0, 3)
    np.testing.assert_allclose(frame["origin"], ORIGIN, atol=1e-12)  # the transform is kept, even empty
    assert not read_dust(path, SHAPE)["density"].any()


# -- atomic writes -------------------------------------------------------------------------------
def test_writes_go_through_a_temporary_in_the_same_folder(tmp_path, monkeypatch):
    vdb = import_openvdb()
    real_write, written = vdb.write, []

    def recording_write(filename, **kwargs):
        written.append(Path(filename))
        assert not (tmp_path / "dust_0002.vdb").exists()  # nothing under the final name yet
        real_write(filename, **kwargs)

    monkeypatch.setattr(vdb, "write", recording_write)
    density, velocity = cloud()
    write_dust(tmp_path / "dust_0002.vdb", density, velocity, ORIGIN, DX)
    (temporary,) = written
    assert temporary.parent == tmp_path
    assert temporary.name.startswith(".dust_0002.vdb.") and temporary.name.endswith(".tmp")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dust_0002.vdb"]
    assert oct((tmp_path / "dust_0002.vdb").stat().st_mode & 0o777) == oct(0o644)


def test_a_failed_write_keeps_the_previous_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    density, velocity = cloud()
    path = write_dust(tmp_path / "dust_0002.vdb", density, velocity, ORIGIN, DX)
    before = path.read_bytes()
    vdb = import_openvdb()

    def crashing_write(filename, **kwargs):
        Path(filename).write_bytes(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(vdb, "write", crashing_write)
    with pytest.raises(OSError, match="disk full"):
        write_dust(path, 2 * density, velocity, ORIGIN, DX)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dust_0002.vdb"]


def test_stale_dust_temporaries_are_swept(tmp_path):
    stale = tmp_path / "dust" / ".dust_0004.vdb.k2j4.tmp"  # what a killed bake leaves
    stale.parent.mkdir()
    stale.write_bytes(b"partial")
    assert remove_stale_temporaries(tmp_path, names=("dust_",)) == [stale]


@pytest.mark.parametrize("change, message", [
    (lambda d, v: (d[0], v), r"density must be a 3-D array \(nx, ny, nz\); got shape \(16, 12\)"),
    (lambda d, v: (d, v[..., :2]), r"velocity must have shape \(20, 16, 12, 3\) .*; got \(20, 16, 12, 2\)"),
    (lambda d, v: (np.where(d > 0, np.nan, d), v), r"dust density has \d+ non-finite values"),
])
def test_bad_arrays_are_refused(tmp_path, change, message):
    with pytest.raises(ValueError, match=message):
        write_dust(tmp_path / "dust_0001.vdb", *change(*cloud()), ORIGIN, DX)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("origin, dx, message", [
    ((0, 0), DX, "origin must be 3 finite numbers"),
    (ORIGIN, 0.0, "dx must be a positive number"),
    (ORIGIN, float("nan"), "dx must be a positive number"),
])
def test_bad_placement_is_refused(tmp_path, origin, dx, message):
    with pytest.raises(ValueError, match=message):
        write_dust(tmp_path / "dust_0001.vdb", *cloud(), origin, dx)


# -- read errors ---------------------------------------------------------------------------------
def only_density(path: Path) -> None:
    """A VDB with just a density grid (no velocity)."""
    vdb = import_openvdb()
    grid = vdb.FloatGrid()
    grid.name = "density"
    vdb.write(str(path), grids=[grid])


def velocity_named_density(path: Path) -> None:
    vdb = import_openvdb()
    wrong, velocity = vdb.Vec3SGrid(), vdb.Vec3SGrid()
    wrong.name, velocity.name = "density", "velocity"
    vdb.write(str(path), grids=[wrong, velocity])


@pytest.mark.parametrize("make, message", [
    (None, "dust file not found: {path}"),
    (lambda p: p.write_bytes(b"not a vdb " * 20), "{path} is not a readable OpenVDB file: not a VDB file"),
    (only_density, "{path} has no Vec3SGrid named 'velocity' (grids: density (FloatGrid))"),
    (velocity_named_density, "{path} has no FloatGrid named 'density' (grids: density (Vec3SGrid), "
                             "velocity (Vec3SGrid))"),
])
def test_read_errors_are_one_line_naming_the_file(tmp_path, make, message):
    path = tmp_path / "dust_0001.vdb"
    if make is not None:
        make(path)
    with pytest.raises(DustFileError) as raised:
        read_dust(path)
    assert str(raised.value) == message.format(path=path)
    assert isinstance(raised.value, ValueError)


# -- Blender -------------------------------------------------------------------------------------
BLOCK = (slice(6, 14), slice(4, 12), slice(2, 10))  # an 8^3 voxel block of dust


def block_cloud() -> tuple[np.ndarray, np.ndarray]:
    density = np.zeros(SHAPE, np.float32)
    density[BLOCK] = 40.0  # kg/m^3: a thick cloud, 0.4 m across
    velocity = np.zeros((*SHAPE, 3), np.float32)
    velocity[..., 2] = 0.5
    return density, velocity


@needs_bpy
def test_blender_reads_the_grids_in_place_and_renders_the_cloud(tmp_path):
    density, velocity = block_cloud()
    path = write_dust(tmp_path / "dust_0001.vdb", density, velocity, ORIGIN, DX)
    empty = write_dust(tmp_path / "dust_0002.vdb", 0 * density, velocity, ORIGIN, DX)
    args = {"vdb": str(path), "empty": str(empty), "origin": ORIGIN, "dx": DX, "shape": SHAPE,
            "out": str(tmp_path / "dust.png")}
    proc = subprocess.run([sys.executable, __file__, "blender", json.dumps(args)], capture_output=True, text=True,
                          timeout=240)
    lines = [line for line in proc.stdout.splitlines() if line.startswith(MARKER)]
    assert proc.returncode == 0 and lines, proc.stdout[-2000:] + proc.stderr[-3000:]
    result = json.loads(lines[-1].removeprefix(MARKER))

    assert result["grids"] == result["empty_grids"] == [["density", "FLOAT"], ["velocity", "VECTOR_FLOAT"]]
    expected_matrix = np.diag([DX, DX, DX, 1.0])
    expected_matrix[:3, 3] = np.add(ORIGIN, DX / 2)  # index (0,0,0) -> the first cell's centre
    np.testing.assert_allclose(result["matrix"], expected_matrix, atol=1e-6)
    # Blender's Sample Grid at every cell centre gives back the cell's density: the voxel count
    # and the cloud's bounds in world space are the simulation's.
    sampled = np.asarray(result["sampled"], dtype=np.float32).reshape(SHAPE)
    np.testing.assert_allclose(sampled, density, rtol=1e-5, atol=1e-5)
    assert np.count_nonzero(sampled > 1.0) == 8 ** 3

    image = np.asarray(result["pixels"])  # (64, 64) luminance, rows from the bottom, 0..1
    cloud_pixels, background = image[np.asarray(result["cloud_mask"])], image[np.asarray(result["clear_mask"])]
    assert len(cloud_pixels) > 100 and len(background) > 1000
    assert background.max() < 0.02  # the dark world
    assert cloud_pixels.mean() > background.mean() + 0.1, (cloud_pixels.mean(), background.mean())


def blender_session(args: dict) -> dict:
    """In Blender: load the VDB as a Volume object, report its grids and transform (and the
    empty frame's grids), sample the density at every cell centre with Geometry Nodes, and
    render it with a Principled Volume."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    volume = bpy.data.volumes.new("Dust")
    volume.filepath = args["vdb"]
    dust = bpy.data.objects.new("Dust", volume)
    scene.collection.objects.link(dust)
    volume.grids.load()
    result = {"grids": [[grid.name, grid.data_type] for grid in volume.grids],
              "matrix": [list(row) for row in volume.grids["density"].matrix_object]}
    empty = bpy.data.volumes.new("Empty")
    empty.filepath = args["empty"]
    assert empty.grids.load(), empty.grids.error_message
    result["empty_grids"] = [[grid.name, grid.data_type] for grid in empty.grids]
    centres = cell_centres(args["origin"], args["dx"], args["shape"])
    result["sampled"] = sample_density(bpy, dust, centres).tolist()
    volume.materials.append(principled_volume(bpy))
    inside = centres[np.asarray(result["sampled"]) > 1.0]
    low, high = inside.min(axis=0) - args["dx"] / 2, inside.max(axis=0) + args["dx"] / 2
    camera = dark_stage(bpy, scene, (low + high) / 2)
    result["pixels"] = render_luminance(bpy, scene, args["out"]).tolist()
    result["cloud_mask"], result["clear_mask"] = screen_masks(scene, camera, low, high)
    return result


def cell_centres(origin, dx: float, shape) -> np.ndarray:
    index = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), axis=-1).reshape(-1, 3)
    return np.asarray(origin) + (index + 0.5) * dx


def sample_density(bpy, dust, points: np.ndarray) -> np.ndarray:
    """The ``density`` grid of ``dust`` sampled at ``points`` by Get Named Grid + Sample Grid."""
    mesh = bpy.data.meshes.new("Probe")
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", points.astype(np.float32).ravel())
    probe = bpy.data.objects.new("Probe", mesh)
    bpy.context.scene.collection.objects.link(probe)
    group = bpy.data.node_groups.new("Sample Dust", "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    info = nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = dust
    info.transform_space = "RELATIVE"
    grid = nodes.new("GeometryNodeGetNamedGrid")
    grid.data_type = "FLOAT"
    grid.inputs["Name"].default_value = "density"
    sample = nodes.new("GeometryNodeSampleGrid")
    sample.data_type = "FLOAT"
    store = nodes.new("GeometryNodeStoreNamedAttribute")
    store.data_type = "FLOAT"
    store.inputs["Name"].default_value = "sampled"
    links.new(info.outputs["Geometry"], grid.inputs["Volume"])
    links.new(grid.outputs["Grid"], sample.inputs["Grid"])
    links.new(nodes.new("GeometryNodeInputPosition").outputs[0], sample.inputs["Position"])
    links.new(nodes.new("NodeGroupInput").outputs[0], store.inputs["Geometry"])
    links.new(sample.outputs["Value"], store.inputs["Value"])
    links.new(store.outputs[0], nodes.new("NodeGroupOutput").inputs[0])
    probe.modifiers.new("Sample", "NODES").node_group = group
    evaluated = probe.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    values = np.zeros(len(evaluated.vertices), np.float32)
    evaluated.attributes["sampled"].data.foreach_get("value", values)
    bpy.data.objects.remove(probe)
    return values


def principled_volume(bpy):
    """A Principled Volume with its defaults: it reads the grid named ``density``."""
    material = bpy.data.materials.new("Dust")
    nodes = material.node_tree.nodes
    nodes.remove(nodes["Principled BSDF"])
    volume = nodes.new("ShaderNodeVolumePrincipled")
    assert volume.inputs["Density Attribute"].default_value == "density"
    volume.inputs["Color"].default_value = (0.8, 0.7, 0.55, 1.0)
    material.node_tree.links.new(volume.outputs["Volume"], nodes["Material Output"].inputs["Volume"])
    return material


def dark_stage(bpy, scene, target):
    """A black world, a sun from the camera's side and a camera 1.3 m from ``target`` along -Y."""
    import math

    world = bpy.data.worlds.new("Dark")
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    scene.world = world
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 5.0
    sun.rotation_euler = (math.radians(40.0), 0.0, math.radians(20.0))
    scene.collection.objects.link(sun)
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.location = (target[0], target[1] - 1.3, target[2])
    camera.rotation_euler = (math.radians(90.0), 0.0, 0.0)
    scene.collection.objects.link(camera)
    scene.camera = camera
    return camera


def render_luminance(bpy, scene, path: str) -> np.ndarray:
    """Render 64x64 with Cycles on the CPU (8 samples, no denoising); the mean of R, G, B."""
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 8
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.render.resolution_x = scene.render.resolution_y = 64
    scene.render.resolution_percentage = 100
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(path)
    pixels = np.asarray(image.pixels[:], dtype=np.float64).reshape(64, 64, 4)
    return pixels[..., :3].mean(axis=-1)


def screen_masks(scene, camera, low, high, margin: float = 0.06) -> tuple[list, list]:
    """Pixel masks (rows from the bottom) well inside and well outside the box ``low..high``
    as the camera sees it."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    corners = [Vector((x, y, z)) for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])]
    uv = np.array([tuple(world_to_camera_view(scene, camera, corner))[:2] for corner in corners])
    (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
    u, v = np.meshgrid((np.arange(64) + 0.5) / 64, (np.arange(64) + 0.5) / 64)
    inside = (u > u0 + margin) & (u < u1 - margin) & (v > v0 + margin) & (v < v1 - margin)
    outside = (u < u0 - margin) | (u > u1 + margin) | (v < v0 - margin) | (v > v1 + margin)
    return inside.tolist(), outside.tolist()


if __name__ == "__main__":
    if sys.argv[1:2] != ["blender"]:
        sys.exit("usage: python tests/io/test_dust_vdb.py blender '{json arguments}'")
    print(MARKER + json.dumps(blender_session(json.loads(sys.argv[2]))), flush=True)
