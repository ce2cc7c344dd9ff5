"""Scene configuration: [scene] defaults, [assets.NAME.scene] overrides, strict errors, resolution."""
import math

import numpy as np
import pytest

from pipeline.config import discover_jobs, load_config, parse_config
from pipeline.environment.placement import ground_quad, layout_library, scene_record
from pipeline.errors import ConfigError
from pipeline.scene import DEFAULT_KEY_DIRECTION, Ground, SceneSettings, reflection_decision
from tests.shapes import cube, icosphere, write_obj


def test_defaults_are_a_key_light_a_ground_and_a_sky():
    s = parse_config("").defaults.scene
    assert s == SceneSettings()
    (light,) = s.lights
    assert light.type == "directional" and light.casts_shadows and light.position is None
    d = np.array(light.direction)
    assert abs(np.linalg.norm(d) - 1) < 1e-12 and d[1] > 0.5 and d[2] > 0  # above, in front (+Z)
    assert s.ground.enabled and s.environment.type == "sky" and s.reflections == "auto" and s.probe is None


def test_project_scene_and_asset_overrides_merge():
    c = parse_config("""
[scene]
cubemap_resolution = 64
[[scene.lights]]
direction = [0, 2, 0]
intensity = 2.0
[[scene.lights]]
type = "point"
position = [1, 2, 3]
casts_shadows = false
[scene.ground]
albedo = [0.2, 0.3, 0.4]
[scene.environment]
zenith = [0.1, 0.2, 0.9]
[assets.vase.scene]
reflections = "always"
probe = [0, 1, 0]
[assets.vase.scene.ground]
height_offset = -0.1
[assets.vase.scene.environment]
intensity = 2.0
[assets.lamp.scene]
lights = []
[assets.lamp.scene.environment]
type = "latlong"
file = "studio.exr"
""")
    d = c.defaults.scene
    assert d.cubemap_resolution == 64 and len(d.lights) == 2
    assert d.lights[0].direction == (0.0, 1.0, 0.0) and d.lights[0].intensity == 2.0
    assert d.lights[1].type == "point" and d.lights[1].position == (1, 2, 3) and d.lights[1].direction is None
    vase = c.assets["vase"].scene
    assert vase.reflections == "always" and vase.probe == (0, 1, 0) and vase.cubemap_resolution == 64
    assert vase.ground.height_offset == -0.1 and vase.ground.albedo == (0.2, 0.3, 0.4)  # merged key by key
    assert vase.environment.intensity == 2.0 and vase.environment.zenith == (0.1, 0.2, 0.9)
    lamp = c.assets["lamp"].scene
    assert lamp.lights == () and lamp.environment.type == "latlong" and lamp.environment.file == "studio.exr"
    # a changed type starts from that type's defaults, not the project's sky colours
    assert lamp.environment.intensity == 1.0
    # the scene is part of the settings dict (manifest + build key)
    assert c.assets["vase"].as_dict()["scene"]["reflections"] == "always"


