"""One USD stage for a whole bake (docs/cache-format.md, *The USD stage*).

The stage ``DIR/NAME.usda`` (or ``.usdc``/``.usd``) is a small root layer; each frame's data
is one value clip, ``DIR/NAME_clips/frame_NNNN.usdc``, holding that frame's single time
sample of every time-varying attribute. Time samples do not merge across sublayers (the
strongest layer with samples wins), so value clips are USD's one way of splitting an
attribute's samples over files, and usd-core and Blender's importer (which open the stage
through USD itself) both read them.

* ``/World`` (Xform, the default prim) carries the clip set: ``assetPaths`` one clip a
  frame, ``active`` and ``times`` (frame N of the stage is clip time N of clip N) and the
  ``manifestAssetPath`` naming the attributes the clips hold (``NAME_clips/manifest.usda``);
* ``/World/Grains``, ``/World/DustParticles``, ``/World/LiquidParticles``: ``UsdGeomPoints``
  with ``points``, ``velocities``, ``widths`` (2 x radius), ``ids`` and the vertex primvars
  ``mass``, ``moisture`` (float), ``phase`` and ``id`` (int: Blender 5.0 does not read
  ``ids``), exactly the PLY's float32 values;
* ``/World/LiquidSurface``: ``UsdGeomMesh`` of the liquid layer, topology per frame;
* ``/World/DustCloud``: ``UsdVolVolume`` whose ``OpenVDBAsset`` fields ``density`` and
  ``velocity`` have a per-frame ``filePath`` to the cache's own VDB file, relative to the
  clip that names it;
* ``/World/Colliders/collider_I``: the colliders' triangle meshes, in their local frame, with
  an ``xformOp:transform`` (per frame in the clips when the collider moves).

Every file is written atomically (simcore.io.atomic); the root layer is written last, so
it always lists clips that exist. No Taichi, no bpy: this is the io layer.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simcore.io.atomic import atomic_output
from simcore.io.liquid_mesh import read_liquid_mesh
from simcore.io.ply import PHASE_DUST, PHASE_GRANULAR, PHASE_LIQUID, read_particles

STAGE_EXTENSIONS = (".usda", ".usdc", ".usd")
WORLD = "/World"
#: The Points prim of each particle phase.
PHASE_PRIMS = {PHASE_GRANULAR: "Grains", PHASE_DUST: "DustParticles", PHASE_LIQUID: "LiquidParticles"}
LIQUID_PRIM = "LiquidSurface"
DUST_PRIM = "DustCloud"
DUST_FIELDS = ("density", "velocity")
COLLIDERS = "Colliders"


class StageError(ValueError):
    """A stage that cannot be written or read back (one line naming the file)."""


def _pxr():
    try:
        from pxr import Sdf, Usd, UsdGeom, UsdVol, Vt
    except ImportError:  # pragma: no cover - usd-core is a dependency
        raise StageError("the USD stage needs usd-core (pip install usd-core)") from None
    return Sdf, Usd, UsdGeom, UsdVol, Vt


@dataclass(frozen=True)
class ColliderMesh:
    """A collider's triangles in its local frame and its 4x4 world matrices: one (static)
    or one per stage frame (``{frame: matrix}``, moving)."""

    name: str
    points: np.ndarray  # (N, 3)
    triangles: np.ndarray  # (T, 3)
    matrices: dict[int, np.ndarray]

    @property
    def moving(self) -> bool:
        return len(self.matrices) > 1


@dataclass(frozen=True)
class StageSpec:
    """What a stage holds, whatever its frames: the cache it shows and its contents."""

    cache: Path
    layers: dict  # the manifest's {layer: pattern}
    fps: float
    frame_start: int
    domain: tuple  # (min, max) world corners
    colliders: list[ColliderMesh] = field(default_factory=list)


@dataclass(frozen=True)
class StagePaths:
    """The files of the stage ``root``: the root layer, its clips folder and manifest."""

    root: Path

    @classmethod
    def of(cls, root: str | Path) -> StagePaths:
        root = Path(root)
        if root.suffix not in STAGE_EXTENSIONS:
            raise StageError(f"{root}: a stage's name ends in {', '.join(STAGE_EXTENSIONS)}")
        return cls(root)

    @property
    def clips(self) -> Path:
        return self.root.parent / f"{self.root.stem}_clips"

    def clip(self, frame: int) -> Path:
        return self.clips / f"frame_{frame:04d}.usdc"

    @property
    def manifest(self) -> Path:
        return self.clips / "manifest.usda"

    @property
    def static(self) -> Path:
        return self.clips / "static.usdc"

    def relative(self, path: Path, start: Path) -> str:
        """``path`` as a USD asset path relative to the folder ``start`` (``./`` anchored)."""
        rel = Path(os.path.relpath(path, start)).as_posix()
        return rel if rel.startswith("../") else f"./{rel}"


# -- writing -------------------------------------------------------------------------------------
def _save(layer_path: Path, build) -> Path:
    """Build a layer of ``layer_path``'s format with ``build(layer)`` and write it atomically."""
    Sdf = _pxr()[0]
    fmt = Sdf.FileFormat.FindByExtension(layer_path.suffix.lstrip("."))
    with atomic_output(layer_path) as tmp:
        tmp.unlink()  # Sdf creates the file itself
        layer = Sdf.Layer.New(fmt, str(tmp))
        build(layer)
        if not layer.Save():
            raise StageError(f"{layer_path}: USD could not write the layer")
    return layer_path


