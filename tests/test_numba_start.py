"""pipeline/compute/numba_start.py: numba's BLAS check without scipy.linalg's package import, in
fresh interpreters (the only place where it does anything)."""
import subprocess
import sys
import textwrap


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
