#!/usr/bin/env python3
"""Make broken copies of a good lopoly build, one per corruption, to prove the validator catches them.

    python scripts/make_broken_builds.py GOOD_OUT DEST [--only NAME ...] [--assets NAME ...]

For every corruption C this writes ``DEST/C/``: a copy of GOOD_OUT in which every asset the
corruption applies to (or the ``--assets`` given) has had its *files* damaged the way a buggy
exporter / baker / texture tool would damage them — nothing is rebuilt. ``DEST/C/broken.json``
says what was done to which asset and which validator artifacts must be reported for it;
``DEST/index.json`` lists them all. Importable: ``make_broken_builds(good, dest, ...)``.

Corruptions (name: what is done -> artifact the validator must name):

- green_flipped: tangent-space normal map G -> 1 - G -> inverted_green_channel
- tangent_sign_charts: bitangent sign w negated on every other UV chart -> tangent_handedness
- crease_removed: corner normals averaged over each vertex (hard edges smoothed; only assets with
  hard edges: >= 2 % of the corners move by > 20 degrees) -> missing_crease_split
- faceted: corner normals replaced by face normals -> extra_crease_split (skipped where that moves
  fewer than 2 % of the corners by > 5 degrees: an already flat asset does not change)
- padding_removed: every texel the uv triangles do not touch reset to the unbaked background
  (tangent (0.5, 0.5, 1), object 0.5, height of 0 displacement) -> missing_padding
- nan_texels: tangent map re-saved as float EXR with NaN in 1 % of its chart texels, the USD
  re-pointed at it -> nan_texels
- faces_flipped: winding reversed (corner data kept with its vertex) on the UV charts facing the
  front-top, up to ~5 % of the faces -> flipped_faces
- faces_deleted: a connected patch of ~4 % of the faces removed -> missing_faces
- height_scaled: the height map's scale and bias (USD material + texture) multiplied by 2.5 -> height_scale
- uv_flipped_v: v -> 1 - v on every uv (the top-left origin convention bug) -> normal_map_mismatch
- texture_missing: the tangent-space normal map file deleted -> missing_texture
- normal_srgb: tangent-space map texels passed through the sRGB encoding (saved as colour) -> normal_map_encoding
- cubemap_face_rotated: +X face of the environment cube map rotated 90 degrees (only when the
  build has one) -> cubemap_face_orientation

Base colour and occlusion (only assets that bake them):

- base_color_linear: the base-colour map's texels decoded from sRGB and stored as they are, still
  declared sRGB (an exporter writing linear floats into an 8-bit colour file; an engine decodes
  them a second time: too dark) -> base_color_color_space, rendered_base_color_transfer
- base_color_missing: the base-colour map file deleted -> missing_texture, rendered_base_color_missing
- base_color_rb_swapped: the base-colour map's R and B channels exchanged (a BGR writer)
  -> rendered_base_color_channels
- base_color_blank: the base-colour map's texels all white (an exporter that wrote an empty
  image) -> rendered_base_color_missing
- maps_swapped: the base-colour and occlusion textures' files exchanged in the USD -> swapped_maps
- occlusion_unwired: the PreviewSurface's occlusion input disconnected (settings still ask for ao)
  -> map_not_wired
- occlusion_inverted: the occlusion map's texels v -> 1 - v (occluded where open) -> occlusion_mismatch
- gltf_occlusion_dropped: the .glb material's occlusionTexture removed (the USD keeps its map)
  -> gltf_occlusion_texture

USD-level corruptions (the stage an engine composes; arrays untouched):

- holes_hidden: ~10 % of the faces (a connected patch) listed in the mesh's holeIndices -> hidden_faces
- mesh_scaled: an extra xformOp:scale of 1.06 on the mesh -> bounds_mismatch
- extent_stale: the mesh's extent shrunk to half the points' bounds about their centre -> stale_extent
- orientation_left: the mesh's orientation set to leftHanded (every face drawn wound the other way)
  -> flipped_faces
- catmull_clark: the mesh's subdivisionScheme set to catmullClark -> subdivided_mesh
- mesh_proxy: the mesh's purpose set to proxy (a render delegate draws nothing) -> unreadable_usd
- mesh_invisible: the mesh's visibility set to invisible (nothing drawn) -> unreadable_usd
- meters_per_unit_changed: the stage's metersPerUnit authored as a hundredth of the build's (an
  engine draws the asset a hundredth of its size) -> bounds_mismatch
- up_axis_z: the stage's upAxis authored as Z (an engine turns the asset on its side) -> bounds_mismatch
- stage_metrics_removed: metersPerUnit and upAxis cleared from the root layer (an engine guesses
  them) -> stage_metrics_missing
- default_prim_cleared: the root layer's defaultPrim cleared (a reference to the file without a prim
  path brings nothing) -> no_default_prim
- kind_invalid: the root prim's kind set to "mesh", not a model kind -> invalid_kind
- texture_path_absolute: the tangent-space normal map's asset path made absolute (it resolves here,
  not once the folder moves) -> texture_path
- time_sampled: an xformOp:translate of zero on the mesh, authored as time samples at 0 and 1 beside
  its default (nothing moves; an engine's timeline animates it) -> time_samples
- parent_scaled: an xformOp:scale of 1.06 on the root prim, the mesh's parent -> bounds_mismatch
- mesh_deactivated: the mesh prim deactivated (active = false: composed away) -> unreadable_usd
- geometry_missing: the geometry layer behind the root prim's payload deleted -> unreadable_usd
- material_rebound: the mesh bound to a new, empty Material beside the built one -> material_mismatch
- normals_dropped: the mesh's normals interpolation set to vertex while they hold one value per
  corner (an engine drops a primvar whose size does not fit) -> usd_contract
- st_reader_renamed: the material's st primvar name (inputs:frame:stPrimvarName) set to one the mesh
  does not have (an engine samples every map at the reader's fallback uv) -> missing_primvar
- normal_unwired: the PreviewSurface's normal input disconnected (the map is baked and on disk; every
  engine shades without it — on a smooth asset it can even look right) -> map_not_wired
- normal_st_disconnected: the tangent-space normal texture's st input disconnected (an engine samples
  the map at its fallback uv, one texel everywhere) -> map_not_wired

glTF (the .glb beside the USD; only assets that have one):

- gltf_scaled: the .glb's POSITION data scaled by 1.06 about the mesh node's origin, min/max
  updated to match (a file the Khronos validator still accepts) -> gltf_mismatch
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


# --------------------------------------------------------------------------- file helpers


def read_image(path: Path) -> np.ndarray:
    from pipeline.export.images import read_image as _read

    return _read(path)


def write_image(path: Path, pixels: np.ndarray, bits: int = 16, colorspace: str = "raw") -> None:
    from pipeline.export.images import write_image as _write

    _write(path, pixels, bits=bits, colorspace=colorspace)


def write_float_exr(path: Path, pixels: np.ndarray) -> None:
    """A float EXR written as it is — NaN included (pipeline.export.images refuses non-finite pixels)."""
    import OpenImageIO as oiio

    a = np.ascontiguousarray(pixels, dtype=np.float32)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], oiio.FLOAT))
    out.write_image(a)
    out.close()


class UsdEdit:
    """Open an asset's USD for editing its mesh / material attributes; save() writes it back in place."""

    def __init__(self, usd_path: Path):
        from pxr import Sdf, Usd, UsdGeom

        layer = Sdf.Layer.Find(str(usd_path))
        if layer is not None:
            layer.Reload(force=True)
        self.path = usd_path
        self.stage = Usd.Stage.Open(str(usd_path))
        top = self.stage.GetDefaultPrim()
        self.mesh = next(UsdGeom.Mesh(p) for p in Usd.PrimRange(top) if p.IsA(UsdGeom.Mesh))
        self.pv = UsdGeom.PrimvarsAPI(self.mesh)

    # per-corner arrays (faceVarying, as lopoly writes them)
    def get(self, what: str) -> np.ndarray:
        if what == "faces":
            return np.asarray(self.mesh.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
        if what == "points":
            return np.asarray(self.mesh.GetPointsAttr().Get(), np.float64)
        if what == "normals":
            return np.asarray(self.mesh.GetNormalsAttr().Get(), np.float64).reshape(-1, 3, 3)
        if what == "st":
            return np.asarray(self.pv.GetPrimvar("st").Get(), np.float64).reshape(-1, 3, 2)
        if what == "tangents":
            return np.asarray(self.pv.GetPrimvar("tangents").Get(), np.float64).reshape(-1, 3, 4)
        raise KeyError(what)

    def set(self, what: str, value: np.ndarray) -> None:
        from pxr import Vt

        a = np.asarray(value)
        if what == "faces":
            self.mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(a.reshape(-1).astype(np.int32)))
            self.mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(a.shape[0], 3, np.int32)))
        elif what == "normals":
            self.mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(a.reshape(-1, 3).astype(np.float32)))
        elif what == "st":
            self.pv.GetPrimvar("st").Set(Vt.Vec2fArray.FromNumpy(a.reshape(-1, 2).astype(np.float32)))
        elif what == "tangents":
            self.pv.GetPrimvar("tangents").Set(Vt.Vec4fArray.FromNumpy(a.reshape(-1, 4).astype(np.float32)))
        else:
            raise KeyError(what)

    def shader(self, name: str):
        from pxr import Usd, UsdShade

        for p in Usd.PrimRange(self.stage.GetDefaultPrim()):
            if p.GetName() == name and p.IsA(UsdShade.Shader):
                return UsdShade.Shader(p)
        return None

    def material_prim(self):
        from pxr import UsdShade

        mat, _ = UsdShade.MaterialBindingAPI(self.mesh.GetPrim()).ComputeBoundMaterial()
        return mat.GetPrim()

    def save(self) -> None:
        self.stage.GetRootLayer().Save()
        del self.stage


