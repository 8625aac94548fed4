"""Shared set-up of the test suite: one CPU Taichi runtime, the scene-file builder.

One Taichi runtime for the whole run (``device.init_taichi`` keeps the running one), and
kernels that read the grid's shape at run time (``SIMCORE_KERNEL_SHAPES=runtime``, set before
simcore is imported and inherited by every ``simcore bake`` a test starts): each kernel then
compiles once for the whole suite, whatever the scenes' resolutions, and Taichi's offline cache
serves it to the subprocesses. Bakes use the shape-specialised kernels (the default);
tests/solver/test_compile.py checks that both give the same results.

The TOML writer and the scene builder are plain functions in ``support.py`` (hypothesis tests
and module-level helpers call them directly); the fixtures below wrap them. tests/README.md
shows the suite's layout (one folder per layer of simcore) and what each shared piece is for.
"""

import os

import pytest

os.environ.setdefault("SIMCORE_KERNEL_SHAPES", "runtime")


@pytest.fixture(scope="session")
def taichi_cpu():
    """Taichi on its CPU backend (one runtime per test process)."""
    from simcore.solver.device import init_taichi

    init_taichi("cpu")
    import taichi

    return taichi


@pytest.fixture(scope="session")
def vulkan():
    """A Vulkan device for the tests marked ``vulkan`` (docs/testing.md, "The Vulkan tier"):
    elsewhere they skip with one line; under CI (the ``CI`` variable set) they fail."""
    from simcore.solver.vulkan_probe import vulkan_devices

    devices = vulkan_devices()
    if not devices:
        reason = "no Vulkan device (apt-get install mesa-vulkan-drivers libvulkan1: docs/testing.md)"
        if os.environ.get("CI"):
            pytest.fail(f"CI is set and {reason}", pytrace=False)
        pytest.skip(reason)
    return devices


@pytest.fixture(autouse=True)
def _vulkan_marker(request):
    """A test marked ``vulkan`` gets the ``vulkan`` fixture's check."""
    if request.node.get_closest_marker("vulkan"):
        request.getfixturevalue("vulkan")


@pytest.fixture
def scene_file(tmp_path):
    """``scene_file(scene, name="scene.toml", **fill)``: write a scene (a dict, or TOML text
    formatted with ``fill``) into this test's folder and return its path."""
    from support import write_scene

    return lambda scene, name="scene.toml", **fill: write_scene(tmp_path, scene, name, **fill)
