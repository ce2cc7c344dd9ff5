"""Fractional progress of the running stage, for the build display (pipeline/run/progress.py).

A stage with a long loop calls ``report(done, total)`` as it goes. In an asset worker process
the build runner connects a sink (pipeline/run/batch.py) that sends the fraction to the parent at
most every ``constants.STAGE_PROGRESS_INTERVAL_S`` (and always when done == total); anywhere
else ``report`` does nothing, so stage functions stay plain functions. Safe to call from any
thread.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

from .. import constants as C

_lock = threading.Lock()
_sink: Callable[[float], None] | None = None
_last_sent = float("-inf")


def connect(sink: Callable[[float], None] | None) -> None:
    """Send this process's stage fractions to ``sink(fraction)`` (None: drop them)."""
    global _sink, _last_sent
    with _lock:
        _sink, _last_sent = sink, float("-inf")


def stage_started() -> None:
    """A new stage begins: its first report is sent at once, whatever the rate limit."""
    global _last_sent
    with _lock:
        _last_sent = float("-inf")


def report(done: float, total: float) -> None:
    """The running stage has done ``done`` of ``total`` units of work (fraction clipped to 0..1)."""
    global _last_sent
    if _sink is None or total <= 0:
        return
    fraction = min(1.0, max(0.0, done / total))
    now = time.monotonic()
    with _lock:
        if _sink is None or (fraction < 1.0 and now - _last_sent < C.STAGE_PROGRESS_INTERVAL_S):
            return
        _last_sent = now
        _sink(fraction)