def texture_file(asset_dir: Path, usd: dict, kind: str) -> Path | None:
    info = usd["textures"].get(kind)
    if not info or not info.get("resolved"):
        return None
    return Path(info["resolved"])


def uv_charts(faces: np.ndarray, st: np.ndarray) -> np.ndarray:
    from validator.geometry import uv_charts as _charts

    return _charts(faces, st)


def conservative_coverage(st: np.ndarray, res: int) -> np.ndarray:
    from pipeline.bake.texels import coverage_mask, rasterize_uv

    return coverage_mask(rasterize_uv(st, res, 1, conservative=True))


# --------------------------------------------------------------------------- corruptions
# Each takes (asset_dir, name, usd dict, entry, rng) and returns a description, or None when it
# does not apply to the asset.


def green_flipped(d, name, usd, entry, rng):
    p = texture_file(d, usd, "normal")
    if p is None:
        return None
    img = read_image(p)
    img[..., 1] = 1.0 - img[..., 1]
    write_image(p, img, bits=16)
    return f"{p.name}: green channel inverted"


def tangent_sign_charts(d, name, usd, entry, rng):
    e = UsdEdit(d / f"{name}.usd")
    faces, st, tan = e.get("faces"), e.get("st"), e.get("tangents")
    charts = uv_charts(faces, st)
    ids = np.unique(charts)
    if ids.size < 3:
        return None
    chosen = ids[::2]  # every other chart: seams between flipped and unflipped ones all over
    m = np.isin(charts, chosen)
    tan[m, :, 3] *= -1.0
    e.set("tangents", tan)
    e.save()
    return f"bitangent sign negated on {chosen.size} of {ids.size} charts ({int(m.sum())} triangles)"


