"""The liquid layer of a cache: one surface mesh per frame from the frame's liquid particles.

The bake calls :func:`frame_mesh` as it writes each frame; ``simcore mesh DIR``
(:func:`remesh`) rebuilds the layer of a finished bake from its particle files alone, with
the scene's colliders placed at each frame, so that the surface's resolution or adaptivity
can change without simulating again. Both clip the surface against the same solids: the
colliders and the domain walls, as the solver saw them (``grid.solid_phi``).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from simcore.commands.arguments import UsageError, add_allow_outside, frames_of
from simcore.io.liquid_mesh import LiquidMesh, write_liquid_mesh
from simcore.io.lock import CacheLock, CacheLocked
from simcore.io.manifest import LAYERS, CacheError, layer_path, read_manifest, write_manifest
from simcore.io.ply import PHASE_LIQUID, read_particles
from simcore.scene import ARCHES, Scene, SceneError, SurfaceSettings, load_scene
from simcore.solver.device import ArchError, init_taichi

HELP = "(re)build the liquid surface meshes of a bake from its particles"


def add_arguments(parser) -> None:
    parser.add_argument("cache")
    parser.add_argument("--frames", help="N (frames 1..N) or A-B; default: every finished frame")
    parser.add_argument("--refinement", type=int, help="fine SDF cells per simulation cell, 1..4 "
                        "(default: the scene's [surface])")
    parser.add_argument("--adaptivity", type=float, help="OpenVDB mesh adaptivity, 0..1 (default: the scene's)")
    parser.add_argument("--arch", choices=ARCHES, default="auto", help="compute backend for the SDF")
    add_allow_outside(parser)


def run(args) -> int:
    try:
        remesh(args.cache, frames_of(args), args.refinement, args.adaptivity, args.arch,
               report=lambda text: print(text, file=sys.stderr, flush=True),
               allow_outside_paths=args.allow_outside_paths)
    except (MeshError, ArchError) as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:  # every mesh written so far is complete (atomic writes)
        print("simcore mesh: stopped; the meshes written so far are complete", file=sys.stderr)
        return 130
    return 0


def surface_radius(scene: Scene) -> float:
    """The particles' surface radius: the sphere of one particle's share of a cell, for the
    densest seeding among the materials that can be liquid."""
    liquid_capable = [m for m in scene.materials.values() if m.kind == "liquid" or scene.moisture.enabled]
    ppc = max((m.particles_per_cell for m in liquid_capable), default=8)
    return (3.0 * scene.domain.dx**3 / (4.0 * math.pi * ppc)) ** (1.0 / 3.0)


def frame_mesh(arrays: dict, scene: Scene, solid_phi: np.ndarray, settings: SurfaceSettings) -> LiquidMesh:
    """The surface of the liquid particles (phase 2) in one frame's particle ``arrays``."""
    from simcore.solver.surface import build_liquid_mesh

    liquid = np.asarray(arrays["phase"]) == PHASE_LIQUID
    d = scene.domain
    return build_liquid_mesh(np.asarray(arrays["position"])[liquid],
                             np.asarray(arrays["velocity"])[liquid] if settings.velocity else None,
                             surface_radius(scene), d.min, d.dx, d.shape, solid_phi=solid_phi,
                             refinement=settings.refinement, adaptivity=settings.adaptivity)


class MeshError(RuntimeError):
    """``simcore mesh`` cannot run (one line)."""


def remesh(cache_dir: str | Path, frames: tuple[int, int] | None = None, refinement: int | None = None,
           adaptivity: float | None = None, arch: str = "auto", report=print,
           allow_outside_paths: bool = False) -> int:
    """Rebuild ``cache_dir``'s liquid meshes from its particle files; returns the frames meshed.
    ``refinement`` and ``adaptivity`` override the scene's ``[surface]``. It holds the
    folder's lock, so it never runs beside a bake into the same folder."""
    out = Path(cache_dir)
    if not out.is_dir():
        raise MeshError(f"no cache folder {out}")
    try:
        with CacheLock(out, "mesh"):  # before reading the manifest, which it rewrites
            return _remesh(out, frames, refinement, adaptivity, arch, report, allow_outside_paths)
    except CacheLocked as exc:
        raise MeshError(str(exc)) from None


def _remesh(out: Path, frames, refinement, adaptivity, arch, report, allow_outside_paths) -> int:
    try:
        manifest = read_manifest(out)
    except CacheError as exc:
        raise MeshError(str(exc)) from None
    scene_path = Path(manifest["scene"]["path"])
    try:
        scene = load_scene(scene_path, allow_outside_paths=allow_outside_paths, scale=manifest.get("scale", 1.0))
    except SceneError as exc:
        raise MeshError(f"cannot read the bake's scene for its colliders: {exc}") from None
    if scene.sha256 != manifest["scene"]["sha256"]:
        raise MeshError(f"{scene_path} changed since the bake in {out} (its colliders may have moved); "
                        "bake again, or restore the scene file")
    if manifest["last_frame"] is None:
        raise MeshError(f"the cache in {out} holds no finished frame yet")
    settings = replace(scene.surface, enabled=True,
                       refinement=scene.surface.refinement if refinement is None else refinement,
                       adaptivity=scene.surface.adaptivity if adaptivity is None else adaptivity)
    if not 1 <= settings.refinement <= 4:
        raise MeshError(f"--refinement: allowed 1..4; got {settings.refinement}")
    if not 0.0 <= settings.adaptivity <= 1.0:
        raise MeshError(f"--adaptivity: allowed 0..1; got {settings.adaptivity}")
    first, last = manifest["frame_start"], manifest["last_frame"]
    a, b = frames or (first, last)
    if a < first or b > last:
        raise MeshError(f"--frames {a}-{b}: the cache in {out} holds frames {first}-{last}")

    return _remesh_frames(out, manifest, scene, settings, range(a, b + 1), arch, report)


def _remesh_frames(out: Path, manifest: dict, scene, settings, frames: range, arch: str, report) -> int:
    from simcore.solver.boundary import ColliderSet
    from simcore.solver.state import MacGrid

    arch_name = init_taichi(arch)
    d = scene.domain
    grid = MacGrid(d.shape, d.min, d.dx)
    colliders = ColliderSet(scene.colliders, grid, d.wall_friction)
    report(f"meshing frames {frames.start}-{frames.stop - 1} of {out} on {arch_name} (refinement "
           f"{settings.refinement}, adaptivity {settings.adaptivity:g})")
    files = manifest.setdefault("files", [])
    manifest["layers"]["liquid"] = LAYERS["liquid"]
    for frame in frames:
        start = time.perf_counter()
        try:
            raw = read_particles(layer_path(out, "particles", frame))
        except (OSError, ValueError) as exc:
            raise MeshError(f"frame {frame}: {exc}") from None
        arrays = {"position": np.stack([raw["x"], raw["y"], raw["z"]], axis=1),
                  "velocity": np.stack([raw["vx"], raw["vy"], raw["vz"]], axis=1), "phase": raw["phase"]}
        colliders.update(frame, frame, 0.0)
        mesh = frame_mesh(arrays, scene, grid.solid_phi.to_numpy(), settings)
        path = write_liquid_mesh(layer_path(out, "liquid", frame), mesh)
        rel = path.relative_to(out).as_posix()
        if rel not in files:
            files.append(rel)
            write_manifest(out, manifest)  # the manifest lists every file as soon as it exists
        report(f"frame {frame}: {len(mesh.triangles)} triangles in {time.perf_counter() - start:.2f} s")
    write_manifest(out, manifest)
    return len(frames)
