"""The batch runner's parent-side preload (pipeline/batch.py)."""


def test_preload_imports_the_worker_modules_and_loads_the_bake_fill_kernel():
    import sys

    from pipeline import batch, kernels

    assert batch.preload_worker_modules() == []
    assert all(name in sys.modules for name in batch._WORKER_MODULES)
    # the overload the bake's _fill_outside calls (float32 map, bool mask, float64 value) is loaded
    assert any(str(sig[0]).startswith("array(float32, 2d") for sig in kernels.fill_outside.signatures)
