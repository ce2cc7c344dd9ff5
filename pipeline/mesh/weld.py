"""Weld per-corner attributes into an indexed vertex buffer for the GPU.

Corners become one vertex only where every attribute (position, normal, uv,
tangent) is bit-identical, so splits appear exactly at creases, UV seams and
tangent-sign changes.
"""
from __future__ import annotations

import numpy as np


def weld_corners(*corner_attributes: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """(m,3,c_i) arrays -> (list of (v,c_i) vertex arrays, (m,3) uint32 index buffer).

    The vertices come in the order of their attributes' bits (equal_rows), each taken from its
    earliest corner."""
    m = corner_attributes[0].shape[0]
    flat = [np.ascontiguousarray(a.reshape(m * 3, -1)) for a in corner_attributes]
    key = np.concatenate([f.astype(np.float64).view(np.uint64) for f in flat], axis=1)
    ids, first = equal_rows(key)
    vertices = [f[first] for f in flat]
    return vertices, ids.reshape(m, 3).astype(np.uint32)


def equal_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(k,c) uint64 rows -> (ids (k,) int64, first (d,) int64): rows get the same id exactly when
    they are equal, ids numbered in the rows' lexicographic order (column 0 first: what
    ``np.unique(rows, axis=0)`` gives), first[i] the earliest row of id i.

    A stable sort of the rows (np.lexsort takes its primary key last), then runs of equal rows:
    np.unique's axis=0 path sorts a void view of them, several times slower."""
    k = rows.shape[0]
    if k == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.lexsort(rows.T[::-1])
    ranked = rows[order]
    starts = np.empty(k, dtype=bool)
    starts[0] = True
    np.any(ranked[1:] != ranked[:-1], axis=1, out=starts[1:])
    ids = np.empty(k, dtype=np.int64)
    ids[order] = np.cumsum(starts) - 1
    return ids, order[starts]
