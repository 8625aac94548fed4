"""Choosing and starting Taichi's compute backend.

``auto`` picks CUDA, then Vulkan, then Metal, then the CPU, and reports which it chose; it
never picks a software Vulkan device (llvmpipe, lavapipe, SwiftShader: vulkan_probe.py), where
Taichi's CPU backend is many times faster. An explicit backend that this machine cannot run is
an error, never a silent fallback (``vulkan`` on a software device is still honoured).
"""

import contextlib
import io
import os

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


class ArchError(RuntimeError):
    pass


_started: dict = {}  # (arch, debug) -> the backend's name, for the runtime now running


def init_taichi(arch: str = "auto", debug: bool = False) -> str:
    """Initialise Taichi on ``arch`` and return the backend's name (e.g. "cuda", "x64"). A
    second call with the same arguments keeps the running runtime and every kernel it has
    compiled (launch.py: kernels do not depend on the scene, so any number of simulations in
    one process share them)."""
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")
    import taichi as ti
    from taichi.lang.misc import is_arch_supported

    if (arch, debug) in _started and ti.lang.impl.get_runtime().prog is not None:
        return _started[(arch, debug)]
    _started.clear()

    ti.set_logging_level(ti.ERROR)
    wanted = ORDER if arch == "auto" else (arch,)
    for name in wanted:
        if not is_arch_supported(getattr(ti, name)):
            continue
        if arch == "auto" and name == "vulkan":
            from simcore.solver.vulkan_probe import only_software_vulkan

            if only_software_vulkan():
                continue
        with contextlib.redirect_stdout(io.StringIO()):  # Taichi's banner; stdout stays ours
            ti.reset()
            ti.init(arch=getattr(ti, name), default_fp=ti.f32, debug=debug, log_level=ti.ERROR,
                    offline_cache=True)
        chosen = ti.lang.impl.current_cfg().arch
        if name == "cpu" or chosen not in (ti.x64, ti.arm64):
            _started[(arch, debug)] = chosen.name
            return chosen.name
    raise ArchError(f"arch {arch!r} is not available on this machine; use --arch auto or cpu")


_forced_serial: list = [None]  # serial_loops' choice while it is in force


def device_name(arch: str) -> str:
    """The device a backend runs on, in words, for benchmark headers: the GPU's name on CUDA
    (nvidia-smi), else the host's processor and thread count."""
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
