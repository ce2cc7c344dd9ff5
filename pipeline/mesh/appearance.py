"""The hi-poly's appearance as read from its file: vertex colours, UVs and base-colour textures.

Everything is kept per *input vertex* (the vertex of the file as its reader gives it: trimesh
splits a vertex at every UV seam, a PLY's vertex is its own record) and reached from the cleaned
mesh's faces through ``Appearance.corners``, the input vertex of each corner. The hygiene welds
positions, drops faces and reorders them; it carries ``corners`` row for row with the faces, so
no colour or UV is ever merged with another: two coincident input vertices of different colours
(a colour seam) stay two colours on their own corners, however the positions are welded.

Colours are linear floats: 8-bit colours of PLY and OBJ files are display (sRGB) values and are
decoded; glTF's ``COLOR_0`` is linear by the glTF spec (trimesh hands it over as 8-bit). Textures
are kept as their 8-bit sRGB texels with a linear RGBA factor (glTF ``baseColorFactor``); whoever
filters them decodes each tap (``SRGB_TO_LINEAR``) before filtering.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

# sampler wrap modes as the bake kernels take them, and their glTF sampler codes
WRAP_REPEAT, WRAP_CLAMP, WRAP_MIRROR = 0, 1, 2
GLTF_WRAP = {10497: WRAP_REPEAT, 33071: WRAP_CLAMP, 33648: WRAP_MIRROR}
WRAP_NAMES = {WRAP_REPEAT: "repeat", WRAP_CLAMP: "clamp", WRAP_MIRROR: "mirror"}


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """The sRGB transfer function's inverse (IEC 61966-2-1) on values in [0, 1]."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """The sRGB transfer function on linear values (clipped to [0, 1])."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1.0 / 2.4) - 0.055)


SRGB_TO_LINEAR = srgb_to_linear(np.arange(256) / 255.0)  # (256,) float64: an 8-bit sRGB texel's linear value


@dataclass(frozen=True)
class SurfaceTexture:
    """One material's base colour: texels (h, w, 4) uint8 sRGB-encoded RGBA, row 0 = the top
    (v = 1), times ``factor`` (4,) linear RGBA; wrap modes along u (s) and v (t)."""

    texels: np.ndarray
    factor: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    wrap_s: int = WRAP_REPEAT
    wrap_t: int = WRAP_REPEAT


@dataclass(frozen=True)
class Appearance:
    """Per-input-vertex appearance of a mesh and the map from its corners to it.

    corners: (m, 3) int64, row f = the input vertices of the mesh's face f (rows follow the faces).
    colors: (n_in, 4) float32 linear RGBA per input vertex, or None.
    uvs: (n_in, 2) float64 per input vertex (origin lower-left), or None; with ``material``
    (n_in,) int32 the index of its vertex's texture in ``textures`` (one per part of the file).
    Base colour at a surface point = texture(uv) * colour, each factor 1 when absent.
    normals: (n_in, 3) float64 unit normals the file gives per input vertex (OBJ ``vn``, PLY
    ``nx ny nz``, glTF ``NORMAL``), in the mesh's frame, or None; read only when asked for (a
    hand-made lo-poly's authored shading).
    """

    corners: np.ndarray
    colors: np.ndarray | None = None
    uvs: np.ndarray | None = None
    material: np.ndarray | None = None
    textures: tuple[SurfaceTexture, ...] = ()
    normals: np.ndarray | None = None

    @property
    def textured(self) -> bool:
        return self.uvs is not None and len(self.textures) > 0

    def take_faces(self, rows: np.ndarray) -> "Appearance":
        """The same appearance for the faces ``rows`` of the mesh (a selection or a permutation:
        face indices or a boolean mask)."""
        rows = np.asarray(rows)
        if rows.dtype == np.bool_:
            rows = np.flatnonzero(rows)
        # np.take gathers whole rows (faster than indexing the (m, 3) array by an index array)
        return replace(self, corners=np.take(self.corners, rows, axis=0))

    def with_normals(self, normals: np.ndarray | None) -> "Appearance":
        """The same appearance with the file's per-input-vertex normals (or without, for None)."""
        return replace(self, normals=normals)

    def describe(self) -> dict:
        """What the manifest says of it."""
        return {
            "vertex_colors": self.colors is not None,
            "textures": [{"size": [int(t.texels.shape[1]), int(t.texels.shape[0])],
                          "wrap": [WRAP_NAMES[t.wrap_s], WRAP_NAMES[t.wrap_t]]} for t in self.textures]
            if self.textured else [],
        }


