"""Read one built asset back from OUT as an engine would: the USD, its textures, its scene.

Everything comes from files — ``OUT/manifest.json`` (settings, scene, environment record),
``OUT/<asset>/<asset>.usd`` (material and textures through ``pipeline.export.usd.read_asset_usd``, the
geometry as engines compose and draw it through ``validator.composed.read_composed``: visible
render-purpose meshes under the default prim, holes dropped, winding, full local-to-world transform
and stage metrics back into the hi-poly's frame), the textures it references, the cube-map faces beside it — and from the hi-poly input the manifest names
(``pipeline.mesh.load.load_mesh`` with the asset's up axis). Nothing is taken from the pipeline's
in-memory objects.

Raw data is kept as read, NaN and all (the detectors judge it); the renderer gets sanitised
copies (``Material`` / ``RenderMesh`` refuse non-finite values), and each sanitisation is noted.

Scene: the manifest's ``scene`` record when present (``pipeline/environment/placement.py``'s scene_record:
lights, ground, environment), else a default one — the key light of pipeline/scene.py
(directional, azimuth 30, elevation 50, casting shadows) over a ground plane at the asset's
lowest point. Point lights become directional lights from the asset's bbox centre towards
them (the renderer has directional lights only), with their 1/d² intensity at that centre.
"""
from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pipeline.compute.arrays import bounds, extent, used_rows
from pipeline.mesh.appearance import SRGB_TO_LINEAR, WRAP_NAMES, SurfaceTexture
from pipeline.schema import ASSET, LIGHT, MATERIAL

from . import geometry as G
from .composed import read_composed
from .scene import Light, Material, RenderMesh, decode_base_color, decode_occlusion, read_image

CUBE_FACES = ("px", "nx", "py", "ny", "pz", "nz")  # OpenGL order +X -X +Y -Y +Z -Z
_FACE_RE = re.compile(r"_env(?:[_-].*?)?[_-](px|nx|py|ny|pz|nz)(?:[_-].*)?\.(?:exr|hdr|png)$", re.I)
_LEVEL_RE = re.compile(r"(?:mip|lod|level|glossy|m)[_-]?(\d+)", re.I)
# 3: the hi-poly's vertex colours and texture (Reference.render.colors / uvs, texture);
# 4: its normals from the bake's compiled hi_corner_normals
# 5: several base-colour textures (Reference.textures, RenderMesh.parts)
# 6: a folder of memory-mapped .npy files instead of one .npz
# 7: the render's triangles in drawing order (in_drawing_order)
REFERENCE_CACHE_VERSION = 7


@dataclass
class SceneSpec:
    """Lights and ground the validator renders an asset with (reference and candidate alike)."""

    lights: tuple[Light, ...]
    ground: bool
    ground_y: float | None  # absolute y of the ground plane (None = the lo-poly's lowest point)
    source: str  # "manifest" or "default"
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"source": self.source, "ground": self.ground, "ground_y": self.ground_y, "notes": list(self.notes),
                "lights": [{"direction": list(l.direction), "color": list(l.color), "casts_shadows": l.casts_shadows}
                           for l in self.lights]}


# the material's textures by kind (pipeline.export.usd.read_asset_usd's keys); SCALAR_KINDS are one channel
TEXTURE_KINDS = ("normal", "object_normal", "height", "base_color", "occlusion", "bent_normal", "thickness",
                 "curvature")
SCALAR_KINDS = ("height", "occlusion", "thickness", "curvature")


@dataclass
class TextureFile:
    """One texture the material references: where it is and its raw texels (top row first)."""

    kind: str  # one of TEXTURE_KINDS
    authored: str | None  # the asset path as authored in the USD
    path: Path | None  # resolved file, None when it does not resolve
    data: np.ndarray | None  # (h, w, c) float32 raw texels, None when unreadable
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.data is not None


@dataclass
class AssetInputs:
    """Everything the validator knows about one asset, read from files."""

    name: str
    folder: Path
    entry: dict
    settings: dict
    usd_path: Path
    usd: dict | None = None
    usd_error: str | None = None
    textures: dict = field(default_factory=dict)  # kind -> TextureFile
    environment: tuple | None = None  # cube-map levels (6, s, s, 3), raw (may hold NaN)
    environment_files: list = field(default_factory=list)
    environment_note: str = ""
    scene: SceneSpec | None = None
    hi_path: Path | None = None
    hi_path_note: str = ""
    notes: list[str] = field(default_factory=list)
    stage: dict = field(default_factory=dict)  # validator.composed.stage_facts (+ drawn, notes)

    # ---- the lo-poly as engines draw it, in the hi-poly's frame (points + translate; validator/composed.py)
    @property
    def points(self) -> np.ndarray:
        return np.asarray(self.usd["points"], np.float64) + np.asarray(self.usd.get("translate", (0, 0, 0)))

    @property
    def faces(self) -> np.ndarray:
        return np.asarray(self.usd["face_indices"], np.int64)

    @property
    def corner_positions(self) -> np.ndarray:
        return self.points[self.faces]

    @property
    def map_resolution(self) -> int | None:
        for kind in ("normal", "object_normal", "height"):
            t = self.textures.get(kind)
            if t is not None and t.ok:
                return int(t.data.shape[0])
        return None


