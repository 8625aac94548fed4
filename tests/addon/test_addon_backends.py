"""The add-on's Backend menu end to end, headless: the main scene (tests/addon/test_addon.py)
at 8 cells, baked through the blocking operator on the CPU and on Vulkan (the software device
in CI: the ``vulkan`` marker), then loaded; the cache's manifest names the device it ran on."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from test_addon import home, session, zip_path  # noqa: F401  (the extension, installed)

from simcore.io.manifest import read_manifest
from simcore.io.ply import read_particles

pytestmark = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs bpy (Blender as a module)")
FRAMES = 2
BACKENDS = {"CPU": ("x64", "arm64"), "VULKAN": ("vulkan",)}


@pytest.mark.parametrize("backend", ["CPU", pytest.param("VULKAN", marks=pytest.mark.vulkan)])
def test_the_backend_menu_bakes_on_that_backend_and_loads(home, tmp_path, backend):  # noqa: F811
    blend = str(tmp_path / "shot.blend")
    session(home, "build", blend=blend, resolution=8, frames=FRAMES)
    bake = session(home, "bake", blend=blend, settings={"backend": backend})
    assert bake == {"state": "done", "frame": FRAMES, "error": "", "particles": "Domain Particles",
                    "operator_error": ""}
    assert read_manifest(tmp_path / "cache")["device"]["backend"] in BACKENDS[backend]
    shown = session(home, "inspect", blend=blend, frames=[FRAMES], attributes=["id"])["frames"][str(FRAMES)]
    ply = read_particles(tmp_path / "cache" / "particles" / f"particles_{FRAMES:04d}.ply")
    assert shown["count"] == len(ply) > 0
    assert np.array_equal(np.sort(shown["id"]), np.sort(ply["id"]))
