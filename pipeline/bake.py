"""Bake normal and height maps from the hi-poly mesh onto the lo-poly UV layout.

The recipe of Cignoni et al. 1998 ("A general method for preserving attribute
values on simplified meshes") and Cohen et al. 1998 ("Appearance-preserving
simplification"): for every texel, find the lo-poly surface point it maps to,
find the corresponding hi-poly point — by the closest point, or by a ray along
the lo-poly's smoothed normal from a cage, the way xNormal, Substance and
Blender bake — and store the hi-poly's interpolated normal there.

Tangent space is MikkTSpace (Mikkelsen 2008) as the shader decodes it:
n = normalize(t.x * T + t.y * B + t.z * N) with the *unnormalised* interpolated
T and N and B = sign * cross(N, T). The baker stores t = normalize(M^-1 n_hi)
with M = [T B N], the exact inverse of that decode, so a MikkTSpace engine
reproduces n_hi up to quantisation.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import constants as C
from .errors import BakeError
from .texels import TexelSamples, coverage_mask, interpolate, rasterize_uv


@dataclass(frozen=True)
class BakeOptions:
    resolution: int = C.DEFAULT_MAP_RESOLUTION  # texels per side
    samples_per_texel: int = 1  # 1, 4 or 16 supersamples averaged per texel
    mode: str = "ray"  # "ray": cage rays with closest-point fallback; "closest": closest point only
    cage_distance: float = 0.01  # object units: rays start this far out along the lo normal, reach 2x inward
    padding: int = C.DEFAULT_UV_PADDING_TEXELS  # dilation rings beyond chart borders
    maps: tuple[str, ...] = ("normal_tangent", "normal_object")  # which maps to produce


@dataclass(frozen=True)
class LoPolySurface:
    """What the baker needs of the lo-poly mesh, per triangle corner (float64)."""

    corner_positions: np.ndarray  # (m,3,3)
    corner_normals: np.ndarray  # (m,3,3) unit
    corner_uvs: np.ndarray  # (m,3,2) origin lower-left
    corner_tangents: np.ndarray  # (m,3,4) MikkTSpace xyz + sign


@dataclass(frozen=True)
class BakedMaps:
    """Maps as (res,res[,3]) arrays, row 0 = top. Normal maps are encoded n*0.5+0.5 in [0,1]."""

    normal_tangent: np.ndarray | None
    normal_object: np.ndarray | None
    height: np.ndarray | None  # raw signed distance, object units (0 outside charts after dilation)
    coverage: np.ndarray  # (res,res) bool, texels inside charts (before dilation)
    miss: np.ndarray  # (res,res) bool, texels where a ray missed and the closest point was used
    stats: dict = field(default_factory=dict)


def normalize_rows(v: np.ndarray, fallback=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Unit rows and a mask of rows that had a usable length (others get ``fallback``)."""
    length = np.linalg.norm(v, axis=-1)
    ok = length > C.BAKE_MIN_VECTOR_LENGTH
    out = np.empty_like(v)
    out[ok] = v[ok] / length[ok, None]
    out[~ok] = fallback
    return out, ok