# --------------------------------------------------------------------------- loading


def _built_meters_per_unit(settings: dict) -> float:
    """The metersPerUnit the build authored: settings.meters_per_unit (pipeline/export/usd.py writes it)."""
    v = settings.get("meters_per_unit", ASSET["meters_per_unit"].default)
    return float(v) if isinstance(v, (int, float)) and v > 0 else float(ASSET["meters_per_unit"].default)


def _st_primvar(usd: dict) -> str:
    """The uv primvar the bound material's UsdPrimvarReader reads (what an engine samples maps
    with), "st" when no texture names one."""
    for info in (usd.get("textures") or {}).values():
        if isinstance(info.get("st_primvar"), str) and info["st_primvar"]:
            return info["st_primvar"]
    return "st"


def resolve_input(entry_input: str, out_dir: Path, absolute: str | None = None,
                  from_manifest: str | None = None) -> tuple[Path | None, str]:
    """The hi-poly file the manifest names: its ``input_from_manifest`` relative to OUT (the
    manifest's folder), then ``input_absolute``, then ``input`` itself: absolute, else relative to
    the cwd, OUT's parent or OUT (manifests written before the first two keys existed)."""
    if from_manifest and (out_dir / from_manifest).is_file():
        return Path(os.path.normpath(out_dir / from_manifest)), ""
    if absolute and Path(absolute).is_file():
        return Path(absolute), ""
    p = Path(entry_input)
    if p.is_absolute():
        return (p, "") if p.is_file() else (None, f"hi-poly input {p} not found")
    for base, label in ((Path.cwd(), "cwd"), (out_dir.parent, "OUT/.."), (out_dir, "OUT")):
        q = base / p
        if q.is_file():
            note = "" if label == "cwd" else f"manifest input path {entry_input!r} is relative; found it relative to {label}"
            return q, note
    return None, (f"hi-poly input {entry_input!r} not found (relative manifest paths are tried against the cwd, "
                  f"{out_dir.parent} and {out_dir})")


def _read_texture(kind: str, info: dict | None) -> TextureFile | None:
    if info is None:
        return None
    authored = info.get("file")
    resolved = info.get("resolved")
    if not resolved:
        return TextureFile(kind, authored, None, None, f"texture {authored!r} does not resolve")
    path = Path(resolved)
    try:
        data = read_image(path)
    except OSError as exc:
        return TextureFile(kind, authored, path, None, f"cannot read {path.name}: {exc}")
    return TextureFile(kind, authored, path, np.asarray(data, np.float32))


def _environment_files(folder: Path, name: str, record: dict | None) -> dict[int, dict[str, Path]]:
    """{level: {face: path}} of the cube-map faces beside the asset (explicit names first, then a glob)."""
    candidates: list[Path] = []

    def walk(v):
        if isinstance(v, str) and _FACE_RE.search(Path(v).name):
            p = Path(v)
            candidates.append(p if p.is_absolute() else folder / p)
        elif isinstance(v, dict):
            for x in v.values():
                walk(x)
        elif isinstance(v, (list, tuple)):
            for x in v:
                walk(x)

    walk(record or {})
    if not candidates and folder.is_dir():
        candidates = sorted(p for p in folder.iterdir() if p.name.startswith(f"{name}_env") and _FACE_RE.search(p.name))
    by_key: dict[tuple, dict[str, Path]] = {}
    for p in candidates:
        if not p.is_file():
            continue
        m = _FACE_RE.search(p.name)
        face = m.group(1).lower()
        rest = p.name[: m.start(1)] + p.name[m.end(1):]
        lm = _LEVEL_RE.search(rest[len(name) + 4:]) if rest.startswith(f"{name}_env") else _LEVEL_RE.search(rest)
        key = int(lm.group(1)) if lm else -1
        by_key.setdefault(key, {})[face] = p
    # key -1 (no level tag) is level 0 unless a tagged level 0 exists
    levels: dict[int, dict[str, Path]] = {}
    if -1 in by_key:
        levels[0] = by_key.pop(-1)
        by_key = {k + (1 if 0 in by_key else 0): v for k, v in by_key.items()}
    levels.update(by_key)
    return dict(sorted(levels.items()))


