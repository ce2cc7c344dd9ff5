"""Rasterise the lo-poly UV layout into texel samples (which triangle, which barycentrics).

A vectorised numpy scan-line rasteriser with the edge functions of Pineda,
"A parallel algorithm for polygon rasterization" (SIGGRAPH 1988) and the
top-left fill convention of Direct3D 10 / OpenGL: a sample exactly on an edge
belongs to the triangle for which that edge is a top or left edge, so on a UV
layout whose charts do not overlap every sample belongs to at most one triangle
and samples on shared edges to exactly one.

Chosen by measurement over drawing the layout with moderngl (llvmpipe, EGL) into
float render targets.  2048² from a 5k-triangle xatlas layout of the decimated
armadillo (52 % of texels covered), this 2-core machine, quiet: this rasteriser
0.19 s (0.39 s with ``conservative``; 0.62 s at 4 spp, 0.16 s more to
interpolate one float3 attribute); moderngl 0.20-0.30 s wall including context
creation and read-back, but 247 of 2.18 M texels went to a different
triangle (llvmpipe snaps vertices to 1/256 texel) and its barycentrics were off
by up to 4e-5 (float32 interpolation).  So: exact (float64 edge functions with
identical bits on both sides of a shared edge), barycentrics rather than
interpolated attributes, 4 and 16 samples per texel without MSAA resolve rules,
and no GL context.

Conventions (one place, here):
- UV origin lower-left; image row 0 is the top row: ``row = floor((1 - v) * res)``,
  ``col = floor(u * res)`` (``uv_to_image``).
- Samples sit at texel centres (spp = 1) or on a regular n x n grid of sub-cell
  centres (spp = n², n = 2 or 4); ``sample_index = sub_row * n + sub_col``, sub-rows
  counted from the top of the texel.
- Degenerate (zero UV area) and non-finite triangles cover no sample; nothing is NaN.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import constants as C
from .errors import BakeError
from .queries import closest_point_on_triangles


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

    Order: triangle by triangle (ascending), then row, then column — the rays of
    one triangle are coherent.  Overlapping charts (stacked or mirrored UVs)
    produce more than one row for the same (pixel, sample_index).
    """

    pixel: np.ndarray
    triangle: np.ndarray
    bary: np.ndarray
    sample_index: np.ndarray
    resolution: int
    samples_per_texel: int
    snapped: np.ndarray = field(default=None)  # type: ignore[assignment]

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
    n = _grid_side(samples_per_texel)
    sub = (np.arange(n) + 0.5) / n
    rr, cc = np.meshgrid(sub, sub, indexing="ij")
    return np.stack([rr.ravel(), cc.ravel()], axis=1)


def _grid_side(spp: int) -> int:
    if spp not in C.SAMPLES_PER_TEXEL_CHOICES:
        raise BakeError(f"samples_per_texel must be one of {C.SAMPLES_PER_TEXEL_CHOICES}, got {spp}")
    return int(round(np.sqrt(spp)))


# ---------------------------------------------------------------- rasteriser
def _edge_setup(P: np.ndarray):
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


def _pred(Ap, G, incl, x):
    """Exact inside test of edge functions F = A x + G (broadcasting); the top-left rule on F == 0."""
    f = Ap * x + G
    return (f > 0) | ((f == 0) & incl)


def _row_pairs(ids, P, N):
    """(triangle, sample-row) pairs of the triangles ``ids`` with their clipped bounding-box column range."""
    xs = P[ids, :, 0]
    ys = P[ids, :, 1]
    y0 = np.ceil(ys.min(axis=1))
    y1 = np.floor(ys.max(axis=1))
    x0 = np.ceil(xs.min(axis=1))
    x1 = np.floor(xs.max(axis=1))
    y0c = np.clip(y0, 0, N - 1).astype(np.int64)
    y1c = np.clip(y1, 0, N - 1).astype(np.int64)
    empty = (y1 < 0) | (y0 > N - 1) | (x1 < 0) | (x0 > N - 1)
    nrows = np.where(empty, 0, np.maximum(y1c - y0c + 1, 0))
    pair_tri = np.repeat(ids, nrows)
    starts = np.cumsum(nrows) - nrows
    y = np.repeat(y0c, nrows) + (np.arange(pair_tri.size, dtype=np.int64) - np.repeat(starts, nrows))
    bx0 = np.repeat(np.clip(x0, 0, N - 1).astype(np.int64), nrows)
    bx1 = np.repeat(np.clip(x1, 0, N - 1).astype(np.int64), nrows)
    return pair_tri, y, bx0, bx1