def _replace_normals(e, old, new, min_deg: float) -> int | None:
    """Save ``new`` corner normals (m,3,3) in place of ``old`` unless fewer than 2 % of the corners
    turn by more than min_deg (the corruption would change nothing visible: return None)."""
    old = np.asarray(old, np.float64).reshape(new.shape)
    old = old / np.maximum(np.linalg.norm(old, axis=-1, keepdims=True), 1e-30)
    changed = np.degrees(np.arccos(np.clip((new * old).sum(-1), -1, 1))) > min_deg
    if changed.sum() < 0.02 * changed.size:
        return None
    e.set("normals", new)
    e.save()
    return int(changed.sum())


def crease_removed(d, name, usd, entry, rng):
    e = UsdEdit(d / f"{name}.usd")
    faces, n = e.get("faces"), e.get("normals")
    acc = np.zeros((int(faces.max()) + 1, 3))
    np.add.at(acc, faces.reshape(-1), n.reshape(-1, 3))
    avg = acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-12)
    moved = _replace_normals(e, n, avg[faces], 20.0)  # None: no real hard edges, nothing visible to remove
    return None if moved is None else f"corner normals averaged per vertex ({moved} corners moved > 20 deg)"


def faceted(d, name, usd, entry, rng):
    e = UsdEdit(d / f"{name}.usd")
    faces, p = e.get("faces"), e.get("points")
    tri = p[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
    new = np.repeat(fn[:, None], 3, axis=1)
    moved = _replace_normals(e, e.get("normals"), new, 5.0)  # None: already flat (a box-like carrier)
    return None if moved is None else f"corner normals replaced by face normals (flat shading; {moved} corners moved > 5 deg)"


def padding_removed(d, name, usd, entry, rng):
    done = []
    st = np.asarray(usd["corner_uvs"], np.float64)
    for kind in ("normal", "object_normal", "height"):
        p = texture_file(d, usd, kind)
        if p is None:
            continue
        img = read_image(p)
        cov = conservative_coverage(st, img.shape[0])
        if kind == "normal":
            img[~cov] = (0.5, 0.5, 1.0)[: img.shape[2]]
        elif kind == "object_normal":
            img[~cov] = 0.5
        else:
            scale = float(usd.get("height_scale") or 1.0)
            bias = float(usd.get("height_bias") or 0.0)
            img[~cov] = np.clip((0.0 - bias) / scale, 0.0, 1.0) if scale else 0.0
        write_image(p, img, bits=16)
        done.append(p.name)
    return f"texels outside the conservative chart coverage reset to background in {', '.join(done)}" if done else None


def nan_texels(d, name, usd, entry, rng):
    p = texture_file(d, usd, "normal")
    if p is None:
        return None
    img = read_image(p)
    st = np.asarray(usd["corner_uvs"], np.float64)
    cov = conservative_coverage(st, img.shape[0])
    rows, cols = np.nonzero(cov)
    k = max(1, rows.size // 100)
    pick = rng.choice(rows.size, size=k, replace=False)
    img[rows[pick], cols[pick]] = np.nan
    exr = p.with_suffix(".exr")
    write_float_exr(exr, img)
    p.unlink()
    e = UsdEdit(d / f"{name}.usd")
    from pxr import Sdf

    tex = e.shader("NormalTexture")
    tex.GetInput("file").Set(Sdf.AssetPath(f"./{exr.name}"))
    e.save()
    return f"{exr.name}: float EXR with NaN in {k} chart texels (USD re-pointed)"


def faces_flipped(d, name, usd, entry, rng):
    e = UsdEdit(d / f"{name}.usd")
    faces, n, st, tan = e.get("faces"), e.get("normals"), e.get("st"), e.get("tangents")
    charts = uv_charts(faces, st)
    # charts facing the front-top (where the validator's views look from), until ~5 % of the faces
    p = e.get("points")
    tri = p[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ids = np.unique(charts)
    facing = np.array([fn[charts == c].sum(0) @ np.array([0.3, 0.6, 0.75]) / max(np.linalg.norm(fn[charts == c].sum(0)), 1e-30)
                       for c in ids])
    sizes = np.bincount(charts)
    chosen, count = [], 0
    for c in ids[np.argsort(-facing)]:
        if sizes[c] > 0.3 * faces.shape[0]:
            continue
        chosen.append(c)
        count += sizes[c]
        if count >= 0.05 * faces.shape[0]:
            break
    m = np.isin(charts, chosen)
    perm = [0, 2, 1]
    faces[m] = faces[m][:, perm]
    for arr in (n, st, tan):
        arr[m] = arr[m][:, perm]
    e.set("faces", faces)
    e.set("normals", n)
    e.set("st", st)
    e.set("tangents", tan)
    e.save()
    return f"winding reversed on {int(m.sum())} faces ({len(chosen)} charts)"


def _front_patch(e, fraction: float) -> np.ndarray:
    """Indices of a connected patch of ``fraction`` of the faces, grown from the face nearest the
    front-top (where the validator's views look from)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order

    faces, p = e.get("faces"), e.get("points")
    m = faces.shape[0]
    rows = np.repeat(np.arange(m), 3)
    inc = coo_matrix((np.ones(3 * m), (rows, faces.reshape(-1))), shape=(m, int(faces.max()) + 1)).tocsr()
    adj = (inc @ inc.T).tocsr()
    c = p[faces].mean(axis=1)
    lo, hi = p.min(0), p.max(0)
    seed = int(np.argmin(np.linalg.norm(c - ((lo + hi) / 2 + np.array([0, 0.3, 0.5]) * (hi - lo)), axis=1)))
    order = breadth_first_order(adj, seed, directed=False, return_predecessors=False)
    return np.sort(order[: max(1, int(fraction * m))])


def faces_deleted(d, name, usd, entry, rng):
    e = UsdEdit(d / f"{name}.usd")
    faces, n, st, tan = e.get("faces"), e.get("normals"), e.get("st"), e.get("tangents")
    drop = _front_patch(e, 0.04)
    keep = np.setdiff1d(np.arange(faces.shape[0]), drop)
    e.set("faces", faces[keep])
    e.set("normals", n[keep])
    e.set("st", st[keep])
    e.set("tangents", tan[keep])
    e.save()
    return f"{drop.size} connected faces removed"


def height_scaled(d, name, usd, entry, rng, factor: float = 2.5):
    if "height" not in usd["textures"]:
        return None
    from pxr import Gf

    e = UsdEdit(d / f"{name}.usd")
    mat = e.material_prim()
    for attr_name in ("lopoly:heightScale", "lopoly:heightBias"):
        a = mat.GetAttribute(attr_name)
        if a and a.HasAuthoredValue():
            a.Set(float(a.Get()) * factor)
    tex = e.shader("HeightTexture")
    for inp in ("scale", "bias"):
        i = tex.GetInput(inp)
        v = i.Get()
        i.Set(Gf.Vec4f(v[0] * factor, v[1] * factor, v[2] * factor, v[3]))
    e.save()
    return f"height scale and bias multiplied by {factor}"


def uv_flipped_v(d, name, usd, entry, rng):
    if not usd["textures"]:
        return None
    e = UsdEdit(d / f"{name}.usd")
    st = e.get("st")
    st[..., 1] = 1.0 - st[..., 1]
    e.set("st", st)
    e.save()
    return "uvs flipped in v (top-left origin convention)"


def _texture_deleted(d, usd, kind: str):
    """Delete the material's ``kind`` texture file; its description, or None without one."""
    p = texture_file(d, usd, kind)
    if p is None:
        return None
    p.unlink()
    return f"{p.name} deleted"


def texture_missing(d, name, usd, entry, rng):
    return _texture_deleted(d, usd, "normal")


def normal_srgb(d, name, usd, entry, rng):
    p = texture_file(d, usd, "normal")
    if p is None:
        return None
    img = read_image(p)
    x = np.clip(img, 0, 1)
    img = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    write_image(p, img, bits=16)
    return f"{p.name}: texels sRGB-encoded (as if saved as colour)"


def _base_color_edited(d, usd, edit, what: str, channels: int = 1):
    """Rewrite the base-colour map (8-bit, sRGB-tagged, as the build writes it) as ``edit(texels)``
    returns it; ``what`` describes it. None without a map or with fewer than ``channels`` channels."""
    p = texture_file(d, usd, "base_color")
    if p is None:
        return None
    img = read_image(p)
    if img.shape[2] < channels:
        return None
    write_image(p, edit(img), bits=8, colorspace="srgb")
    return f"{p.name}: {what}"


def base_color_linear(d, name, usd, entry, rng):
    from pipeline.mesh.appearance import srgb_to_linear

    def edit(img):
        img[..., :3] = srgb_to_linear(np.clip(img[..., :3], 0.0, 1.0))
        return img

    return _base_color_edited(d, usd, edit, "linear values stored in the sRGB-declared 8-bit file")


def base_color_missing(d, name, usd, entry, rng):
    return _texture_deleted(d, usd, "base_color")


def base_color_rb_swapped(d, name, usd, entry, rng):
    return _base_color_edited(d, usd, lambda img: img[..., [2, 1, 0] + list(range(3, img.shape[2]))],
                              "R and B channels exchanged", channels=3)


def base_color_blank(d, name, usd, entry, rng):
    return _base_color_edited(d, usd, np.ones_like, "every texel white")


def maps_swapped(d, name, usd, entry, rng):
    if "base_color" not in usd["textures"] or "occlusion" not in usd["textures"]:
        return None
    e = UsdEdit(d / f"{name}.usd")
    base, occ = e.shader("BaseColorTexture"), e.shader("OcclusionTexture")
    a, b = base.GetInput("file").Get(), occ.GetInput("file").Get()
    base.GetInput("file").Set(b)
    occ.GetInput("file").Set(a)
    e.save()
    return f"BaseColorTexture reads {b.path}, OcclusionTexture reads {a.path}"


def occlusion_unwired(d, name, usd, entry, rng):
    return _disconnect(d, name, "PreviewSurface", "occlusion") if "occlusion" in usd["textures"] else None


def occlusion_inverted(d, name, usd, entry, rng):
    p = texture_file(d, usd, "occlusion")
    if p is None:
        return None
    img = read_image(p)
    write_image(p, 1.0 - img, bits=8)
    return f"{p.name}: texels inverted (1 - ao)"


def gltf_occlusion_dropped(d, name, usd, entry, rng):
    from pipeline.export.gltf import glb_bytes, parse_glb

    p = d / f"{name}.glb"
    if not p.is_file() or "occlusion" not in usd["textures"]:
        return None
    doc, payload = parse_glb(p.read_bytes())
    dropped = [m.pop("occlusionTexture") for m in doc.get("materials", []) if "occlusionTexture" in m]
    if not dropped:
        return None
    p.write_bytes(glb_bytes(doc, payload))
    return f"{p.name}: occlusionTexture removed from {len(dropped)} material(s)"


def cubemap_face_rotated(d, name, usd, entry, rng):
    faces = sorted(d.glob(f"{name}_env*px*.exr"))
    if not faces:
        return None
    level0 = min(faces, key=lambda f: len(f.name))
    img = read_image(level0)
    write_image(level0, np.ascontiguousarray(np.rot90(img, 1)).astype(np.float32), bits=32)
    return f"{level0.name}: rotated 90 degrees"


def holes_hidden(d, name, usd, entry, rng):
    from pxr import Vt

    e = UsdEdit(d / f"{name}.usd")
    holes = _front_patch(e, 0.10)
    e.mesh.CreateHoleIndicesAttr().Set(Vt.IntArray.FromNumpy(holes.astype(np.int32)))
    e.save()
    return f"{holes.size} of {len(usd['face_indices'])} faces listed in holeIndices"


def mesh_scaled(d, name, usd, entry, rng, factor: float = 1.06):
    from pxr import Gf, UsdGeom

    e = UsdEdit(d / f"{name}.usd")
    UsdGeom.Xformable(e.mesh).AddScaleOp(UsdGeom.XformOp.PrecisionFloat, "corrupt").Set(Gf.Vec3f(factor, factor, factor))
    e.save()
    return f"xformOp:scale:corrupt of {factor} appended to the mesh's xformOpOrder"


def extent_stale(d, name, usd, entry, rng):
    from pxr import Gf, Vt

    e = UsdEdit(d / f"{name}.usd")
    p = e.get("points")
    lo, hi = p.min(0), p.max(0)
    c, h = (lo + hi) / 2, (hi - lo) / 4
    e.mesh.GetExtentAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, c - h)), Gf.Vec3f(*map(float, c + h))]))
    e.save()
    return "extent set to half the points' bounds"


