"""Vertex refit (pipeline/simplify/refit.py): decimated vertices moved onto the hi-poly's planes."""
import numpy as np
import pytest

from pipeline.mesh import Mesh
from pipeline.mesh.hygiene import clean_mesh
from pipeline.simplify.decimate import DecimateOptions, count_flipped, forstmann_collapse, hausdorff, _finish
from pipeline.simplify.refit import refit, rim_vertices
from tests.shapes import grid, icosphere


def bumpy_sphere(subdivisions: int = 5) -> Mesh:
    s = icosphere(subdivisions)
    p = s.positions * (1.0 + 0.05 * np.sin(7 * s.positions[:, :1]) * np.cos(5 * s.positions[:, 1:2]))
    return clean_mesh(p, s.faces)[0]


@pytest.fixture(scope="module")
def decimated():
    hi = bumpy_sphere()
    return hi, _finish(forstmann_collapse(hi, 600))


def test_refit_lowers_the_error_and_keeps_the_faces(decimated):
    hi, lo = decimated
    fit = refit(hi, lo)
    assert np.array_equal(fit.faces, lo.faces) and fit.positions.shape == lo.positions.shape
    before, after = hausdorff(hi, lo, 50_000), hausdorff(hi, fit, 50_000)
    # a least-squares fit: the mean error falls; the max of this smooth synthetic surface may move
    # either way a little (on the CAD blade below, and the benchmark's scans, it falls)
    assert after[1] < 0.8 * before[1]
    assert after[0] < 1.15 * before[0]
    assert count_flipped(hi, fit) == 0


def test_refit_does_not_depend_on_units_or_position(decimated):
    hi, lo = decimated
    fit = refit(hi, lo)
    for scale, shift in ((1e-3, 0.0), (1e3, 0.0), (1.0, 1e4)):
        moved = refit(Mesh(hi.positions * scale + shift, hi.faces), Mesh(lo.positions * scale + shift, lo.faces))
        assert np.allclose((moved.positions - shift) / scale, fit.positions, rtol=0, atol=1e-9)


def test_a_flat_stays_exactly_flat_and_open_rims_stay_put():
    hi = grid(40)  # y = 0 everywhere, open rim
    lo = _finish(forstmann_collapse(hi, 200))
    rng = np.random.default_rng(0)
    jitter = rng.normal(size=(lo.n_vertices, 3)) * 1e-4
    jitter[:, 1] = 0.0
    jittered = Mesh(lo.positions + jitter, lo.faces)
    fit = refit(hi, jittered)
    assert np.abs(fit.positions[:, 1]).max() < 1e-15  # on the plane
    rim = rim_vertices(lo.faces, lo.n_vertices)
    assert rim.any() and np.array_equal(fit.positions[rim], jittered.positions[rim])
    # within the plane nothing pins a vertex: the pull keeps it where it was
    assert np.allclose(fit.positions[~rim][:, [0, 2]], jittered.positions[~rim][:, [0, 2]], rtol=0, atol=1e-12)


def test_no_vertex_moves_past_a_quarter_of_its_shortest_edge(decimated):
    from pipeline.simplify.refit import shortest_edges

    hi, lo = decimated
    pushed = Mesh(lo.positions * 1.2, lo.faces)
    fit = refit(hi, pushed)
    step = np.linalg.norm(fit.positions - pushed.positions, axis=1)
    assert (step <= 0.25 * shortest_edges(pushed.positions, pushed.faces) * (1 + 1e-12)).all()
    assert step.max() > 0  # it did move


def test_a_lifted_flat_goes_back_onto_it():
    hi = grid(40)
    lo = _finish(forstmann_collapse(hi, 200))
    rim = rim_vertices(lo.faces, lo.n_vertices)
    lifted = lo.positions.copy()
    lifted[~rim, 1] += 1e-3
    fit = refit(hi, Mesh(lifted, lo.faces))
    # the plane's quadric pins y: only the pull's share (regularisation / (1 + regularisation)) stays
    assert np.abs(fit.positions[~rim, 1]).max() < 1e-3 * 0.011


def test_vertices_pushed_off_a_curved_surface_come_back():
    hi = icosphere(5)
    lo = _finish(forstmann_collapse(hi, 500))
    pushed = Mesh(lo.positions * 1.02, lo.faces)  # every vertex 2 % outside the unit sphere
    back, direct = refit(hi, pushed), refit(hi, lo)
    assert hausdorff(hi, back, 20_000)[1] < 0.3 * hausdorff(hi, pushed, 20_000)[1]
    # the same least-squares point from either start, but for the small pull towards each start
    # (and vertices with a short edge, held to a quarter of it: REFIT_MAX_MOVE)
    gap = np.linalg.norm(back.positions - direct.positions, axis=1)
    assert np.percentile(gap, 90) < 0.05 * 0.02
    assert gap.max() < 0.02


def test_decimation_records_the_refit(decimated):
    from pipeline.simplify.decimate import simplify

    hi, _ = decimated
    on = simplify(hi, DecimateOptions(target_triangles=600), watertight_in=True)
    off = simplify(hi, DecimateOptions(target_triangles=600, refit=False), watertight_in=True)
    assert on.refit and not off.refit
    assert np.array_equal(on.mesh.faces, off.mesh.faces)
    assert on.hausdorff[1] < off.hausdorff[1]


def test_the_cad_blade_gets_closer_on_both_measures():
    from pathlib import Path

    from pipeline.mesh.load import load_mesh
    from pipeline.simplify.decimate import simplify

    hi = load_mesh(Path(__file__).parent / "data" / "blade.off")[0]
    on = simplify(hi, DecimateOptions(target_triangles=5000), watertight_in=True)
    off = simplify(hi, DecimateOptions(target_triangles=5000, refit=False), watertight_in=True)
    h_on, h_off = hausdorff(hi, on.mesh, 100_000), hausdorff(hi, off.mesh, 100_000)
    assert on.refit and h_on[0] < h_off[0] and h_on[1] < h_off[1]
