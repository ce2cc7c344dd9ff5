"""Closest-point queries on a built Embree scene: ``rtcPointQuery`` with a compiled callback.

Embree answers a point query by visiting every primitive whose BVH box meets the query
sphere and calling a user function on it; the function measures the point-triangle distance
and shrinks the sphere's radius to it, so the traversal culls what lies farther. Here both
sides are compiled: the callback is a numba ``cfunc`` (exact float64 closest point, the same
formula as kernels.closest_on_mesh), and the loop over the query points calls
``rtcPointQuery`` through its address, so a batch runs with no Python in it, the GIL released,
on the BVH the scene already has (no rebuild per call, unlike pyembree2's ``unsigned_distance``).

Layouts used (Embree 4's rtcore_common.h): the callback's argument block starts with the
query pointer, the user pointer and the primitive id (uint32); a query is five float32
(x, y, z, time, radius) on a 16-byte boundary; the query context is zeroed (no instances:
an empty instance stack).
"""
from __future__ import annotations

import ctypes

import numpy as np

from .kernels import closest_point, kernel  # first: numba_start.prepare() before numba compiles

from llvmlite import ir  # noqa: E402,I001
from numba import carray, types  # noqa: E402
from numba.extending import intrinsic  # noqa: E402

from .. import constants as C  # noqa: E402
from .morton import morton_order
from .numba_start import cached_cfunc


def _address_as(target, source=types.uint64):
    """An intrinsic turning an address (uint64, or a void pointer) into a typed pointer."""

    @intrinsic
    def cast(typingctx, addr):
        def codegen(context, builder, signature, args):
            ty = context.get_value_type(target)
            return builder.inttoptr(args[0], ty) if source == types.uint64 else builder.bitcast(args[0], ty)

        return target(source), codegen

    return cast


_f64_at = _address_as(types.CPointer(types.float64))
_f32_at = _address_as(types.CPointer(types.float32))
_u32_at = _address_as(types.CPointer(types.uint32))
_u64_at = _address_as(types.CPointer(types.uint64))
_u64_of_void = _address_as(types.CPointer(types.uint64), types.voidptr)


@intrinsic
def _call_point_query(typingctx, fn, scene, query, context, callback, user):
    """Call ``bool rtcPointQuery(scene, query, context, callback, user)`` at address ``fn``."""

    def codegen(ctx, builder, signature, args):
        i8p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.IntType(8), [i8p] * 5)
        f = builder.inttoptr(args[0], fnty.as_pointer())
        r = builder.call(f, [builder.inttoptr(a, i8p) for a in args[1:]])
        return builder.icmp_unsigned("!=", r, ir.Constant(ir.IntType(8), 0))

    return types.boolean(*([types.uint64] * 6)), codegen


# The user block the callback reads (uint64[3]): the address of the query's state (float64[5]:
# the point x, y, z in the scene frame, the best distance so far, the best triangle as a float),
# of the scene-frame float64 positions (n,3) and of the uint32 faces (m,3).
# RTCPointQueryContext: two 4x4 float matrices and a few uint32 per instance level (one level in
# embreex's build, 144 bytes); zeroed over a generous bound.
_CONTEXT_BYTES = 1024
_MAX_INDEX = 1 << 40  # carray needs a length; the callback indexes only faces the scene has
_BOX_CULL_MARGIN = 1e-9  # relative, on squared distances: a triangle's box is culled only well beyond the best


@cached_cfunc(types.boolean(types.voidptr))
def _visit_triangle(args):
    head = carray(_u64_of_void(args), 3)
    query = carray(_f32_at(head[0]), 5)
    user = carray(_u64_at(head[1]), 3)
    prim = np.int64(head[2] & np.uint64(0xFFFFFFFF))
    state = carray(_f64_at(user[0]), 5)
    pos = carray(_f64_at(user[1]), _MAX_INDEX)
    faces = carray(_u32_at(user[2]), _MAX_INDEX)
    a, b, c = np.int64(faces[3 * prim]) * 3, np.int64(faces[3 * prim + 1]) * 3, np.int64(faces[3 * prim + 2]) * 3
    # Embree calls this for every triangle of a leaf it reaches, also those the sphere has shrunk
    # away from: the distance to the triangle's box bounds the distance to the triangle from
    # below, so a box beyond the best distance (with a margin far above float64 rounding) cannot
    # hold a strictly nearer triangle, and the exact closest point is skipped for it.
    px, py, pz = state[0], state[1], state[2]
    ex = max(min(pos[a], pos[b], pos[c]) - px, px - max(pos[a], pos[b], pos[c]), 0.0)
    ey = max(min(pos[a + 1], pos[b + 1], pos[c + 1]) - py, py - max(pos[a + 1], pos[b + 1], pos[c + 1]), 0.0)
    ez = max(min(pos[a + 2], pos[b + 2], pos[c + 2]) - pz, pz - max(pos[a + 2], pos[b + 2], pos[c + 2]), 0.0)
    if ex * ex + ey * ey + ez * ez > state[3] * state[3] * (1.0 + _BOX_CULL_MARGIN):
        return False
    d = closest_point(state[0], state[1], state[2], pos[a], pos[a + 1], pos[a + 2], pos[b], pos[b + 1], pos[b + 2],
                       pos[c], pos[c + 1], pos[c + 2], C.CLOSEST_DEGENERATE_REL)[6]
    if d < state[3]:
        state[3] = d
        state[4] = np.float64(prim)
        # Embree culls boxes against this float32 radius: kept a little above d, so a box holding
        # a triangle as near as d (to float32 rounding of the box) is still visited.
        query[4] = np.float32(d * (1.0 + C.POINT_QUERY_RADIUS_SLACK) + C.POINT_QUERY_RADIUS_SLACK)
        return True
    return False


