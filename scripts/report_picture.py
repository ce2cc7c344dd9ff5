"""Make the README's picture of a validation report: for a few assets of OUT/report/, the
reference render, the candidate render and the FLIP error map of one view, with each asset's
verdict.

    .venv/bin/python scripts/report_picture.py OUT/report docs/validation_report.png [asset ...]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PANELS = (("reference", "reference (hi-poly)"), ("candidate", "candidate (lo-poly + maps)"), ("flip", "FLIP error"))


def main(argv: list[str]) -> int:
    report, target, *assets = argv
    report = Path(report)
    summary = json.loads((report / "report.json").read_text())["assets"]
    assets = assets or sorted(summary)[:2]
    fig, axes = plt.subplots(len(assets), len(PANELS), figsize=(3.2 * len(PANELS), 3.3 * len(assets)), squeeze=False)
    for row, name in zip(axes, assets):
        entry = summary[name]
        view = sorted(p.name[: -len("_reference.png")] for p in (report / name).glob("*_reference.png"))[0]
        for ax, (kind, title) in zip(row, PANELS):
            ax.imshow(plt.imread(report / name / f"{view}_{kind}.png"))
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(title, fontsize=9)
        failed = sum(bool(f["failed"]) for f in entry["findings"])
        row[0].set_ylabel(f"{name} ({view}): {entry['verdict']}, {failed} of {len(entry['findings'])} checks failed",
                          fontsize=9)
    fig.tight_layout()
    fig.savefig(target, dpi=80)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
