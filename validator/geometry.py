"""Small vectorised helpers over the exported lo-poly: edges, UV charts, texel lookups, decoding.

Conventions (the same as validator/scene.py, written once there): UV origin lower-left, image
row 0 = top, ``row = (1 - v) * h``; texel (r, c) has its centre at
``u = (c + 0.5) / w, v = 1 - (r + 0.5) / h``; bilinear filtering as GL does it (texel centres,
clamp-to-edge); tangent-space decode ``normalize(t.x T + t.y B + t.z N)`` with the unnormalised
interpolated T and N and ``B = sign * cross(N, T)`` (MikkTSpace).

This module deliberately re-implements the decode instead of importing the baker's: the
validator checks the files against an independent reading of the convention.
"""
from __future__ import annotations


import numpy as np

from pipeline.mesh.topology import Edges, boundary_and_other_edges, double_areas, manifold_edges, uv_charts  # one implementation, the pipeline's


# --------------------------------------------------------------------------- vectors


def unit(v: np.ndarray, eps: float = 1e-20) -> tuple[np.ndarray, np.ndarray]:
    """(unit rows, ok mask); rows shorter than sqrt(eps) become zero with ok False."""
    v = np.asarray(v, np.float64)
    n2 = np.einsum("...i,...i->...", v, v)
    ok = n2 > eps
    # divided in place where ok (no gathered copies of the rows), zero elsewhere
    return np.divide(v, np.sqrt(n2)[..., None], out=np.zeros_like(v), where=ok[..., None]), ok


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between rows of a and b in degrees (180 where either is zero / non-finite)."""
    ua, oka = unit(np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0))
    ub, okb = unit(np.nan_to_num(b, nan=0.0, posinf=0.0, neginf=0.0))
    d = np.clip(np.einsum("...i,...i->...", ua, ub), -1.0, 1.0)
    out = np.degrees(np.arccos(d))
    out[~(oka & okb)] = 180.0
    return out


def face_normals(corner_positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit face normals from the winding (m, 3), doubled areas (m,))."""
    p = np.asarray(corner_positions, np.float64)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    return unit(n)[0], area2


