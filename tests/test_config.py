import pytest

from pipeline.config import discover_jobs, load_config, parse_config
from pipeline.errors import ConfigError


def test_defaults_and_overrides():
    c = parse_config(
        """
[defaults]
target_ratio = 0.1
crease_angle = 35
[defaults.material]
shininess = 8
[assets.rock]
target_triangles = 300
maps = ["normal_tangent", "height"]
effects = ["normal_map", "parallax"]
[assets.rock.material]
diffuse = [0.5, 0.4, 0.3]
"""
    )
    rock = c.assets["rock"]
    assert rock.target_triangles == 300 and rock.target_ratio is None  # a target override replaces the default's
    assert rock.crease_angle == 35 and rock.material.shininess == 8 and rock.material.diffuse == (0.5, 0.4, 0.3)
    assert c.defaults.target_kind() == "target_ratio"


@pytest.mark.parametrize(
    "text, message",
    [
        ("[defaults]\ntarget_triangels = 5", "unknown key 'defaults.target_triangels'"),
        ("[defaults]\ncrease_angle = 400", "crease_angle must be <= 180"),
        ("[defaults]\nmap_resolution = 1000", "power of two"),
        ("[defaults]\nmap_resolution = 1024.0", "must be an integer"),
        ("[defaults]\ntarget_ratio = 0", "target_ratio must be > 0"),
        ("[defaults]\ntarget_ratio = 0.5\nmax_error = 0.01", "only one of"),
        ("[defaults]\nmaps = ['normal', 'height']", "unknown entry 'normal'"),
        ("[defaults]\nsamples_per_texel = 3", "1, 4 or 16"),
        ("[defaults]\nup_axis = 'X'", "up_axis"),
        ("[defaults.material]\ndiffuse = [1, 2]", "list of 3"),
        ("[defaults.material]\nglossiness = 2", "unknown key 'defaults.material.glossiness'"),
        ("[defaults]\neffects = ['parallax']", "needs the 'height' map"),
        ("[assets.'../evil']\ntarget_triangles = 10", "not a safe folder name"),
        ("[defualts]", "unknown top-level key"),
        ("[defaults\n", "invalid TOML"),
        ("[defaults]\ncrease_angle = nan", "must be finite"),
        ("[defaults]\ncrease_angle = true", "must be a number"),
    ],
)
def test_bad_config_is_a_clear_error(text, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_config(text)


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "nope.toml")


def test_discovery(tmp_path):
    for n in ("a.obj", "b.ply", "notes.txt", "c.OFF"):
        (tmp_path / n).write_text("x")
    c = parse_config("[assets.renamed]\nfile = 'b.ply'\ntarget_triangles = 99\n[assets.ghost]\nfile = 'ghost.obj'\n")
    jobs = {j.name: j for j in discover_jobs(tmp_path, c)}
    assert sorted(jobs) == ["a", "c", "ghost", "renamed"]
    assert jobs["renamed"].settings.target_triangles == 99 and jobs["renamed"].input_path.name == "b.ply"
    assert [j.name for j in discover_jobs(tmp_path, c, only=["a"])] == ["a"]
    with pytest.raises(ConfigError, match="unknown assets: zzz"):
        discover_jobs(tmp_path, c, only=["zzz"])


def test_presets_layer_under_asset_keys():
    from lopoly.presets import check_presets
    from pipeline.presets import PRESETS

    check_presets()  # every preset value passes the hand-written-table checks
    c = parse_config("[defaults]\npreset = 'draft'\nmap_resolution = 4096\n[assets.a]\n[assets.b]\npreset = 'final'\n"
                     "[assets.c]\npreset = 'final'\nmap_resolution = 256\n")
    assert c.defaults.map_resolution == PRESETS["draft"]["map_resolution"]  # the preset wins over [defaults]
    assert c.assets["a"].preset == "draft"
    assert c.assets["b"].map_resolution == PRESETS["final"]["map_resolution"]
    assert c.assets["c"].map_resolution == 256 and c.assets["c"].preset == "final"  # the asset's own key wins
    with pytest.raises(ConfigError, match="preset must be one of draft, default, final"):
        parse_config("[defaults]\npreset = 'ultra'\n")


def test_low_poly_is_per_asset_inside_the_input_folder_and_not_an_asset(tmp_path):
    for n in ("wall.ply", "wall_lo.ply"):
        (tmp_path / n).write_text("x")
    c = parse_config("[assets.wall]\nlow_poly = 'wall_lo.ply'\n[assets.bad]\nlow_poly = '../../etc/passwd'\n")
    jobs = {j.name: j for j in discover_jobs(tmp_path, c)}
    # the hand-made lo-poly is the wall's input, not an asset "wall_lo" of its own
    assert sorted(jobs) == ["bad", "wall"]
    assert jobs["wall"].low_poly_path() == tmp_path / "wall_lo.ply"
    assert "assets.bad.low_poly" in jobs["bad"].error and "leaves the input folder" in jobs["bad"].error
    with pytest.raises(ConfigError, match="defaults.low_poly is not allowed"):
        parse_config("[defaults]\nlow_poly = 'x.ply'\n")
    with pytest.raises(ConfigError, match="must be a non-empty string"):
        parse_config("[assets.wall]\nlow_poly = 3\n")
