"""assets.toml: project defaults plus per-asset overrides, checked strictly.

Layout::

    [defaults]                 # any AssetSettings field
    target_triangles = 5000    # exactly one target: target_triangles | target_ratio | max_error
    [defaults.material]        # any MaterialSettings field
    [assets.NAME]              # overrides for one asset; `file` names its input (default NAME.<ext>)
                               # `low_poly` names a lo-poly mesh to bake onto instead of decimating
    [assets.NAME.material]
    [scene]                    # the scene every asset is seen in (pipeline/scene.py documents it)
    [assets.NAME.scene]        # per-asset scene overrides

Unknown keys and bad values raise ConfigError naming the key; nothing is ignored silently.
"""
from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path, PurePosixPath, PureWindowsPath

from . import constants as C
from .checks import check_number
from .errors import ConfigError
from .mesh import SUPPORTED_SUFFIXES
from .scene import SceneSettings, check_scene_table, merge_scene, resolve_scenes

ASSET_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")
KNOWN_MAPS = ("normal_tangent", "normal_object", "height")
KNOWN_EFFECTS = ("normal_map", "shadows", "parallax", "reflection")
TARGET_KEYS = ("target_triangles", "target_ratio", "max_error")


@dataclass(frozen=True)
class MaterialSettings:
    """Phong parameters the asset is seen with (exported to USD, used by the validator)."""

    diffuse: tuple[float, float, float] = (0.7, 0.7, 0.7)  # linear RGB albedo
    specular: tuple[float, float, float] = (0.04, 0.04, 0.04)  # linear RGB specular colour
    shininess: float = 32.0  # Phong exponent
    reflectivity: float = 0.0  # 0 = matte, 1 = mirror; > 0 asks for an environment map


@dataclass(frozen=True)
class AssetSettings:
    """Effective settings of one asset after defaults and overrides are merged."""

    file: str = ""  # input file, relative to the input folder
    # A lo-poly mesh made by hand (relative to the input folder) to bake onto instead of decimating
    # the input: a parallax carrier, a game-ready retopology. Same units and up axis as `file`.
    low_poly: str = ""
    target_triangles: int | None = None  # absolute lo-poly triangle budget
    target_ratio: float | None = None  # budget as a fraction of the input triangles
    max_error: float | None = None  # max symmetric Hausdorff distance, fraction of bbox diagonal
    crease_angle: float = C.DEFAULT_CREASE_ANGLE_DEG  # degrees; sharper dihedral angles are hard edges
    map_resolution: int = C.DEFAULT_MAP_RESOLUTION  # texels per side of every baked map
    uv_padding: int = C.DEFAULT_UV_PADDING_TEXELS  # texels between UV charts at map_resolution
    up_axis: str = "Y"  # the input's up axis ("Y" or "Z"); output is always Y up
    meters_per_unit: float = C.DEFAULT_METERS_PER_UNIT  # USD metersPerUnit
    maps: tuple[str, ...] = ("normal_tangent", "normal_object")  # maps to bake
    effects: tuple[str, ...] = ("normal_map",)  # effects the asset's scene/material needs
    bake_mode: str = "ray"  # "ray" (cage rays, closest-point fallback) or "closest"
    samples_per_texel: int = 1  # 1, 4 or 16 (anti-aliasing)
    cage_distance: float = 0.02  # ray start offset along the lo normal, fraction of bbox diagonal
    max_input_triangles: int = C.MAX_INPUT_TRIANGLES  # larger inputs are refused before they are loaded
    preset: str | None = None  # "draft" | "default" | "final" (pipeline/presets.py), applied under the asset's own keys
    material: MaterialSettings = field(default_factory=MaterialSettings)
    scene: SceneSettings = field(default_factory=SceneSettings)  # lights, ground, environment, probe

    def target_kind(self) -> str:
        for key in TARGET_KEYS:
            if getattr(self, key) is not None:
                return key
        return "target_triangles"

    def as_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("material", "scene")}
        d["maps"], d["effects"] = list(self.maps), list(self.effects)
        d["material"] = {f.name: getattr(self.material, f.name) for f in fields(self.material)}
        d["material"]["diffuse"] = list(self.material.diffuse)
        d["material"]["specular"] = list(self.material.specular)
        d["scene"] = self.scene.as_dict()
        return d