def tangent_basis(t_interp: np.ndarray, n_interp: np.ndarray, sign: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, B, N) exactly as the shader builds them: unnormalised T and N, B = sign * cross(N, T)."""
    return t_interp, sign[:, None] * np.cross(n_interp, t_interp), n_interp


def encode_tangent_space(n_obj: np.ndarray, T: np.ndarray, B: np.ndarray, N: np.ndarray) -> np.ndarray:
    """Tangent-space unit vectors t with normalize(t.x*T + t.y*B + t.z*N) == n_obj.

    Inverse of M = [T B N] by cross products: M^-1 has rows (B x N, N x T, T x B) / det.
    A singular basis (degenerate UVs) keeps the flat normal (0,0,1).
    """
    bxn, nxt, txb = np.cross(B, N), np.cross(N, T), np.cross(T, B)
    det = np.einsum("ij,ij->i", T, bxn)
    t = np.stack([np.einsum("ij,ij->i", bxn, n_obj), np.einsum("ij,ij->i", nxt, n_obj), np.einsum("ij,ij->i", txb, n_obj)], 1)
    scale = np.linalg.norm(T, axis=1) * np.linalg.norm(B, axis=1) * np.linalg.norm(N, axis=1)
    ok = np.abs(det) > C.BAKE_MIN_BASIS_DET * np.maximum(scale, 1e-300)
    t[ok] /= det[ok, None]
    t[~ok] = (0.0, 0.0, 1.0)
    unit, _ = normalize_rows(t)
    return unit


def decode_tangent_space(t: np.ndarray, T: np.ndarray, B: np.ndarray, N: np.ndarray) -> np.ndarray:
    """What a MikkTSpace shader computes from a tangent-space vector t (k,3)."""
    unit, _ = normalize_rows(t[:, :1] * T + t[:, 1:2] * B + t[:, 2:3] * N)
    return unit


def find_hi_points(scene, p: np.ndarray, n_unit: np.ndarray, options: BakeOptions):
    """Corresponding hi-poly (triangle, barycentrics, height) for lo-poly points p with unit normals.

    height = signed distance from lo to hi along the lo normal (outward positive).
    Returns (triangle, bary, height, missed) where missed marks ray misses that fell
    back to the closest point.
    """
    k = p.shape[0]
    missed = np.zeros(k, dtype=bool)
    if options.mode == "ray":
        cage = float(options.cage_distance)
        hits = scene.cast(p + n_unit * cage, -n_unit, 2.0 * cage)
        tri = hits.triangle.astype(np.int64)
        bary = hits.bary
        height = cage - hits.t
        missed = ~hits.hit
        if missed.any():
            close = scene.closest(p[missed])
            tri[missed] = close.triangle
            bary[missed] = close.bary
            height[missed] = np.einsum("ij,ij->i", close.point - p[missed], n_unit[missed])
    elif options.mode == "closest":
        close = scene.closest(p)
        tri, bary = close.triangle.astype(np.int64), close.bary
        height = np.einsum("ij,ij->i", close.point - p, n_unit)
    else:
        raise BakeError(f"unknown bake mode '{options.mode}'")
    bad = tri < 0
    if bad.any():
        raise BakeError(f"{int(bad.sum())} texels found no hi-poly surface (non-finite lo-poly positions?)")
    return tri, bary, height, missed


def texel_average(samples: TexelSamples, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum samples per texel: (res*res, c) sums and (res*res,) counts (flat pixel index)."""
    res = samples.resolution
    flat = samples.pixel[:, 0].astype(np.int64) * res + samples.pixel[:, 1]
    sums = np.zeros((res * res, values.shape[1]))
    for c in range(values.shape[1]):
        sums[:, c] = np.bincount(flat, weights=values[:, c], minlength=res * res)
    return sums, np.bincount(flat, minlength=res * res)


