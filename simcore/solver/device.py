"""Choosing and starting Taichi's compute backend.

``auto`` picks CUDA, then Vulkan, then Metal, then the CPU, and reports which it chose; it
never picks a software Vulkan device (llvmpipe, lavapipe, SwiftShader: vulkan_probe.py), where
Taichi's CPU backend is many times faster. An explicit backend that this machine cannot run is
an error, never a silent fallback (``vulkan`` on a software device is still honoured).

The device's floats: 64-bit where it has them (the group sums, the pressure solve's dot
products and the mass accounts accumulate in f64), else f32 only (Metal; a Vulkan device
without shaderFloat64; any backend with ``SIMCORE_DEVICE_F64=0``): reductions.py. The kernels'
signatures are built when their modules are imported, so the choice is made once a process,
by the first of init_taichi and ``device_f64`` to run. docs/backends.md.
"""

import contextlib
import io
import os
from dataclasses import dataclass

from simcore.solver.llvm_codegen import skip_repeated_strength_reduction

ORDER = ("cuda", "vulkan", "metal", "cpu")
# On the CPU a parallel loop wakes Taichi's worker threads and waits for them: 0.1-0.3 ms a
# loop on the 2-core reference VM when the threads have gone to sleep between loops (as they
# do between the many short loops of a substep), as long as one thread takes to sweep
# 30-50k cells of a 7-point stencil. So a loop whose work, in cells of such a sweep, is below
# this divided by the threads runs on the launching thread alone (docs/benchmarks.md,
# "Issue 2's target, continued: serial sweeps on the CPU").
SERIAL_CELLS_TIMES_THREADS = 1 << 20
# Taichi's CPU backend hands out a parallel loop's iterations in tasks of 512 (its codegen's
# adaptive block size, the one every loop with runtime bounds gets, whatever loop_config or
# ti.init say): a loop of at most 512 iterations runs on one thread, however heavy each is. A
# loop over a few hundred heavy items (P2G's blocks) spreads them over the tasks by looping
# over ``items * heavy_item_stride()`` iterations and working on the multiples of the stride:
# HEAVY_ITEMS_PER_TASK items a task on the CPU; elsewhere the stride is 1, the plain loop.
CPU_TASK_ITERATIONS = 512
HEAVY_ITEMS_PER_TASK = 8


# Taichi's offline cache drops the least recently used quarter of its kernels whenever a
# process ends with the cache over offline_cache_max_size_of_files, 100 MB by default. The
# kernels of a few shipped scenes pass that: a cache that held the mudslide's, the dam break's
# and the paper bench's dusty rows' lost the dam break's, whose next bake compiled again (its
# first frame 21.8 s instead of 4.3 s); the test suite's kernels take 95 MB. Up to 1 GiB is
# kept; TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES (bytes) sets another limit, as it does for Taichi.
OFFLINE_CACHE_BYTES = 1 << 30
CACHE_SIZE_VARIABLE = "TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES"


def offline_cache_options() -> dict:
    """``ti.init``'s offline-cache arguments: on, with simcore's size limit unless the
    environment sets one."""
    if os.environ.get(CACHE_SIZE_VARIABLE):
        return {"offline_cache": True}
    return {"offline_cache": True, "offline_cache_max_size_of_files": OFFLINE_CACHE_BYTES}


F64_VARIABLE = "SIMCORE_DEVICE_F64"
NO_F64 = ("metal",)  # backends whose devices have no 64-bit floats (Apple GPUs)


class ArchError(RuntimeError):
    pass


@dataclass(frozen=True)
class Device:
    """The device a simulation runs on: Taichi's backend ("x64", "cuda", "vulkan", ...), the
    device's name, and whether its arrays and sums may use 64-bit floats."""

    backend: str
    name: str
    f64: bool

    @property
    def floats(self) -> str:
        return "f64" if self.f64 else "f32 only"

    def describe(self) -> str:
        return f"{self.backend} ({self.name}), device floats: {self.floats}"

    def manifest(self) -> dict:
        return {"backend": self.backend, "name": self.name, "floats": "f64" if self.f64 else "f32"}


_started: dict = {}  # (arch, debug) -> the backend's name, for the runtime now running
_f64: list = [None]  # the process's float choice, once made
_running: list = [None]  # the Device of the runtime now running


def device_f64(backend: str | None = None) -> bool:
    """Do the device's arrays, arguments and atomics use 64-bit floats? Fixed at the first
    call: SIMCORE_DEVICE_F64 (0 or 1) if set, else whether ``backend`` has them (f64 when
    no backend is named yet)."""
    if _f64[0] is None:
        _f64[0] = _wanted_f64(backend)
    return _f64[0]


def _wanted_f64(backend: str | None) -> bool:
    """What device_f64(backend) answers, without fixing it."""
    if _f64[0] is not None:
        return _f64[0]
    forced = os.environ.get(F64_VARIABLE, "")
    if forced not in ("", "0", "1"):
        raise ArchError(f"{F64_VARIABLE}={forced!r}: use 0 (f32 only on the device) or 1 (f64)")
    if forced:
        return forced == "1"
    return backend is None or _has_f64(backend)


def _has_f64(backend: str) -> bool:
    if backend in NO_F64:
        return False
    if backend == "vulkan":
        from simcore.solver.vulkan_probe import taichi_device, vulkan_devices

        devices = vulkan_devices()
        return not devices or taichi_device(devices).float64
    return True


