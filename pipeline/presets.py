"""Accuracy presets ``draft`` / ``default`` / ``final``: what each costs, measured.

Every value is taken from a Pareto front (no measured setting is both faster and more
accurate) of ``lopoly bench accuracy`` (benchmarks/bench_accuracy.py); the comment beside it
cites the measured time and error from benchmarks/results/accuracy.md (one run, 2-core machine
shared with other work, so times carry ~±20 % noise; where settings tie within it, the comment
says why the value was picked).

Three dicts, one per place the values go:

- ``PRESETS[name]``: AssetSettings overrides (keys are AssetSettings fields, values pass the
  assets.toml checks; ``check_presets()`` verifies both). Intended layering:
  AssetSettings() < ``[defaults]`` < preset < ``[assets.NAME]`` — a preset replaces the
  project-wide defaults, an asset's own table still wins (brick_wall keeps its 2048² maps).
- ``SCENE_PRESETS[name]``: overrides of the ``[scene]`` table (pipeline/scene.py SceneSettings).
- ``VALIDATOR_PRESETS[name]``: overrides of the ``[validate]`` table (validator/thresholds.py
  ValidateConfig).

Deliberately absent — the decimation target (target_triangles / target_ratio / max_error).
It is not an accuracy-for-time knob: on armadillo a larger budget is both more accurate and
*faster* to collapse (500 triangles: 0.84 s, Hausdorff max 3.25 %; 20,000: 0.53 s, 0.19 %;
brick_wall 1,000: 12.8 s, 2.06 %; 8,000: 11.5 s, 0.73 %), so its Pareto front in build time is
the largest budget. What a budget costs is engine triangles, a per-asset product decision that
assets.toml already makes per asset. The max_error search buys a guaranteed bound for 8-15x one
collapse (armadillo 0.005: 11.7 s, 4,814 triangles, 0.48 %); set it per asset where wanted.

Time figures: bake = ``bake_maps`` (Embree scene prebuilt), render = one 512² validator view
(``Renderer.render``, llvmpipe); medians of >= 3 runs.
"""
from __future__ import annotations

PRESET_NAMES = ("draft", "default", "final")

PRESETS: dict[str, dict] = {
    "draft": {
        # armadillo bake 0.17 s, 0.91 deg mean against a 2048² bake (256²: 0.06 s but 3.10 deg);
        # bumpy sphere 0.17 s, 0.135 deg against the analytic normal. run_asset(armadillo): 4.1 s
        # (bake 0.46 s) against default's 4.4 s — below 1024² load and decimation dominate.
        "map_resolution": 512,
        # 4 samples cost 2.4x on armadillo (0.42 s at 512²) and blur (1.11 deg against the
        # 1-sample reference); they pay only where a texel is wider than the detail (sphere 128²:
        # texel-average error 0.32 -> 0.019 deg), which no demo input is from 512² up.
        "samples_per_texel": 1,
        # closest point is slower and less accurate at every resolution: sphere 512² 0.83 s,
        # 0.319 deg (ray 0.17 s, 0.135); armadillo 512² 0.38 s, 1.70 deg (ray 0.17 s, 0.91).
        "bake_mode": "ray",
        # the shortest cage that reaches both analytic reliefs (plane needs > 0.014 of the diagonal,
        # sphere > 0.018): sphere 0.043 s, p99 0.53 deg, no misses; 0.01 misses 11.8 % (plane 20 %),
        # p99 1.57 deg, 2.9x slower (misses fall back to closest points). Longer cages tie in error
        # there (within 6 ms) but hit wrong surfaces on armadillo: % texels without a clean ray hit
        # 0.70 at 0.02 (0.138 s, the fastest), 0.45 at 0.01, 1.08 at 0.05, 1.57 at 0.1.
        "cage_distance": 0.02,
    },
    "default": {
        # armadillo 0.70 s, 0.22 deg against 2048²; bumpy sphere 0.87 s, 0.100 deg (its hi-poly's own
        # normal error, 0.09 deg, is the floor): the knee of the curve. run_asset(armadillo) 4.4 s.
        "map_resolution": 1024,
        "samples_per_texel": 1,  # sphere 256²: 1 sample is already at the texel-average floor (0.019 deg)
        "bake_mode": "ray",  # sphere 1024²: ray 0.87 s, 0.100 deg; closest 2.34 s, 0.303 deg
        "cage_distance": 0.02,  # as draft
    },
    "final": {
        # the reference resolution: sphere 3.5 s, 0.093 deg (at the floor), plane 2.5 s, 0.029 deg;
        # armadillo bake 3.8 s. run_asset(armadillo) 14.9 s: bake 5.1 s, writing the 2048² images 7.4 s.
        "map_resolution": 2048,
        # no measured gain at 2048² (every demo input's detail is resolved), ~3x the bake time
        "samples_per_texel": 1,
        "bake_mode": "ray",  # sphere 2048²: ray 3.5 s, 0.093 deg; closest 11.5 s, 0.300 deg
        "cage_distance": 0.02,  # as draft
    },
}

