"""Value checks shared by the strict config parsers (assets.toml tables, [scene])."""
from __future__ import annotations

import math

from .errors import ConfigError


def check_number(where: str, value, lo=None, hi=None, lo_open=False, kind=float):
    """A finite number (an integer when kind is int) in [lo, hi] (or (lo, hi] with lo_open); bools refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    if kind is int and not isinstance(value, int):
        raise ConfigError(f"{where} must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{where} must be finite, got {value!r}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ConfigError(f"{where} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(f"{where} must be <= {hi}, got {value!r}")
    return kind(value)
