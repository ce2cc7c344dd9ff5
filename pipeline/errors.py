"""One exception type per failure class.

Every error carries the asset and the stage so the batch can print the one-line
message ``asset 'NAME' [stage]: cause`` and record it in the manifest.
"""
from __future__ import annotations


class LopolyError(Exception):
    """Base class: ``asset`` and ``stage`` may be filled in by the caller that knows them."""

    kind = "error"

    def __init__(self, cause: str, *, asset: str | None = None, stage: str | None = None):
        super().__init__(cause)
        self.cause = cause
        self.asset = asset
        self.stage = stage

    def with_context(self, asset: str | None = None, stage: str | None = None) -> "LopolyError":
        if self.asset is None:
            self.asset = asset
        if self.stage is None:
            self.stage = stage
        return self

    def __str__(self) -> str:
        where = []
        if self.asset is not None:
            where.append(f"asset '{self.asset}'")
        if self.stage is not None:
            where.append(f"[{self.stage}]")
        prefix = " ".join(where)
        return f"{prefix}: {self.cause}" if prefix else self.cause


class InputError(LopolyError):
    """The input file is missing, unreadable, empty or holds invalid geometry."""

    kind = "input"


class ConfigError(LopolyError):
    """assets.toml has an unknown key or a bad value."""

    kind = "config"


class GeometryError(LopolyError):
    """A geometry stage (decimate, normals, uv, tangents) could not produce a valid result."""

    kind = "geometry"


class BakeError(LopolyError):
    """Map baking failed."""

    kind = "bake"


class ExportError(LopolyError):
    """Writing USD or images failed."""

    kind = "export"


class WorkerCrash(LopolyError):
    """The worker process running an asset died (e.g. a segfault in a native library)."""

    kind = "crash"
