"""The asset workers' malloc settings (pipeline/compute/allocator.py) make freed arrays' pages come back."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# A stage's temporaries, as a 2048^2 bake makes them: ~200 MB of arrays (each under the mmap
# threshold), written, freed, made again. The page faults of the third round: with glibc's
# defaults the freed top of the heap goes back to the OS (its trim threshold follows the largest
# freed block, ~50 MB here) and every round faults its pages in again; with the workers'
# settings (1 GB kept) the third round reuses the first round's pages. (A persistent thread pool
# made the rasteriser's own arrays a poor probe: after a few runs glibc's dynamic thresholds
# reuse them too.)
PROBE = """
import resource, sys
import numpy as np
from pipeline.compute.allocator import keep_freed_memory
applied = keep_freed_memory() if sys.argv[1] == "tuned" else None
for round in range(3):
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    arrays = [np.ones(25 << 17) for _ in range(8)]  # 8 x 25 MB of float64, every page written
    del arrays
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
print(applied, faults)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_worker_settings_reuse_freed_pages():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = {mode: subprocess.run([sys.executable, "-c", PROBE, mode], env=env, capture_output=True, text=True,
                                check=True).stdout.split() for mode in ("default", "tuned")}
    assert out["tuned"][0] == "True"
    default_faults, tuned_faults = int(out["default"][1]), int(out["tuned"][1])
    # measured on this VM: 4,157 faults with glibc's defaults (part of the pages come as huge
    # pages: numpy asks for them), 0 with the workers' settings, 3,109 with 128 MB kept
    assert default_faults >= 90, out
    assert tuned_faults < default_faults / 10, out
