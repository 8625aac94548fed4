"""The wedge's engine: Dask distributed, one task a variant, each running ``simcore bake`` in
its own process.

The client connects to ``--scheduler tcp://HOST:PORT`` (workers started with ``dask worker``,
on machines that see the wedge's folder at the same path) or starts an embedded
``LocalCluster``: one worker a GPU (each bake pinned to its GPU), or one on a CPU-only machine,
since one bake uses every core. Bakes go to workers with a ``GPU`` resource whenever the
cluster has some and the bake's backend is not the CPU.

A task is safe to run again: it skips a variant whose cache is complete and verified,
resumes one with a checkpoint of the same scene file, and bakes the rest from the start.
When its worker dies, the scheduler runs it on another worker, where it resumes (the bake
it started was told to stop by the kernel, ``PR_SET_PDEATHSIG``, and releases the cache's
lock after its frame; the task waits for that lock). When the client sets the wedge's stop
event (Ctrl+C), every running bake is asked to stop after its frame (SIGINT) and the tasks
not started yet return at once.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from simcore.io.lock import holder
from simcore.io.manifest import CacheError, baked_through, read_manifest
from simcore.io.verify import verify_cache

EXIT_OK, EXIT_BAD_INPUT, EXIT_STOPPED = 0, 2, 130
POLL_S = 0.5
LOCK_WAIT_S = 300.0  # how long a retried task waits for the bake it replaces to let go of the cache


@dataclass(frozen=True)
class BakeJob:
    """What one task bakes: a variant's scene file into its cache folder."""

    name: str
    scene: str
    cache: str
    frames: tuple[int, int]
    scale: float
    arch: str | None
    allow_outside_paths: bool
    pin_gpu: bool = False  # an embedded cluster's GPU worker: the bake sees only its own GPU

    @property
    def log(self) -> Path:
        """The bake's output, next to its cache: DIR/NAME.log."""
        return Path(self.cache).with_suffix(".log")


def cache_state(job: BakeJob) -> str:
    """``complete`` (every frame, verified), ``resumable`` (a checkpoint of this scene file at
    this scale and first frame) or ``fresh``."""
    last = baked_through(job.cache, job.scene, job.scale, job.frames[0])
    if last is None:
        return "fresh"
    if last >= job.frames[1] and verify_cache(job.cache).ok:
        return "complete"
    return "resumable"


def frames_done(cache: str | Path) -> int:
    """The frames the cache's manifest lists as finished (0 without one)."""
    try:
        return int(read_manifest(cache)["frames_completed"])
    except (CacheError, OSError, KeyError, TypeError, ValueError):
        return 0


