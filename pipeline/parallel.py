"""Run a GIL-releasing kernel over consecutive index ranges, one thread per range.

The compiled kernels (pipeline/kernels.py, nogil) and Embree release the GIL, so plain threads
scale on them; every caller splits its work into ranges and hands them here.
"""
from __future__ import annotations

import concurrent.futures as cf

import numpy as np


def run_ranges(fn, bounds) -> None:
    """fn(a, b) for the consecutive non-empty ranges [bounds[i], bounds[i+1]), on threads when
    there is more than one (exceptions propagate)."""
    b = np.asarray(bounds, dtype=np.int64)
    ranges = [(int(x), int(y)) for x, y in zip(b[:-1], b[1:]) if y > x]
    if len(ranges) <= 1:
        for x, y in ranges:
            fn(x, y)
        return
    with cf.ThreadPoolExecutor(max_workers=len(ranges)) as pool:
        for f in [pool.submit(fn, x, y) for x, y in ranges]:
            f.result()


def even_bounds(k: int, parts: int) -> np.ndarray:
    """Boundaries of ``parts`` ranges of [0, k) of (nearly) equal length."""
    return np.linspace(0, k, max(1, int(parts)) + 1).astype(np.int64)
