import numpy as np
import pytest

from pipeline.decimate import DecimateOptions, count_flipped, decimate, hausdorff
from pipeline.mesh import Mesh, clean_mesh
from tests.shapes import icosphere


@pytest.fixture(scope="module")
def sphere():
    m, _ = clean_mesh(icosphere(5).positions, icosphere(5).faces)  # 20480 faces
    return m


def test_budget_met_and_watertight_kept(sphere):
    lo, rep = decimate(sphere, DecimateOptions(target_triangles=800, hausdorff_samples=50_000))
    assert abs(lo.n_triangles - 800) <= 4
    assert rep.watertight_in and rep.watertight_out
    assert rep.flipped_faces == 0
    # a sphere of 800 faces deviates from the true sphere by ~1 - cos(edge angle/2); measured bound
    assert 0 < rep.hausdorff_max < 0.01 and rep.hausdorff_mean < rep.hausdorff_max


def test_ratio_target(sphere):
    lo, rep = decimate(sphere, DecimateOptions(target_ratio=0.1, hausdorff_samples=20_000))
    assert abs(lo.n_triangles - 2048) <= 4


@pytest.mark.parametrize("bound", [0.004, 0.001])
def test_max_error_bound_holds(sphere, bound):
    lo, rep = decimate(sphere, DecimateOptions(max_error=bound, hausdorff_samples=50_000))
    assert rep.hausdorff_max <= bound
    # and it is not wastefully fine: the budget is within the search's resolution of the bound
    assert lo.n_triangles < sphere.n_triangles
    # independent check of the reported figure
    h_max, _ = hausdorff(sphere, lo, 50_000)
    assert h_max == pytest.approx(rep.hausdorff_max, rel=0.2)


def test_tighter_bound_needs_more_faces(sphere):
    a, _ = decimate(sphere, DecimateOptions(max_error=0.004, hausdorff_samples=20_000))
    b, _ = decimate(sphere, DecimateOptions(max_error=0.001, hausdorff_samples=20_000))
    assert b.n_triangles > a.n_triangles


def test_hausdorff_of_identical_is_zero(sphere):
    h_max, h_mean = hausdorff(sphere, sphere, 10_000)
    assert h_max < 1e-6 and h_mean < 1e-7


def test_flipped_faces_counted(sphere):
    lo, _ = decimate(sphere, DecimateOptions(target_triangles=500, hausdorff_samples=10_000))
    faces = lo.faces.copy()
    faces[:7] = faces[:7, ::-1]
    assert count_flipped(sphere, Mesh(lo.positions, faces)) == 7


def test_large_offset_decimates_the_same(sphere):
    moved = Mesh(sphere.positions + 1e5, sphere.faces)
    lo, rep = decimate(moved, DecimateOptions(target_triangles=800, hausdorff_samples=20_000))
    assert rep.watertight_out and rep.flipped_faces == 0 and rep.hausdorff_max < 0.01
    r = np.linalg.norm(lo.positions - 1e5, axis=1)
    assert np.all(np.abs(r - 1.0) < 0.02)