SCENE_PRESETS: dict[str, dict] = {
    # Vase cube map (shininess 200, its library around it): bake_cubemap + prefilter_glossy time and
    # the relative RMS error, against traced radiance, of the glossy lookup the shader makes and of
    # the mirror (level 0) lookup. At shininess 200 the glossy lookup is converged from 32².
    "draft": {"cubemap_resolution": 32},  # 0.19 s; glossy 0.0174, mirror 0.077 (16²: 0.03 s, glossy 0.044)
    "default": {"cubemap_resolution": 64},  # 0.96 s; glossy 0.0171 (the lowest), mirror 0.056
    # 3.3 s; glossy 0.0171, mirror 0.040: on the mirror front, for materials sharper than the vase
    # (level 0 serves exponents >= 13k at 128²); 256² costs 13.6 s for mirror 0.029.
    "final": {"cubemap_resolution": 128},
}

VALIDATOR_PRESETS: dict[str, dict] = {
    # Shadows (armadillo on the ground, one 512² view): render time, mean FLIP within 4 px of the exact
    # shadow edges (Embree shadow rays). PCF 1 is the front at every resolution: against an exact hard
    # shadow a wider kernel only blurs (2048²: PCF 1 0.042 s, 0.025; PCF 3 0.057 s, 0.037; PCF 5 0.079 s,
    # 0.046). Whole-image FLIP stays <= 0.007 for every setting (the validator's flip_mean_max is 0.16).
    # Parallax (brick_wall view): FLIP against the hi-poly geometry, floored at ~0.11 by bake
    # differences; heightfield: analytic height field, where only the parallax error shows.
    # POM dominates steep and offset on both.
    "draft": {
        "shadow_resolution": 1024,  # 0.025 s, FLIP 0.037 (256²: 0.026 s, 0.071; 512²: 0.030 s, 0.051)
        "pcf_kernel": 1,
        "parallax_mode": "pom",
        # brick_wall 0.027 s, 0.122 (offset 0.022 s, 0.140; no parallax 0.018 s, 0.218); heightfield 0.0028
        "parallax_layers": 8,
    },
    "default": {
        "shadow_resolution": 2048,  # 0.042 s, FLIP 0.025
        "pcf_kernel": 1,
        "parallax_mode": "pom",
        "parallax_layers": 16,  # brick_wall 0.036 s, 0.111 (its minimum); heightfield 0.028 s, 0.0020
    },
    "final": {
        "shadow_resolution": 8192,  # 0.130 s, FLIP 0.011 (4096²: 0.060 s, 0.017)
        "pcf_kernel": 1,
        "parallax_mode": "pom",
        # heightfield 0.045 s, 0.0018 (converged: 64 layers 0.0018 at 0.063 s); brick_wall 0.043 s, 0.112,
        # at its floor (16 and 32 layers differ by noise there), and 0.019 from POM-256 (16 layers: 0.041)
        "parallax_layers": 32,
    },
}


def preset(name: str) -> dict:
    """AssetSettings overrides of preset ``name`` (a copy). Raises ConfigError for an unknown name."""
    return dict(_lookup(PRESETS, name))


def scene_preset(name: str) -> dict:
    """[scene] table overrides of preset ``name`` (a copy)."""
    return dict(_lookup(SCENE_PRESETS, name))


def validator_preset(name: str) -> dict:
    """[validate] table overrides of preset ``name`` (a copy)."""
    return dict(_lookup(VALIDATOR_PRESETS, name))


def _lookup(table: dict, name: str) -> dict:
    if name not in table:
        from .errors import ConfigError

        raise ConfigError(f"unknown preset '{name}' (expected one of {', '.join(PRESET_NAMES)})")
    return table[name]


def check_presets() -> None:
    """Every preset value passes the checks a hand-written assets.toml / [scene] / [validate] table gets.

    Raises ConfigError naming the preset and key. Imports lazily: config may import this module.
    """
    from .config import _check_settings
    from .errors import ConfigError
    from .scene import check_scene_table

    for table in (PRESETS, SCENE_PRESETS, VALIDATOR_PRESETS):
        if tuple(table) != PRESET_NAMES:
            raise ConfigError(f"presets must be exactly {PRESET_NAMES}, got {tuple(table)}")
    for name in PRESET_NAMES:
        _check_settings(f"preset.{name}", dict(PRESETS[name]))
        check_scene_table(f"preset.{name}.scene", dict(SCENE_PRESETS[name]))
        try:
            from validator.thresholds import parse_validate_table
        except ImportError:  # the validator is optional for the pipeline
            continue
        parse_validate_table(dict(VALIDATOR_PRESETS[name]), where=f"preset.{name}.validate")
