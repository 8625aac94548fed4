"""Hostile meshes for emitters and colliders (docs/meshes.md): what is refused (one line,
exit 2, nothing written), what is repaired, how open and non-manifold meshes behave, and
meshes far bigger than the domain or with very many triangles."""

import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from support import CUBE_OBJ, SCENES, make_scene, write_scene

from simcore.commands.cli import main
from simcore.geometry.shapes import ColliderGeometry, mesh_level_set, plan_lattice
from simcore.io.meshfile import MeshFileError, count_open_edges, read_triangle_mesh
from simcore.scene import Collider, Keyframe, Shape, Transform


# -- building meshes ------------------------------------------------------------------------------
def box(lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """The 8 corners and 12 outward-wound triangles of an axis-aligned box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    points = np.array([np.where([i & 1, i >> 1 & 1, i >> 2 & 1], hi, lo) for i in range(8)])
    quads = [(0, 4, 6, 2), (1, 3, 7, 5), (0, 1, 5, 4), (2, 6, 7, 3), (0, 2, 3, 1), (4, 5, 7, 6)]
    return points, np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])


def plane(z: float, half: float, centre=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A square of side 2 * half at height z: one quad, two triangles, open."""
    cx, cy = centre
    points = np.array([[cx - half, cy - half, z], [cx + half, cy - half, z], [cx + half, cy + half, z],
                       [cx - half, cy + half, z]])
    return points, np.array([[0, 1, 2], [0, 2, 3]])


def joined(*meshes) -> tuple[np.ndarray, np.ndarray]:
    points, triangles, offset = [], [], 0
    for p, t in meshes:
        points.append(p)
        triangles.append(np.asarray(t) + offset)
        offset += len(p)
    return np.vstack(points), np.vstack(triangles)


def uv_sphere(rings: int, segments: int, radius: float = 0.4, centre=(0.5, 0.5, 0.5)):
    """A closed UV sphere of 2 * segments * (rings - 1) triangles, built with numpy."""
    theta = np.linspace(0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    points = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    points = np.vstack([points, [[0, 0, 1], [0, 0, -1]]]) * radius + np.asarray(centre)
    ring = lambda i: i * segments + np.arange(segments)  # noqa: E731
    step = lambda i: i * segments + (np.arange(segments) + 1) % segments  # noqa: E731
    top, bottom = len(points) - 2, len(points) - 1
    triangles = [np.stack([np.full(segments, top), ring(0), step(0)], 1),
                 np.stack([np.full(segments, bottom), step(rings - 2), ring(rings - 2)], 1)]
    for i in range(rings - 2):
        triangles += [np.stack([ring(i), ring(i + 1), step(i + 1)], 1),
                      np.stack([ring(i), step(i + 1), step(i)], 1)]
    return points, np.concatenate(triangles)


def write_obj(path: Path, points, triangles) -> Path:
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(points, float)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(triangles)]
    path.write_text("\n".join(lines) + "\n")
    return path


def mesh_shape(path: Path, **transform) -> Shape:
    return Shape("mesh", path=path, transform=Transform(**transform))


def reference_level_set(path: Path, h: float, band: int = 3):
    """The level set exactly as shapes.mesh_level_set made it before hostile meshes were
    handled (the whole mesh, no clipping, no shell): the closed-mesh baseline."""
    from simcore.io.openvdb_shim import import_openvdb

    vdb = import_openvdb()
    mesh = read_triangle_mesh(path)
    lo = np.floor(mesh.points.min(axis=0) / h).astype(int) - band - 1
    hi = np.ceil(mesh.points.max(axis=0) / h).astype(int) + band + 1
    grid = vdb.FloatGrid.createLevelSetFromPolygons(
        mesh.points.astype(np.float32), triangles=mesh.triangles.astype(np.uint32),
        transform=vdb.createLinearTransform(voxelSize=h), exBandWidth=float(band), inBandWidth=float(max(hi - lo)))
    values = np.zeros(tuple(hi - lo + 1), dtype=np.float32)
    grid.copyToArray(values, ijk=tuple(int(i) for i in lo))
    return values, lo


def lattice_points(level_set) -> np.ndarray:
    """Local positions (nx, ny, nz, 3) of the lattice points."""
    axes = [level_set.origin[a] + level_set.h * np.arange(n) for a, n in enumerate(level_set.values.shape)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


# -- 1. refused files ---------------------------------------------------------------------------
HOSTILE = {  # name: (file contents, words of the one-line reason)
    "empty.obj": (b"", "has no vertices and no faces"),
    "empty.stl": (b"", "has no vertices and no faces"),
    "empty.ply": (b"", "cannot read mesh"),
    "text.obj": (b"this is not\na mesh file\n", "no vertices and no faces"),
    "garbage.obj": (bytes(range(256)) * 4, "cannot read mesh"),
    "garbage.ply": (b"\xee\x01\x02garbage" * 40, "cannot read mesh"),
    "garbage.stl": (b"\x00\xff" * 300, "no vertices and no faces"),
    "points.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "has 3 vertices but no faces"),
    "points.ply": (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                   b"property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n", "has 3 vertices but no faces"),
    "no_vertices.obj": (b"f 1 2 3\n", "refer to vertices the file does not have (it has 0"),
    "out_of_range.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n", "1 of 2 triangles refer to vertices"),
    "relative.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n", "negative OBJ indices are not supported"),
    "out_of_range.ply": (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                         b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                         b"0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "refer to vertices the file does not have"),
    "nan.obj": (b"v 0 0 0\nv 1 0 0\nv 0 nan 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n",
                "1 of 4 vertices have NaN or infinite coordinates (first: vertex 3)"),
    "inf.obj": (b"v 0 0 0\nv inf 0 0\nv 0 -inf 0\nf 1 2 3\n", "2 of 3 vertices have NaN or infinite"),
    "degenerate.obj": (b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\n", "none of its 2 triangles has an area"),
}


@pytest.mark.parametrize("name", list(HOSTILE))
def test_hostile_files_are_refused_in_one_line(tmp_path, name):
    data, reason = HOSTILE[name]
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(MeshFileError) as err:
        read_triangle_mesh(path)
    message = str(err.value)
    assert len(message.splitlines()) == 1 and str(path) in message and reason in message, message


def test_missing_and_directory_mesh_files(tmp_path):
    (tmp_path / "folder.obj").mkdir()
    for path in (tmp_path / "nope.obj", tmp_path / "folder.obj"):
        with pytest.raises(MeshFileError, match="mesh file not found"):
            read_triangle_mesh(path)


SCENE = """
[scene]
name = "hostile"
frames = 2

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 1.0, 1.0]
resolution = 8

[materials.water]
kind = "liquid"
"""
EMITTER_BOX = """
[[emitters]]
material = "water"
shape = "box"
min = [0.1, 0.1, 0.1]
max = [0.4, 0.4, 0.4]
"""


def scene_with_mesh(folder: Path, role: str, mesh: str, extra: str = "") -> Path:
    """A scene whose first emitter or collider is the mesh file ``mesh`` (in ``folder``)."""
    if role == "emitters":
        body = f'[[emitters]]\nmaterial = "water"\nshape = "mesh"\npath = "{mesh}"\n{extra}'
    else:
        body = EMITTER_BOX + f'[[colliders]]\nshape = "mesh"\npath = "{mesh}"\n{extra}'
    return write_scene(folder, SCENE + textwrap.dedent(body), "hostile.toml")


@pytest.mark.parametrize("role", ["emitters", "colliders"])
@pytest.mark.parametrize("name", ["missing.obj", "empty.obj", "garbage.ply", "points.obj", "nan.obj",
                                  "out_of_range.obj", "degenerate.obj"])
def test_cli_validate_and_bake_refuse_in_one_line(tmp_path, capsys, role, name):
    """Through the CLI, in-process: exit 2, one ``error:`` line naming the scene file and the
    key, nothing written (the bake never starts: the scene load refuses the mesh)."""
    if name != "missing.obj":
        (tmp_path / name).write_bytes(HOSTILE[name][0])
    scene = scene_with_mesh(tmp_path, role, name)
    out = tmp_path / "cache"
    for argv in (["validate", str(scene)], ["bake", str(scene), "--out", str(out), "--progress", "none"]):
        assert main(argv) == 2
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert captured.out == "" and len(lines) == 1, captured
        assert lines[0].startswith(f"error: {scene}: {role}[0].path: "), lines[0]
        assert "mesh file not found" in lines[0] if name == "missing.obj" else "cannot load mesh" in lines[0]
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted({"hostile.toml", name} - {"missing.obj"})


def test_cli_bake_refuses_an_open_emitter_in_one_line(tmp_path, capsys):
    """An open emitter is bad input: refused when the scene is read, exit 2 and one line
    naming the key, nothing written."""
    points, triangles = box((0.3, 0.3, 0.3), (0.6, 0.6, 0.6))
    write_obj(tmp_path / "cup.obj", points, triangles[:-2])
    scene = scene_with_mesh(tmp_path, "emitters", "cup.obj")
    out = tmp_path / "cache"
    assert main(["bake", str(scene), "--out", str(out), "--progress", "none", "--arch", "cpu"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "cup.obj is not closed (4 open edges" in lines[0], lines
    assert "emitters[0].path" in lines[0]
    assert not out.exists()


# -- 2. repairs ---------------------------------------------------------------------------------
def test_repairs_weld_and_drop(tmp_path):
    """Equal vertices weld (an STL-style soup of a cube is closed), degenerate and duplicate
    triangles go, unused vertices (a stray NaN one too) are left out."""
    points, triangles = box()
    soup = points[triangles].reshape(-1, 3)  # every triangle its own three vertices
    soup_triangles = np.arange(len(soup)).reshape(-1, 3)
    extra_points = np.vstack([soup, [[np.nan, 0, 0], [5, 5, 5]]])
    extra = np.vstack([soup_triangles, soup_triangles[:3], soup_triangles[:2, ::-1],  # duplicates
                       [[0, 0, 1], [0, 1, 1]]])  # repeated vertices
    # a collinear triangle: a corner, the middle of an edge, the edge's other corner
    middle = len(extra_points)
    extra_points = np.vstack([extra_points, (soup[0] + soup[1]) / 2])
    extra = np.vstack([extra, [[0, middle, 1]]]).astype(int)
    path = write_obj(tmp_path / "soup.obj", extra_points, extra)
    mesh = read_triangle_mesh(path)
    assert len(mesh.points) == 8 and len(mesh.triangles) == 12
    assert mesh.dropped == 3 + 2 + 2 + 1
    assert np.isfinite(mesh.points).all()


def test_open_edge_counts(tmp_path):
    """Open edges: used by an odd number of triangles, after welding; glued boxes and a box
    pair sharing only an edge are closed; a fin makes three; a double-sided sheet is closed
    (its volume is zero: the level set tells, below)."""
    cube = box()
    cases = {
        "closed cube": (cube, 0),
        "cube without its top": ((cube[0], cube[1][:-2]), 4),
        "plane": (plane(0.0, 1.0), 4),
        "two cubes sharing an edge": (joined(box(), box((1, 1, 0), (2, 2, 1))), 0),
        "two cubes glued face to face": (joined(box(), box((1, 0, 0), (2, 1, 1))), 0),
        "cube with a fin on an edge": (joined(cube, (np.array([[1, 0, 1], [1, 1, 1], [1.5, 0.5, 1.5]]),
                                                     [[0, 1, 2]])), 3),
        "double-sided plane": ((plane(0.0, 1.0)[0], np.vstack([plane(0.0, 1.0)[1], plane(0.0, 1.0)[1][:, ::-1]])),
                               0),
    }
    for name, ((points, triangles), expected) in cases.items():
        mesh = read_triangle_mesh(write_obj(tmp_path / "m.obj", points, triangles))
        assert mesh.open_edges == expected, name
    assert count_open_edges(np.zeros((0, 3), int)) == 0


# -- 3. open and non-manifold meshes ------------------------------------------------------------
@pytest.fixture()
def cube_obj(tmp_path) -> Path:
    path = tmp_path / "cube.obj"
    shutil.copy(CUBE_OBJ, path)
    return path


@pytest.mark.parametrize("asset, h", [(None, 1 / 16), ("sand_horse.obj", 0.02), ("mountain.obj", 1 / 32)])
def test_closed_mesh_level_sets_are_unchanged(cube_obj, asset, h):
    """A closed mesh's level set is bit for bit what it was; with a domain that cuts its
    lattice, the part kept is the same sub-block."""
    path = cube_obj if asset is None else SCENES / "assets" / asset
    values, lo = reference_level_set(path, h)
    level_set = mesh_level_set(mesh_shape(path), h)
    assert np.array_equal(level_set.values, values) and np.allclose(level_set.origin, lo * h)
    domain = (np.zeros(3), np.array([2.0, 1.0, 0.5]))
    cut = ColliderGeometry(Collider(shape=mesh_shape(path)), h, domain).level_set
    offset = np.round((cut.origin - lo * h) / h).astype(int)
    n = cut.values.shape
    assert np.all(offset >= 0)
    assert np.array_equal(cut.values, values[offset[0]:offset[0] + n[0], offset[1]:offset[1] + n[1],
                                             offset[2]:offset[2] + n[2]])
    assert np.array_equal(mesh_level_set(mesh_shape(path), h / 2, role="emitter").values,
                          reference_level_set(path, h / 2)[0])


def test_open_plane_collider_is_a_shell(tmp_path):
    """A single quad: OpenVDB alone gives its unsigned distance (never inside, the collider
    would vanish); the collider is |d| - h, solid within a voxel of the plane."""
    path = write_obj(tmp_path / "plane.obj", *plane(0.3, 0.6, (0.5, 0.5)))
    h = 1 / 32
    raw, _ = reference_level_set(path, h)
    assert raw.min() > -1e-6  # what OpenVDB gives an open mesh: no inside at all
    level_set = mesh_level_set(mesh_shape(path), h)
    q = lattice_points(level_set)
    inner = (np.abs(q[..., 0] - 0.5) < 0.5) & (np.abs(q[..., 1] - 0.5) < 0.5) & (np.abs(q[..., 2] - 0.3) < 2.5 * h)
    expected = np.abs(q[..., 2] - 0.3) - h
    assert np.abs(level_set.values[inner] - expected[inner]).max() < 1e-5
    # Every column over the plane has a solid stretch at least a voxel thick (sampled finely).
    z = np.linspace(0.2, 0.4, 801)
    column = level_set.sample(np.stack([np.full_like(z, 0.37), np.full_like(z, 0.61), z], axis=1))
    assert (column < 0).sum() * (z[1] - z[0]) >= h


def test_open_box_is_a_container_and_a_fin_stays_thin(tmp_path):
    """A box with its top missing: a cup (hollow, walls solid); a fin on a closed box: the
    box stays solid inside, the fin is a shell."""
    points, triangles = box()
    cup = mesh_level_set(mesh_shape(write_obj(tmp_path / "cup.obj", points, triangles[:-2])), 1 / 20)
    assert cup.sample(np.array([[0.5, 0.5, 0.5]]))[0] > 0.1  # the inside is air
    assert cup.sample(np.array([[0.0, 0.5, 0.5], [0.5, 0.5, 0.0], [0.5, 1.0, 0.5]])).max() < -0.02  # walls
    fin = joined((points, triangles), (np.array([[1, 0, 1], [1, 1, 1], [1.5, 0.5, 1.5]]), [[0, 1, 2]]))
    finned = mesh_level_set(mesh_shape(write_obj(tmp_path / "fin.obj", *fin)), 1 / 20)
    assert finned.sample(np.array([[0.5, 0.5, 0.5]]))[0] < -0.45  # the box's inside
    assert finned.sample(np.array([[1.2, 0.5, 1.15]]))[0] < 0  # on the fin
    assert finned.sample(np.array([[1.3, 0.5, 1.0]]))[0] > 0  # beside it


def test_non_manifold_and_badly_wound_meshes(tmp_path):
    """Two boxes sharing an edge: both solid, the gap beside them empty. Inconsistent
    winding: OpenVDB's sign comes from a flood fill, so the same field. A double-sided sheet
    (closed, but no volume) is a shell."""
    pair = mesh_level_set(mesh_shape(write_obj(tmp_path / "pair.obj", *joined(box(), box((1, 1, 0), (2, 2, 1))))),
                          1 / 20)
    d = pair.sample(np.array([[0.5, 0.5, 0.5], [1.5, 1.5, 0.5], [1.5, 0.5, 0.5]]))
    assert d[0] < -0.45 and d[1] < -0.45 and d[2] > 0.1
    points, triangles = box()
    flipped = triangles.copy()
    flipped[::3] = flipped[::3, ::-1]
    good = mesh_level_set(mesh_shape(write_obj(tmp_path / "good.obj", points, triangles)), 1 / 20)
    bad = mesh_level_set(mesh_shape(write_obj(tmp_path / "bad.obj", points, flipped)), 1 / 20)
    assert np.array_equal(good.values, bad.values)
    p, t = plane(0.3, 0.5, (0.5, 0.5))
    sheet = mesh_level_set(mesh_shape(write_obj(tmp_path / "sheet.obj", p, np.vstack([t, t[:, ::-1]]))), 1 / 20)
    assert sheet.sample(np.array([[0.5, 0.5, 0.3]]))[0] < -0.02


def test_open_or_flat_emitters_are_refused(tmp_path):
    points, triangles = box()
    cup = write_obj(tmp_path / "cup.obj", points, triangles[:-2])
    with pytest.raises(MeshFileError, match=r"cup.obj is not closed \(4 open edges"):
        mesh_level_set(mesh_shape(cup), 0.05, role="emitter")
    p, t = plane(0.3, 0.5, (0.5, 0.5))
    sheet = write_obj(tmp_path / "sheet.obj", p, np.vstack([t, t[:, ::-1]]))
    with pytest.raises(MeshFileError, match="sheet.obj encloses no volume"):
        mesh_level_set(mesh_shape(sheet), 0.05, role="emitter")


# -- 4. huge meshes -----------------------------------------------------------------------------
DOMAIN = (np.zeros(3), np.full(3, 2.0))
DX = 2.0 / 64


def test_km_ground_plane_in_a_2m_domain(tmp_path):
    """A 1 km quad: the lattice covers the domain (and a few cells around it), not the
    kilometre (32000^2 voxels before); inside the domain it is the exact shell."""
    path = write_obj(tmp_path / "ground.obj", *plane(0.3, 500.0))
    geometry = ColliderGeometry(Collider(shape=mesh_shape(path)), DX, DOMAIN)
    level_set = geometry.level_set
    assert level_set.values.nbytes < 1e6
    lo, hi = level_set.origin, level_set.origin + level_set.h * (np.array(level_set.values.shape) - 1)
    assert np.all(lo[:2] <= -5 * DX) and np.all(hi[:2] >= 2 + 5 * DX)
    rng = np.random.default_rng(1)
    q = rng.uniform([0, 0, 0.3 - 3 * DX], [2, 2, 0.3 + 3 * DX], (2000, 3))
    away = np.abs(q[:, 2] - 0.3) > DX  # off the kink of |d| (where trilinear sampling rounds it)
    assert np.abs(level_set.sample(q[away]) - (np.abs(q[away, 2] - 0.3) - level_set.h)).max() < 1e-3 * DX
    q[:, 2] = 0.3
    assert level_set.sample(q).max() < -0.4 * DX


def test_km_plane_memory_stays_small(tmp_path):
    """The same in a fresh process: its peak memory stays that of the imports."""
    path = write_obj(tmp_path / "ground.obj", *plane(0.3, 500.0))
    code = textwrap.dedent(f"""
        import resource, numpy as np
        from simcore.io.openvdb_shim import import_openvdb
        from simcore.scene import Collider, Shape, Transform
        from simcore.geometry.shapes import ColliderGeometry
        import_openvdb()
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        shape = Shape("mesh", path={str(path)!r}, transform=Transform())
        ColliderGeometry(Collider(shape=shape), {DX!r}, (np.zeros(3), np.full(3, 2.0)))
        print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)
    """)
    grown_kb = int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                                  timeout=120).stdout)
    assert grown_kb < 100_000, f"{grown_kb} kB"


def test_km_slab_is_clipped_and_stays_solid(tmp_path):
    """A closed 1 km slab (the default cube scaled into a floor): cut to the domain and
    capped outside it, it stays solid inside, with exact distances near its top."""
    path = write_obj(tmp_path / "slab.obj", *box((-500, -500, -0.1), (500, 500, 0.3)))
    level_set = ColliderGeometry(Collider(shape=mesh_shape(path)), DX, DOMAIN).level_set
    assert level_set.values.nbytes < 2e6
    rng = np.random.default_rng(2)
    q = rng.uniform([0, 0, 0.05], [2, 2, 0.5], (2000, 3))
    expected = q[:, 2] - 0.3
    near = np.abs(expected) < 2.5 * DX  # within the exterior band (3 voxels)
    assert np.abs(level_set.sample(q[near]) - expected[near]).max() < 0.2 * DX
    deep = rng.uniform([0, 0, 0.0], [2, 2, 0.2], (500, 3))
    assert level_set.sample(deep).max() < -0.05


def test_a_pipe_leaving_the_domain_is_not_plugged(tmp_path):
    """A 1 km square pipe along x: its cut has a hole, which a cap would plug, so the cut
    stays open and the pipe is a shell; the water's way through it stays open."""
    outer, inner = box((-500, 0.6, 0.6), (500, 1.4, 1.4)), box((-500, 0.8, 0.8), (500, 1.2, 1.2))
    pipe = joined(outer, (inner[0], inner[1][:, ::-1]))
    path = write_obj(tmp_path / "pipe.obj", *pipe)
    level_set = ColliderGeometry(Collider(shape=mesh_shape(path)), DX, DOMAIN).level_set
    x = np.linspace(0, 2, 50)
    centre_line = np.stack([x, np.full_like(x, 1.0), np.full_like(x, 1.0)], axis=1)
    assert level_set.sample(centre_line).min() > 0.05  # air inside
    walls = np.stack([x, np.full_like(x, 1.0), np.full_like(x, 0.6)], axis=1)
    assert level_set.sample(walls).max() < 0  # the walls' surfaces are solid


def test_clipping_keeps_the_level_set_inside_the_lattice(tmp_path):
    """Cut and capped, closed meshes (a turned box, a sphere, a slab with a ball sunk into
    it across the cut: the cones over crossing rims make their union) keep their level set
    inside the lattice: every sign, and the distances within OpenVDB's own accuracy (its
    inside values are not exact either, to about 0.15 voxel for a turned box; in overlapping
    bodies they measure to the inner faces, so only the signs are compared there). A rim
    inside another (a tube's) is not capped: the cut stays open."""
    from simcore.geometry.shapes import _openvdb_level_set, _voxel_bounds
    from simcore.io.meshfile import clip_to_box

    h = 0.05
    c, s = np.cos(0.7), np.sin(0.7)
    points, triangles = box((-0.6, -0.4, -0.5), (0.6, 0.4, 0.5))
    turn = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    meshes = [(points @ turn, triangles), uv_sphere(16, 24, 0.7, (0.1, 0.0, -0.1)),
              joined(box((-1, -1, -0.6), (1, 1, -0.2)), uv_sphere(10, 16, 0.3, (0.3, 0.0, -0.3)))]
    for overlapping, (points, triangles) in zip((False, False, True), meshes):
        mesh = read_triangle_mesh(write_obj(tmp_path / "m.obj", points, triangles))
        full = _voxel_bounds(mesh.points, h, 4)
        lattice = (np.array([-6, -3, -8]), np.array([1, 9, 2]))
        work = (lattice[0] - 5, lattice[1] + 5)
        clipped = clip_to_box(mesh, work[0] * h, work[1] * h, 2 * h)
        assert clipped.closed
        assert np.any(mesh.points < work[0] * h) and np.any(mesh.points > work[1] * h)  # it was cut
        reach = ((work[0] - 2) * h - 1e-9, (work[1] + 2) * h + 1e-9)  # the caps' apexes: two voxels out
        assert np.all(clipped.points >= reach[0]) and np.all(clipped.points <= reach[1])
        ref = _openvdb_level_set(mesh, h, lattice, 3, float(max(full[1] - full[0])))
        got = _openvdb_level_set(clipped, h, lattice, 3, float(max(work[1] - work[0])))
        sure = np.abs(ref) > 0.2 * h
        assert np.array_equal(np.sign(got[sure]), np.sign(ref[sure]))
        band = np.abs(ref) < 2.5 * h
        assert overlapping or np.abs(got - ref)[band].max() < 0.25 * h
    outer, inner = box((-2, -0.4, -0.4), (2, 0.4, 0.4)), box((-2, -0.2, -0.2), (2, 0.2, 0.2))
    tube = read_triangle_mesh(write_obj(tmp_path / "tube.obj", *joined(outer, (inner[0], inner[1][:, ::-1]))))
    assert tube.closed and not clip_to_box(tube, (-1, -1, -1), (1, 1, 1), 0.1).closed


def test_keyframed_collider_reach_covers_its_whole_turn(tmp_path):
    """A long plank turning 90 degrees about z between two keys: the lattice covers every
    point of the domain at every pose in between, not only at the keys."""
    path = write_obj(tmp_path / "plank.obj", *box((-300, -0.05, -0.05), (300, 0.05, 0.05)))
    keys = (Keyframe(1, Transform(location=(1, 1, 1))), Keyframe(24, Transform(location=(1, 1, 1),
                                                                                 rotation_euler=(0, 0, 1.5708))))
    geometry = ColliderGeometry(Collider(shape=mesh_shape(path, location=(1, 1, 1)), keyframes=keys), DX, DOMAIN)
    level_set = geometry.level_set
    lo = level_set.origin
    hi = lo + level_set.h * (np.array(level_set.values.shape) - 1)
    corners = np.array([np.where(c, DOMAIN[1], DOMAIN[0]) for c in np.ndindex(2, 2, 2)])
    reach = []
    for frame in np.linspace(1, 24, 47):
        inverse = np.linalg.inv(geometry.matrix_at(frame))
        local = corners @ inverse[:3, :3].T + inverse[:3, 3]
        assert lo[0] <= local[:, 0].min() and local[:, 0].max() <= hi[0], frame  # along the plank
        reach.append(local[:, 0].max())
    assert max(reach) > reach[0] + 0.3  # half way through the turn the domain reaches further
    assert level_set.values.nbytes < 50e6


def test_many_triangles(tmp_path):
    """300 000 triangles (a binary PLY sphere): read, checked and made a level set quickly."""
    import time

    import meshio

    points, triangles = uv_sphere(388, 388)
    path = tmp_path / "sphere.ply"
    meshio.write_points_cells(path, points, [("triangle", triangles.astype(np.int32))], binary=True)
    start = time.perf_counter()
    mesh = read_triangle_mesh(path)
    assert len(mesh.triangles) == len(triangles) > 300_000 and mesh.closed
    level_set = mesh_level_set(mesh_shape(path), 1 / 64, role="emitter")
    assert time.perf_counter() - start < 30
    d = level_set.sample(np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 0.95], [0.5, 0.1, 0.5]]))
    assert d == pytest.approx([-0.4, 0.05, 0.0], abs=0.01)