def _set_on_mesh(d, name, create: str, value) -> None:
    """Author one attribute of the asset's mesh: ``UsdGeom.Mesh.<create>().Set(value)``, saved."""
    _edited(d, name, lambda e: getattr(e.mesh, create)().Set(value))


def orientation_left(d, name, usd, entry, rng):
    from pxr import UsdGeom

    _set_on_mesh(d, name, "CreateOrientationAttr", UsdGeom.Tokens.leftHanded)
    return "orientation leftHanded (winding reversed for an engine)"


def catmull_clark(d, name, usd, entry, rng):
    from pxr import UsdGeom

    _set_on_mesh(d, name, "CreateSubdivisionSchemeAttr", UsdGeom.Tokens.catmullClark)
    return "subdivisionScheme catmullClark"


def mesh_proxy(d, name, usd, entry, rng):
    from pxr import UsdGeom

    _set_on_mesh(d, name, "CreatePurposeAttr", UsdGeom.Tokens.proxy)
    return "the mesh's purpose set to proxy"


def mesh_invisible(d, name, usd, entry, rng):
    from pxr import UsdGeom

    _set_on_mesh(d, name, "CreateVisibilityAttr", UsdGeom.Tokens.invisible)
    return "the mesh's visibility set to invisible"


def _edited(d, name, edit):
    """``edit(e)`` on the asset's UsdEdit (the stage's root layer is the edit target), then saved;
    returns what edit returned."""
    e = UsdEdit(d / f"{name}.usd")
    out = edit(e)
    e.save()
    return out