@dataclass(frozen=True)
class AssetJob:
    """One asset to build: its name, input path and effective settings."""

    name: str
    input_path: Path
    settings: AssetSettings
    # Why this asset cannot be built (a `file` that leaves the input folder, an input file name
    # that is no safe asset name, two input files for one name): the build fails it at stage
    # "config" without reading anything; the other assets still build.
    error: str | None = None

    def low_poly_path(self) -> Path | None:
        """The hand-made lo-poly mesh (settings.low_poly beside the input), or None to decimate."""
        return self.input_path.parent / self.settings.low_poly if self.settings.low_poly else None


# ------------------------------------------------------------ value checks
def _number(where: str, value, kind=float, lo=None, hi=None, lo_open=False):
    return check_number(where, value, lo, hi, lo_open, kind)


def _rgb(where: str, value) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ConfigError(f"{where} must be a list of 3 numbers, got {value!r}")
    return tuple(_number(f"{where}[{i}]", v, float, 0.0, 1.0) for i, v in enumerate(value))


def _choice_list(where: str, value, allowed) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where} must be a list of strings, got {value!r}")
    for v in value:
        if v not in allowed:
            raise ConfigError(f"{where}: unknown entry '{v}' (expected any of {', '.join(allowed)})")
    return tuple(dict.fromkeys(value))


def _check_material(where: str, table) -> dict:
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table")
    known = {f.name for f in fields(MaterialSettings)}
    out = {}
    for key, value in table.items():
        w = f"{where}.{key}"
        if key not in known:
            raise ConfigError(f"unknown key '{w}' (expected one of {', '.join(sorted(known))})")
        if key in ("diffuse", "specular"):
            out[key] = _rgb(w, value)
        elif key == "shininess":
            out[key] = _number(w, value, float, 0.0, 1e5, lo_open=True)
        elif key == "reflectivity":
            out[key] = _number(w, value, float, 0.0, 1.0)
    return out


def _check_settings(where: str, table) -> tuple[dict, dict]:
    """Check one [defaults] or [assets.NAME] table; return (settings, material) overrides."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table")
    known = {f.name for f in fields(AssetSettings)}
    out, material = {}, {}
    for key, value in table.items():
        w = f"{where}.{key}"
        if key not in known:
            raise ConfigError(f"unknown key '{w}' (expected one of {', '.join(sorted(known))})")
        if key == "material":
            material = _check_material(w, value)
        elif key == "scene":
            if where == "defaults":
                raise ConfigError("defaults.scene is not allowed: put project scene defaults in [scene]")
            out[key] = check_scene_table(w, value)
        elif key in ("file", "low_poly"):
            if where == "defaults" and key == "low_poly":
                raise ConfigError("defaults.low_poly is not allowed: name lo-poly meshes per asset")
            if not isinstance(value, str) or not value:
                raise ConfigError(f"{w} must be a non-empty string")
            out[key] = value
        elif key == "target_triangles":
            out[key] = _number(w, value, int, 4, 10_000_000)
        elif key == "target_ratio":
            out[key] = _number(w, value, float, 0.0, 1.0, lo_open=True)
        elif key == "max_error":
            out[key] = _number(w, value, float, 0.0, 0.5, lo_open=True)
        elif key == "crease_angle":
            out[key] = _number(w, value, float, 0.0, 180.0)
        elif key == "map_resolution":
            out[key] = _number(w, value, int, 16, 16384)
            if out[key] & (out[key] - 1):
                raise ConfigError(f"{w} must be a power of two, got {value}")
        elif key == "uv_padding":
            out[key] = _number(w, value, int, 0, 64)
        elif key == "up_axis":
            if value not in ("Y", "Z"):
                raise ConfigError(f"{w} must be \"Y\" or \"Z\", got {value!r}")
            out[key] = value
        elif key == "meters_per_unit":
            out[key] = _number(w, value, float, 0.0, 1e6, lo_open=True)
        elif key == "maps":
            out[key] = _choice_list(w, value, KNOWN_MAPS)
        elif key == "effects":
            out[key] = _choice_list(w, value, KNOWN_EFFECTS)
        elif key == "bake_mode":
            if value not in ("ray", "closest"):
                raise ConfigError(f"{w} must be \"ray\" or \"closest\", got {value!r}")
            out[key] = value
        elif key == "samples_per_texel":
            if value not in (1, 4, 16) or isinstance(value, bool):
                raise ConfigError(f"{w} must be 1, 4 or 16, got {value!r}")
            out[key] = value
        elif key == "cage_distance":
            out[key] = _number(w, value, float, 0.0, 1.0, lo_open=True)
        elif key == "preset":
            from .presets import PRESET_NAMES

            if value not in PRESET_NAMES:
                raise ConfigError(f"{w} must be one of {', '.join(PRESET_NAMES)}, got {value!r}")
            out[key] = value
        elif key == "max_input_triangles":
            out[key] = _number(w, value, int, 1, 100_000_000)
    targets = [k for k in TARGET_KEYS if k in out]
    if len(targets) > 1:
        raise ConfigError(f"{where}: give only one of {', '.join(TARGET_KEYS)} (got {', '.join(targets)})")
    return out, material


def merge(base: AssetSettings, overrides: dict, material: dict) -> AssetSettings:
    """Apply overrides; a target key in the overrides replaces the base's target."""
    if any(k in overrides for k in TARGET_KEYS):
        base = replace(base, **{k: None for k in TARGET_KEYS})
    if "scene" in overrides:
        overrides = {**overrides, "scene": merge_scene(base.scene, overrides["scene"])}
    merged = replace(base, **overrides, material=replace(base.material, **material))
    if merged.target_kind() == "target_triangles" and merged.target_triangles is None:
        merged = replace(merged, target_triangles=C.DEFAULT_TARGET_TRIANGLES)
    if "parallax" in merged.effects and "height" not in merged.maps:
        raise ConfigError("effect 'parallax' needs the 'height' map in maps")
    if "normal_map" in merged.effects and "normal_tangent" not in merged.maps:
        raise ConfigError("effect 'normal_map' needs the 'normal_tangent' map in maps")
    return merged