def rgba_float(colors: np.ndarray, srgb: bool) -> np.ndarray:
    """(n, 3|4) unsigned integer (full scale = the type's maximum: 255 for 8 bits) or [0, 1] float
    colours -> (n, 4) float32 linear RGBA (alpha stays linear); srgb: the RGB values are display
    values, decoded."""
    colors = np.asarray(colors)
    if colors.ndim != 2 or colors.shape[1] not in (3, 4):
        raise ValueError(f"colours of shape {colors.shape}: expected (n, 3) or (n, 4)")
    if colors.dtype.kind in "ui":
        full = 255 if colors.dtype.kind == "i" else np.iinfo(colors.dtype).max  # signed: trimesh's int colours
        c = np.clip(colors.astype(np.float64) / full, 0, 1)
    else:
        c = np.clip(colors.astype(np.float64), 0, 1)
    out = np.ones((c.shape[0], 4))
    out[:, :3] = srgb_to_linear(c[:, :3]) if srgb else c[:, :3]
    if c.shape[1] == 4:
        out[:, 3] = c[:, 3]
    return out.astype(np.float32)


def pack_textures(textures: tuple[SurfaceTexture, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The textures as the bake kernels read them: (texels (total,) uint8 RGBA runs, info (T, 5)
    int64 offset / height / width / wrap_s / wrap_t, factor (T, 4) float64)."""
    info = np.zeros((len(textures), 5), np.int64)
    factor = np.ones((len(textures), 4))
    runs, offset = [], 0
    for i, t in enumerate(textures):
        h, w = t.texels.shape[:2]
        info[i] = (offset, h, w, t.wrap_s, t.wrap_t)
        factor[i] = t.factor
        runs.append(np.ascontiguousarray(t.texels, dtype=np.uint8).reshape(-1))
        offset += h * w * 4
    texels = np.concatenate(runs) if runs else np.zeros(4, np.uint8)
    return texels, info, factor


# ------------------------------------------------------------ reading it from trimesh's parts
def gltf_material_wraps(path) -> dict[str, tuple[int, int]]:
    """glTF material name -> (wrap_s, wrap_t) of its baseColorTexture's sampler (REPEAT when it
    names none), read from the file's JSON (.gltf, or a .glb's first chunk): trimesh drops samplers.
    {} when the JSON cannot be read (trimesh read the file: every texture then repeats)."""
    import json
    import struct

    try:
        with open(path, "rb") as f:
            head = f.read(20)
            if head[:4] == b"glTF":
                length, kind = struct.unpack_from("<II", head, 12)
                doc = json.loads(f.read(length)) if kind == 0x4E4F534A else {}  # "JSON"
            else:
                doc = json.loads(head + f.read())
        return _material_wraps(doc)
    except (OSError, ValueError, struct.error, TypeError, AttributeError, KeyError, IndexError):
        return {}


def _material_wraps(doc: dict) -> dict[str, tuple[int, int]]:
    """gltf_material_wraps of a parsed glTF JSON document."""
    textures, samplers = doc.get("textures", []), doc.get("samplers", [])
    out = {}
    for i, mat in enumerate(doc.get("materials", [])):
        ref = mat.get("pbrMetallicRoughness", {}).get("baseColorTexture")
        if ref is None or ref.get("index", -1) >= len(textures):
            continue
        s = textures[ref["index"]].get("sampler")
        sampler = samplers[s] if s is not None and s < len(samplers) else {}
        out[mat.get("name", f"material_{i}")] = (GLTF_WRAP.get(sampler.get("wrapS", 10497), WRAP_REPEAT),
                                                  GLTF_WRAP.get(sampler.get("wrapT", 10497), WRAP_REPEAT))
    return out


def _material_texture(material, wraps: dict[str, tuple[int, int]]) -> SurfaceTexture:
    """A trimesh material's base colour (PBRMaterial: baseColorTexture x baseColorFactor;
    SimpleMaterial: its image, else its diffuse colour) as a SurfaceTexture (1x1 white texels
    times the colour when it has no image)."""
    image = getattr(material, "baseColorTexture", None)
    factor = getattr(material, "baseColorFactor", None)
    if image is None and hasattr(material, "image"):
        image = material.image
        factor = None if image is not None else getattr(material, "diffuse", None)
    texels = np.full((1, 1, 4), 255, np.uint8) if image is None else np.asarray(image.convert("RGBA"), dtype=np.uint8)
    f = (1.0, 1.0, 1.0, 1.0)
    if factor is not None:
        f4 = np.ones(4)
        c = np.asarray(factor, dtype=np.float64).reshape(-1)[:4]
        f4[:c.size] = c / 255.0 if np.asarray(factor).dtype.kind in "ui" else c
        if image is None and not hasattr(material, "baseColorFactor"):  # an MTL Kd: a display colour
            f4[:3] = srgb_to_linear(f4[:3])
        f = tuple(float(x) for x in f4)
    ws, wt = wraps.get(getattr(material, "name", None), (WRAP_REPEAT, WRAP_REPEAT))
    return SurfaceTexture(np.ascontiguousarray(texels), f, ws, wt)


def _content_key(t: SurfaceTexture) -> tuple:
    """What makes two textures the same: their texels' digest, factor and wrap modes."""
    import hashlib

    return (hashlib.blake2b(t.texels.tobytes(), digest_size=16).digest(), t.texels.shape, t.factor, t.wrap_s, t.wrap_t)