def interpolate(corner_values: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of (m, 3, k) corner values at (tri, bary) -> (n, k)."""
    cv = np.asarray(corner_values)[tri].astype(np.float64, copy=False)  # only the rows used are converted
    return np.einsum("nj,njk->nk", bary, cv)


def decode_tangent_space(t: np.ndarray, T: np.ndarray, sign: np.ndarray, N: np.ndarray) -> np.ndarray:
    """World normal a MikkTSpace shader computes from decoded tangent-space t (n, 3)."""
    B = np.sign(sign)[:, None] * np.cross(N, T)
    return unit(t[:, :1] * T + t[:, 1:2] * B + t[:, 2:3] * N)[0]


# --------------------------------------------------------------------------- resolution of a view


def oriented_box(points: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the bounding box of the finite ``points`` along their principal axes
    (a thin cable or sheet in any orientation gets its real thickness as one side)."""
    p = np.asarray(points, np.float64)
    p = p[np.isfinite(p).all(axis=1)]
    if not len(p):
        return np.zeros((8, 3))
    c = p.mean(axis=0)
    _, _, axes = np.linalg.svd(p - c, full_matrices=False)
    if axes.shape[0] < 3:  # fewer than 3 points: complete the frame
        axes = np.linalg.qr(np.vstack([axes, np.eye(3)]).T)[0].T[:3]
    q = (p - c) @ axes.T
    lo, hi = q.min(axis=0), q.max(axis=0)
    box = np.array([[hi[0] if i & 1 else lo[0], hi[1] if i & 2 else lo[1], hi[2] if i & 4 else lo[2]]
                    for i in range(8)])
    return box @ axes + c


def box_tiles(corners: np.ndarray, k: int) -> list[np.ndarray]:
    """The (8, 3) corners of ``k`` equal slices of the box ``corners`` (oriented_box's corner
    order: bit j of the index picks the high side along the box's axis j) across its longest
    edge, in order along it."""
    c = np.asarray(corners, np.float64)
    edges = [c[1 << j] - c[0] for j in range(3)]
    axis = int(np.argmax([np.linalg.norm(e) for e in edges]))
    step = edges[axis] / k
    low = np.array([c[i] - edges[axis] if i >> axis & 1 else c[i] for i in range(8)])  # every corner on the low side
    return [low + np.array([step * (t + (i >> axis & 1)) for i in range(8)]) for t in range(k)]


def narrowest_width_px(corners: np.ndarray, view: np.ndarray, projection: np.ndarray, size: int) -> float:
    """Pixels across the narrowest direction of ``corners`` (world points, e.g. oriented_box) drawn
    through the row-major ``view`` / ``projection`` matrices into a size x size image: the smallest
    width of their projected convex hull, which lies across one of its edges, so the directions
    tried are those across every pair of projected points."""
    h = np.c_[np.asarray(corners, np.float64), np.ones(len(corners))] @ (projection @ view).T
    w = np.where(np.abs(h[:, 3]) > 1e-30, h[:, 3], 1e-30)
    px = (h[:, :2] / w[:, None]) * (0.5 * size)
    i, j = np.triu_indices(len(px), 1)
    d = px[j] - px[i]
    across, ok = unit(np.stack([-d[:, 1], d[:, 0]], 1))
    if not ok.any():
        return 0.0
    proj = px @ across[ok].T
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


# --------------------------------------------------------------------------- topology


def boundary_length(points: np.ndarray, faces: np.ndarray) -> tuple[float, int, float]:
    """(total length of the edges used by one face only, non-manifold or inconsistently wound
    edges (Edges.other), surface area) of a triangle mesh."""
    f = np.asarray(faces)
    once, other = boundary_and_other_edges(f)
    a, b = f.reshape(-1), f[:, [1, 2, 0]].reshape(-1)
    p = np.asarray(points, np.float64)
    length = float(np.linalg.norm(p[a[once]] - p[b[once]], axis=1).sum())
    return length, other, float(double_areas(p, f).sum() / 2.0)


# --------------------------------------------------------------------------- texels


def uv_jacobians(corner_positions: np.ndarray, corner_uvs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per triangle J = [dP/du dP/dv] (m, 3, 2) of the affine uv -> surface map, and ok (m,) where
    the uv triangle is not degenerate."""
    e = np.stack([corner_positions[:, 1] - corner_positions[:, 0], corner_positions[:, 2] - corner_positions[:, 0]], 2)
    w = np.stack([corner_uvs[:, 1] - corner_uvs[:, 0], corner_uvs[:, 2] - corner_uvs[:, 0]], 2)  # (m, 2, 2)
    det = w[:, 0, 0] * w[:, 1, 1] - w[:, 0, 1] * w[:, 1, 0]
    ok = np.abs(det) > 1e-14
    inv = np.zeros_like(w)
    d = np.where(ok, det, 1.0)
    inv[:, 0, 0], inv[:, 0, 1] = w[:, 1, 1] / d, -w[:, 0, 1] / d
    inv[:, 1, 0], inv[:, 1, 1] = -w[:, 1, 0] / d, w[:, 0, 0] / d
    return np.einsum("mij,mjk->mik", e, inv), ok


def texel_uv(rows: np.ndarray, cols: np.ndarray, h: int, w: int) -> np.ndarray:
    """uv of texel centres."""
    return np.stack([(np.asarray(cols) + 0.5) / w, 1.0 - (np.asarray(rows) + 0.5) / h], -1)


def uv_barycentrics(corner_uvs: np.ndarray, tri: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(bary (n, 3), ok): barycentrics of uv points in their triangles' uv corners (clamped, renormalised)."""
    t = np.asarray(corner_uvs)[tri].astype(np.float64, copy=False)
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    v0, v1, v2 = b - a, c - a, np.asarray(uv, np.float64) - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-18
    den = np.where(ok, den, 1.0)
    l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    bary = np.stack([1.0 - l1 - l2, l1, l2], 1)
    bary = np.clip(bary, 0.0, None)
    s = bary.sum(1, keepdims=True)
    bary = np.where(s > 0, bary / np.where(s > 0, s, 1.0), 1.0 / 3.0)
    return bary, ok


def bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """GL_LINEAR lookup (level 0, clamp-to-edge) of a top-row-first (h, w[, c]) image at uv (n, 2)."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    x = np.asarray(uv[:, 0], np.float64) * w - 0.5
    y = (1.0 - np.asarray(uv[:, 1], np.float64)) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    xs = np.clip([x0, x0 + 1], 0, w - 1)
    ys = np.clip([y0, y0 + 1], 0, h - 1)
    if img.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    top = img[ys[0], xs[0]] * (1 - fx) + img[ys[0], xs[1]] * fx
    bot = img[ys[1], xs[0]] * (1 - fx) + img[ys[1], xs[1]] * fx
    return top * (1 - fy) + bot * fy


# --------------------------------------------------------------------------- UV raster (GL)

_UV_VS = """
#version 330 core
in vec2 in_uv;
in float in_id;
flat out float v_id;
void main() { v_id = in_id; gl_Position = vec4(in_uv * 2.0 - 1.0, 0.0, 1.0); }
"""
_UV_FS = """
#version 330 core
flat in float v_id;
out float o_id;
void main() { o_id = v_id; }
"""


def drain_gl_errors() -> list[int]:
    """Read and clear the GL error flags (returns the codes).

    render.py's cube-map upload checks glGetError, so a flag left set by anything before it
    would be blamed on the upload. The UV rasters below leave none (see _rebind);
    AssetContext.draw drains before every render anyway and notes what it found.
    """
    import ctypes

    global _GL_LIB
    if _GL_LIB is None:
        _GL_LIB = ctypes.CDLL("libGL.so.1")
        _GL_LIB.glGetError.restype = ctypes.c_uint
    codes = []
    for _ in range(16):
        e = _GL_LIB.glGetError()
        if not e:
            break
        codes.append(int(e))
    return codes


_GL_LIB = None


def _rebind(ctx, prev) -> None:
    """Make ``prev`` (the framebuffer bound before a helper drew) current again.

    moderngl's C layer remembers the last framebuffer ``use()``d and re-binds it inside later
    calls; if that framebuffer has been released it binds a deleted GL name
    (GL_INVALID_OPERATION, which render.py's cube-map upload then reports as its own failure).
    So before a helper releases its framebuffer, ``prev`` — or, when it is gone, framebuffer 0 —
    is bound again.
    """
    import moderngl

    if prev is not None and not isinstance(getattr(prev, "mglo", None), moderngl.InvalidObject):
        prev.use()
    else:
        ctx.detect_framebuffer(0).use()
        ctx.fbo = None


def _draw_uv_layout(ctx, vertex_shader: str, fragment_shader: str, resolution: int, attributes) -> np.ndarray:
    """Draw triangles in uv space into a (res, res) float32 target and read it back (row 0 = bottom).

    attributes: [(array, moderngl format, attribute name)], one row per corner. The target is
    float (an R8 target's read-back left GL_INVALID_OPERATION on llvmpipe).
    """
    prog = ctx.program(vertex_shader=vertex_shader, fragment_shader=fragment_shader)
    buffers = [ctx.buffer(np.ascontiguousarray(a)) for a, _, _ in attributes]
    vao = ctx.vertex_array(prog, [(b, fmt, name) for b, (_, fmt, name) in zip(buffers, attributes)])
    tex = ctx.texture((resolution, resolution), 1, dtype="f4")
    fbo = ctx.framebuffer([tex])
    prev = ctx.fbo  # re-bound before ours is released: a released current framebuffer breaks the next draw
    try:
        fbo.use()
        fbo.clear(0.0)
        ctx.disable(ctx.CULL_FACE | ctx.DEPTH_TEST)
        vao.render()
        ctx.finish()
        return np.frombuffer(fbo.read(components=1, dtype="f4"), np.float32).reshape(resolution, resolution)
    finally:
        _rebind(ctx, prev)
        for o in (vao, *buffers, fbo, tex, prog):
            o.release()
        drain_gl_errors()


def uv_triangle_ids(ctx, corner_uvs: np.ndarray, resolution: int) -> np.ndarray:
    """(res, res) int32 lo-poly triangle id whose uv triangle holds each texel centre, -1 elsewhere.

    Drawn with the renderer's GL context (``gl_Position = uv * 2 - 1``, GL's top-left rule at
    texel centres), read back top row first. Overlapping charts: the last triangle drawn wins.
    """
    uv = np.ascontiguousarray(np.asarray(corner_uvs, np.float32).reshape(-1, 2))
    m = uv.shape[0] // 3
    ids = np.repeat(np.arange(m, dtype=np.float32) + 1.0, 3)  # exact in float32 below 2^24
    a = _draw_uv_layout(ctx, _UV_VS, _UV_FS, resolution, [(uv, "2f", "in_uv"), (ids, "1f", "in_id")])
    out = np.empty(a.shape, np.int32)  # one pass: flipped, shifted and cast (whole numbers: exact)
    np.subtract(a[::-1], np.float32(1.0), out=out, casting="unsafe")
    return out


# --------------------------------------------------------------------------- displaced tessellation


def tessellate(corner_arrays: list[np.ndarray], level: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Split every triangle into level² triangles; corner attributes interpolated linearly.

    corner_arrays: list of (m, 3, k) arrays. Returns (list of (v, k) vertex arrays, (m * level², 3)
    indices). Vertices are per original triangle (no welding across triangles).
    """
    n = int(level)
    ij = [(i, j) for i in range(n + 1) for j in range(n + 1 - i)]
    index = {p: k for k, p in enumerate(ij)}
    bary = np.array([[1.0 - (i + j) / n, i / n, j / n] for i, j in ij])  # (q, 3)
    tris = []
    for i in range(n):
        for j in range(n - i):
            tris.append((index[(i, j)], index[(i + 1, j)], index[(i, j + 1)]))
            if i + j < n - 1:
                tris.append((index[(i + 1, j)], index[(i + 1, j + 1)], index[(i, j + 1)]))
    tris = np.array(tris, np.int64)
    q = len(ij)
    out = []
    for a in corner_arrays:
        a = np.asarray(a, np.float64)
        v = a[:, None, 0, :] * bary[None, :, 0, None]  # the corners' sum in order, as einsum takes it
        v += a[:, None, 1, :] * bary[None, :, 1, None]
        v += a[:, None, 2, :] * bary[None, :, 2, None]
        out.append(v.reshape(-1, a.shape[2]))
    m = corner_arrays[0].shape[0]
    idx = (np.arange(m)[:, None, None] * q + tris[None]).reshape(-1, 3)
    return out, idx


__all__ = ["unit", "angle_deg", "face_normals", "interpolate", "decode_tangent_space", "Edges", "manifold_edges",
           "boundary_length",
           "uv_charts", "texel_uv", "uv_barycentrics", "bilinear", "uv_triangle_ids", "tessellate"]
