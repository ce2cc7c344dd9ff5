"""The documents quote generated results: the README's accuracy tables are rows of the generated
benchmarks/results/accuracy.md, and that report's preset table lists the presets the code has."""
from __future__ import annotations

import re
from pathlib import Path

from pipeline.presets import PRESETS, SCENE_PRESETS, VALIDATOR_PRESETS

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
ACCURACY = (ROOT / "benchmarks" / "results" / "accuracy.md").read_text(encoding="utf-8")


def _section(text: str, heading: str) -> str:
    start = text.index(heading)
    rest = text[start + len(heading):]
    end = re.search(r"^#{1,3} ", rest, flags=re.M)
    return rest[: end.start()] if end else rest


def _rows(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("| ") and not set(line) <= set("|-: ")]


def test_readme_accuracy_tables_are_the_generated_rows():
    rows = _rows(_section(README, "### Accuracy and its cost"))
    assert len(rows) >= 10  # the knob table and the preset table
    generated = set(ACCURACY.splitlines())
    missing = [row for row in rows if row not in generated]
    assert not missing, f"README rows not in benchmarks/results/accuracy.md (rerun lopoly bench accuracy): {missing}"


def test_generated_preset_table_lists_the_presets_in_the_code():
    documented = {}
    for row in _rows(_section(ACCURACY, "## Presets (pipeline/presets.py)")):
        preset, setting, value = (cell.strip() for cell in row.strip("|").split("|")[:3])
        if setting.startswith("`"):  # a setting's row (not a header or the end-to-end table below)
            documented[(preset, setting.strip("`"))] = value
    in_code = {}
    for name in PRESETS:
        in_code.update({(name, key): str(v) for key, v in PRESETS[name].items()})
        in_code.update({(name, f"scene.{key}"): str(v) for key, v in SCENE_PRESETS[name].items()})
        in_code.update({(name, f"validate.{key}"): str(v) for key, v in VALIDATOR_PRESETS[name].items()})
    assert documented == in_code
