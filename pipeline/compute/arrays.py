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


def extent(points) -> np.ndarray:
    """bounds' highest - lowest per column (np.ptp(points, axis=0))."""
    lo, hi = bounds(points)
    return hi - lo
