"""``simcore free CACHE``: delete a cache's files (only those its manifest lists)."""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path

from simcore.commands.arguments import UsageError
from simcore.io.cache_files import free_cache
from simcore.io.lock import CacheLock, CacheLocked
from simcore.io.manifest import CacheError

HELP = "delete a cache's files (only those its manifest lists)"


def add_arguments(parser) -> None:
    parser.add_argument("cache")


def run(args) -> int:
    cache = args.cache
    try:
        with CacheLock(cache, "free") if Path(cache).is_dir() else nullcontext():
            freed = free_cache(cache)
    except (CacheError, CacheLocked) as exc:
        raise UsageError(str(exc)) from None
    print(f"{cache}: deleted {len(freed.removed)} files and the manifest")
    for rel in freed.left_alone:
        print(f"  left alone (not a cache file inside the folder): {rel}")
    return 0
