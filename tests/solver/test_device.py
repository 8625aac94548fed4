"""Choosing the device (simcore/solver/device.py): on a machine whose Vulkan loader finds no
device, probing Vulkan prints nothing, ``auto`` runs on the CPU backend and an explicit
``vulkan`` is one line; the device is named with its floats."""

import os
import subprocess
import sys

NO_ICD = "/nonexistent/icd.json"  # the loader finds no driver: no Vulkan device
NO_VULKAN_DEVICE = {**os.environ, "VK_ICD_FILENAMES": NO_ICD, "VK_DRIVER_FILES": NO_ICD}
PROBE = ("from simcore.solver.device import ArchError, init_taichi, running_device\n"
         "try:\n    init_taichi({arch!r}); print(running_device().describe())\n"
         "except ArchError as exc:\n    print('ArchError:', exc)\n")


def probe(arch: str, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", PROBE.format(arch=arch)], capture_output=True, text=True,
                          env=env, timeout=120)


def test_auto_without_a_vulkan_device_is_quiet_and_runs_on_the_cpu():
    result = probe("auto", NO_VULKAN_DEVICE)
    assert result.returncode == 0, result.stderr
    assert "RHI Error" not in result.stderr and "Vulkan" not in result.stderr
    assert result.stdout.strip().startswith(("x64 (", "arm64 (", "cuda ("))


def test_vulkan_without_a_device_is_one_line():
    result = probe("vulkan", NO_VULKAN_DEVICE)
    assert result.stdout.strip() == ("ArchError: arch 'vulkan' is not available on this machine; "
                                     "use --arch auto or cpu")
    assert "RHI Error" not in result.stderr


def test_the_device_is_named_with_its_floats():
    result = probe("cpu", {**os.environ, "SIMCORE_DEVICE_F64": "0"})
    assert result.stdout.strip().endswith(", device floats: f32 only"), result.stdout
    result = probe("cpu", os.environ)
    assert result.stdout.strip().endswith(", device floats: f64"), result.stdout


CACHE_PROBE = ("import taichi as ti\nfrom simcore.solver.device import init_taichi\ninit_taichi('cpu')\n"
               "c = ti.lang.impl.current_cfg()\n"
               "print(c.offline_cache, c.offline_cache_cleaning_policy, c.offline_cache_max_size_of_files)\n")


def test_the_offline_cache_keeps_a_gibibyte_of_kernels():
    """Taichi drops the least recently used quarter of its cached kernels whenever a process
    ends with more than 100 MB cached, less than the shipped scenes' kernels take: a bake of a
    scene baked before would compile again. init_taichi keeps up to 1 GiB (still LRU beyond
    it), and TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES, Taichi's own variable, still sets the limit."""
    from simcore.solver.device import CACHE_SIZE_VARIABLE, OFFLINE_CACHE_BYTES

    env = {k: v for k, v in os.environ.items() if k != CACHE_SIZE_VARIABLE}
    run = subprocess.run([sys.executable, "-c", CACHE_PROBE], capture_output=True, text=True, env=env, timeout=120)
    assert run.stdout.strip().splitlines()[-1].split() == ["True", "lru", str(OFFLINE_CACHE_BYTES)], run.stderr
    assert OFFLINE_CACHE_BYTES == 2**30
    run = subprocess.run([sys.executable, "-c", CACHE_PROBE], capture_output=True, text=True,
                         env={**env, CACHE_SIZE_VARIABLE: "5000000"}, timeout=120)
    assert run.stdout.strip().splitlines()[-1].split() == ["True", "lru", "5000000"], run.stderr
