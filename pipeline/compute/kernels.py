"""Compiled inner loops (numba), for the steps numpy cannot express without whole-image passes.

Each kernel is a plain function over numpy arrays, compiled once and cached on disk
(``cache=True``: the first build on a machine compiles each kernel, later processes load
it), and ``nogil=True`` so that it runs beside Embree's threads instead of holding the
interpreter.
"""
from __future__ import annotations

import math

import numpy as np

from . import numba_start

numba_start.prepare()  # before numba's first compile or cache load (see numba_start)

from numba import njit  # noqa: E402


def kernel(**options):
    """numba's njit as every kernel here uses it: cached, GIL released, and numpy's error model:
    a float division by zero gives inf or NaN (as in numpy) instead of a check and a raise on
    every division. The kernels guard their divisions themselves, so the per-division checks
    would be pure cost; the maps are bit-identical either way. Cache loads skip numba's
    context refresh (numba_start.lean_cache)."""
    compile_ = njit(cache=True, nogil=True, error_model="numpy", **options)
    return lambda function: numba_start.lean_cache(compile_(function))


@kernel()
def _nearest_covered(mask, texels, radius):
    h, w = mask.shape
    # 1. the uncovered texels within chessboard distance `texels` of a covered one: the mask
    #    dilated by a (2 texels + 1)² square — separable, as running counts along each row, then
    #    over a sliding window of rows — minus the mask
    near_row = np.zeros((h, w), dtype=np.bool_)  # a covered texel within `texels` along the row
    for y in range(h):
        count = 0
        for x in range(min(texels, w - 1) + 1):
            count += mask[y, x]
        for x in range(w):
            near_row[y, x] = count > 0
            if x + texels + 1 < w:
                count += mask[y, x + texels + 1]
            if x - texels >= 0:
                count -= mask[y, x - texels]
    grow = np.zeros((h, w), dtype=np.bool_)
    window = np.zeros(w, dtype=np.int32)  # covered texels in rows [y - texels, y + texels], per column span
    for j in range(min(texels, h - 1) + 1):
        for x in range(w):
            window[x] += near_row[j, x]
    for y in range(h):
        for x in range(w):
            grow[y, x] = window[x] > 0 and not mask[y, x]
        if y + texels + 1 < h:
            for x in range(w):
                window[x] += near_row[y + texels + 1, x]
        if y - texels >= 0:
            for x in range(w):
                window[x] -= near_row[y - texels, x]
    # 2. each grown texel copies the covered texel first in (distance², dy, dx) order within the
    #    window |dy|, |dx| <= radius. In one row that is the nearest covered column (the left one
    #    on a tie), so per row a signed offset is kept (row_dx) and a grown texel compares rows
    #    y + dy by increasing |dy| until dy² exceeds the best distance² found (a few row loads
    #    instead of testing every window texel in distance order).
    none = radius + 1  # no covered texel of the row within the window
    row_dx = np.empty((h, w), np.int16)
    for y in range(h):
        d = none
        for x in range(w - 1, -1, -1):
            d = 0 if mask[y, x] else min(d + 1, none)
            row_dx[y, x] = d
        d = none
        for x in range(w):
            d = 0 if mask[y, x] else min(d + 1, none)
            if d <= row_dx[y, x]:
                row_dx[y, x] = -d if d <= radius else none
    n = 0
    for y in range(h):
        for x in range(w):
            if grow[y, x]:
                n += 1
    target = np.empty(n, dtype=np.int64)
    source = np.empty(n, dtype=np.int64)
    k = 0
    for y in range(h):
        for x in range(w):
            if not grow[y, x]:
                continue
            best_d2, best_dy, best_dx = 1 << 30, 0, 0
            dx = row_dx[y, x]
            if dx != none:
                best_d2, best_dx = dx * dx, dx
            for ady in range(1, radius + 1):
                if ady * ady > best_d2:
                    break
                for dy in (-ady, ady):
                    j = y + dy
                    if 0 <= j < h:
                        dx = row_dx[j, x]
                        if dx != none:
                            d2 = ady * ady + dx * dx
                            if d2 < best_d2 or (d2 == best_d2 and (dy < best_dy or (dy == best_dy and dx < best_dx))):
                                best_d2, best_dy, best_dx = d2, dy, dx
            target[k] = y * w + x
            source[k] = (y + best_dy) * w + x + best_dx if best_d2 < (1 << 30) else -1
            k += 1
    return target, source


def nearest_covered(mask: np.ndarray, texels: int) -> tuple[np.ndarray, np.ndarray]:
    """Dilation as indices: (grow, source) flat indices into the (h, w) image.

    grow: every uncovered texel within chessboard distance ``texels`` of a covered one
    (``texels`` 8-neighbour rings), in row-major order; source: the covered texel nearest to
    it (Euclidean), ties broken by (dy, dx). The search window is ceil(texels * sqrt 2) wide
    because a texel ``texels`` rings out may have its nearest covered texel off the diagonal.
    """
    m = np.ascontiguousarray(mask, dtype=np.bool_)
    if texels > 20_000:  # the row offsets are int16 (the bake's padding is at most 64)
        raise ValueError(f"nearest_covered: at most 20000 texels of dilation, got {texels}")
    if texels <= 0 or m.all() or not m.any():
        empty = np.empty(0, dtype=np.int64)
        return empty, empty
    return _nearest_covered(m, int(texels), int(math.ceil(texels * math.sqrt(2.0))))


# ------------------------------------------------------------ bake: per-sample arithmetic
# One pass per sample instead of one numpy pass per arithmetic term, without fastmath (no
# reassociation or fused multiply-add); tests/test_bake.py checks them against the numpy
# reference functions of bake.py (normalize_rows, tangent_basis, encode_tangent_space).


@kernel()
def _unit3(x, y, z, min_length):
    length = math.sqrt(x * x + y * y + z * z)
    if length > min_length:
        return x / length, y / length, z / length
    return 0.0, 0.0, 1.0


@kernel(inline="always")
def _lerp(table, t, b0, b1, b2, j):
    """Barycentric blend of value j of triangle t's three corners in a (m, 3, c) corner table.

    Triangle-major: the c values of a triangle's three corners are adjacent (a few cache lines).
    The callers unpack scalars rather than fill a small array: numba keeps scalars in
    registers, a scratch array goes through memory."""
    return b0 * table[t, 0, j] + b1 * table[t, 1, j] + b2 * table[t, 2, j]


@kernel(inline="always")
def _lerp_position_normal(table, t, bary, s):
    """Sample s's interpolated position xyz and (unnormalised) normal xyz, table (m, 3, 6)."""
    b0, b1, b2 = bary[s, 0], bary[s, 1], bary[s, 2]
    return (_lerp(table, t, b0, b1, b2, 0), _lerp(table, t, b0, b1, b2, 1), _lerp(table, t, b0, b1, b2, 2),
            _lerp(table, t, b0, b1, b2, 3), _lerp(table, t, b0, b1, b2, 4), _lerp(table, t, b0, b1, b2, 5))


@kernel(inline="always")
def _lerp_frame(frame, t, bary, s):
    """Sample s's interpolated tangent xyz, sign and normal xyz, frame (m, 3, 7)."""
    b0, b1, b2 = bary[s, 0], bary[s, 1], bary[s, 2]
    return (_lerp(frame, t, b0, b1, b2, 0), _lerp(frame, t, b0, b1, b2, 1), _lerp(frame, t, b0, b1, b2, 2),
            _lerp(frame, t, b0, b1, b2, 3), _lerp(frame, t, b0, b1, b2, 4), _lerp(frame, t, b0, b1, b2, 5),
            _lerp(frame, t, b0, b1, b2, 6))


@kernel()
def lo_points(table, tri, bary, a, b, p_out, n_out, min_length):
    """Samples [a, b): lo-poly position and unit normal. table: (m, 3, 6) per corner xyz | normal."""
    for s in range(a, b):
        x, y, z, nx, ny, nz = _lerp_position_normal(table, tri[s], bary, s)
        p_out[s, 0], p_out[s, 1], p_out[s, 2] = x, y, z
        n_out[s, 0], n_out[s, 1], n_out[s, 2] = _unit3(nx, ny, nz, min_length)


