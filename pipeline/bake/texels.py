"""Rasterise the lo-poly UV layout into texel samples (which triangle, which barycentrics).

A scan-line rasteriser (compiled loops in pipeline/compute/kernels.py) with the edge functions of Pineda,
"A parallel algorithm for polygon rasterization" (SIGGRAPH 1988) and the
top-left fill convention of Direct3D 10 / OpenGL: a sample exactly on an edge
belongs to the triangle for which that edge is a top or left edge, so on a UV
layout whose charts do not overlap every sample belongs to at most one triangle
and samples on shared edges to exactly one.

Chosen over drawing the layout with moderngl (llvmpipe, EGL) into float render targets,
which is no faster and not exact: llvmpipe snaps vertices to 1/256 texel (some texels go to
a different triangle) and interpolates barycentrics in float32.  So: exact (float64 edge
functions with identical bits on both sides of a shared edge), barycentrics rather than
interpolated attributes, 4 and 16 samples per texel without MSAA resolve rules, and no GL
context.  Timings: lopoly/bench/bench_bake.py.

Conventions (one place, here):
- UV origin lower-left; image row 0 is the top row: ``row = floor((1 - v) * res)``,
  ``col = floor(u * res)`` (``uv_to_image``).
- Samples sit at texel centres (spp = 1) or on a regular n x n grid of sub-cell
  centres (spp = n², n = 2 or 4); ``sample_index = sub_row * n + sub_col``, sub-rows
  counted from the top of the texel.
- Degenerate (zero UV area) and non-finite triangles cover no sample; nothing is NaN.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .. import constants as C
from ..compute import kernels
from ..compute.morton import morton_order
from ..compute.parallel import even_bounds, run_ranges
from ..errors import BakeError


@dataclass(frozen=True)
class TexelSamples:
    """Samples of a UV layout, one row per (texel, supersample, triangle) found.

    pixel: (k,2) int32 (row, col); row 0 = top of the image, row = floor((1 - v) * res).
    triangle: (k,) int32 lo-poly triangle id.
    bary: (k,3) float64 barycentrics of the sample in that triangle (corners 0,1,2),
          non-negative and summing to 1.
    sample_index: (k,) int32 which supersample of the texel (0 .. spp-1).
    resolution: map width = height in texels.
    samples_per_texel: 1, 4 or 16.
    snapped: (k,) bool — True for samples added by the conservative pass, whose
             position was moved onto the nearest touching triangle.

    Order: triangle by triangle (in the Z order of their UV centroids, z_ordered), then
    row, then column — the rays of one triangle are coherent, and so are those of
    neighbouring triangles.  Overlapping charts (stacked or mirrored UVs) produce more
    than one row for the same (pixel, sample_index).
    """

    pixel: np.ndarray
    triangle: np.ndarray
    bary: np.ndarray
    sample_index: np.ndarray
    resolution: int
    samples_per_texel: int
    snapped: np.ndarray = field(default=None)  # type: ignore[assignment]
    # (res, res) bool texels with a sample, when the rasteriser already has it (coverage_mask)
    covered: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.snapped is None:
            object.__setattr__(self, "snapped", np.zeros(self.triangle.shape[0], dtype=bool))

    @property
    def count(self) -> int:
        return int(self.triangle.shape[0])


# --------------------------------------------------------------- conventions
def uv_to_image(uv: np.ndarray, resolution: int) -> np.ndarray:
    """Continuous image coordinates (row, col) of uv points (..., 2): col = u * res, row = (1 - v) * res.

    The only place where v is flipped; a texel (r, c) spans [r, r+1) x [c, c+1).
    """
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([(1.0 - uv[..., 1]) * resolution, uv[..., 0] * resolution], axis=-1)


def image_to_uv(rowcol: np.ndarray, resolution: int) -> np.ndarray:
    """Inverse of ``uv_to_image``: (row, col) (..., 2) -> uv (..., 2)."""
    rc = np.asarray(rowcol, dtype=np.float64)
    return np.stack([rc[..., 1] / resolution, 1.0 - rc[..., 0] / resolution], axis=-1)


def sample_offsets(samples_per_texel: int) -> np.ndarray:
    """(spp, 2) (row, col) offsets of the supersamples inside a texel, in texel units, by sample_index."""
    n = grid_side(samples_per_texel)
    sub = (np.arange(n) + 0.5) / n
    rr, cc = np.meshgrid(sub, sub, indexing="ij")
    return np.stack([rr.ravel(), cc.ravel()], axis=1)


def grid_side(spp: int) -> int:
    if spp not in C.SAMPLES_PER_TEXEL_CHOICES:
        raise BakeError(f"samples_per_texel must be one of {C.SAMPLES_PER_TEXEL_CHOICES}, got {spp}")
    return int(round(np.sqrt(spp)))


# ---------------------------------------------------------------- rasteriser
def sample_space(uv: np.ndarray, samples_per_side: int) -> np.ndarray:
    """uv points (..., 2) in the rasteriser's sample space (x = column, y = row, y down): the
    integer point (x, y) is the sample in sample-column x, sample-row y of a map with
    ``samples_per_side`` samples per side."""
    P = np.empty_like(uv)
    P[..., 0] = uv[..., 0] * samples_per_side - 0.5
    P[..., 1] = (1.0 - uv[..., 1]) * samples_per_side - 0.5
    return P


def edge_setup(P: np.ndarray):
    """Edge functions of triangles P (m,3,2) in sample space (x = column, y = row, y down).

    Edge k runs from corner k+1 to corner k+2 (opposite corner k).  Each is
    evaluated as F = A x + (B y + C) with (A, B, C) computed from the edge's
    lexicographically smaller endpoint, so the two triangles sharing an edge get
    bitwise-opposite coefficients and bitwise-opposite F at every sample; the
    sign is then flipped so the interior is F > 0.  ``incl`` is the top-left rule
    for F == 0.  Returns (A, B, Cc, incl) each (m,3), and the non-degenerate mask.
    """
    a = P[:, [1, 2, 0]]
    b = P[:, [2, 0, 1]]
    a_first = (a[..., 0] < b[..., 0]) | ((a[..., 0] == b[..., 0]) & (a[..., 1] < b[..., 1]))
    lo = np.where(a_first[..., None], a, b)
    hi = np.where(a_first[..., None], b, a)
    dx = hi[..., 0] - lo[..., 0]
    dy = hi[..., 1] - lo[..., 1]
    A = -dy
    B = dx
    Cc = dy * lo[..., 0] - dx * lo[..., 1]
    # Orientation from the sum of the three edge functions (= twice the signed
    # area, independent of the point): evaluated at corner 0 it is E_0(p0).
    e0_at_p0 = A[:, 0] * P[:, 0, 0] + (B[:, 0] * P[:, 0, 1] + Cc[:, 0])
    sign_edge = np.where(a_first, 1.0, -1.0)  # E_k over the directed edge a->b = sign_edge * E_canon
    area_sign = np.sign(e0_at_p0 * sign_edge[:, 0])
    valid = np.isfinite(P).all(axis=(1, 2)) & np.isfinite(area_sign) & (area_sign != 0)
    s = sign_edge * area_sign[:, None]
    A, B, Cc = A * s, B * s, Cc * s
    # Direction of the edge in the traversal that has the interior on the
    # positive side; top-left rule: an edge is owned if it goes up (dy < 0, a
    # left edge) or is horizontal going right (a top edge) — with y down.
    ddx = (b[..., 0] - a[..., 0]) * area_sign[:, None]
    ddy = (b[..., 1] - a[..., 1]) * area_sign[:, None]
    incl = (ddy < 0) | ((ddy == 0) & (ddx > 0))
    return A, B, Cc, incl, valid


def rasterize_uv(corner_uvs: np.ndarray, resolution: int, samples_per_texel: int = 1, conservative: bool = False,
                 threads: int = 2) -> TexelSamples:
    """Every sample of a ``resolution``² map that lies in a lo-poly triangle of the UV layout.

    corner_uvs: (m,3,2) per-triangle-corner uv, origin lower-left (uv outside
    [0,1] is clipped to the map; triangles with a non-finite uv or one beyond
    ``UV_MAX_ABS`` cover nothing).  samples_per_texel: 1 (texel centres), 4 or 16
    (regular sub-grid, see ``sample_offsets``).

    A sample strictly inside a triangle belongs to it; one exactly on an edge or
    corner belongs to the triangle for which that edge is top or left (so each
    sample of a non-overlapping layout belongs to exactly one triangle).

    conservative: also give every texel that has no covered sample but whose
    square a triangle's interior touches (chart borders) a full set of samples,
    each moved to the nearest point of the touching triangle nearest to the texel
    centre (clamped barycentrics; ``snapped`` marks them) — so borders have no holes.
    They come after the scan's samples.

    threads: the scan runs on this many threads; the result does not depend on it.
    """
    uv, usable, res, n, ids, parts, args, counts, covered = _scan_counts(corner_uvs, resolution, samples_per_texel,
                                                                          threads)
    offsets = np.cumsum(counts) - counts
    main = int(counts.sum())
    extra = _border_samples(covered, uv, usable, res, n * n, threads) if conservative else None
    total = main + (extra[0].size if extra is not None else 0)
    out = (np.empty(total, np.int32), np.empty((total, 2), np.int32), np.empty(total, np.int32), np.empty((total, 3)))
    run_ranges(lambda i, j: kernels.raster_fill(ids[i:j], offsets[i:j], *args, *out), parts)
    snapped = np.zeros(total, dtype=bool)
    if total > main:
        for dst, src in zip(out, extra):
            dst[main:] = src
        snapped[main:] = True
        covered[extra[1][:, 0], extra[1][:, 1]] = True  # the count pass marked the scan's texels
    tri, pixel, sample_index, bary = out
    return TexelSamples(pixel, tri, bary, sample_index, res, n * n, snapped, covered)


def _scan_counts(corner_uvs, resolution: int, samples_per_texel: int, threads: int):
    """rasterize_uv's set-up and count pass: (uv clipped to what is usable, usable (m,) mask, res,
    grid side n, the triangles in scan order, their thread parts, the scan kernels' shared
    arguments, samples per triangle, (res, res) texels with a covered sample)."""
    uv = np.asarray(corner_uvs, dtype=np.float64)
    if uv.ndim != 3 or uv.shape[1:] != (3, 2):
        raise BakeError(f"corner_uvs must be (m,3,2), got {uv.shape}")
    res = int(resolution)
    if res < 1:
        raise BakeError(f"resolution must be >= 1, got {resolution}")
    n = grid_side(int(samples_per_texel))
    N = res * n
    usable = (np.abs(uv) <= C.UV_MAX_ABS).all(axis=(1, 2))  # False for NaN too
    uv = np.where(usable[:, None, None], uv, 0.0)
    P = sample_space(uv, N)
    A, B, Cc, incl, valid = edge_setup(P)
    valid &= usable

    ids = z_ordered(np.flatnonzero(valid), P)
    # Compiled scan (pipeline/compute/kernels.py): count each triangle's samples (and mark their
    # texels), then write them at their offsets, so the arrays are allocated once, with room for
    # the border pass's samples (which need the count pass's coverage); triangles are split into
    # ``threads`` parts of about equal bounding-box area (the kernels release the GIL).
    bb = P[ids]
    area = np.maximum(np.ptp(bb[..., 0], axis=1) + 1.0, 1.0) * np.maximum(np.ptp(bb[..., 1], axis=1) + 1.0, 1.0)
    parts = _split_by_cost(np.minimum(area, float(N) * N), threads)
    counts = np.zeros(ids.size, dtype=np.int64)
    covered = np.zeros((res, res), dtype=bool)
    args = (P, A, B, Cc, incl, float(N), n)
    run_ranges(lambda i, j: kernels.raster_count(ids[i:j], *args, counts[i:j], covered), parts)
    return uv, usable, res, n, ids, parts, args, counts, covered


def z_ordered(ids: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``ids`` in the Z (Morton) order of their triangles' UV centroids (P: (m,3,2) sample-space
    corners), ties in the order given: consecutive samples then lie in neighbouring triangles of
    a chart, so the hits the bake reads one after another lie near each other on the hi-poly
    (whose faces and vertices are in spatial order) and its reads stay in cache."""
    if ids.size < 2:
        return ids
    centroids = P[ids].mean(axis=1)
    return ids[morton_order(np.column_stack([centroids, np.zeros(ids.size)]))]


