"""The settings schema (pipeline/schema.py) against what it describes: the settings dataclasses,
the README's key table, the parsers' messages, and the config modules' import graph."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from pipeline import schema
from pipeline.bake.maps import BakeOptions, bake_maps
from pipeline.config import AssetSettings, MaterialSettings, parse_config
from pipeline.errors import BakeError, ConfigError
from pipeline.scene import Environment, Ground, Light, SceneSettings
from tests.test_validator_imports import cycle_from, import_graph

ROOT = Path(__file__).resolve().parents[1]

# dataclass -> (its schema table, fields that are not keys: filled in by discovery)
HOLDERS = [
    (AssetSettings, schema.ASSET, ()),
    (MaterialSettings, schema.MATERIAL, ()),
    (SceneSettings, schema.SCENE, ("library",)),
    (Light, schema.LIGHT, ()),
    (Ground, schema.GROUND, ()),
    (Environment, schema.ENVIRONMENT, ("path", "sha256")),
]


@pytest.mark.parametrize("cls, table, extra", HOLDERS, ids=[h[0].__name__ for h in HOLDERS])
def test_each_key_is_a_field_with_the_schema_default(cls, table, extra):
    names = [f.name for f in dataclasses.fields(cls)]
    assert [n for n in names if n not in extra] == list(table)
    plain = cls()
    for s in table.values():
        if s.kind == "table" or s.name == "target_triangles":  # structures; the target is merged in
            continue
        assert getattr(plain, s.name) == s.default, s.name


def test_merged_defaults_fill_the_target():
    assert AssetSettings().target_triangles is None
    assert parse_config("").defaults.target_triangles == schema.ASSET["target_triangles"].default


@pytest.mark.parametrize("table", [schema.ASSET, schema.MATERIAL, schema.SCENE, schema.LIGHT, schema.GROUND,
                                   schema.ENVIRONMENT])
def test_every_default_passes_its_own_check(table):
    for s in table.values():
        if s.kind == "table" or s.default in (None, ""):  # structures; keys with no value unless given
            continue
        value = list(s.default) if isinstance(s.default, tuple) else s.default
        got = s.check(f"x.{s.name}", value)
        assert got == s.default and type(got) is type(s.default), s.name


def test_checks_name_the_key():
    with pytest.raises(ConfigError, match=r"^a\.b must be >= 16, got 8$"):
        schema.ASSET["map_resolution"].check("a.b", 8)
    with pytest.raises(ConfigError, match=r'^k must be "ray" or "closest", got 3$'):
        schema.ASSET["bake_mode"].check("k", 3)
    with pytest.raises(ConfigError, match=r"^k must be 1, 4 or 16, got True$"):
        schema.ASSET["samples_per_texel"].check("k", True)
    with pytest.raises(ConfigError, match=r"^k must be in \[1, 5\], got 9$"):
        schema.Setting("k", "int", 1, lo=1, hi=5, interval=True).check("k", 9)
    with pytest.raises(ValueError, match="unknown kind"):
        schema.Setting("k", "colour")


def test_the_readme_key_table_is_the_schemas():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert schema.with_readme_table(readme) == readme, "regenerate it: python -m pipeline.schema README.md"
    for key in ("`crease_angle`", "`material.shininess`", "`scene.lights[i].color`", "`scene.environment.file`"):
        assert key in schema.readme_table()


def test_a_stale_readme_table_is_found():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    stale = readme.replace("| `crease_angle` |", "| `crease_angel` |")
    assert stale != readme and schema.with_readme_table(stale) != stale
    with pytest.raises(ValueError, match="config-keys"):
        schema.with_readme_table("no table here")


def test_validate_keys_are_settings():
    from validator.thresholds import flat_keys

    keys = flat_keys()
    assert keys["size"][1] == schema.Setting("size", "int", 512, lo=64, hi=4096, interval=True)
    assert keys["parallax_mode"][1].choices == ("offset", "steep", "pom")
    assert all(s is None or (isinstance(s, schema.Setting) and s.name == k) for k, (_, s) in keys.items())


def test_ray_mode_needs_a_cage():
    assert BakeOptions().cage_distance is None
    with pytest.raises(BakeError, match="cage_distance"):
        bake_maps(None, None, None, BakeOptions(mode="ray"))


def test_the_config_modules_import_no_cycle():
    graph = import_graph("pipeline")
    assert "pipeline.schema" in graph["pipeline.config"] and "pipeline.presets" in graph["pipeline.config"]
    for mod in ("pipeline.config", "pipeline.presets", "pipeline.schema", "pipeline.scene"):
        assert cycle_from(graph, mod) is None, cycle_from(graph, mod)