def meters_per_unit_changed(d, name, usd, entry, rng, factor: float = 0.01):
    from pxr import UsdGeom

    def scale(e):
        built = UsdGeom.GetStageMetersPerUnit(e.stage)
        UsdGeom.SetStageMetersPerUnit(e.stage, built * factor)
        return f"stage metersPerUnit authored as {built * factor:g} (the build's {built:g})"

    return _edited(d, name, scale)


def up_axis_z(d, name, usd, entry, rng):
    from pxr import UsdGeom

    _edited(d, name, lambda e: UsdGeom.SetStageUpAxis(e.stage, UsdGeom.Tokens.z))
    return "stage upAxis authored as Z"


def stage_metrics_removed(d, name, usd, entry, rng):
    _edited(d, name, lambda e: [e.stage.ClearMetadata(key) for key in ("metersPerUnit", "upAxis")])
    return "metersPerUnit and upAxis cleared from the root layer"


def default_prim_cleared(d, name, usd, entry, rng):
    _edited(d, name, lambda e: e.stage.ClearDefaultPrim())
    return "the root layer's defaultPrim cleared"


def kind_invalid(d, name, usd, entry, rng):
    from pxr import Usd

    _edited(d, name, lambda e: Usd.ModelAPI(e.stage.GetDefaultPrim()).SetKind("mesh"))
    return 'the root prim\'s kind set to "mesh"'


