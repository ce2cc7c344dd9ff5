"""The numba warm-up (pipeline/run/warmup.py): its generated assets build, and between them they take
every path of the bake whose kernels a real build may call."""
import json

from pipeline import constants as C
from pipeline.run import warmup


def test_warm_up_builds_assets_that_reach_every_bake_path(tmp_path):
    result = warmup.warm_up(tmp_path, jobs=1)
    assert set(result["assets"]) == set(warmup.WARMUP_ASSETS)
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