@kernel()
def lo_points_scene(table, tri, bary, a, b, origin, scale, out, valid):
    """Samples [a, b): lo-poly position as lo_points gives it, re-centred and scaled into the
    scene's frame ((p - origin) * scale, float64) for the closest-point queries; a non-finite
    position gets valid False and the point 0."""
    for s in range(a, b):
        b0, b1, b2 = bary[s, 0], bary[s, 1], bary[s, 2]
        t = tri[s]
        x = (_lerp(table, t, b0, b1, b2, 0) - origin[0]) * scale
        y = (_lerp(table, t, b0, b1, b2, 1) - origin[1]) * scale
        z = (_lerp(table, t, b0, b1, b2, 2) - origin[2]) * scale
        ok = math.isfinite(x + y + z)
        valid[s] = ok
        if ok:
            out[s, 0], out[s, 1], out[s, 2] = x, y, z
        else:
            out[s, 0] = out[s, 1] = out[s, 2] = 0.0


@kernel()
def sample_heights(table, lo_tri, lo_bary, a, b, pos_c, faces, hi_tri, hi_bary, origin, scale, min_length, height):
    """Samples [a, b): signed distance (q - p) . n from the lo-poly point p along its unit normal n
    (as lo_points) to the hi-poly point q = sum_j hi_bary[s, j] * corner j of face hi_tri[s] of
    pos_c (scene frame, mapped back to object space); 0 where hi_tri < 0."""
    q = np.empty(3)
    for s in range(a, b):
        h = hi_tri[s]
        if h < 0:
            height[s] = 0.0
            continue
        px, py, pz, mx, my, mz = _lerp_position_normal(table, lo_tri[s], lo_bary, s)
        nx, ny, nz = _unit3(mx, my, mz, min_length)
        for c in range(3):
            q[c] = (hi_bary[s, 0] * pos_c[faces[h, 0], c] + hi_bary[s, 1] * pos_c[faces[h, 1], c]
                    + hi_bary[s, 2] * pos_c[faces[h, 2], c]) / scale + origin[c]
        height[s] = (q[0] - px) * nx + (q[1] - py) * ny + (q[2] - pz) * nz


@kernel()
def _hi_normal(hn, tri, bary, s, min_length):
    """Unit hi-poly normal at sample s: barycentric blend of hn[tri[s]] (9 = 3 corners x xyz)."""
    h = tri[s]
    b0, b1, b2 = bary[s, 0], bary[s, 1], bary[s, 2]
    x = b0 * hn[h, 0] + b1 * hn[h, 3] + b2 * hn[h, 6]
    y = b0 * hn[h, 1] + b1 * hn[h, 4] + b2 * hn[h, 7]
    z = b0 * hn[h, 2] + b1 * hn[h, 5] + b2 * hn[h, 8]
    return _unit3(x, y, z, min_length)


@kernel()
def _encode_tangent(T0, T1, T2, sg, N0, N1, N2, x, y, z, min_length, min_det):
    """t = normalize(M^-1 n) for M = [T, sign N x T, N], f = lo frame (T xyz, sign, N xyz); a
    singular basis (or a vector too short) gives +Z. See bake.encode_tangent_space."""
    sign = 1.0 if sg >= 0 else -1.0
    # with C = N x T: rows of adj(M) are sign(|N|^2 T - (N.T) N), C, sign(|T|^2 N - (N.T) T)
    k0 = N1 * T2 - N2 * T1
    k1 = N2 * T0 - N0 * T2
    k2 = N0 * T1 - N1 * T0
    cc = k0 * k0 + k1 * k1 + k2 * k2
    nn = N0 * N0 + N1 * N1 + N2 * N2
    tt = T0 * T0 + T1 * T1 + T2 * T2
    nt = N0 * T0 + N1 * T1 + N2 * T2
    tn = T0 * x + T1 * y + T2 * z
    nn_ = N0 * x + N1 * y + N2 * z
    e0 = nn * tn - nt * nn_
    e1 = (k0 * x + k1 * y + k2 * z) * sign
    e2 = tt * nn_ - nt * tn
    length = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if cc > (min_det * min_det) * tt * nn and length > min_length * cc:
        return e0 / length, e1 / length, e2 / length
    return 0.0, 0.0, 1.0


# The shading loops go through their samples in blocks, and first read each block's hi-poly
# normals in a short loop of its own: those loads (one ~72-byte row of hn per hit, nearly all
# cache misses on an 832k-triangle mesh, whose hn is 60 MB) then overlap, where in the long
# shading loop only a few could be in flight. The gain grows with the mesh (cache misses); on a
# mesh that fits in cache it is small. Results do not depend on the block size.
SHADE_BLOCK = 1024


@kernel(inline="always")
def _touch_normals(hn, tri, a, b):
    """Read hn's rows for hits tri[a:b] (skipping tri < 0) so they are in cache; returns a value
    that depends on them, so that the reads are kept."""
    touched = 0.0
    for i in range(a, b):
        h = tri[i]
        if h >= 0:
            touched += hn[h, 0] + hn[h, 8]
    return touched


@kernel()
def shade(hn, tri, bary, frame, lo_tri, lo_bary, a, b, n_obj, n_tan, want_obj, want_tan, min_length, min_det):
    """Samples [a, b): hi-poly unit normal (object space) and its MikkTSpace tangent-space encoding.

    hn: (M, 9) hi-poly corner normals; frame: (m, 3, 7) lo-poly corner T xyz, sign, N xyz;
    n_obj, n_tan: (3, k) outputs (written when want_obj / want_tan).
    """
    touched = 0.0
    for s0 in range(a, b, SHADE_BLOCK):
        s1 = min(s0 + SHADE_BLOCK, b)
        touched += _touch_normals(hn, tri, s0, s1)
        for s in range(s0, s1):
            x, y, z = _hi_normal(hn, tri, bary, s, min_length)
            if want_obj:
                n_obj[0, s], n_obj[1, s], n_obj[2, s] = x, y, z
            if want_tan:
                T0, T1, T2, sg, N0, N1, N2 = _lerp_frame(frame, lo_tri[s], lo_bary, s)
                n_tan[0, s], n_tan[1, s], n_tan[2, s] = _encode_tangent(T0, T1, T2, sg, N0, N1, N2, x, y, z,
                                                                        min_length, min_det)
    return touched


@kernel()
def shade_into_maps(hn, tri, bary, first, frame, lo_tri, lo_bary, pixel, res, a, b, img_obj, img_tan, want_obj,
                    want_tan, min_length, min_det):
    """``shade`` for one sample per texel, written straight into the encoded maps (v * 0.5 + 0.5)
    at texel pixel[s] of img_obj / img_tan ((res*res, 3)): no per-sample arrays.

    Samples [a, b) of lo_tri / lo_bary / pixel; their hi-poly hits are tri / bary[s - first]
    (first = a for the hits of one ray chunk, 0 for whole arrays). A sample without a hit
    (tri < 0, a ray miss whose fallback comes later) is left unwritten."""
    touched = 0.0
    for s0 in range(a, b, SHADE_BLOCK):
        s1 = min(s0 + SHADE_BLOCK, b)
        touched += _touch_normals(hn, tri, s0 - first, s1 - first)
        for s in range(s0, s1):
            i = s - first
            if tri[i] < 0:
                continue
            x, y, z = _hi_normal(hn, tri, bary, i, min_length)
            texel = pixel[s, 0] * res + pixel[s, 1]
            if want_obj:
                img_obj[texel, 0], img_obj[texel, 1], img_obj[texel, 2] = x * 0.5 + 0.5, y * 0.5 + 0.5, z * 0.5 + 0.5
            if want_tan:
                T0, T1, T2, sg, N0, N1, N2 = _lerp_frame(frame, lo_tri[s], lo_bary, s)
                u, v, w = _encode_tangent(T0, T1, T2, sg, N0, N1, N2, x, y, z, min_length, min_det)
                img_tan[texel, 0], img_tan[texel, 1], img_tan[texel, 2] = u * 0.5 + 0.5, v * 0.5 + 0.5, w * 0.5 + 0.5
    return touched


@kernel()
def fill_outside(img, covered, fill, a, b):
    """Texels [a, b) outside ``covered`` (flat (res*res,)) of img (res*res, c) get ``fill`` (c,)."""
    for i in range(a, b):
        if not covered[i]:
            for j in range(img.shape[1]):
                img[i, j] = fill[j]


