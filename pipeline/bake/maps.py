"""Bake normal and height maps from the hi-poly mesh onto the lo-poly UV layout (and, from the
same hits, the maps of bake.surface_maps: base colour, ambient occlusion, bent normals, thickness,
curvature).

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

Speed: the per-sample arithmetic (interpolation, normalisation, the
tangent-space encode) runs in compiled kernels (pipeline/compute/kernels.py, numba),
one pass per sample, on the scene's threads over equal parts — in ray mode at one
sample per texel inside the cast itself, each ray chunk shaded by the thread that
cast it while its hits are in cache (``_cast_and_shade``); the dilation's
nearest-texel map depends only on the coverage, so it is computed once for all
maps, on a second thread while the queries and the shading run, and so is the
background of the texels outside the charts.  Timings: ``lopoly/bench/bench_bake.py``.
"""
from __future__ import annotations

import concurrent.futures as cf
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .. import constants as C
from ..compute import kernels
from ..compute.arrays import extent
from ..compute.parallel import even_bounds, run_ranges, start_beside
from ..errors import BakeError
from ..schema import ASSET
from .texels import coverage_mask, first_per_texel, rasterize_uv


@dataclass(frozen=True)
class BakeOptions:
    """How bake_maps bakes; defaults are the asset settings' (pipeline/schema.py ASSET)."""

    resolution: int = ASSET["map_resolution"].default  # texels per side
    samples_per_texel: int = ASSET["samples_per_texel"].default  # 1, 4 or 16 supersamples averaged per texel
    # "ray": cage rays with closest-point fallback; "closest": closest point only
    mode: str = ASSET["bake_mode"].default
    # Object units: rays start this far out along the lo normal and reach 2x inward. Required in ray
    # mode; no default: the setting is a fraction of the hi-poly's bbox diagonal (bake_asset_maps converts it).
    cage_distance: float | None = None
    padding: int = ASSET["uv_padding"].default  # dilation rings beyond chart borders
    maps: tuple[str, ...] = ASSET["maps"].default  # which maps to produce
    # > 1: the dilation map and the maps' background on a second thread, the rasteriser and the
    # map dilation on this many; None: the scene's ``threads`` (1 if it has none)
    threads: int | None = None
    ao_rays: int = ASSET["ao_rays"].default  # ambient-occlusion rays per texel (ceil(ao_rays / spp) per sample)
    # Object units: how far ambient-occlusion rays reach. Required for the "ao" map; no default:
    # the setting is a fraction of the hi-poly's bbox diagonal (bake_asset_maps converts it).
    ao_distance: float | None = None
    # "hi": ambient-occlusion (and bent-normal) rays from each texel's hi-poly hit about its facet's
    # normal; "lo": from the lo-poly texel point about its interpolated normal (thickness: always "hi")
    ao_origin: str = ASSET["ao_origin"].default


# Passes of the compiled kernels over the samples (interpolation, shading outside the ray
# cast) run on ``threads`` threads over equal ranges, except for small counts.
MIN_SPLIT_SAMPLES = 32768  # fewer samples run on one thread (a thread start costs more)


@dataclass(frozen=True)
class LoPolySurface:
    """What the baker needs of the lo-poly mesh, per triangle corner (float64)."""

    corner_positions: np.ndarray  # (m,3,3)
    corner_normals: np.ndarray  # (m,3,3) unit
    corner_uvs: np.ndarray  # (m,3,2) origin lower-left
    corner_tangents: np.ndarray  # (m,3,4) MikkTSpace xyz + sign


@dataclass(frozen=True)
class BakedMaps:
    """Maps as (res,res[,3]) float32 arrays, row 0 = top. Normal maps are encoded n*0.5+0.5 in [0,1]."""

    normal_tangent: np.ndarray | None
    normal_object: np.ndarray | None
    height: np.ndarray | None  # raw signed distance, object units (0 outside charts after dilation)
    coverage: np.ndarray  # (res,res) bool, texels inside charts (before dilation)
    miss: np.ndarray  # (res,res) bool, texels where a ray missed and the closest point was used
    stats: dict = field(default_factory=dict)  # "warnings": maps asked for and not baked, and why
    base_color: np.ndarray | None = None  # (res,res,3) linear RGB (bake.surface_maps)
    ao: np.ndarray | None = None  # (res,res) unoccluded fraction in [0, 1]
    bent_normal: np.ndarray | None = None  # (res,res,3) tangent space, encoded n*0.5+0.5 as normal_tangent
    thickness: np.ndarray | None = None  # (res,res) mean inward distance / stats["thickness_reach"], in [0, 1]
    # (res,res) signed mean curvature encoded 0.5 + 0.5 * clip(H / stats["curvature_range"], -1, 1), 0.5 flat
    curvature: np.ndarray | None = None