def _available(name: str, arch: str) -> bool:
    """Can Taichi run ``name`` here (asked quietly: the Vulkan loader first, so that a
    machine without a Vulkan device prints no RHI error)? ``auto`` never takes a software
    Vulkan device."""
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")
    import taichi as ti
    from taichi.lang.misc import is_arch_supported

    ti.set_logging_level(ti.ERROR)  # not "libcuda.so lib not found" on every machine without CUDA
    if name == "vulkan":
        from simcore.solver.vulkan_probe import vulkan_devices

        devices = vulkan_devices()
        if not devices or (arch == "auto" and all(d.software for d in devices)):
            return False
    return is_arch_supported(getattr(ti, name))


def _candidates(arch: str):
    """The backends init_taichi(arch) tries, in order, each with its floats (device_f64)."""
    for name in ORDER if arch == "auto" else (arch,):
        if not _available(name, arch):
            continue
        f64 = _wanted_f64(name)
        if f64 and not _has_f64(name):
            if arch == "auto":
                continue
            raise ArchError(f"the {name} device has no 64-bit floats and this process loaded the solver with "
                            f"them; run it with {F64_VARIABLE}=0")
        yield name, f64


def planned_device(arch: str = "auto") -> Device:
    """The device init_taichi(arch) would start, found without starting Taichi (ArchError
    when there is none)."""
    import platform

    for name, f64 in _candidates(arch):
        cpu = "arm64" if platform.machine().lower() in ("arm64", "aarch64") else "x64"
        return Device(cpu if name == "cpu" else name, device_name(name), f64)
    raise ArchError(_unavailable(arch))


def _unavailable(arch: str) -> str:
    return f"arch {arch!r} is not available on this machine; use --arch auto or cpu"


def init_taichi(arch: str = "auto", debug: bool = False) -> str:
    """Initialise Taichi on ``arch`` and return the backend's name (e.g. "cuda", "x64"). A
    second call with the same arguments keeps the running runtime and every kernel it has
    compiled (launch.py: kernels do not depend on the scene, so any number of simulations in
    one process share them)."""
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")
    import taichi as ti

    if (arch, debug) in _started and ti.lang.impl.get_runtime().prog is not None:
        return _started[(arch, debug)]
    _started.clear()

    ti.set_logging_level(ti.ERROR)
    for name, f64 in _candidates(arch):
        device_f64(name)
        if name == "cpu":
            skip_repeated_strength_reduction()  # a kernel's load from the cache: llvm_codegen.py
        with contextlib.redirect_stdout(io.StringIO()):  # Taichi's banner; stdout stays ours
            ti.reset()
            ti.init(arch=getattr(ti, name), default_fp=ti.f32, debug=debug, log_level=ti.ERROR,
                    **offline_cache_options())
        chosen = ti.lang.impl.current_cfg().arch
        if name == "cpu" or chosen not in (ti.x64, ti.arm64):
            _started[(arch, debug)] = chosen.name
            _running[0] = Device(chosen.name, device_name(name), f64)
            return chosen.name
    raise ArchError(_unavailable(arch))


_forced_serial: list = [None]  # serial_loops' choice while it is in force


def running_device() -> Device | None:
    """The device of the runtime init_taichi started (None before)."""
    return _running[0]


def device_name(arch: str) -> str:
    """The device a backend runs on, in words, for benchmark headers and manifests: the GPU's
    name on CUDA (nvidia-smi) and Vulkan (the loader), else the host's processor and thread
    count."""
    if arch == "vulkan":
        from simcore.solver.vulkan_probe import taichi_device, vulkan_devices

        devices = vulkan_devices()
        return taichi_device(devices).name if devices else "Vulkan device"
    if arch == "metal":
        return "Apple GPU"
    if arch == "cuda":
        import subprocess

        try:
            return subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                                  capture_output=True, text=True, timeout=10).stdout.strip() or "CUDA GPU"
        except (OSError, subprocess.SubprocessError):
            return "CUDA GPU"
    import platform

    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} threads"


def is_cpu() -> bool:
    """Is Taichi running on its CPU backend?"""
    import taichi as ti

    return ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)


def run_serially(work: int) -> bool:
    """Should a loop run serially? ``work`` is its cost in cells of a pressure sweep (the cells
    of a box for the pressure solve; kernels that do more per cell scale it up). Only ever on
    the CPU backend, when the loop is too short to pay for waking the other threads
    (SERIAL_CELLS_TIMES_THREADS)."""
    import taichi as ti

    cfg = ti.lang.impl.current_cfg()
    if cfg.arch not in (ti.x64, ti.arm64):
        return False
    if _forced_serial[0] is not None:
        return _forced_serial[0]
    return work * max(cfg.cpu_max_num_threads, 1) < SERIAL_CELLS_TIMES_THREADS


@contextlib.contextmanager
def serial_loops(serial: bool | None):
    """Within: every run_serially on the CPU answers ``serial`` (None: by the work, as
    always). ``simcore warmup`` compiles both variants of each kernel with it."""
    previous, _forced_serial[0] = _forced_serial[0], serial
    try:
        yield
    finally:
        _forced_serial[0] = previous


def heavy_item_stride() -> int:
    """The iterations a loop over heavy items spends on each (CPU_TASK_ITERATIONS)."""
    return CPU_TASK_ITERATIONS // HEAVY_ITEMS_PER_TASK if is_cpu() else 1
