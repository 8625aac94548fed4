"""One writer per cache folder: an advisory lock that dies with its process.

A bake, ``simcore mesh`` and ``simcore free`` hold ``DIR/.simcore.lock`` while they write.
The lock is the operating system's (``flock`` on POSIX, ``msvcrt.locking`` on Windows), not
the file's existence, so a process killed with ``kill -9`` or a crashed machine never leaves
it stuck: the kernel releases it with the process, and the next writer takes it over. The
file's text (who holds it) is only for the message a second writer gets.
"""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

LOCK_NAME = ".simcore.lock"


class CacheLocked(RuntimeError):
    """Another live process is writing into the cache folder (the message is one line)."""


def _try_lock(fd: int) -> bool:
    """Take an exclusive lock on ``fd`` without waiting; False when another process holds it."""
    try:
        import fcntl
    except ImportError:  # Windows
        import msvcrt

        try:
            os.lseek(fd, 0, os.SEEK_SET)
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def holder(folder: str | Path) -> dict | None:
    """Who holds the folder's lock now (pid, host, command, since), or None when nobody does."""
    path = Path(folder) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError:
        return None
    try:
        if _try_lock(fd):
            return None  # a stale file: its process is gone (we release on close)
        try:
            return json.loads(path.read_text(encoding="utf-8") or "{}")
        except (OSError, ValueError):
            return {}
    finally:
        os.close(fd)


def describe(info: dict | None) -> str:
    if not info:
        return "another simcore process"
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(info.get("since", 0)))
    where = f"pid {info.get('pid', '?')} on {info.get('host', '?')}"
    return f"simcore {info.get('command', '?')} ({where}, since {since})"


class CacheLock:
    """``with CacheLock(folder, "bake"):`` holds the folder's lock or raises :class:`CacheLocked`.

    Taking it: open (or create) the lock file, lock it, and check that the path still names
    the file we locked (a finishing writer unlinks it while holding the lock; whoever opened
    the old file before that retries on the new one).
    """

    def __init__(self, folder: str | Path, command: str):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.command = command
        self.fd: int | None = None

    def acquire(self) -> None:
        for _ in range(100):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise CacheLocked(f"cannot take the lock {self.path}: {exc.strerror or exc}") from None
            if not _try_lock(fd):
                os.close(fd)
                raise CacheLocked(f"{self.folder} is in use by {describe(holder(self.folder))}; "
                                  "wait for it to finish or stop it, or use another --out folder")
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                self.fd = fd
                self._write_holder()
                return
            os.close(fd)
        raise CacheLocked(f"cannot take the lock {self.path}: it keeps being replaced")

    def _write_holder(self) -> None:
        text = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                           "since": round(time.time())})
        os.ftruncate(self.fd, 0)
        os.lseek(self.fd, 0, os.SEEK_SET)
        os.write(self.fd, text.encode())

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)  # still holding it: nobody can take the old file
        except OSError:
            pass
        os.close(self.fd)
        self.fd = None

    def __enter__(self) -> CacheLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
