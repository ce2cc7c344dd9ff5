"""glibc malloc settings for the processes that build assets.

By default glibc serves every allocation above 128 KiB with a fresh mmap and hands the
top of the heap back to the OS once 128 KiB of it are free, so each stage's temporary
arrays (the rasteriser's per-sample arrays, per-chunk buffers, masks) come back as
untouched pages, each costing a page fault on first write. With allocations up to
MALLOC_MMAP_THRESHOLD served from the heap and up to MALLOC_TRIM_THRESHOLD of free heap
kept, one stage's temporaries reuse the pages of the previous one's. MALLOC_TRIM_THRESHOLD
is chosen well above the temporaries a 2048^2 bake frees, so they stay mapped from one bake
to the next. Larger arrays keep their own mapping (numpy asks for transparent huge pages on
those). The cost: a worker keeps up to MALLOC_TRIM_THRESHOLD of freed memory mapped (its
resident size stays near its peak, which it does not raise). The measurements behind these
values are in the commit log of pipeline/compute/allocator.py and lopoly/bench/bench_bake.py.

Applied by the per-asset worker processes, the closest-point workers and the bake
benchmark (which measures the bake as the workers run it); a library caller's own
process is left alone.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

from .. import constants as C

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
