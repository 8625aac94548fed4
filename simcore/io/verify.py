"""``simcore info DIR --verify``: check that a cache holds what its manifest promises.

Every file the manifest lists must be present, inside the folder and readable by its own
reader; every finished frame must have its particle file and its row in ``stats.jsonl``,
and the particle file must hold the counts per phase that the row records; the checkpoint
must load (as plain arrays, never pickles) and be for the last frame or the one after; a USD
stage (``bake --usd``) must cover exactly the finished frames and show their particles and dust.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simcore.io.cache_files import frame_file, owned_files
from simcore.io.liquid_mesh import read_liquid_mesh
from simcore.io.manifest import (
    CHECKPOINT_NAME,
    LAYERS,
    STATS_NAME,
    CacheError,
    layer_path,
    read_manifest,
    read_stats,
)
from simcore.io.ply import PHASE_DUST, PHASE_GRANULAR, PHASE_LIQUID, read_particles
from simcore.io.usd_stage import check_stage
from simcore.io.vdb import read_dust

PHASES = {"granular": PHASE_GRANULAR, "dust_particles": PHASE_DUST, "liquid": PHASE_LIQUID}  # stats.jsonl's names


@dataclass
class Verification:
    folder: Path
    frames: tuple[int, int] | None = None  # the finished frames
    files_checked: int = 0
    problems: list[str] = field(default_factory=list)  # one line each
    bad_frames: set[int] = field(default_factory=set)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def problem(self, text: str, frame: int | None = None) -> None:
        self.problems.append(text)
        if frame is not None:
            self.bad_frames.add(frame)


def verify_cache(folder: str | Path) -> Verification:
    """Check the cache in ``folder``; a missing or unreadable manifest is a CacheError."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    report = Verification(folder)
    owned = owned_files(folder, manifest)
    for rel in owned.refused:
        report.problem(f"the manifest lists {rel!r}, which is not a cache file inside {folder}")
    listed = {p.relative_to(folder).as_posix() for p in owned.files}
    try:
        rows = {row["frame"]: row for row in read_stats(folder)}
    except (CacheError, KeyError, TypeError) as exc:
        report.problem(f"{STATS_NAME}: unreadable ({exc})")
        rows = {}
    first, last = manifest["frame_start"], manifest["last_frame"]
    if last is None:
        report.notes.append("no frame finished yet")
        return report
    report.frames = (first, last)
    domain_shape = tuple(manifest["domain"]["shape"])
    for frame in range(first, last + 1):
        _check_frame(report, folder, manifest, listed, rows.get(frame), frame, domain_shape)
    _check_checkpoint(report, folder, listed, last)
    if manifest.get("stage"):
        _check_stage(report, folder, manifest, listed, (first, last))
    for rel in sorted(listed):
        found = frame_file(rel)
        if found and not first <= found[1] <= last:
            report.notes.append(f"{rel}: listed but outside the finished frames {first}-{last}")
    return report


def _check_frame(report: Verification, folder: Path, manifest: dict, listed: set[str], row: dict | None,
                 frame: int, domain_shape) -> None:
    if row is None:
        report.problem(f"frame {frame}: no row in {STATS_NAME}", frame)
    for layer in manifest["layers"]:
        if layer not in LAYERS:
            report.problem(f"the manifest names an unknown layer {layer!r}")
            continue
        path = layer_path(folder, layer, frame)
        rel = path.relative_to(folder).as_posix()
        if rel not in listed:
            if layer == "particles":
                report.problem(f"frame {frame}: {rel}: not listed in the manifest", frame)
            continue  # a layer switched on after a resume lacks the frames before it
        if not path.is_file():
            report.problem(f"frame {frame}: {rel}: missing", frame)
            continue
        report.files_checked += 1
        try:
            _READERS[layer](path, row, domain_shape)
        except Exception as exc:  # a reader's error, whatever its type, is a corrupt file
            report.problem(f"frame {frame}: {rel}: corrupt ({_reason(exc).replace(str(path) + ': ', '')})", frame)


def _particles(path: Path, row: dict | None, _shape) -> None:
    records = read_particles(path)
    if not all(np.isfinite(records[k]).all() for k in ("x", "y", "z", "vx", "vy", "vz")):
        raise ValueError("non-finite positions or velocities")
    if row is None or "counts" not in row:
        return
    found = {name: int(np.count_nonzero(records["phase"] == code)) for name, code in PHASES.items()}
    expected = {name: int(row["counts"].get(name, 0)) for name in PHASES}
    if found != expected:
        raise ValueError(f"particle counts {found} differ from {STATS_NAME}'s {expected}")


def _dust(path: Path, _row, shape) -> None:
    grids = read_dust(path, shape)
    if not np.isfinite(grids["density"]).all() or grids["density"].min() < 0:
        raise ValueError("density not finite and non-negative")


def _liquid(path: Path, _row, _shape) -> None:
    mesh = read_liquid_mesh(path)
    if not np.isfinite(mesh.vertices).all():
        raise ValueError("non-finite vertices")


_READERS = {"particles": _particles, "dust": _dust, "liquid": _liquid}


def _check_checkpoint(report: Verification, folder: Path, listed: set[str], last: int) -> None:
    path = folder / CHECKPOINT_NAME
    if CHECKPOINT_NAME not in listed or not path.is_file():
        report.problem(f"{CHECKPOINT_NAME}: missing (the bake cannot be resumed)")
        return
    report.files_checked += 1
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {key: z[key] for key in z.files}  # all of them: a damaged member shows only when read
        frame = int(arrays["frame"])
    except Exception as exc:  # numpy raises many types for a damaged archive
        report.problem(f"{CHECKPOINT_NAME}: corrupt ({_reason(exc)})")
        return
    if frame not in (last, last + 1):
        report.problem(f"{CHECKPOINT_NAME}: is for frame {frame}, the manifest's last frame is {last}")


def _check_stage(report: Verification, folder: Path, manifest: dict, listed: set[str], frames) -> None:
    """The USD stage of ``bake --usd`` covers exactly the finished frames and shows their files."""
    name = manifest["stage"]
    if name not in listed or not (folder / name).is_file():
        report.problem(f"{name}: missing (the manifest names a USD stage)")
        return
    report.files_checked += 1
    for problem in check_stage(folder / name, folder, manifest["layers"], frames):
        report.problem(problem)


def _reason(exc: BaseException) -> str:
    return (str(exc).splitlines() or [type(exc).__name__])[0]


def summary(report: Verification) -> list[str]:
    """The lines ``simcore info --verify`` prints."""
    lines = [f"  {p}" for p in report.problems] + [f"  note: {n}" for n in report.notes]
    frames = f"frames {report.frames[0]}-{report.frames[1]}" if report.frames else "no frames"
    if report.ok:
        return [f"verified: {frames}, {report.files_checked} files ok"] + lines
    bad = ", ".join(map(str, sorted(report.bad_frames))) or "none"
    return [f"NOT OK: {len(report.problems)} problems in {report.folder} ({frames}; bad frames: {bad})"] + lines
