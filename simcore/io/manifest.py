"""The cache folder's index (``manifest.json``), its per-frame layer paths and ``stats.jsonl``.

See ``docs/cache-format.md`` for the meaning of every key.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from simcore.io.atomic import atomic_write_text

MANIFEST_NAME = "manifest.json"
STATS_NAME = "stats.jsonl"
CHECKPOINT_NAME = "checkpoint/state.npz"
#: The bake's USD stage (``bake --usd``): the root layer, and its clips folder (simcore/io/usd_stage.py).
STAGE_NAME = "stage.usda"
STAGE_FILES = ("stage_clips/manifest.usda", "stage_clips/static.usdc", "stage_clips/frame_{frame:04d}.usdc")
FORMAT_NAME = "simcore-cache"
FORMAT_VERSION = 1

#: Per-frame file patterns, relative to the cache folder: ``particles`` always, ``dust`` (the
#: cloud's OpenVDB grids) when the scene has the dust cloud on, ``liquid`` (the liquid's
#: surface mesh) when its ``[surface]`` is on.
LAYERS = {
    "particles": "particles/particles_{frame:04d}.ply",
    "dust": "dust/dust_{frame:04d}.vdb",
    "liquid": "liquid/liquid_{frame:04d}.ply",
}


def written_layers(dust: bool, liquid: bool = False) -> tuple[str, ...]:
    """The layers a bake writes: the particles, the cloud when it is simulated and the
    liquid's surface when it is meshed."""
    return ("particles",) + (("dust",) if dust else ()) + (("liquid",) if liquid else ())

REQUIRED_KEYS = ("simcore_version", "scene", "fps", "frame_start", "frame_end", "frames_completed",
                 "last_frame", "domain", "arch", "layers")


class CacheError(ValueError):
    """A cache folder whose manifest or stats are missing or not readable as ours."""


def layer_path(cache_dir: str | Path, layer: str, frame: int) -> Path:
    """The file of ``layer`` for scene frame ``frame`` inside ``cache_dir``."""
    try:
        pattern = LAYERS[layer]
    except KeyError:
        raise ValueError(f"unknown cache layer {layer!r} (known: {', '.join(LAYERS)})") from None
    return Path(cache_dir) / pattern.format(frame=int(frame))


def write_manifest(cache_dir: str | Path, manifest: dict) -> Path:
    """Write ``manifest`` as ``cache_dir/manifest.json`` atomically, stamped with this format."""
    data = {**manifest, "format": FORMAT_NAME, "format_version": FORMAT_VERSION}
    text = json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n"
    return atomic_write_text(Path(cache_dir) / MANIFEST_NAME, text)


def read_manifest(cache_dir: str | Path) -> dict:
    """Read and check ``cache_dir/manifest.json``; raise :class:`CacheError` when unusable."""
    path = Path(cache_dir) / MANIFEST_NAME
    if not path.is_file():
        raise CacheError(f"no cache manifest: {path} not found")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CacheError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CacheError(f"{path} is not a {FORMAT_NAME} manifest (format: {found!r})")
    if data.get("format_version") != FORMAT_VERSION:
        raise CacheError(
            f"{path} has format_version {data.get('format_version')!r}; "
            f"this simcore reads version {FORMAT_VERSION}"
        )
    missing = [key for key in REQUIRED_KEYS if key not in data]
    if missing or not isinstance(data.get("scene"), dict) or "sha256" not in data["scene"]:
        raise CacheError(f"{path} is incomplete (missing: {', '.join(missing) or 'scene.sha256'})")
    return data


def baked_through(cache_dir: str | Path, scene: str | Path, scale: float, first: int = 1) -> int | None:
    """The last finished frame of the bake in ``cache_dir`` when it is a bake of the scene file
    ``scene`` (the same bytes: SHA-256) at ``scale``, starting at frame ``first``; None when
    there is no usable cache, it is of another scene, scale or first frame, or holds no frame.
    What a command that skips or resumes bakes (gallery, wedge) asks before baking again."""
    try:
        manifest = read_manifest(cache_dir)
        same = (manifest["scene"]["sha256"] == hashlib.sha256(Path(scene).read_bytes()).hexdigest()
                and float(manifest.get("scale", 1.0)) == scale  # no key: baked before --scale
                and manifest["frame_start"] == first)
        last = manifest.get("last_frame")
    except (CacheError, OSError, KeyError, TypeError, ValueError):
        return None
    return int(last) if same and last is not None else None


def write_stats(cache_dir: str | Path, rows: list[dict]) -> Path:
    """Atomically rewrite ``cache_dir/stats.jsonl`` with one JSON object per row."""
    text = "".join(json.dumps(row, sort_keys=True, allow_nan=False) + "\n" for row in rows)
    return atomic_write_text(Path(cache_dir) / STATS_NAME, text)


def read_stats(cache_dir: str | Path) -> list[dict]:
    """The rows of ``cache_dir/stats.jsonl`` (empty when the file does not exist yet)."""
    path = Path(cache_dir) / STATS_NAME
    if not path.is_file():
        return []
    rows = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise CacheError(f"{path} line {number} is not valid JSON: {exc}") from None
    return rows
