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


def stable_order(codes: np.ndarray) -> np.ndarray:
    """``np.argsort(codes, kind="stable")`` of (k,) non-negative int64 codes below 2**30 (a Morton
    code of a 1024^3 grid): ties keep the order given. Each code is sorted with its index in its
    low bits, one int64 key per element, which numpy sorts several times faster than it
    argsorts stably."""
    codes = np.asarray(codes, np.int64)
    k = codes.shape[0]
    shift = max(1, int(k - 1).bit_length())
    if k < 2 or 30 + shift > 62:
        return np.argsort(codes, kind="stable")
    keys = (codes << shift) | np.arange(k, dtype=np.int64)
    keys.sort()
    return keys & ((1 << shift) - 1)


def morton_order(points: np.ndarray) -> np.ndarray:
    """Permutation of (k,3) finite points along a Morton (Z-order) curve of a 1024^3 grid of their
    box (stable: ties keep the order given)."""
    return stable_order(morton_codes(points))