def _split_by_cost(cost: np.ndarray, parts: int) -> np.ndarray:
    """Boundaries of ``parts`` consecutive index ranges of about equal total cost."""
    if cost.size == 0 or parts <= 1:
        return np.array([0, cost.size], dtype=np.int64)
    csum = np.cumsum(cost)
    cuts = np.searchsorted(csum, csum[-1] * np.arange(1, parts) / parts)
    return np.unique(np.concatenate([[0], cuts, [cost.size]])).astype(np.int64)


# ------------------------------------------------------------- conservative
def _border_samples(covered: np.ndarray, uv: np.ndarray, valid_uv: np.ndarray, res: int, spp: int, threads: int = 1):
    """The conservative pass's samples as (triangle, pixel, sample_index, bary), ordered by triangle,
    row, column, sample: a full set for every uncovered texel whose square a triangle touches
    (kernels.border_candidates, over ``threads`` parts of the triangles), on the touching
    triangle nearest to the texel centre (ties: lowest id), clamped onto it
    (kernels.border_samples)."""
    T = np.ascontiguousarray(uv_to_image(uv, res)[..., ::-1])  # (m,3,2) as (x = col, y = row), texel units
    ids = np.flatnonzero(valid_uv)
    uncovered_bits = np.packbits(~covered, axis=1, bitorder="little")
    parts = {}  # first triangle index -> that part's candidates (triangle, row, col), in order

    def candidates(i: int, j: int) -> None:
        parts[i] = kernels.border_candidates(T, ids[i:j], uncovered_bits, res)

    run_ranges(candidates, even_bounds(ids.size, threads))
    if not parts:
        return np.empty(0, np.int32), np.empty((0, 2), np.int32), np.empty(0, np.int32), np.empty((0, 3))
    tri, rows, cols = (np.concatenate(c) for c in zip(*(parts[i] for i in sorted(parts))))
    return kernels.border_samples(T, tri, rows, cols, res, sample_offsets(spp), C.CLOSEST_DEGENERATE_REL)


