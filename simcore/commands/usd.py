"""``simcore usd CACHE --out FILE.usda``: one USD stage for a bake (docs/cache-format.md).

The stage shows the whole shot: the particles of each phase, the liquid surface, the dust
cloud (the cache's own VDB files) and the scene's colliders, one value clip a frame
(simcore/io/usd_stage.py). The bake's ``--usd`` keeps ``CACHE/stage.usda`` up to date as it
goes; this command writes a stage for a finished (or interrupted) bake anywhere. A frame
whose files are missing or damaged is one error line, and no stage is left behind.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from simcore.commands.arguments import UsageError, add_allow_outside, frames_of
from simcore.geometry.transform import box_corners, interpolate_transform
from simcore.io.manifest import CacheError, read_manifest
from simcore.io.meshfile import MeshFileError, read_triangle_mesh
from simcore.io.usd_stage import ColliderMesh, StageError, StagePaths, StageSpec, StageWriter
from simcore.scene import Collider, Scene, SceneError, load_scene

HELP = "write one USD stage (points, liquid mesh, dust volume, colliders) for a bake"

SPHERE_SEGMENTS = (48, 24)  # around, pole to pole: as the preview draws a sphere collider
BOX_QUADS = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]  # of box_corners


def add_arguments(parser) -> None:
    parser.add_argument("cache")
    parser.add_argument("--out", required=True, help="the stage: FILE.usda, .usdc or .usd (its clips go "
                        "to FILE_clips/ beside it)")
    parser.add_argument("--frames", help="N (frames 1..N) or A-B; default: every finished frame")
    add_allow_outside(parser)


def run(args) -> int:
    try:
        files = write_stage(args.cache, args.out, frames_of(args), args.allow_outside_paths)
    except (StageError, CacheError, SceneError, MeshFileError) as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    clips = [p for p in files if p.name.startswith("frame_")]
    print(f"simcore usd: wrote {args.out} ({len(clips)} frames, one clip each)", file=sys.stderr)
    return 0


# -- the colliders ----------------------------------------------------------------------------
def _box_triangles(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """The box's 8 corners and 12 triangles, each turned to face out of the box."""
    points = np.asarray(box_corners(lo, hi), np.float32)
    triangles = np.array([t for a, b, c, d in BOX_QUADS for t in ((a, b, c), (a, c, d))], np.int32)
    p = points[triangles]
    outward = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]),
                        p.mean(axis=1) - points.mean(axis=0)) > 0
    triangles[~outward] = triangles[~outward][:, ::-1]
    return points, triangles


def _sphere_triangles(center, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere: the two poles and ``rings - 1`` rings of ``around`` points, outward faces."""
    around, rings = SPHERE_SEGMENTS
    theta = np.pi * np.arange(1, rings) / rings
    phi = 2 * np.pi * np.arange(around) / around
    ring = np.stack([np.outer(np.sin(theta), np.cos(phi)), np.outer(np.sin(theta), np.sin(phi)),
                     np.outer(np.cos(theta), np.ones(around))], axis=-1).reshape(-1, 3)
    points = np.concatenate([[(0, 0, 1)], ring, [(0, 0, -1)]]) * radius + np.asarray(center)
    top, bottom = 0, len(points) - 1
    index = lambda r, a: 1 + r * around + a % around  # noqa: E731
    triangles = [(top, index(0, a), index(0, a + 1)) for a in range(around)]
    for r in range(rings - 2):
        for a in range(around):
            triangles += [(index(r, a), index(r + 1, a), index(r + 1, a + 1)),
                          (index(r, a), index(r + 1, a + 1), index(r, a + 1))]
    triangles += [(bottom, index(rings - 2, a + 1), index(rings - 2, a)) for a in range(around)]
    return points.astype(np.float32), np.asarray(triangles, np.int32)


def collider_mesh(index: int, collider: Collider, frames: range) -> ColliderMesh:
    """The collider's shape as triangles in its local frame, with its matrix at each frame
    (one when it does not move)."""
    shape = collider.shape
    if shape.kind == "box":
        points, triangles = _box_triangles(shape.min, shape.max)
    elif shape.kind == "sphere":
        points, triangles = _sphere_triangles(shape.center, shape.radius)
    else:
        mesh = read_triangle_mesh(shape.path)
        points, triangles = mesh.points.astype(np.float32), mesh.triangles.astype(np.int32)
    if collider.keyframes:
        matrices = {f: interpolate_transform(collider.keyframes, f).matrix() for f in frames}
    else:
        matrices = {frames.start: shape.transform.matrix()}
    if len({m.tobytes() for m in matrices.values()}) == 1:
        matrices = {frames.start: next(iter(matrices.values()))}
    return ColliderMesh(f"collider_{index}", points, triangles, matrices)


def stage_spec(cache: Path, manifest: dict, scene: Scene | None, frames: range) -> StageSpec:
    """What the stage of ``cache`` shows over ``frames``: its layers, and the colliders of
    ``scene`` (none when None)."""
    colliders = [collider_mesh(i, c, frames) for i, c in enumerate(scene.colliders)] if scene else []
    d = manifest["domain"]
    top = [lo + n * d["dx"] for lo, n in zip(d["min"], d["shape"])]
    return StageSpec(cache, dict(manifest["layers"]), float(manifest["fps"]), frames.start,
                     (tuple(d["min"]), tuple(top)), colliders)


def bake_scene(cache: Path, manifest: dict, allow_outside_paths: bool = False) -> Scene:
    """The scene the bake ran (for its colliders); refused when the file changed since."""
    path = Path(manifest["scene"]["path"])
    try:
        scene = load_scene(path, allow_outside_paths=allow_outside_paths, scale=manifest.get("scale", 1.0))
    except SceneError as exc:
        raise StageError(f"cannot read the bake's scene for its colliders: {exc}") from None
    if scene.sha256 != manifest["scene"]["sha256"]:
        raise StageError(f"{path} changed since the bake in {cache} (its colliders may have moved); "
                         "bake again, or restore the scene file")
    return scene


# -- the command ------------------------------------------------------------------------------
def write_stage(cache: str | Path, out: str | Path, frames: tuple[int, int] | None = None,
                allow_outside_paths: bool = False) -> list[Path]:
    """Write the stage ``out`` for ``cache``'s frames (default: every finished one); returns
    its files. On any error nothing of the stage stays behind."""
    cache = Path(cache)
    manifest = read_manifest(cache)
    first, last = manifest["frame_start"], manifest["last_frame"]
    if last is None:
        raise StageError(f"the cache in {cache} holds no finished frame yet")
    a, b = frames or (first, last)
    if a < first or b > last:
        raise StageError(f"--frames {a}-{b}: the cache in {cache} holds frames {first}-{last}")
    paths = StagePaths.of(out)
    writer = StageWriter(paths.root, stage_spec(cache, manifest, bake_scene(cache, manifest, allow_outside_paths),
                                                range(a, b + 1)))
    try:
        return writer.write_all(b) + [writer.cover(b)]
    except (OSError, ValueError) as exc:
        for path in writer.files(b):
            path.unlink(missing_ok=True)
        if paths.clips.is_dir() and not any(paths.clips.iterdir()):
            paths.clips.rmdir()
        raise StageError(_one_line(exc)) from None


def _one_line(exc: BaseException) -> str:
    return (str(exc).splitlines() or [type(exc).__name__])[0]

