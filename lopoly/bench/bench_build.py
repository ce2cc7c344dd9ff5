"""Per-stage time of the largest demo asset, and the decimation stage against a bare pymeshlab call.

Run: .venv/bin/lopoly bench build   (or .venv/bin/python -m lopoly.bench.bench_build [--asset NAME])

The bare call and our stage run on the same clean mesh in the same process,
alternating, three times each; the ratio of medians is printed (machines are noisy).
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from lopoly.bench import ASSETS_IN
from pipeline.config import discover_jobs, load_config
from pipeline.mesh.load import load_mesh
from pipeline.run.build import run_asset
from pipeline.simplify.decimate import DecimateOptions, simplify


def bare_pymeshlab(positions: np.ndarray, faces: np.ndarray, target: int) -> int:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=positions, face_matrix=faces.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=target, qualitythr=0.3, preserveboundary=True, boundaryweight=1.0, preservenormal=True,
        preservetopology=True, optimalplacement=True, planarquadric=True, autoclean=True)
    return ms.current_mesh().face_number()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--input", default=str(ASSETS_IN))
    ap.add_argument("--asset", help="asset name (default: the largest input)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    config = load_config(Path(args.input) / "assets.toml")
    jobs = {j.name: j for j in discover_jobs(Path(args.input), config)}
    name = args.asset or max(jobs, key=lambda n: jobs[n].input_path.stat().st_size)
    job = jobs[name]
    with tempfile.TemporaryDirectory() as tmp:
        entry = run_asset(job, Path(tmp))
    if entry["status"] != "ok":
        raise SystemExit(entry["error"]["message"])
    print(f"asset {name}: {entry['triangles']['input']} -> {entry['triangles']['output']} triangles")
    print(f"{'stage':<18}{'seconds':>10}")
    for stage, t in entry["timings"].items():
        print(f"{stage:<18}{t:>10.3f}")
    print(f"{'total':<18}{sum(entry['timings'].values()):>10.3f}")

    hi, _ = load_mesh(job.input_path, job.settings.up_axis)
    s = job.settings
    options = DecimateOptions(s.target_triangles, s.target_ratio, s.max_error)
    if options.max_error is not None:
        target = entry["triangles"]["output"]
        options = DecimateOptions(target_triangles=target)
        print(f"(max-error asset: comparing one collapse to the found budget {target})")
    ours, bare = [], []
    for _ in range(args.repeats):
        t = time.perf_counter()
        bare_pymeshlab(hi.positions, hi.faces, options.target_triangles or entry["triangles"]["output"])
        bare.append(time.perf_counter() - t)
        t = time.perf_counter()
        simplify(hi, options)
        ours.append(time.perf_counter() - t)
    ratio = statistics.median(ours) / statistics.median(bare)
    print(f"\ndecimate stage (median of {args.repeats}): {statistics.median(ours):.3f} s; "
          f"bare pymeshlab: {statistics.median(bare):.3f} s; ratio {ratio:.3f} (overhead {100 * (ratio - 1):+.1f} %)")
    metrics = entry["timings"].get("decimate_metrics", 0.0)
    print(f"decimate + decimate_metrics (Hausdorff both ways, flips, watertight): "
          f"{entry['timings']['decimate'] + metrics:.3f} s")


if __name__ == "__main__":
    main()