def test_a_level_set_too_big_is_refused_with_an_estimate(tmp_path, monkeypatch, cube_obj):
    """The estimate is checked before anything is allocated; the limit is
    SIMCORE_MESH_LIMIT_GB (4 GB by default)."""
    plan = plan_lattice(read_triangle_mesh(cube_obj).points, 1e-3)
    assert plan.bytes > 4e9  # 1008^3 voxels
    with pytest.raises(MeshFileError) as err:
        mesh_level_set(mesh_shape(cube_obj), 1e-3)
    message = str(err.value)
    assert len(message.splitlines()) == 1
    assert f"mesh {cube_obj} needs a 1009x1009x1009 level set" in message and "over the 4 GB limit" in message
    monkeypatch.setenv("SIMCORE_MESH_LIMIT_GB", "0.001")
    with pytest.raises(MeshFileError, match=r"about 0\.\d+ GB, over the 0\.001 GB limit"):
        mesh_level_set(mesh_shape(cube_obj), 1 / 64)
    monkeypatch.setenv("SIMCORE_MESH_LIMIT_GB", "lots")
    with pytest.raises(MeshFileError, match="SIMCORE_MESH_LIMIT_GB must be a number of gigabytes"):
        mesh_level_set(mesh_shape(cube_obj), 1 / 64)