@dataclass(frozen=True)
class ProjectConfig:
    defaults: AssetSettings
    assets: dict[str, AssetSettings]  # only the assets named in the file
    # Assets whose `file` leaves the input folder: NAME -> message. They fail alone (discover_jobs
    # gives their jobs this error); a bad value anywhere in the file refuses the whole run.
    errors: dict[str, str] = field(default_factory=dict)


def with_preset(base: AssetSettings, name: str | None) -> AssetSettings:
    """``base`` with preset ``name`` applied (None: unchanged).

    Layering: built-in defaults < [defaults] and [scene] < preset < [assets.NAME]; the
    preset's values go through the same checks as a hand-written table.
    """
    if name is None:
        return base
    from .presets import preset, scene_preset

    over, _ = _check_settings(f"preset '{name}'", preset(name))
    scene = scene_preset(name)
    if scene:
        over["scene"] = check_scene_table(f"preset '{name}' scene", scene)
    return merge(base, {**over, "preset": name}, {})


def parse_config(text: str, source: str = "assets.toml") -> ProjectConfig:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: invalid TOML: {exc}") from None
    for key in doc:
        if key not in ("defaults", "assets", "scene"):
            raise ConfigError(f"{source}: unknown top-level key '{key}' (expected 'defaults', 'assets', 'scene')")
    d_over, d_mat = _check_settings("defaults", doc.get("defaults", {}))
    if "file" in d_over:
        raise ConfigError("defaults.file is not allowed: name files per asset")
    if "scene" in doc:
        d_over["scene"] = check_scene_table("scene", doc["scene"])
    plain_defaults = merge(AssetSettings(), d_over, d_mat)
    defaults = with_preset(plain_defaults, plain_defaults.preset)
    assets = {}
    table = doc.get("assets", {})
    if not isinstance(table, dict):
        raise ConfigError("assets must be a table of [assets.NAME] tables")
    errors = {}
    for name, sub in table.items():
        check_asset_name(name)
        over, mat = _check_settings(f"assets.{name}", sub)
        try:
            assets[name] = merge(with_preset(plain_defaults, over.get("preset", plain_defaults.preset)), over, mat)
        except ConfigError as exc:
            raise ConfigError(f"assets.{name}: {exc.cause}") from None
        # A file outside the input folder is, like a missing one, that asset's failure (reported
        # by discover_jobs and the build); it is never read, and the other assets still build.
        for key in ("file", "low_poly"):
            problem = file_escapes(getattr(assets[name], key))
            if problem:
                errors[name] = f"assets.{name}.{key} = {getattr(assets[name], key)!r} {problem}"
                del assets[name]
                break
    return ProjectConfig(defaults, assets, errors)


