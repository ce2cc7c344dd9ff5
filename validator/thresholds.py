"""Validator settings and thresholds: one frozen dataclass, a strict ``[validate]`` TOML table.

Every number the judge compares against lives here, with the reason for its default. A
``[validate]`` table (in any TOML file; other top-level tables belong to other tools and are
ignored) overrides fields by name; unknown keys, wrong types and out-of-range values raise
ConfigError naming the key — nothing is ignored silently::

    [validate]
    size = 512
    flip_mean_max = 0.15
    disabled_detectors = ["parallax"]

    [[validate.views]]          # replaces the whole default view list
    name = "front"
    azimuth = 20.0              # degrees around +Y, 0 = from +Z (Camera.frame_bbox)
    elevation = 25.0            # degrees above the ground plane

Defaults were set on the demo library (``lopoly build assets_in``) and the test library of
tests/test_validate.py: clean assets sit well inside them (measured figures in the comments),
the broken builds of scripts/make_broken_builds.py well outside.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path

from pipeline.checks import check_number
from pipeline.errors import ConfigError


@dataclass(frozen=True)
class ViewSpec:
    """One camera around the asset (Camera.frame_bbox angles)."""

    name: str
    azimuth: float  # degrees around +Y, 0 = looking from +Z, 90 = from +X
    elevation: float  # degrees above the XZ plane; a few degrees = grazing

    def as_dict(self) -> dict:
        return {"name": self.name, "azimuth": self.azimuth, "elevation": self.elevation}


# Three views on the lit side of the default key light (azimuth 30, elevation 50): a front
# three-quarter view, a high view from the side and a grazing one (parallax, silhouettes and
# shadow contact are judged hardest there).
DEFAULT_VIEWS = (
    ViewSpec("front", 20.0, 25.0),
    ViewSpec("high", 120.0, 55.0),
    ViewSpec("grazing", -60.0, 5.0),
)


@dataclass(frozen=True)
class ValidateConfig:
    """Everything ``validate_build`` can be told; defaults are the documented safe choice."""

    # --- rendering
    size: int = 512  # image width = height in pixels (the brief asks >= 512)
    views: tuple[ViewSpec, ...] = DEFAULT_VIEWS  # >= 3, one of them grazing (elevation <= 12)
    shadow_resolution: int = 2048  # shadow map texels per side (render.py's default)
    pcf_kernel: int = 3  # PCF taps per side
    shadow_slope_bias: float = 2.0  # glPolygonOffset factor (scaled by the PCF radius in render.py)
    shadow_constant_bias: float = 2.0  # glPolygonOffset units
    shadow_normal_offset: float = 1.0  # normal offset in shadow texels (Holbert 2011)
    parallax_mode: str = "pom"  # offset | steep | pom: what an engine with the height map would run
    parallax_layers: int = 32  # ray-march layers of steep / POM
    # "chosen": effects from the asset's settings / material / scene (validator/selection.py);
    # "all": every effect the data supports (what habit would do; benchmarks/bench_validate.py
    # measures the difference).
    effect_selection: str = "chosen"
    # --- the reference
    cache_dir: str = ""  # "" = XDG cache (~/.cache/lopoly/validate); "none" = no cache
    # --- image metrics (per view)
    # FLIP mean over the asset's pixels (union of both silhouettes). Clean demo assets 0.012-0.082,
    # test library 0.009-0.044 (decimation, normal-map filtering at 512²); brick_wall's POM 0.17.
    flip_mean_max: float = 0.16
    # Silhouette IoU of candidate vs reference. Clean: 0.978-0.999 (decimation); flipped or
    # missing faces punch holes and drop it.
    silhouette_iou_min: float = 0.95
    nan_pixels_max: int = 0  # NaN / Inf pixels in any render
    # --- detectors (each threshold is the largest value that still passes unless named _min)
    # Tangent-space map decoded with the USD frames vs the object-space map and vs the hi-poly
    # normal at texel centres: a texel is wrong beyond this angle...
    normal_texel_bad_deg: float = 12.0
    # Bump mapping from the height map vs the normal map at interior texels with relief (either
    # normal > bump_relief_deg off the surface's): median angle and the fraction beyond
    # bump_bad_deg. Clean brick_wall: median 3.4 deg, 10 % > 25 deg (2-texel central differences
    # against point samples at the bevels); green channel flipped 10.4 deg / 30 %, uv v flipped
    # 11.1 deg / 33 %, height map scaled 2.5x 8.1 deg.
    bump_relief_deg: float = 5.0
    bump_median_deg: float = 6.0
    bump_bad_deg: float = 25.0
    bump_bad_fraction: float = 0.2
    # ... and the map fails when more than this fraction of the probed texels (area-uniform) is
    # wrong. Clean: <= 0.003 % (the probe finds the hi-poly as the baker does, at the baked texel
    # centres); green inverted 18-43 %, uvs flipped in v: most.
    normal_texel_bad_fraction: float = 0.03
    # Share of the green-sensitive probed texels (inverting green moves their normal by > 3 deg)
    # that fit the hi-poly / object map better decoded with green inverted. Clean: 0 (exact texels);
    # an inverted green channel: ~1; flipped handedness on a third of the charts: ~0.3.
    green_prefer_share_max: float = 0.05
    # Texels probed per asset (uniform over the mapped surface, at texel centres).
    probe_texels: int = 40000
    # Height map displacement vs the ray distance to the hi-poly at the probed texels: error
    # relative to the height range; fails beyond this median / 90th percentile. Clean: ~1e-5
    # (16-bit quantisation); scale x 2.5: ~0.5.
    height_rel_median_max: float = 0.05
    height_rel_p90_max: float = 0.15
    # Corner tangents vs the UV gradient of their triangle: wrong handedness (w) or a tangent
    # more than 90 degrees from dP/du, as a fraction of the mapped area. Clean: 0.
    tangent_bad_area_fraction: float = 0.01
    # Crease splits vs settings.crease_angle: edges within this margin of the angle are ignored.
    crease_margin_deg: float = 4.0
    # A face whose corner normals differ by more than this counts as split across an edge.
    crease_split_deg: float = 1.0
    # Fraction of the length of edges that should be hard but are smooth (missing splits) /
    # of all interior edges that are split but should be smooth (extra splits, faceting).
    # Clean: 0 / 0 (the pipeline applies exactly this rule); averaged or faceted normals: ~1.
    crease_missing_fraction: float = 0.02
    crease_extra_fraction: float = 0.02
    # Faces whose winding disagrees with their own corner normals / with the hi-poly surface
    # they sit on (fraction of the area). Clean demo: 0 / <= 0.01 % (decimation flips).
    winding_own_fraction: float = 0.002
    winding_hi_fraction: float = 0.01
    # UV seams (smooth edges whose two sides have different uvs): decoded normal from either
    # side, bilinear at the edge, must agree within this angle on this fraction of seam length.
    # Clean: <= 0.1 %; a chart with flipped handedness or NaN texels next to a seam: 5-15 %.
    seam_bad_deg: float = 15.0
    seam_bad_fraction: float = 0.05
    # Padding: texels next to a chart that no uv triangle touches (so the baker did not bake
    # them) but bilinear filtering reads must continue the chart (the dilation copies the
    # nearest baked texel), not hold background. Clean: <= 2.9 % (bracket: needle triangles the
    # grown-triangle coverage misses); padding removed: most of them.
    padding_bad_deg: float = 20.0  # decoded normal vs the closest of its baked 8-neighbours
    padding_bad_height: float = 0.2  # height difference, fraction of the height range
    padding_bad_fraction: float = 0.15
    # Silhouette holes: reference pixels (eroded by hole_erode_px) the candidate leaves empty,
    # enclosed by its coverage or deep inside the reference, as a fraction of them. Clean: < 0.5 %.
    hole_erode_px: int = 3
    hole_fraction: float = 0.01
    # Topology: lo-poly boundary length beyond the hi-poly's, over sqrt(surface area) (a hole of
    # 1 % of the side of a cube is 0.016), and new non-manifold / mis-wound edges.
    boundary_extra_max: float = 0.02
    non_manifold_extra_max: int = 0
    # Shading normals (debug view): pixels where candidate and reference see the same surface
    # (depths within normal_depth_rel diagonals) and the normals differ by > normal_bad_deg from
    # every reference normal within normal_shift_px pixels (sub-pixel relief such as brick_wall's
    # 5-texel bevels lands a pixel off in either render: 7.9 % of its pixels without the shift).
    # Clean: <= 0.5 %; averaged creases, sRGB-encoded maps: > 6 %.
    normal_depth_rel: float = 0.01
    normal_shift_px: int = 1
    normal_bad_deg: float = 35.0
    normal_bad_fraction: float = 0.06
    # Shadows vs Embree shadow rays from the reconstructed positions (against the candidate's own
    # geometry, which is what its shadow map holds): lit pixels in shadow (acne) and shadowed
    # pixels lit (peter-panning / light leaks), outside a band around the exact shadow edge.
    # Clean: <= 0.12 %; no bias: acne ~50 %; a 30-texel normal offset: leaks ~16 %.
    shadow_edge_band_px: int = 4
    shadow_min_cos: float = 0.2  # receivers facing the light less than this are not judged
    shadow_acne_fraction: float = 0.02
    shadow_leak_fraction: float = 0.05
    # Parallax, at the grazing view: the surface point the march ends at vs 4x the layers
    # (stair-stepping) and vs the lo-poly tessellated and really displaced by the height map
    # (swimming), distances in texels, 90th percentile. Clean tile: 0.02 / 1.8; steep with 4
    # layers: 7 / 9; brick_wall (POM marching across its 78 charts): 1.2 / 60.
    # Displaced lo-poly outline vs the hi-poly's (mean px from the reference boundary). Measured:
    # brick_wall carrier 1.20 / 1.39 / 0.78 px bare -> 0.13 / 0.06 / 0.11 displaced (front, high,
    # grazing), height map scaled 2.5x 0.61 / 0.29 / 0.58; test tile 0.41 / 0.54 / 0.23 bare ->
    # 0.27 / 0.21 / 0.17, scaled 0.40 / 0.62 / 0.39.
    displacement_fraction: float = 0.5
    displacement_floor_px: float = 0.35
    parallax_step_texels: float = 1.5
    parallax_swim_texels: float = 4.0
    parallax_max_triangles: int = 400000  # budget of the displaced reference mesh
    # Cube map: a texel step across a face edge vs the step just inside the faces. Clean vase:
    # 1.1 (level 0) .. 1.9 (16²); a face rotated 90 deg: > 3.
    cubemap_seam_ratio: float = 3.0
    # A face whose content fits its neighbours better in another orientation by this factor.
    cubemap_orientation_gain: float = 2.0
    # Sky / scene environments: per face, the median error against the configured sky gradient
    # above the horizon, as a fraction of the gradient's range (a face showing another direction).
    cubemap_sky_error_max: float = 0.15
    # Glossy mip levels of >= 8 texels: per face, |level mean - level 0 mean| / mean radiance.
    # Demo vase: 0.002 (32²) .. 0.02 (8²); a level from another map is off by tens of percent.
    cubemap_mip_mean_max: float = 0.08
    # Detectors switched off by name (e.g. "parallax"); the report lists them as skipped.
    disabled_detectors: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["views"] = [v.as_dict() for v in self.views]
        d["disabled_detectors"] = list(self.disabled_detectors)
        return d

    def effects_kwargs(self) -> dict:
        """Renderer Effects fields that come from the config (shadow biases, parallax march)."""
        return dict(shadow_resolution=self.shadow_resolution, pcf_kernel=self.pcf_kernel,
                    shadow_slope_bias=self.shadow_slope_bias, shadow_constant_bias=self.shadow_constant_bias,
                    shadow_normal_offset=self.shadow_normal_offset, parallax_layers=self.parallax_layers)


# Fields checked as (kind, lo, hi); kinds: int, float, str, choice, list-of-str.
_RANGES = {
    "size": (int, 64, 4096),
    "shadow_resolution": (int, 16, 8192),
    "pcf_kernel": ("choice", (1, 3, 5)),
    "shadow_slope_bias": (float, 0.0, 1000.0),
    "shadow_constant_bias": (float, 0.0, 1e6),
    "shadow_normal_offset": (float, 0.0, 1000.0),
    "parallax_mode": ("choice", ("offset", "steep", "pom")),
    "parallax_layers": (int, 1, 256),
    "cache_dir": (str,),
    "effect_selection": ("choice", ("chosen", "all")),
    "flip_mean_max": (float, 0.0, 1.0),
    "silhouette_iou_min": (float, 0.0, 1.0),
    "nan_pixels_max": (int, 0, 1 << 40),
    "normal_texel_bad_deg": (float, 0.0, 180.0),
    "bump_relief_deg": (float, 0.0, 90.0),
    "bump_median_deg": (float, 0.0, 180.0),
    "bump_bad_deg": (float, 0.0, 180.0),
    "bump_bad_fraction": (float, 0.0, 1.0),
    "normal_texel_bad_fraction": (float, 0.0, 1.0),
    "probe_texels": (int, 100, 10_000_000),
    "green_prefer_share_max": (float, 0.0, 1.0),
    "height_rel_median_max": (float, 0.0, 100.0),
    "height_rel_p90_max": (float, 0.0, 100.0),
    "tangent_bad_area_fraction": (float, 0.0, 1.0),
    "crease_margin_deg": (float, 0.0, 90.0),
    "crease_split_deg": (float, 0.0, 90.0),
    "crease_missing_fraction": (float, 0.0, 1.0),
    "crease_extra_fraction": (float, 0.0, 1.0),
    "winding_own_fraction": (float, 0.0, 1.0),
    "winding_hi_fraction": (float, 0.0, 1.0),
    "seam_bad_deg": (float, 0.0, 180.0),
    "seam_bad_fraction": (float, 0.0, 1.0),
    "padding_bad_deg": (float, 0.0, 180.0),
    "padding_bad_height": (float, 0.0, 100.0),
    "padding_bad_fraction": (float, 0.0, 1.0),
    "hole_erode_px": (int, 0, 64),
    "boundary_extra_max": (float, 0.0, 1e6),
    "non_manifold_extra_max": (int, 0, 1 << 40),
    "hole_fraction": (float, 0.0, 1.0),
    "normal_depth_rel": (float, 0.0, 10.0),
    "normal_bad_deg": (float, 0.0, 180.0),
    "normal_shift_px": (int, 0, 4),
    "normal_bad_fraction": (float, 0.0, 1.0),
    "shadow_edge_band_px": (int, 0, 64),
    "shadow_min_cos": (float, 0.0, 1.0),
    "shadow_acne_fraction": (float, 0.0, 1.0),
    "shadow_leak_fraction": (float, 0.0, 1.0),
    "parallax_step_texels": (float, 0.0, 1e6),
    "displacement_fraction": (float, 0.0, 10.0),
    "displacement_floor_px": (float, 0.0, 1e3),
    "parallax_swim_texels": (float, 0.0, 1e6),
    "parallax_max_triangles": (int, 1000, 50_000_000),
    "cubemap_seam_ratio": (float, 1.0, 1e6),
    "cubemap_orientation_gain": (float, 1.0, 1e6),
    "cubemap_sky_error_max": (float, 0.0, 1e6),
    "cubemap_mip_mean_max": (float, 0.0, 1e6),
}
MIN_VIEWS = 3
MAX_GRAZING_ELEVATION = 12.0  # a view at or below this elevation counts as grazing


def _check_value(where: str, value, spec):
    kind = spec[0]
    if kind == "choice":
        if isinstance(value, bool) or value not in spec[1]:
            raise ConfigError(f"{where} must be one of {', '.join(map(repr, spec[1]))}, got {value!r}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    check_number(where, value, kind=kind)  # a finite number (an integer for int); the range below
    lo, hi = spec[1], spec[2]
    if value < lo or value > hi:
        raise ConfigError(f"{where} must be in [{lo}, {hi}], got {value!r}")
    return kind(value)


def _check_views(where: str, value) -> tuple[ViewSpec, ...]:
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ConfigError(f"{where} must be an array of tables ([[{where}]])")
    views = []
    for i, t in enumerate(value):
        w = f"{where}[{i}]"
        for key in t:
            if key not in ("name", "azimuth", "elevation"):
                raise ConfigError(f"unknown key '{w}.{key}' (expected name, azimuth, elevation)")
        for key in ("name", "azimuth", "elevation"):
            if key not in t:
                raise ConfigError(f"{w} needs '{key}'")
        name = _check_value(f"{w}.name", t["name"], (str,))
        if not name or not name.replace("_", "").replace("-", "").isalnum():
            raise ConfigError(f"{w}.name must be letters, digits, '-' or '_', got {name!r}")
        views.append(ViewSpec(name, _check_value(f"{w}.azimuth", t["azimuth"], (float, -360.0, 360.0)),
                              _check_value(f"{w}.elevation", t["elevation"], (float, -89.0, 89.0))))
    check_views(tuple(views), where)
    return tuple(views)


def check_views(views: tuple[ViewSpec, ...], where: str = "views") -> None:
    """At least MIN_VIEWS views with distinct names, one of them grazing."""
    if len(views) < MIN_VIEWS:
        raise ConfigError(f"{where}: at least {MIN_VIEWS} views, got {len(views)}")
    names = [v.name for v in views]
    if len(set(names)) != len(names):
        raise ConfigError(f"{where}: view names must be distinct, got {names}")
    if not any(0.0 <= v.elevation <= MAX_GRAZING_ELEVATION for v in views):
        raise ConfigError(f"{where}: one view must be grazing (0 <= elevation <= {MAX_GRAZING_ELEVATION})")


def parse_validate_table(table, where: str = "validate", base: ValidateConfig | None = None) -> ValidateConfig:
    """A checked ValidateConfig from the contents of a ``[validate]`` table (a dict)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table")
    known = {f.name for f in fields(ValidateConfig)}
    out: dict = {}
    for key, value in table.items():
        w = f"{where}.{key}"
        if key not in known:
            raise ConfigError(f"unknown key '{w}' (expected one of {', '.join(sorted(known))})")
        if key == "views":
            out[key] = _check_views(w, value)
        elif key == "disabled_detectors":
            from .detectors import detector_names

            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"{w} must be a list of detector names")
            unknown = [v for v in value if v not in detector_names()]
            if unknown:
                raise ConfigError(f"{w}: unknown detector(s) {', '.join(unknown)} "
                                  f"(known: {', '.join(detector_names())})")
            out[key] = tuple(value)
        else:
            out[key] = _check_value(w, value, _RANGES[key])
    cfg = replace(base or ValidateConfig(), **out)
    if cfg.height_rel_p90_max < cfg.height_rel_median_max:
        raise ConfigError(f"{where}: height_rel_p90_max must be >= height_rel_median_max")
    return cfg


def load_validate_config(path: Path | str | None) -> ValidateConfig:
    """ValidateConfig from the ``[validate]`` table of a TOML file (defaults when None or absent)."""
    if path is None:
        return ValidateConfig()
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read validator config {path}: {exc.strerror}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path.name}: invalid TOML: {exc}") from None
    return parse_validate_table(doc.get("validate", {}), "validate")


def as_config(config) -> ValidateConfig:
    """Accept a ValidateConfig, a ``[validate]`` dict, a TOML path, or None (defaults)."""
    if config is None:
        return ValidateConfig()
    if isinstance(config, ValidateConfig):
        check_views(config.views)
        return config
    if isinstance(config, dict):
        return parse_validate_table(config.get("validate", config) if "validate" in config else config)
    if isinstance(config, (str, Path)):
        return load_validate_config(config)
    raise ConfigError(f"config must be a ValidateConfig, dict or TOML path, got {type(config).__name__}")


__all__ = ["ValidateConfig", "ViewSpec", "DEFAULT_VIEWS", "parse_validate_table", "load_validate_config",
           "as_config", "check_views"]
