"""The asset workers' malloc settings (pipeline/allocator.py) make freed arrays' pages come back."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# The rasteriser of a 1024^2 bake, run again and again: the page faults of one run (median of 3,
# after 2 warm-up runs). With glibc's defaults its per-sample arrays (a few MB each, allocated on
# several threads) come back as fresh pages; with the workers' settings earlier runs' pages are reused.
PROBE = """
import resource, sys
import numpy as np
from pipeline.allocator import keep_freed_memory
from pipeline.texels import rasterize_uv
applied = keep_freed_memory() if sys.argv[1] == "tuned" else None
rng = np.random.default_rng(0)
uv = rng.random((3000, 1, 2)) * 0.98 + rng.random((3000, 3, 2)) * 0.02  # small triangles all over the map
for _ in range(2):  # warm-up: kernels compiled or loaded, first allocations made
    rasterize_uv(uv, 1024, 1, conservative=True)
faults = []
for _ in range(3):
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    s = rasterize_uv(uv, 1024, 1, conservative=True)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
print(applied, sorted(faults)[1], s.count)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_worker_settings_reuse_freed_pages():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = {mode: subprocess.run([sys.executable, "-c", PROBE, mode], env=env, capture_output=True, text=True,
                                check=True).stdout.split() for mode in ("default", "tuned")}
    assert out["tuned"][0] == "True"
    default_faults, tuned_faults = int(out["default"][1]), int(out["tuned"][1])
    assert default_faults > 1000, out  # ~2,000: the arrays' pages faulted in again
    assert tuned_faults < default_faults / 5, out
