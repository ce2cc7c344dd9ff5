"""glibc malloc settings for the processes that build assets.

By default glibc serves every allocation above 128 KiB with a fresh mmap and hands the
top of the heap back to the OS once 128 KiB of it are free, so each stage's temporary
arrays come back as untouched pages, each costing a page fault on first write (measured
~4 us per fault on this VM). A bake of the 52k armadillo at 1024^2 took 4,186 faults
(16 MB of medium arrays: the rasteriser's per-sample arrays, per-chunk buffers, masks);
with allocations up to MALLOC_MMAP_THRESHOLD served from the heap and up to
MALLOC_TRIM_THRESHOLD of free heap kept, 11 — bake_maps 0.138 -> 0.121 s (best of 8).
A 2048^2 bake frees ~200 MB of temporaries: with 128 MB kept it faulted ~5,400 pages per
bake and spent 20-1,400 ms in the kernel (sys time); with 1 GB kept, none (0.38-0.81 ->
0.36-0.39 s wall). Larger arrays keep their own mapping (numpy asks for transparent huge
pages on those). The cost: a worker keeps up to MALLOC_TRIM_THRESHOLD of freed memory
mapped (its resident size stays near its peak, which it does not raise).

Applied by the per-asset worker processes, the closest-point workers and the bake
benchmark (which measures the bake as the workers run it); a library caller's own
process is left alone.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

from . import constants as C

_M_TRIM_THRESHOLD = -1  # glibc malloc.h
_M_MMAP_THRESHOLD = -3


def keep_freed_memory() -> bool:
    """Apply the settings above to this process; False where there is no glibc (nothing changes)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others: no mallopt
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, C.MALLOC_MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, C.MALLOC_TRIM_THRESHOLD))
