"""Progress display and end-of-build summary (rich), fed by batch events."""
from __future__ import annotations

import sys
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

# Stage order of one asset, for the per-asset progress bar.
STAGES = ("load", "decimate", "decimate_metrics", "normals", "uv", "tangents", "bake", "images", "usd", "publish")


class BuildProgress:
    """One overall bar plus one line per running asset showing its current stage."""

    def __init__(self, jobs, enabled: bool = True):
        self.enabled = enabled
        self.console = Console(file=sys.stderr)
        self.progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.fields[stage]}"),
            TimeElapsedColumn(),
            console=self.console,
            disable=not enabled,
            transient=False,
        )
        self.total = self.progress.add_task("assets", total=len(jobs), stage="")
        self.tasks: dict[str, int] = {}

    def __enter__(self):
        self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        return self.progress.__exit__(*exc)

    def on_event(self, kind: str, asset: str, payload) -> None:
        if kind == "start":
            self.tasks[asset] = self.progress.add_task(f"  {asset}", total=len(STAGES), stage="start")
        elif kind == "stage" and asset in self.tasks:
            done = STAGES.index(payload) if payload in STAGES else 0
            self.progress.update(self.tasks[asset], completed=done, stage=payload)
        elif kind == "skipped":
            self.tasks[asset] = self.progress.add_task(f"  {asset}", total=len(STAGES), completed=len(STAGES), stage="up to date")
            self.progress.advance(self.total)
        elif kind == "done":
            status = {"ok": "ok", "warning": "WARNING"}.get(payload.get("status"), "FAILED")
            if asset in self.tasks:
                self.progress.update(self.tasks[asset], completed=len(STAGES), stage=status)
            self.progress.advance(self.total)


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
