"""The command-line entry points load OpenBLAS with one thread (pipeline.one_blas_thread)."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Imports the module named in argv[1] (or nothing), then numpy, and prints OPENBLAS_NUM_THREADS and
# the thread count numpy's own OpenBLAS reports (-1 when this numpy has no such library).
PROBE = """
import ctypes, glob, importlib, os, sys
if sys.argv[1] != "-":
    importlib.import_module(sys.argv[1])
import numpy
libs = glob.glob(os.path.join(os.path.dirname(numpy.__file__) + ".libs", "libscipy_openblas64_*.so"))
count = -1
if libs:
    lib = ctypes.CDLL(libs[0])  # the copy numpy loaded: same handle
    get = getattr(lib, "scipy_openblas_get_num_threads64_", None)
    count = get() if get is not None else -1
print(os.environ.get("OPENBLAS_NUM_THREADS", "unset"), count)
"""


def _probe(module: str, **env_extra) -> tuple[str, int]:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    env.update(PYTHONPATH=str(ROOT), **env_extra)
    out = subprocess.run([sys.executable, "-c", PROBE, module], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    return out[0], int(out[1])


@pytest.mark.parametrize("module", ["lopoly.cli", "pipeline.run.worker"])
def test_entry_points_ask_openblas_for_one_thread(module):
    variable, threads = _probe(module)
    assert variable == "1"
    assert threads in (1, -1)  # -1: a numpy without its bundled OpenBLAS (the variable is then all there is)
    if threads == -1:
        return
    # without the entry point numpy's OpenBLAS takes a thread per usable core: the probe tells them apart
    variable, default = _probe("-")
    assert variable == "unset"
    if len(os.sched_getaffinity(0)) > 1:
        assert default > 1


def test_a_users_own_setting_is_kept():
    variable, threads = _probe("lopoly.cli", OPENBLAS_NUM_THREADS="2")
    assert variable == "2" and threads in (2, -1)
