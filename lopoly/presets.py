"""The presets (pipeline/presets.py) checked against every table parser they feed.

The pipeline checks the asset settings and ``[scene]`` overrides itself
(``pipeline.config.check_presets``); the ``[validate]`` overrides go to the validator's parser,
which only this layer may hand it.
"""
from __future__ import annotations

from pipeline.config import check_presets as _check_presets
from validator.thresholds import parse_validate_table


def check_presets() -> None:
    """Every preset value passes the checks a hand-written assets.toml / [scene] / [validate] table
    gets; raises ConfigError naming the preset and key."""
    _check_presets(lambda table, where: parse_validate_table(table, where=where))
