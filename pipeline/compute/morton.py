"""Morton (Z-order) codes of points: the spatial sort key of the mesh orders and the point queries."""
from __future__ import annotations

import numpy as np

from .arrays import bounds


def _spread_bits_3d(x: np.ndarray) -> np.ndarray:
    """10-bit integers -> their bits spread three apart (x9 . . x8 . . ... x0): one Morton axis."""
    x = x.astype(np.int64) & 0x3FF
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    return (x | (x << 2)) & 0x09249249


def morton_codes(points: np.ndarray) -> np.ndarray:
    """(k,) int64 Morton (Z-order) codes of (k,3) finite points on a 1024^3 grid of their bbox's cube."""
    c = np.asarray(points, np.float64)
    lo, hi = bounds(c)
    span = float((hi - lo).max())
    q = np.zeros_like(c, dtype=np.int64) if not span > 0 else np.floor((c - lo) / span * 1023.0).astype(np.int64)
    return _spread_bits_3d(q[:, 0]) | (_spread_bits_3d(q[:, 1]) << 1) | (_spread_bits_3d(q[:, 2]) << 2)
