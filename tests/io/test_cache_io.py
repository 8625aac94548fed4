"""The cache files: particle PLYs, atomic writes, the manifest, stats and the OpenVDB shim."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from simcore.io import atomic, openvdb_shim, ply
from simcore.io import manifest as mf

FIELDS = ("vx", "vy", "vz", "radius", "mass", "moisture", "phase", "id")


def random_arrays(count: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "position": rng.uniform(-1, 1, (count, 3)),
        "velocity": rng.normal(0, 2, (count, 3)),
        "radius": rng.uniform(0.001, 0.01, count),
        "mass": rng.uniform(1e-6, 1e-3, count),
        "moisture": rng.uniform(0, 1, count),
        "phase": rng.integers(0, 3, count),
        "id": rng.permutation(count) * 7 + 1,  # distinct, exact in Blender's float32
    }


def assert_matches(records: np.ndarray, arrays: dict) -> None:
    assert records.dtype == ply.PARTICLE_DTYPE
    unpacked = ply.particles_to_dict(records)
    for key, expected in arrays.items():
        dtype = unpacked[key].dtype
        np.testing.assert_array_equal(unpacked[key], np.asarray(expected).astype(dtype), err_msg=key)


# --- particle PLY ---------------------------------------------------------------------------


@pytest.mark.parametrize("count", [0, 1, 257])
def test_ply_round_trip(tmp_path, count):
    arrays = random_arrays(count)
    path = ply.write_particles(tmp_path / "p.ply", arrays, comment="simcore frame 1")
    records = ply.read_particles(path)
    assert len(records) == count
    assert_matches(records, arrays)


def test_ply_header_is_vertex_only():
    data = ply.particles_to_bytes(random_arrays(3), comment="two\nlines")
    header = data[: data.index(b"end_header\n")].decode("ascii").splitlines()
    assert header[:5] == ["ply", "format binary_little_endian 1.0", "comment two", "comment lines",
                          "element vertex 3"]
    assert header[5:] == [f"property {t} {n}" for t, n in zip(["float"] * 9 + ["uchar", "int"],
                                                              ply.PARTICLE_DTYPE.names)]
    assert len(data) - data.index(b"end_header\n") - 11 == 3 * 41
    assert b"face" not in data[:200]


def test_ply_bytes_are_deterministic(tmp_path):
    arrays = random_arrays(100, seed=3)
    first = ply.write_particles(tmp_path / "a.ply", arrays, comment="c").read_bytes()
    again = ply.write_particles(tmp_path / "b.ply", {k: v.copy() for k, v in arrays.items()}, comment="c")
    assert first == again.read_bytes() == ply.particles_to_bytes(arrays, comment="c")
    assert ply.particles_to_bytes(ply.read_particles(again), comment="c") == first


@pytest.mark.parametrize("count", [0, 40])
def test_meshio_reads_particles(tmp_path, count):
    meshio = pytest.importorskip("meshio")
    arrays = random_arrays(count, seed=1)
    path = ply.write_particles(tmp_path / "p.ply", arrays)
    mesh = meshio.read(path)
    records = ply.read_particles(path)
    np.testing.assert_array_equal(mesh.points, np.stack([records["x"], records["y"], records["z"]], 1))
    assert set(mesh.point_data) == set(FIELDS)
    for name in FIELDS:
        np.testing.assert_array_equal(mesh.point_data[name], records[name], err_msg=name)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.pop("mass"), "lack mass"),
        (lambda a: a.update(position=np.zeros((4, 2))), "'position' must have shape"),
        (lambda a: a.update(velocity=np.zeros((3, 3))), "'velocity' must have shape"),
        (lambda a: a.update(radius=np.zeros(5)), "'radius' must have shape"),
    ],
)
def test_ply_rejects_bad_arrays(change, message):
    arrays = random_arrays(4)
    change(arrays)
    with pytest.raises(ValueError, match=message):
        ply.particles_to_bytes(arrays)


def test_ply_reader_rejects_foreign_files(tmp_path):
    good = ply.particles_to_bytes(random_arrays(5))
    cases = {
        "ascii.ply": good.replace(b"binary_little_endian", b"ascii", 1),
        "face.ply": good.replace(
            b"end_header\n", b"element face 0\nproperty list uchar int vertex_indices\nend_header\n"),
        "short.ply": good[:-1],
        "other.ply": good.replace(b"property float moisture", b"property float wetness"),
        "obj.ply": b"# not a ply\n",
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ValueError, match=name):
            ply.read_particles(tmp_path / name)


# --- atomic writes ---------------------------------------------------------------------------


def test_atomic_write_leaves_no_temporaries(tmp_path):
    target = tmp_path / "deep" / "er" / "file.txt"
    atomic.atomic_write_text(target, "hello")
    atomic.atomic_write_bytes(target, b"again")
    assert target.read_bytes() == b"again"
    assert sorted(p.name for p in target.parent.iterdir()) == ["file.txt"]


def crash(src, dst):
    raise OSError("simulated crash before the rename")


def test_interrupted_write_leaves_no_final_file(tmp_path, monkeypatch):
    monkeypatch.setattr(atomic.os, "replace", crash)
    with pytest.raises(OSError, match="simulated"):
        ply.write_particles(tmp_path / "p.ply", random_arrays(10))
    with pytest.raises(OSError):
        atomic.atomic_write_text(tmp_path / "manifest.json", "{}")
    assert list(tmp_path.iterdir()) == []


def test_failed_replacement_keeps_the_old_file(tmp_path, monkeypatch):
    target = atomic.atomic_write_text(tmp_path / "a.txt", "old")
    monkeypatch.setattr(atomic.os, "replace", crash)
    with pytest.raises(OSError):
        atomic.atomic_write_text(target, "new")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_remove_stale_temporaries(tmp_path):
    (tmp_path / "particles").mkdir()
    stale = [tmp_path / ".manifest.json.abc.tmp", tmp_path / "particles" / ".particles_0001.ply.x.tmp"]
    kept = [tmp_path / "manifest.json", tmp_path / "particles" / "particles_0001.ply", tmp_path / "a.tmp"]
    for path in stale + kept:
        path.write_text("x")
    assert sorted(atomic.remove_stale_temporaries(tmp_path)) == sorted(stale)
    assert all(p.exists() for p in kept) and not any(p.exists() for p in stale)
    assert atomic.remove_stale_temporaries(tmp_path / "missing") == []


# --- manifest and stats ----------------------------------------------------------------------


def sample_manifest() -> dict:
    return {
        "simcore_version": "0.1.0",
        "scene": {"name": "sandbox", "path": "/scenes/sandbox.toml", "sha256": "ab" * 32},
        "fps": 24.0,
        "frame_start": 1,
        "frame_end": 48,
        "frames_completed": 2,
        "last_frame": 2,
        "domain": {"min": [0, 0, 0], "max": [1, 1, 1], "dx": 0.05, "shape": [20, 20, 20]},
        "arch": "x64",
        "layers": {"particles": mf.LAYERS["particles"]},
        "stats": mf.STATS_NAME,
        "checkpoint": mf.CHECKPOINT_NAME,
        "files": ["particles/particles_0001.ply", "particles/particles_0002.ply"],
    }


def test_manifest_round_trip(tmp_path):
    written = mf.write_manifest(tmp_path, sample_manifest())
    assert written == tmp_path / mf.MANIFEST_NAME
    data = mf.read_manifest(tmp_path)
    assert data == {**sample_manifest(), "format": "simcore-cache", "format_version": 1}
    assert written.read_text().startswith("{\n  ")


def test_layer_paths(tmp_path):
    assert mf.layer_path(tmp_path, "particles", 7) == tmp_path / "particles" / "particles_0007.ply"
    assert mf.layer_path(tmp_path, "dust", 12) == tmp_path / "dust" / "dust_0012.vdb"
    assert mf.layer_path(tmp_path, "liquid", 10000).name == "liquid_10000.ply"
    with pytest.raises(ValueError, match="unknown cache layer 'smoke'"):
        mf.layer_path(tmp_path, "smoke", 1)


@pytest.mark.parametrize(
    "content, message",
    [
        (None, "not found"),
        ("{oops", "not valid JSON"),
        ("[1, 2]", "not a simcore-cache manifest"),
        (json.dumps({"format": "other"}), "not a simcore-cache manifest"),
        (json.dumps({"format": "simcore-cache", "format_version": 2}), "format_version 2"),
    ],
)
def test_manifest_errors(tmp_path, content, message):
    if content is not None:
        (tmp_path / mf.MANIFEST_NAME).write_text(content)
    with pytest.raises(mf.CacheError, match=message) as info:
        mf.read_manifest(tmp_path)
    assert str(tmp_path / mf.MANIFEST_NAME) in str(info.value) and "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)


def test_stats_round_trip(tmp_path):
    assert mf.read_stats(tmp_path) == []
    rows = [
        {"frame": f, "time": (f - 1) / 24, "substeps": 3, "wall_seconds": 0.5, "pressure_iterations": 40,
         "pressure_iterations_max": 15, "max_speed": 1.5,
         "counts": {"granular": 10, "dust_particles": 0, "liquid": 0},
         "mass_kg": {"granular": 1.0, "dust_particles": 0.0, "liquid": 0.0, "cloud": 0.0, "discarded": 0.0}}
        for f in (1, 2, 3)
    ]
    mf.write_stats(tmp_path, rows)
    assert mf.read_stats(tmp_path) == rows
    assert len((tmp_path / mf.STATS_NAME).read_text().splitlines()) == 3
    mf.write_stats(tmp_path, rows[:1])
    assert mf.read_stats(tmp_path) == rows[:1]
    (tmp_path / mf.STATS_NAME).write_text('{"frame": 1}\nbroken\n')
    with pytest.raises(mf.CacheError, match="line 2"):
        mf.read_stats(tmp_path)


# --- OpenVDB ---------------------------------------------------------------------------------


def test_openvdb_shim_writes_and_reads_a_grid(tmp_path):
    vdb = openvdb_shim.import_openvdb()
    assert openvdb_shim.import_openvdb() is vdb
    grid = vdb.FloatGrid()
    grid.name = "density"
    grid.getAccessor().setValueOn((1, 2, 3), 0.25)
    path = tmp_path / "dust_0001.vdb"
    vdb.write(str(path), grids=[grid])
    back = vdb.read(str(path), "density")
    assert back.getConstAccessor().getValue((1, 2, 3)) == 0.25
    assert back.activeVoxelCount() == 1
    assert "bpy" not in sys.modules


def test_openvdb_shim_explains_how_to_get_it(monkeypatch):
    def missing(name):
        raise ImportError(f"No module named {name!r}")

    monkeypatch.setattr(openvdb_shim, "_MODULE", None)
    monkeypatch.setattr(openvdb_shim.importlib, "import_module", missing)
    with pytest.raises(ImportError, match=r"pip install bpy==5\.0\.1"):
        openvdb_shim.import_openvdb()


# --- Blender's PLY importer (in a subprocess: never import bpy next to taichi) ----------------

BLENDER_IMPORT = textwrap.dedent(
    """
    import json, sys
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.ply_import(filepath=sys.argv[1])
    mesh = bpy.context.selected_objects[0].data
    out = {"vertices": len(mesh.vertices), "faces": len(mesh.polygons), "attributes": {}}
    for a in mesh.attributes:
        if a.domain == "POINT":
            key = "vector" if a.data_type == "FLOAT_VECTOR" else "value"
            out["attributes"][a.name] = [a.data_type, [list(getattr(d, key)) if key == "vector"
                                                       else d.value for d in a.data]]
    try:
        bpy.ops.wm.ply_import(filepath=sys.argv[2])
        out["empty"] = "imported"
    except RuntimeError as exc:
        out["empty"] = str(exc)
    print("RESULT" + json.dumps(out))
    """
)


needs_bpy = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")


@needs_bpy
def test_blender_ply_import_keeps_properties_as_float_attributes(tmp_path):
    arrays = random_arrays(64, seed=5)
    path = ply.write_particles(tmp_path / "particles_0001.ply", arrays)
    empty = ply.write_particles(tmp_path / "particles_0002.ply", random_arrays(0))
    proc = subprocess.run([sys.executable, "-c", BLENDER_IMPORT, str(path), str(empty)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.split("RESULT", 1)[1])
    records = ply.read_particles(path)
    assert (result["vertices"], result["faces"]) == (64, 0)
    attributes = result["attributes"]
    # Blender 5.0 keeps every extra vertex property as a FLOAT point attribute, named as in
    # the file (integers become floats; vx/vy/vz stay separate), next to "position".
    assert set(attributes) == {"position", *FIELDS}
    kind, position = attributes["position"]
    assert kind == "FLOAT_VECTOR"
    np.testing.assert_array_equal(np.float32(position), np.stack([records["x"], records["y"], records["z"]], 1))
    for name in FIELDS:
        kind, values = attributes[name]
        assert kind == "FLOAT", name
        np.testing.assert_array_equal(np.float32(values), records[name].astype(np.float32), err_msg=name)
    # ...and refuses a file with no vertices (our N = 0 frames): callers must handle that.
    assert "no vertices" in result["empty"]
