"""The files a cache owns, and freeing them.

A cache folder may also hold things that are not ours (the add-on's exported scene, a
user's notes, a symlink to a bigger disk). Only a file that the manifest lists, whose name
is one a bake writes (a layer's frame file, ``stats.jsonl``, the checkpoint), and that lies
inside the folder with no symlink on the way, counts as the cache's: ``simcore free``, a
re-bake and ``simcore info --verify`` see exactly those.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from simcore.io.manifest import (
    CHECKPOINT_NAME,
    LAYERS,
    MANIFEST_NAME,
    STAGE_FILES,
    STAGE_NAME,
    STATS_NAME,
    CacheError,
    read_manifest,
)

_FRAME_FILE = {layer: re.compile(re.escape(pattern).replace(r"\{frame:04d\}", r"(\d{4,})"))
               for layer, pattern in LAYERS.items()}


def frame_file(rel: str) -> tuple[str, int] | None:
    """``(layer, frame)`` when ``rel`` (relative, POSIX) is a layer's frame file name."""
    for layer, pattern in _FRAME_FILE.items():
        m = pattern.fullmatch(rel)
        if m:
            return layer, int(m[1])
    return None


_STAGE_FILE = [re.compile(re.escape(name).replace(r"\{frame:04d\}", r"\d{4,}"))
               for name in (STAGE_NAME, *STAGE_FILES)]


def _is_cache_name(rel: str) -> bool:
    return (rel in (STATS_NAME, CHECKPOINT_NAME) or frame_file(rel) is not None
            or any(p.fullmatch(rel) for p in _STAGE_FILE))


def inside(folder: Path, rel: str) -> Path | None:
    """``folder / rel`` when it is a file name of ours that stays inside ``folder``: relative,
    no ``..``, no symlink for the file or any folder between; else None."""
    if not isinstance(rel, str) or not _is_cache_name(rel):
        return None
    parts = PurePosixPath(rel).parts
    path = folder.joinpath(*parts)
    here = folder
    for part in parts:
        here = here / part
        if here.is_symlink():
            return None
    return path


@dataclass
class OwnedFiles:
    """The manifest's entries split into the cache's own files and those left alone."""

    files: list[Path] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)  # listed, but not a cache name inside the folder


def owned_files(folder: str | Path, manifest: dict) -> OwnedFiles:
    folder = Path(folder)
    owned = OwnedFiles()
    for rel in manifest.get("files", []) if isinstance(manifest.get("files"), list) else []:
        path = inside(folder, rel)
        if path is None:
            owned.refused.append(str(rel))
        else:
            owned.files.append(path)
    return owned


@dataclass
class Freed:
    removed: list[str]
    left_alone: list[str]  # manifest entries that are not ours to delete (outside, symlinks, other names)


def free_cache(folder: str | Path) -> Freed:
    """Delete the cache's own files (see the module's rule), then the manifest and the
    folders of ours left empty; anything else in ``folder`` stays. Raise CacheError when the
    folder holds no readable manifest."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    owned = owned_files(folder, manifest)
    removed = []
    for path in owned.files:
        if path.is_file():
            path.unlink()
            removed.append(path.relative_to(folder).as_posix())
    (folder / MANIFEST_NAME).unlink(missing_ok=True)
    for sub in sorted({p.parent for p in owned.files}, reverse=True):
        if sub != folder and sub.is_dir() and not sub.is_symlink() and not any(sub.iterdir()):
            sub.rmdir()
    return Freed(removed, owned.refused)


def free_if_cache(folder: str | Path) -> Freed:
    """:func:`free_cache` for a folder that may not hold a cache yet (a first bake)."""
    try:
        return free_cache(folder)
    except CacheError:
        return Freed([], [])
