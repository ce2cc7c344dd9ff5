"""Start-up and cold start of `lopoly build`: time to first stage, and the first build after the
warm-up (pipeline/run/warmup.py) against a second one.

Run: .venv/bin/lopoly bench startup [--asset NAME] [--rounds N] [--cold]

Every build is a fresh `python -m lopoly.cli build INPUT --only NAME --force -q` process with
LOPOLY_EVENT_LOG set; "to first stage" is the since_launch of its first stage event.
With --cold, numba's caches go to a new empty NUMBA_CACHE_DIR: the warm-up is timed, then the
first and the following builds, and the compiled kernels the first build still had to add
(new cache index entries) are counted.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lopoly.bench import ASSETS_IN, ROOT


def build_once(input_dir: Path, asset: str, out: Path, env: dict) -> dict:
    log = out.with_suffix(".events.jsonl")
    log.unlink(missing_ok=True)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "lopoly.cli", "build", str(input_dir), "-o", str(out),
                        "--only", asset, "--force", "-q"], cwd=ROOT, env={**env, "LOPOLY_EVENT_LOG": str(log)},
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"build failed:\n{r.stderr[-3000:]}")
    events = [json.loads(line) for line in log.read_text().splitlines()]
    first = next(e["since_launch"] for e in events if e["event"] == "stage")
    return {"wall": wall, "to_first_stage": first}


def cache_entries(cache_dir: Path) -> int:
    return sum(1 for _ in cache_dir.rglob("*.nbc"))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--input", type=Path, default=ASSETS_IN)
    ap.add_argument("--asset", default="fandisk")
    ap.add_argument("--rounds", type=int, default=3, help="builds after the first")
    ap.add_argument("--cold", action="store_true", help="start from an empty NUMBA_CACHE_DIR and time the warm-up")
    args = ap.parse_args(argv)
    env = dict(os.environ)
    with tempfile.TemporaryDirectory(prefix="lopoly-bench-startup-") as tmp:
        tmp = Path(tmp)
        if args.cold:
            cache = tmp / "numba_cache"
            env["NUMBA_CACHE_DIR"] = str(cache)
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "pipeline.run.warmup"], cwd=ROOT, env=env, check=True)
            print(f"warm-up: {time.perf_counter() - t0:.1f} s, {cache_entries(cache)} compiled kernels cached")
            before = cache_entries(cache)
        runs = [build_once(args.input, args.asset, tmp / f"out{i}", env) for i in range(args.rounds + 1)]
        if args.cold:
            print(f"kernels the builds compiled after the warm-up: {cache_entries(cache) - before}")
        first, rest = runs[0], runs[1:]
        print(f"{args.asset}: first build {first['wall']:.2f} s (to first stage {first['to_first_stage']:.2f} s)")
        walls = [r["wall"] for r in rest]
        ttfs = [r["to_first_stage"] for r in rest]
        print(f"{args.asset}: next {len(rest)} builds {min(walls):.2f}-{max(walls):.2f} s, median "
              f"{statistics.median(walls):.2f} s; to first stage {min(ttfs):.2f}-{max(ttfs):.2f} s, median "
              f"{statistics.median(ttfs):.2f} s")
        print(f"first / median of the next: {first['wall'] / statistics.median(walls):.2f}")


if __name__ == "__main__":
    main()