@pytest.mark.parametrize(
    "text, message",
    [
        ("[scene]\ncubemap_res = 64", "unknown key 'scene.cubemap_res'"),
        ("[scene]\ncubemap_resolution = 100", "scene.cubemap_resolution must be a power of two"),
        ("[scene]\ncubemap_resolution = 4", "scene.cubemap_resolution must be >= 8"),
        ("[scene]\nreflections = 'sometimes'", "scene.reflections must be one of 'auto', 'always', 'never'"),
        ("[scene]\nprobe = 'centre'", "scene.probe must be \"bbox_centre\" or [x, y, z]"),
        ("[scene]\nprobe = [0, nan, 0]", "scene.probe[1] must be finite"),
        ("[[scene.lights]]\ntype = 'spot'", "scene.lights[0].type must be one of 'directional', 'point'"),
        ("[[scene.lights]]\ntype = 'point'", "scene.lights[0]: a point light needs 'position'"),
        ("[[scene.lights]]\nposition = [1, 1, 1]", "scene.lights[0]: a directional light has no 'position'"),
        ("[[scene.lights]]\ndirection = [0, 0, 0]", "scene.lights[0].direction must not be the zero vector"),
        ("[[scene.lights]]\ncolour = [1, 1, 1]", "unknown key 'scene.lights[0].colour'"),
        ("[[scene.lights]]\ncolor = [1, 1, 2]", r"scene.lights[0].color[2] must be <= 1.0"),
        ("[[scene.lights]]\ncasts_shadows = 1", "scene.lights[0].casts_shadows must be true or false"),
        ("[scene]\nlights = " + "[{}, {}, {}, {}, {}]", "scene.lights: at most 4 lights"),
        ("[scene.ground]\nalbedo = [1, 1]", "scene.ground.albedo must be a list of 3 numbers"),
        ("[scene.ground]\nhalf_size = 0", "scene.ground.half_size must be > 0"),
        ("[scene.environment]\ntype = 'hdri'", "scene.environment.type must be one of 'sky', 'latlong', 'scene'"),
        ("[scene.environment]\ntype = 'latlong'", "type 'latlong' needs 'file'"),
        ("[scene.environment]\ntype = 'latlong'\nfile = '/abs/sky.exr'", "must be relative to the input folder"),
        ("[scene.environment]\ntype = 'latlong'\nfile = 'sky.png'", "must be an .exr or .hdr latlong image"),
        ("[scene.environment]\nfile = 'sky.exr'", "scene.environment.file is only for type 'latlong', not 'sky'"),
        ("[scene.environment]\ntype = 'latlong'\nfile = 'a.exr'\nzenith = [1, 1, 1]",
         "scene.environment.zenith is only for type 'sky' or 'scene'"),
        ("[scene.environment]\nassets = ['rock']", "scene.environment.assets is only for type 'scene'"),
        ("[scene.environment]\ntype = 'scene'\nassets = []", "scene.environment.assets is empty"),
        ("[defaults.scene]\nreflections = 'never'", "defaults.scene is not allowed: put project scene defaults in [scene]"),
        ("[assets.vase.scene]\nreflection = 'never'", "unknown key 'assets.vase.scene.reflection'"),
        ("[assets.vase.scene.environment]\ntype = 'latlong'", "assets.vase: scene.environment: type 'latlong' needs 'file'"),
        ("scene = 3", "scene must be a table"),
    ],
)
def test_bad_scene_config_is_a_clear_error(text, message):
    assert message in config_error(text)


def config_error(text) -> str:
    """The ConfigError of a config: raised, or (for a problem confined to one asset) recorded per asset."""
    try:
        config = parse_config(text)
    except ConfigError as exc:
        return str(exc)
    errors = getattr(config, "errors", None) or {}
    assert errors, f"no error for {text!r}"
    return " | ".join(errors.values())


def job_error(src, config) -> str:
    """The ConfigError discovery gives: raised, or recorded on the asset's job."""
    try:
        jobs = discover_jobs(src, config)
    except ConfigError as exc:
        return str(exc)
    return " | ".join(j.error for j in jobs if getattr(j, "error", None))


def test_reflection_decision_and_reasons():
    assert reflection_decision(0.6, "auto") == (True, "material reflectivity 0.6 > 0 (scene.reflections = 'auto')")
    baked, reason = reflection_decision(0.0, "auto")
    assert not baked and "not reflective" in reason
    assert reflection_decision(0.0, "always")[0] and "always" in reflection_decision(0.0, "always")[1]
    assert reflection_decision(1.0, "never") == (False, "scene.reflections = 'never'")


