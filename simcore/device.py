"""Choosing and starting Taichi's compute backend.

``auto`` picks CUDA, then Vulkan, then Metal, then the CPU, and reports which it chose. An
explicit backend that this machine cannot run is an error, never a silent fallback.
"""

import contextlib
import io
import os

ORDER = ("cuda", "vulkan", "metal", "cpu")


class ArchError(RuntimeError):
    pass


def init_taichi(arch: str = "auto", debug: bool = False) -> str:
    """Initialise Taichi on ``arch`` and return the backend's name (e.g. "cuda", "x64")."""
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")
    import taichi as ti
    from taichi.lang.misc import is_arch_supported

    ti.set_logging_level(ti.ERROR)
    wanted = ORDER if arch == "auto" else (arch,)
    for name in wanted:
        if not is_arch_supported(getattr(ti, name)):
            continue
        with contextlib.redirect_stdout(io.StringIO()):  # Taichi's banner; stdout stays ours
            ti.reset()
            ti.init(arch=getattr(ti, name), default_fp=ti.f32, debug=debug, log_level=ti.ERROR,
                    offline_cache=True)
        chosen = ti.lang.impl.current_cfg().arch
        if name == "cpu" or chosen not in (ti.x64, ti.arm64):
            return chosen.name
    raise ArchError(f"arch {arch!r} is not available on this machine; use --arch auto or cpu")
