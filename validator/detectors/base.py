"""The detector protocol: a Detector names the artifacts it can find and turns an asset into Findings.

A detector is a small class with a ``name`` (the key of ``[validate] disabled_detectors`` and of
its thresholds in ValidateConfig), a one-paragraph ``description``, the ``artifacts`` it can name,
``applies(ctx)`` (None, or the reason it is skipped for this asset) and ``check(ctx)``, which
returns Findings: a measured value against a threshold, each naming the artifact it targets and
the view it was measured in (None for file / texel / geometry checks). ``ctx`` is the asset's
validator.context.AssetContext.

A detector's numbers are fields of a frozen dataclass beside it (``<Name>Thresholds``), nested in
ValidateConfig under the detector's name and read as ``ctx.config.<name>``. Fields declared with
``table_key`` are keys of the ``[validate]`` table (flat: the field's name is the key), each a
pipeline.schema.Setting like every other settings key; the others are fixed parts of the rule, set
in code only.
"""
from __future__ import annotations

from dataclasses import field
from typing import TYPE_CHECKING

import numpy as np

from pipeline.schema import Setting

from ..findings import Finding

if TYPE_CHECKING:
    from ..context import AssetContext


def table_key(default, kind, *limits):
    """A dataclass field that is a ``[validate]`` key: its default and its pipeline.schema.Setting
    (in the field's metadata under "setting", named after the field by validator.thresholds.flat_keys).

    ``kind, *limits``: ``int | float, lo, hi`` a number in [lo, hi]; ``"choice", options`` one of the
    options; ``str`` any string."""
    if kind in (int, float):
        lo, hi = limits
        setting = Setting("", kind.__name__, default, lo=lo, hi=hi, interval=True)
    elif kind == "choice":
        (options,) = limits
        setting = Setting("", "choice", default, choices=tuple(options))
    elif kind is str and not limits:
        setting = Setting("", "str", default)
    else:
        raise TypeError(f"table_key: unknown kind {kind!r}")
    return field(default=default, metadata={"setting": setting})


class Detector:
    """One artifact check (the module docstring gives the protocol); subclasses set the class
    attributes and implement ``check``, and ``applies`` when they need something an asset may lack."""

    name = ""
    description = ""
    artifacts: tuple[str, ...] = ()
    thresholds: type | None = None  # its thresholds dataclass, ValidateConfig.<name>; None without numbers

    def applies(self, ctx: AssetContext) -> str | None:
        """None when the detector applies to this asset, else why it is skipped."""
        return None

    def check(self, ctx: AssetContext) -> list[Finding]:
        """The findings on this asset (called only when ``applies`` returned None)."""
        raise NotImplementedError

    def prefetch(self, ctx: AssetContext) -> None:
        """Start, before any detector runs, the part of ``check``'s work that ctx.helper computes
        beside this process (called only when it does, and ``applies`` returned None); what check
        finds is the same with or without it. Nothing by default."""

    def finding(self, artifact: str, view, measure: str, value, threshold, op: str = "<=", message: str = "",
                **details) -> Finding:
        """A Finding of this detector: ``value`` against ``threshold`` (``op`` "<=" or ">=" passes),
        with keyword ``details`` kept for the report (None when there are none)."""
        return Finding(self.name, artifact, view, measure, float(value), float(threshold), op, message,
                       details or None)

    def info(self) -> dict:
        """name, description and artifacts, as the report lists the detectors."""
        return {"name": self.name, "description": self.description, "artifacts": list(self.artifacts)}


def weighted_fraction(mask: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Share of ``weights`` (uniform when None) where ``mask`` holds; 0 for empty input."""
    mask = np.asarray(mask, bool)
    if mask.size == 0:
        return 0.0
    if weights is None:
        return float(mask.mean())
    w = np.asarray(weights, np.float64)
    s = w.sum()
    return float((w * mask).sum() / s) if s > 0 else 0.0
