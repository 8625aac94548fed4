"""``simcore gallery`` on a tiny registry: the entry is baked at its cpu_scale, rendered through
the add-on (Blender in a subprocess) and indexed; a second run skips the bake; unknown names,
bad render keys and a refused scene are one-line errors, and finished images stay."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest
from support import REPO, read_png, write_scene

from simcore.scene.gallery_registry import GalleryError, load_gallery

pytestmark = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")

# A block of powder thrown at the floor: grains at frame 1, dust cloud and dust particles after.
SCENE = """
[scene]
name = "tiny"
frames = 4

[domain]
min = [0.0, 0.0, 0.0]
max = [1.0, 1.0, 1.0]
resolution = 24                  # 12^3 at the registry's cpu_scale 0.5

[materials.powder]
preset = "fine_powder"

[[emitters]]
material = "powder"
shape = "box"
min = [0.3, 0.3, 0.2]
max = [0.7, 0.7, 0.5]
velocity = [0.0, 0.0, -2.5]

[[colliders]]
shape = "sphere"
center = [0.5, 0.5, 0.08]
radius = 0.08

[dust]

[transitions]
u_max = 1.0
u_rel = 0.2
rho_th = 0.1
u_min = 0.03
"""

REGISTRY = """
[[scene]]
name = "tiny"
file = "tiny.toml"
figure = "Fig. 0"
caption = "Powder thrown at the floor."
sets = ["small"]
cpu_scale = 0.5
frames = 4

[scene.render]
stills = [1, 4]
camera = [0.5, -0.9, 0.8]
target = [0.5, 0.5, 0.3]
lens = 35
RENDER_EXTRA