def _clip_attributes(spec: StageSpec) -> dict[str, dict[str, str]]:
    """``{prim path: {attribute: Sdf type name}}`` of everything the clips hold (the manifest)."""
    points = {"points": "point3f[]", "velocities": "vector3f[]", "widths": "float[]", "ids": "int64[]",
              "extent": "float3[]", "primvars:mass": "float[]", "primvars:moisture": "float[]",
              "primvars:phase": "int[]", "primvars:id": "int[]"}
    attrs = {f"{WORLD}/{name}": dict(points) for name in PHASE_PRIMS.values()}
    if "liquid" in spec.layers:
        attrs[f"{WORLD}/{LIQUID_PRIM}"] = {"points": "point3f[]", "velocities": "vector3f[]", "extent": "float3[]",
                                            "faceVertexCounts": "int[]", "faceVertexIndices": "int[]"}
    if "dust" in spec.layers:
        for name in DUST_FIELDS:
            attrs[f"{WORLD}/{DUST_PRIM}/{name}"] = {"filePath": "asset"}
    for collider in spec.colliders:
        if collider.moving:
            attrs[f"{WORLD}/{COLLIDERS}/{collider.name}"] = {"xformOp:transform": "matrix4d"}
    return attrs


def _declare(layer, attrs: dict[str, dict[str, str]]) -> dict:
    """Over specs for ``attrs`` in ``layer``; returns ``{(prim, attribute): attribute path}``."""
    Sdf = _pxr()[0]
    paths = {}
    for prim, names in attrs.items():
        prim_spec = Sdf.CreatePrimInLayer(layer, prim)
        for name, type_name in names.items():
            attr = Sdf.AttributeSpec(prim_spec, name, Sdf.ValueTypeNames.Find(type_name))
            paths[prim, name] = attr.path
    return paths


def write_manifest_layer(paths: StagePaths, spec: StageSpec) -> Path:
    """The clip manifest: every attribute the clips hold, declared with its type."""
    return _save(paths.manifest, lambda layer: _declare(layer, _clip_attributes(spec)))


def _extent(points: np.ndarray, pad: np.ndarray | float = 0.0) -> np.ndarray:
    if len(points) == 0:
        return np.zeros((2, 3), np.float32)
    pad = np.asarray(pad, np.float32).reshape(-1, 1)
    return np.stack([(points - pad).min(axis=0), (points + pad).max(axis=0)]).astype(np.float32)