def bake_maps(lo: LoPolySurface, hi_scene, hi_corner_normals: np.ndarray, options: BakeOptions) -> BakedMaps:
    """Bake the requested maps. hi_corner_normals: (M,3,3) per-corner normals of the hi-poly mesh."""
    from .images import dilate

    timings = {}
    t0 = time.perf_counter()
    samples = rasterize_uv(lo.corner_uvs, options.resolution, options.samples_per_texel, conservative=True)
    if samples.count == 0:
        raise BakeError("the UV layout covers no texel")
    timings["rasterize"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    p = interpolate(lo.corner_positions, samples)
    n_interp = interpolate(lo.corner_normals, samples)
    n_unit, _ = normalize_rows(n_interp)
    tri, bary, height, missed = find_hi_points(hi_scene, p, n_unit, options)
    timings["queries"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    hn = hi_corner_normals[tri]
    n_hi, _ = normalize_rows(bary[:, 0, None] * hn[:, 0] + bary[:, 1, None] * hn[:, 1] + bary[:, 2, None] * hn[:, 2])
    res = options.resolution
    coverage = coverage_mask(samples)
    columns = [n_hi, height[:, None], missed[:, None].astype(np.float64)]
    want_tangent = "normal_tangent" in options.maps
    if want_tangent:
        t_interp = interpolate(lo.corner_tangents[..., :3], samples)
        sign = np.where(interpolate(lo.corner_tangents[..., 3], samples) >= 0, 1.0, -1.0)
        T, B, N = tangent_basis(t_interp, n_interp, sign)
        columns.append(encode_tangent_space(n_hi, T, B, N))
    sums, counts = texel_average(samples, np.concatenate(columns, axis=1))
    covered = counts > 0
    counts = np.maximum(counts, 1)[:, None]
    timings["shade"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    flat_normal = np.array([0.5, 0.5, 1.0])
    maps = {}
    stats = {"samples": samples.count, "texels": int(covered.sum()), "coverage": float(covered.mean())}
    obj_unit, _ = normalize_rows(sums[:, 0:3])
    if "normal_object" in options.maps:
        img = np.where(covered[:, None], obj_unit * 0.5 + 0.5, 0.5).reshape(res, res, 3)
        maps["normal_object"], _ = dilate(img, coverage, options.padding)
    if want_tangent:
        tan_unit, _ = normalize_rows(sums[:, 5:8])
        img = np.where(covered[:, None], tan_unit * 0.5 + 0.5, flat_normal).reshape(res, res, 3)
        img, grown = dilate(img, coverage, options.padding)
        img[~grown] = flat_normal  # beyond the padding: a flat normal, never a zero vector
        maps["normal_tangent"] = img
    h = (sums[:, 3] / counts[:, 0]).reshape(res, res)
    if "height" in options.maps:
        hmap, _ = dilate(np.where(coverage, h, 0.0), coverage, options.padding)
        maps["height"] = hmap
    stats["height_min"] = float(h[coverage].min())
    stats["height_max"] = float(h[coverage].max())
    miss = (sums[:, 4] > 0).reshape(res, res)
    stats["ray_misses"] = int(missed.sum())
    stats["miss_fraction"] = float(missed.mean())
    timings["images"] = time.perf_counter() - t0
    stats["timings"] = {k: round(v, 6) for k, v in timings.items()}
    for name, img in maps.items():
        if not np.isfinite(img).all():
            raise BakeError(f"{name} map has non-finite texels")
    return BakedMaps(maps.get("normal_tangent"), maps.get("normal_object"), maps.get("height"), coverage, miss, stats)


def tangent_object_consistency(tangent_map: np.ndarray, object_map: np.ndarray, lo: LoPolySurface, resolution: int) -> dict:
    """Decode the tangent map with the lo-poly's tangent frames and compare with the object map, per texel.

    Both maps are (res,res,3) encoded [0,1] as read back from the files. Evaluated
    at texel centres inside charts (conservative border texels excluded: their
    frame is extrapolated). Returns mean, p99 and max angle in degrees.
    """
    samples = rasterize_uv(lo.corner_uvs, resolution, 1, conservative=False)
    r, c = samples.pixel[:, 0], samples.pixel[:, 1]
    t = tangent_map[r, c] * 2.0 - 1.0
    o, _ = normalize_rows(object_map[r, c] * 2.0 - 1.0)
    t_interp = interpolate(lo.corner_tangents[..., :3], samples)
    n_interp = interpolate(lo.corner_normals, samples)
    sign = np.where(interpolate(lo.corner_tangents[..., 3], samples) >= 0, 1.0, -1.0)
    decoded = decode_tangent_space(t, *tangent_basis(t_interp, n_interp, sign))
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", decoded, o), -1.0, 1.0)))
    return {"mean_deg": float(angle.mean()), "p99_deg": float(np.percentile(angle, 99)), "max_deg": float(angle.max())}