def bake_command(job: BakeJob, resume: bool) -> list[str]:
    args = [sys.executable, "-m", "simcore", "bake", job.scene, "--out", job.cache,
            "--frames", f"{job.frames[0]}-{job.frames[1]}", "--scale", f"{job.scale:g}", "--progress", "json"]
    if job.arch:
        args += ["--arch", job.arch]
    if job.allow_outside_paths:
        args.append("--allow-outside-paths")
    if resume:
        args.append("--resume")
    return args


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """The bake gets SIGTERM (stop after the frame) when the worker that started it dies."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def run_bake(job: BakeJob, stop_event: str | None = None) -> dict:
    """The task: bake ``job`` unless its cache is complete; return its outcome
    (``name``, ``state``: done, skipped, stopped or failed, ``exit_code``, ``error``, ``seconds``).
    A bake killed by a signal raises, so that Dask retries the task."""
    stopping = _stop_flag(stop_event)
    start = time.perf_counter()

    def outcome(state: str, code: int | None = None, error: str = "") -> dict:
        return {"name": job.name, "state": state, "exit_code": code, "error": error,
                "seconds": round(time.perf_counter() - start, 2)}

    while True:
        if stopping():
            return outcome("stopped", EXIT_STOPPED)
        _wait_for_lock(job.cache, stopping)
        state = cache_state(job)
        if state == "complete":
            return outcome("skipped", EXIT_OK)
        code = _bake(job, state == "resumable", stopping)
        if code == EXIT_OK:
            return outcome("done", code)
        if code == EXIT_STOPPED:
            return outcome("stopped", code)
        error = _error_line(job.log)
        if code == EXIT_BAD_INPUT and holder(job.cache) is not None:
            continue  # the bake this task replaces still holds the cache: wait for it, then resume
        if code < 0:
            raise RuntimeError(f"{job.name}: the bake was killed by signal {-code}: {error}")
        return outcome("failed", code, error or f"exit status {code}")


def _bake(job: BakeJob, resume: bool, stopping) -> int:
    """Run the bake process until it exits; SIGINT it once ``stopping()``."""
    env = dict(os.environ)
    if job.pin_gpu:
        from distributed import get_worker

        env["CUDA_VISIBLE_DEVICES"] = str(get_worker().name)
    Path(job.cache).mkdir(parents=True, exist_ok=True)
    with open(job.log, "a", encoding="utf-8") as log:
        process = subprocess.Popen(bake_command(job, resume), cwd=job.cache, env=env, stdin=subprocess.DEVNULL,
                                   stdout=log, stderr=log, preexec_fn=_die_with_parent)
        signalled = False
        while process.poll() is None:
            if not signalled and stopping():
                process.send_signal(signal.SIGINT)
                signalled = True
            time.sleep(POLL_S)
    return process.returncode


def _wait_for_lock(cache: str, stopping) -> None:
    deadline = time.monotonic() + LOCK_WAIT_S
    while holder(cache) is not None and time.monotonic() < deadline and not stopping():
        time.sleep(POLL_S)


def _error_line(log: Path) -> str:
    try:
        lines = log.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return ""
    errors = [line.removeprefix("error: ") for line in lines if line.startswith("error: ")]
    return errors[-1] if errors else ""


def _stop_flag(name: str | None):
    """A callable telling whether the wedge's stop event is set (never, without a name)."""
    if name is None:
        return lambda: False
    from distributed import Event

    event = Event(name)
    return event.is_set


# -- the client's side --------------------------------------------------------------------------
def gpu_count() -> int:
    """The NVIDIA GPUs ``nvidia-smi -L`` lists (0 without it)."""
    smi = shutil.which("nvidia-smi")
    if smi is None:
        return 0
    try:
        listed = subprocess.run([smi, "-L"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.TimeoutExpired):
        return 0
    return sum(line.startswith("GPU ") for line in listed.splitlines())


@contextmanager
def connect(scheduler: str | None, arch: str | None):
    """A Dask client: to ``scheduler``, or to an embedded LocalCluster. Yields
    ``(client, submit_options, pin_gpu)``: the resources a bake asks for, and whether each
    bake is pinned to its worker's GPU."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler, timeout="30s") as client:
            workers = client.scheduler_info()["workers"].values()
            gpus = any("GPU" in w.get("resources", {}) for w in workers)
            yield client, _resources(gpus, arch), False
        return
    gpus = gpu_count() if arch != "cpu" else 0
    with LocalCluster(n_workers=max(gpus, 1), threads_per_worker=1, processes=False, dashboard_address=None,
                      resources={"GPU": 1} if gpus else None) as cluster, Client(cluster) as client:
        yield client, _resources(gpus > 0, arch), gpus > 0


def _resources(gpus: bool, arch: str | None) -> dict:
    return {"resources": {"GPU": 1}} if gpus and arch != "cpu" else {}


def submit(client, jobs: list[BakeJob], options: dict, stop_event: str) -> dict:
    """One task a job (retried twice on an exception, and by the scheduler when a worker is
    lost); returns ``{name: future}``."""
    return {job.name: client.submit(run_bake, job, stop_event, key=f"bake-{job.name}-{stop_event}", retries=2,
                                    pure=False, **options) for job in jobs}