def _row_spans(pair_tri, y, bx0, bx1, A, B, Cc, incl):
    """Exact first/last inside column of each (triangle, row) pair.

    Along a row every edge function is a monotone function of x *as evaluated in
    floating point* (fl(fl(A x) + G) is monotone in x), so the inside set of a row
    is an interval whose ends are found by evaluating the exact predicate on a few
    integers around each edge's crossing -G/A.  Where the crossing is too
    ill-conditioned for that window (edges within ~1e-12 of horizontal), the pair
    is flagged ``hard`` and tested sample by sample.
    Returns (L, R, hard, Ap, G, inc) with Ap, G, inc (p,3) per pair.
    """
    yf = y.astype(np.float64)
    # Row-constant part of each edge function, in the same expression as the
    # per-sample test so that the two sides of an edge agree bit for bit.
    Ap = A[pair_tri]
    G = B[pair_tri] * yf[:, None] + Cc[pair_tri]
    inc = incl[pair_tri]
    lo = bx0.astype(np.float64)
    hi = bx1.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        xc = np.where(Ap != 0, -G / np.where(Ap != 0, Ap, 1.0), 0.0)
    xc = np.clip(xc, lo[:, None] - 3, hi[:, None] + 3)
    w0 = np.floor(xc) - 1  # window w0 .. w0 + 3
    win = w0[..., None] + np.arange(4.0)  # (p,3,4)
    ok = _pred(Ap[..., None], G[..., None], inc[..., None], win)
    any_ok = ok.any(axis=2)
    first = np.argmax(ok, axis=2)  # first True (A > 0: entering)
    last = 3 - np.argmax(ok[..., ::-1], axis=2)  # last True (A < 0: leaving)
    L = np.full(Ap.shape, -np.inf)
    R = np.full(Ap.shape, np.inf)
    hard = np.zeros(Ap.shape, dtype=bool)
    lo3 = np.broadcast_to(lo[:, None], Ap.shape)
    hi3 = np.broadcast_to(hi[:, None], Ap.shape)
    pos = Ap > 0
    # Entering edge: L = first inside integer; a window that is already inside
    # at its left end or never inside is fine only against the bbox limits.
    L = np.where(pos & any_ok, w0 + first, L)
    L = np.where(pos & ~any_ok, hi3 + 1, L)
    hard |= pos & ok[..., 0] & (w0 > lo3)
    hard |= pos & ~any_ok & (w0 + 3 < hi3)
    neg = Ap < 0
    R = np.where(neg & any_ok, w0 + last, R)
    R = np.where(neg & ~any_ok, lo3 - 1, R)
    hard |= neg & ok[..., 3] & (w0 + 3 < hi3)
    hard |= neg & ~any_ok & (w0 > lo3)
    # Edges parallel to the rows: the predicate is the same for the whole row.
    flat_out = (Ap == 0) & ~_pred(0.0, G, inc, 0.0)
    Lp = np.maximum(lo, L.max(axis=1))
    Rp = np.minimum(hi, R.min(axis=1))
    Rp = np.where(flat_out.any(axis=1), Lp - 1, Rp)
    return Lp.astype(np.int64), Rp.astype(np.int64), hard.any(axis=1), Ap, G, inc


def _span_weights(L, R, Ap, G):
    """Per-row sample count and the affine barycentric coefficients of each span.

    F0 + F1 + F2 is twice the (oriented) area: constant along the row, so
    bary_k = (A_k x + G_k) / total is an affine function of x.  A row whose
    total rounds to <= 0 (a sliver at the limit of float64) emits nothing.
    """
    total = (Ap * L[:, None] + G).sum(axis=1)
    good = total > 0
    width = np.where(good, np.maximum(R - L + 1, 0), 0)
    safe = np.where(good, total, 1.0)[:, None]
    a = np.where(good[:, None], Ap / safe, 0.0)
    g = np.where(good[:, None], G / safe, 0.0)
    return width, a, g


