"""The solver as Blender sees it: a separate process run by an argument list.

Which command runs simcore (a Python interpreter that has it installed, or the ``simcore``
executable), the ``simcore --version`` handshake, and a running bake: its JSON progress
lines (``simcore bake --progress json``), its exit status and its cancellation;
``simcore mesh``, which rebuilds a bake's liquid surface meshes, run the same way; and
``simcore free``. The engine's
contract is in docs/cli.md. Plain Python: no ``bpy`` here, and never taichi in
Blender's process.
"""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import subprocess
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path

EXIT_OK, EXIT_BAD_INPUT, EXIT_FAILED, EXIT_STOPPED = 0, 2, 3, 130
HANDSHAKE_TIMEOUT_S = 60.0
_VERSION = re.compile(r"simcore (\d+\.\d+\S*)")
_MESHED = re.compile(r"frame (\d+): ")  # simcore mesh's report of a finished frame (stderr)


class SolverError(RuntimeError):
    """The solver cannot be run (one line, for the UI)."""


def solver_command(path: str) -> list[str]:
    """The arguments that start simcore: ``[PYTHON, "-m", "simcore"]`` for an interpreter,
    ``[SIMCORE]`` for the executable (a file named ``simcore*``), or the ``simcore`` found on
    ``PATH`` when ``path`` is empty."""
    path = path.strip()
    if not path:
        found = shutil.which("simcore")
        if found is None:
            raise SolverError("no solver set: in the add-on's preferences, choose the Python that has "
                              "simcore installed, or the simcore executable")
        return [found]
    program = Path(path).expanduser()
    if not program.is_file():
        raise SolverError(f"solver not found: {program} is not a file (see the add-on's preferences)")
    if program.name.lower().removesuffix(".exe").startswith("simcore"):
        return [str(program)]
    return [str(program), "-m", "simcore"]


def handshake(command: list[str], timeout: float = HANDSHAKE_TIMEOUT_S) -> str:
    """Run ``simcore --version`` through ``command``; return the version or raise SolverError."""
    done = _run([*command, "--version"], timeout)
    match = _VERSION.search(done.stdout)
    if done.returncode != 0 or match is None:
        said = (done.stdout + done.stderr).strip().splitlines()
        raise SolverError(f"{' '.join(command)} is not a working simcore: "
                          f"{said[-1] if said else f'exit status {done.returncode}'}")
    return match[1]


def validate(command: list[str], scene: Path, timeout: float = HANDSHAKE_TIMEOUT_S) -> str:
    """Run ``simcore validate``; return its summary or raise SolverError with its error line."""
    done = _run([*command, "validate", str(scene)], timeout)
    if done.returncode != 0:
        said = done.stderr.strip().splitlines()
        raise SolverError(said[-1].removeprefix("error: ") if said else f"exit status {done.returncode}")
    return done.stdout.strip()


def free(command: list[str], cache: Path, timeout: float = HANDSHAKE_TIMEOUT_S) -> str:
    """Run ``simcore free``: it deletes exactly the cache's own files (those its manifest lists,
    inside the folder, never through a symlink), holding the folder's lock. Return its first
    line ("DIR: deleted N files and the manifest") or raise SolverError with its error line."""
    done = _run([*command, "free", str(cache)], timeout)
    if done.returncode != 0:
        said = done.stderr.strip().splitlines()
        raise SolverError(said[-1].removeprefix("error: ") if said else f"exit status {done.returncode}")
    return done.stdout.strip().splitlines()[0]