def texture_path_absolute(d, name, usd, entry, rng):
    from pxr import Sdf

    e = UsdEdit(d / f"{name}.usd")
    for prim in e.stage.Traverse():
        attr = prim.GetAttribute("inputs:file")
        value = attr.Get() if attr else None
        if value is not None and value.path and "normal" in value.path and "object" not in value.path:
            absolute = (d / value.path).resolve()
            attr.Set(Sdf.AssetPath(str(absolute)))
            e.save()
            return f"{prim.GetPath()}.inputs:file = @{absolute}@"
    del e.stage
    return None


def time_sampled(d, name, usd, entry, rng):
    from pxr import Gf, UsdGeom

    def animate(e):
        op = UsdGeom.Xformable(e.mesh).AddTranslateOp(UsdGeom.XformOp.PrecisionDouble, "corrupt")
        zero = Gf.Vec3d(0.0, 0.0, 0.0)
        op.Set(zero)
        op.Set(zero, 0.0)
        op.Set(zero, 1.0)

    _edited(d, name, animate)
    return "xformOp:translate:corrupt of zero with time samples at 0 and 1 (and a default)"


def parent_scaled(d, name, usd, entry, rng, factor: float = 1.06):
    from pxr import Gf, UsdGeom

    def scale(e):
        root = e.stage.GetDefaultPrim()
        UsdGeom.Xformable(root).AddScaleOp(UsdGeom.XformOp.PrecisionFloat, "corrupt").Set(Gf.Vec3f(factor, factor, factor))
        return root.GetPath()

    return f"xformOp:scale:corrupt of {factor} on {_edited(d, name, scale)}, the mesh's parent"


