"""Edge topology of a triangle mesh: undirected edges with their valence and winding, connected
components, and the watertight verdict."""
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


def count_components(n_vertices: int, faces: np.ndarray) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    ring = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(ring.shape[0]), (ring[:, 0], ring[:, 1])), shape=(n_vertices, n_vertices))
    used = np.zeros(n_vertices, dtype=bool)
    used[faces.reshape(-1)] = True
    n, labels = connected_components(graph, directed=False)
    return int(np.unique(labels[used]).shape[0])


def is_watertight(positions: np.ndarray, faces: np.ndarray) -> bool:
    """manifold3d's verdict: the mesh is a closed, oriented 2-manifold."""
    import manifold3d

    m = manifold3d.Mesh(
        vert_properties=np.ascontiguousarray(positions - positions.mean(axis=0), dtype=np.float32),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
    )
    try:
        solid = manifold3d.Manifold(m)
    except manifold3d.ManifoldError:  # raised instead of an error status by some manifold3d versions
        return False
    return solid.status() == manifold3d.Error.NoError and solid.num_tri() == faces.shape[0]
