"""assets.toml: project defaults plus per-asset overrides, checked strictly.

Layout::

    [defaults]                 # any AssetSettings field
    target_ratio = 0.1         # at most one target: target_triangles | target_ratio | max_error
    [defaults.material]        # any MaterialSettings field
    [assets.NAME]              # overrides for one asset; `file` names its input (default NAME.<ext>)
                               # `low_poly` names a lo-poly mesh to bake onto instead of decimating
    [assets.NAME.material]
    [scene]                    # the scene every asset is seen in (pipeline/scene.py: its structure)
    [assets.NAME.scene]        # per-asset scene overrides

Every key, its type, range, default and doc are in pipeline/schema.py (``ASSET``, ``MATERIAL``,
``SCENE`` ...); this module applies them. Unknown keys and bad values raise ConfigError naming the
key; nothing is ignored silently.
"""
from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path, PurePosixPath, PureWindowsPath

from . import presets
from .constants import SUPPORTED_SUFFIXES
from .errors import ConfigError
from .scene import SceneSettings, check_scene_table, merge_scene, resolve_scenes
from .schema import ASSET, MATERIAL, TARGET_KEYS, unknown_key

ASSET_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")
KNOWN_MAPS = ASSET["maps"].choices
KNOWN_EFFECTS = ASSET["effects"].choices


@dataclass(frozen=True)
class MaterialSettings:
    """Phong parameters the asset is seen with (exported to USD, used by the validator): one field
    per key of schema.MATERIAL, which documents them."""

    diffuse: tuple[float, float, float] = MATERIAL["diffuse"].default
    specular: tuple[float, float, float] = MATERIAL["specular"].default
    shininess: float = MATERIAL["shininess"].default
    reflectivity: float = MATERIAL["reflectivity"].default


@dataclass(frozen=True)
class AssetSettings:
    """Effective settings of one asset after defaults and overrides are merged: one field per key
    of schema.ASSET, which documents them. The target keys are None until merge() fills in the
    one in effect (target_triangles at its schema default when none is given)."""

    file: str = ASSET["file"].default
    low_poly: str = ASSET["low_poly"].default
    target_triangles: int | None = None
    target_ratio: float | None = None
    max_error: float | None = None
    crease_angle: float = ASSET["crease_angle"].default
    map_resolution: int = ASSET["map_resolution"].default
    uv_padding: int = ASSET["uv_padding"].default
    up_axis: str = ASSET["up_axis"].default
    meters_per_unit: float = ASSET["meters_per_unit"].default
    maps: tuple[str, ...] = ASSET["maps"].default
    effects: tuple[str, ...] = ASSET["effects"].default
    bake_mode: str = ASSET["bake_mode"].default
    samples_per_texel: int = ASSET["samples_per_texel"].default
    cage_distance: float = ASSET["cage_distance"].default
    ao_rays: int = ASSET["ao_rays"].default
    ao_distance: float = ASSET["ao_distance"].default
    ao_origin: str = ASSET["ao_origin"].default
    max_input_triangles: int = ASSET["max_input_triangles"].default
    unwrap_low_poly: bool = ASSET["unwrap_low_poly"].default
    keep_low_poly_normals: bool = ASSET["keep_low_poly_normals"].default
    gltf: bool = ASSET["gltf"].default
    lods: tuple[float, ...] = ASSET["lods"].default
    usd_payload: bool = ASSET["usd_payload"].default
    preset: str | None = ASSET["preset"].default
    material: MaterialSettings = field(default_factory=MaterialSettings)
    scene: SceneSettings = field(default_factory=SceneSettings)

    def target_kind(self) -> str:
        for key in TARGET_KEYS:
            if getattr(self, key) is not None:
                return key
        return "target_triangles"

    def as_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("material", "scene")}
        d["maps"], d["effects"], d["lods"] = list(self.maps), list(self.effects), list(self.lods)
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


# ------------------------------------------------------------ table checks
def _check_material(where: str, table) -> dict:
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table")
    out = {}
    for key, value in table.items():
        w = f"{where}.{key}"
        if key not in MATERIAL:
            raise unknown_key(w, MATERIAL)
        out[key] = MATERIAL[key].check(w, value)
    return out


def _check_settings(where: str, table) -> tuple[dict, dict]:
    """Check one [defaults] or [assets.NAME] table; return (settings, material) overrides."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table")
    out, material = {}, {}
    for key, value in table.items():
        w = f"{where}.{key}"
        if key not in ASSET:
            raise unknown_key(w, ASSET)
        if key == "material":
            material = _check_material(w, value)
        elif key == "scene":
            if where == "defaults":
                raise ConfigError("defaults.scene is not allowed: put project scene defaults in [scene]")
            out[key] = check_scene_table(w, value)
        else:
            if where == "defaults" and key == "low_poly":
                raise ConfigError("defaults.low_poly is not allowed: name lo-poly meshes per asset")
            out[key] = ASSET[key].check(w, value)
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
        merged = replace(merged, target_triangles=ASSET["target_triangles"].default)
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
    over, _ = _check_settings(f"preset '{name}'", presets.preset(name))
    scene = presets.scene_preset(name)
    if scene:
        over["scene"] = check_scene_table(f"preset '{name}' scene", scene)
    return merge(base, {**over, "preset": name}, {})


def check_presets(check_validate_table=None) -> None:
    """Every preset value (pipeline/presets.py) passes the checks a hand-written assets.toml /
    [scene] / [validate] table gets; raises ConfigError naming the preset and key.

    The ``[validate]`` tables are checked by ``check_validate_table(table, where)`` when given (the
    validator's parser, which the pipeline does not import: ``lopoly.presets.check_presets``
    passes it).
    """
    for table in (presets.PRESETS, presets.SCENE_PRESETS, presets.VALIDATOR_PRESETS):
        if tuple(table) != presets.PRESET_NAMES:
            raise ConfigError(f"presets must be exactly {presets.PRESET_NAMES}, got {tuple(table)}")
    for name in presets.PRESET_NAMES:
        _check_settings(f"preset.{name}", dict(presets.PRESETS[name]))
        check_scene_table(f"preset.{name}.scene", dict(presets.SCENE_PRESETS[name]))
        if check_validate_table is not None:
            check_validate_table(dict(presets.VALIDATOR_PRESETS[name]), f"preset.{name}.validate")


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


def derive_asset_name(stem: str, taken: set[str]) -> str:
    """A safe asset name for an input file whose stem is none (check_asset_name): an ASCII
    identifier (accents dropped by NFKD, every other run of characters outside [A-Za-z0-9_] one
    "_", none at the ends, "asset" if nothing is left, "_" before a leading digit), with "_2",
    "_3"... appended while it is in ``taken``. Deterministic for the same stem and ``taken``."""
    import unicodedata

    ascii_stem = unicodedata.normalize("NFKD", stem).encode("ascii", "ignore").decode("ascii")
    base = re.sub(r"[^A-Za-z0-9_]+", "_", ascii_stem).strip("_")[:120] or "asset"
    if base[0].isdigit():
        base = f"_{base}"
    name, n = base, 1
    while name in taken:
        n += 1
        name = f"{base}_{n}"
    return name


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
    stems = {f.stem for f in files}
    for f in files:
        name = claimed.get(f.resolve(), f.stem)
        if name in failed:
            if failed[name].input_path.name == f"{name}.*":
                failed[name] = replace(failed[name], input_path=f)
            continue
        if not ASSET_NAME_RE.match(name) or name in (".", ".."):  # any file name builds, under a safe name
            name = derive_asset_name(name, stems | set(jobs) | set(failed))
            stems.add(name)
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
