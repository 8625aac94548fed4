"""The one declaration of every scene key (simcore.scene.schema): the dataclasses' defaults,
the add-on's schema file and the docs' key tables agree with it."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from simcore.scene import (
    Collider,
    Domain,
    DustSettings,
    Emitter,
    Explosion,
    Material,
    MoistureSettings,
    SceneInfo,
    SolverSettings,
    SurfaceSettings,
    TransitionSettings,
    Vortex,
    Wind,
    published,
    schema,
)
from simcore.scene.tables import REQUIRED

MODELS = [(SceneInfo, schema.SCENE), (Domain, schema.DOMAIN), (SolverSettings, schema.SOLVER),
          (Material, schema.MATERIAL), (Emitter, schema.EMITTER), (Collider, schema.COLLIDER),
          (DustSettings, schema.DUST), (TransitionSettings, schema.TRANSITIONS),
          (MoistureSettings, schema.MOISTURE),
          (SurfaceSettings, schema.SURFACE), (Wind, schema.FORCES["wind"]), (Vortex, schema.FORCES["vortex"]),
          (Explosion, schema.FORCES["explosion"])]


@pytest.mark.parametrize("model, section", MODELS, ids=[m.__name__ for m, _ in MODELS])
def test_every_key_is_a_field_with_the_declared_default(model, section):
    fields = {f.name: f for f in dataclasses.fields(model)}
    for key in section.keys:
        if key.type == "tables" and key.name not in fields:
            continue
        assert key.name in fields or key.name == "preset" and model is Material, key.name
        f = fields[key.name]
        if key.default is REQUIRED or (key.default is None and key.default_doc is not None):
            continue  # required, or computed by the reader: the field's default is a placeholder
        assert f.default == key.default, (model.__name__, key.name)


def test_the_tables_keys_are_the_settings_fields():
    for model, section in [(SolverSettings, schema.SOLVER), (DustSettings, schema.DUST),
                           (TransitionSettings, schema.TRANSITIONS), (MoistureSettings, schema.MOISTURE),
                           (SurfaceSettings, schema.SURFACE), (SceneInfo, schema.SCENE)]:
        assert [f.name for f in dataclasses.fields(model)] == list(section.names), model.__name__


def test_every_default_lies_in_its_range():
    for name, section in schema.SECTIONS.items():
        for key in section.keys:
            bounded = key.range is not None and key.type in ("number", "integer")
            if bounded and isinstance(key.default, (int, float)):
                assert key.default in key.range, f"{name}.{key.name}"


def test_the_friction_angle_is_declared_once():
    key = schema.MATERIAL["friction_angle"]
    assert (key.default, key.unit, key.range.lo, key.range.hi) == (30.0, "degrees", 0, 89)
    assert Material("m", "granular").friction_angle == key.default
    shipped = json.loads(published.ADDON_SCHEMA.read_text(encoding="utf-8"))
    assert shipped["tables"]["materials"]["friction_angle"]["default"] == 30.0


def test_the_shipped_schema_file_and_the_docs_tables_are_current():
    """``python -m simcore.scene.published --write`` rewrites them; run it after changing a key."""
    assert published.stale() == []


def test_a_stale_file_is_found(tmp_path, monkeypatch):
    copy = tmp_path / "scene_schema.json"
    copy.write_text(published.schema_json().replace('"default": 30.0', '"default": 31.0'), encoding="utf-8")
    monkeypatch.setattr(published, "ADDON_SCHEMA", copy)
    assert published.stale() == [copy]
    assert published.main(["--check"]) == 1
    copy.write_text(published.schema_json(), encoding="utf-8")
    assert published.stale() == []


def test_the_docs_tables_follow_the_schema():
    table = published.markdown_table(schema.DUST)
    assert "| `diffusion` | number | `1e-3` |" not in table  # written as Python formats it
    assert "| `diffusion` | number | `0.001` | `[0, 10]` | m²/s |" in table
    text = published.DOCS.read_text(encoding="utf-8")
    assert table in text


def test_the_addon_reads_the_schema_file_in_radians(monkeypatch):
    import importlib.util
    spec = importlib.util.spec_from_file_location("scene_schema", published.ADDON_SCHEMA.with_suffix(".py"))
    addon = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(addon)
    got = addon.prop("materials", "friction_angle")
    assert got == {"default": math.radians(30.0), "min": 0.0, "max": math.radians(89.0)}
    assert addon.prop("solver", "cfl", open_min=0.01) == {"default": 2.0, "min": 0.01, "max": 10}
    with pytest.raises(ValueError, match="open"):
        addon.prop("solver", "cfl")
    assert addon.keys("dust", "enabled") == ("diffusion", "dissipation", "air_drag", "settling_speed")
