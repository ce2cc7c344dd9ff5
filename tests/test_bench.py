"""``lopoly bench``: the benchmarks are modules of the package (lopoly/bench/), found without the source tree."""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

from lopoly import bench
from lopoly.cli import EXIT_OK, EXIT_USAGE, main

BLENDER_SIDE = {"blender_bake", "blender_lopoly"}  # import bpy: run by path under a Blender Python


def test_unknown_benchmark_lists_every_bench_module(capsys):
    assert main(["bench", "nosuch"]) == EXIT_USAGE
    files = sorted(p.stem[len("bench_"):] for p in Path(bench.__file__).parent.glob("bench_*.py"))
    assert len(files) >= 10 and bench.bench_names() == files
    assert capsys.readouterr().err == f"error: unknown benchmark 'nosuch' (known: {', '.join(files)})\n"


def test_every_bench_module_imports():
    import pkgutil

    names = [m.name for m in pkgutil.iter_modules(bench.__path__) if m.name not in BLENDER_SIDE]
    assert {"inputs", "quality", "runner", "check_tangents_blender"} <= set(names)
    for name in names:
        importlib.import_module(f"lopoly.bench.{name}")


def test_in_a_checkout_results_go_to_its_benchmarks_folder():
    root = Path(__file__).resolve().parents[1]
    assert bench.ROOT == root and bench.RESULTS == root / "benchmarks" / "results" and bench.RESULTS.is_dir()
    assert (bench.ASSETS_IN / "assets.toml").is_file()
    assert (bench.HERE / "blender_lopoly.py").is_file() and (bench.HERE / "blender_bake.py").is_file()


def test_bench_runs_the_module_as_main_with_its_arguments(capsys, monkeypatch):
    monkeypatch.delitem(sys.modules, "lopoly.bench.bench_embree", raising=False)  # imported above: run it fresh
    mesh = bench.ASSETS_IN / "fandisk.off"
    with pytest.raises(SystemExit) as stop:  # the module's `raise SystemExit(main())`, as under python -m
        main(["bench", "embree", "--mesh", str(mesh), "--rays", "2000", "--queries", "200", "--repeat", "1"])
    assert stop.value.code == EXIT_OK
    out = capsys.readouterr().out
    assert "HiPolyScene build" in out and "rays hit: 1.000" in out