@kernel()
def dilate_from(img, grow, source):
    """The dilation as indices (nearest_covered): img[grow] = img[source], row by row."""
    for i in range(grow.shape[0]):
        for j in range(img.shape[1]):
            img[grow[i], j] = img[source[i], j]


# ------------------------------------------------------------ UV rasteriser (texels.py)
@kernel(inline="always")
def _inside(f, incl):
    """The fill rule on one edge function value: interior (f > 0), or on an owned edge."""
    return f > 0 or (f == 0 and incl)


@kernel(inline="always")
def edge_span(a, g, incl, lo, hi):
    """The samples x in [lo, hi] of one row on the inside of one edge (F = a x + g), as the
    interval [first, last] (empty: first > last).

    F is monotone in x (a product by a constant and a sum round monotonically), so the inside is
    a half-line: its end is estimated from -g / a and moved onto the exact predicate, one
    sample at a time (0-1 steps, at most hi - lo + 1 on a nearly flat edge)."""
    if a == 0:
        return (lo, hi) if _inside(g, incl) else (lo, lo - 1)
    c = -g / a
    if a > 0:  # inside from some x on: the first inside sample (hi + 1: none)
        x = int(math.ceil(min(max(c, lo), hi + 1.0)))
        while x > lo and _inside(a * float(x - 1) + g, incl):
            x -= 1
        while x <= hi and not _inside(a * float(x) + g, incl):
            x += 1
        return x, hi
    x = int(math.floor(min(max(c, lo - 1.0), hi)))  # inside up to some x: the last inside sample (lo - 1: none)
    while x < hi and _inside(a * float(x + 1) + g, incl):
        x += 1
    while x >= lo and not _inside(a * float(x) + g, incl):
        x -= 1
    return lo, x


@kernel()
def _triangle_samples(t, P, A, B, Cc, incl, N, n, write, start, tri_o, pixel_o, si_o, bary_o, covered):
    """Samples of triangle t: count them (write False; marks ``covered`` texels) or write them from
    ``start``; returns the count.

    Row by row over the clipped bounding box: each row's inside samples are the intersection of
    the three edges' half-lines (edge_span), found on the exact predicate of the fill rule
    (F = A x + (B y + C) > 0, or F == 0 on a top or left edge), so the count pass costs a few
    predicate evaluations per row, not one per sample;
    barycentrics are F / (F0 + F1 + F2).  Inside all three, every F >= 0 and not all are 0
    (the three edges of a triangle are never all top or left), so the sum is > 0.
    """
    y0 = max(math.ceil(min(P[t, 0, 1], P[t, 1, 1], P[t, 2, 1])), 0.0)
    y1 = min(math.floor(max(P[t, 0, 1], P[t, 1, 1], P[t, 2, 1])), N - 1.0)
    x0 = max(math.ceil(min(P[t, 0, 0], P[t, 1, 0], P[t, 2, 0])), 0.0)
    x1 = min(math.floor(max(P[t, 0, 0], P[t, 1, 0], P[t, 2, 0])), N - 1.0)
    if y1 < y0 or x1 < x0:
        return 0
    shift = 0
    while (1 << (shift + 1)) <= n:
        shift += 1
    k = 0
    lo0, hi0 = int(x0), int(x1)
    a0, a1, a2 = A[t, 0], A[t, 1], A[t, 2]
    i0, i1, i2 = incl[t, 0], incl[t, 1], incl[t, 2]
    for yi in range(int(y0), int(y1) + 1):
        yf = float(yi)
        g0, g1, g2 = B[t, 0] * yf + Cc[t, 0], B[t, 1] * yf + Cc[t, 1], B[t, 2] * yf + Cc[t, 2]
        lo, hi = edge_span(a0, g0, i0, lo0, hi0)
        if lo <= hi:
            lo, hi = edge_span(a1, g1, i1, lo, hi)
        if lo <= hi:
            lo, hi = edge_span(a2, g2, i2, lo, hi)
        if hi < lo:
            continue
        if not write:
            if shift == 0:
                covered[yi, lo:hi + 1] = True
            else:
                for xi in range(lo, hi + 1):
                    covered[yi >> shift, xi >> shift] = True
        else:
            for xi in range(lo, hi + 1):
                xf = float(xi)
                f0, f1, f2 = a0 * xf + g0, a1 * xf + g1, a2 * xf + g2
                total = f0 + f1 + f2
                s = start + k + xi - lo
                tri_o[s] = t
                pixel_o[s, 0] = yi >> shift
                pixel_o[s, 1] = xi >> shift
                si_o[s] = (yi & (n - 1)) * n + (xi & (n - 1))
                bary_o[s, 0] = max(f0 / total, 0.0)
                bary_o[s, 1] = max(f1 / total, 0.0)
                bary_o[s, 2] = max(f2 / total, 0.0)
        k += hi - lo + 1
    return k


@kernel()
def raster_count(ids, P, A, B, Cc, incl, N, n, counts, covered):
    """counts[i] = number of samples of triangle ids[i]; covered (res, res) marks their texels."""
    dummy_i = np.empty(0, np.int32)
    dummy_p = np.empty((0, 2), np.int32)
    dummy_b = np.empty((0, 3))
    for i in range(ids.shape[0]):
        counts[i] = _triangle_samples(ids[i], P, A, B, Cc, incl, N, n, False, 0, dummy_i, dummy_p, dummy_i, dummy_b,
                                      covered)


@kernel()
def raster_fill(ids, offsets, P, A, B, Cc, incl, N, n, tri_o, pixel_o, si_o, bary_o):
    """Write the samples of triangle ids[i] from offsets[i] (raster_count's running sum)."""
    no_cover = np.zeros((1, 1), np.bool_)
    for i in range(ids.shape[0]):
        _triangle_samples(ids[i], P, A, B, Cc, incl, N, n, True, offsets[i], tri_o, pixel_o, si_o, bary_o, no_cover)


@kernel()
def border_candidates(T, ids, uncovered_bits, res):
    """(triangle, row, col) of every uncovered texel whose open square meets triangle ids[i]'s.

    T: (m, 3, 2) corners as (x = col, y = row) in texel units. uncovered_bits: (res, ceil(res / 8))
    uint8, bit c % 8 of byte c // 8 set where texel (row, c) has no sample
    (``np.packbits(~covered, axis=1, bitorder="little")``): a span's covered texels — nearly all
    of them — are skipped eight at a time. The strip clipping of texels._strip_spans, one
    (triangle, row) at a time; order: triangle, row, column.
    """
    cap = 1024
    tri = np.empty(cap, np.int64)
    rows = np.empty(cap, np.int64)
    cols = np.empty(cap, np.int64)
    k = 0
    for i in range(ids.shape[0]):
        t = ids[i]
        ymin = min(T[t, 0, 1], T[t, 1, 1], T[t, 2, 1])
        ymax = max(T[t, 0, 1], T[t, 1, 1], T[t, 2, 1])
        r0 = int(min(max(math.floor(ymin), 0.0), float(res)))
        r1 = int(min(max(math.ceil(ymax) - 1.0, -1.0), res - 1.0))
        for r in range(r0, r1 + 1):
            xmin, xmax = np.inf, -np.inf
            for e in range(3):
                px, py = T[t, e, 0], T[t, e, 1]
                qx, qy = T[t, (e + 1) % 3, 0], T[t, (e + 1) % 3, 1]
                ylo = max(min(py, qy), float(r))
                yhi = min(max(py, qy), r + 1.0)
                if not ylo <= yhi:
                    continue
                dy = qy - py
                if dy == 0:
                    xa, xb = px, qx
                else:
                    slope = (qx - px) / dy
                    xa = px + (ylo - py) * slope
                    xb = px + (yhi - py) * slope
                xmin = min(xmin, min(xa, xb))
                xmax = max(xmax, max(xa, xb))
            if not (math.isfinite(xmin) and math.isfinite(xmax)):
                continue
            c0 = int(min(max(math.floor(xmin), 0.0), float(res)))
            c1 = int(min(max(math.ceil(xmax) - 1.0, -1.0), res - 1.0))
            if c1 < c0:
                continue
            for byte_index in range(c0 >> 3, (c1 >> 3) + 1):
                byte = uncovered_bits[r, byte_index]
                if byte == 0:
                    continue
                for bit in range(8):
                    c = byte_index * 8 + bit
                    if c < c0 or c > c1 or not (byte >> bit) & 1:
                        continue
                    if k == cap:
                        cap *= 2
                        tri2, rows2, cols2 = np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64)
                        tri2[:k], rows2[:k], cols2[:k] = tri[:k], rows[:k], cols[:k]
                        tri, rows, cols = tri2, rows2, cols2
                    tri[k], rows[k], cols[k] = t, r, c
                    k += 1
    return tri[:k], rows[:k], cols[:k]