WHITE = SurfaceTexture(np.full((1, 1, 4), 255, np.uint8))  # the texture of a part without one


def appearance_of_parts(parts: list, faces: np.ndarray, linear_colors: bool,
                        wraps: dict[str, tuple[int, int]] | None = None) -> Appearance | None:
    """The Appearance of trimesh meshes ``parts`` concatenated in order (their vertices one after
    the other, ``faces`` the concatenated faces), or None when none has colours or a material.

    linear_colors: the vertex colours are linear (glTF) rather than display values. A part with
    a material (trimesh's TextureVisuals: the file gave it one) brings one texture; parts without
    UVs read its texel (0, 0), parts without a material a 1x1 white texture; parts without vertex
    colours are white.
    """
    from trimesh.visual import TextureVisuals

    wraps = wraps or {}
    colors, uvs, material, textures = [], [], [], []
    index_of: dict = {}  # texture content -> its index: instances of one mesh (copies in trimesh's dump) share it
    any_color = any_material = False
    for part in parts:
        n = len(part.vertices)
        visual = part.visual
        c = None
        if isinstance(visual, TextureVisuals):
            any_material = True
            c = visual.vertex_attributes.get("color") if hasattr(visual, "vertex_attributes") else None
            uv = getattr(visual, "uv", None)
            uvs.append(np.zeros((n, 2)) if uv is None or len(uv) != n else np.asarray(uv, dtype=np.float64))
            texture = _material_texture(visual.material, wraps) if visual.material is not None else WHITE
            which = index_of.setdefault(_content_key(texture), len(textures))
            if which == len(textures):
                textures.append(texture)
        else:
            if getattr(visual, "kind", None) == "vertex":
                c = visual.vertex_colors
            uvs.append(np.zeros((n, 2)))
            which = index_of.setdefault(_content_key(WHITE), len(textures))
            if which == len(textures):
                textures.append(WHITE)
        material.append(np.full(n, which, np.int32))
        if c is not None and len(c) == n:
            any_color = True
            colors.append(rgba_float(c, srgb=not linear_colors))
        else:
            colors.append(np.ones((n, 4), np.float32))
    if not (any_color or any_material):
        return None
    return Appearance(
        corners=np.ascontiguousarray(faces, dtype=np.int64),
        colors=np.concatenate(colors) if any_color else None,
        uvs=np.concatenate(uvs) if any_material else None,
        material=np.concatenate(material) if any_material else None,
        textures=tuple(textures) if any_material else (),
    )