def spatially_ordered_hi(positions: np.ndarray, faces: np.ndarray, threads: int = 1,
                         dtype=np.int64, with_order: bool = False) -> tuple[np.ndarray, ...]:
    """mesh.spatially_ordered's (positions, faces) (the same faces in the same Morton order, the
    vertices in order of first use), compiled and partly on ``threads`` threads: the centroids
    and Morton codes, the stable sort of the codes as a sort of unique ``code << shift | face``
    keys, the reordered faces (of integer ``dtype``: uint32 is what the Embree scene keeps), the
    vertex compaction. with_order: also the (m,) int64 input face of each output face."""
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    fac = np.ascontiguousarray(faces, dtype=np.int64)
    m = fac.shape[0]
    if m < 2:
        p, f = kernels.compact_vertices(pos, fac)
        return (p, f.astype(dtype), np.arange(m, dtype=np.int64)) if with_order else (p, f.astype(dtype))
    from ..mesh.ordering import morton_face_keys

    shift = max(1, int(m - 1).bit_length())
    if 30 + shift > 62 or (np.iinfo(dtype).max < pos.shape[0]):
        raise BakeError(f"spatially_ordered_hi: {m} faces, {pos.shape[0]} vertices are too many")
    parts = even_bounds(m, max(1, int(threads)) if m >= MIN_SPLIT_SAMPLES else 1)
    keys, _ = morton_face_keys(pos, fac, threads, MIN_SPLIT_SAMPLES)
    keys.sort()
    ordered = np.empty((m, 3), dtype)
    run_ranges(lambda a, b: kernels.gather_faces(fac, keys, (1 << shift) - 1, a, b, ordered), parts)
    if with_order:
        return (*kernels.compact_vertices(pos, ordered), keys & ((1 << shift) - 1))
    return kernels.compact_vertices(pos, ordered)


