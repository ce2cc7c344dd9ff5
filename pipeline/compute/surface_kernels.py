"""Compiled loops of the maps read from the hi-poly surface at each sample's hit (numba, the
``kernels.kernel`` options): base colour (vertex colour x bilinear texture sample) and ambient
occlusion rays (cosine-weighted hemisphere, a Cranley-Patterson-rotated Hammersley set).

Hits are (tri, bary) of the bake's scene order; positions and colours are per scene vertex /
per input vertex as bake.surface_maps hands them over.
"""
from __future__ import annotations

import math

import numpy as np

from .kernels import _unit3, kernel

# R2 (Roberts 2018: the plastic constant's powers): well-spread per-sample rotations
R2_A1, R2_A2 = 0.7548776662466927, 0.5698402909980532


# ------------------------------------------------------------ base colour
@kernel(inline="always")
def _wrap(i, n, mode):
    """Texel index i of a row / column of n under a wrap mode (0 repeat, 1 clamp, 2 mirror)."""
    if mode == 1:
        return min(max(i, 0), n - 1)
    if mode == 2:
        p = i % (2 * n)
        return p if p < n else 2 * n - 1 - p
    return i % n


@kernel()
def sample_texture(texels, info, factor, t, u, v, lut, out):
    """Bilinear sample of texture t at (u, v) (origin lower-left, texel centres at half
    integers), each of the four taps decoded to linear (lut: sRGB 8-bit -> linear; alpha is
    linear) before they are blended, times the texture's factor: out (4,) linear RGBA."""
    off, h, w, ws, wt = info[t, 0], info[t, 1], info[t, 2], info[t, 3], info[t, 4]
    x = u * w - 0.5
    y = (1.0 - v) * h - 0.5
    x0, y0 = math.floor(x), math.floor(y)
    fx, fy = x - x0, y - y0
    ix0, iy0 = int(x0), int(y0)
    for c in range(4):
        out[c] = 0.0
    for dy in range(2):
        yi = _wrap(iy0 + dy, h, wt)
        wy = fy if dy else 1.0 - fy
        for dx in range(2):
            xi = _wrap(ix0 + dx, w, ws)
            weight = wy * (fx if dx else 1.0 - fx)
            base = off + (yi * w + xi) * 4
            for c in range(3):
                out[c] += weight * lut[texels[base + c]]
            out[3] += weight * (texels[base + 3] / 255.0)
    for c in range(4):
        out[c] *= factor[t, c]


@kernel()
def base_colors(corners, colors, uvs, material, texels, info, factor, lut, use_colors, use_texture,
                tri, bary, pixel, res, a, b, out, img, sums):
    """Linear RGB base colour at hits [a, b) (tri, bary): the corners' colours (corners[tri] ->
    colors, per input vertex) blended by bary, times the bilinear sample of the corner 0 vertex's
    texture at the blended UV; a factor that is absent counts 1. Written into out (3, k), or, with
    pixel (k, 2) not empty, straight into the texels of a res x res map: img (res*res, 3) row
    pixel[s] (row, col) = hit s's colour (one hit per texel); sums (3,) += the colours."""
    rgba = np.empty(4)
    into = pixel.shape[0] > 0
    sr = sg = sb = 0.0
    for s in range(a, b):
        h = tri[s]
        c0, c1, c2 = corners[h, 0], corners[h, 1], corners[h, 2]
        b0, b1, b2 = bary[s, 0], bary[s, 1], bary[s, 2]
        r = g = bl = 1.0
        if use_colors:
            r = b0 * colors[c0, 0] + b1 * colors[c1, 0] + b2 * colors[c2, 0]
            g = b0 * colors[c0, 1] + b1 * colors[c1, 1] + b2 * colors[c2, 1]
            bl = b0 * colors[c0, 2] + b1 * colors[c1, 2] + b2 * colors[c2, 2]
        if use_texture:
            u = b0 * uvs[c0, 0] + b1 * uvs[c1, 0] + b2 * uvs[c2, 0]
            v = b0 * uvs[c0, 1] + b1 * uvs[c1, 1] + b2 * uvs[c2, 1]
            if not (math.isfinite(u) and math.isfinite(v)):
                u = v = 0.0
            sample_texture(texels, info, factor, material[c0], u, v, lut, rgba)
            r, g, bl = r * rgba[0], g * rgba[1], bl * rgba[2]
        if into:
            f = pixel[s, 0] * res + pixel[s, 1]
            img[f, 0], img[f, 1], img[f, 2] = r, g, bl
        else:
            out[0, s], out[1, s], out[2, s] = r, g, bl
        sr += r
        sg += g
        sb += bl
    sums[0] += sr
    sums[1] += sg
    sums[2] += sb


