"""The cache's liquid layer: the bake writes a closed surface per frame, ``--no-surface`` leaves
it out, and ``simcore mesh DIR`` rebuilds it from the particle files alone."""

import textwrap
from pathlib import Path

import meshio
import numpy as np
import pytest
from support import write_scene

from simcore.commands.cli import main
from simcore.io.liquid_mesh import read_liquid_mesh
from simcore.io.manifest import layer_path, read_manifest, read_stats

POOL = textwrap.dedent("""
    [scene]
    name = "pool"
    frames = 3
    [domain]
    min = [0, 0, 0]
    max = [1, 0.5, 0.5]
    resolution = 32
    [materials.water]
    kind = "liquid"
    [[emitters]]
    material = "water"
    shape = "box"
    min = [0.25, 0.125, 0.0]
    max = [0.75, 0.375, 0.25]
    [[colliders]]
    shape = "sphere"
    center = [0.5, 0.25, 0.45]
    radius = 0.1
""")
BLOCK_VOLUME = 0.5 * 0.25 * 0.25
CPU = ("--arch", "cpu")  # the in-process commands keep the suite's one CPU runtime (conftest.py)


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pool")
    scene = write_scene(folder, POOL, "pool.toml")
    assert main(["bake", str(scene), "--out", str(folder / "cache"), "--progress", "none", *CPU]) == 0
    return scene, folder / "cache"


def edges_are_closed(triangles: np.ndarray) -> bool:
    """Every directed edge once and its reverse once: closed, manifold, consistently oriented."""
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    forward = {tuple(e) for e in directed}
    return len(forward) == len(directed) and all((b, a) in forward for a, b in forward)


def test_every_frame_has_a_closed_surface_of_the_liquid(baked):
    _, cache = baked
    manifest = read_manifest(cache)
    assert manifest["layers"]["liquid"] == "liquid/liquid_{frame:04d}.ply"
    for frame in (1, 2, 3):
        rel = f"liquid/liquid_{frame:04d}.ply"
        assert rel in manifest["files"]
        mesh = read_liquid_mesh(cache / rel)
        assert len(mesh.triangles) > 100 and edges_are_closed(mesh.triangles)
        assert mesh.velocities is not None and np.all(np.isfinite(mesh.velocities))
        # The block against the floor: its volume, and nothing below the floor.
        assert mesh.volume() == pytest.approx(BLOCK_VOLUME, rel=0.05)
        assert mesh.vertices[:, 2].min() > -0.5 / 32
        assert meshio.read(cache / rel, file_format="ply").cells_dict["triangle"].shape == mesh.triangles.shape
    rows = read_stats(cache)
    assert all(r["surface_seconds"] >= 0 for r in rows)


def test_simcore_mesh_rebuilds_the_same_files_and_can_refine_them(baked, tmp_path, capsys):
    _, cache = baked
    original = (cache / "liquid" / "liquid_0002.ply").read_bytes()
    (cache / "liquid" / "liquid_0002.ply").unlink()
    assert main(["mesh", str(cache), "--frames", "2-2", *CPU]) == 0
    assert (cache / "liquid" / "liquid_0002.ply").read_bytes() == original  # deterministic
    assert main(["mesh", str(cache), "--frames", "3-3", "--refinement", "1", *CPU]) == 0
    coarse = read_liquid_mesh(layer_path(cache, "liquid", 3))
    assert 0 < len(coarse.triangles) and edges_are_closed(coarse.triangles)
    assert main(["mesh", str(cache), "--frames", "3-3", *CPU]) == 0  # back to the scene's refinement
    assert main(["mesh", str(cache), "--frames", "2-7"]) == 2
    assert main(["mesh", str(cache), "--refinement", "9"]) == 2
    err = capsys.readouterr().err
    assert "error: --frames 2-7: the cache in" in err and "--refinement: allowed 1..4; got 9" in err


def test_simcore_mesh_refuses_a_changed_scene(baked, tmp_path, capsys):
    scene, cache = baked
    copy = tmp_path / "cache"
    copy.mkdir()
    for path in cache.rglob("*"):
        if path.is_file():
            (copy / path.relative_to(cache)).parent.mkdir(parents=True, exist_ok=True)
            (copy / path.relative_to(cache)).write_bytes(path.read_bytes())
    text = scene.read_text()
    try:
        scene.write_text(text.replace("radius = 0.1", "radius = 0.12"))
        assert main(["mesh", str(copy)]) == 2
    finally:
        scene.write_text(text)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "changed since the bake" in err


def test_no_surface_leaves_the_layer_out(tmp_path, scene_file):
    scene = scene_file(POOL.replace("frames = 3", "frames = 1"), "pool.toml")
    out = tmp_path / "cache"
    assert main(["bake", str(scene), "--out", str(out), "--progress", "none", "--no-surface", *CPU]) == 0
    assert "liquid" not in read_manifest(out)["layers"] and not (out / "liquid").exists()


def test_a_frame_without_liquid_has_an_empty_valid_mesh(tmp_path, scene_file):
    text = POOL.replace("frames = 3", "frames = 1").replace('kind = "liquid"', 'kind = "granular"')
    scene = scene_file(text + "[surface]\nenabled = true\n", "sand.toml")
    out = tmp_path / "cache"
    assert main(["bake", str(scene), "--out", str(out), "--progress", "none", *CPU]) == 0
    mesh = read_liquid_mesh(Path(out) / "liquid" / "liquid_0001.ply")
    assert len(mesh.vertices) == 0 and len(mesh.triangles) == 0
