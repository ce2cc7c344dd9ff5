"""The benchmarks: ``lopoly bench NAME`` runs module ``lopoly.bench.bench_NAME`` as ``__main__``
(the same as ``python -m lopoly.bench.bench_NAME``); each prints its table, some write a report.

Besides the ``bench_*`` modules: ``inputs`` (real-size inputs, made on demand and cached),
``quality`` (error measures shared by both sides), ``runner`` (runs a command as a user would and
measures it), the Blender-side scripts ``blender_bake``, ``blender_lopoly`` and
``check_tangents_blender``, run by path under a Blender Python, and ``check_blender_import`` (a
build's USD and glTF files imported into Blender and compared with the manifest).

Paths: in a checkout (this package inside the repository) the inputs are the checkout's
``assets_in/`` and the reports go to its ``benchmarks/results/``; in an installed package both are
taken relative to the current directory.
"""
from __future__ import annotations

import pkgutil
from pathlib import Path


def _root() -> Path:
    checkout = Path(__file__).resolve().parents[2]
    is_checkout = (checkout / "pyproject.toml").is_file() and (checkout / "benchmarks" / "results").is_dir()
    return checkout if is_checkout else Path.cwd()


ROOT = _root()                             # the checkout, else the current directory
RESULTS = ROOT / "benchmarks" / "results"  # generated reports
ASSETS_IN = ROOT / "assets_in"             # the demo library with its assets.toml
HERE = Path(__file__).resolve().parent     # the Blender-side scripts are run from here by path


def bench_names() -> list[str]:
    """NAME of every ``bench_NAME`` module of this package, sorted."""
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules(__path__) if m.name.startswith("bench_"))