def test_a_mesh_that_never_reaches_the_domain(tmp_path):
    path = write_obj(tmp_path / "far.obj", *box((100, 100, 100), (101, 101, 101)))
    level_set = ColliderGeometry(Collider(shape=mesh_shape(path)), DX, DOMAIN).level_set
    assert level_set.values.size == 8 and level_set.sample(np.array([[1.0, 1.0, 1.0]]))[0] > 1.0


# -- a bake: water falls on an open ground plane --------------------------------------------------
def test_water_rests_on_an_open_km_plane(tmp_path, taichi_cpu):
    """A short bake: water thrown down at 3 m/s onto a 1 km single-quad ground never passes
    it (before: the plane was never solid, and the kilometre aborted the bake)."""
    from simcore.solver.simulation import Simulation

    write_obj(tmp_path / "ground.obj", *plane(0.3, 500.0))
    ground = SCENE.replace("resolution = 8", "resolution = 16").replace("frames = 2", "frames = 24")
    sim = Simulation(make_scene(tmp_path, ground + textwrap.dedent("""
        [[emitters]]
        material = "water"
        shape = "box"
        min = [0.25, 0.25, 0.5]
        max = [0.75, 0.75, 0.7]
        velocity = [0.0, 0.0, -3.0]

        [[colliders]]
        shape = "mesh"
        path = "ground.obj"
        """), "plane.toml"))
    z0 = sim.particle_arrays()["position"][:, 2].min()
    for _ in range(5):
        sim.advance_frame()
        z = sim.particle_arrays()["position"][:, 2]
        assert z.min() > 0.3, f"frame {sim.frame}: {(z < 0.3).sum()} particles under the plane"
    assert z.min() < z0 - 0.1  # it did fall onto it

