"""validator/morphology.py: each function equals the scipy.ndimage call its docstring names, on
random masks of every density and on the shapes where borders matter."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from validator import morphology as M


@st.composite
def masks(draw, min_side=1, max_side=40):
    h = draw(st.integers(min_side, max_side))
    w = draw(st.integers(min_side, max_side))
    density = draw(st.sampled_from([0.0, 0.05, 0.3, 0.5, 0.8, 0.97, 1.0]))
    seed = draw(st.integers(0, 2**32 - 1))
    return np.random.default_rng(seed).random((h, w)) < density


@settings(max_examples=150, deadline=None)
@given(masks(), st.integers(0, 6))
def test_dilate_and_erode_equal_scipy(mask, k):
    if k:
        assert np.array_equal(M.dilate(mask, k), ndimage.binary_dilation(mask, iterations=k))
        assert np.array_equal(M.erode(mask, k), ndimage.binary_erosion(mask, iterations=k, border_value=0))
    else:
        assert np.array_equal(M.dilate(mask, 0), mask) and np.array_equal(M.erode(mask, 0), mask)
    assert np.array_equal(M.dilate(mask, 1, square=True), ndimage.binary_dilation(mask, structure=np.ones((3, 3), bool)))
    assert np.array_equal(M.boundary(mask), mask & ~ndimage.binary_erosion(mask))


@settings(max_examples=150, deadline=None)
@given(masks())
def test_fill_holes_equals_scipy(mask):
    assert np.array_equal(M.fill_holes(mask), ndimage.binary_fill_holes(mask))


@settings(max_examples=150, deadline=None)
@given(masks())
def test_distance_to_equals_scipy_edt(mask):
    if not mask.any():
        assert np.isinf(M.distance_to(mask)).all()
        return
    assert np.allclose(M.distance_to(mask), ndimage.distance_transform_edt(~mask), rtol=0, atol=1e-12)


def test_named_shapes():
    ring = np.zeros((9, 9), bool)
    ring[2:7, 2:7] = True
    ring[4, 4] = False  # a hole: filled
    notch = ring.copy()
    notch[4, 2:5] = False  # the hole opened to the outside through a channel: kept
    assert M.fill_holes(ring).sum() == 25 and not M.fill_holes(notch)[4, 2]
    one = np.zeros((5, 7), bool)
    one[2, 3] = True
    assert M.dilate(one, 2).sum() == 13  # the diamond of radius 2
    d = M.distance_to(one)
    assert d[2, 3] == 0 and d[0, 0] == pytest.approx(np.hypot(2, 3)) and d[4, 6] == pytest.approx(np.hypot(2, 3))
    assert M.erode(np.ones((4, 4), bool), 1).sum() == 4  # the image's edge counts as outside
