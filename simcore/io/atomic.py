"""Atomic file writes: a temporary file in the same folder, fsync, then ``os.replace``.

A reader (or a crash) never sees a half-written file under the final name: either the
old file, the complete new one, or nothing. Leftover temporaries are named ``.NAME.*.tmp``
and can be swept with :func:`remove_stale_temporaries`.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

TEMP_SUFFIX = ".tmp"


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (parent folders are created); return the path."""
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as handle:
            handle.write(data)
    return Path(path)


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """For writers that need a file name (OpenVDB's ``write``): yield a temporary path
    ``.NAME.XXXX.tmp`` next to ``path``; when the block ends without an error, fsync the
    file and rename it over ``path``, else delete it. Parent folders are created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_SUFFIX, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp_name)
        with open(tmp_name, "rb+") as handle:
            os.fsync(handle.fileno())
        os.chmod(tmp_name, 0o644)  # mkstemp creates 0600; give the file ordinary permissions
        os.replace(tmp_name, path)
    except BaseException:
        try:
            os.unlink(tmp_name)
        except FileNotFoundError:
            pass
        raise
    _fsync_folder(path.parent)


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode(encoding))


def remove_stale_temporaries(folder: str | Path, names: tuple[str, ...] | None = None,
                             recursive: bool = True) -> list[Path]:
    """Delete leftover temporaries under ``folder``; return what was removed. With ``names``,
    only those of files whose final name starts with one of them (a temporary of ``NAME`` is
    ``.NAME.XXXX.tmp``), so that a user's own ``.*.tmp`` files are left alone."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    candidates = folder.rglob(f".*{TEMP_SUFFIX}") if recursive else folder.glob(f".*{TEMP_SUFFIX}")
    for tmp in sorted(candidates):
        if names is not None and not tmp.name[1:].startswith(names):
            continue
        if tmp.is_file():
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def _fsync_folder(folder: Path) -> None:
    """Persist the rename itself (POSIX); a no-op where folders cannot be opened."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
