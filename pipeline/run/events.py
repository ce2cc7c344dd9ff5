"""Batch events as JSON lines, for measuring a build from the outside (``LOPOLY_EVENT_LOG``).

Each line: {"event": kind, "asset": name, "stage": stage name or null, "fraction": stage
progress or null, "status": "ok"/"failed" for a done event, "time": Unix time,
"since_launch": seconds since this process was launched}. ``since_launch`` of an asset's first
"stage" event is its time to first stage: interpreter start-up, imports, config, hashing and
the worker's start all count.
"""
from __future__ import annotations

import json
import os
import time

from .. import constants as C

_IMPORTED_AT = time.monotonic()


def process_launched_ago() -> float:
    """Seconds since this process was launched (exec'd), from /proc/self/stat (resolution: one
    clock tick, 1 / SC_CLK_TCK s); where that is unavailable, since this module was first imported."""
    try:
        with open("/proc/self/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        start_ticks = int(fields[19])  # field 22 of stat(5): start time, clock ticks after boot
        return time.clock_gettime(time.CLOCK_BOOTTIME) - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return time.monotonic() - _IMPORTED_AT


class EventLog:
    """An on_event consumer (pipeline.run.batch.run_batch) appending one JSON line per event."""

    def __init__(self, path):
        self.path = os.fspath(path)
        self._offset = process_launched_ago() - time.monotonic()  # since_launch = monotonic + offset

    @classmethod
    def from_env(cls) -> "EventLog | None":
        path = os.environ.get(C.EVENT_LOG_ENV)
        return cls(path) if path else None

    def on_event(self, kind: str, asset: str, payload) -> None:
        record = {
            "event": kind,
            "asset": asset,
            "stage": payload if kind == "stage" else None,
            "fraction": payload if kind == "progress" else None,
            "status": payload.get("status") if kind in ("done", "skipped") and isinstance(payload, dict) else None,
            "time": time.time(),
            "since_launch": round(time.monotonic() + self._offset, 4),
        }
        with open(self.path, "a") as f:
            f.write(json.dumps(record) + "\n")


def chain(*consumers):
    """One on_event callback calling each of ``consumers`` (None entries skipped) in order."""
    live = [c for c in consumers if c is not None]

    def on_event(kind, asset, payload):
        for c in live:
            c(kind, asset, payload)

    return on_event