def test_discovery_resolves_latlong_and_library(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "vase.obj", icosphere(1))
    write_obj(src / "box.obj", cube())
    write_obj(src / "rock.obj", cube(2.0))
    (src / "sky.exr").write_bytes(b"not really an exr")
    config = parse_config("""
[assets.vase.material]
reflectivity = 0.5
[assets.vase.scene.environment]
type = "scene"
assets = ["rock"]
[assets.box.scene]
reflections = "always"
[assets.box.scene.environment]
type = "latlong"
file = "sky.exr"
[assets.rock.scene.environment]
type = "latlong"
file = "missing.exr"     # never resolved: the rock is matte, so it bakes nothing
[assets.rock.material]
diffuse = [0.3, 0.2, 0.1]
""")
    jobs = {j.name: j for j in discover_jobs(src, config, only=["vase", "box"])}
    vase = jobs["vase"].settings.scene
    (rock,) = vase.library
    assert rock.name == "rock" and rock.albedo == (0.3, 0.2, 0.1) and len(rock.sha256) == 64
    box = jobs["box"].settings.scene.environment
    assert box.path == str((src / "sky.exr").resolve()) and len(box.sha256) == 64
    # a named asset that is not in the library, and a missing latlong, are config errors
    bad = parse_config("[assets.vase.material]\nreflectivity = 0.5\n"
                       "[assets.vase.scene.environment]\ntype = 'scene'\nassets = ['nope']\n")
    assert "assets.vase: scene.environment.assets names nope, not in the library" in job_error(src, bad)
    bad = parse_config("[assets.box.scene]\nreflections = 'always'\n"
                       "[assets.box.scene.environment]\ntype = 'latlong'\nfile = 'gone.exr'\n")
    assert "assets.box: scene.environment.file: 'gone.exr' not found" in job_error(src, bad)


def test_demo_config_parses_with_its_scene():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "assets_in"
    config = load_config(root / "assets.toml")
    assert config.defaults.scene.environment.type == "sky"
    vase = config.assets["vase"]
    assert vase.material.reflectivity > 0 and vase.scene.environment.type == "scene"
    assert config.assets["rock"].material.reflectivity == 0


def test_ground_quad_faces_up_under_the_asset():
    p, f = ground_quad((0, 1, 0), (2, 3, 2), Ground(height_offset=-0.5, half_size=1.0))
    diag = math.sqrt(12)
    assert np.allclose(p[:, 1], 1 - 0.5 * diag)
    n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    assert (n[:, 1] > 0).all() and np.allclose(n[:, [0, 2]], 0)
    assert np.allclose(p[:, [0, 2]].min(0), 1 - diag) and np.allclose(p[:, [0, 2]].max(0), 1 + diag)


def test_library_layout_rests_on_the_ground_around_the_asset():
    others = [("a", (0, -5, 0), (2, 5, 2), 1.0), ("b", (10, 0, 10), (110, 100, 110), 0.01)]
    placed = layout_library((-1, 0, -1), (1, 2, 1), 0.0, others, gap=0.25)
    for (name, lo, hi, scale), at in zip(others, placed):
        lo2 = np.asarray(lo) * scale + at["translate"]
        hi2 = np.asarray(hi) * scale + at["translate"]
        assert abs(lo2[1]) < 1e-12  # resting on y = 0
        centre = (lo2 + hi2) / 2
        r_self = math.sqrt(2)
        r_other = 0.5 * math.hypot(hi2[0] - lo2[0], hi2[2] - lo2[2])
        # clear of the asset's footprint circle, by the gap
        assert math.hypot(centre[0], centre[2]) >= r_self + r_other + 0.25 * math.sqrt(12) - 1e-9
        az = math.degrees(math.atan2(centre[0], centre[2])) % 360
        assert abs(az - at["azimuth_deg"]) < 1e-9
    assert [round(a["azimuth_deg"]) for a in placed] == [90, 270]


def test_scene_record_has_the_keys_the_validator_reads():
    s = parse_config("[[scene.lights]]\ntype = 'point'\nposition = [0, 3, 0]\n").defaults.scene
    rec = scene_record(s, (0, 0, 0), (1, 1, 1))
    assert set(rec) >= {"lights", "ground", "environment"}
    assert set(rec["lights"][0]) == {"type", "direction", "position", "color", "intensity", "casts_shadows"}
    assert rec["lights"][0]["direction"] is None and rec["lights"][0]["position"] == [0, 3, 0]
    assert rec["ground"]["height"] == 0.0 and rec["ground"]["enabled"] is True
    assert rec["environment"]["type"] == "sky" and rec["probe"] == [0.5, 0.5, 0.5]
    assert DEFAULT_KEY_DIRECTION == SceneSettings().lights[0].direction
