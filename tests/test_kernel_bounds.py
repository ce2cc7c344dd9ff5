"""The compiled kernels never index out of range (numba does not check by default).

A child process runs every kernel of a bake (tests/kernel_bounds_run.py) with
NUMBA_BOUNDSCHECK=1 and a fresh cache, so they compile with checks; an out-of-range
index raises IndexError there. This caught the tangent-frame lerp reading an 8th row of
a 7-row table (harmless values, unused, but read past the array).
"""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bake_kernels_stay_in_bounds(tmp_path):
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    run = subprocess.run([sys.executable, str(ROOT / "tests" / "kernel_bounds_run.py")], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-4000:]
    assert run.stdout.strip().endswith("ok")
    assert "misses 0" not in run.stdout.splitlines()[1]  # the small cage's rays miss: the fallback ran