def face_normals_angles(pos: np.ndarray, fac: np.ndarray, threads: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(unit, angles), (m,3) each: normals.face_normals_and_angles' unit face normals (zero where
    the cross product is) and corner angles atan2(|e1 x e2|, e1 . e2), the same to rounding (the
    positions re-centred on their mean, the terms compiled, numpy's vectorised arctan2), except
    that a face with an area has pi minus the other two as its third angle (at least 0). On
    ``threads`` threads over face ranges, each in blocks of constants.FACE_TERMS_BLOCK faces (the
    arctan2's second operand stays in a block-sized scratch)."""
    m = fac.shape[0]
    center = pos.mean(axis=0)
    unit, angles = np.empty((m, 3)), np.empty((m, 3))

    def faces_in(a: int, b: int) -> None:
        x = np.empty((min(C.FACE_TERMS_BLOCK, b - a), 3))
        for s in range(a, b, C.FACE_TERMS_BLOCK):
            e = min(s + C.FACE_TERMS_BLOCK, b)
            kernels.face_normals_corner_terms(pos, center, fac, s, e, unit, angles, x)
            np.arctan2(angles[s:e], x[:e - s], out=angles[s:e])
            kernels.third_corner_angles(unit, angles, s, e)

    run_ranges(faces_in, even_bounds(m, threads))
    return unit, angles


def hi_corner_normals(positions: np.ndarray, faces: np.ndarray, crease_angle_deg: float, threads: int = 1,
                      groups: bool = False):
    """normals.corner_normals(Mesh(positions, faces), NormalsOptions(crease_angle_deg)).normals,
    (m,3,3), compiled and on ``threads`` threads: the same groups (corners around a vertex joined
    through smooth edges) and each group's sum taken in the same order; the face normals and
    angles agree with numpy's to rounding (a few ulps). Faces must not repeat a vertex (as
    mesh.clean_mesh leaves them); such meshes go to normals.corner_normals.

    groups: return (normals, group) instead, group (m,3) int64 the smoothing group of each
    corner, the same partition as corner_normals' smooth_group (the ids themselves differ)."""
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    fac = np.ascontiguousarray(faces)
    if not np.issubdtype(fac.dtype, np.integer):
        fac = fac.astype(np.int64)
    m, n = fac.shape[0], pos.shape[0]
    if m == 0 or ((fac[:, 0] == fac[:, 1]) | (fac[:, 1] == fac[:, 2]) | (fac[:, 0] == fac[:, 2])).any():
        from ..mesh import Mesh
        from ..surface.normals import NormalsOptions, corner_normals

        cn = corner_normals(Mesh(pos, fac.astype(np.int64)), NormalsOptions(crease_angle_deg))
        return (cn.normals, cn.smooth_group) if groups else cn.normals
    threads = max(1, int(threads))
    unit, angles = face_normals_angles(pos, fac, threads)
    corners = np.empty(3 * m, np.int32 if 3 * m <= np.iinfo(np.int32).max else np.int64)
    cone = 0.0 < crease_angle_deg <= 180.0  # else no cone of half the crease angle: every fan is walked
    ids = np.int32 if n <= np.iinfo(np.int32).max else np.int64
    nxt, prv = (np.empty(3 * m, ids), np.empty(3 * m, ids)) if cone else (_NONE, _NONE)
    off = kernels.vertex_corners(fac, n, corners, nxt, prv)
    out = np.empty((m, 3, 3))
    group = np.empty((m, 3) if groups else (0, 3), np.int64)
    hard = _NONE  # fan_corner_normals over every vertex
    if cone:
        normal, easy = _smooth_fans(fac, unit, angles, off, nxt, prv, crease_angle_deg, threads)
        del nxt, prv  # before the writes below fill ``out``: the two are not held at once
        run_ranges(lambda a, b: kernels.write_smooth_corners(fac, normal, easy, off, a, b, out, group),
                   even_bounds(m, threads))
        del normal
        hard = np.flatnonzero(~easy)
        if not hard.size:
            return (out, group) if groups else out
    cos_limit = float(np.cos(np.radians(crease_angle_deg)))
    run_ranges(lambda a, b: kernels.fan_corner_normals(fac, unit, angles, off, corners, cos_limit, C.NORMAL_EPS_SQ,
                                                       hard, a, b, out, group), even_bounds(hard.size or n, threads))
    return (out, group) if groups else out


_NONE = np.empty(0, np.int64)


def _smooth_fans(fac, unit, angles, off, nxt, prv, crease_angle_deg, threads) -> tuple[np.ndarray, np.ndarray]:
    """(normal, easy): each vertex's unit normal (kernels.vertex_normals) and whether its whole fan
    is one smooth group (kernels.smooth_fans), so that its corners take that normal, face by face:
    fan_corner_normals' own values (the same sum in the same order, normalised the same way),
    without the walk around the fan."""
    n = off.shape[0] - 1
    normal, low = np.zeros((n, 3)), np.empty(n)
    kernels.vertex_normals(fac, unit, angles, C.NORMAL_EPS_SQ, normal, low)
    cos_cone = float(np.cos(np.radians(crease_angle_deg) / 2.0)) + C.FAN_CONE_MARGIN
    easy = np.empty(n, np.bool_)
    run_ranges(lambda a, b: kernels.smooth_fans(off, nxt, prv, low, cos_cone, a, b, easy), even_bounds(n, threads))
    return normal, easy


@dataclass
class BakeHiPoly:
    """The hi-poly as the bake uses it, built once per asset and shareable (the Hausdorff
    measurement's ``scene.closest``, the cube map's occluder): the surface in spatial order
    (spatially_ordered_hi), its Embree scene and its corner normals. Triangle ids of the scene's
    answers refer to ``faces``, not to the input's; distances and points are the same surface's.
    Whoever made it closes the scene (``close()`` or ``with``)."""

    positions: np.ndarray  # (n,3) float64
    faces: np.ndarray  # (m,3) uint32
    scene: object  # queries.HiPolyScene of positions, faces
    normals: np.ndarray  # (m,3,3) corner normals (hi_corner_normals)
    bbox_diagonal: float
    appearance: object = None  # mesh.appearance.Appearance with its corners in ``faces``' order, or None

    def close(self) -> None:
        self.scene.close()

    def __enter__(self) -> "BakeHiPoly":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def prepare_hi_poly(positions: np.ndarray, faces: np.ndarray, crease_angle_deg: float, threads: int | None = None,
                    processes: int | None = None, appearance=None) -> BakeHiPoly:
    """Spatial order, the HiPolyScene (threads, processes as its own) and the corner normals of a
    hi-poly, the normals computed (on ``threads`` threads) from a second thread while the scene's
    BVH is built (the build releases the GIL); appearance (its corners row for row with ``faces``)
    put in the same order."""
    from ..compute.queries import HiPolyScene, default_workers

    threads = int(threads or default_workers())
    # uint32: the scene keeps these
    pos, fac, order = spatially_ordered_hi(positions, faces, threads, np.uint32, with_order=True)
    if appearance is not None:  # its corners row for row with the ordered faces, gathered on the threads
        corners = np.ascontiguousarray(appearance.corners)
        ordered = np.empty_like(corners)
        _run_split(lambda a, b: kernels.gather_faces(corners, order, -1, a, b, ordered), len(order), threads)
        appearance = replace(appearance, corners=ordered)
    del order
    with cf.ThreadPoolExecutor(max_workers=1) as pool:
        # on all ``threads`` too: the BVH build does not keep every core busy
        normals = pool.submit(hi_corner_normals, pos, fac, crease_angle_deg, threads)
        try:
            scene = HiPolyScene(pos, fac, threads=threads, processes=processes)
        finally:
            normals_value = normals.result()
    return BakeHiPoly(pos, fac, scene, normals_value, float(np.linalg.norm(extent(pos))),
                      appearance)


def normalize_rows(v: np.ndarray, fallback=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Unit rows and a mask of rows that had a usable length (others get ``fallback``)."""
    length = np.sqrt(np.einsum("...i,...i->...", v, v))
    ok = length > C.BAKE_MIN_VECTOR_LENGTH
    if ok.all():
        return v / length[..., None], ok
    out = v / np.where(ok, length, 1.0)[..., None]
    out[~ok] = fallback
    return out, ok


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (k,3) arrays (np.cross with less temporary traffic)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    np.multiply(a1, b2, out=out[..., 0])
    out[..., 0] -= a2 * b1
    np.multiply(a2, b0, out=out[..., 1])
    out[..., 1] -= a0 * b2
    np.multiply(a0, b1, out=out[..., 2])
    out[..., 2] -= a1 * b0
    return out


def tangent_basis(t_interp: np.ndarray, n_interp: np.ndarray, sign: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, B, N) exactly as the shader builds them: unnormalised T and N, B = sign * cross(N, T)."""
    return t_interp, sign[:, None] * _cross(n_interp, t_interp), n_interp


def encode_tangent_space(n_obj: np.ndarray, T: np.ndarray, B: np.ndarray, N: np.ndarray) -> np.ndarray:
    """Tangent-space unit vectors t with normalize(t.x*T + t.y*B + t.z*N) == n_obj.

    Inverse of M = [T B N] by cross products: M^-1 has rows (B x N, N x T, T x B) / det.
    A singular basis (degenerate UVs) keeps the flat normal (0,0,1).
    """
    bxn, nxt, txb = _cross(B, N), _cross(N, T), _cross(T, B)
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


def _cage(options: BakeOptions) -> float:
    """The ray mode's cage distance in object units; BakeError when the options give none."""
    if options.cage_distance is None:
        raise BakeError("ray mode needs BakeOptions.cage_distance (object units)")
    return float(options.cage_distance)


def find_hi_points(scene, p: np.ndarray, n_unit: np.ndarray, options: BakeOptions):
    """Corresponding hi-poly (triangle, barycentrics, height) for lo-poly points p with unit normals.

    height = signed distance from lo to hi along the lo normal (outward positive).
    Returns (triangle, bary, height, missed) where missed marks ray misses that fell
    back to the closest point.
    """
    k = p.shape[0]
    missed = np.zeros(k, dtype=bool)
    if options.mode == "ray":
        cage = _cage(options)
        origins = n_unit * cage
        origins += p
        hits = scene.cast(origins, np.negative(n_unit), 2.0 * cage)
        del origins
        tri = hits.triangle.astype(np.int64)
        bary = hits.bary
        height = cage - hits.t
        missed = ~hits.hit
        if missed.any():
            _closest_fallback(scene, p[missed], n_unit[missed], np.flatnonzero(missed), tri, bary, height)
    elif options.mode == "closest":
        close = scene.closest(p)
        tri, bary = close.triangle.astype(np.int64), close.bary
        height = np.einsum("ij,ij->i", close.point - p, n_unit)
    else:
        raise BakeError(f"unknown bake mode '{options.mode}'")
    _check_found(tri)
    return tri, bary, height, missed


def find_cage_hits(scene, corner_table: np.ndarray, lo_tri: np.ndarray, lo_bary: np.ndarray, options: "BakeOptions"):
    """Ray mode of ``find_hi_points`` for lo-poly samples, without (k,3) arrays of points or rays.

    corner_table: (m,3,6) lo-poly corner positions | normals (``corner_table_of``); lo_tri (k,)
    int64, lo_bary (k,3) the samples. The scene makes each chunk's cage rays itself
    (``HiPolyScene.cast_cage``); only the misses are interpolated here, for their fallback.
    """
    cage = _cage(options)
    hits = scene.cast_cage(corner_table, lo_tri, lo_bary, cage)
    tri = hits.triangle.astype(np.int64)
    bary = hits.bary
    height = cage - hits.t
    missed = ~hits.hit
    if missed.any():
        idx = np.flatnonzero(missed)
        tri[idx], bary[idx], height[idx] = _closest_of_samples(scene, corner_table, lo_tri, lo_bary, idx)
    _check_found(tri)
    return tri, bary, height, missed


def _closest_of_samples(scene, corner_table, lo_tri, lo_bary, idx: np.ndarray):
    """(triangle, bary, height) of the closest hi-poly point to lo-poly samples idx (the ray
    misses' fallback): their points and unit normals interpolated, height along the normal."""
    p, n_unit = np.empty((idx.size, 3)), np.empty((idx.size, 3))
    kernels.lo_points(corner_table, lo_tri[idx], lo_bary[idx], 0, idx.size, p, n_unit, C.BAKE_MIN_VECTOR_LENGTH)
    close = scene.closest(p)
    return close.triangle, close.bary, np.einsum("ij,ij->i", close.point - p, n_unit)


def _closest_fallback(scene, p: np.ndarray, n_unit: np.ndarray, idx: np.ndarray, tri, bary, height) -> None:
    """Ray misses idx (points p, unit normals n_unit) take the closest hi-poly point, in place."""
    close = scene.closest(p)
    tri[idx] = close.triangle
    bary[idx] = close.bary
    height[idx] = np.einsum("ij,ij->i", close.point - p, n_unit)


def _check_found(tri: np.ndarray) -> None:
    bad = tri < 0
    if bad.any():
        raise BakeError(f"{int(bad.sum())} texels found no hi-poly surface (non-finite lo-poly positions?)")


# ------------------------------------------------------------ per-sample shading (pipeline/compute/kernels.py)
def corner_table_of(corner_values: np.ndarray) -> np.ndarray:
    """(m,3,c) per-corner values as the kernels read them: contiguous float64, a triangle's 3 x c
    values adjacent (a lerp reads a few cache lines, where a (c,3,m) layout would scatter its reads)."""
    return np.ascontiguousarray(corner_values, dtype=np.float64)


def _run_split(fn, k: int, threads: int) -> None:
    """fn(a, b) over [0, k) in ``threads`` equal parts on threads (fn is a nogil kernel call)."""
    run_ranges(fn, even_bounds(k, threads if k >= MIN_SPLIT_SAMPLES else 1))


def _dilation_source(coverage: np.ndarray, padding: int) -> tuple[np.ndarray, np.ndarray]:
    """What ``images.dilate(map, coverage, padding)`` does to any map, as indices.

    Returns (grow, source): flat indices of the texels the dilation fills and of
    the covered texel each one copies (pipeline.compute.kernels.nearest_covered, which
    images.dilate applies too), so it is computed once for all maps.
    """
    from ..compute.kernels import nearest_covered

    return nearest_covered(coverage, padding)


def _cast_and_shade(scene, pos_nrm, lo_tri, lo_bary, pixel, cage: float, height, missed, shade_args, keep=None) -> None:
    """Ray mode at one sample per texel: cast the cage rays of samples (lo_tri, lo_bary, pixel)
    and shade each chunk's hits into the maps on its casting thread (``HiPolyScene.cast_cage``
    with a consumer), so no (k,)-sized hit arrays are made and the hits are shaded while in
    cache. Writes height (signed lo-to-hi distance, unset where missed) and missed (the ray
    misses, which stay unshaded) in place; keep: None, or (triangle (k,), bary (k, 3)) arrays
    that receive the hits (-1 where missed) for the maps read at the hits (bake.surface_maps)."""
    hn, frame, res, *rest = shade_args

    def consume(a: int, b: int, hits) -> None:
        np.subtract(cage, hits.t, out=height[a:b])
        np.logical_not(hits.hit, out=missed[a:b])
        if keep is not None:
            keep[0][a:b] = hits.triangle
            keep[1][a:b] = hits.bary
        kernels.shade_into_maps(hn, hits.triangle, hits.bary, a, frame, lo_tri, lo_bary, pixel, res, a, b, *rest)

    scene.cast_cage(pos_nrm, lo_tri, lo_bary, cage, consume)


def fill_uncovered(img: np.ndarray, coverage: np.ndarray, value, threads: int = 1) -> None:
    """Texels of img ((res*res, c)) outside the charts (not ``coverage``) take ``value`` (c,),
    in ``threads`` parts at once."""
    covered, fill = coverage.reshape(-1), np.asarray(value, dtype=np.float64)
    run_ranges(lambda a, b: kernels.fill_outside(img, covered, fill, a, b), even_bounds(img.shape[0], threads))


def _fallback_and_shade(scene, pos_nrm, lo_tri, lo_bary, pixel, height, missed, shade_args, keep=None) -> None:
    """The ray misses of ``_cast_and_shade`` take the closest hi-poly point (height in place, and
    the hit in ``keep`` as there) and are shaded into the maps."""
    idx = np.flatnonzero(missed)
    if idx.size == 0:
        return
    hn, frame, res, *rest = shade_args
    tri, bary, height[idx] = _closest_of_samples(scene, pos_nrm, lo_tri, lo_bary, idx)
    _check_found(tri)
    if keep is not None:
        keep[0][idx], keep[1][idx] = tri, bary
    kernels.shade_into_maps(hn, tri, bary, 0, frame, lo_tri[idx], lo_bary[idx], pixel[idx], res, 0, idx.size, *rest)


def bake_maps(lo: LoPolySurface, hi_scene, hi_corner_normals: np.ndarray, options: BakeOptions, *,
              hi_positions: np.ndarray | None = None, hi_faces: np.ndarray | None = None,
              appearance=None) -> BakedMaps:
    """Bake the requested maps. hi_corner_normals: (M,3,3) per-corner normals of the hi-poly mesh.

    The maps read at the hits (bake.surface_maps): "base_color" needs ``appearance`` (a
    mesh.appearance.Appearance, corners in the scene's face order): without one it is not baked
    and stats["warnings"] says so; "ao", "bent_normal" and "thickness" need the scene's mesh
    (hi_positions, hi_faces) and options.ao_distance; "curvature" the scene's mesh (its range,
    1 / object units, in stats["curvature_range"], times the hi-poly's bbox diagonal in
    stats["curvature_range_relative"]).

    Threads: with ``options.threads`` (default: ``hi_scene.threads``) above 1 the
    dilation map (and, at one sample per texel, the background of the texels outside the
    charts) is made on a second thread while the queries and the shading run (the queries use
    the scene's own threads).  Results do not depend on it (tests/test_bake.py).
    """
    if options.mode == "ray":
        _cage(options)  # refused before any work
    timings = {}
    t0 = time.perf_counter()
    res = options.resolution
    threads = max(1, int(options.threads or getattr(hi_scene, "threads", 1) or 1))
    want_tangent = "normal_tangent" in options.maps
    want_object = "normal_object" in options.maps
    warnings = []
    want_base = "base_color" in options.maps and appearance is not None
    if "base_color" in options.maps and appearance is None:
        warnings.append("base_color not baked: the hi-poly has no vertex colours or textures")
    want_ao = "ao" in options.maps
    want_bent = "bent_normal" in options.maps
    want_thick = "thickness" in options.maps
    want_curv = "curvature" in options.maps
    rays_wanted = want_ao or want_bent or want_thick
    if rays_wanted and (options.ao_distance is None or hi_positions is None or hi_faces is None):
        raise BakeError("the ao, bent_normal and thickness maps need BakeOptions.ao_distance (object units) and the "
                        "hi-poly's positions and faces")
    if want_curv and (hi_positions is None or hi_faces is None):
        raise BakeError("the curvature map needs the hi-poly's positions and faces")
    samples = rasterize_uv(lo.corner_uvs, res, options.samples_per_texel, conservative=True, threads=threads)
    k = samples.count
    if k == 0:
        raise BakeError("the UV layout covers no texel")
    coverage = coverage_mask(samples)
    texels = int(coverage.sum())
    stray = k - texels if options.samples_per_texel == 1 and 0 < k - texels <= C.BAKE_STRAY_OVERLAP_FRACTION * k else 0
    if stray:  # a few texels where triangles overlap in UV: their first sample only
        samples = first_per_texel(samples)
        k = samples.count
    one_each = texels == k  # one sample per covered texel (1 spp, charts do not overlap)
    fills = {}  # map name -> (its image, its value outside the charts)
    if one_each:  # shaded straight into the maps (float32: they are written as 16-bit PNG)
        unused = np.empty((0, 3), dtype=np.float32)
        img_obj = np.empty((res * res, 3), dtype=np.float32) if want_object else unused
        img_tan = np.empty((res * res, 3), dtype=np.float32) if want_tangent else unused
        # beyond the padding: object map 0.5 (the zero vector), tangent map flat (never zero)
        if want_object:
            fills["normal_object"] = (img_obj, (0.5, 0.5, 0.5))
        if want_tangent:
            fills["normal_tangent"] = (img_tan, (0.5, 0.5, 1.0))

    def from_coverage():
        """What depends only on the coverage: the dilation map (grow, source), and the background
        of the maps' texels outside the charts (they are not shaded)."""
        grow_source = _dilation_source(coverage, options.padding)
        for img, value in fills.values():
            fill_uncovered(img, coverage, value)
        return grow_source

    # with threads to spare, made beside the queries and the shading
    beside = start_beside(from_coverage) if threads > 1 else None
    try:
        timings["rasterize"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        pos_nrm = corner_table_of(np.concatenate([lo.corner_positions, lo.corner_normals], axis=2))
        hn = np.ascontiguousarray(np.asarray(hi_corner_normals, dtype=np.float64).reshape(-1, 9))
        frame = (corner_table_of(np.concatenate([lo.corner_tangents, lo.corner_normals], axis=2))  # T xyz, sign, N xyz
                 if want_tangent else np.zeros((1, 3, 7)))
        consts = (C.BAKE_MIN_VECTOR_LENGTH, C.BAKE_MIN_BASIS_DET)
        if one_each:
            shade_args = (hn, frame, res, img_obj, img_tan, want_object, want_tangent, *consts)
        if options.mode == "ray" and hasattr(hi_scene, "cast_cage") and one_each:
            # each ray chunk is shaded into the maps on its casting thread as it is cast
            height, missed = np.empty(k), np.empty(k, dtype=bool)
            keep = (np.empty(k, np.int32), np.empty((k, 3))) if want_base or rays_wanted or want_curv else None
            _cast_and_shade(hi_scene, pos_nrm, samples.triangle, samples.bary, samples.pixel,
                            _cage(options), height, missed, shade_args, keep)
            timings["queries"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            _fallback_and_shade(hi_scene, pos_nrm, samples.triangle, samples.bary, samples.pixel, height, missed,
                                shade_args, keep)
            if keep is not None:
                tri, bary = keep
        else:
            lo_tri = np.ascontiguousarray(samples.triangle)  # int32 as rasterised: the kernels take any integer
            lo_bary = np.ascontiguousarray(samples.bary, dtype=np.float64)
            if options.mode == "ray" and hasattr(hi_scene, "cast_cage"):
                tri, bary, height, missed = find_cage_hits(hi_scene, pos_nrm, lo_tri, lo_bary, options)
            elif options.mode == "closest" and hasattr(hi_scene, "closest_samples"):
                tri, bary, height = hi_scene.closest_samples(pos_nrm, lo_tri, lo_bary)
                _check_found(tri)
                missed = np.zeros(k, dtype=bool)
            else:
                p, n_unit = np.empty((k, 3)), np.empty((k, 3))
                _run_split(lambda a, b: kernels.lo_points(pos_nrm, lo_tri, lo_bary, a, b, p, n_unit,
                                                          C.BAKE_MIN_VECTOR_LENGTH), k, threads)
                tri, bary, height, missed = find_hi_points(hi_scene, p, n_unit, options)
                del p, n_unit
            timings["queries"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            tri = np.ascontiguousarray(tri)  # int32 or int64: the kernels take either
            bary = np.ascontiguousarray(bary, dtype=np.float64)
            if one_each:
                _run_split(lambda a, b: kernels.shade_into_maps(hn, tri, bary, 0, frame, lo_tri, lo_bary, samples.pixel,
                                                                res, a, b, *shade_args[3:]), k, threads)
            else:
                unused = np.empty((3, 0))
                n_obj = np.empty((3, k)) if want_object else unused
                n_tan = np.empty((3, k)) if want_tangent else unused
                _run_split(lambda a, b: kernels.shade(
                    hn, tri, bary, frame, lo_tri, lo_bary, a, b, n_obj, n_tan, want_object, want_tangent, *consts), k, threads)
        timings["shade"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        grow, source = beside.result() if beside is not None else from_coverage()
        if not one_each:
            flat = samples.pixel[:, 0].astype(np.int64) * res + samples.pixel[:, 1]
            counts = np.bincount(flat, minlength=res * res)
            cov_idx = np.flatnonzero(counts > 0)

        def finish(img: np.ndarray, fill=None) -> np.ndarray:
            """The dilation on a map whose covered texels are written, after the background ``fill``
            of the others (None: done already)."""
            c = img.shape[1]
            if fill is not None:
                fill_uncovered(img, coverage, fill, threads)
            # grown texels are never sources (those are covered): parts of them copy side by side
            run_ranges(lambda a, b: kernels.dilate_from(img, grow[a:b], source[a:b]),
                       even_bounds(grow.size, threads if grow.size >= MIN_SPLIT_SAMPLES else 1))
            return img.reshape((res, res, c)) if c > 1 else img.reshape(res, res)

        def image(fill, values: np.ndarray, unit: bool) -> np.ndarray:
            """(res, res, c) map of per-sample values (c, k): unit vectors stored as v * 0.5 + 0.5
            (several samples per texel: their normalised sum), or scalars stored as they are
            (several: their mean); ``fill`` beyond the dilation."""
            c = values.shape[0]
            img = np.empty((res * res, c), dtype=np.float32)
            scale, offset = (0.5, 0.5) if unit else (1.0, 0.0)
            if one_each:
                kernels.scatter_map(img, res, samples.pixel, values, scale, offset)
            else:
                if unit and c != 3:
                    raise BakeError(f"unit-vector maps have 3 channels, got {c}")
                kernels.accumulate_map(img, res, samples.pixel, np.ascontiguousarray(values), unit, scale, offset,
                                       C.BAKE_MIN_VECTOR_LENGTH)
            return finish(img, fill)

        maps = {}
        stats = {"samples": k, "texels": texels, "coverage": texels / float(res * res), "overlap_samples_dropped": stray}
        if one_each:  # the normal maps' background is filled already
            for name, (img, _) in fills.items():
                maps[name] = finish(img)
        else:
            if want_object:
                maps["normal_object"] = image((0.5, 0.5, 0.5), n_obj, unit=True)
            if want_tangent:
                maps["normal_tangent"] = image((0.5, 0.5, 1.0), n_tan, unit=True)
        timings["images"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if want_base:
            from .surface_maps import base_color_into, base_color_values

            stats["base_color_source"] = appearance.describe()
            if one_each:  # the colours go straight into their texels; beyond the dilation: their mean
                img = np.empty((res * res, 3), dtype=np.float32)
                mean = base_color_into(appearance, tri, bary, samples.pixel, img, threads)
                maps["base_color"] = finish(img, tuple(mean))
            else:
                values = base_color_values(appearance, tri, bary, threads)
                maps["base_color"] = image(tuple(values.mean(axis=1)), values, unit=False)
        if rays_wanted:
            from .surface_maps import ao_values, thickness_values

            spp = max(1, -(-k // texels))  # samples per covered texel
            diagonal = float(np.linalg.norm(extent(np.asarray(hi_positions, dtype=np.float64))))
            rays = max(1, -(-int(options.ao_rays) // spp))
            ray_args = (hi_scene, hi_positions, hi_faces, tri, bary, rays, float(options.ao_distance),
                        C.AO_RAY_OFFSET_REL * diagonal)
            stats["ao_rays_per_sample"] = rays
            if want_thick:
                maps["thickness"] = image((1.0,), thickness_values(*ray_args)[None, :], unit=False)
                stats["thickness_reach"] = float(options.ao_distance)
        if want_ao or want_bent:
            origins = None
            if options.ao_origin == "lo":
                origins = (np.empty((k, 3)), np.empty((k, 3)))
                lo_tri_s = np.ascontiguousarray(samples.triangle)
                lo_bary_s = np.ascontiguousarray(samples.bary, dtype=np.float64)
                _run_split(lambda a, b: kernels.lo_points(pos_nrm, lo_tri_s, lo_bary_s, a, b, *origins,
                                                          C.BAKE_MIN_VECTOR_LENGTH), k, threads)
            elif options.ao_origin != "hi":
                raise BakeError(f"unknown ao_origin '{options.ao_origin}'")
            ao, bent = ao_values(*ray_args, bent=want_bent, origins=origins)
            if want_ao:
                maps["ao"] = image((1.0,), ao[None, :], unit=False)
            if want_bent:
                maps["bent_normal"] = image((0.5, 0.5, 1.0), _tangent_space(bent, lo, samples, threads), unit=True)
        if want_curv:
            from .surface_maps import curvature_encode, curvature_range, curvature_values, vertex_mean_curvature

            curv = curvature_values(vertex_mean_curvature(hi_positions, hi_faces), hi_faces, tri, bary)
            diagonal = float(np.linalg.norm(extent(np.asarray(hi_positions, dtype=np.float64))))
            span = curvature_range(curv, diagonal)
            maps["curvature"] = image((0.5,), curvature_encode(curv, span)[None, :], unit=False)  # beyond: flat
            stats["curvature_range"] = span
            stats["curvature_range_relative"] = span * diagonal
        if want_base or rays_wanted or want_curv:
            timings["surface_maps"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        h_cov = height if one_each else np.bincount(flat, weights=height, minlength=res * res)[cov_idx] / counts[cov_idx]
        if "height" in options.maps:
            maps["height"] = image((0.0,), height[None, :], unit=False)
        stats["height_min"] = float(h_cov.min())
        stats["height_max"] = float(h_cov.max())
        miss_rows = samples.pixel[np.flatnonzero(missed)]  # one integer index, not a boolean index per column
        miss = np.zeros(res * res, dtype=bool)
        miss[miss_rows[:, 0].astype(np.int64) * res + miss_rows[:, 1]] = True
        miss = miss.reshape(res, res)
        stats["ray_misses"] = int(miss_rows.shape[0])
        stats["miss_fraction"] = miss_rows.shape[0] / k
        timings["images"] += time.perf_counter() - t0
    finally:
        if beside is not None:  # never return (or raise) while it still writes into the maps
            cf.wait([beside])
    stats["timings"] = {key: round(v, 6) for key, v in timings.items()}
    if warnings:
        stats["warnings"] = warnings
    for name, img in maps.items():
        if not np.isfinite(img).all():
            raise BakeError(f"{name} map has non-finite texels")
    return BakedMaps(maps.get("normal_tangent"), maps.get("normal_object"), maps.get("height"), coverage, miss, stats,
                     base_color=maps.get("base_color"), ao=maps.get("ao"), bent_normal=maps.get("bent_normal"),
                     thickness=maps.get("thickness"), curvature=maps.get("curvature"))


def _tangent_space(directions: np.ndarray, lo: LoPolySurface, samples, threads: int) -> np.ndarray:
    """(3, k) MikkTSpace tangent-space unit vectors of object-space directions (k, 3) at the
    samples, encoded by the normal map's own kernel (kernels.shade, each direction handed over as
    a triangle whose three corner normals are that direction)."""
    k = directions.shape[0]
    per_corner = np.ascontiguousarray(np.tile(np.asarray(directions, dtype=np.float64), 3))  # (k, 9)
    ids = np.arange(k, dtype=np.int64)
    first_corner = np.zeros((k, 3))
    first_corner[:, 0] = 1.0
    frame = corner_table_of(np.concatenate([lo.corner_tangents, lo.corner_normals], axis=2))
    out, unused = np.empty((3, k)), np.empty((3, 0))
    lo_tri = np.ascontiguousarray(samples.triangle)
    lo_bary = np.ascontiguousarray(samples.bary, dtype=np.float64)
    _run_split(lambda a, b: kernels.shade(per_corner, ids, first_corner, frame, lo_tri, lo_bary, a, b, unused, out,
                                          False, True, C.BAKE_MIN_VECTOR_LENGTH, C.BAKE_MIN_BASIS_DET), k, threads)
    return out


def tangent_object_consistency(tangent_map: np.ndarray, object_map: np.ndarray, lo: LoPolySurface, resolution: int,
                               scale=None) -> dict:
    """Decode the tangent map with the lo-poly's tangent frames and compare with the object map, per texel.

    Both maps are (res,res,3): encoded [0,1] as read back from the files, or the files' integer
    codes with ``scale`` the float32 step that decodes them as read_image does
    (export.images.png_code_scale), read texel by texel (no decoded copy of either map).
    Evaluated at texel centres inside charts (conservative border texels excluded: their
    frame is extrapolated). Returns mean, p99 and max angle in degrees.
    """
    samples = rasterize_uv(lo.corner_uvs, resolution, 1, conservative=False)
    frame = corner_table_of(np.concatenate([lo.corner_tangents, lo.corner_normals], axis=2))  # T xyz, sign, N xyz
    angle = np.empty(samples.count)
    kernels.decode_angles(np.ascontiguousarray(tangent_map), np.ascontiguousarray(object_map), scale is not None,
                          float(scale or 1.0), samples.pixel, frame, samples.triangle, samples.bary,
                          C.BAKE_MIN_VECTOR_LENGTH, angle)
    return {"mean_deg": float(angle.mean()), "p99_deg": float(np.percentile(angle, 99)), "max_deg": float(angle.max())}


def bake_asset_maps(hi, surface, s, cores: int | None = None, hi_bake=None):
    """Bake the maps the asset's settings ask for from the hi-poly mesh.

    hi_bake: a bake.BakeHiPoly of ``hi`` (bake.prepare_hi_poly with s.crease_angle) to bake from,
    shared with other consumers and left open; without it one is made here and closed: the
    hi-poly's triangles put in spatial order (the same result as mesh.ordering.spatially_ordered: hits and
    their normals close in memory for neighbouring texels), its Embree scene, its corner normals.
    """
    own = hi_bake is None
    if own:
        hi_bake = prepare_hi_poly(hi.positions, hi.faces, s.crease_angle, cores, cores, hi.appearance)
    try:
        options = BakeOptions(
            resolution=s.map_resolution,
            samples_per_texel=s.samples_per_texel,
            mode=s.bake_mode,
            cage_distance=s.cage_distance * hi_bake.bbox_diagonal,
            padding=s.uv_padding,
            maps=s.maps,
            ao_rays=s.ao_rays,
            ao_distance=s.ao_distance * hi_bake.bbox_diagonal,
            ao_origin=s.ao_origin,
        )
        return bake_maps(surface, hi_bake.scene, hi_bake.normals, options, hi_positions=hi_bake.positions,
                         hi_faces=hi_bake.faces, appearance=hi_bake.appearance)
    finally:
        if own:
            hi_bake.close()