# ------------------------------------------------------------ ambient occlusion
@kernel(inline="always")
def _radical_inverse2(i):
    """Van der Corput's radical inverse of i in base 2, in [0, 1)."""
    x, f = 0.0, 0.5
    while i > 0:
        if i & 1:
            x += f
        i >>= 1
        f *= 0.5
    return x


@kernel()
def hemisphere_directions(n_rays, r1, r2, out):
    """Cosine-weighted unit directions about +Z of one sample, out (n_rays, 3): Malley's method on
    the Hammersley set ((j + 0.5) / n, radical inverse of j) rotated by (r1, r2) modulo 1."""
    for j in range(n_rays):
        u1 = ((j + 0.5) / n_rays + r1) % 1.0
        u2 = (_radical_inverse2(j) + r2) % 1.0
        rad = math.sqrt(u1)
        phi = 2.0 * math.pi * u2
        out[j, 0] = rad * math.cos(phi)
        out[j, 1] = rad * math.sin(phi)
        out[j, 2] = math.sqrt(max(0.0, 1.0 - u1))


@kernel(inline="always")
def _hemisphere_of(s, a, px, py, pz, nx, ny, nz, n_rays, offset, reach, origin, scale, local, o32, d32, tfar):
    """Rows (s - a) * n_rays + j of o32 / d32 / tfar: sample s's n_rays rays from (px, py, pz)
    (object units) moved ``offset`` along the unit axis n, cosine-distributed about n
    (``hemisphere_directions`` rotated by the R2 point of s), reaching ``reach``, in Embree space."""
    # an orthonormal basis about n (Duff et al. 2017)
    sign = 1.0 if nz >= 0.0 else -1.0
    q = -1.0 / (sign + nz)
    m = nx * ny * q
    tx, ty, tz = 1.0 + sign * nx * nx * q, sign * m, -sign * nx
    bx, by, bz = m, sign + ny * ny * q, -ny
    ox = (px + offset * nx - origin[0]) * scale
    oy = (py + offset * ny - origin[1]) * scale
    oz = (pz + offset * nz - origin[2]) * scale
    hemisphere_directions(n_rays, (s * R2_A1) % 1.0, (s * R2_A2) % 1.0, local)
    for j in range(n_rays):
        r = (s - a) * n_rays + j
        lx, ly, lz = local[j, 0], local[j, 1], local[j, 2]
        o32[r, 0], o32[r, 1], o32[r, 2] = ox, oy, oz
        d32[r, 0] = lx * tx + ly * bx + lz * nx
        d32[r, 1] = lx * ty + ly * by + lz * ny
        d32[r, 2] = lx * tz + ly * bz + lz * nz
        tfar[r] = reach * scale


