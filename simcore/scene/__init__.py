"""The scene layer: a scene file's keys (schema), the dataclasses it becomes (model), its
reader and the presets; no Taichi, no bpy (docs/scene-format.md)."""

from simcore.geometry.transform import Keyframe, Transform
from simcore.scene.model import (
    FORCE_KINDS,
    Collider,
    Domain,
    DustSettings,
    Emitter,
    Explosion,
    Material,
    MoistureSettings,
    Scene,
    SceneInfo,
    Shape,
    SolverSettings,
    SurfaceSettings,
    TransitionSettings,
    Vortex,
    Wind,
)
from simcore.scene.reader import check_scale, load_scene, scaled_resolution
from simcore.scene.schema import (
    ARCHES,
    COORDINATE_MAX,
    DX_RANGE,
    MATERIAL_KINDS,
    MESH_SUFFIXES,
    MIN_CELLS_PER_AXIS,
    RESOLUTION_RANGE,
    SCALE_RANGE,
    SHAPE_KINDS,
    TRANSFERS,
)
from simcore.scene.tables import FLOAT32_MAX, SceneError

__all__ = [
    "ARCHES", "COORDINATE_MAX", "DX_RANGE", "FLOAT32_MAX", "FORCE_KINDS", "MATERIAL_KINDS", "MESH_SUFFIXES",
    "MIN_CELLS_PER_AXIS", "RESOLUTION_RANGE", "SCALE_RANGE", "SHAPE_KINDS", "TRANSFERS", "Collider", "Domain",
    "DustSettings", "Emitter", "Explosion", "Keyframe", "Material", "MoistureSettings", "Scene", "SceneError",
    "SceneInfo", "Shape", "SolverSettings", "SurfaceSettings", "Transform", "TransitionSettings", "Vortex", "Wind",
    "check_scale", "load_scene", "scaled_resolution",
]