def uv_coverage(corner_uvs: np.ndarray, resolution: int, conservative: bool = False, threads: int = 2) -> np.ndarray:
    """(res, res) bool, row 0 top: ``rasterize_uv(corner_uvs, resolution, 1, conservative, threads).covered``,
    without making the samples (no triangle, barycentrics or pixel per texel): the count pass's
    texels, plus with ``conservative`` every uncovered texel whose square a triangle touches (the
    border pass's candidates, each of which gets samples there)."""
    uv, usable, res, _, _, _, _, _, covered = _scan_counts(corner_uvs, resolution, 1, threads)
    if conservative:
        T = np.ascontiguousarray(uv_to_image(uv, res)[..., ::-1])
        ids = np.flatnonzero(usable)
        uncovered_bits = np.packbits(~covered, axis=1, bitorder="little")
        found = []
        run_ranges(lambda i, j: found.append(kernels.border_candidates(T, ids[i:j], uncovered_bits, res)),
                   even_bounds(ids.size, threads))
        for _, rows, cols in found:
            covered[rows, cols] = True
    return covered


# ------------------------------------------------------------------ helpers
def layout_coverage(corner_uvs: np.ndarray, resolution: int) -> tuple[int, int]:
    """(texels of a ``resolution``² map whose centre lies in a triangle of the layout, texels whose
    centre lies in more than one: stacked or mirrored uvs), by rasterize_uv's rule."""
    s = rasterize_uv(corner_uvs, resolution, 1)
    count = np.bincount(s.pixel[:, 0].astype(np.int64) * resolution + s.pixel[:, 1], minlength=resolution * resolution)
    return int((count > 0).sum()), int((count > 1).sum())