@kernel()
def border_samples(T, tri, rows, cols, res, offsets, degenerate_rel):
    """The conservative pass's samples from border_candidates' (triangle, row, col): each texel
    takes the candidate triangle nearest to its centre (ties: lower triangle id, then the
    earlier candidate) and gets one sample per row of offsets ((spp, 2) (row, col) in the texel),
    each moved to its closest point on that triangle (clamped barycentrics).

    T: (m, 3, 2) corners as (x = col, y = row) in texel units. Returns (triangle int32,
    pixel (k, 2) int32, sample_index int32, bary (k, 3)) in candidate order (triangle, row,
    column), then sample index."""
    k = tri.shape[0]
    spp = offsets.shape[0]
    dist = np.empty(k)
    bary_centre = np.empty((k, 3))
    for i in range(k):
        t = tri[i]
        b0, b1, b2, _, _, _, dist[i] = closest_point(cols[i] + 0.5, rows[i] + 0.5, 0.0, T[t, 0, 0], T[t, 0, 1], 0.0,
                                                    T[t, 1, 0], T[t, 1, 1], 0.0, T[t, 2, 0], T[t, 2, 1], 0.0,
                                                    degenerate_rel)
        bary_centre[i, 0], bary_centre[i, 1], bary_centre[i, 2] = b0, b1, b2
    # each texel's winner (a candidate index) in an open-addressing table keyed by texel: a
    # (res, res) slot image would touch pages all over the map for a few border texels
    size = 1
    while size < 2 * k:
        size *= 2
    slot_key = np.full(size, -1, np.int64)
    slot_best = np.empty(size, np.int64)
    slot = np.empty(k, np.int64)  # candidate i's slot
    for i in range(k):
        key = rows[i] * res + cols[i]
        h = (key * 0x9E3779B1) & (size - 1)
        while slot_key[h] >= 0 and slot_key[h] != key:
            h = (h + 1) & (size - 1)
        slot[i] = h
        if slot_key[h] < 0:
            slot_key[h], slot_best[h] = key, i
            continue
        j = slot_best[h]
        if dist[i] < dist[j] or (dist[i] == dist[j] and tri[i] < tri[j]):
            slot_best[h] = i
    n = 0
    for i in range(k):
        if slot_best[slot[i]] == i:
            n += 1
    tri_o, pixel_o = np.empty(n * spp, np.int32), np.empty((n * spp, 2), np.int32)
    si_o, bary_o = np.empty(n * spp, np.int32), np.empty((n * spp, 3))
    o = 0
    for i in range(k):
        if slot_best[slot[i]] != i:
            continue
        for s in range(spp):
            tri_o[o], pixel_o[o, 0], pixel_o[o, 1], si_o[o] = tri[i], rows[i], cols[i], s
            if spp == 1:  # the one sample is the centre, whose closest point is known
                bary_o[o, 0], bary_o[o, 1], bary_o[o, 2] = bary_centre[i, 0], bary_centre[i, 1], bary_centre[i, 2]
            else:
                t = tri[i]
                b0, b1, b2, _, _, _, _ = closest_point(cols[i] + offsets[s, 1], rows[i] + offsets[s, 0], 0.0,
                                                        T[t, 0, 0], T[t, 0, 1], 0.0, T[t, 1, 0], T[t, 1, 1], 0.0,
                                                        T[t, 2, 0], T[t, 2, 1], 0.0, degenerate_rel)
                bary_o[o, 0], bary_o[o, 1], bary_o[o, 2] = b0, b1, b2
            o += 1
    return tri_o, pixel_o, si_o, bary_o


# ------------------------------------------------------------ Embree ray batches (queries.py)
@kernel()
def ray_prep(o, d, tmax, origin, scale, o32, d32, tfar):
    """Embree's float32 inputs for rays o + t d (object space): re-centred and scaled origins,
    unit directions, tfar = tmax * scale. Returns a bool mask of usable rays; the others get a
    zero origin, +Z and tfar = -inf (Embree skips a ray whose tfar < tnear)."""
    k = o.shape[0]
    ok = np.empty(k, np.bool_)
    for i in range(k):
        length = math.sqrt(d[i, 0] * d[i, 0] + d[i, 1] * d[i, 1] + d[i, 2] * d[i, 2])
        good = math.isfinite(o[i, 0] + o[i, 1] + o[i, 2] + length) and length > 0 and tmax[i] >= 0
        ok[i] = good
        if good:
            for j in range(3):
                o32[i, j] = np.float32((o[i, j] - origin[j]) * scale)
                d32[i, j] = np.float32(d[i, j] / length)
            tfar[i] = np.float32(tmax[i] * scale)
        else:
            for j in range(3):
                o32[i, j] = 0.0
                d32[i, j] = 0.0
            d32[i, 2] = 1.0
            tfar[i] = -np.inf
    return ok


@kernel()
def ray_post(prim, u, v, tfar, ok, scale, hit, tri, bary, t):
    """Embree's results as hit mask, triangle (-1 on a miss), convex barycentrics and object-space t.

    Embree's float32 u, v can step ~1e-8 outside the triangle: they are clamped, and an excess
    of u + v over 1 is taken half from each (in float32, as Embree gave them)."""
    one, half = np.float32(1.0), np.float32(0.5)
    for i in range(prim.shape[0]):
        h = prim[i] >= 0 and ok[i]
        hit[i] = h
        if not h:
            tri[i] = -1
            bary[i, 0] = bary[i, 1] = bary[i, 2] = 0.0
            t[i] = np.inf
            continue
        tri[i] = prim[i]
        uu = min(max(u[i], np.float32(0.0)), one)
        vv = min(max(v[i], np.float32(0.0)), one)
        if uu + vv > one:
            excess = (uu + vv - one) * half
            uu -= excess
            vv -= excess
        bary[i, 1] = uu
        bary[i, 2] = vv
        bary[i, 0] = 1.0 - bary[i, 1] - bary[i, 2]
        t[i] = tfar[i] / scale


@kernel()
def cage_rays(table, tri, bary, a, b, cage, origin, scale, min_length, o32, d32, tfar):
    """Rays [a, b) of the bake's cage in Embree space: from p + cage n along -n, tfar 2 cage.

    p, n: position and unit normal interpolated like lo_points (table (m, 3, 6)); the origin
    is summed in float64 as p + n * cage, then re-centred and scaled like ray_prep."""
    ok = np.empty(b - a, np.bool_)
    for s in range(a, b):
        px, py, pz, mx, my, mz = _lerp_position_normal(table, tri[s], bary, s)
        nx, ny, nz = _unit3(mx, my, mz, min_length)
        i = s - a
        o0, o1, o2 = nx * cage + px, ny * cage + py, nz * cage + pz
        good = math.isfinite(o0 + o1 + o2)
        ok[i] = good
        if good:
            o32[i, 0] = np.float32((o0 - origin[0]) * scale)
            o32[i, 1] = np.float32((o1 - origin[1]) * scale)
            o32[i, 2] = np.float32((o2 - origin[2]) * scale)
            d32[i, 0], d32[i, 1], d32[i, 2] = np.float32(-nx), np.float32(-ny), np.float32(-nz)
            tfar[i] = np.float32(2.0 * cage * scale)
        else:
            o32[i, 0] = o32[i, 1] = o32[i, 2] = 0.0
            d32[i, 0] = d32[i, 1] = 0.0
            d32[i, 2] = 1.0
            tfar[i] = -np.inf
    return ok