def _emit_into(out, start, pair_tri, y, L, width, a, g, n):
    """Write the samples of spans [L, L + width) into ``out`` (tri, pixel, sample_index, bary) from ``start``."""
    tri_o, pixel_o, si_o, bary_o = out
    k = int(width.sum())
    sl = slice(start, start + k)
    starts = np.cumsum(width) - width
    x = np.repeat((L - starts).astype(np.int32), width)
    x += np.arange(k, dtype=np.int32)
    xf = x.astype(np.float64)
    bary = bary_o[sl]
    for j in range(3):
        col = np.repeat(a[:, j], width)
        col *= xf
        col += np.repeat(g[:, j], width)
        bary[:, j] = col
    np.maximum(bary, 0.0, out=bary)  # rounding can give -1e-17 on an edge
    shift = n.bit_length() - 1
    pixel_o[sl, 0] = np.repeat((y >> shift).astype(np.int32), width)
    pixel_o[sl, 1] = x >> shift
    if n == 1:
        si_o[sl] = 0
    else:
        si = np.repeat(((y & (n - 1)) * n).astype(np.int32), width)
        si += x & (n - 1)
        si_o[sl] = si
    tri_o[sl] = np.repeat(pair_tri.astype(np.int32), width)
    return start + k


def _scan_hard(pair_tri, y, bx0, bx1, Ap, G, inc, n):
    """Sample-by-sample exact test over the bounding-box columns (rare, ill-conditioned rows)."""
    width = np.maximum(bx1 - bx0 + 1, 0)
    pidx = np.repeat(np.arange(pair_tri.size), width)
    starts = np.cumsum(width) - width
    x = np.repeat(bx0, width) + (np.arange(pidx.size, dtype=np.int64) - np.repeat(starts, width))
    xf = x.astype(np.float64)
    F = Ap[pidx] * xf[:, None] + G[pidx]
    inside = ((F > 0) | ((F == 0) & inc[pidx])).all(axis=1)
    F = F[inside]
    total = F.sum(axis=1)
    ok = total > 0
    sel = np.flatnonzero(inside)[ok]
    bary = F[ok] / total[ok, None]
    yy, xx = y[pidx[sel]], x[sel]
    shift = n.bit_length() - 1
    pixel = np.stack([yy >> shift, xx >> shift], axis=1).astype(np.int32)
    sample_index = ((yy & (n - 1)) * n + (xx & (n - 1))).astype(np.int32)
    return pair_tri[pidx[sel]].astype(np.int32), pixel, sample_index, bary


