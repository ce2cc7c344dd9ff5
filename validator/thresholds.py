"""Validator settings and thresholds: one frozen dataclass, a strict ``[validate]`` TOML table.

ValidateConfig holds the rendering settings and nests each detector's thresholds (the frozen
dataclass beside the detector in validator/detectors/, with the reason for each default): every
number the judge compares against is in one of them. A ``[validate]`` table (in any TOML file;
other top-level tables belong to other tools and are ignored) overrides fields by name, flat (a
detector's keys carry no prefix); unknown keys, wrong types and out-of-range values raise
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
from dataclasses import dataclass, fields, is_dataclass, replace
from functools import cache
from pathlib import Path
from types import MappingProxyType

from pipeline.errors import ConfigError
from pipeline.schema import Setting, unknown_key

from .detectors import detector_names
from .detectors.base import table_key
from .detectors.colour import BaseColorTexelsThresholds, OcclusionTexelsThresholds, RenderedBaseColorThresholds
from .detectors.cubemap import CubemapThresholds
from .detectors.files import UsdContractThresholds
from .detectors.geometry import (CreaseSplitsThresholds, FaceWindingThresholds, PlacementThresholds,
                                 TangentFramesThresholds, TopologyThresholds)
from .detectors.renders import (DisplacementThresholds, ImageMetricsThresholds, ParallaxThresholds,
                                ShadingNormalsThresholds, ShadowsThresholds, SilhouetteThresholds)
from .detectors.gltf import GltfExportThresholds
from .detectors.lods import LodChainThresholds
from .detectors.stage import StageContractThresholds
from .detectors.texels import (BumpVsNormalMapThresholds, HeightMapThresholds, NormalMapTexelsThresholds,
                               PaddingThresholds, UVSeamsThresholds)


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
    """Everything ``validate_build`` can be told; defaults are the documented safe choice.

    The rendering and probe settings are fields here; each detector's thresholds are the frozen
    dataclass beside it in validator/detectors/, nested under the detector's name
    (``config.shading_normals.normal_bad_deg``). The ``[validate]`` table is flat: its keys are the
    ``table_key`` fields of both, by field name (``flat_keys``)."""

    # --- rendering
    size: int = table_key(512, int, 64, 4096)  # image width = height in pixels (the brief asks >= 512)
    views: tuple[ViewSpec, ...] = DEFAULT_VIEWS  # >= 3, one of them grazing (elevation <= 12)
    shadow_resolution: int = table_key(2048, int, 16, 8192)  # shadow map texels per side (render.py's default)
    pcf_kernel: int = table_key(3, "choice", (1, 3, 5))  # PCF taps per side
    # glPolygonOffset factor (scaled by the PCF radius in render.py)
    shadow_slope_bias: float = table_key(2.0, float, 0.0, 1000.0)
    shadow_constant_bias: float = table_key(2.0, float, 0.0, 1e6)  # glPolygonOffset units
    shadow_normal_offset: float = table_key(1.0, float, 0.0, 1000.0)  # normal offset in shadow texels (Holbert 2011)
    # offset | steep | pom: what an engine with the height map would run
    parallax_mode: str = table_key("pom", "choice", ("offset", "steep", "pom"))
    parallax_layers: int = table_key(32, int, 1, 256)  # ray-march layers of steep / POM
    # "chosen": effects from the asset's settings / material / scene (validator/selection.py);
    # "all": every effect the data supports (what habit would do; benchmarks/bench_validate.py
    # measures the difference).
    effect_selection: str = table_key("chosen", "choice", ("chosen", "all"))
    # --- the reference
    cache_dir: str = table_key("", str)  # "" = XDG cache (~/.cache/lopoly/validate); "none" = no cache
    # --- what the detectors share
    # Texels probed per asset (uniform over the mapped surface, at texel centres): normal_map_texels,
    # height_map, bump_vs_normal_map.
    probe_texels: int = table_key(40000, int, 100, 10_000_000)
    # Budget of the displaced reference mesh (parallax, displacement).
    parallax_max_triangles: int = table_key(400000, int, 1000, 50_000_000)
    # A view in which the asset's narrowest projected extent covers fewer pixels than this does not
    # judge silhouettes or FLIP (the report says "too coarse to judge"): a 100 x 0.02 cable framed by
    # its bounding sphere is about a pixel wide, its outline decided by rasterisation alone.
    min_resolved_px: float = table_key(8.0, float, 0.0, 4096.0)
    # Such a view is replaced by up to this many tiles along the asset's longest principal axis,
    # each framed on its own part (views "<view>_tile<i>"), when that many resolve the asset;
    # an asset that needs more (a cable hundreds of times longer than thick) stays too coarse.
    max_view_tiles: int = table_key(6, int, 0, 64)
    # Detectors switched off by name (e.g. "parallax"); the report lists them as skipped.
    disabled_detectors: tuple[str, ...] = ()
    # --- each detector's thresholds (validator/detectors/), by detector name
    usd_contract: UsdContractThresholds = UsdContractThresholds()
    stage_contract: StageContractThresholds = StageContractThresholds()
    gltf_export: GltfExportThresholds = GltfExportThresholds()
    lod_chain: LodChainThresholds = LodChainThresholds()
    normal_map_texels: NormalMapTexelsThresholds = NormalMapTexelsThresholds()
    height_map: HeightMapThresholds = HeightMapThresholds()
    bump_vs_normal_map: BumpVsNormalMapThresholds = BumpVsNormalMapThresholds()
    padding: PaddingThresholds = PaddingThresholds()
    uv_seams: UVSeamsThresholds = UVSeamsThresholds()
    base_color_texels: BaseColorTexelsThresholds = BaseColorTexelsThresholds()
    occlusion_texels: OcclusionTexelsThresholds = OcclusionTexelsThresholds()
    rendered_base_color: RenderedBaseColorThresholds = RenderedBaseColorThresholds()
    cubemap: CubemapThresholds = CubemapThresholds()
    tangent_frames: TangentFramesThresholds = TangentFramesThresholds()
    crease_splits: CreaseSplitsThresholds = CreaseSplitsThresholds()
    topology: TopologyThresholds = TopologyThresholds()
    face_winding: FaceWindingThresholds = FaceWindingThresholds()
    placement: PlacementThresholds = PlacementThresholds()
    image_metrics: ImageMetricsThresholds = ImageMetricsThresholds()
    silhouette: SilhouetteThresholds = SilhouetteThresholds()
    shading_normals: ShadingNormalsThresholds = ShadingNormalsThresholds()
    shadows: ShadowsThresholds = ShadowsThresholds()
    parallax: ParallaxThresholds = ParallaxThresholds()
    displacement: DisplacementThresholds = DisplacementThresholds()

    def value(self, key: str):
        """The value of ``[validate]`` key ``key`` (flat_keys)."""
        group = flat_keys()[key][0]
        return getattr(getattr(self, group) if group else self, key)

    def with_keys(self, **values) -> ValidateConfig:
        """A copy with ``[validate]`` keys (flat_keys) replaced; values are not checked here
        (parse_validate_table checks them)."""
        keys = flat_keys()
        top, nested = {}, {}
        for key, v in values.items():
            group = keys[key][0]
            if group:
                nested.setdefault(group, {})[key] = v
            else:
                top[key] = v
        for group, vals in nested.items():
            top[group] = replace(getattr(self, group), **vals)
        return replace(self, **top)

    def as_dict(self) -> dict:
        """Every ``[validate]`` key and its value (flat, as the table writes them)."""
        d = {key: self.value(key) for key in flat_keys()}
        d["views"] = [v.as_dict() for v in self.views]
        d["disabled_detectors"] = list(self.disabled_detectors)
        return d

    def effects_kwargs(self) -> dict:
        """Renderer Effects fields that come from the config (shadow biases, parallax march)."""
        return dict(shadow_resolution=self.shadow_resolution, pcf_kernel=self.pcf_kernel,
                    shadow_slope_bias=self.shadow_slope_bias, shadow_constant_bias=self.shadow_constant_bias,
                    shadow_normal_offset=self.shadow_normal_offset, parallax_layers=self.parallax_layers)


_SPECIAL_KEYS = ("views", "disabled_detectors")  # checked by _check_views / the detector names


@cache
def flat_keys() -> MappingProxyType[str, tuple[str | None, Setting | None]]:
    """Every ``[validate]`` key: (the ValidateConfig field of the thresholds holding it, None for
    ValidateConfig's own; its Setting (table_key), None for views / disabled_detectors)."""
    out: dict = {}

    def add(key, group, setting):
        if key in out:
            raise AssertionError(f"[validate] key {key!r} is declared twice")
        out[key] = (group, setting if setting is None else replace(setting, name=key))

    for f in fields(ValidateConfig):
        if f.name in _SPECIAL_KEYS:
            add(f.name, None, None)
        elif "setting" in f.metadata:
            add(f.name, None, f.metadata["setting"])
        elif is_dataclass(f.default):
            for g in fields(f.default):
                if "setting" in g.metadata:
                    add(g.name, f.name, g.metadata["setting"])
    return MappingProxyType(out)


MIN_VIEWS = 3
MAX_GRAZING_ELEVATION = 12.0  # a view at or below this elevation counts as grazing


# The keys of one [[validate.views]] table
VIEW_KEYS = MappingProxyType({
    "name": Setting("name", "str", doc="letters, digits, '-' or '_'"),
    "azimuth": Setting("azimuth", "float", doc="degrees around +Y, 0 = from +Z", lo=-360.0, hi=360.0, interval=True),
    "elevation": Setting("elevation", "float", doc="degrees above the ground plane", lo=-89.0, hi=89.0,
                         interval=True),
})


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
        name = VIEW_KEYS["name"].check(f"{w}.name", t["name"])
        if not name or not name.replace("_", "").replace("-", "").isalnum():
            raise ConfigError(f"{w}.name must be letters, digits, '-' or '_', got {name!r}")
        views.append(ViewSpec(name, VIEW_KEYS["azimuth"].check(f"{w}.azimuth", t["azimuth"]),
                              VIEW_KEYS["elevation"].check(f"{w}.elevation", t["elevation"])))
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
    keys = flat_keys()
    known = set(keys)
    out: dict = {}
    for key, value in table.items():
        w = f"{where}.{key}"
        if key not in known:
            raise unknown_key(w, known)
        if key == "views":
            out[key] = _check_views(w, value)
        elif key == "disabled_detectors":
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"{w} must be a list of detector names")
            unknown = [v for v in value if v not in detector_names()]
            if unknown:
                raise ConfigError(f"{w}: unknown detector(s) {', '.join(unknown)} "
                                  f"(known: {', '.join(detector_names())})")
            out[key] = tuple(value)
        else:
            out[key] = keys[key][1].check(w, value)
    cfg = (base or ValidateConfig()).with_keys(**out)
    if cfg.height_map.height_rel_p90_max < cfg.height_map.height_rel_median_max:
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
           "as_config", "check_views", "flat_keys"]