def mesh_deactivated(d, name, usd, entry, rng):
    _edited(d, name, lambda e: e.mesh.GetPrim().SetActive(False))
    return "the mesh prim deactivated"


def geometry_missing(d, name, usd, entry, rng):
    p = d / f"{name}_geometry.usd"
    if not p.is_file():
        return None
    p.unlink()
    return f"{p.name} (the root prim's payload) deleted"


def material_rebound(d, name, usd, entry, rng):
    from pxr import UsdShade

    def rebind(e):
        plain = UsdShade.Material.Define(e.stage, e.material_prim().GetParent().GetPath().AppendChild("Plain"))
        UsdShade.MaterialBindingAPI.Apply(e.mesh.GetPrim()).Bind(plain)
        return plain.GetPath()

    return f"the mesh bound to an empty material {_edited(d, name, rebind)}"


def normals_dropped(d, name, usd, entry, rng):
    from pxr import UsdGeom

    _edited(d, name, lambda e: e.mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex))
    return "normals interpolation vertex, one value per corner kept (the primvar no longer fits)"


def st_reader_renamed(d, name, usd, entry, rng, primvar: str = "st_missing"):
    e = UsdEdit(d / f"{name}.usd")
    attr = e.material_prim().GetAttribute("inputs:frame:stPrimvarName")
    if not attr:
        del e.stage
        return None
    attr.Set(primvar)
    e.save()
    return f"the material's stPrimvarName set to {primvar!r}"


def _disconnect(d, name, shader: str, input_name: str) -> str | None:
    """Disconnect ``input_name`` of the asset material's shader ``shader`` (saved); what was done, or
    None when that input has no connection."""
    from pxr import UsdShade

    e = UsdEdit(d / f"{name}.usd")
    sh = e.shader(shader)
    inp = sh.GetInput(input_name) if sh else None
    if not inp or not inp.HasConnectedSource():
        del e.stage
        return None
    UsdShade.ConnectableAPI.DisconnectSource(inp)
    e.save()
    return f"{sh.GetPath()}.inputs:{input_name} disconnected"


def normal_unwired(d, name, usd, entry, rng):
    return _disconnect(d, name, "PreviewSurface", "normal")


def normal_st_disconnected(d, name, usd, entry, rng):
    return _disconnect(d, name, "NormalTexture", "st")


def gltf_scaled(d, name, usd, entry, rng, factor: float = 1.06):
    from pipeline.export.gltf import accessor_array, glb_bytes, parse_glb

    p = d / f"{name}.glb"
    if not p.is_file():
        return None
    doc, payload = parse_glb(p.read_bytes())
    index = doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
    acc = doc["accessors"][index]
    pos = (accessor_array(doc, payload, index) * np.float32(factor)).astype(np.float32)
    start = doc["bufferViews"][acc["bufferView"]].get("byteOffset", 0) + acc.get("byteOffset", 0)
    data = bytearray(payload)
    data[start:start + pos.nbytes] = pos.tobytes()
    acc["min"], acc["max"] = pos.min(axis=0).tolist(), pos.max(axis=0).tolist()
    p.write_bytes(glb_bytes(doc, bytes(data)))
    return f"{p.name}: POSITION scaled by {factor}, min/max updated"


