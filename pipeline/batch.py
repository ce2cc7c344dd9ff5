"""Run many assets: one worker process per asset, N at a time, and the manifest.

A worker process isolates native crashes (xatlas and pymeshlab can segfault on
degenerate input): a worker that dies becomes that asset's error and the batch
goes on. The manifest is rewritten atomically after every finished asset, so a
killed build leaves a manifest that describes exactly what is on disk.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from . import __version__
from .build import run_asset
from .config import AssetJob

MANIFEST = "manifest.json"
DEFAULT_ASSET_TIMEOUT_S = 3600.0


@dataclass(frozen=True)
class BatchOptions:
    jobs: int = max(1, os.cpu_count() or 1)  # assets built at once, one process each
    timeout_s: float = DEFAULT_ASSET_TIMEOUT_S  # a worker running longer is killed and fails its asset


def write_json_atomically(path: Path, data: dict) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2, sort_keys=True)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_manifest(out_root: Path) -> dict:
    path = out_root / MANIFEST
    if path.is_file():
        try:
            return json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            pass
    return {"tool": "lopoly", "version": __version__, "assets": {}}


def _worker(job: AssetJob, out_root: Path, events) -> None:
    """Child process: build one asset, report stages and the final entry through ``events``."""
    entry = run_asset(job, out_root, on_stage=lambda name: events.put(("stage", job.name, name)))
    events.put(("done", job.name, entry))


def _crash_entry(job: AssetJob, exitcode: int | None, stage: str, why: str | None = None) -> dict:
    if why is None:
        if exitcode is not None and exitcode < 0:
            try:
                why = f"worker process killed by {signal.Signals(-exitcode).name}"
            except ValueError:
                why = f"worker process killed by signal {-exitcode}"
        else:
            why = f"worker process exited with code {exitcode} before reporting"
    return {
        "status": "failed",
        "input": str(job.input_path),
        "tool_version": __version__,
        "settings": job.settings.as_dict(),
        "error": {"kind": "crash", "stage": stage, "message": f"asset '{job.name}' [{stage}]: {why}"},
    }


def run_batch(
    jobs: list[AssetJob],
    out_root: Path,
    options: BatchOptions = BatchOptions(),
    on_event: Callable[[str, str, object], None] | None = None,
) -> dict:
    """Build every job; return the manifest (also written to out_root/manifest.json).

    on_event(kind, asset, payload) is called in this process for "start", "stage"
    (payload: stage name) and "done" (payload: the asset's manifest entry).
    """
    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    manifest = read_manifest(out_root)
    manifest.update(tool="lopoly", version=__version__)
    ctx = mp.get_context("fork")
    events = ctx.Queue()
    pending = list(jobs)
    running: dict[str, tuple[mp.Process, AssetJob, float]] = {}
    stage_of: dict[str, str] = {}
    notify = on_event or (lambda *a: None)

    def finish(name: str, entry: dict) -> None:
        manifest["assets"][name] = entry
        manifest["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        write_json_atomically(out_root / MANIFEST, manifest)
        notify("done", name, entry)

    while pending or running:
        while pending and len(running) < max(1, options.jobs):
            job = pending.pop(0)
            proc = ctx.Process(target=_worker, args=(job, out_root, events), name=f"lopoly-{job.name}", daemon=True)
            proc.start()
            running[job.name] = (proc, job, time.monotonic())
            stage_of[job.name] = "start"
            notify("start", job.name, None)
        try:
            kind, name, payload = events.get(timeout=0.2)
        except Exception:  # queue.Empty: look after dead or overdue workers
            for name, (proc, job, started) in list(running.items()):
                if not proc.is_alive():
                    proc.join()
                    # drain a "done" that raced with the exit check before declaring a crash
                    time.sleep(0.05)
                    if events.empty():
                        del running[name]
                        finish(name, _crash_entry(job, proc.exitcode, stage_of.get(name, "start")))
                elif time.monotonic() - started > options.timeout_s:
                    proc.kill()
                    proc.join()
                    del running[name]
                    finish(name, _crash_entry(job, None, stage_of[name], f"timed out after {options.timeout_s:.0f} s"))
            continue
        if kind == "stage":
            stage_of[name] = payload
            notify("stage", name, payload)
        elif kind == "done" and name in running:
            proc, job, _ = running.pop(name)
            proc.join()
            finish(name, payload)
    write_json_atomically(out_root / MANIFEST, manifest)
    return manifest
