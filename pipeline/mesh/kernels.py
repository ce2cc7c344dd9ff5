"""Compiled loops of the load stage's hygiene (``pipeline.mesh``): welding, face checks, edge
valences and components over millions of faces in linear passes, without the (n, 3)-row sorts
and sparse graphs of the numpy formulation.

Every function returns what the numpy formulation in ``pipeline.mesh`` returned before it
(same order, same counts, bit-identical floating-point decisions); tests/test_mesh_fast.py
compares them. Same decorator as ``pipeline.compute.kernels`` (cached on disk, GIL released).
"""
from __future__ import annotations

import numpy as np

from ..compute.kernels import kernel

# Runs of equal sort prefix longer than this are handed back to numpy's lexsort (a flat slab
# of points can share one prefix); shorter ones are insertion-sorted in place.
_INSERTION_RUN = 32


@kernel()
def _less3(k, a, b):
    """Row a of k (n, 3) before row b lexicographically, ties by index (a stable order)."""
    for c in range(3):
        if k[a, c] != k[b, c]:
            return k[a, c] < k[b, c]
    return a < b


@kernel()
def fix_prefix_runs(order, prefix, keys):
    """order sorts ``prefix`` (a monotone function of the rows of keys, equal rows -> equal prefix)
    with ties in index order; sort each run of equal prefix by (keys row, index) in place.
    Runs longer than _INSERTION_RUN are left alone and returned as (start, end) pairs."""
    n = order.shape[0]
    long_runs = np.empty((n // (_INSERTION_RUN + 1) + 1, 2), np.int64)  # at most this many long runs
    count = 0
    i = 0
    while i < n:
        j = i + 1
        while j < n and prefix[j] == prefix[i]:
            j += 1
        if j - i > _INSERTION_RUN:
            long_runs[count, 0] = i
            long_runs[count, 1] = j
            count += 1
        elif j - i > 1:
            for a in range(i + 1, j):
                v = order[a]
                b = a - 1
                while b >= i and _less3(keys, v, order[b]):
                    order[b + 1] = order[b]
                    b -= 1
                order[b + 1] = v
        i = j
    return long_runs[:count].copy()


@kernel()
def cell_runs(order, keys, inverse):
    """Rows of keys visited in ``order`` (lexicographic, stable): the first index of each distinct
    row (in that order) and, in ``inverse``, each row's run number."""
    n = order.shape[0]
    first = np.empty(n, np.int64)
    u = -1
    for s in range(n):
        i = order[s]
        if s == 0:
            new = True
        else:
            p = order[s - 1]
            new = keys[i, 0] != keys[p, 0] or keys[i, 1] != keys[p, 1] or keys[i, 2] != keys[p, 2]
        if new:
            u += 1
            first[u] = i
        inverse[i] = u
    return first[: u + 1]


@kernel()
def _key_before(kx, ky, kz, j, tx, ty, tz):
    if kx[j] != tx:
        return kx[j] < tx
    if ky[j] != ty:
        return ky[j] < ty
    return kz[j] < tz


@kernel()
def _near(q, i, j, tol_sq):
    # as scipy's cKDTree compares a pair: ((0 + dx^2) + dy^2) + dz^2 <= r^2
    s = 0.0
    for c in range(3):
        d = q[i, c] - q[j, c]
        s += d * d
    return s <= tol_sq


@kernel()
def _neighbour_pairs(kx, ky, kz, q, tol_sq, out):
    n = kx.shape[0]
    dxs = (0, 1, 1, 1)
    dys = (1, -1, 0, 1)
    ptr = np.zeros(4, np.int64)
    count = 0
    for i in range(n):
        if i + 1 < n and kx[i + 1] == kx[i] and ky[i + 1] == ky[i] and kz[i + 1] == kz[i] + 1:
            if _near(q, i, i + 1, tol_sq):
                if out.shape[0]:
                    out[count, 0], out[count, 1] = i, i + 1
                count += 1
        for o in range(4):
            tx, ty, tz = kx[i] + dxs[o], ky[i] + dys[o], kz[i] - 1
            p = ptr[o]
            while p < n and _key_before(kx, ky, kz, p, tx, ty, tz):
                p += 1
            ptr[o] = p
            while p < n and kx[p] == tx and ky[p] == ty and kz[p] <= tz + 2:
                if _near(q, i, p, tol_sq):
                    if out.shape[0]:
                        out[count, 0], out[count, 1] = i, p
                    count += 1
                p += 1
    return count


def neighbour_pairs(cells: np.ndarray, q: np.ndarray, tol_sq: float) -> np.ndarray:
    """Pairs (i, j), i < j, of rows of ``cells`` (distinct integer cells, lexicographically sorted)
    in neighbouring cells (each axis within 1) whose points q[i], q[j] are within sqrt(tol_sq),
    with the comparison cKDTree.query_pairs makes. One merge-like sweep with a pointer per
    neighbouring row of cells: linear in the number of cells."""
    kx, ky, kz = (np.ascontiguousarray(cells[:, c]) for c in range(3))
    q = np.ascontiguousarray(q, dtype=np.float64)
    count = _neighbour_pairs(kx, ky, kz, q, tol_sq, np.empty((0, 2), np.int64))
    out = np.empty((count, 2), np.int64)
    if count:
        _neighbour_pairs(kx, ky, kz, q, tol_sq, out)
    return out


@kernel()
def grid_cells(p, origin, tolerance):
    """floor((p - origin) / tolerance) as int64 per coordinate (numpy's operations, one pass)."""
    n = p.shape[0]
    out = np.empty((n, 3), np.int64)
    for i in range(n):
        for c in range(3):
            out[i, c] = np.int64(np.floor((p[i, c] - origin[c]) / tolerance))
    return out


@kernel()
def welded_faces(inverse, faces, p, min_area):
    """(inverse[faces], degenerate): degenerate marks faces with a repeated index or
    0.5 |e1 x e2| <= min_area, in numpy's operation order (np.cross, then np.linalg.norm), so
    the decision is triangle_areas' bit for bit. p[v] is the welded, re-centred position of
    input vertex v (numbered as the faces are: their corners are read close together)."""
    m = faces.shape[0]
    out = np.empty((m, 3), np.int64)
    degenerate = np.empty(m, np.bool_)
    for f in range(m):
        i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
        a, b, c = inverse[i], inverse[j], inverse[k]
        out[f, 0], out[f, 1], out[f, 2] = a, b, c
        if a == b or b == c or a == c:
            degenerate[f] = True
            continue
        a, b, c = i, j, k
        u0, u1, u2 = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
        v0, v1, v2 = p[c, 0] - p[a, 0], p[c, 1] - p[a, 1], p[c, 2] - p[a, 2]
        x = u1 * v2 - u2 * v1
        y = u2 * v0 - u0 * v2
        z = u0 * v1 - u1 * v0
        s = x * x
        s += y * y
        s += z * z
        degenerate[f] = 0.5 * np.sqrt(s) <= min_area
    return out, degenerate


@kernel()
def face_hashes(faces, n_vertices):
    """A uint64 per face, equal for faces with the same vertex set (either winding): the sorted
    triple as (a n + b) n + c, wrapping (distinct sets may collide; callers check those)."""
    m = faces.shape[0]
    out = np.empty(m, np.uint64)
    n = np.uint64(n_vertices)
    for f in range(m):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if a > b:
            a, b = b, a
        if b > c:
            b, c = c, b
        if a > b:
            a, b = b, a
        out[f] = (np.uint64(a) * n + np.uint64(b)) * n + np.uint64(c)
    return out


@kernel()
def repeated_values(sorted_values):
    """The values occurring more than once in a sorted array (each once)."""
    n = 0
    for i in range(1, sorted_values.shape[0]):
        if sorted_values[i] == sorted_values[i - 1] and (i < 2 or sorted_values[i] != sorted_values[i - 2]):
            n += 1
    out = np.empty(n, sorted_values.dtype)
    n = 0
    for i in range(1, sorted_values.shape[0]):
        if sorted_values[i] == sorted_values[i - 1] and (i < 2 or sorted_values[i] != sorted_values[i - 2]):
            out[n] = sorted_values[i]
            n += 1
    return out


@kernel()
def halfedge_keys(faces, bits):
    """One int64 per half-edge a -> b: (min(a, b) << 2 bits | max(a, b)) << 1 | (a < b).
    Sorted, equal undirected edges are adjacent, their direction in the low bit."""
    m = faces.shape[0]
    out = np.empty(3 * m, np.int64)
    for f in range(m):
        for j in range(3):
            a, b = faces[f, j], faces[f, (j + 1) % 3]
            if a < b:
                out[3 * f + j] = (((a << bits) | b) << 1) | 1
            else:
                out[3 * f + j] = ((b << bits) | a) << 1
    return out


@kernel()
def halfedge_corner_keys(faces, bits, corner_bits):
    """One int64 per corner edge k (face k // 3, from its corner k % 3 to the next):
    ((min(a, b) << bits | max(a, b)) << 1 | (a < b)) << corner_bits | k. Sorted, the corner edges
    of one undirected edge are adjacent, their direction in bit ``corner_bits``, k below it."""
    m = faces.shape[0]
    out = np.empty(3 * m, np.int64)
    for f in range(m):
        for j in range(3):
            a, b = faces[f, j], faces[f, (j + 1) % 3]
            lo, hi, forward = (a, b, 1) if a < b else (b, a, 0)
            out[3 * f + j] = ((((lo << bits) | hi) << 1 | forward) << corner_bits) | (3 * f + j)
    return out


@kernel()
def boundary_corner_edges(sorted_keys, corner_bits, once):
    """Over sorted halfedge_corner_keys: the corner edges of the edges only one face uses, written
    into once (in key order; returns their count), and the count of edges used by more than two
    faces or by two in the same direction (returned second)."""
    corner_mask = (np.int64(1) << corner_bits) - 1
    n = sorted_keys.shape[0]
    n_once, other, i = 0, 0, 0
    while i < n:
        edge = sorted_keys[i] >> (corner_bits + 1)
        j = i
        while j < n and (sorted_keys[j] >> (corner_bits + 1)) == edge:
            j += 1
        if j - i == 1:
            once[n_once] = sorted_keys[i] & corner_mask
            n_once += 1
        elif j - i > 2:
            other += 1
        elif ((sorted_keys[i] >> corner_bits) & 1) == ((sorted_keys[i + 1] >> corner_bits) & 1):
            other += 1
        i = j
    return n_once, other


@kernel()
def _root(parent, v):
    while parent[v] != v:
        parent[v] = parent[parent[v]]
        v = parent[v]
    return v


@kernel()
def edge_scan(sorted_keys, bits, n_vertices):
    """Over sorted halfedge_keys: (boundary, non_manifold, inconsistent, components, used):
    edges with one face, with more than two, with two faces using it in the same direction; the
    connected components of the vertices the edges touch; which vertices they touch."""
    mask = (np.int64(1) << bits) - 1
    parent = np.arange(n_vertices)
    used = np.zeros(n_vertices, np.bool_)
    boundary = 0
    non_manifold = 0
    inconsistent = 0
    unions = 0
    n = sorted_keys.shape[0]
    i = 0
    while i < n:
        edge = sorted_keys[i] >> 1
        forward = 0
        j = i
        while j < n and (sorted_keys[j] >> 1) == edge:
            forward += sorted_keys[j] & 1
            j += 1
        valence = j - i
        if valence == 1:
            boundary += 1
        elif valence > 2:
            non_manifold += 1
        elif forward != 1:
            inconsistent += 1
        lo, hi = edge >> bits, edge & mask
        used[lo] = True
        used[hi] = True
        a, b = _root(parent, lo), _root(parent, hi)
        if a != b:
            parent[max(a, b)] = min(a, b)
            unions += 1
        i = j
    n_used = 0
    for v in range(n_vertices):
        n_used += used[v]
    return boundary, non_manifold, inconsistent, n_used - unions, used


@kernel()
def component_labels(n, a, b):
    """(count, labels (n,) int64) of the undirected graph on nodes 0..n-1 with edges (a[i], b[i]):
    components numbered 0.. in order of their lowest node, as scipy's connected_components
    numbers them (union-find: each root is its set's lowest node)."""
    parent = np.arange(n)
    for i in range(a.shape[0]):
        x, y = _root(parent, a[i]), _root(parent, b[i])
        if x < y:
            parent[y] = x
        elif y < x:
            parent[x] = y
    labels = np.empty(n, np.int64)
    count = 0
    for v in range(n):
        r = _root(parent, v)
        if r == v:
            labels[v] = count
            count += 1
        else:
            labels[v] = labels[r]
    return count, labels
