"""The scene an asset is seen in: lights, ground plane, environment, reflection probe.

``assets.toml`` layout (project defaults in ``[scene]``, per-asset overrides in
``[assets.NAME.scene]`` with the same keys; ``[defaults.scene]`` is refused so there is
one place for project defaults)::

    [scene]                         # probe, cubemap_resolution, reflections
    [[scene.lights]]                # 0..4 lights; an override's list replaces the whole list
    [scene.ground]                  # merged key by key over the project's ground
    [scene.environment]             # merged key by key, unless it changes `type` (then it starts
                                    # from the defaults of the new type)

Every key's type, range, default and doc are in pipeline/schema.py (``SCENE``, ``LIGHT``,
``GROUND``, ``ENVIRONMENT``; the README's key table is rendered from them); this module checks
the structure they form and the rules that join keys: a directional light has a direction and
no position, a point light a position; ``file`` only for a ``latlong`` environment (which needs
one), ``assets`` and ``layout_gap`` only for ``scene``, the sky colours not for ``latlong``.
A light's intensity is, for a directional light, the radiance scale at n.l = 1 (the validator's
Light.color * intensity); for a point light the same at 1 object unit, falling off as 1 / d^2.

The sky gradient (``sky`` and the background of ``scene``) is linear in sin(elevation):
``horizon + (zenith - horizon) * y`` for y >= 0 and ``horizon + (ground - horizon) * -y``
below, for a unit direction (x, y, z) — continuous at the horizon, deterministic.

``scene``: the other assets of the library stand on a ring around the asset
(pipeline/environment/placement.py places them).

Every check raises ConfigError naming the key; unknown keys are errors.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from . import constants as C
from .errors import ConfigError
from .schema import DEFAULT_KEY_DIRECTION, ENVIRONMENT, GROUND, LIGHT, SCENE, Setting, check_keys, unit  # noqa: F401

LIGHT_TYPES = LIGHT["type"].choices
ENVIRONMENT_TYPES = ENVIRONMENT["type"].choices
REFLECTIONS = SCENE["reflections"].choices
PROBE_BBOX_CENTRE = "bbox_centre"
LATLONG_SUFFIXES = (".exr", ".hdr")
_PROBE_POINT = Setting("probe", "vec3")  # the probe given as a point: [x, y, z], any finite numbers


@dataclass(frozen=True)
class Light:
    """One light of the scene (the manifest's ``scene.lights[i]``): one field per key of
    schema.LIGHT. A directional light without a direction gets schema.DEFAULT_KEY_DIRECTION."""

    type: str = LIGHT["type"].default
    direction: tuple[float, float, float] | None = None
    position: tuple[float, float, float] | None = LIGHT["position"].default
    color: tuple[float, float, float] = LIGHT["color"].default
    intensity: float = LIGHT["intensity"].default
    casts_shadows: bool = LIGHT["casts_shadows"].default

    def __post_init__(self):
        if self.type == "directional" and self.direction is None:
            object.__setattr__(self, "direction", LIGHT["direction"].default)

    def as_dict(self) -> dict:
        return {
            "type": self.type,
            "direction": None if self.direction is None else list(self.direction),
            "position": None if self.position is None else list(self.position),
            "color": list(self.color),
            "intensity": self.intensity,
            "casts_shadows": self.casts_shadows,
        }


@dataclass(frozen=True)
class Ground:
    """The receiver plane under the asset (a quad in the bake; the validator's ground): one field
    per key of schema.GROUND."""

    enabled: bool = GROUND["enabled"].default
    height_offset: float = GROUND["height_offset"].default
    albedo: tuple[float, float, float] = GROUND["albedo"].default
    half_size: float = GROUND["half_size"].default


@dataclass(frozen=True)
class Environment:
    """What the probe sees beyond the geometry, and which geometry there is: one field per key of
    schema.ENVIRONMENT (``assets`` None = every other asset), then what resolve_scenes() fills in."""

    type: str = ENVIRONMENT["type"].default
    zenith: tuple[float, float, float] = ENVIRONMENT["zenith"].default
    horizon: tuple[float, float, float] = ENVIRONMENT["horizon"].default
    ground: tuple[float, float, float] = ENVIRONMENT["ground"].default
    intensity: float = ENVIRONMENT["intensity"].default
    file: str | None = ENVIRONMENT["file"].default
    assets: tuple[str, ...] | None = ENVIRONMENT["assets"].default
    layout_gap: float = ENVIRONMENT["layout_gap"].default
    path: str = ""  # resolved by resolve_scenes(): absolute latlong path
    sha256: str = ""  # resolved: content hash of the latlong file (part of the build key)

    def as_dict(self) -> dict:
        return {
            "type": self.type,
            "zenith": list(self.zenith),
            "horizon": list(self.horizon),
            "ground": list(self.ground),
            "intensity": self.intensity,
            "file": self.file,
            "assets": None if self.assets is None else list(self.assets),
            "layout_gap": self.layout_gap,
            "sha256": self.sha256 or None,
        }


@dataclass(frozen=True)
class LibraryAsset:
    """Another asset of the library as the ``scene`` environment places it (resolved at discovery)."""

    name: str
    path: str  # absolute input path
    up_axis: str  # the input's up axis
    meters_per_unit: float  # its own units
    albedo: tuple[float, float, float]  # its material's diffuse colour
    sha256: str  # content hash of its input (part of this asset's build key)

    def as_dict(self) -> dict:
        return {"name": self.name, "file": Path(self.path).name, "up_axis": self.up_axis,
                "meters_per_unit": self.meters_per_unit, "albedo": list(self.albedo), "sha256": self.sha256}


def _default_lights() -> tuple[Light, ...]:
    return (Light(),)


@dataclass(frozen=True)
class SceneSettings:
    """Effective scene of one asset (defaults < [scene] < [assets.NAME.scene]): one field per key of
    schema.SCENE (``probe`` None = the asset's bbox centre), then what resolve_scenes() fills in."""

    lights: tuple[Light, ...] = field(default_factory=_default_lights)  # at most SCENE_MAX_LIGHTS
    ground: Ground = field(default_factory=Ground)
    environment: Environment = field(default_factory=Environment)
    probe: tuple[float, float, float] | None = None
    cubemap_resolution: int = SCENE["cubemap_resolution"].default
    reflections: str = SCENE["reflections"].default
    library: tuple[LibraryAsset, ...] = ()  # resolved: the assets a "scene" environment shows

    def as_dict(self) -> dict:
        """Plain form (settings in the manifest and the build key)."""
        return {
            "lights": [light.as_dict() for light in self.lights],
            "ground": {f.name: (list(v) if isinstance(v, tuple) else v)
                       for f in fields(self.ground) for v in [getattr(self.ground, f.name)]},
            "environment": self.environment.as_dict(),
            "probe": None if self.probe is None else list(self.probe),
            "cubemap_resolution": self.cubemap_resolution,
            "reflections": self.reflections,
            "library": [a.as_dict() for a in self.library],
        }


# ------------------------------------------------------------ table checks
def _check_light(where: str, table) -> Light:
    t = check_keys(where, table, LIGHT)
    kind = LIGHT["type"].check(f"{where}.type", t.get("type", LIGHT["type"].default))
    out: dict = {"type": kind}
    if kind == "directional":
        if "position" in t:
            raise ConfigError(f"{where}: a directional light has no 'position' (give 'direction')")
        if "direction" in t:
            d = LIGHT["direction"].check(f"{where}.direction", t["direction"])
            if not math.sqrt(sum(x * x for x in d)) > 0:
                raise ConfigError(f"{where}.direction must not be the zero vector")
            out["direction"] = unit(d)
    else:
        if "direction" in t:
            raise ConfigError(f"{where}: a point light has no 'direction' (give 'position')")
        if "position" not in t:
            raise ConfigError(f"{where}: a point light needs 'position' = [x, y, z]")
        out["position"] = LIGHT["position"].check(f"{where}.position", t["position"])
    for key in ("color", "intensity", "casts_shadows"):
        if key in t:
            out[key] = LIGHT[key].check(f"{where}.{key}", t[key])
    return Light(**out)


def _check_ground(where: str, table) -> dict:
    t = check_keys(where, table, GROUND)
    return {key: GROUND[key].check(f"{where}.{key}", value) for key, value in t.items()}


_ENV_ONLY_FOR = {"file": ("latlong",), "assets": ("scene",), "layout_gap": ("scene",),
                 "zenith": ("sky", "scene"), "horizon": ("sky", "scene"), "ground": ("sky", "scene")}


def _check_environment(where: str, table) -> dict:
    t = check_keys(where, table, ENVIRONMENT)
    out = {}
    for key, value in t.items():
        w = f"{where}.{key}"
        if key == "file":
            p = Path(ENVIRONMENT[key].check(w, value))
            if p.is_absolute() or ".." in p.parts:
                raise ConfigError(f"{w} must be relative to the input folder and stay inside it, got {value!r}")
            if p.suffix.lower() not in LATLONG_SUFFIXES:
                raise ConfigError(f"{w} must be an .exr or .hdr latlong image, got {value!r}")
            out[key] = value
        elif key == "assets":
            if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
                raise ConfigError(f"{w} must be a list of asset names, got {value!r}")
            out[key] = tuple(dict.fromkeys(value))
        else:
            out[key] = ENVIRONMENT[key].check(w, value)
    return out


def check_scene_table(where: str, table) -> dict:
    """Check one ``[scene]`` / ``[assets.NAME.scene]`` table; return its normalised overrides.

    The result is merged over a base scene with merge_scene(). Raises ConfigError naming
    the key for unknown keys and bad values.
    """
    t = check_keys(where, table, SCENE)
    out: dict = {}
    for key, value in t.items():
        w = f"{where}.{key}"
        if key == "lights":
            if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
                raise ConfigError(f"{w} must be an array of tables ([[{w}]])")
            if len(value) > C.SCENE_MAX_LIGHTS:
                raise ConfigError(f"{w}: at most {C.SCENE_MAX_LIGHTS} lights, got {len(value)}")
            out[key] = tuple(_check_light(f"{w}[{i}]", v) for i, v in enumerate(value))
        elif key == "ground":
            out[key] = _check_ground(w, value)
        elif key == "environment":
            out[key] = _check_environment(w, value)
        elif key == "probe":
            if value == PROBE_BBOX_CENTRE:
                out[key] = None
            elif isinstance(value, list):
                out[key] = _PROBE_POINT.check(w, value)
            else:
                raise ConfigError(f"{w} must be \"{PROBE_BBOX_CENTRE}\" or [x, y, z], got {value!r}")
        else:
            out[key] = SCENE[key].check(w, value)
    return out


def merge_scene(base: SceneSettings, overrides: dict) -> SceneSettings:
    """Apply check_scene_table() overrides to ``base``; check the combination.

    lights: replaced as a whole. ground: key by key. environment: key by key, unless the
    override names a different ``type`` — then it starts from Environment() defaults.
    Raises ConfigError for keys that do not belong to the environment type, a latlong
    without a file, or a "scene" environment naming no assets.
    """
    env = base.environment
    new: dict = {}
    if "lights" in overrides:
        new["lights"] = overrides["lights"]
    if "ground" in overrides:
        new["ground"] = replace(base.ground, **overrides["ground"])
    if "environment" in overrides:
        e = overrides["environment"]
        if "type" in e and e["type"] != env.type:
            env = Environment()
        for key in e:
            allowed = _ENV_ONLY_FOR.get(key)
            if allowed and e.get("type", env.type) not in allowed:
                raise ConfigError(f"scene.environment.{key} is only for type "
                                  f"{' or '.join(repr(a) for a in allowed)}, not {e.get('type', env.type)!r}")
        new["environment"] = replace(env, **e)
    for key in ("probe", "cubemap_resolution", "reflections"):
        if key in overrides:
            new[key] = overrides[key]
    merged = replace(base, **new)
    env = merged.environment
    if env.type == "latlong" and not env.file:
        raise ConfigError("scene.environment: type 'latlong' needs 'file' (a latlong .exr/.hdr in the input folder)")
    if env.type == "scene" and env.assets is not None and not env.assets:
        raise ConfigError("scene.environment.assets is empty: name at least one asset or leave it out")
    return merged


# ------------------------------------------------------------ decisions
def reflection_decision(reflectivity: float, reflections: str) -> tuple[bool, str]:
    """Whether an asset gets a cube map, and why (the manifest's ``environment.reason``)."""
    if reflections == "never":
        return False, "scene.reflections = 'never'"
    if reflections == "always":
        return True, f"scene.reflections = 'always' (material reflectivity {reflectivity:g})"
    if reflectivity > 0:
        return True, f"material reflectivity {reflectivity:g} > 0 (scene.reflections = 'auto')"
    return False, "material is not reflective (reflectivity 0) and scene.reflections = 'auto'"


def _sha256(path: Path, cache: dict) -> str:
    key = str(path)
    if key not in cache:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        cache[key] = h.hexdigest()
    return cache[key]


def resolve_scenes(jobs: list, root: Path) -> list:
    """Fill in what a scene needs from the input folder, for jobs that will bake a cube map.

    jobs: AssetJob list of the whole library (before any --only filter); root: the input
    folder. A latlong environment gets its absolute path and content hash; a "scene"
    environment gets the other assets (LibraryAsset, with content hashes so a changed
    neighbour rebuilds the reflective asset). A missing latlong file or a named asset that
    is not in the library is a ConfigError naming the asset — recorded as that job's
    ``error`` when AssetJob has one (the asset fails alone, the others build), raised
    otherwise. Jobs that already carry an error, and jobs that bake nothing, are returned
    unchanged; jobs with an error are never part of another asset's library.
    """
    root = Path(root)
    cache: dict = {}
    out = []

    def failed(job, message: str):
        if any(f.name == "error" for f in fields(job)):
            return replace(job, error=message)
        raise ConfigError(message)

    usable = [j for j in jobs if not getattr(j, "error", None)]
    for job in jobs:
        if getattr(job, "error", None):
            out.append(job)
            continue
        sc = job.settings.scene
        bakes, _ = reflection_decision(job.settings.material.reflectivity, sc.reflections)
        env = sc.environment
        if not bakes or env.type == "sky":
            out.append(job)
            continue
        where = f"assets.{job.name}: scene.environment"
        if env.type == "latlong":
            p = (root / env.file).resolve()
            if not p.is_file():
                out.append(failed(job, f"{where}.file: {env.file!r} not found in {root}"))
                continue
            sc = replace(sc, environment=replace(env, path=str(p), sha256=_sha256(p, cache)))
        else:
            others = {j.name: j for j in usable if j.name != job.name and Path(j.input_path).is_file()}
            names = sorted(others) if env.assets is None else list(env.assets)
            missing = [n for n in names if n not in others]
            if missing:
                out.append(failed(job, f"{where}.assets names {', '.join(missing)}, not in the library "
                                       f"(known: {', '.join(sorted(others)) or 'none'})"))
                continue
            library = tuple(
                LibraryAsset(n, str(Path(others[n].input_path).resolve()), others[n].settings.up_axis,
                             others[n].settings.meters_per_unit, others[n].settings.material.diffuse,
                             _sha256(Path(others[n].input_path).resolve(), cache))
                for n in sorted(names))
            sc = replace(sc, library=library)
        out.append(replace(job, settings=replace(job.settings, scene=sc)))
    return out
