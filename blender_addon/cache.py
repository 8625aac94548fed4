"""A cache folder as the add-on reads it (docs/cache-format.md): the manifest and the
layers it lists (Free Bake runs ``simcore free``, which holds the folder's lock). Plain
Python: the add-on never imports simcore, so this is the reader's side of the contract,
written against the documented format."""

from __future__ import annotations

import json
from pathlib import Path

FORMAT_NAME = "simcore-cache"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
SCENE_NAME = "scene.toml"  # what the add-on exports into the cache folder
LAYERS = ("particles", "dust", "liquid")


class CacheError(ValueError):
    """A cache folder that cannot be read (one line naming the file)."""


def read_manifest(folder: str | Path) -> dict:
    """The cache's manifest; raise CacheError when it is missing or not a version-1 manifest."""
    path = Path(folder) / MANIFEST_NAME
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CacheError(f"no simcore cache in {folder} ({MANIFEST_NAME} not found)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CacheError(f"{path} is unreadable: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        raise CacheError(f"{path} is not a {FORMAT_NAME} manifest")
    if data.get("format_version") != FORMAT_VERSION:
        raise CacheError(f"{path} has format version {data.get('format_version')!r}; "
                         f"this add-on reads version {FORMAT_VERSION}")
    if not isinstance(data.get("layers"), dict) or not isinstance(data.get("frame_start"), int):
        raise CacheError(f"{path} lacks its layers or frame range")
    return data


def completed_frames(manifest: dict) -> tuple[int, int] | None:
    """``(first, last)`` of the frames whose files are complete, or None before the first one."""
    last = manifest.get("last_frame")
    return None if last is None else (manifest["frame_start"], int(last))


def layer_pattern(manifest: dict, layer: str) -> str | None:
    """The layer's file pattern relative to the cache (``particles/particles_{frame:04d}.ply``),
    or None when this cache does not hold the layer."""
    pattern = manifest["layers"].get(layer)
    return pattern if isinstance(pattern, str) else None