# ------------------------------------------------------------ map assembly (bake.py)
@kernel()
def scatter_map(img, res, pixel, values, scale, offset):
    """img (res*res, c): texel pixel[i] (row, col) = values[:, i] * scale + offset (one sample per texel)."""
    c = img.shape[1]
    for i in range(pixel.shape[0]):
        f = pixel[i, 0] * res + pixel[i, 1]
        for j in range(c):
            img[f, j] = values[j, i] * scale + offset


@kernel()
def first_in_texel(pixel, res):
    """(k,) bool: sample i (pixel[i] = (row, col) in a res x res map) is the first, in sample
    order, of the samples in its texel."""
    seen = np.zeros(res * res, np.bool_)
    first = np.empty(pixel.shape[0], np.bool_)
    for i in range(pixel.shape[0]):
        f = pixel[i, 0] * res + pixel[i, 1]
        first[i] = not seen[f]
        seen[f] = True
    return first


@kernel()
def accumulate_map(img, res, pixel, values, unit, scale, offset, min_length):
    """img (res*res, c) at every texel some sample pixel[i] (row, col) falls in: unit, the sum of
    its samples' values[:, i] normalised ((0, 0, 1) where the sum is not longer than min_length,
    as bake.maps.normalize_rows), else their mean; times scale plus offset. Texels no sample
    falls in are left as they are. The sums run in sample order, as np.bincount's."""
    c = img.shape[1]
    n = res * res
    sums = np.zeros((n, c))
    counts = np.zeros(n, np.int64)
    for i in range(pixel.shape[0]):
        f = pixel[i, 0] * res + pixel[i, 1]
        counts[f] += 1
        for j in range(c):
            sums[f, j] += values[j, i]
    for f in range(n):
        if counts[f] == 0:
            continue
        if unit:
            length = math.sqrt(sums[f, 0] * sums[f, 0] + sums[f, 1] * sums[f, 1] + sums[f, 2] * sums[f, 2])
            if length > min_length:
                for j in range(c):
                    img[f, j] = sums[f, j] / length * scale + offset
            else:
                img[f, 0], img[f, 1], img[f, 2] = offset, offset, scale + offset
        else:
            for j in range(c):
                img[f, j] = sums[f, j] / counts[f] * scale + offset


# ------------------------------------------------------------ closest point on a triangle (queries.py)
@kernel(inline="always")
def _segment(px, py, pz, ax, ay, az, bx, by, bz):
    """Closest point of segment a-b to p: (t, qx, qy, qz, squared distance)."""
    ex, ey, ez = bx - ax, by - ay, bz - az
    ee = 0.0 + ex * ex + ey * ey + ez * ez
    pe = 0.0 + (px - ax) * ex + (py - ay) * ey + (pz - az) * ez
    t = min(max(pe / ee, 0.0), 1.0) if ee > 0 else 0.0
    qx, qy, qz = ax + t * ex, ay + t * ey, az + t * ez
    rx, ry, rz = px - qx, py - qy, pz - qz
    return t, qx, qy, qz, 0.0 + rx * rx + ry * ry + rz * rz


