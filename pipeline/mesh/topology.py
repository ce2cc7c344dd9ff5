"""Edge topology of a triangle mesh: undirected edges with their valence and winding, connected
components, the watertight verdict, interior manifold edges with their corner slots, and UV charts."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def row_keys(rows: np.ndarray, base: int) -> np.ndarray:
    """Encode rows of small non-negative ints as one int64 each (np.unique on 1-D keys avoids its slow axis=0 path).

    Falls back to a void view when base ** width would overflow int64.
    """
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    if float(base) ** rows.shape[1] < 2.0**62:
        key = np.zeros(rows.shape[0], dtype=np.int64)
        for col in range(rows.shape[1]):
            key = key * base + rows[:, col]
        return key
    return rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()


@dataclass(frozen=True)
class EdgeTopology:
    """Undirected edges of a triangle mesh with their valence.

    edges: (e, 2) sorted vertex pairs; valence: (e,) faces per edge;
    face_edges: (m, 3) edge index of each face's edge (corner i -> i+1);
    same_direction: (e,) count of faces using the edge as (lo, hi) minus those using (hi, lo).
    """

    edges: np.ndarray
    valence: np.ndarray
    face_edges: np.ndarray
    same_direction: np.ndarray


def edge_topology(faces: np.ndarray) -> EdgeTopology:
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    lo_hi = np.sort(directed, axis=1)
    forward = (directed[:, 0] == lo_hi[:, 0]).astype(np.int64) * 2 - 1
    n = int(faces.max()) + 1 if faces.size else 1
    _, first, inverse, valence = np.unique(row_keys(lo_hi, n), return_index=True, return_inverse=True, return_counts=True)
    edges = lo_hi[first]
    inverse = inverse.reshape(-1)
    same_direction = np.bincount(inverse, weights=forward, minlength=edges.shape[0]).astype(np.int64)
    return EdgeTopology(edges, valence, inverse.reshape(-1, 3), same_direction)


def connected_labels(n: int, a: np.ndarray, b: np.ndarray) -> tuple[int, np.ndarray]:
    """(count, labels (n,) int64): the connected components of the undirected graph on nodes
    0..n-1 with the edges (a[i], b[i]), numbered 0.. in order of their lowest node — what
    scipy.sparse.csgraph.connected_components(graph, directed=False) returns for that graph
    (compiled, without scipy.sparse: a build worker no longer imports it)."""
    from . import kernels

    a = np.ascontiguousarray(a, dtype=np.int64).reshape(-1)
    b = np.ascontiguousarray(b, dtype=np.int64).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"connected_labels: {a.shape[0]} edge starts but {b.shape[0]} ends")
    if a.size and (min(int(a.min()), int(b.min())) < 0 or max(int(a.max()), int(b.max())) >= n):
        raise ValueError(f"connected_labels: an edge names a node outside 0..{n - 1}")
    count, labels = kernels.component_labels(int(n), a, b)
    return int(count), labels


def is_watertight(positions: np.ndarray, faces: np.ndarray) -> bool:
    """manifold3d's verdict: the mesh is a closed, oriented 2-manifold."""
    import manifold3d

    centred = positions - positions.mean(axis=0) if len(positions) else positions  # no mean of nothing
    m = manifold3d.Mesh(
        vert_properties=np.ascontiguousarray(centred, dtype=np.float32),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
    )
    try:
        solid = manifold3d.Manifold(m)
    except manifold3d.ManifoldError:  # raised instead of an error status by some manifold3d versions
        return False
    return solid.status() == manifold3d.Error.NoError and solid.num_tri() == faces.shape[0]


@dataclass(frozen=True)
class Edges:
    """Interior manifold edges of a triangle mesh (exactly two faces, opposite directions).

    verts: (e, 2) vertex ids (sorted); faces: (e, 2) the two faces; slots: (e, 2, 2) the
    corner slot of verts[:, 0] / verts[:, 1] in each face (slots[i, f, k]); boundary: number of
    boundary edges; other: non-manifold or inconsistently wound edges.
    """

    verts: np.ndarray
    faces: np.ndarray
    slots: np.ndarray
    boundary: int
    other: int


