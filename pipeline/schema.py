"""The settings schema: every key of the assets.toml tables, with its type, allowed values, default
and a one-line doc, and the check that turns a TOML value into a setting or a ConfigError.

A table is a read-only mapping key -> Setting, in the order the keys are documented:

- ``ASSET``: ``[defaults]`` / ``[assets.NAME]`` (config.AssetSettings, one field per key);
- ``MATERIAL``: their ``.material`` sub-table (config.MaterialSettings);
- ``SCENE``: ``[scene]`` / ``[assets.NAME.scene]`` (scene.SceneSettings), with its sub-tables
  ``LIGHT`` (each ``[[scene.lights]]``, scene.Light), ``GROUND`` (``[scene.ground]``, scene.Ground)
  and ``ENVIRONMENT`` (``[scene.environment]``, scene.Environment).

Each default is written here once: the settings dataclasses, the stage options built from them
(bake.BakeOptions, uv.UVOptions, normals.NormalsOptions), usd.MaterialSpec, cubemap.SkyGradient and
the validator (its material, ground and key-light fallbacks, settings a manifest lacks) take it
from these tables. The validator's ``[validate]`` keys are Settings too, declared beside their
detectors (validator/detectors/base.py ``table_key``). ``readme_table()`` renders the tables as
the README's key table.

``Setting.check`` covers the plain kinds; keys of kind ``table`` (sub-tables, arrays of tables,
values of several shapes) are checked by the parser that owns them (config.py, scene.py), which
also checks the rules that join several keys. Messages are one line and name the key.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

from . import constants as C
from .checks import check_number
from .errors import ConfigError
from .presets import PRESET_NAMES

KINDS = ("int", "float", "bool", "str", "path", "choice", "choices", "vec3", "fractions", "table")


@dataclass(frozen=True)
class Setting:
    """One key of a settings table and how its value is checked.

    kind: ``int`` / ``float`` a finite number (an integer for int; bools refused) in [lo, hi]
    ((lo, hi] with lo_open; a bound of None is no bound), a power of two when power_of_two;
    ``bool`` true or false; ``str`` any string; ``path`` a non-empty string; ``choice`` one of
    ``choices``; ``choices`` a list of entries of ``choices`` (duplicates dropped, order kept);
    ``vec3`` a list of 3 numbers each in [lo, hi]; ``fractions`` a non-empty list of numbers in
    (0, 1] starting at 1.0 and strictly decreasing (a LOD chain's budgets); ``table`` checked by
    the owning parser (``shape`` says what it holds). ``spelling`` is how the choices are written
    in an error: ``repr`` (one of 'a', 'b'), ``or`` ("a" or "b"; numbers bare), ``bare`` (one of
    a, b). ``interval``:
    an out-of-range number is reported as "must be in [lo, hi]" (the ``[validate]`` keys) rather
    than by the bound it violates.
    """

    name: str
    kind: str
    default: object = None
    doc: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple = ()
    power_of_two: bool = False
    spelling: str = "repr"
    interval: bool = False
    shape: str = ""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"setting {self.name!r}: unknown kind {self.kind!r}")

    def check(self, where: str, value):
        """``value`` as the setting holds it (int / float / tuple ...); ConfigError naming ``where``."""
        kind = self.kind
        if kind in ("int", "float"):
            typ = int if kind == "int" else float
            if self.interval:
                check_number(where, value, kind=typ)
                if value < self.lo or value > self.hi:
                    raise ConfigError(f"{where} must be in [{self.lo}, {self.hi}], got {value!r}")
                out = typ(value)
            else:
                out = check_number(where, value, self.lo, self.hi, self.lo_open, typ)
            if self.power_of_two and out & (out - 1):
                raise ConfigError(f"{where} must be a power of two, got {value}")
            return out
        if kind == "bool":
            if not isinstance(value, bool):
                raise ConfigError(f"{where} must be true or false, got {value!r}")
            return value
        if kind == "str":
            if not isinstance(value, str):
                raise ConfigError(f"{where} must be a string, got {value!r}")
            return value
        if kind == "path":
            if not isinstance(value, str) or not value:
                raise ConfigError(f"{where} must be a non-empty string")
            return value
        if kind == "choice":
            if isinstance(value, bool) or value not in self.choices:
                raise ConfigError(f"{where} must be {self.choices_text()}, got {value!r}")
            return value
        if kind == "choices":
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"{where} must be a list of strings, got {value!r}")
            for v in value:
                if v not in self.choices:
                    raise ConfigError(f"{where}: unknown entry '{v}' (expected any of {', '.join(self.choices)})")
            return tuple(dict.fromkeys(value))
        if kind == "vec3":
            if not isinstance(value, list) or len(value) != 3:
                raise ConfigError(f"{where} must be a list of 3 numbers, got {value!r}")
            return tuple(check_number(f"{where}[{i}]", v, self.lo, self.hi) for i, v in enumerate(value))
        if kind == "fractions":
            return check_fractions(where, value)
        raise TypeError(f"{where}: a {kind} setting is checked by the parser that owns it")

    def choices_text(self) -> str:
        """The allowed values as an error message names them (``spelling``)."""
        if self.spelling == "or":
            words = [f'"{c}"' if isinstance(c, str) else str(c) for c in self.choices]
            return " or ".join([", ".join(words[:-1]), words[-1]]) if len(words) > 1 else words[0]
        if self.spelling == "bare":
            return "one of " + ", ".join(map(str, self.choices))
        return "one of " + ", ".join(map(repr, self.choices))


def check_fractions(where: str, value) -> tuple[float, ...]:
    """A LOD chain's budgets: a non-empty list of numbers, the first 1.0 (LOD0 itself), each
    strictly below the one before it and > 0; ConfigError (one line, naming ``where``) otherwise."""
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where} must be a non-empty list of fractions starting at 1.0, got {value!r}")
    out = tuple(check_number(f"{where}[{i}]", v, 0.0, 1.0, lo_open=True) for i, v in enumerate(value))
    if out[0] != 1.0:
        raise ConfigError(f"{where}[0] must be 1.0 (LOD0 is the lo-poly itself), got {value[0]!r}")
    for i in range(1, len(out)):
        if not out[i] < out[i - 1]:
            raise ConfigError(f"{where} must be strictly decreasing, got {value[i]!r} after {value[i - 1]!r}")
    return out


def _table(*settings: Setting) -> MappingProxyType:
    out = {}
    for s in settings:
        if s.name in out:
            raise ValueError(f"setting {s.name!r} is declared twice")
        out[s.name] = s
    return MappingProxyType(out)


def check_keys(where: str, value, known) -> dict:
    """``value`` when it is a table (dict) whose keys are all in ``known``; else ConfigError."""
    if not isinstance(value, dict):
        raise ConfigError(f"{where} must be a table")
    for key in value:
        if key not in known:
            raise unknown_key(f"{where}.{key}", known)
    return value


def unknown_key(where: str, known) -> ConfigError:
    """The error for key ``where`` (dotted path) that is not one of ``known``."""
    return ConfigError(f"unknown key '{where}' (expected one of {', '.join(sorted(known))})")


def unit(v) -> tuple[float, float, float]:
    """``v`` scaled to unit length (v must not be the zero vector)."""
    n = math.sqrt(sum(x * x for x in v))
    return tuple(float(x) / n for x in v)


# A key light above-front: azimuth 30 deg (towards +X from the +Z front), elevation 50 deg.
DEFAULT_KEY_DIRECTION = unit((math.cos(math.radians(50)) * math.sin(math.radians(30)),
                              math.sin(math.radians(50)),
                              math.cos(math.radians(50)) * math.cos(math.radians(30))))

TARGET_KEYS = ("target_triangles", "target_ratio", "max_error")  # exactly one is in effect

ASSET = _table(
    Setting("file", "path", "", "input file, relative to the input folder (per asset; default NAME.<ext>)"),
    Setting("low_poly", "path", "", "hand-made lo-poly mesh (relative to the input folder, same units and up "
            "axis as `file`) to bake onto instead of decimating; per asset"),
    # 5000: the budget when no target key is given (AssetSettings holds None until merged)
    Setting("target_triangles", "int", 5000, "absolute lo-poly triangle budget (the target when none is given)",
            4, 10_000_000),
    Setting("target_ratio", "float", None, "budget as a fraction of the input triangles", 0.0, 1.0, lo_open=True),
    Setting("max_error", "float", None, "max symmetric Hausdorff distance, fraction of the bbox diagonal "
            "(met by searching the budget)", 0.0, 0.5, lo_open=True),
    Setting("crease_angle", "float", 40.0, "degrees; sharper dihedral angles are hard edges (split normals)",
            0.0, 180.0),
    Setting("map_resolution", "int", 1024, "texels per side of every baked map", 16, 16384, power_of_two=True),
    Setting("uv_padding", "int", 4, "texels between UV charts at map_resolution", 0, 64),
    Setting("up_axis", "choice", "Y", "the input's up axis; output is always Y up", choices=("Y", "Z"),
            spelling="or"),
    Setting("meters_per_unit", "float", 1.0, "USD metersPerUnit", 0.0, 1e6, lo_open=True),
    Setting("maps", "choices", ("normal_tangent", "normal_object"), "maps to bake (base_color: the hi-poly's "
            "vertex colours / texture, read when asked; ao: ambient occlusion; bent_normal: the mean unoccluded "
            "direction of the ao rays, tangent space; thickness: the same rays into the surface; curvature: the "
            "hi-poly's signed mean curvature, convex bright, 0.5 flat)",
            choices=("normal_tangent", "normal_object", "height", "base_color", "ao", "bent_normal", "thickness",
                     "curvature")),
    Setting("effects", "choices", ("normal_map",), "effects the asset's scene and material need "
            "(normal_map needs the normal_tangent map, parallax the height map)",
            choices=("normal_map", "shadows", "parallax", "reflection")),
    Setting("bake_mode", "choice", "ray", "ray: cage rays with closest-point fallback; closest: closest point only",
            choices=("ray", "closest"), spelling="or"),
    Setting("samples_per_texel", "choice", 1, "supersamples averaged per texel (anti-aliasing)",
            choices=(1, 4, 16), spelling="or"),
    Setting("cage_distance", "float", 0.02, "ray start offset along the lo-poly normal, fraction of the hi-poly "
            "bbox diagonal (rays reach twice as far inward)", 0.0, 1.0, lo_open=True),
    Setting("ao_rays", "int", 64, "ambient-occlusion (and bent-normal, thickness) rays per texel (split over its "
            "supersamples)", 1, 4096),
    Setting("ao_distance", "float", 0.1, "ambient-occlusion (and bent-normal, thickness) ray reach, fraction of the hi-poly "
            "bbox diagonal",
            0.0, 10.0, lo_open=True),
    Setting("ao_origin", "choice", "hi", "where ambient-occlusion (and bent-normal) rays start: hi, the texel's "
            "hi-poly hit; lo, the lo-poly texel point (its hi-poly relief above the lo-poly then occludes)",
            choices=("hi", "lo"), spelling="or"),
    Setting("max_input_triangles", "int", C.MAX_INPUT_TRIANGLES, "larger inputs are refused before they are "
            "loaded", 1, 100_000_000),
    # true: Godot, three.js, Unity and web viewers take glTF, not USD, and the file costs little
    # next to the bake (its normal map is the PNG already written)
    Setting("unwrap_low_poly", "bool", False, "a hand-made lo-poly (low_poly) with UVs of its own keeps them; "
            "true: unwrap it anew with xatlas"),
    Setting("keep_low_poly_normals", "bool", True, "a hand-made lo-poly (low_poly) whose file gives vertex normals "
            "(OBJ vn, PLY nx ny nz, glTF NORMAL) keeps them, hard where the artist split them; false: split at "
            "crease_angle"),
    Setting("gltf", "bool", True, "also write OUT/<asset>/<asset>.glb (glTF 2.0: meters, Y up, MikkTSpace "
            "TANGENT, the normal map embedded)"),
    # [1.0]: LOD0 only, so a default build does exactly the work (and writes exactly the files) it did before
    Setting("lods", "fractions", (1.0,), "LOD chain: fractions of LOD0's triangle count, the first 1.0, strictly "
            "decreasing (e.g. [1.0, 0.5, 0.25, 0.1]); each LOD k > 0 is simplified from LOD0's render mesh, "
            "sharing its UVs and maps, or, when that misses its target by over `LOD_OWN_LAYOUT_TOLERANCE`, built with its own "
            "UVs and maps; the default [1.0] builds LOD0 only, at no extra cost", 0.0, 1.0, lo_open=True),
    # false: one layer, as engines and tools that do not load payloads read it whole
    Setting("usd_payload", "bool", True, "put the geometry (the Mesh, or every LOD's) in "
            "OUT/<asset>/<asset>_geometry.usd behind a payload on the root prim, or on each variant of its LOD "
            "variant set (AOUSD asset structure); false: one layer"),
    Setting("preset", "choice", None, "accuracy preset (pipeline/presets.py), applied under the asset's own keys",
            choices=PRESET_NAMES, spelling="bare"),
    Setting("material", "table", None, "Phong parameters (the material keys below)", shape="table"),
    Setting("scene", "table", None, "per-asset scene overrides (the scene keys below; not in [defaults])",
            shape="table"),
)

MATERIAL = _table(
    Setting("diffuse", "vec3", (0.7, 0.7, 0.7), "linear RGB albedo", 0.0, 1.0),
    Setting("specular", "vec3", (0.04, 0.04, 0.04), "linear RGB specular colour (F0)", 0.0, 1.0),
    Setting("shininess", "float", 32.0, "Phong exponent; exported as roughness sqrt(2 / (shininess + 2))",
            0.0, 1e5, lo_open=True),
    Setting("reflectivity", "float", 0.0, "0 matte .. 1 mirror; > 0 asks for an environment cube map", 0.0, 1.0),
)

LIGHT = _table(
    Setting("type", "choice", "directional", "directional or point", choices=("directional", "point")),
    Setting("direction", "vec3", DEFAULT_KEY_DIRECTION, "directional: world direction towards the light "
            "(normalised; default the key light, azimuth 30, elevation 50 degrees)"),
    Setting("position", "vec3", None, "point (required): object units, Y up"),
    Setting("color", "vec3", (1.0, 0.97, 0.92), "linear RGB", 0.0, 1.0),
    Setting("intensity", "float", 1.0, "radiance scale at n.l = 1 (point: at 1 object unit, 1 / d^2 falloff)",
            0.0, 1e6),
    Setting("casts_shadows", "bool", True, "the bake traces shadow rays; the validator renders a shadow map"),
)

GROUND = _table(
    Setting("enabled", "bool", True, "false: no ground quad (rays below the horizon see the sky's ground colour)"),
    Setting("height_offset", "float", 0.0, "ground y = the asset's lowest point + height_offset x bbox diagonal",
            -10.0, 10.0),
    Setting("albedo", "vec3", (0.5, 0.5, 0.5), "linear RGB", 0.0, 1.0),
    # 3: a light 20 degrees above the horizon throws the shadow of a bbox-high asset 2.7 heights long
    Setting("half_size", "float", 3.0, "bbox diagonals from the asset centre to each edge of the quad",
            0.0, 1000.0, lo_open=True),
)

ENVIRONMENT = _table(
    Setting("type", "choice", "sky", "sky gradient, latlong image, or scene (the other assets around a sky)",
            choices=("sky", "latlong", "scene")),
    Setting("zenith", "vec3", (0.18, 0.32, 0.60), "sky / scene: linear RGB radiance straight up", 0.0, 1.0),
    Setting("horizon", "vec3", (0.62, 0.70, 0.80), "sky / scene: radiance at the horizon", 0.0, 1.0),
    Setting("ground", "vec3", (0.22, 0.20, 0.18), "sky / scene: radiance straight down (beyond the ground quad)",
            0.0, 1.0),
    Setting("intensity", "float", 1.0, "scale of the whole environment (HDR headroom)", 0.0, 1e6),
    Setting("file", "path", None, "latlong (required): .exr / .hdr latlong image inside the input folder"),
    Setting("assets", "table", None, "scene: which other assets stand around (default: every other one)",
            shape="list of asset names"),
    Setting("layout_gap", "float", 0.25, "scene: gap between neighbours, in asset bbox diagonals", 0.0, 100.0),
)

SCENE = _table(
    Setting("lights", "table", None, f"0..{C.SCENE_MAX_LIGHTS} lights (the light keys below); an override "
            "replaces the whole list; default one key light", shape="array of tables"),
    Setting("ground", "table", None, "the receiver plane (the ground keys below), merged key by key",
            shape="table"),
    Setting("environment", "table", None, "what the probe sees beyond the geometry (the environment keys below); "
            "merged key by key unless `type` changes", shape="table"),
    Setting("probe", "table", None, "cube map centre: \"bbox_centre\" (the default) or [x, y, z] in object units, Y up",
            shape='"bbox_centre" or [x, y, z]'),
    # 128: a level-0 texel of (pi/2)/128 = 0.7 deg at the face centre, finer than the mirror
    # reflection of a ~0.5 m asset needs on a 512^2 validation render
    Setting("cubemap_resolution", "int", 128, "texels per cube face side", C.CUBEMAP_MIN_RESOLUTION,
            C.CUBEMAP_MAX_RESOLUTION, power_of_two=True),
    Setting("reflections", "choice", "auto", "auto: bake a cube map iff material.reflectivity > 0; always; never",
            choices=("auto", "always", "never")),
)


# ------------------------------------------------------------ the README's key table
def _number_text(x) -> str:
    if abs(x) >= 100_000:
        return f"{int(x):_}"
    if isinstance(x, float):
        return repr(x) if len(repr(x)) <= 7 else f"{x:.4g}"
    return str(x)


def _value_text(v) -> str:
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "`true`" if v else "`false`"
    if isinstance(v, str):
        return f'`"{v}"`'
    if isinstance(v, tuple):
        return "`[" + ", ".join(_number_text(x) if isinstance(x, (int, float)) else f'"{x}"' for x in v) + "]`"
    return f"`{_number_text(v)}`"


def _range_text(s: Setting) -> str:
    return f"{'(' if s.lo_open else '['}{_number_text(s.lo)}, {_number_text(s.hi)}]"


def type_text(s: Setting) -> str:
    """The README's type column for ``s``."""
    if s.kind in ("int", "float"):
        what = "integer" if s.kind == "int" else "number"
        if s.power_of_two:
            what = "power of two"
        return f"{what} in {_range_text(s)}"
    if s.kind == "choice":
        return "one of " + ", ".join(f"`{c}`" for c in s.choices)
    if s.kind == "choices":
        return "list of " + ", ".join(f"`{c}`" for c in s.choices)
    if s.kind == "fractions":
        return f"list of numbers in {_range_text(s)}"
    if s.kind == "vec3":
        return "[x, y, z]" + (f", each in {_range_text(s)}" if s.lo is not None else "")
    return {"bool": "true or false", "str": "string", "path": "path", "table": s.shape}[s.kind]


README_TABLES = (("", ASSET), ("material.", MATERIAL), ("scene.", SCENE), ("scene.lights[i].", LIGHT),
                 ("scene.ground.", GROUND), ("scene.environment.", ENVIRONMENT))


def readme_table() -> str:
    """The markdown table of every assets.toml key (README's config section): key (with the table
    path below ``[defaults]`` / ``[assets.NAME]``; scene keys go in ``[scene]`` for the project),
    type and allowed values, default, meaning."""
    rows = ["| key | type | default | meaning |", "| --- | --- | --- | --- |"]
    for prefix, table in README_TABLES:
        for s in table.values():
            default = "—" if s.kind == "table" and s.default is None else _value_text(s.default)
            rows.append(f"| `{prefix}{s.name}` | {type_text(s)} | {default} | {s.doc} |")
    return "\n".join(rows) + "\n"


README_BEGIN = "<!-- config-keys: generated by pipeline.schema.readme_table() -->\n"
README_END = "<!-- /config-keys -->\n"


def with_readme_table(text: str) -> str:
    """``text`` (the README) with the lines between README_BEGIN and README_END replaced by
    readme_table(); ValueError when the markers are missing."""
    start, end = text.find(README_BEGIN), text.find(README_END)
    if start < 0 or end < start:
        raise ValueError(f"the README has no {README_BEGIN.strip()} ... {README_END.strip()} section")
    return text[:start + len(README_BEGIN)] + readme_table() + text[end:]


if __name__ == "__main__":  # python -m pipeline.schema README.md: rewrite the README's key table
    import sys
    from pathlib import Path

    for name in sys.argv[1:]:
        path = Path(name)
        path.write_text(with_readme_table(path.read_text(encoding="utf-8")), encoding="utf-8")