@kernel(inline="always")
def closest_point(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz, degenerate_rel):
    """Closest point q of triangle abc to p, in scalars (2-D callers pass z = 0, which changes
    no bit): returns (bary0, bary1, bary2, qx, qy, qz, distance). The projection onto the plane
    (barycentrics from the Gram matrix) when it falls inside, else the nearest of the edges
    a -> b, b -> c, c -> a (the first on ties); a degenerate triangle goes to its edges.
    Scalars rather than scratch arrays: numba keeps them in registers."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d00 = 0.0 + abx * abx + aby * aby + abz * abz
    d01 = 0.0 + abx * acx + aby * acy + abz * acz
    d11 = 0.0 + acx * acx + acy * acy + acz * acz
    d20 = 0.0 + apx * abx + apy * aby + apz * abz
    d21 = 0.0 + apx * acx + apy * acy + apz * acz
    den = d00 * d11 - d01 * d01
    if den > degenerate_rel * d00 * d11:
        v = (d11 * d20 - d01 * d21) / den
        w = (d00 * d21 - d01 * d20) / den
        if v >= 0.0 and w >= 0.0 and v + w <= 1.0:
            qx, qy, qz = ax + v * abx + w * acx, ay + v * aby + w * acy, az + v * abz + w * acz
            rx, ry, rz = px - qx, py - qy, pz - qz
            # v + w <= 1 may still round 1 - v - w below 0
            return max(1.0 - v - w, 0.0), v, w, qx, qy, qz, math.sqrt(0.0 + rx * rx + ry * ry + rz * rz)
    t0, x0, y0, z0, e0 = _segment(px, py, pz, ax, ay, az, bx, by, bz)
    t1, x1, y1, z1, e1 = _segment(px, py, pz, bx, by, bz, cx, cy, cz)
    t2, x2, y2, z2, e2 = _segment(px, py, pz, cx, cy, cz, ax, ay, az)
    # corner a unless an edge is nearer than infinity (squares that overflow)
    b0, b1, b2, qx, qy, qz, best = 1.0, 0.0, 0.0, ax, ay, az, np.inf
    if e0 < best:
        b0, b1, b2, qx, qy, qz, best = 1.0 - t0, t0, 0.0, x0, y0, z0, e0
    if e1 < best:
        b0, b1, b2, qx, qy, qz, best = 0.0, 1.0 - t1, t1, x1, y1, z1, e1
    if e2 < best:
        b0, b1, b2, qx, qy, qz, best = t2, 0.0, 1.0 - t2, x2, y2, z2, e2
    rx, ry, rz = px - qx, py - qy, pz - qz
    return b0, b1, b2, qx, qy, qz, math.sqrt(0.0 + rx * rx + ry * ry + rz * rz)


@kernel()
def closest_on_triangles(points, corners, degenerate_rel, closest, bary, dist):
    """queries.closest_point_on_triangles, one point at a time (see there for the contract).

    points (k, d), corners (k, 3, d), d = 2 or 3; outputs closest (k, d), bary (k, 3), dist (k,)."""
    z = points.shape[1] == 3
    for i in range(points.shape[0]):
        P, T = points[i], corners[i]
        b0, b1, b2, qx, qy, qz, dist[i] = closest_point(
            P[0], P[1], P[2] if z else 0.0, T[0, 0], T[0, 1], T[0, 2] if z else 0.0,
            T[1, 0], T[1, 1], T[1, 2] if z else 0.0, T[2, 0], T[2, 1], T[2, 2] if z else 0.0, degenerate_rel)
        bary[i, 0], bary[i, 1], bary[i, 2] = b0, b1, b2
        closest[i, 0], closest[i, 1] = qx, qy
        if z:
            closest[i, 2] = qz


@kernel()
def closest_on_mesh(points, pos, faces, tri, degenerate_rel, closest, bary, dist):
    """closest_on_triangles with the triangles given as mesh face ids: tri (k,) into faces (m, 3)
    of pos (n, 3); no (k, 3, 3) array of corners."""
    for i in range(points.shape[0]):
        a, b, c = faces[tri[i], 0], faces[tri[i], 1], faces[tri[i], 2]
        b0, b1, b2, qx, qy, qz, dist[i] = closest_point(
            points[i, 0], points[i, 1], points[i, 2], pos[a, 0], pos[a, 1], pos[a, 2],
            pos[b, 0], pos[b, 1], pos[b, 2], pos[c, 0], pos[c, 1], pos[c, 2], degenerate_rel)
        bary[i, 0], bary[i, 1], bary[i, 2] = b0, b1, b2
        closest[i, 0], closest[i, 1], closest[i, 2] = qx, qy, qz


@kernel()
def double_areas(pos, faces, a, b, out):
    """out[i] = |cross(p1 - p0, p2 - p0)| of face i (twice its area), for i in [a, b)."""
    for i in range(a, b):
        i0, i1, i2 = faces[i, 0], faces[i, 1], faces[i, 2]
        ux, uy, uz = pos[i1, 0] - pos[i0, 0], pos[i1, 1] - pos[i0, 1], pos[i1, 2] - pos[i0, 2]
        vx, vy, vz = pos[i2, 0] - pos[i0, 0], pos[i2, 1] - pos[i0, 1], pos[i2, 2] - pos[i0, 2]
        cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        out[i] = math.sqrt(cx * cx + cy * cy + cz * cz)


@kernel()
def face_planes(pos, faces, select, centre, point, normal, weight):
    """For each face select[i]: its centroid minus ``centre`` (point[i]), its unit normal
    (normal[i]; zero for a zero-area face) and twice its area (weight[i])."""
    for i in range(select.shape[0]):
        f = select[i]
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        ux, uy, uz = pos[i1, 0] - pos[i0, 0], pos[i1, 1] - pos[i0, 1], pos[i1, 2] - pos[i0, 2]
        vx, vy, vz = pos[i2, 0] - pos[i0, 0], pos[i2, 1] - pos[i0, 1], pos[i2, 2] - pos[i0, 2]
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        weight[i] = length
        if length > 0:
            normal[i, 0], normal[i, 1], normal[i, 2] = nx / length, ny / length, nz / length
        else:
            normal[i, 0], normal[i, 1], normal[i, 2] = 0.0, 0.0, 0.0
        for k in range(3):
            point[i, k] = (pos[i0, k] + pos[i1, k] + pos[i2, k]) / 3.0 - centre[k]


@kernel()
def vertex_plane_quadrics(faces, tri, bary, point, normal, weight, quad):
    """Adds, for each plane sample i (a point on it, its unit normal, its weight) whose nearest
    triangle is tri[i] (barycentrics bary[i]; skipped when tri[i] < 0), its quadric times
    weight[i] * bary[i, k] to the rows of that triangle's three vertices k: quad (v, 10) holds
    n n^T (xx, xy, xz, yy, yz, zz), n d (x, y, z) and the weight, d = -n . point."""
    for i in range(tri.shape[0]):
        t = tri[i]
        if t < 0:
            continue
        nx, ny, nz = normal[i, 0], normal[i, 1], normal[i, 2]
        d = -(nx * point[i, 0] + ny * point[i, 1] + nz * point[i, 2])
        for k in range(3):
            w = weight[i] * bary[i, k]
            v = faces[t, k]
            quad[v, 0] += w * nx * nx
            quad[v, 1] += w * nx * ny
            quad[v, 2] += w * nx * nz
            quad[v, 3] += w * ny * ny
            quad[v, 4] += w * ny * nz
            quad[v, 5] += w * nz * nz
            quad[v, 6] += w * nx * d
            quad[v, 7] += w * ny * d
            quad[v, 8] += w * nz * d
            quad[v, 9] += w


@kernel()
def triangle_points(pos, faces, face, r1, r2, out):
    """out[i] = p0 + (p1 - p0) * (r1[i] (1 - r2[i])) + (p2 - p0) * (r1[i] r2[i]), p0..p2 the
    corners of face[i]: the same operations in the same order as the numpy expression, so the
    same bits, without its (k,3,3) gather."""
    for i in range(face.shape[0]):
        f = face[i]
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        s = r1[i] * (1.0 - r2[i])
        w = r1[i] * r2[i]
        for k in range(3):
            p0 = pos[i0, k]
            out[i, k] = p0 + (pos[i1, k] - p0) * s + (pos[i2, k] - p0) * w


# ------------------------------------------------------------ tangent vs object map check (bake.py)
@kernel()
def decode_angles(tangent_map, object_map, codes, scale, pixel, frame, tri, bary, min_length, out):
    """out[i]: degrees between the object-space map and the tangent-space map decoded as a
    MikkTSpace shader does (normalize(t.x T + t.y B + t.z N), unnormalised interpolated T, N,
    B = sign N x T; bake.decode_tangent_space) at sample i. Maps (res, res, 3): encoded [0, 1]
    floats (codes False, scale unused), or a PNG's integer codes (codes True) whose values are
    code * scale rounded to float32 — the product is exact in float64 (16-bit code, 24-bit
    float32 scale), so its one rounding gives numpy's float32 product, read_image's values, to
    the bit; frame (m, 3, 7): T xyz, sign, N xyz per corner."""
    for i in range(pixel.shape[0]):
        r, c = pixel[i, 0], pixel[i, 1]
        T0, T1, T2, sg, N0, N1, N2 = _lerp_frame(frame, tri[i], bary, i)
        sign = 1.0 if sg >= 0 else -1.0
        B0 = sign * (N1 * T2 - N2 * T1)
        B1 = sign * (N2 * T0 - N0 * T2)
        B2 = sign * (N0 * T1 - N1 * T0)
        tx = _map_value(tangent_map[r, c, 0], codes, scale) * 2.0 - 1.0
        ty = _map_value(tangent_map[r, c, 1], codes, scale) * 2.0 - 1.0
        tz = _map_value(tangent_map[r, c, 2], codes, scale) * 2.0 - 1.0
        dx, dy, dz = _unit3(tx * T0 + ty * B0 + tz * N0, tx * T1 + ty * B1 + tz * N1, tx * T2 + ty * B2 + tz * N2,
                            min_length)
        ox, oy, oz = _unit3(_map_value(object_map[r, c, 0], codes, scale) * 2.0 - 1.0,
                            _map_value(object_map[r, c, 1], codes, scale) * 2.0 - 1.0,
                            _map_value(object_map[r, c, 2], codes, scale) * 2.0 - 1.0, min_length)
        out[i] = math.degrees(math.acos(min(max(dx * ox + dy * oy + dz * oz, -1.0), 1.0)))


@kernel()
def _map_value(texel, codes, scale):
    """decode_angles' encoded value of one texel (float64): the texel itself, or a code's value."""
    if codes:
        return np.float64(np.float32(texel * np.float64(scale)))
    return np.float64(texel)


# ------------------------------------------------------------------ closest-point candidates


@kernel()
def mark_point_cells(points, lo, cell, reach, dims, grid):
    """grid[i, j, k] = 1 for every cell (size ``cell``, from ``lo``) within the box of half-size
    ``reach`` around some point: a triangle within ``reach`` of a point has a point in such a cell."""
    for i in range(points.shape[0]):
        a0, a1 = _cell_range(points[i, 0] - reach, points[i, 0] + reach, lo[0], cell, dims[0])
        b0, b1 = _cell_range(points[i, 1] - reach, points[i, 1] + reach, lo[1], cell, dims[1])
        c0, c1 = _cell_range(points[i, 2] - reach, points[i, 2] + reach, lo[2], cell, dims[2])
        for a in range(a0, a1 + 1):
            for b in range(b0, b1 + 1):
                for c in range(c0, c1 + 1):
                    grid[a, b, c] = 1


@kernel()
def _cell_range(x0, x1, lo, cell, n):
    """Cells [a, b] of the interval [x0, x1] on one axis (a > b: outside the grid)."""
    f0 = math.floor((x0 - lo) / cell)
    f1 = math.floor((x1 - lo) / cell)
    if f1 < 0 or f0 > n - 1:
        return 1, 0
    return max(int(f0), 0), min(int(f1), n - 1)


@kernel()
def triangles_near_cells(pos, faces, lo, cell, dims, grid, near):
    """near[t] = True for the triangles whose bounding box overlaps a marked cell (all those within
    the marking reach of a point; boxes outside the grid are never near)."""
    for t in range(faces.shape[0]):
        v0, v1, v2 = faces[t, 0], faces[t, 1], faces[t, 2]
        a0, a1 = _cell_range(min(pos[v0, 0], pos[v1, 0], pos[v2, 0]), max(pos[v0, 0], pos[v1, 0], pos[v2, 0]),
                             lo[0], cell, dims[0])
        b0, b1 = _cell_range(min(pos[v0, 1], pos[v1, 1], pos[v2, 1]), max(pos[v0, 1], pos[v1, 1], pos[v2, 1]),
                             lo[1], cell, dims[1])
        c0, c1 = _cell_range(min(pos[v0, 2], pos[v1, 2], pos[v2, 2]), max(pos[v0, 2], pos[v1, 2], pos[v2, 2]),
                             lo[2], cell, dims[2])
        near[t] = _any_marked(grid, a0, a1, b0, b1, c0, c1)


@kernel()
def _any_marked(grid, a0, a1, b0, b1, c0, c1):
    """Some cell of the box [a0, a1] x [b0, b1] x [c0, c1] is marked (an empty range: False)."""
    for a in range(a0, a1 + 1):
        for b in range(b0, b1 + 1):
            for c in range(c0, c1 + 1):
                if grid[a, b, c]:
                    return True
    return False


@kernel()
def compact_vertices(pos, faces):
    """(positions, faces) of the triangles ``faces`` (m, 3) with only the vertices they use, in
    the order of first use, the faces renumbered (same dtype)."""
    new = np.full(pos.shape[0], -1, np.int64)
    pos_out = np.empty((min(pos.shape[0], 3 * faces.shape[0]), pos.shape[1]), pos.dtype)
    faces_out = np.empty_like(faces)
    n = 0
    for t in range(faces.shape[0]):
        for j in range(3):
            v = faces[t, j]
            if new[v] < 0:
                new[v] = n
                for c in range(pos.shape[1]):
                    pos_out[n, c] = pos[v, c]
                n += 1
            faces_out[t, j] = new[v]
    if n < pos_out.shape[0]:
        pos_out = pos_out[:n].copy()
    return pos_out, faces_out


@kernel()
def block_boxes(pos, faces, block):
    """(ceil(m / block), 6) bounding boxes (min xyz, max xyz) of consecutive runs of ``block``
    triangles: where the triangles are in spatial (Morton) order, each box is small."""
    m = faces.shape[0]
    n = (m + block - 1) // block
    out = np.empty((n, 6))
    for i in range(n):
        for c in range(3):
            out[i, c] = np.inf
            out[i, 3 + c] = -np.inf
        for t in range(i * block, min((i + 1) * block, m)):
            for j in range(3):
                v = faces[t, j]
                for c in range(3):
                    out[i, c] = min(out[i, c], pos[v, c])
                    out[i, 3 + c] = max(out[i, 3 + c], pos[v, c])
    return out


@kernel()
def triangles_near_cells_blocked(pos, faces, boxes, block, max_cells, a, b, lo, cell, dims, grid, near):
    """triangles_near_cells for the triangles of blocks [a, b) (``block_boxes``), skipping every
    block whose box meets no marked cell (none of its triangles can) — unless the box spans more
    than ``max_cells`` cells, whose scan could cost more than its triangles'. near is written for
    every triangle of blocks [a, b)."""
    m = faces.shape[0]
    for i in range(a, b):
        t0, t1 = i * block, min((i + 1) * block, m)
        a0, a1 = _cell_range(boxes[i, 0], boxes[i, 3], lo[0], cell, dims[0])
        b0, b1 = _cell_range(boxes[i, 1], boxes[i, 4], lo[1], cell, dims[1])
        c0, c1 = _cell_range(boxes[i, 2], boxes[i, 5], lo[2], cell, dims[2])
        cells = max(a1 - a0 + 1, 0) * max(b1 - b0 + 1, 0) * max(c1 - c0 + 1, 0)
        # a box over many cells (triangles not in spatial order) is not scanned: its triangles are
        if cells > max_cells or _any_marked(grid, a0, a1, b0, b1, c0, c1):
            triangles_near_cells(pos, faces[t0:t1], lo, cell, dims, grid, near[t0:t1])
        else:
            near[t0:t1] = False


# ------------------------------------------------------ the bake's hi-poly preparation
@kernel()
def face_centroids(pos, faces, a, b, c, box):
    """Centroids (p0 + p1 + p2) / 3 of faces [a, b) into c, and their bbox (min xyz, max xyz)
    into box (6,), written once at the end (threads fill neighbouring rows of one array)."""
    x0, y0, z0, x1, y1, z1 = np.inf, np.inf, np.inf, -np.inf, -np.inf, -np.inf
    for t in range(a, b):
        i, j, k = faces[t, 0], faces[t, 1], faces[t, 2]
        x = (pos[i, 0] + pos[j, 0] + pos[k, 0]) / 3.0
        y = (pos[i, 1] + pos[j, 1] + pos[k, 1]) / 3.0
        z = (pos[i, 2] + pos[j, 2] + pos[k, 2]) / 3.0
        c[t, 0], c[t, 1], c[t, 2] = x, y, z
        x0, y0, z0 = min(x0, x), min(y0, y), min(z0, z)
        x1, y1, z1 = max(x1, x), max(y1, y), max(z1, z)
    box[0], box[1], box[2], box[3], box[4], box[5] = x0, y0, z0, x1, y1, z1


@kernel()
def morton_face_keys(c, lo, span, shift, a, b, keys):
    """Keys ``code << shift | face`` of faces [a, b) from their centroids c: mesh.spatial_face_order's
    Morton codes (a 1024^3 grid of the centroids' bbox, min corner lo, side span; the same float64
    operations), so that sorting the keys (unique: any sort) gives the stable order of the codes.
    shift: bits of the face index (2**shift > m)."""
    for t in range(a, b):
        code = 0
        for k in range(3):
            q = np.int64(np.floor((c[t, k] - lo[k]) / span * 1023.0)) if span > 0 else np.int64(0)
            x = q & 0x3FF
            x = (x | (x << 16)) & 0x030000FF
            x = (x | (x << 8)) & 0x0300F00F
            x = (x | (x << 4)) & 0x030C30C3
            x = (x | (x << 2)) & 0x09249249
            code |= x << k
        keys[t] = (code << shift) | t


@kernel()
def gather_faces(faces, keys, mask, a, b, out):
    """out[t] = faces[keys[t] & mask] for t in [a, b) (out may be of another integer dtype)."""
    for t in range(a, b):
        r = keys[t] & mask
        for j in range(3):
            out[t, j] = faces[r, j]


@kernel()
def face_normals_corner_terms(p, center, faces, a, b, unit, y, x):
    """For faces [a, b) (p re-centred on ``center`` first): unit face normals (zero where the cross
    product is) into unit (m,3), and each corner's angle as the terms of atan2(|e1 x e2|, e1 . e2)
    into y (m,3) and x (b - a, 3; row t - a for face t), for numpy's arctan2
    (normals.face_normals_and_angles' formula). Corner 0's cross product is the face's own (the
    same operations), so its length is not taken twice."""
    q = np.empty((3, 3))
    for t in range(a, b):
        for j in range(3):
            for k in range(3):
                q[j, k] = p[faces[t, j], k] - center[k]
        ux, uy, uz = q[1, 0] - q[0, 0], q[1, 1] - q[0, 1], q[1, 2] - q[0, 2]
        vx, vy, vz = q[2, 0] - q[0, 0], q[2, 1] - q[0, 1], q[2, 2] - q[0, 2]
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        length = np.sqrt(nx * nx + ny * ny + nz * nz)
        if length > 0:
            unit[t, 0], unit[t, 1], unit[t, 2] = nx / length, ny / length, nz / length
        else:
            unit[t, 0], unit[t, 1], unit[t, 2] = 0.0, 0.0, 0.0
        y[t, 0], x[t - a, 0] = length, ux * vx + uy * vy + uz * vz
        for i in range(1, 3):
            i1, i2 = (i + 1) % 3, (i + 2) % 3
            ax, ay, az = q[i1, 0] - q[i, 0], q[i1, 1] - q[i, 1], q[i1, 2] - q[i, 2]
            bx, by, bz = q[i2, 0] - q[i, 0], q[i2, 1] - q[i, 1], q[i2, 2] - q[i, 2]
            cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            y[t, i], x[t - a, i] = np.sqrt(cx * cx + cy * cy + cz * cz), ax * bx + ay * by + az * bz


@kernel()
def third_corner_angles(unit, angles, a, b):
    """For faces [a, b) with an area (a non-zero unit normal): the third corner angle as pi minus
    the other two (at least 0), so that a face's angles sum to pi; faces without area keep theirs
    (their zero normal weighs nothing)."""
    for t in range(a, b):
        if unit[t, 0] != 0.0 or unit[t, 1] != 0.0 or unit[t, 2] != 0.0:
            angles[t, 2] = max(np.pi - (angles[t, 0] + angles[t, 1]), 0.0)


@kernel()
def vertex_corners(faces, n_vertices, corners, nxt, prv):
    """CSR of the corners (face * 3 + slot) around each vertex, in ascending corner order: the
    offsets (n+1,) returned, the corners written into ``corners`` (3m,) (any integer type that
    holds 3m - 1). Unless nxt and prv are empty, each corner's next and previous vertex in its
    face too, in the same CSR order (each vertex's fan in contiguous memory)."""
    m = faces.shape[0]
    off = np.zeros(n_vertices + 1, np.int64)
    for t in range(m):
        for j in range(3):
            off[faces[t, j] + 1] += 1
    for v in range(n_vertices):
        off[v + 1] += off[v]
    fill = off[:-1].copy()
    neighbours = nxt.shape[0] > 0
    for t in range(m):
        for j in range(3):
            v = faces[t, j]
            corners[fill[v]] = 3 * t + j
            if neighbours:
                nxt[fill[v]] = faces[t, j + 1 if j < 2 else 0]
                prv[fill[v]] = faces[t, j - 1 if j > 0 else 2]
            fill[v] += 1
    return off


@kernel()
def vertex_normals(faces, unit, angles, eps_sq, normal, low):
    """Per vertex: ``normal`` (n,3), zeroed by the caller, becomes the unit sum of its corners'
    angle-weighted face normals, summed in ascending corner order (face by face) and normalised
    as fan_corner_normals normalises a group's sum; ``low`` (n,) the least cosine between the
    unit normal and its faces' normals, -inf where the sum's squared length is <= eps_sq."""
    m, n = faces.shape[0], normal.shape[0]
    for t in range(m):
        for j in range(3):
            v = faces[t, j]
            w = angles[t, j]
            normal[v, 0] += unit[t, 0] * w
            normal[v, 1] += unit[t, 1] * w
            normal[v, 2] += unit[t, 2] * w
    for v in range(n):
        x, y, z = normal[v, 0], normal[v, 1], normal[v, 2]
        if x * x + y * y + z * z <= eps_sq:
            low[v] = -np.inf
        else:
            length = np.sqrt(x * x + y * y + z * z)
            normal[v, 0], normal[v, 1], normal[v, 2] = x / length, y / length, z / length
            low[v] = np.inf
    for t in range(m):
        for j in range(3):
            v = faces[t, j]
            d = unit[t, 0] * normal[v, 0] + unit[t, 1] * normal[v, 1] + unit[t, 2] * normal[v, 2]
            low[v] = min(low[v], d)  # no branch to mispredict


@kernel()
def smooth_fans(off, nxt, prv, low, cos_cone, v0, v1, easy):
    """easy[v] for vertices [v0, v1): whether fan_corner_normals would join all of v's corners
    into one smoothing group whatever their dots, given low[v] >= cos_cone (vertex_normals: every
    face within a cone of half the crease angle about the vertex normal, so any two within the
    crease angle). That is: each corner's edge to its next vertex w is a manifold edge (exactly
    one corner has w as its next vertex, exactly one other has it as its previous: the partner),
    and the partner map is one cycle through all the corners (nxt, prv: vertex_corners).

    Tested by walking from the first corner to the first corner whose previous vertex is the
    current corner's next one: the walk is back at the start after exactly k steps (k corners)
    only then. (Visiting all k corners, each entered through the first match, leaves no second
    corner with the same previous vertex, so the previous vertices are distinct, and so are the
    next ones, which are the previous vertices of the corners they lead to.)"""
    for v in range(v0, v1):
        easy[v] = False
        if not low[v] >= cos_cone:
            continue
        a, b = off[v], off[v + 1]
        i, steps = a, 0
        while steps < b - a:
            w = nxt[i]
            q = a
            while q < b and prv[q] != w:
                q += 1
            if q == b:
                break
            steps += 1
            i = q
            if i == a:
                break
        easy[v] = i == a and steps == b - a


@kernel()
def write_smooth_corners(faces, normal, easy, first, a, b, out, group):
    """For faces [a, b): each corner at an easy vertex (smooth_fans) gets its vertex's normal
    (vertex_normals) in out (m,3,3) and, unless group is empty, first[v] (the vertex's first
    position in the corner CSR, fan_corner_normals' group id) in group (m,3); the other corners
    are left alone."""
    for t in range(a, b):
        for j in range(3):
            v = faces[t, j]
            if easy[v]:
                out[t, j, 0], out[t, j, 1], out[t, j, 2] = normal[v, 0], normal[v, 1], normal[v, 2]
                if group.shape[0]:
                    group[t, j] = first[v]


@kernel()
def fan_corner_normals(faces, unit, angles, off, corners, cos_limit, eps_sq, vertices, v0, v1, out, group):
    """normals.corner_normals' normals for the corners around vertices[v0:v1] (all of them, in
    order, when ``vertices`` is empty: then [v0, v1) are the vertex ids themselves), written into
    out (m,3,3), and, unless group is empty, each corner's smoothing group into group (m,3): the
    position in ``corners`` of the group's first corner (equal ids: one group; ids are not dense).
    Around a vertex v, two corners are in one smoothing group when joined through
    edges {v, w} that are smooth: two faces (valence 2) winding it oppositely, their unit normals'
    dot >= cos_limit - 1e-12 (faces must not repeat a vertex). A group's normal is the sum of its
    corners' angle-weighted face normals in ascending corner order (as np.add.at sums them), its
    own face normal where that sum's squared length <= eps_sq, +Y where that is zero too."""
    listed = vertices.shape[0] > 0
    k_max = 0
    for x in range(v0, v1):
        v = vertices[x] if listed else x
        k_max = max(k_max, off[v + 1] - off[v])
    nxt = np.empty(k_max, np.int64)
    prv = np.empty(k_max, np.int64)
    root = np.empty(k_max, np.int64)
    face = np.empty(k_max, np.int64)  # per corner: its face and slot
    slot = np.empty(k_max, np.int64)
    sums = np.empty((k_max, 3))
    group_unit = np.empty((k_max, 3))  # per group root: its unit sum, unless ``short``
    short = np.empty(k_max, np.bool_)  # per group root: the sum's squared length <= eps_sq
    for x in range(v0, v1):
        v = vertices[x] if listed else x
        a, b = off[v], off[v + 1]
        k = b - a
        for i in range(k):
            c = corners[a + i]
            t = c // 3
            j = c - 3 * t
            face[i], slot[i] = t, j
            nxt[i] = faces[t, j + 1 if j < 2 else 0]
            prv[i] = faces[t, j - 1 if j > 0 else 2]
            root[i] = i
        for i in range(k):
            w = nxt[i]  # edge v -> w of corner i's face; its partner runs w -> v
            valence = 0
            partner = -1
            for q in range(k):
                if prv[q] == w:
                    valence += 1
                    partner = q
                elif nxt[q] == w:
                    valence += 1
            if valence != 2 or partner < 0:
                continue
            fi, fq = face[i], face[partner]
            dot = unit[fi, 0] * unit[fq, 0] + unit[fi, 1] * unit[fq, 1] + unit[fi, 2] * unit[fq, 2]
            if dot >= cos_limit - 1e-12:
                ri, rq = i, partner
                while root[ri] != ri:
                    ri = root[ri]
                while root[rq] != rq:
                    rq = root[rq]
                if ri != rq:
                    root[max(ri, rq)] = min(ri, rq)
        for i in range(k):
            sums[i, 0], sums[i, 1], sums[i, 2] = 0.0, 0.0, 0.0
        for i in range(k):
            r = i
            while root[r] != r:
                r = root[r]
            root[i] = r
            t, j = face[i], slot[i]
            w = angles[t, j]
            sums[r, 0] += unit[t, 0] * w
            sums[r, 1] += unit[t, 1] * w
            sums[r, 2] += unit[t, 2] * w
        for i in range(k):
            if root[i] == i:
                x, y, z = sums[i, 0], sums[i, 1], sums[i, 2]
                short[i] = x * x + y * y + z * z <= eps_sq
                if not short[i]:
                    length = np.sqrt(x * x + y * y + z * z)
                    group_unit[i, 0], group_unit[i, 1], group_unit[i, 2] = x / length, y / length, z / length
        for i in range(k):
            t, j = face[i], slot[i]
            r = root[i]
            if not short[r]:
                out[t, j, 0], out[t, j, 1], out[t, j, 2] = group_unit[r, 0], group_unit[r, 1], group_unit[r, 2]
            else:
                x, y, z = unit[t, 0], unit[t, 1], unit[t, 2]
                length = np.sqrt(x * x + y * y + z * z)
                if length == 0:
                    x, y, z, length = 0.0, 1.0, 0.0, 1.0
                out[t, j, 0], out[t, j, 1], out[t, j, 2] = x / length, y / length, z / length
            if group.shape[0]:
                group[t, j] = a + r
