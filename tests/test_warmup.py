"""The set-up's warm-up (pipeline/run/warmup.py, validator/warmup.py): its generated assets build, and
between them they take every path of the bake whose kernels a real build may call; the validator
then draws them with the effects the demo uses."""
import json

from pipeline import constants as C
from pipeline.run import warmup


def test_warm_up_builds_assets_that_reach_every_bake_path(tmp_path):
    # as scripts/setup.sh runs it (python -m validator.warmup): built, then validated
    from validator.render import DEFERRED_MIN_TRIANGLES
    from validator.warmup import validate_build_once

    result = warmup.warm_up(tmp_path, jobs=1, after=validate_build_once)
    assert set(result["assets"]) == set(warmup.WARMUP_ASSETS)
    # every asset drawn by the validator, the effects of the demo among them, a dense (deferred) reference too
    assert set(result["validated"]) == set(warmup.WARMUP_ASSETS) and result["shader_programs"] > 0
    assert all(status == "ok" for status in result["assets"].values())
    m = json.loads((tmp_path / "out" / "manifest.json").read_text())["assets"]
    settings = {n: e["settings"] for n, e in m.items()}
    assert {s["bake_mode"] for s in settings.values()} == {"ray", "closest"}
    assert {s["samples_per_texel"] for s in settings.values()} == set(C.SAMPLES_PER_TEXEL_CHOICES)
    from pipeline.config import KNOWN_MAPS

    assert set().union(*(s["maps"] for s in settings.values())) == set(KNOWN_MAPS)  # every map is baked somewhere
    assert {settings[n]["ao_origin"] for n in ("surface_maps", "surface_maps_lo")} == {"hi", "lo"}
    assert m["surface_maps"]["bake"]["base_color_source"]["vertex_colors"]  # the colour kernel read colours
    hi = {n: e["triangles"]["input"] for n, e in m.items()}
    assert hi["sphere_ray"] >= C.CLOSEST_NEAR_MIN_TRIANGLES > hi["small_low_poly"]
    assert m["open_ray"]["bake"]["ray_misses"] > 0  # misses fall back to closest points
    # closest mode on both sides of the near-subset point limit
    assert m["sphere_closest_near"]["bake"]["samples"] <= C.CLOSEST_NEAR_MAX_POINTS < m["sphere_closest_all"]["bake"]["samples"]
    assert "load_low_poly" in m["small_low_poly"]["timings"]
    assert m["sphere_ray"]["environment"]["baked"] and m["sphere_ray"]["environment"]["rays"] > 0
    assert result["stray_overlap_dropped"] > 0  # the stray-overlap path ran (its kernel compiled)
    effects = {tuple(sorted(s["effects"])) for s in settings.values()}
    assert {("normal_map",), ("normal_map", "shadows"), ("normal_map", "parallax", "shadows"),
            ("normal_map", "reflection")} <= effects
    assert hi["dense_shadows"] >= DEFERRED_MIN_TRIANGLES and "shadows" in settings["dense_shadows"]["effects"]