[[scene]]
name = "broken"
file = "broken.toml"
figure = "Fig. 0 (b)"
sets = ["small"]
cpu_scale = 0.5
frames = 4
"""

OPTIONS = ["--resolution", "96x54", "--samples", "4"]
DOCS = REPO / "scripts" / "gallery_docs.py"


def gallery(folder: Path, *args: str, registry: str = "registry.toml") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "simcore", "gallery", *args, "--registry", registry, *OPTIONS],
                          cwd=folder, capture_output=True, text=True, timeout=600)


def write_registry(folder: Path, name: str = "registry.toml", render_extra: str = "") -> str:
    (folder / name).write_text(REGISTRY.replace("RENDER_EXTRA", render_extra))
    return name


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("gallery")
    write_scene(folder, SCENE, "tiny.toml")
    write_scene(folder, SCENE.replace("[dust]", "[dust]\nsettle = 1"), "broken.toml")  # an unknown key
    write_registry(folder)
    return folder, gallery(folder, "tiny", "--out", "out")


def index(folder: Path) -> list[dict]:
    return json.loads((folder / "out" / "gallery.json").read_text())["images"]


def test_the_entry_is_baked_at_its_cpu_scale_and_rendered_through_the_addon(first_run):
    folder, proc = first_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "baked in" in proc.stdout and "bake skipped" not in proc.stdout
    manifest = json.loads((folder / "out" / "tiny" / "manifest.json").read_text())
    assert manifest["domain"]["shape"] == [12, 12, 12] and manifest["last_frame"] == 4
    images = [folder / "out" / "tiny" / f"tiny_{frame:04d}.png" for frame in (1, 4)]
    for path in images:
        rgb = read_png(path)[..., :3].astype(int)
        assert rgb.shape == (54, 96, 3)
        # the add-on's grains (frame 1), its dust particles and cloud (frame 4) are sand and tan:
        # redder than blue, where the grey floor and the blue sky are not
        warm = (rgb[..., 0] - rgb[..., 2]) > 15
        assert 300 < warm.sum() < 0.9 * warm.size, (path.name, warm.sum())


def test_the_index_lists_each_still_with_its_parameters(first_run):
    folder, _ = first_run
    stats = [json.loads(line) for line in (folder / "out" / "tiny" / "stats.jsonl").read_text().splitlines()]
    images = index(folder)
    assert [image["image"] for image in images] == ["tiny/tiny_0001.png", "tiny/tiny_0004.png"]
    for image in images:
        counts = stats[image["frame"] - 1]["counts"]
        assert image["particles"] == sum(counts.values()) > 0 and image["counts"] == counts
        assert image["entry"] == "tiny" and image["figure"] == "Fig. 0" and image["scene"] == "tiny.toml"
        assert image["scale"] == 0.5 and image["grid"] == [12, 12, 12] and image["frames"] == 4
        assert image["thresholds"] == {"u_max": 1.0, "u_rel": 0.2, "rho_th": 0.1, "u_min": 0.03}
        assert image["bake_process_seconds"] > 0 and image["bake_seconds"] > 0 and not image["bake_skipped"]
        assert image["render_seconds"] > 0 and image["resolution"] == [96, 54] and image["samples"] == 4
    assert images[0]["counts"]["granular"] > 0 and images[0]["counts"]["dust_particles"] == 0


def test_a_second_run_skips_the_bake_and_a_refused_scene_leaves_the_images(first_run):
    folder, _ = first_run
    manifest = folder / "out" / "tiny" / "manifest.json"
    before = manifest.stat().st_mtime_ns
    bake_time = index(folder)[0]["bake_process_seconds"]
    proc = gallery(folder, "small", "--out", "out")  # tiny again, and broken
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "tiny: bake skipped" in proc.stdout and manifest.stat().st_mtime_ns == before
    errors = proc.stderr.strip().splitlines()
    assert len(errors) == 1 and errors[0].startswith("error: broken: the bake failed: ") and "settle" in errors[0]
    images = index(folder)
    assert [image["entry"] for image in images] == ["tiny", "tiny"]
    assert all(image["bake_skipped"] and image["bake_process_seconds"] == bake_time for image in images)
    assert (folder / "out" / "tiny" / "tiny_0004.png").is_file()


def test_the_docs_page_shows_each_image_with_its_parameters(first_run, tmp_path):
    folder, _ = first_run
    doc, images = tmp_path / "docs" / "gallery.md", tmp_path / "docs" / "images" / "gallery"
    command = [sys.executable, str(DOCS), str(folder / "out"), "--registry", str(folder / "registry.toml"),
               "--doc", str(doc), "--images", str(images)]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = doc.read_text()
    assert "![tiny, frame 1](images/gallery/tiny_0001.png) ![tiny, frame 4](images/gallery/tiny_0004.png)" in text
    assert (images / "tiny_0001.png").read_bytes() == (folder / "out" / "tiny" / "tiny_0001.png").read_bytes()
    assert ("`tiny.toml` at scale 0.5: grid 12x12x12, frames 1-4, thresholds (u_max, u_rel, rho_th, u_min) "
            "1, 0.2, 0.1, 0.03") in text
    first = next(image for image in json.loads((folder / "out" / "gallery.json").read_text())["images"])
    assert f"| 1 | {first['particles']:,} | {first['render_seconds']:.0f} s at 96x54, 4 samples |" in text
    assert "### Fig. 0 (b) (`broken`)" in text and "*Not rendered in this run.*" in text


def test_an_unknown_name_is_one_line_and_exit_2(tmp_path):
    write_registry(tmp_path)
    proc = gallery(tmp_path, "tiny", "nope", "--out", "out")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: unknown gallery entry or set nope; allowed: all, small, tiny, broken"]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("extra, message", [
    ('colour = [1, 0, 0]', "render.colour: unknown key; allowed: camera, target, lens"),
    ('dust_density = -1', "render.dust_density: allowed: 0 <= dust_density"),
    ('radius_scale = "big"', "render.radius_scale: allowed: 0 < radius_scale <= 100; got: 'big'"),
])
def test_a_bad_render_key_is_refused_before_anything_runs(tmp_path, extra, message):
    registry = write_registry(tmp_path, render_extra=extra)
    proc = gallery(tmp_path, "tiny", "--out", "out", registry=registry)
    assert proc.returncode == 2
    errors = proc.stderr.strip().splitlines()
    assert len(errors) == 1 and "registry.toml: scene[0] (tiny): " + message in errors[0], errors
    assert not (tmp_path / "out").exists()


def test_render_tables_are_checked_when_the_registry_is_read(tmp_path):
    plain = REGISTRY.replace("RENDER_EXTRA", "")
    (tmp_path / "r.toml").write_text(plain.replace("stills = [1, 4]", "stills = [9]"))
    with pytest.raises(GalleryError, match=r"scene\[0\] \(tiny\): render.stills: allowed: a list of frames 1..4"):
        load_gallery(tmp_path / "r.toml")
    (tmp_path / "r.toml").write_text(plain.replace("camera = [0.5, -0.9, 0.8]", ""))
    with pytest.raises(GalleryError, match=r"render.camera: missing; camera and target go together"):
        load_gallery(tmp_path / "r.toml")


def test_the_shipped_registry_has_a_render_table_for_every_entry():
    entries = load_gallery()
    assert entries
    for entry in entries:
        assert entry.render["camera"] is not None, f"{entry.name}: no camera in its [scene.render]"
        assert entry.render["stills"], entry.name