def load_environment(folder: Path, name: str, record: dict | None) -> tuple[tuple | None, list[str], str]:
    """(levels, files, note): the cube map as (6, s, s, 3) float32 levels (raw), complete levels only.

    Levels are ordered by size (largest first) and kept while each is half the previous one —
    what the renderer's mip chain needs; anything else is noted and left out.
    """
    if record is not None and record.get("baked") is False:
        return None, [], f"environment not baked: {record.get('reason', 'no reason given')}"
    files = _environment_files(folder, name, record)
    if not files:
        if record is not None and record.get("baked"):
            return None, [], "manifest says the environment is baked but no <asset>_env_<face> files were found"
        return None, [], "no environment (no cube-map faces beside the asset)"
    levels, used, notes = [], [], []
    for lvl, faces in files.items():
        if set(faces) != set(CUBE_FACES):
            notes.append(f"level {lvl} incomplete ({', '.join(sorted(faces))})")
            continue
        arrays = []
        for f in CUBE_FACES:
            a = read_image(faces[f])
            if a.shape[2] == 1:
                a = np.repeat(a, 3, axis=2)
            arrays.append(a[..., :3])
            used.append(str(faces[f]))
        shapes = {a.shape for a in arrays}
        if len(shapes) != 1 or arrays[0].shape[0] != arrays[0].shape[1]:
            notes.append(f"level {lvl} faces differ in size or are not square: {sorted(shapes)}")
            continue
        levels.append(np.stack(arrays))
    levels.sort(key=lambda a: -a.shape[1])
    chain = levels[:1]
    for a in levels[1:]:
        if a.shape[1] == max(chain[-1].shape[1] // 2, 1):
            chain.append(a)
        else:
            notes.append(f"level of size {a.shape[1]} does not halve {chain[-1].shape[1]}: not used")
    if not chain:
        return None, used, "; ".join(notes) or "no complete cube-map level"
    return tuple(chain), used, "; ".join(notes)


def _light_from_record(rec: dict, centre: np.ndarray, notes: list[str], i: int) -> Light | None:
    color = np.asarray(rec.get("color") or (1.0, 1.0, 1.0), np.float64) * float(rec.get("intensity", 1.0) or 0.0)
    kind = rec.get("type", "directional")
    if kind == "directional" and rec.get("direction") is not None:
        d = np.asarray(rec["direction"], np.float64)
    elif rec.get("position") is not None:
        d = np.asarray(rec["position"], np.float64) - centre
        dist = float(np.linalg.norm(d))
        if dist <= 0:
            notes.append(f"light {i}: point light at the asset centre: ignored")
            return None
        color = color / dist ** 2
        notes.append(f"light {i}: point light approximated as directional from the bbox centre "
                     f"(distance {dist:.3g}, intensity / d^2)")
    else:
        notes.append(f"light {i}: neither direction nor position: ignored")
        return None
    if not np.isfinite(d).all() or not np.linalg.norm(d) > 0:
        notes.append(f"light {i}: bad direction {d.tolist()}: ignored")
        return None
    return Light(direction=tuple(d), color=tuple(color), casts_shadows=bool(rec.get("casts_shadows", False)))


def scene_from_entry(entry: dict, lo: np.ndarray, hi: np.ndarray) -> SceneSpec:
    """The validator's scene for one manifest entry (see the module docstring)."""
    rec = entry.get("scene")
    centre = (np.asarray(lo) + np.asarray(hi)) / 2.0
    if not isinstance(rec, dict):
        key = Light(direction=LIGHT["direction"].default, color=LIGHT["color"].default, casts_shadows=True)
        return SceneSpec((key,), True, None, "default",
                         ["no scene in the manifest: default key light (azimuth 30, elevation 50, casts shadows) "
                          "and a ground plane at the asset's lowest point"])
    notes: list[str] = []
    lights = []
    for i, lr in enumerate(rec.get("lights") or []):
        light = _light_from_record(lr, centre, notes, i)
        if light is not None:
            lights.append(light)
    if len(lights) > 4:
        notes.append(f"{len(lights)} lights: only the first 4 are rendered")
        lights = lights[:4]
    g = rec.get("ground") or {}
    enabled = bool(g.get("enabled", True))
    gy = g.get("height")
    return SceneSpec(tuple(lights), enabled, float(gy) if gy is not None else None, "manifest", notes)


def load_asset(out_dir: Path, name: str, entry: dict, meanwhile=None) -> AssetInputs:
    """Read everything of one built asset (never raises for a broken asset: errors are recorded).

    meanwhile: a callable run once while the textures decode (on threads that release the GIL),
    for work the caller needs anyway that can use the time (an error in it is ignored here)."""
    from pipeline.export.usd import read_asset_usd

    out_dir = Path(out_dir)
    rel = entry.get("output") or f"{name}/{name}.usd"
    usd_path = out_dir / rel
    inputs = AssetInputs(name=name, folder=usd_path.parent, entry=entry, settings=dict(entry.get("settings") or {}),
                         usd_path=usd_path)
    if entry.get("input"):
        inputs.hi_path, inputs.hi_path_note = resolve_input(entry["input"], out_dir, entry.get("input_absolute"),
                                                            entry.get("input_from_manifest"))
    else:
        inputs.hi_path_note = "the manifest names no input"
    if not usd_path.is_file():
        inputs.usd_error = f"{rel} not found"
        return inputs
    try:
        inputs.usd = read_asset_usd(usd_path)
        geometry, inputs.stage = read_composed(usd_path, _built_meters_per_unit(inputs.settings),
                                               _st_primvar(inputs.usd))
    except Exception as exc:  # ExportError, pxr errors, a topology that does not fit: unreadable
        inputs.usd, inputs.usd_error = None, f"cannot read {rel}: {exc}"
        return inputs
    inputs.notes += inputs.stage.get("notes", [])
    if geometry is None:
        inputs.usd, inputs.usd_error = None, f"{rel}: {inputs.stage['error']}"
        return inputs
    inputs.usd.update(geometry)  # what engines draw, in the hi-poly's frame (validator/composed.py)
    # decoded on threads at once: OpenImageIO releases the GIL, so the decodes overlap. Only now,
    # with pxr loaded (read_asset_usd above): pxr's libraries drop and retake the GIL in their
    # load-time initialisers, under the dynamic loader's lock, and a thread holding the GIL that
    # frees its first OpenImageIO image asks for that lock (a thread-local destructor), so
    # decodes started before pxr's import can deadlock the process with it
    # (tests/test_stage.py::test_textures_decode_after_pxr_is_loaded)
    import concurrent.futures as cf

    kinds = TEXTURE_KINDS
    with cf.ThreadPoolExecutor(max_workers=len(kinds)) as pool:
        reading = [pool.submit(_read_texture, kind, inputs.usd["textures"].get(kind)) for kind in kinds]
        if meanwhile is not None:
            try:
                meanwhile()
            except Exception:  # the caller meets it again where it needs the work
                pass
        read = [r.result() for r in reading]
    for kind, t in zip(kinds, read):
        if t is not None:
            inputs.textures[kind] = t
    env_record = entry.get("environment") if isinstance(entry.get("environment"), dict) else None
    try:
        inputs.environment, inputs.environment_files, inputs.environment_note = load_environment(
            inputs.folder, name, env_record)
    except OSError as exc:
        inputs.environment, inputs.environment_note = None, f"cannot read the cube map: {exc}"
    pts = inputs.points
    finite = np.isfinite(pts).all(axis=1)
    lo = pts[finite].min(axis=0) if finite.any() else np.zeros(3)
    hi = pts[finite].max(axis=0) if finite.any() else np.ones(3)
    inputs.scene = scene_from_entry(entry, lo, hi)
    return inputs


# --------------------------------------------------------------------------- sanitised render data


def _finite_or(a: np.ndarray, fill) -> tuple[np.ndarray, int]:
    a = np.asarray(a, np.float32)
    bad = ~np.isfinite(a)
    if not bad.any():
        return a, 0
    out = a.copy()
    out[bad] = np.broadcast_to(np.asarray(fill, np.float32), out.shape)[bad] if np.ndim(fill) else fill
    return out, int(bad.any(axis=-1).sum() if out.ndim == 3 else bad.sum())


def render_mesh(inputs: AssetInputs) -> tuple[RenderMesh, list[str]]:
    """The lo-poly as the renderer needs it (non-finite values replaced, each replacement noted)."""
    d = inputs.usd
    notes = []
    points, n = _finite_or(d["points"], 0.0)
    if n:
        notes.append(f"{n} non-finite point coordinates replaced by 0 for rendering")
    normals = d.get("corner_normals")
    if normals is None:
        fp = points.astype(np.float64)[inputs.faces]
        fn = np.cross(fp[:, 1] - fp[:, 0], fp[:, 2] - fp[:, 0])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
        normals = np.repeat(fn[:, None], 3, axis=1)
        notes.append("the USD mesh has no normals: face normals used for rendering")
    normals, n = _finite_or(normals, (0.0, 1.0, 0.0))
    if n:
        notes.append(f"{n} non-finite corner normals replaced for rendering")
    uvs, tangents = d.get("corner_uvs"), d.get("corner_tangents")
    if uvs is not None:
        uvs, n = _finite_or(uvs, 0.0)
        if n:
            notes.append(f"{n} non-finite corner uvs replaced for rendering")
    if tangents is not None:
        tangents, n = _finite_or(tangents, (1.0, 0.0, 0.0, 1.0))
        if n:
            notes.append(f"{n} non-finite corner tangents replaced for rendering")
        if uvs is None:
            tangents = None
    faces = inputs.faces
    if d.get("double_sided"):
        faces, normals, uvs, tangents = double_sided_corners(faces, normals, uvs, tangents)
        notes.append("doubleSided: back faces drawn as engines draw them (reversed, normals negated)")
    mesh = RenderMesh.from_corners(points, faces, normals, uvs, tangents,
                                   translate=d.get("translate", (0.0, 0.0, 0.0)))
    return mesh, notes


def double_sided_corners(faces, normals, uvs=None, tangents=None):
    """The triangles and their per-corner data followed by their back faces: winding reversed,
    normals negated, tangents kept with the bitangent sign negated (the bitangent stays put)."""
    rev = [0, 2, 1]
    back_t = None
    if tangents is not None:
        back_t = np.array(tangents[:, rev])
        back_t[..., 3] *= -1.0
    return (np.concatenate([faces, faces[:, rev]]), np.concatenate([normals, -normals[:, rev]]),
            None if uvs is None else np.concatenate([uvs, uvs[:, rev]]),
            None if tangents is None else np.concatenate([tangents, back_t]))


def material_params(inputs: AssetInputs) -> dict:
    """Blinn-Phong parameters of the bound material (USD values; the same for reference and candidate)."""
    from .scene import phong_exponent_and_reflectivity

    d = inputs.usd
    surface = (d.get("material") or {}).get("surface", {})
    shininess, reflectivity = phong_exponent_and_reflectivity(d)
    return dict(diffuse=tuple(surface.get("diffuseColor") or MATERIAL["diffuse"].default),
                specular=tuple(surface.get("specularColor") or MATERIAL["specular"].default),
                shininess=float(max(shininess, 0.0)), reflectivity=float(np.clip(reflectivity, 0.0, 1.0)))


def sanitised_environment(env) -> tuple[tuple | None, int]:
    if env is None:
        return None, 0
    out, bad = [], 0
    for lvl in env:
        a, n = _finite_or(lvl, 0.0)
        out.append(np.maximum(a, 0.0))
        bad += n
    return tuple(out), bad


def candidate_material(inputs: AssetInputs, space: str = "tangent", with_environment: bool = True,
                       base_color: bool = True, occlusion: bool = True) -> tuple[Material, list[str]]:
    """The lo-poly's material with its maps (non-finite texels replaced: 0.5 normals, 0 height).

    base_color / occlusion: also the textures the bound material wires to diffuseColor /
    occlusion (read_asset_usd's "base_color" / "occlusion", the files load_asset read), decoded
    as their UsdUVTexture says (scene.decode_base_color: sRGB -> linear once, then scale / bias;
    scene.decode_occlusion); a texture that did not read is left out (the renderer then draws the
    material's constant, as an engine draws a missing texture's fallback)."""
    notes = []
    params = material_params(inputs)
    key = "normal" if space == "tangent" else "object_normal"
    normal = height = None
    t = inputs.textures.get(key)
    if t is not None and t.ok:
        normal, n = _finite_or(t.data[..., :3] if t.data.shape[2] >= 3 else np.repeat(t.data[..., :1], 3, 2), 0.5)
        if n:
            notes.append(f"{n} non-finite {key} texels replaced by 0.5 for rendering")
    h = inputs.textures.get("height")
    if h is not None and h.ok:
        height, n = _finite_or(h.data[..., 0], 0.0)
        if n:
            notes.append(f"{n} non-finite height texels replaced by 0 for rendering")
    env = None
    if with_environment:
        env, n = sanitised_environment(inputs.environment)
        if n:
            notes.append(f"{n} non-finite cube-map texels replaced by 0 for rendering")
    d = inputs.usd
    base = occ = None
    info = (d.get("textures") or {})
    b = inputs.textures.get("base_color")
    if base_color and b is not None and b.ok:
        i = info.get("base_color") or {}
        base = decode_base_color(b.data, i.get("sourceColorSpace"), i.get("scale"), i.get("bias"))
        n = int((~np.isfinite(b.data)).any(axis=-1).sum())
        if n:
            notes.append(f"{n} non-finite base-colour texels replaced by 0 for rendering")
    o = inputs.textures.get("occlusion")
    if occlusion and o is not None and o.ok:
        i = info.get("occlusion") or {}
        occ = decode_occlusion(o.data, i.get("scale"), i.get("bias"))
        n = int((~np.isfinite(o.data[..., 0])).sum())
        if n:
            notes.append(f"{n} non-finite occlusion texels replaced by 1 for rendering")
    mat = Material(normal_map=normal, normal_map_space=space, height_map=height, base_color_map=base,
                   occlusion_map=occ,
                   height_scale=float(d["height_scale"]) if d.get("height_scale") is not None else 1.0,
                   height_bias=float(d["height_bias"]) if d.get("height_bias") is not None else 0.0,
                   environment=env, **params)
    return mat, notes


def reference_material(inputs: AssetInputs, with_environment: bool = True) -> Material:
    """The same surface without maps (the hi-poly's geometry carries the detail)."""
    env = sanitised_environment(inputs.environment)[0] if with_environment else None
    return Material(environment=env, **material_params(inputs))


# --------------------------------------------------------------------------- hi-poly reference


@dataclass
class Reference:
    """The hi-poly input as loaded by the pipeline, with crease-split corner normals.

    ``render`` carries the file's vertex colours (RenderMesh.colors, linear) when it has them and,
    when it has base-colour textures, their uvs (RenderMesh.uvs): one texture in ``texture``
    (pipeline.mesh.appearance.SurfaceTexture: sRGB texels, linear factor, wrap modes), or several in
    ``textures``, one per part of the file (a face's part is its corner 0's texture, as the bake
    samples it), with ``render``'s triangles grouped by part (RenderMesh.parts); one GPU vertex per
    smoothing group and input vertex, so colour and uv seams stay sharp. ``plain_render`` is the
    same mesh without colours and uvs. ``textured``: the file has base-colour textures.
    """

    positions: np.ndarray  # (n, 3) float64, Y up
    faces: np.ndarray  # (m, 3) int64
    corner_normals: np.ndarray  # (m, 3, 3) float32 (settings.crease_angle, as the baker used)
    render: RenderMesh
    load_s: float
    cached: bool
    boundary_length: float = 0.0  # total length of its open boundary edges
    non_manifold: int = 0  # edges with more than two faces or two faces wound the same way
    textured: bool = False
    texture: SurfaceTexture | None = None
    textures: tuple = ()  # SurfaceTexture per part of ``render`` when there are several
    _plain: RenderMesh | None = field(default=None, init=False, repr=False)

    @property
    def plain_render(self) -> RenderMesh:
        """``render`` without vertex colours and uvs (the same object when it has neither)."""
        if self.render.colors is None and self.render.uvs is None:
            return self.render
        if self._plain is None:
            from dataclasses import replace

            self._plain = replace(self.render, colors=None, uvs=None, parts=None)
        return self._plain

    def base_color_material(self, **params) -> Material:
        """The Material (Blinn-Phong ``params``) that draws ``texture`` as the albedo (decoded from
        sRGB, times the factor's rgb, its wrap modes) — or ``textures``, each on its part —, or
        without a map when there is none."""
        if self.textures:
            return Material(base_color_parts=tuple(_linear_albedo(t) for t in self.textures), **params)
        if self.texture is None:
            return Material(**params)
        rgb, wrap = _linear_albedo(self.texture)
        return Material(base_color_map=rgb, base_color_wrap=wrap, **params)


def _linear_albedo(t: SurfaceTexture) -> tuple[np.ndarray, tuple[str, str]]:
    """(linear RGB texels times the factor's rgb, (wrap along u, wrap along v)) of a hi-poly texture."""
    rgb = SRGB_TO_LINEAR.astype(np.float32)[np.asarray(t.texels)[..., :3]] * np.asarray(t.factor[:3], np.float32)
    return rgb, (WRAP_NAMES[t.wrap_s], WRAP_NAMES[t.wrap_t])


def _cache_root(cache_dir: str) -> Path | None:
    if cache_dir.lower() == "none":
        return None
    if cache_dir:
        return Path(cache_dir)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "lopoly" / "validate"


def _file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def in_drawing_order(render: RenderMesh) -> RenderMesh:
    """``render`` with its triangles in the Morton order of their centroids (within each of its
    parts), its vertices as they are. The same triangles, so the same image (a pixel two triangles
    reach at exactly the same depth aside); GL's vertex stage (llvmpipe's draw module shades the
    distinct vertices of each run of indices once) reuses far more of its shaded vertices when
    neighbouring triangles come together than in a file's own order."""
    from pipeline.compute.queries import default_workers
    from pipeline.mesh.ordering import morton_face_keys

    idx = render.indices
    if idx.shape[0] < 2:
        return render
    # the Morton codes of the centroids (compiled, on the process's threads), each with its face's
    # number in the low bits: sorting each part's keys is the stable order of its codes
    keys, shift = morton_face_keys(render.positions.astype(np.float64), idx.astype(np.int64), default_workers(), 1 << 15)
    parts = render.parts if render.parts is not None else np.array([0, idx.shape[0]])
    for a, b in zip(parts[:-1], parts[1:]):
        keys[a:b].sort()
    return replace(render, indices=idx[keys & ((1 << shift) - 1)])


def welded_render_mesh(positions: np.ndarray, faces: np.ndarray, corner_normals: np.ndarray,
                       smooth_group: np.ndarray, colors: np.ndarray | None = None, uvs: np.ndarray | None = None,
                       source_corners: np.ndarray | None = None, parts: np.ndarray | None = None) -> RenderMesh:
    """RenderMesh of a mesh whose corners are grouped: one GPU vertex per smoothing group.

    (pipeline/surface/normals.py's groups are sets of corners of one vertex joined through smooth
    edges, sharing one normal — a far cheaper weld than comparing every attribute's bits.)
    colors (n_in, 3|4) linear and / or uvs (n_in, 2) per input vertex, with source_corners (m, 3)
    the input vertex of each corner (pipeline.mesh.appearance.Appearance colors / uvs / corners):
    one GPU vertex per (smoothing group, input vertex), carrying that vertex's RGB / uv.
    parts: RenderMesh.parts of the faces (given in part order), or None.
    """
    p = np.asarray(positions, np.float64)
    used = p[used_rows(p.shape[0], faces)]
    centre = np.add(*bounds(used)) / 2.0
    group = np.asarray(smooth_group, np.int64).reshape(-1)
    key = group
    if colors is not None or uvs is not None:
        source = np.asarray(source_corners, np.int64).reshape(-1)
        key = group * (int(source.max()) + 1) + source
    if key is group and key.size and key.min() >= 0 and key.max() < 4 * key.size:
        # small non-negative ids (hi_corner_normals' groups): numbered in id order in linear time,
        # each vertex read from one of its group's corners (they share the vertex and the normal)
        present = np.zeros(int(key.max()) + 1, bool)
        present[key] = True
        inverse = (np.cumsum(present) - 1)[key]
        first = np.empty(int(inverse.max()) + 1, np.int64)
        first[inverse] = np.arange(key.size)
    else:
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    verts = (p - centre)[np.asarray(faces).reshape(-1)[first]]
    normals = np.asarray(corner_normals, np.float64).reshape(-1, 3)[first]
    rgb = None if colors is None else np.asarray(colors, np.float32)[source[first], :3]
    st = None if uvs is None else np.asarray(uvs, np.float64)[source[first]]
    return RenderMesh(positions=verts, normals=normals, uvs=st, tangents=None,
                      indices=inverse.reshape(-1, 3), translate=tuple(centre), colors=rgb, parts=parts)


def load_reference(path: Path, up_axis: str, crease_angle: float, cache_dir: str = "") -> Reference:
    """The hi-poly mesh (pipeline.mesh.load.load_mesh, with its appearance) with crease-split normals
    (pipeline.bake.maps.hi_corner_normals, as the bake computes them) and its vertex colours (see
    Reference), cached by content hash.

    The cache key is sha256(input bytes) + up axis + crease angle + REFERENCE_CACHE_VERSION;
    an unreadable or stale cache entry is rebuilt.
    """
    import time

    t0 = time.perf_counter()
    root = _cache_root(cache_dir)
    folder = None
    if root is not None:
        key = hashlib.sha256(f"{_file_hash(path)}|{up_axis}|{crease_angle!r}|{REFERENCE_CACHE_VERSION}".encode()).hexdigest()
        folder = root / key[:32]
        cached = _cached_reference(folder)
        if cached is not None:
            return replace(cached, load_s=time.perf_counter() - t0)
    from pipeline.bake.maps import hi_corner_normals
    from pipeline.compute.queries import default_workers
    from pipeline.mesh.load import load_mesh

    mesh, _ = load_mesh(Path(path), up_axis, appearance=True)  # the same positions and faces either way
    look = mesh.appearance
    # the baker's own corner normals of the hi-poly (compiled; normals.corner_normals' groups)
    normals, smooth_group = hi_corner_normals(mesh.positions, mesh.faces, float(crease_angle), default_workers(),
                                              groups=True)
    normals32 = normals.astype(np.float32)
    colors = look.colors if look is not None else None
    textured = bool(look is not None and look.textured)
    drawn = tuple(look.textures) if textured else ()
    uvs = look.uvs if textured else None
    faces, corners, parts = mesh.faces, look.corners if look is not None else None, None
    if len(drawn) > 1:  # the faces grouped by part (their corner 0's texture, as the bake reads it)
        part = np.asarray(look.material, np.int64)[corners[:, 0]]
        order = np.argsort(part, kind="stable")
        faces, corners, normals, smooth_group = faces[order], corners[order], normals[order], smooth_group[order]
        parts = np.concatenate([[0], np.cumsum(np.bincount(part, minlength=len(drawn)))])
    render = in_drawing_order(welded_render_mesh(mesh.positions, faces, normals, smooth_group, colors, uvs, corners,
                                                 parts))
    boundary, non_manifold, _ = G.boundary_length(mesh.positions, mesh.faces)
    ref = Reference(mesh.positions, mesh.faces, normals32, render, time.perf_counter() - t0, False, boundary,
                    non_manifold, textured, drawn[0] if len(drawn) == 1 else None, drawn if len(drawn) > 1 else ())
    if folder is not None:
        _cache_reference(folder, ref, drawn)
    return ref


# A cached reference is a folder of .npy files (opened memory-mapped: a page is read when it is
# used, from the page cache after the first run) and REFERENCE_META, written last: a folder
# without it is unfinished and is rebuilt.
REFERENCE_META = "meta.json"


def _cached_reference(folder: Path) -> "Reference | None":
    """The Reference cached in ``folder`` (arrays read-only, memory-mapped), or None when there is
    none or it cannot be read."""
    import json

    try:
        meta = json.loads((folder / REFERENCE_META).read_text())

        def arr(name):
            return np.load(folder / f"{name}.npy", mmap_mode="r") if name in meta["arrays"] else None

        render = RenderMesh(positions=arr("r_pos"), normals=arr("r_nrm"), uvs=arr("r_uv"), tangents=None,
                            indices=arr("r_idx"), translate=tuple(meta["translate"]), colors=arr("r_col"),
                            parts=arr("r_parts"))
        drawn = tuple(SurfaceTexture(arr(f"t_texels{i}"), tuple(t["factor"]), int(t["wrap"][0]), int(t["wrap"][1]))
                      for i, t in enumerate(meta["textures"]))
        return Reference(arr("positions"), arr("faces"), arr("corner_normals"), render, 0.0, True,
                         float(meta["boundary_length"]), int(meta["non_manifold"]), bool(meta["textured"]),
                         drawn[0] if len(drawn) == 1 else None, drawn if len(drawn) > 1 else ())
    except (OSError, ValueError, KeyError, TypeError, IndexError):  # none, unfinished or foreign: rebuilt
        return None


def _cache_reference(folder: Path, ref: "Reference", drawn: tuple) -> None:
    """Write ``ref`` to ``folder`` as _cached_reference reads it: into a private folder renamed into
    place when complete (a concurrent writer's folder, if first, is kept); the cache's .npz entries
    of earlier versions are removed. A cache that cannot be written only costs the next run the
    rebuild."""
    import json
    import shutil

    render = ref.render
    arrays = {"positions": ref.positions, "faces": ref.faces, "corner_normals": ref.corner_normals,
              "r_pos": render.positions, "r_nrm": render.normals, "r_idx": render.indices,
              "r_uv": render.uvs, "r_col": render.colors, "r_parts": render.parts}
    arrays.update({f"t_texels{i}": t.texels for i, t in enumerate(drawn)})
    arrays = {k: v for k, v in arrays.items() if v is not None}
    meta = {"arrays": sorted(arrays), "translate": [float(x) for x in render.translate],
            "boundary_length": float(ref.boundary_length), "non_manifold": int(ref.non_manifold),
            "textured": bool(ref.textured),
            "textures": [{"factor": [float(x) for x in t.factor], "wrap": [int(t.wrap_s), int(t.wrap_t)]} for t in drawn]}
    tmp = folder.with_name(f".{folder.name}.{os.getpid()}")
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        for name, a in arrays.items():
            np.save(tmp / f"{name}.npy", np.ascontiguousarray(a))
        (tmp / REFERENCE_META).write_text(json.dumps(meta))
        shutil.rmtree(folder, ignore_errors=True)  # an unfinished folder of an earlier run
        os.rename(tmp, folder)
        for stale in folder.parent.glob("*.npz"):  # the single-file entries of cache versions before 6
            stale.unlink(missing_ok=True)
    except OSError:
        pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bbox_diagonal(points: np.ndarray) -> float:
    p = np.asarray(points, np.float64)
    p = p[np.isfinite(p).all(axis=1)]
    return float(np.linalg.norm(extent(p))) if len(p) else 1.0


__all__ = ["AssetInputs", "SceneSpec", "TextureFile", "Reference", "load_asset", "load_reference", "render_mesh",
           "candidate_material", "reference_material", "material_params", "scene_from_entry", "load_environment",
           "resolve_input", "welded_render_mesh", "double_sided_corners", "bbox_diagonal", "CUBE_FACES"]
