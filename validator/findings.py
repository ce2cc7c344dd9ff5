"""A detector's measurement (Finding) and the JSON-safe copy the report writes (json_safe).

A leaf module: the detectors, the asset context, the validation driver and the report all import
it, and it imports nothing of the validator.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Finding:
    """One measurement of a detector against its threshold."""

    detector: str  # the detector's name
    artifact: str  # stable short name of the artifact this measurement targets
    view: str | None  # the view it was measured in; None for files / texels / geometry
    measure: str  # what ``value`` is
    value: float
    threshold: float
    op: str  # "<=" passes when value <= threshold, ">=" when value >= threshold
    message: str = ""
    details: dict | None = None

    @property
    def failed(self) -> bool:
        """True when value is on the wrong side of threshold, or not finite."""
        v = float(self.value)
        if not np.isfinite(v):
            return True
        return not (v <= self.threshold if self.op == "<=" else v >= self.threshold)

    def as_dict(self) -> dict:
        return {"detector": self.detector, "artifact": self.artifact, "view": self.view, "measure": self.measure,
                "value": json_safe(self.value), "threshold": json_safe(self.threshold), "op": self.op,
                "failed": self.failed, "message": self.message, "details": json_safe(self.details or {})}


def json_safe(v):
    """A copy of ``v`` that json.dumps accepts: numpy scalars / arrays become Python numbers and
    lists, tuples become lists, dict keys strings, and NaN / Inf the strings "nan" / "inf" / "-inf"."""
    if isinstance(v, dict):
        return {str(k): json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, np.ndarray):
        return json_safe(v.tolist())
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if np.isfinite(f) else str(f)
    return v


__all__ = ["Finding", "json_safe"]