@kernel()
def ao_rays(pos, faces, tri, bary, a, b, n_rays, offset, reach, side, origin, scale, min_length, o32, d32, tfar):
    """Embree-space rays of the samples [a, b) (their hits tri / bary on the hi-poly of
    object-space positions pos, faces): n_rays per sample into o32 / d32 / tfar rows
    (s - a) * n_rays + j, from the hit point moved ``offset`` (object units) along n = side (1
    outwards, -1 into the surface) times the hit triangle's unit geometric normal,
    cosine-distributed about n (``hemisphere_directions`` rotated by the R2 point of the sample
    index), reaching ``reach`` object units. (About the
    interpolated normal instead, the hemisphere would dip below the facet near its horizon and
    meet the neighbouring facets of a convex surface.) A degenerate triangle's rays go along +Z."""
    local = np.empty((n_rays, 3))
    for s in range(a, b):
        h = tri[s]
        i0, i1, i2 = faces[h, 0], faces[h, 1], faces[h, 2]
        # edges in the scene's scale (a power of two: exact), so min_length is relative to its size
        ex, ey, ez = (pos[i1, 0] - pos[i0, 0]) * scale, (pos[i1, 1] - pos[i0, 1]) * scale, (pos[i1, 2] - pos[i0, 2]) * scale
        fx, fy, fz = (pos[i2, 0] - pos[i0, 0]) * scale, (pos[i2, 1] - pos[i0, 1]) * scale, (pos[i2, 2] - pos[i0, 2]) * scale
        nx, ny, nz = _unit3(ey * fz - ez * fy, ez * fx - ex * fz, ex * fy - ey * fx, min_length)
        nx, ny, nz = side * nx, side * ny, side * nz
        px = py = pz = 0.0
        for c in range(3):
            w = bary[s, c]
            px += w * pos[faces[h, c], 0]
            py += w * pos[faces[h, c], 1]
            pz += w * pos[faces[h, c], 2]
        _hemisphere_of(s, a, px, py, pz, nx, ny, nz, n_rays, offset, reach, origin, scale, local, o32, d32, tfar)


@kernel()
def ao_rays_at(points, normals, a, b, n_rays, offset, reach, origin, scale, o32, d32, tfar):
    """``ao_rays`` from given points instead of hits: samples [a, b) at object-space points
    (k, 3) about unit normals (k, 3) (the lo-poly's texel points and interpolated normals, for
    ``ao_origin = "lo"``), the same rays per sample index."""
    local = np.empty((n_rays, 3))
    for s in range(a, b):
        _hemisphere_of(s, a, points[s, 0], points[s, 1], points[s, 2], normals[s, 0], normals[s, 1], normals[s, 2],
                       n_rays, offset, reach, origin, scale, local, o32, d32, tfar)


@kernel()
def open_fraction(occluded, d32, a, b, n_rays, out, bent, want_bent):
    """out[s] for samples [a, b): the fraction of the sample's n_rays rays (rows (s - a) * n_rays
    + j of ``occluded``, Embree's occlusion answers: -1 = nothing met) that met nothing; with
    want_bent, bent[s] the sum of those rays' unit directions d32 (of all of them when every ray
    is blocked: the hemisphere's own axis), for the bent normal."""
    for s in range(a, b):
        free = 0
        x = y = z = 0.0
        for j in range(n_rays):
            r = (s - a) * n_rays + j
            if occluded[r] == -1:
                free += 1
                if want_bent:
                    x += d32[r, 0]
                    y += d32[r, 1]
                    z += d32[r, 2]
        out[s] = free / n_rays
        if want_bent:
            if free == 0:
                for j in range(n_rays):
                    r = (s - a) * n_rays + j
                    x += d32[r, 0]
                    y += d32[r, 1]
                    z += d32[r, 2]
            bent[s, 0], bent[s, 1], bent[s, 2] = x, y, z


@kernel()
def reach_fraction(prim, t_hit, reach, a, b, n_rays, out):
    """out[s] for samples [a, b): the mean over the sample's n_rays rays (rows (s - a) * n_rays + j
    of Embree's nearest-hit answers prim / t_hit, their reach ``reach``) of the distance to the
    first triangle met over the reach (1 for a ray that meets none)."""
    for s in range(a, b):
        total = 0.0
        for j in range(n_rays):
            r = (s - a) * n_rays + j
            total += min(t_hit[r] / reach[r], 1.0) if prim[r] >= 0 and reach[r] > 0 else 1.0
        out[s] = total / n_rays