def frame_values(spec: StageSpec, paths: StagePaths, frame: int) -> dict:
    """``{(prim, attribute): value}`` of one frame, read from the cache's files (a missing or
    damaged file raises its reader's one-line error)."""
    Sdf, _, _, _, Vt = _pxr()
    records = read_particles(spec.cache / spec.layers["particles"].format(frame=frame))
    values = {}
    for code, name in PHASE_PRIMS.items():
        p = {key: np.ascontiguousarray(values) for key, values in _fields(records[records["phase"] == code])}
        prim = f"{WORLD}/{name}"
        points = np.stack([p["x"], p["y"], p["z"]], axis=1)
        values.update({
            (prim, "points"): Vt.Vec3fArray.FromNumpy(points),
            (prim, "velocities"): Vt.Vec3fArray.FromNumpy(np.stack([p["vx"], p["vy"], p["vz"]], axis=1)),
            (prim, "widths"): Vt.FloatArray.FromNumpy(2.0 * p["radius"]),
            (prim, "ids"): Vt.Int64Array.FromNumpy(p["id"].astype(np.int64)),
            (prim, "extent"): Vt.Vec3fArray.FromNumpy(_extent(points, p["radius"])),
            (prim, "primvars:mass"): Vt.FloatArray.FromNumpy(p["mass"]),
            (prim, "primvars:moisture"): Vt.FloatArray.FromNumpy(p["moisture"]),
            (prim, "primvars:phase"): Vt.IntArray.FromNumpy(p["phase"].astype(np.int32)),
            (prim, "primvars:id"): Vt.IntArray.FromNumpy(p["id"]),
        })
    if "liquid" in spec.layers:
        mesh = read_liquid_mesh(spec.cache / spec.layers["liquid"].format(frame=frame))
        prim = f"{WORLD}/{LIQUID_PRIM}"
        vertices = np.asarray(mesh.vertices, np.float32)
        velocity = mesh.velocities if mesh.velocities is not None else np.zeros_like(vertices)
        values.update({
            (prim, "points"): Vt.Vec3fArray.FromNumpy(vertices),
            (prim, "velocities"): Vt.Vec3fArray.FromNumpy(np.asarray(velocity, np.float32)),
            (prim, "extent"): Vt.Vec3fArray.FromNumpy(_extent(vertices)),
            (prim, "faceVertexCounts"): Vt.IntArray.FromNumpy(np.full(len(mesh.triangles), 3, np.int32)),
            (prim, "faceVertexIndices"): Vt.IntArray.FromNumpy(np.asarray(mesh.triangles, np.int32).ravel()),
        })
    if "dust" in spec.layers:
        vdb = spec.cache / spec.layers["dust"].format(frame=frame)
        if not vdb.is_file():
            raise StageError(f"{vdb}: missing (frame {frame} of the dust layer)")
        for name in DUST_FIELDS:
            values[f"{WORLD}/{DUST_PRIM}/{name}", "filePath"] = Sdf.AssetPath(paths.relative(vdb, paths.clips))
    for collider in spec.colliders:
        if collider.moving:
            values[f"{WORLD}/{COLLIDERS}/{collider.name}", "xformOp:transform"] = _matrix(collider.matrices[frame])
    return values


def _fields(records: np.ndarray):
    return ((name, records[name]) for name in records.dtype.names)


def _matrix(m: np.ndarray):
    from pxr import Gf

    return Gf.Matrix4d(np.asarray(m, float).T.tolist())  # USD's matrices act on row vectors


def write_clip(paths: StagePaths, spec: StageSpec, frame: int) -> Path:
    """Frame ``frame``'s clip: one time sample (at time code ``frame``) of each clip attribute."""
    values = frame_values(spec, paths, frame)

    def build(layer):
        declared = _declare(layer, _clip_attributes(spec))
        for key, value in values.items():
            layer.SetTimeSample(declared[key], float(frame), value)

    return _save(paths.clip(frame), build)


