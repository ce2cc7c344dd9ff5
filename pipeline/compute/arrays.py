"""Array reductions numpy does slowly in their obvious form: the per-column bounds of (n, 3)
points (points.min(axis=0) runs an inner loop of 3 elements per row)."""
from __future__ import annotations

import numpy as np


def bounds(points) -> tuple[np.ndarray, np.ndarray]:
    """(lowest, highest) value of each column of (n, c) points, n >= 1: the same values (NaN where
    a column has one) as points.min(axis=0), points.max(axis=0), reduced column by column (numpy
    reduces an (n, 3) array along axis 0 with an inner loop of 3 elements, far slower)."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[0] == 0:
        return p.min(axis=0), p.max(axis=0)
    lo = np.array([p[:, j].min() for j in range(p.shape[1])], dtype=p.dtype)
    hi = np.array([p[:, j].max() for j in range(p.shape[1])], dtype=p.dtype)
    return lo, hi


def used_rows(n: int, faces) -> np.ndarray:
    """(n,) bool: the rows of an (n, ...) vertex array that ``faces`` reference (the same rows, in
    the same order, as np.unique(faces), marked instead of sorted)."""
    used = np.zeros(int(n), dtype=bool)
    used[np.asarray(faces).reshape(-1)] = True
    return used


def sum_into_rows(n: int, index, values) -> np.ndarray:
    """(n, c) float64 sums of the rows of ``values`` (k, c) by their row ``index`` (k,): the same
    sums, added in the same order, as np.add.at(np.zeros((n, c)), index, values), through
    np.bincount (a compiled loop per column instead of add.at's per-element dispatch)."""
    index = np.asarray(index).reshape(-1)
    values = np.asarray(values, np.float64).reshape(index.shape[0], -1)
    return np.stack([np.bincount(index, weights=values[:, j], minlength=int(n)) for j in range(values.shape[1])], 1)


def extent(points) -> np.ndarray:
    """bounds' highest - lowest per column (np.ptp(points, axis=0))."""
    lo, hi = bounds(points)
    return hi - lo