@kernel()
def _closest_triangles(fn, scene, callback, pos, faces, points, a, b, tri, block, state, user):
    """tri[i] = the triangle of ``faces`` nearest points[i] (scene frame), for i in [a, b).

    block (uint8, 32 + _CONTEXT_BYTES + 16), state (float64, 5) and user (uint64, 3): scratch
    owned by the caller for the whole call (Embree and the callback reach them only through
    their addresses, which would not keep arrays made here alive)."""
    # the query (20 bytes) and the context (all zero: an empty instance stack), each 16-byte aligned
    base = (np.uint64(block.ctypes.data) + np.uint64(15)) & ~np.uint64(15)
    query_at, context_at = base, base + np.uint64(32)
    context = carray(_u64_at(context_at), _CONTEXT_BYTES // 8)
    query = carray(_f32_at(query_at), 5)
    user[0], user[1], user[2] = np.uint64(state.ctypes.data), np.uint64(pos.ctypes.data), np.uint64(faces.ctypes.data)
    user_at = np.uint64(user.ctypes.data)
    # Embree reads the context's instance stack and leaves it as it found it (instances push and
    # pop; this scene has none), so zeroing it once serves every query of the call.
    for j in range(_CONTEXT_BYTES // 8):
        context[j] = 0
    for i in range(a, b):
        state[0], state[1], state[2], state[3], state[4] = points[i, 0], points[i, 1], points[i, 2], np.inf, -1.0
        query[0], query[1], query[2] = np.float32(points[i, 0]), np.float32(points[i, 1]), np.float32(points[i, 2])
        query[3], query[4] = np.float32(0.0), np.float32(np.inf)
        seed = tri[i - 1] if i > a else -1
        if seed >= 0:
            # warm start: the previous point's triangle bounds this point's distance (the points
            # come in Morton order, so it is near), and the sphere starts at that bound instead of
            # infinity; the callback still takes any triangle strictly nearer, so the distance found
            # is the same minimum
            s0, s1, s2 = np.int64(faces[seed, 0]), np.int64(faces[seed, 1]), np.int64(faces[seed, 2])
            d = closest_point(points[i, 0], points[i, 1], points[i, 2], pos[s0, 0], pos[s0, 1], pos[s0, 2],
                              pos[s1, 0], pos[s1, 1], pos[s1, 2], pos[s2, 0], pos[s2, 1], pos[s2, 2],
                              C.CLOSEST_DEGENERATE_REL)[6]
            state[3], state[4] = d, np.float64(seed)
            query[4] = np.float32(d * (1.0 + C.POINT_QUERY_RADIUS_SLACK) + C.POINT_QUERY_RADIUS_SLACK)
        _call_point_query(fn, scene, query_at, context_at, callback, user_at)
        tri[i] = np.int32(state[4])


def closest_triangles(lib, scene_handle: int, pos: np.ndarray, faces: np.ndarray, points: np.ndarray,
                      threads: int = 1) -> np.ndarray:
    """The triangle nearest each point, (k,) int32 (-1 where none: an empty scene).

    lib: the loaded libembree4 (queries.EmbreeC.lib()); scene_handle: the committed RTCScene
    holding exactly ``faces`` of ``pos`` (float32 copies) as its only geometry; pos (n,3) float64
    and faces (m,3) uint32: the same geometry, C-contiguous, alive for the call; points (k,3)
    float64 finite, same frame. The distances are compared in float64 (the exact closest point
    on each visited triangle), so the choice is the float64 nearest among the triangles whose
    float32 boxes Embree finds within reach. ``threads`` share the points (the GIL is released).
    """
    from .parallel import even_bounds, run_ranges

    # the callback reads these through raw addresses: the wrong layout would be read out of bounds
    if not (pos.dtype == np.float64 and pos.ndim == 2 and pos.shape[1] == 3 and pos.flags.c_contiguous
            and faces.dtype == np.uint32 and faces.ndim == 2 and faces.shape[1] == 3 and faces.flags.c_contiguous
            and (faces.size == 0 or int(faces.max()) < pos.shape[0])):
        raise ValueError("closest_triangles: pos must be C-contiguous (n,3) float64 and faces (m,3) uint32 indices into it")
    fn = ctypes.cast(lib.rtcPointQuery, ctypes.c_void_p).value
    pts = np.ascontiguousarray(points, dtype=np.float64)
    k = pts.shape[0]
    tri = np.empty(k, np.int32)
    if k == 0:
        return tri
    order = morton_order(pts)
    pts = pts[order]

    def work(a: int, b: int) -> None:
        block, state, user = np.zeros(32 + _CONTEXT_BYTES + 16, np.uint8), np.empty(5), np.empty(3, np.uint64)
        _closest_triangles(fn, scene_handle, _visit_triangle.address, pos, faces, pts, a, b, tri, block, state, user)

    run_ranges(work, even_bounds(k, max(1, min(int(threads), k))))
    out = np.empty_like(tri)
    out[order] = tri
    return out