def rasterize_uv(corner_uvs: np.ndarray, resolution: int, samples_per_texel: int = 1, conservative: bool = False) -> TexelSamples:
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
    """
    uv = np.asarray(corner_uvs, dtype=np.float64)
    if uv.ndim != 3 or uv.shape[1:] != (3, 2):
        raise BakeError(f"corner_uvs must be (m,3,2), got {uv.shape}")
    res = int(resolution)
    if res < 1:
        raise BakeError(f"resolution must be >= 1, got {resolution}")
    n = _grid_side(int(samples_per_texel))
    N = res * n
    # Sample space: integer (x, y) is the sample in sample-column x, sample-row y.
    usable = (np.abs(uv) <= C.UV_MAX_ABS).all(axis=(1, 2))  # False for NaN too
    uv = np.where(usable[:, None, None], uv, 0.0)
    P = np.empty_like(uv)
    P[..., 0] = uv[..., 0] * N - 0.5
    P[..., 1] = (1.0 - uv[..., 1]) * N - 0.5
    A, B, Cc, incl, valid = _edge_setup(P)
    valid &= usable

    ids = np.flatnonzero(valid)
    # Chunk triangles by their bounding-box sample count (an upper bound on the
    # candidates) so temporaries stay bounded; a single huge triangle still goes
    # alone.
    bb = P[ids]
    est = (np.clip(np.floor(bb[..., 0].max(1)), -1, N) - np.clip(np.ceil(bb[..., 0].min(1)), -1, N) + 3) * (
        np.clip(np.floor(bb[..., 1].max(1)), -1, N) - np.clip(np.ceil(bb[..., 1].min(1)), -1, N) + 1
    )
    est = np.maximum(est, 1)
    bounds = _chunk_bounds(est, C.RASTER_CANDIDATE_CHUNK)
    # Pass 1: exact spans of every (triangle, row) -- small, per row.  Pass 2:
    # write the samples straight into arrays allocated once at the final size
    # (concatenating chunk results cost more than the rasterising at 16 spp).
    spans, hard_parts, total = [], [], 0
    for s, e in zip(bounds[:-1], bounds[1:]):
        pair_tri, y, bx0, bx1 = _row_pairs(ids[s:e], P, N)
        L, R, hard, Ap, G, inc = _row_spans(pair_tri, y, bx0, bx1, A, B, Cc, incl)
        if hard.any():
            hard_parts.append(_scan_hard(pair_tri[hard], y[hard], bx0[hard], bx1[hard], Ap[hard], G[hard], inc[hard], n))
            easy = ~hard
            pair_tri, y, L, R, Ap, G = pair_tri[easy], y[easy], L[easy], R[easy], Ap[easy], G[easy]
        width, a, g = _span_weights(L, R, Ap, G)
        spans.append((pair_tri, y, L, width, a, g))
        total += int(width.sum())
    total += sum(int(h[0].size) for h in hard_parts)
    out = (np.empty(total, np.int32), np.empty((total, 2), np.int32), np.empty(total, np.int32), np.empty((total, 3)))
    pos = 0
    for pair_tri, y, L, width, a, g in spans:
        # sub-chunks keep the per-sample temporaries within the budget
        csum = np.cumsum(width)
        cuts = np.unique(np.concatenate([[0], np.searchsorted(csum, np.arange(C.RASTER_EMIT_CHUNK, csum[-1] if csum.size else 0, C.RASTER_EMIT_CHUNK)), [width.size]]))
        for c0, c1 in zip(cuts[:-1], cuts[1:]):
            pos = _emit_into(out, pos, pair_tri[c0:c1], y[c0:c1], L[c0:c1], width[c0:c1], a[c0:c1], g[c0:c1], n)
    for h in hard_parts:
        k = h[0].size
        for dst, src in zip(out, h):
            dst[pos : pos + k] = src
        pos += k
    tri, pixel, sample_index, bary = out
    samples = TexelSamples(pixel, tri, bary, sample_index, res, n * n)
    if conservative:
        samples = _add_conservative(samples, uv, valid_uv=usable)
    return samples


def _chunk_bounds(cost: np.ndarray, budget: int) -> np.ndarray:
    if cost.size == 0:
        return np.array([0], dtype=np.int64)
    csum = np.cumsum(cost)
    cuts = np.searchsorted(csum, np.arange(budget, csum[-1], budget), side="left")
    return np.unique(np.concatenate([[0], cuts, [cost.size]]))


# ------------------------------------------------------------- conservative
def _add_conservative(samples: TexelSamples, uv: np.ndarray, valid_uv: np.ndarray) -> TexelSamples:
    res, spp = samples.resolution, samples.samples_per_texel
    covered = coverage_mask(samples)
    T = uv_to_image(uv, res)[..., ::-1]  # (m,3,2) as (x = col, y = row), texel units
    ids = np.flatnonzero(valid_uv)
    if ids.size == 0:
        return samples
    tri_parts, row_parts, col_parts = [], [], []
    ymin, ymax = T[ids, :, 1].min(axis=1), T[ids, :, 1].max(axis=1)
    r0 = np.clip(np.floor(ymin), 0, res).astype(np.int64)
    r1 = np.clip(np.ceil(ymax) - 1, -1, res - 1).astype(np.int64)
    nrows = np.maximum(r1 - r0 + 1, 0)
    width = np.ceil(T[ids, :, 0].max(axis=1)) - np.floor(T[ids, :, 0].min(axis=1)) + 1
    bounds = _chunk_bounds(np.maximum(nrows * np.clip(width, 1, res), 1), C.RASTER_CANDIDATE_CHUNK)
    for s, e in zip(bounds[:-1], bounds[1:]):
        t_pair, rows_pair, c0, ncols = _strip_spans(T, ids[s:e], r0[s:e], nrows[s:e], res)
        starts = np.cumsum(ncols) - ncols
        t_rep = np.repeat(t_pair, ncols)
        rows = np.repeat(rows_pair, ncols)
        cols = np.repeat(c0 - starts, ncols) + np.arange(t_rep.size, dtype=np.int64)
        free = ~covered[rows, cols]
        tri_parts.append(t_rep[free])
        row_parts.append(rows[free])
        col_parts.append(cols[free])
    tri = np.concatenate(tri_parts)
    rows = np.concatenate(row_parts)
    cols = np.concatenate(col_parts)
    if tri.size == 0:
        return samples
    centre = np.stack([cols + 0.5, rows + 0.5], axis=1).astype(np.float64)
    _, _, dist = closest_point_on_triangles(centre, T[tri])
    # Nearest touching triangle per texel (ties: lowest triangle id).
    key = rows * res + cols
    order = np.lexsort((tri, dist, key))
    key_o = key[order]
    first = order[np.concatenate([[True], key_o[1:] != key_o[:-1]])]
    tri, rows, cols = tri[first], rows[first], cols[first]
    offs = sample_offsets(spp)  # (spp,2) (row, col)
    k = tri.size
    t_all = np.repeat(tri, spp)
    r_all = np.repeat(rows, spp)
    c_all = np.repeat(cols, spp)
    s_all = np.tile(np.arange(spp, dtype=np.int32), k)
    pos = np.stack([c_all + offs[s_all, 1], r_all + offs[s_all, 0]], axis=1)
    _, bary, _ = closest_point_on_triangles(pos, T[t_all])
    order = np.lexsort((s_all, c_all, r_all, t_all))
    extra = TexelSamples(
        np.stack([r_all, c_all], axis=1)[order].astype(np.int32),
        t_all[order].astype(np.int32),
        bary[order],
        s_all[order],
        res,
        spp,
        np.ones(k * spp, dtype=bool),
    )
    return TexelSamples(
        np.concatenate([samples.pixel, extra.pixel]),
        np.concatenate([samples.triangle, extra.triangle]),
        np.concatenate([samples.bary, extra.bary]),
        np.concatenate([samples.sample_index, extra.sample_index]),
        res,
        spp,
        np.concatenate([samples.snapped, extra.snapped]),
    )


def _strip_spans(T, ids, r0, nrows, res):
    """Texels whose open square meets the triangle, as (triangle, row, first col, n cols) per row.

    T: (m,3,2) corners as (x = col, y = row) in texel units.  For each texel row
    r the triangle is clipped to the strip r <= y <= r+1; the x-extent of the clip
    (from the edges' crossings of the strip) gives the columns c with
    (c, c+1) ∩ (xmin, xmax) non-empty.  Rows are those with (r, r+1) ∩ (ymin, ymax)
    non-empty, so contact along a texel border alone does not count.
    """
    t_pair = np.repeat(ids, nrows)
    starts = np.cumsum(nrows) - nrows
    rows = np.repeat(r0 - starts, nrows) + np.arange(t_pair.size, dtype=np.int64)
    p = T[t_pair]  # (q,3,2)
    q = p[:, [1, 2, 0]]
    ylo = np.maximum(np.minimum(p[..., 1], q[..., 1]), rows[:, None])
    yhi = np.minimum(np.maximum(p[..., 1], q[..., 1]), rows[:, None] + 1.0)
    meets = ylo <= yhi
    dy = q[..., 1] - p[..., 1]
    flat = dy == 0
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(flat, 0.0, (q[..., 0] - p[..., 0]) / np.where(flat, 1.0, dy))
    xa = np.where(flat, p[..., 0], p[..., 0] + (ylo - p[..., 1]) * slope)
    xb = np.where(flat, q[..., 0], p[..., 0] + (yhi - p[..., 1]) * slope)
    xmin = np.where(meets, np.minimum(xa, xb), np.inf).min(axis=1)
    xmax = np.where(meets, np.maximum(xa, xb), -np.inf).max(axis=1)
    ok = np.isfinite(xmin) & np.isfinite(xmax)
    c0 = np.clip(np.floor(np.where(ok, xmin, 0)), 0, res).astype(np.int64)
    c1 = np.clip(np.ceil(np.where(ok, xmax, 0)) - 1, -1, res - 1).astype(np.int64)
    ncols = np.where(ok, np.maximum(c1 - c0 + 1, 0), 0)
    return t_pair, rows, c0, ncols


# ------------------------------------------------------------------ helpers
def coverage_mask(samples: TexelSamples) -> np.ndarray:
    """(res, res) bool, row 0 top: texels with at least one sample."""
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
