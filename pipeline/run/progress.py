"""Progress display and end-of-build summary (rich), fed by batch events."""
from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, ProgressColumn, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from .. import constants as C
from .stages import STAGES as ASSET_STAGES

# Stage order of one asset, for the per-asset progress bar.
STAGES = tuple(stage.name for stage in ASSET_STAGES)
_STAGE_BAR_WIDTH = 12  # characters of the bar drawn for a stage that reports its fraction


def _seconds(s: float) -> str:
    return f"{s:.1f} s" if s < 60 else f"{int(s // 60)}:{int(s % 60):02d} min"


class StageColumn(ProgressColumn):
    """The running stage of an asset, the time spent in it (live), and a bar with its fraction
    when the stage reports one (pipeline/compute/stage_progress.py)."""

    def render(self, task) -> Text:
        stage = task.fields.get("stage", "")
        started = task.fields.get("stage_started")
        if started is None:  # the overall bar, or an asset that finished or was up to date
            return Text(stage)
        text = Text(f"{stage} ")
        fraction = task.fields.get("fraction")
        if fraction is not None:
            filled = int(round(fraction * _STAGE_BAR_WIDTH))
            text.append("━" * filled, style="cyan")
            text.append("─" * (_STAGE_BAR_WIDTH - filled), style="grey35")
            text.append(f" {fraction * 100:3.0f}% ")
        text.append(_seconds(time.monotonic() - started), style="yellow")
        return text


@dataclass
class _Running:
    """A running asset, for the non-terminal log lines (monotonic times)."""

    started: float
    stage: str
    stage_started: float
    announced: bool = False  # it has run STAGE_LOG_AFTER_S and printed a line
    last_line: float = 0.0


class BuildProgress:
    """One overall bar plus one line per running asset: its stages done, the current stage and
    the time in it (refreshed live), and that stage's own bar when it reports a fraction.

    On a non-terminal stream (CI logs) the live display is drawn only once, at the end, so each
    asset running longer than ``constants.STAGE_LOG_AFTER_S`` prints one line per stage it starts
    (and one for the stage it is in when it crosses that time), a stage still running prints a
    line every ``constants.STAGE_HEARTBEAT_S``, and such an asset prints its end.
    """

    def __init__(self, jobs, enabled: bool = True, console: Console | None = None):
        self.enabled = enabled
        self.console = console or Console(file=sys.stderr)
        self.progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            StageColumn(),
            TimeElapsedColumn(),
            console=self.console,
            disable=not enabled,
            transient=False,
        )
        self.total = self.progress.add_task("assets", total=len(jobs), stage="")
        self.tasks: dict[str, int] = {}
        self._log_lines = enabled and not self.console.is_terminal  # non-terminal: log lines instead
        self._running: dict[str, _Running] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None

    def __enter__(self):
        self.progress.__enter__()
        if self._log_lines:
            self._ticker = threading.Thread(target=self._tick_loop, name="lopoly-progress", daemon=True)
            self._ticker.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        return self.progress.__exit__(*exc)

    def on_event(self, kind: str, asset: str, payload) -> None:
        now = time.monotonic()
        if kind == "start":
            self.tasks[asset] = self.progress.add_task(f"  {asset}", total=len(STAGES), stage="start",
                                                       stage_started=now, fraction=None)
            with self._lock:
                self._running[asset] = _Running(now, "start", now)
        elif kind == "stage" and asset in self.tasks:
            done = STAGES.index(payload) if payload in STAGES else 0
            self.progress.update(self.tasks[asset], completed=done, stage=payload, stage_started=now, fraction=None)
            with self._lock:
                r = self._running.get(asset)
                if r is not None:
                    r.stage, r.stage_started = payload, now
                    if now - r.started >= C.STAGE_LOG_AFTER_S:
                        self._line(asset, r, now, payload)
        elif kind == "progress" and asset in self.tasks:
            self.progress.update(self.tasks[asset], fraction=float(payload))
        elif kind == "skipped":
            self.tasks[asset] = self.progress.add_task(f"  {asset}", total=len(STAGES), completed=len(STAGES),
                                                       stage="up to date", stage_started=None)
            self.progress.advance(self.total)
        elif kind == "done":
            status = {"ok": "ok", "warning": "WARNING"}.get(payload.get("status"), "FAILED")
            if asset in self.tasks:
                self.progress.update(self.tasks[asset], completed=len(STAGES), stage=status,
                                     stage_started=None, fraction=None)
            self.progress.advance(self.total)
            with self._lock:
                r = self._running.pop(asset, None)
                if r is not None and r.announced:
                    self._line(asset, r, now, status if status != "FAILED"
                               else f"FAILED [{payload.get('error', {}).get('stage')}]")

    def _line(self, asset: str, r: _Running, now: float, what: str) -> None:
        """One log line (non-terminal output only); caller holds the lock."""
        if not self._log_lines:
            return
        r.announced, r.last_line = True, now
        line = f"lopoly: {asset}: {what} (asset {_seconds(now - r.started)})\n"
        try:  # straight to the descriptor: the ticker thread then never holds the stream's lock,
            fd = self.console.file.fileno()  # which a worker forked at that moment would inherit held
        except (AttributeError, OSError, ValueError):
            self.console.file.write(line)
            self.console.file.flush()
            return
        os.write(fd, line.encode())

    def _tick_loop(self) -> None:
        while not self._stop.wait(0.5):
            now = time.monotonic()
            with self._lock:
                for asset, r in self._running.items():
                    if not r.announced and now - r.started >= C.STAGE_LOG_AFTER_S:
                        self._line(asset, r, now, f"{r.stage}, {_seconds(now - r.stage_started)} in this stage")
                    elif r.announced and now - r.last_line >= C.STAGE_HEARTBEAT_S:
                        self._line(asset, r, now, f"{r.stage}, {_seconds(now - r.stage_started)} in this stage")


def print_summary(entries: dict, out_root: Path) -> None:
    table = Table(title=f"lopoly build → {out_root}")
    for col in ("asset", "status", "tris in", "tris out", "Hausdorff max", "time s"):
        table.add_column(col, justify="right" if col not in ("asset", "status") else "left")
    for name, e in sorted(entries.items()):
        tri = e.get("triangles", {})
        h = e.get("metrics", {}).get("decimation", {}).get("hausdorff_max")
        table.add_row(
            name,
            {"ok": "ok", "warning": "WARNING"}.get(e["status"]) or f"FAILED [{e['error']['stage']}]",
            str(tri.get("input", "")),
            str(tri.get("output", "")),
            f"{h:.2e}" if h is not None else "",
            f"{sum(e.get('timings', {}).values()):.2f}",
        )
    Console(file=sys.stderr).print(table)
    print(f"manifest: {out_root / 'manifest.json'}", file=sys.stderr)
