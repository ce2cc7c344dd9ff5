"""``lopoly bench``: the benchmarks are modules of the package (lopoly/bench/), found without the source tree."""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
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


def test_memory_bench_prints_a_rate_per_gap(capsys, monkeypatch, tmp_path):
    """lopoly bench memory: per idle gap, the write rates of memory idle that long and of pages just freed."""
    monkeypatch.delitem(sys.modules, "lopoly.bench.bench_memory", raising=False)
    report = tmp_path / "memory.md"
    for _ in range(2):
        with pytest.raises(SystemExit) as stop:
            main(["bench", "memory", "--mb", "8", "--gaps", "0,0.1", "--repeat", "2", "--out", str(report)])
        assert stop.value.code == EXIT_OK
    text = report.read_text()
    assert text.count("# `lopoly bench memory`") == 1 and text.count("## ") == 2  # one title, both runs
    lines = capsys.readouterr().out.splitlines()[-5:]  # the second run's table
    assert lines[0].startswith("free page reporting: ")
    rows = [line.split() for line in lines if line.strip().startswith(("0.0s", "0.1s"))]
    assert [r[0] for r in rows] == ["0.0s", "0.1s"]
    for r in rows:
        rates = [float(x) for x in r[1:]]
        assert len(rates) == 6 and all(x > 0 for x in rates)
        assert rates[0] <= rates[1] <= rates[2] and rates[3] <= rates[4] <= rates[5]  # min <= median <= max


def test_blender_import_check_judges_what_blender_made():
    """check_blender_import.judge: a file Blender imported as the build says passes; the bounds turned from Y up to
    Blender's Z up; wrong triangles, a missing UV layer, an unwired normal map and moved bounds are each named."""
    from lopoly.bench.check_blender_import import judge

    good = dict(status=["FINISHED"], triangles=100, triangles_expected=100, uv_layers=1, normal_mapped=True,
                images=[{"name": "n.png", "loaded": True}],
                bbox_ours=[[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]],  # Y up: height 2
                bbox=[[0.0, -3.0, 0.0], [1.0, 0.0, 2.0]])  # Z up: (x, -z, y)
    assert judge(dict(good)) == []
    bad = dict(good, triangles=99, uv_layers=0, normal_mapped=False, bbox=[[0.0, -3.0, 0.0], [1.0, 0.0, 2.1]])
    wrong = judge(bad)
    assert len(wrong) == 4 and "99 triangles" in wrong[0] and "bounds off by" in wrong[3]


def test_decimate_bench_compares_lo_polys_across_scales_and_nudges_by_one_ulp():
    import numpy as np

    from lopoly.bench.bench_decimate import nudged_float32, same_mesh

    p = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    f = np.array([[0, 1, 2]])
    assert same_mesh((100.0 * p, f), 100.0, (p, f)) == "yes, 0"
    moved = 100.0 * p
    moved[1, 0] += 100.0 * 3e-3 * np.sqrt(5.0)  # 0.3 % of the unit mesh's diagonal, at scale 100
    assert same_mesh((moved, f), 100.0, (p, f)) == "yes, 0.3"
    assert same_mesh((p, f[:, ::-1]), 1.0, (p, f)) == "no"
    q = np.random.default_rng(3).normal(size=(50, 3))
    q[:4] = 0.0  # a zero moves to the smallest subnormal either way, never to a NaN
    n = nudged_float32(q)
    x = q.astype(np.float32)
    up, down = n > x, n < x
    assert up.any() and down.any() and (~(up | down)).any() and np.isfinite(n).all() and n.dtype == np.float64
    assert np.array_equal(n[up].astype(np.float32), np.nextafter(x[up], np.float32(np.inf)))
    assert np.array_equal(n[down].astype(np.float32), np.nextafter(x[down], np.float32(-np.inf)))
    assert np.array_equal(nudged_float32(q), nudged_float32(q))


def test_pipeline_results_file_keeps_earlier_runs_after_the_new_one(tmp_path, monkeypatch):
    from lopoly.bench import bench_pipeline

    history = tmp_path / "bench_pipeline.md"
    monkeypatch.setattr(bench_pipeline, "RESULTS", history)
    assert bench_pipeline.with_history("run 2\n", history) == "run 2\n"  # no file yet
    history.write_text("run 1\n")
    assert bench_pipeline.with_history("run 2\n", history) == "run 2\n\nrun 1\n"
    other = tmp_path / "mine.md"
    other.write_text("old\n")
    assert bench_pipeline.with_history("run 2\n", other) == "run 2\n"  # --output: this run alone


def test_pipeline_bench_alternates_blender_runs_with_our_warm_builds(tmp_path, monkeypatch):
    """Cold build first, then Blender run i and our warm build i in turn; the pairs and their
    median ratio come from those neighbours (a drifting machine moves both alike)."""
    from types import SimpleNamespace

    from lopoly.bench import bench_pipeline as bp

    order, walls = [], iter([10.0, 4.0, 5.0, 5.5, 4.5])

    def ours_build(case, config, out, jobs, force):
        order.append("warm" if force else "cold")
        return SimpleNamespace(wall=next(walls))

    def blender_runs(case, bpy_python, repeat, tmp, log):
        for wall in (20.0, 16.0)[:repeat]:
            order.append("blender")
            yield wall

    monkeypatch.setattr(bp, "ours_build", ours_build)
    monkeypatch.setattr(bp, "blender_runs", blender_runs)
    monkeypatch.setattr(bp, "write_config", lambda path, n: path)
    monkeypatch.setattr(bp, "asset_names", lambda out, files: {})
    monkeypatch.setattr(bp, "manifest_stages", lambda out, names: {})
    case = bp.Case("library", tmp_path, [])
    bp.measure_case(case, SimpleNamespace(jobs=None, repeat=3, blender_repeat=2), "python", tmp_path, lambda m: None)
    assert order == ["cold", "blender", "warm", "blender", "warm", "warm"]
    assert case.pairs == [(20.0, 4.0), (16.0, 5.0)]
    assert bp.paired_ratio(case) == pytest.approx((5.0 + 3.2) / 2)
    assert [m.wall for m in case.ours_warm] == [4.0, 5.0, 5.5]


def test_load_bench_writes_every_format_of_one_surface_and_compares_both_readers(tmp_path):
    """bench_load's files (PLY, OFF, OBJ, OBJ with UVs and a seam) all load to one cleaned mesh,
    and its fresh-process measurement gives the same digest with the fast readers and trimesh."""
    from lopoly.bench.bench_load import run_child, write_obj, write_off
    from lopoly.bench.inputs import write_ply
    from pipeline.mesh.load import load_mesh
    from tests.shapes import icosphere

    s = icosphere(3)
    paths = [write_ply(tmp_path / "s.ply", s.positions, s.faces), write_off(tmp_path / "s.off", s.positions, s.faces),
             write_obj(tmp_path / "s.obj", s.positions, s.faces, uvs=False),
             write_obj(tmp_path / "s_uv.obj", s.positions, s.faces, uvs=True)]
    meshes = [load_mesh(p)[0] for p in paths]
    for m in meshes[1:]:
        assert np.allclose(m.positions, meshes[0].positions, atol=1e-6) and np.array_equal(m.faces, meshes[0].faces)
    fast, slow = run_child(paths[3], "fast"), run_child(paths[3], "trimesh")
    assert fast[2] == slow[2] and fast[3] == slow[3] == s.faces.shape[0]
