"""``simcore info CACHE``: describe a cache folder (``--json``: its manifest; ``--verify``: check
every file the manifest lists)."""

from __future__ import annotations

import json
from pathlib import Path

from simcore.commands.arguments import UsageError
from simcore.io.manifest import CacheError, read_manifest, read_stats
from simcore.io.verify import summary, verify_cache

HELP = "describe a cache folder"


def add_arguments(parser) -> None:
    parser.add_argument("cache")
    parser.add_argument("--json", action="store_true", help="print the manifest as JSON")
    parser.add_argument("--verify", action="store_true",
                        help="check every file the manifest lists; exit 1 when some frame is missing or corrupt")


def run(args) -> int:
    return _verify(args.cache) if args.verify else _info(args.cache, args.json)


def _verify(cache: str) -> int:
    try:
        report = verify_cache(cache)
    except CacheError as exc:
        raise UsageError(str(exc)) from None
    print("\n".join(summary(report)))
    return 0 if report.ok else 1


def _info(cache: str, as_json: bool) -> int:
    try:
        manifest = read_manifest(cache)
        rows = read_stats(cache)
    except CacheError as exc:
        raise UsageError(str(exc)) from None
    if as_json:
        print(json.dumps(manifest, indent=2, sort_keys=True))
        return 0
    d = manifest["domain"]
    print(f"{Path(cache)}: {manifest['format']} v{manifest['format_version']} "
          f"by simcore {manifest['simcore_version']}")
    print(f"scene {manifest['scene']['name']!r} ({manifest['scene']['path']})")
    print(f"frames {manifest['frame_start']}-{manifest['frame_end']}, completed {manifest['frames_completed']}"
          f" (last {manifest['last_frame']}), {manifest['fps']:g} fps, arch {manifest['arch']}")
    print(f"grid {'x'.join(map(str, d['shape']))}, dx {d['dx']:.4g} m")
    print(f"layers: {', '.join(f'{k} {v}' for k, v in manifest['layers'].items())}")
    if rows:
        last = rows[-1]
        wall = sum(r["wall_seconds"] for r in rows)
        print(f"last frame: {sum(last['counts'].values())} particles, max speed {last['max_speed']:.3g} m/s; "
              f"total wall time {wall:.1f} s")
        masses = last["mass_kg"]
        print("mass (kg): " + ", ".join(f"{k} {v:.6g}" for k, v in masses.items()) +
              f"; total {sum(masses.values()):.6g}")
    return 0
