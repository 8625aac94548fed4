"""Wall-clock time per solver phase (for ``simcore bench``); free when disabled."""

import time
from contextlib import contextmanager

import taichi as ti


class PhaseTimers:
    def __init__(self, enabled: bool = False):
        self.enabled = enabled
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, phase: str):
        if not self.enabled:
            yield
            return
        ti.sync()
        start = time.perf_counter()
        yield
        ti.sync()
        self.seconds[phase] = self.seconds.get(phase, 0.0) + time.perf_counter() - start

    def reset(self) -> None:
        self.seconds.clear()