def _run(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    """A short solver command (no shell), its output captured; failures as SolverError."""
    try:
        return subprocess.run(args, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL,
                              **_no_console())
    except OSError as exc:
        raise SolverError(f"cannot run {args[0]}: {exc.strerror or exc}") from None
    except subprocess.TimeoutExpired:
        raise SolverError(f"{' '.join(args)} did not answer within {timeout:g} s") from None


def bake_arguments(command: list[str], scene: Path, cache: Path, frames: tuple[int, int],
                   arch: str | None = None, resume: bool = False) -> list[str]:
    """The argument list of ``simcore bake`` with JSON progress."""
    args = [*command, "bake", str(scene), "--out", str(cache), "--frames", f"{frames[0]}-{frames[1]}",
            "--progress", "json"]
    if arch:
        args += ["--arch", arch]
    if resume:
        args.append("--resume")
    return args


def mesh_arguments(command: list[str], cache: Path, refinement: int | None = None,
                   adaptivity: float | None = None, arch: str | None = None) -> list[str]:
    """The argument list of ``simcore mesh``: every finished frame's surface rebuilt from its
    particles, with ``refinement`` and ``adaptivity`` instead of the bake's scene's."""
    args = [*command, "mesh", str(cache)]
    if refinement is not None:
        args += ["--refinement", str(refinement)]
    if adaptivity is not None:
        args += ["--adaptivity", f"{adaptivity:g}"]
    if arch:
        args += ["--arch", arch]
    return args


@dataclass
class BakeStatus:
    """What the UI shows about a bake; updated from the engine's progress events."""

    frame_start: int
    frame_end: int
    state: str = "starting"  # starting, running, done, stopped, failed
    frame: int | None = None  # the last frame written
    eta_s: float | None = None
    arch: str = ""
    message: str = ""  # the engine's latest message
    error: str = ""  # the engine's one-line error, or why the process ended badly
    exit_code: int | None = None
    compiling: int = 0  # kernels compiled since the last frame, while the solver compiles
    compile_s: float = 0.0

    @property
    def fraction(self) -> float:
        if self.state == "done":
            return 1.0
        if self.frame is None:
            return 0.0
        return (self.frame - self.frame_start + 1) / (self.frame_end - self.frame_start + 1)

    @property
    def finished(self) -> bool:
        return self.state in ("done", "stopped", "failed")

    def apply(self, event: dict) -> None:
        """Take in one progress event; unknown events and keys are ignored."""
        kind = event.get("event")
        if kind == "start":
            self.state = "running"
            self.arch = str(event.get("arch", ""))
            self.frame_start = int(event.get("frame_start", self.frame_start))
            self.frame_end = int(event.get("frame_end", self.frame_end))
        elif kind == "compile":  # the first frame compiles the solver's kernels
            self.compiling = 0 if event.get("done") else int(event.get("kernels", 0))
            self.compile_s = float(event.get("seconds", 0.0))
            kernels = event.get("kernels", 0)
            self.message = (f"compiled {kernels} kernels in {self.compile_s:.0f} s" if event.get("done")
                            else f"compiling the solver's kernels ({self.compiling}, {self.compile_s:.0f} s)")
        elif kind == "frame":
            self.state = "running"
            self.compiling = 0
            self.frame = int(event["frame"])
            self.frame_end = int(event.get("of", self.frame_end))
            self.eta_s = event.get("eta_s")
        elif kind == "message":
            self.message = str(event.get("message", ""))
        elif kind in ("stopped", "done") and "frame" in event:
            self.frame = int(event["frame"])
        elif kind == "error":
            self.error = str(event.get("message", ""))

    def end(self, exit_code: int, stderr_tail: list[str]) -> None:
        """Record how the process ended; the error is the engine's own line when it gave one."""
        self.exit_code = exit_code
        self.eta_s = None
        if exit_code == EXIT_OK:
            self.state = "done"
            return
        if exit_code == EXIT_STOPPED:
            self.state = "stopped"
            return
        self.state = "failed"
        if not self.error:
            lines = [line.strip() for line in stderr_tail if line.strip()]
            said = [line.removeprefix("error: ") for line in lines if line.startswith("error: ")]
            if said:
                self.error = said[-1]
            elif exit_code < 0:
                self.error = f"the solver was killed by signal {-exit_code}"
            else:
                last = f": {lines[-1]}" if lines else ""
                self.error = f"the solver exited with status {exit_code}{last}"


class BakeProcess:
    """``simcore bake --progress json`` running in the background.

    Two reader threads collect its stdout (progress events) and stderr; :meth:`poll` hands the
    new events to :attr:`status` without ever blocking Blender's UI.
    """

    def __init__(self, args: list[str], frames: tuple[int, int], cwd: str | Path | None = None):
        self.args = list(args)
        self.status = BakeStatus(*frames)
        self._events: queue.Queue = queue.Queue()
        self._stderr: deque[str] = deque(maxlen=40)
        try:
            self._process = subprocess.Popen(
                self.args, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True, encoding="utf-8", errors="replace", bufsize=1, **_no_console())
        except OSError as exc:
            raise SolverError(f"cannot start {self.args[0]}: {exc.strerror or exc}") from None
        self._readers = [
            threading.Thread(target=self._read_events, daemon=True),
            threading.Thread(target=self._read_stderr, daemon=True),
        ]
        for reader in self._readers:
            reader.start()

    def _read_events(self) -> None:
        for line in self._process.stdout:
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                continue  # not a progress line (a library's banner, say)
            if isinstance(event, dict):
                self._events.put(event)

    def _read_stderr(self) -> None:
        for line in self._process.stderr:
            self._stderr.append(line.rstrip("\n"))

    def poll(self) -> list[dict]:
        """Apply the events that arrived since the last call and return them; once the process
        has exited and its output is read, :attr:`status` holds the outcome."""
        exited = self.status.exit_code is None and self._process.poll() is not None
        if exited:
            for reader in self._readers:  # they stop at the end of the output
                reader.join(timeout=5.0)
        events = []
        while not self._events.empty():
            events.append(self._events.get_nowait())
        for event in events:
            self.status.apply(event)
        if exited:
            self.status.end(self._process.returncode, list(self._stderr))
        return events

    def cancel(self) -> None:
        """Ask the bake to stop after the frame it is writing (SIGINT on POSIX). Windows has no
        SIGINT for a child process, so there it is terminated: finished frames are kept either
        way, because every cache file is written atomically."""
        if self._process.poll() is not None:
            return
        if os.name == "posix":
            self._process.send_signal(signal.SIGINT)
        else:
            self._process.terminate()

    def wait(self, timeout: float | None = None) -> BakeStatus:
        """Block until the process ends (for scripts and tests); return its status."""
        self._process.wait(timeout=timeout)
        self.poll()
        return self.status


class MeshProcess(BakeProcess):
    """``simcore mesh`` running in the background: it has no JSON progress, so each of its
    ``frame N: ...`` report lines (stderr) becomes a frame event. Stopped (Ctrl+C, which it
    does not catch), it counts as stopped, not failed: the meshes it wrote are whole files."""

    _cancelled = False

    def _read_stderr(self) -> None:
        for line in self._process.stderr:
            line = line.rstrip("\n")
            self._stderr.append(line)
            match = _MESHED.match(line)
            if match:
                self._events.put({"event": "frame", "frame": int(match[1])})

    def cancel(self) -> None:
        self._cancelled = True
        super().cancel()

    def poll(self) -> list[dict]:
        events = super().poll()
        if self._cancelled and self.status.state == "failed":
            self.status.state, self.status.error = "stopped", ""
        return events


def _no_console() -> dict:
    """On Windows, keep the solver from opening a console window of its own."""
    return {"creationflags": subprocess.CREATE_NO_WINDOW} if os.name == "nt" else {}