def _static_stage(stage, spec: StageSpec) -> None:
    """The prims, their schemas and what never changes: the collider meshes, interpolations."""
    Sdf, _, UsdGeom, UsdVol, _ = _pxr()
    world = UsdGeom.Xform.Define(stage, WORLD)
    stage.SetDefaultPrim(world.GetPrim())
    for name in PHASE_PRIMS.values():
        points = UsdGeom.Points.Define(stage, f"{WORLD}/{name}")
        points.CreateWidthsAttr()
        points.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
        primvars = UsdGeom.PrimvarsAPI(points)
        for primvar, kind in (("mass", "float[]"), ("moisture", "float[]"), ("phase", "int[]"), ("id", "int[]")):
            primvars.CreatePrimvar(primvar, Sdf.ValueTypeNames.Find(kind), UsdGeom.Tokens.vertex)
    if "liquid" in spec.layers:
        mesh = UsdGeom.Mesh.Define(stage, f"{WORLD}/{LIQUID_PRIM}")
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if "dust" in spec.layers:
        volume = UsdVol.Volume.Define(stage, f"{WORLD}/{DUST_PRIM}")
        volume.CreateExtentAttr([tuple(spec.domain[0]), tuple(spec.domain[1])])
        for name in DUST_FIELDS:
            asset = UsdVol.OpenVDBAsset.Define(stage, f"{WORLD}/{DUST_PRIM}/{name}")
            asset.CreateFieldNameAttr(name)
            asset.CreateFilePathAttr()  # declared (values in the clips): Blender reads only an authored one
            volume.CreateFieldRelationship(name, asset.GetPath())
    UsdGeom.Scope.Define(stage, f"{WORLD}/{COLLIDERS}")
    for collider in spec.colliders:
        mesh = UsdGeom.Mesh.Define(stage, f"{WORLD}/{COLLIDERS}/{collider.name}")
        mesh.CreatePointsAttr(np.asarray(collider.points, np.float32))
        mesh.CreateFaceVertexCountsAttr(np.full(len(collider.triangles), 3, np.int32))
        mesh.CreateFaceVertexIndicesAttr(np.asarray(collider.triangles, np.int32).ravel())
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateExtentAttr(_extent(np.asarray(collider.points, np.float32)))
        op = mesh.AddTransformOp()
        if not collider.moving:
            op.Set(_matrix(next(iter(collider.matrices.values()))))


def write_static(paths: StagePaths, spec: StageSpec) -> Path:
    """The layer of what never changes (the root's sublayer), written once."""
    Usd = _pxr()[1]
    return _save(paths.static, lambda layer: _static_stage(Usd.Stage.Open(layer), spec))


def write_root(paths: StagePaths, spec: StageSpec, last_frame: int) -> Path:
    """The root layer covering the clips ``frame_start .. last_frame`` (which must exist): the
    stage's metadata, the static layer and the clip set, a few lines a frame."""
    Sdf, Usd, UsdGeom, _, _ = _pxr()
    frames = range(spec.frame_start, last_frame + 1)
    anchor = paths.root.parent

    def build(layer):
        layer.subLayerPaths.append(paths.relative(paths.static, anchor))
        stage = Usd.Stage.Open(layer)
        stage.SetDefaultPrim(stage.OverridePrim(WORLD))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(spec.fps)
        stage.SetFramesPerSecond(spec.fps)
        stage.SetStartTimeCode(spec.frame_start)
        stage.SetEndTimeCode(last_frame)
        clips = Usd.ClipsAPI(stage.GetPrimAtPath(WORLD))
        clips.SetClipPrimPath(WORLD)
        clips.SetClipManifestAssetPath(Sdf.AssetPath(paths.relative(paths.manifest, anchor)))
        clips.SetClipAssetPaths([Sdf.AssetPath(paths.relative(paths.clip(f), anchor)) for f in frames])
        clips.SetClipActive([(float(f), float(i)) for i, f in enumerate(frames)])
        clips.SetClipTimes([(float(f), float(f)) for f in frames])

    return _save(paths.root, build)