def double_areas(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """|cross(p1 - p0, p2 - p0)| of every face (twice its area), (m,) float64: compiled, on the
    process's threads, with no per-corner temporaries (which for a 20M-face mesh would take
    1.5 GB). Positions are taken as float64, faces as uint32 (int64 for 2^32 vertices or more),
    without a copy when they are given so."""
    from ..compute import kernels
    from ..compute.parallel import even_bounds, run_ranges
    from ..compute.queries import default_workers

    pos = np.ascontiguousarray(positions, dtype=np.float64)
    fac = np.ascontiguousarray(faces, dtype=np.uint32 if pos.shape[0] <= np.iinfo(np.uint32).max else np.int64)
    out = np.empty(fac.shape[0])
    if fac.shape[0]:
        run_ranges(lambda a, b: kernels.double_areas(pos, fac, a, b, out), even_bounds(fac.shape[0], default_workers()))
    return out


def _edge_runs(faces: np.ndarray):
    """The corner edges of a triangle mesh grouped by undirected edge: (a, b, lo, hi, order,
    starts, counts) with a / b (3m,) each corner edge's start and end vertex (face t's edges at
    3t .. 3t + 2), lo / hi their sorted ends, order the corner edges sorted by (lo, hi) (stable),
    and starts / counts each undirected edge's run in that order."""
    f = np.asarray(faces, np.int64)
    a = f.reshape(-1)
    b = f[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * (int(f.max()) + 1) + hi if f.size else lo
    order = np.argsort(key, kind="stable")
    ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]]) if ks.size else np.zeros(0, np.int64)
    counts = np.diff(np.r_[starts, ks.size])
    return a, b, lo, hi, order, starts, counts


def boundary_and_other_edges(faces: np.ndarray) -> tuple[np.ndarray, int]:
    """(the corner edges used by one face only, ascending (indices into faces.reshape(-1): edge k
    runs from that corner to the next in its face), the count of edges manifold_edges calls ``other``).

    One sort of packed corner-edge keys and a compiled pass over them (mesh.kernels), where the
    vertex and corner numbers fit one int64; else _edge_runs' stable sort. The same answer."""
    f = np.ascontiguousarray(faces, np.int64)
    bits = max(1, (int(f.max()) if f.size else 0).bit_length())
    corner_bits = max(1, (3 * f.shape[0]).bit_length())
    if f.size and f.min() >= 0 and 2 * bits + 1 + corner_bits <= 63:
        from .kernels import boundary_corner_edges, halfedge_corner_keys

        keys = halfedge_corner_keys(f, bits, corner_bits)
        keys.sort()
        once = np.empty(keys.shape[0], np.int64)
        n_once, other = boundary_corner_edges(keys, corner_bits, once)
        return np.sort(once[:n_once]), int(other)
    a, _, _, _, order, starts, counts = _edge_runs(f)
    two = starts[counts == 2]
    consistent = a[order[two]] != a[order[two + 1]]
    return np.sort(order[starts[counts == 1]]), int((counts > 2).sum() + (~consistent).sum())


def manifold_edges(faces: np.ndarray) -> Edges:
    m = np.asarray(faces).shape[0]
    a, b, lo, hi, order, starts, counts = _edge_runs(faces)
    face_of = np.repeat(np.arange(m), 3)
    slot_a = np.tile(np.arange(3), m)
    slot_b = (slot_a + 1) % 3
    two = starts[counts == 2]
    e0, e1 = order[two], order[two + 1]
    consistent = a[e0] != a[e1]  # opposite directions
    e0, e1 = e0[consistent], e1[consistent]
    verts = np.stack([lo[e0], hi[e0]], 1)
    fcs = np.stack([face_of[e0], face_of[e1]], 1)

    def slot_of(e, v):
        return np.where(a[e] == v, slot_a[e], slot_b[e])

    slots = np.stack([np.stack([slot_of(e0, verts[:, 0]), slot_of(e0, verts[:, 1])], 1),
                      np.stack([slot_of(e1, verts[:, 0]), slot_of(e1, verts[:, 1])], 1)], 1)
    return Edges(verts, fcs, slots, int((counts == 1).sum()), int((counts > 2).sum() + (~consistent).sum()))


def uv_charts(faces: np.ndarray, corner_uvs: np.ndarray, edges: Edges | None = None, tol: float = 1e-7
              ) -> np.ndarray:
    """(m,) chart id per face: faces joined across edges whose two corners have the same uvs on both sides."""
    e = edges if edges is not None else manifold_edges(faces)
    uv = np.asarray(corner_uvs, np.float64)
    f0, f1 = e.faces[:, 0], e.faces[:, 1]
    same = np.ones(len(f0), bool)
    for k in range(2):
        d = uv[f0, e.slots[:, 0, k]] - uv[f1, e.slots[:, 1, k]]
        same &= np.abs(d).max(axis=1) <= tol
    return connected_labels(np.asarray(faces).shape[0], f0[same], f1[same])[1]
