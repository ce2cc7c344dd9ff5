"""Batch scaling: --jobs 2 against --jobs 1 on the demo set, the no-op rebuild, and peak memory of a 2M-triangle build.

Run: .venv/bin/lopoly bench scale [--skip-big] [--skip-jobs]

Each figure comes from real `lopoly build` runs in subprocesses in this run;
peak RSS is the largest resident set of any process of the build (the batch,
its asset worker, and the worker's query subprocesses), from getrusage.
"""
from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lopoly.bench import ASSETS_IN, ROOT

LOPOLY = [sys.executable, "-m", "lopoly.cli"]


def timed_build(args: list[str]) -> tuple[float, float]:
    """(seconds, peak RSS in GB of the build's processes) for one `lopoly build` in a child."""
    code = (
        "import resource, subprocess, sys, time\n"
        "t = time.perf_counter()\n"
        f"r = subprocess.run({LOPOLY + args!r})\n"
        "dt = time.perf_counter() - t\n"
        "rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1e6\n"
        "print(f'RESULT {dt} {rss} {r.returncode}')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    line = [l for l in out.stdout.splitlines() if l.startswith("RESULT")]
    if not line:
        raise SystemExit(out.stderr[-2000:])
    _, dt, rss, rc = line[0].split()
    if rc != "0":
        raise SystemExit(f"build failed ({rc}): {out.stderr[-2000:]}")
    return float(dt), float(rss)


def make_big_input(path: Path, min_triangles: int) -> int:
    """Loop-subdivide the brick wall until it has at least min_triangles; write binary PLY."""
    import numpy as np
    import pymeshlab
    import trimesh

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(ASSETS_IN / "brick_wall.ply"))
    while ms.current_mesh().face_number() < min_triangles:
        ms.meshing_surface_subdivision_loop(iterations=1, threshold=pymeshlab.PercentageValue(0.0))
    m = ms.current_mesh()
    trimesh.Trimesh(np.asarray(m.vertex_matrix()), np.asarray(m.face_matrix()), process=False).export(path)
    return m.face_number()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-big", action="store_true")
    ap.add_argument("--skip-jobs", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.skip_jobs:
            base = ["build", "assets_in", "--config", "assets_in/assets.toml", "-q", "--force"]
            t1, _ = timed_build(base + ["-o", str(tmp / "j1"), "--jobs", "1"])
            t2, _ = timed_build(base + ["-o", str(tmp / "j2"), "--jobs", "2"])
            t_noop, _ = timed_build(["build", "assets_in", "--config", "assets_in/assets.toml", "-q", "-o", str(tmp / "j2")])
            rows += [("demo set, --jobs 1", f"{t1:.1f} s"), ("demo set, --jobs 2", f"{t2:.1f} s"),
                     ("speed-up jobs 2 / jobs 1", f"{t1 / t2:.2f}x"), ("no-op rebuild (6 assets)", f"{t_noop:.2f} s")]
        if not args.skip_big:
            big = tmp / "big_in"
            big.mkdir()
            n = make_big_input(big / "big_wall.ply", 2_000_000)
            (big / "assets.toml").write_text(
                "[defaults]\ntarget_triangles = 5000\nmap_resolution = 2048\n"
                "maps = ['normal_tangent', 'normal_object', 'height']\neffects = ['normal_map', 'parallax']\n")
            t, rss = timed_build(["build", str(big), "-o", str(tmp / "big_out"), "-q", "--jobs", "1"])
            rows += [(f"{n} triangles at 2048^2: time", f"{t:.1f} s"), (f"{n} triangles at 2048^2: peak RSS", f"{rss:.2f} GB")]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")


if __name__ == "__main__":
    main()