CORRUPTIONS = {
    "green_flipped": (green_flipped, ["inverted_green_channel"]),
    "tangent_sign_charts": (tangent_sign_charts, ["tangent_handedness"]),
    "crease_removed": (crease_removed, ["missing_crease_split"]),
    "faceted": (faceted, ["extra_crease_split"]),
    "padding_removed": (padding_removed, ["missing_padding"]),
    "nan_texels": (nan_texels, ["nan_texels"]),
    "faces_flipped": (faces_flipped, ["flipped_faces"]),
    "faces_deleted": (faces_deleted, ["missing_faces"]),
    "height_scaled": (height_scaled, ["height_scale"]),
    "uv_flipped_v": (uv_flipped_v, ["normal_map_mismatch"]),
    "texture_missing": (texture_missing, ["missing_texture"]),
    "normal_srgb": (normal_srgb, ["normal_map_encoding"]),
    "cubemap_face_rotated": (cubemap_face_rotated, ["cubemap_face_orientation"]),
    "base_color_linear": (base_color_linear, ["base_color_color_space", "rendered_base_color_transfer"]),
    "base_color_missing": (base_color_missing, ["missing_texture", "rendered_base_color_missing"]),
    "base_color_rb_swapped": (base_color_rb_swapped, ["rendered_base_color_channels"]),
    "base_color_blank": (base_color_blank, ["rendered_base_color_missing"]),
    "maps_swapped": (maps_swapped, ["swapped_maps"]),
    "occlusion_unwired": (occlusion_unwired, ["map_not_wired"]),
    "occlusion_inverted": (occlusion_inverted, ["occlusion_mismatch"]),
    "gltf_occlusion_dropped": (gltf_occlusion_dropped, ["gltf_occlusion_texture"]),
    "holes_hidden": (holes_hidden, ["hidden_faces"]),
    "mesh_scaled": (mesh_scaled, ["bounds_mismatch"]),
    "extent_stale": (extent_stale, ["stale_extent"]),
    "orientation_left": (orientation_left, ["flipped_faces"]),
    "catmull_clark": (catmull_clark, ["subdivided_mesh"]),
    "mesh_proxy": (mesh_proxy, ["unreadable_usd"]),
    "mesh_invisible": (mesh_invisible, ["unreadable_usd"]),
    "meters_per_unit_changed": (meters_per_unit_changed, ["bounds_mismatch"]),
    "up_axis_z": (up_axis_z, ["bounds_mismatch"]),
    "stage_metrics_removed": (stage_metrics_removed, ["stage_metrics_missing"]),
    "default_prim_cleared": (default_prim_cleared, ["no_default_prim"]),
    "kind_invalid": (kind_invalid, ["invalid_kind"]),
    "texture_path_absolute": (texture_path_absolute, ["texture_path"]),
    "time_sampled": (time_sampled, ["time_samples"]),
    "parent_scaled": (parent_scaled, ["bounds_mismatch"]),
    "mesh_deactivated": (mesh_deactivated, ["unreadable_usd"]),
    "geometry_missing": (geometry_missing, ["unreadable_usd"]),
    "material_rebound": (material_rebound, ["material_mismatch"]),
    "normals_dropped": (normals_dropped, ["usd_contract"]),
    "st_reader_renamed": (st_reader_renamed, ["missing_primvar"]),
    "normal_unwired": (normal_unwired, ["map_not_wired"]),
    "normal_st_disconnected": (normal_st_disconnected, ["map_not_wired"]),
    "gltf_scaled": (gltf_scaled, ["gltf_mismatch"]),
}


def make_broken_builds(good: Path, dest: Path, corruptions=None, assets=None, seed: int = 1) -> dict:
    """Write DEST/<corruption>/ copies of the GOOD build; returns the index {corruption: broken.json dict}.

    corruptions: names (default all); assets: asset names to corrupt (default every asset the
    corruption applies to). A corruption that applies to no asset is left out of the index.
    """
    from pipeline.export.usd import read_asset_usd

    good, dest = Path(good), Path(dest)
    manifest = json.loads((good / "manifest.json").read_text())
    names = sorted(n for n, e in manifest["assets"].items() if e.get("status") == "ok")
    if assets:
        names = [n for n in names if n in assets]
    index = {}
    for cname in corruptions or CORRUPTIONS:
        fn, expected = CORRUPTIONS[cname]
        out = dest / cname
        if out.exists():
            shutil.rmtree(out)
        shutil.copytree(good, out, ignore=shutil.ignore_patterns(".staging"))
        done = {}
        for n in names:
            entry = manifest["assets"][n]
            folder = out / Path(entry.get("output", f"{n}/{n}.usd")).parent
            usd = read_asset_usd(folder / f"{n}.usd")
            rng = np.random.default_rng(seed)
            what = fn(folder, n, usd, entry, rng)
            if what:
                done[n] = what
        if not done:
            shutil.rmtree(out)
            continue
        info = {"corruption": cname, "expected": expected, "assets": done, "doc": fn.__name__}
        (out / "broken.json").write_text(json.dumps(info, indent=1) + "\n")
        index[cname] = info
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "index.json").write_text(json.dumps(index, indent=1) + "\n")
    return index


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("good", type=Path, help="a good build output folder (with manifest.json)")
    ap.add_argument("dest", type=Path, help="where to write one broken copy per corruption")
    ap.add_argument("--only", nargs="+", choices=sorted(CORRUPTIONS), help="these corruptions only")
    ap.add_argument("--assets", nargs="+", help="corrupt only these assets")
    a = ap.parse_args(argv)
    index = make_broken_builds(a.good, a.dest, a.only, a.assets)
    for cname, info in index.items():
        print(f"{cname:22s} -> {', '.join(info['expected'])}: {', '.join(sorted(info['assets']))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
