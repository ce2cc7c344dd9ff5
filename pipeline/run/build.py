"""Build one asset: run its stages (pipeline/run/stages.py), time them, and write its manifest entry.

Stages run in order, each timed under its own key; the first failure stops the
asset with an error that names the stage. Outputs are written into a staging
folder beside the final one and moved into place only when every file is
complete, so OUT/<asset>/ is either the previous good build or the new one.
"""
from __future__ import annotations

import os
import shutil
import time
import traceback
import uuid
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

from .. import __version__
from ..config import AssetJob
from ..errors import LopolyError
from .stages import STAGES, AssetState, built_record

STAGING_DIR = ".staging"  # OUT/.staging/<asset>-<id>/: never read as a finished asset


@dataclass
class StageClock:
    """Per-stage wall times in seconds, and which stage is running (for error messages)."""

    timings: dict[str, float] = field(default_factory=dict)
    current: str = "setup"
    on_stage: Callable[[str], None] | None = None

    @contextmanager
    def stage(self, name: str):
        self.current = name
        if self.on_stage:
            self.on_stage(name)
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = round(self.timings.get(name, 0.0) + time.perf_counter() - start, 6)


def input_record(input_path, out_root: Path) -> dict:
    """The manifest's record of an asset's input: ``input`` as given (relative to the build's
    working folder, or absolute), ``input_absolute``, and ``input_from_manifest``: relative to the
    manifest's folder (OUT), so that OUT moved together with its inputs, or read from another
    folder, still finds them."""
    absolute = Path(os.path.abspath(input_path))
    return {"input": str(input_path), "input_absolute": str(absolute),
            "input_from_manifest": os.path.relpath(absolute, os.path.abspath(out_root))}


def run_asset(job: AssetJob, out_root: Path, on_stage: Callable[[str], None] | None = None, cores: int | None = None) -> dict:
    """Build one asset into out_root/<name>/ and return its manifest entry (never raises).

    Runs the stages of pipeline/run/stages.py in order, each that applies timed under its name;
    the first failure stops the asset. status: "ok"; "warning" when the asset was built but its
    own metrics show it broken (``warnings`` lists why: decimate.DecimationReport.warnings);
    "failed" with ``error`` {kind, stage, message} (and ``traceback`` for an internal error).

    cores: how many cores this asset may use inside its stages (Embree threads and
    query processes); the batch divides the machine between concurrent assets.
    """
    clock = StageClock(on_stage=on_stage)
    entry: dict = {
        "status": "failed",
        **input_record(job.input_path, out_root),
        "source_name": Path(job.input_path).stem,  # the input's own name; the asset's may be derived from it
        "tool_version": __version__,
        "settings": job.settings.as_dict(),
        "timings": clock.timings,
    }
    staging = out_root / STAGING_DIR / f"{job.name}-{uuid.uuid4().hex[:8]}"
    stack = ExitStack()  # what the asset's stages share, closed at the end (the hi-poly's bake scene)
    state = AssetState(job, out_root, staging, cores, stack)
    try:
        for stage in STAGES:
            if not stage.when(state):
                continue
            with clock.stage(stage.name):
                state = replace(state, **stage.step(state))
            entry.update(stage.record(state))
        entry.update(built_record(state))
    except LopolyError as exc:
        exc.with_context(job.name, clock.current)
        entry["error"] = {"kind": exc.kind, "stage": clock.current, "message": str(exc)}
    except Exception as exc:  # a bug or a library failure: still one line, still per asset
        cause = f"{type(exc).__name__}: {exc}"
        entry["error"] = {
            "kind": "internal",
            "stage": clock.current,
            "message": f"asset '{job.name}' [{clock.current}]: {cause}",
            "traceback": traceback.format_exc(limit=6),
        }
    finally:
        stack.close()
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return entry