def first_per_texel(samples: TexelSamples) -> TexelSamples:
    """The same samples less every one whose texel an earlier sample (in sample order) holds
    already: one sample per covered texel, the coverage unchanged. Meant for one sample per
    texel, where several in a texel means triangles overlapping in UV there."""
    keep = kernels.first_in_texel(np.ascontiguousarray(samples.pixel), int(samples.resolution))
    if keep.all():
        return samples
    drop = np.flatnonzero(~keep)
    if drop.size * 64 <= keep.size:  # a few: the runs between them copied whole (a gather per row costs more)
        starts, ends = np.concatenate([[0], drop + 1]), np.concatenate([drop, [keep.size]])
        runs = [(a, b) for a, b in zip(starts.tolist(), ends.tolist()) if b > a]

        def kept(x: np.ndarray) -> np.ndarray:
            return np.concatenate([x[a:b] for a, b in runs])
    else:
        rows = np.flatnonzero(keep)  # an index take copies rows faster than a boolean mask

        def kept(x: np.ndarray) -> np.ndarray:
            return x.take(rows, axis=0)
    return replace(samples, pixel=kept(samples.pixel), triangle=kept(samples.triangle), bary=kept(samples.bary),
                   sample_index=kept(samples.sample_index), snapped=kept(samples.snapped))


def coverage_mask(samples: TexelSamples) -> np.ndarray:
    """(res, res) bool, row 0 top: texels with at least one sample."""
    if samples.covered is not None:
        return samples.covered.copy()
    mask = np.zeros((samples.resolution, samples.resolution), dtype=bool)
    if samples.count:
        mask[samples.pixel[:, 0], samples.pixel[:, 1]] = True
    return mask


def interpolate(corner_values: np.ndarray, samples: TexelSamples) -> np.ndarray:
    """Barycentric interpolation of per-corner attributes: (m,3,c) -> (k,c) (or (m,3) -> (k,)), float64."""
    cv = np.asarray(corner_values)
    if cv.ndim not in (2, 3) or cv.shape[1] != 3:
        raise BakeError(f"corner_values must be (m,3,c) or (m,3), got {cv.shape}")
    flat = cv.ndim == 2
    if flat:
        cv = cv[..., None]
    tri = samples.triangle
    out = samples.bary[:, 0, None] * cv[tri, 0]
    out += samples.bary[:, 1, None] * cv[tri, 1]
    out += samples.bary[:, 2, None] * cv[tri, 2]
    return out[:, 0] if flat else out


def sample_uv(samples: TexelSamples) -> np.ndarray:
    """(k,2) uv of each sample position (the texel-grid position, not the snapped one)."""
    offs = sample_offsets(samples.samples_per_texel)[samples.sample_index]
    return image_to_uv(samples.pixel + offs, samples.resolution)
