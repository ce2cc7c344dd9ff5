"""pipeline/compute/arrays.py: the per-column bounds equal numpy's axis-0 reductions exactly."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.compute.arrays import bounds, extent


@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int64, np.uint32])
def test_bounds_are_numpys_axis_0_min_and_max(dtype):
    rng = np.random.default_rng(7)
    p = (rng.standard_normal((1001, 3)) * 1000).astype(dtype) if np.issubdtype(dtype, np.floating) else \
        rng.integers(0, 1 << 30, (1001, 3)).astype(dtype)
    lo, hi = bounds(p)
    assert lo.dtype == p.dtype and hi.dtype == p.dtype
    assert np.array_equal(lo, p.min(axis=0)) and np.array_equal(hi, p.max(axis=0))
    assert np.array_equal(extent(p), np.ptp(p, axis=0))
    strided = p[::3]  # a view with a row stride: the same answer
    assert np.array_equal(bounds(strided)[0], strided.min(axis=0))


def test_bounds_carry_nan_and_refuse_empty_as_numpy_does():
    p = np.array([[0.0, 1.0, 2.0], [np.nan, -1.0, 5.0]])
    lo, hi = bounds(p)
    assert np.isnan(lo[0]) and np.isnan(hi[0]) and lo[1] == -1.0 and hi[2] == 5.0
    with pytest.raises(ValueError):
        bounds(np.empty((0, 3)))


def test_used_rows_and_row_sums_are_uniques_and_add_ats_bit_for_bit():
    from pipeline.compute.arrays import sum_into_rows, used_rows

    rng = np.random.default_rng(11)
    n = 5000
    faces = rng.integers(0, n, (8000, 3))
    assert np.array_equal(np.flatnonzero(used_rows(n, faces)), np.unique(faces))
    values = rng.standard_normal((8000, 3)) * 10.0 ** rng.integers(-8, 8, (8000, 1))  # sums that round
    want = np.zeros((n, 3))
    for k in range(3):
        np.add.at(want, faces[:, k], values)
    assert np.array_equal(sum_into_rows(n, faces.T, np.tile(values, (3, 1))), want)