def load_config(path: Path | None) -> ProjectConfig:
    if path is None:
        return ProjectConfig(merge(AssetSettings(), {}, {}), {})
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read config {path}: {exc.strerror}") from None
    return parse_config(text, path.name)


def file_escapes(file: str) -> str | None:
    """Why a configured ``file`` would read outside the input folder (absolute, or a '..' part), else None."""
    if not file:
        return None
    posix = PurePosixPath(file.replace("\\", "/"))
    if posix.is_absolute() or PureWindowsPath(file).drive:
        return "is an absolute path: files are named relative to the input folder"
    if ".." in posix.parts:
        return "leaves the input folder ('..')"
    return None


def check_asset_name(name: str) -> str:
    """Asset names become folder names under OUT: refuse anything that could escape it."""
    if not ASSET_NAME_RE.match(name) or name in (".", ".."):
        raise ConfigError(f"asset name {name!r} is not a safe folder name (letters, digits, _ . - only)")
    return name


def discover_jobs(input_path: Path, config: ProjectConfig, only: list[str] | None = None) -> list[AssetJob]:
    """Every mesh file in the input folder (or the one input file) plus every asset named in the config."""
    input_path = Path(input_path)
    jobs: dict[str, AssetJob] = {}
    if input_path.is_file():
        root, files = input_path.parent, [input_path]
    elif input_path.is_dir():
        root = input_path
        files = sorted(p for p in input_path.iterdir() if p.suffix.lower() in SUPPORTED_SUFFIXES)
    else:
        raise ConfigError(f"input {input_path} does not exist")
    claimed = {}
    low_polys = set()  # lo-poly meshes named by assets are their inputs, not assets of their own
    for name, settings in config.assets.items():
        if settings.file:
            claimed[(root / settings.file).resolve()] = name
        if settings.low_poly:
            low_polys.add((root / settings.low_poly).resolve())
    files = [f for f in files if f.resolve() not in low_polys or f.resolve() in claimed]
    # A problem confined to one asset becomes that asset's error (it fails at stage "config",
    # reading nothing); the others still build. Its input_path is never opened.
    failed: dict[str, AssetJob] = {
        name: AssetJob(name, root / f"{name}.*", config.defaults, error=msg) for name, msg in config.errors.items()}
    for f in files:
        name = claimed.get(f.resolve(), f.stem)
        if name in failed:
            if failed[name].input_path.name == f"{name}.*":
                failed[name] = replace(failed[name], input_path=f)
            continue
        try:
            check_asset_name(name)
        except ConfigError as exc:
            failed[name] = AssetJob(name, f, config.defaults, error=f"input file {f.name!r}: {exc.cause}")
            continue
        if name in jobs:  # rock.obj and rock.ply: neither may win silently
            failed[name] = AssetJob(name, f, config.defaults, error=(
                f"two input files for one asset: {jobs.pop(name).input_path.name}, {f.name} "
                f"(give one a name with [assets.OTHER] file = ...)"))
            continue
        settings = config.assets.get(name, config.defaults)
        jobs[name] = AssetJob(name, f, replace(settings, file=f.name))
    if input_path.is_dir():
        for name, settings in config.assets.items():
            if name not in jobs and name not in failed:  # named in config but its file is missing: the build reports it per asset
                jobs[name] = AssetJob(name, root / (settings.file or f"{name}.*"), settings)
    jobs.update(failed)
    # Latlong paths and the library a "scene" environment shows, from the whole library.
    jobs = {j.name: j for j in resolve_scenes([jobs[n] for n in sorted(jobs)], root)}
    if only:
        unknown = [n for n in only if n not in jobs]
        if unknown:
            raise ConfigError(f"--only names unknown assets: {', '.join(unknown)} (known: {', '.join(sorted(jobs))})")
        jobs = {n: j for n, j in jobs.items() if n in only}
    return [jobs[n] for n in sorted(jobs)]
