"""pipeline/compute/numba_start.py: numba's BLAS check without scipy.linalg's package import, in
fresh interpreters (the only place where it does anything)."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path


def _run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_kernels_import_without_scipy_linalg_and_blas_still_works():
    out = _run("""
        import sys
        import numpy as np
        from pipeline.compute import kernels
        import numba
        import numba.np.arraymath as am
        print("scipy.linalg" in sys.modules, "scipy.linalg.cython_blas" in sys.modules, am._HAVE_BLAS)

        @numba.njit
        def dot(a, b):
            return np.dot(a, b)

        print(dot(np.ones(3), np.arange(3.0)))
        import scipy.linalg
        import scipy.linalg.cython_blas as blas
        print(scipy.linalg.solve(2.0 * np.eye(2), np.ones(2)).tolist(), blas.__name__)
    """)
    assert out.splitlines() == ["False False True", "3.0", "[0.5, 0.5] scipy.linalg.cython_blas"]


def test_the_module_loaded_alone_is_the_one_scipy_linalg_gets_later():
    out = _run("""
        import sys
        from pipeline.compute import numba_start
        alone = numba_start._load_alone(numba_start.BLAS_MODULE)
        del sys.modules[numba_start.BLAS_MODULE]
        import scipy.linalg.cython_blas as blas
        print(blas is alone, "scipy.linalg" in sys.modules)
    """)
    assert out == "True True"


def test_nothing_is_done_once_scipy_linalg_is_imported():
    out = _run("""
        import scipy.linalg
        from pipeline.compute import numba_start
        print(numba_start.prepare())
    """)
    assert out == "False"


LEAN_MODULE = """
import numpy as np
from numba import njit, types
from pipeline.compute import numba_start


@numba_start.lean_cache
@njit(cache=True)
def inner(x):
    return x * 2.0


@numba_start.lean_cache
@njit(cache=True)
def scaled(a):
    out = np.empty(a.shape[0])  # the native runtime allocates it
    for i in range(a.shape[0]):
        out[i] = inner(a[i]) + 1.0
    return out


@numba_start.cached_cfunc(types.float64(types.float64))
def halve(x):
    return x / 2.0
"""

LEAN_RUN = """
import ctypes, sys
import numpy as np
import numba.core.base
calls = []
refresh = numba.core.base.BaseContext.refresh
numba.core.base.BaseContext.refresh = lambda self: (calls.append(1), refresh(self))[1]
sys.path.insert(0, sys.argv[1])
import lean_mod
print(type(lean_mod.scaled._cache).__name__, lean_mod.scaled(np.arange(3.0)).tolist(),
      ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_double)(lean_mod.halve.address)(3.0))
print(sum(lean_mod.scaled.stats.cache_hits.values()), len(calls))
if sys.argv[2] == "miss":
    print(lean_mod.scaled(np.arange(2, dtype=np.int32)).tolist(), len(calls) > 0)
"""


def test_lean_cache_loads_without_a_context_refresh_and_a_miss_still_compiles(tmp_path):
    (tmp_path / "lean_mod.py").write_text(LEAN_MODULE)
    (tmp_path / "run.py").write_text(LEAN_RUN)

    def run(then: str = "") -> list[str]:
        out = subprocess.run([sys.executable, str(tmp_path / "run.py"), str(tmp_path), then], capture_output=True,
                             text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        return out.stdout.split("\n")

    first = run()  # compiles and caches
    assert first[0] == "LeanFunctionCache [1.0, 3.0, 5.0] 1.5"
    assert first[1].split()[0] == "0"
    second = run("miss")  # a fresh process: both loaded from the cache, numba's contexts never refreshed
    assert second[0] == first[0]
    assert second[1] == "1 0"
    # a signature the cache lacks compiles (numba's compiler refreshes the contexts itself)
    assert second[2] == "[1.0, 3.0] True"


def test_lean_cache_leaves_numbas_loads_where_their_internals_are_missing(tmp_path):
    (tmp_path / "plain_mod.py").write_text("def twice(x):\n    return 2 * x\n")
    out = _run(f"""
        import sys
        from numba.core.runtime import nrt
        nrt.rtsys.initialize = None  # a numba without the internal the lean loads call
        from numba import njit
        from pipeline.compute import numba_start
        sys.path.insert(0, {str(tmp_path)!r})
        import plain_mod

        d = numba_start.lean_cache(njit(cache=True)(plain_mod.twice))
        print(type(d._cache).__name__, numba_start._lean_cache_class())
    """)
    assert out == "FunctionCache None"


def test_yaml_is_kept_out_of_numbas_import_unless_it_has_a_config_file_to_read(tmp_path):
    code = """
        import sys
        from pipeline.compute import kernels
        import numba.core.config as config
        print("yaml" in sys.modules, config._HAVE_YAML, config.DISABLE_JIT)
        import yaml
        print(yaml.safe_load("a: 1"))
    """
    assert _run(code) == "False False 0\n{'a': 1}"
    (tmp_path / ".numba_config.yaml").write_text("disable_jit: 0\n")
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[0] == "True True 0"