class StageWriter:
    """Keeps the stage ``root`` covering a cache's finished frames, one clip a frame."""

    def __init__(self, root: str | Path, spec: StageSpec):
        self.paths, self.spec = StagePaths.of(root), spec
        self._started = False

    def files(self, last_frame: int) -> list[Path]:
        """Every file of the stage covering frames ``frame_start .. last_frame``."""
        frames = range(self.spec.frame_start, last_frame + 1)
        return [self.paths.root, self.paths.static, self.paths.manifest] + [self.paths.clip(f) for f in frames]

    def _start(self) -> list[Path]:
        if self._started:
            return []
        self._started = True
        return [write_manifest_layer(self.paths, self.spec), write_static(self.paths, self.spec)]

    def add_clip(self, frame: int) -> list[Path]:
        """Write ``frame``'s clip (and, the first time, the manifest and static layers);
        returns the files written. The stage shows the frame once :meth:`cover` rewrites the root."""
        return self._start() + [write_clip(self.paths, self.spec, frame)]

    def write_all(self, last_frame: int, missing_only: bool = False) -> list[Path]:
        """Clips for every frame up to ``last_frame`` (with ``missing_only`` only those not on
        disk); returns the files written."""
        written = self._start()
        for frame in range(self.spec.frame_start, last_frame + 1):
            if not (missing_only and self.paths.clip(frame).is_file()):
                written.append(write_clip(self.paths, self.spec, frame))
        return written

    def cover(self, last_frame: int) -> Path:
        """The commit point: the root, listing the clips ``frame_start .. last_frame`` (written)."""
        return write_root(self.paths, self.spec, last_frame)


# -- checking ------------------------------------------------------------------------------------
def check_stage(root: str | Path, cache: str | Path, layers: dict, frames: tuple[int, int]) -> list[str]:
    """Problems (one line each) of the stage ``root`` against the cache's files over ``frames``:
    its time range, a clip per frame, each phase's point count and ids equal to the frame's
    PLY, and the dust fields' files resolving to the frame's VDB."""
    Sdf, Usd, UsdGeom, _, _ = _pxr()
    root, cache = Path(root), Path(cache)
    try:
        stage = Usd.Stage.Open(str(root))
    except Exception as exc:  # pxr.Tf.ErrorException: not a layer USD can read
        return [f"{root.name}: unreadable ({(str(exc).strip().splitlines() or ['?'])[-1].strip()})"]
    first, last = frames
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    if (start, end) != (first, last):
        behind = " (a bake killed before its root caught up: --resume rewrites it)" if end < last else ""
        return [f"{root.name}: covers frames {start:g}-{end:g}, the finished frames are {first}-{last}{behind}"]
    paths, problems = StagePaths.of(root), []
    for frame in range(first, last + 1):
        if not paths.clip(frame).is_file():
            problems.append(f"frame {frame}: {paths.clip(frame).relative_to(root.parent).as_posix()}: missing")
            continue
        try:
            records = read_particles(cache / layers["particles"].format(frame=frame))
        except (OSError, ValueError):
            continue  # the particle check reports it
        for code, name in PHASE_PRIMS.items():
            ids = UsdGeom.Points(stage.GetPrimAtPath(f"{WORLD}/{name}")).GetIdsAttr().Get(frame)
            if not np.array_equal(np.asarray(ids if ids is not None else [], np.int64),
                                  records["id"][records["phase"] == code]):
                problems.append(f"frame {frame}: {root.name}: {name} differ from the particle file")
        if "dust" in layers:
            asset = stage.GetPrimAtPath(f"{WORLD}/{DUST_PRIM}/density").GetAttribute("filePath").Get(frame)
            expected = (cache / layers["dust"].format(frame=frame)).resolve()
            if asset is None or not asset.resolvedPath or Path(asset.resolvedPath).resolve() != expected:
                problems.append(f"frame {frame}: {root.name}: the dust field does not name {expected.name}")
    return problems
