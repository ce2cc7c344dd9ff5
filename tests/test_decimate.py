from dataclasses import replace

import numpy as np
import pytest

import pipeline.constants as C
from pipeline.mesh import Mesh
from pipeline.mesh.hygiene import clean_mesh
from pipeline.simplify.decimate import DecimateOptions, count_flipped, decimate, hausdorff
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


ASSETS = __import__("pathlib").Path(__file__).resolve().parents[1] / "assets_in"  # CGAL's fandisk and armadillo


BRACKET_BOUND = 4e-4  # the 164k-triangle CAD bracket goes through the meshoptimizer cascade: measured 1.86e-4


def _asset(name):
    from pipeline.mesh.load import load_mesh

    return load_mesh(next(ASSETS.glob(f"{name}.*")))[0]


@pytest.mark.parametrize("name, bound", [("fandisk", 1.5e-4), ("bracket", BRACKET_BOUND)])
def test_decimation_does_not_depend_on_units(name, bound):
    """The same CAD part in other units decimates to the same error (it did not: fandisk at unit
    size lost MeshLab's optimal placement and measured 1.4e-3, 28x its error at 100x)."""
    hi = _asset(name)
    errors = []
    for scale in (0.01, 1.0, 100.0):
        scaled = Mesh(hi.positions * scale, hi.faces)
        lo = decimate(scaled, DecimateOptions(target_triangles=5000, hausdorff_samples=30_000))[1]
        errors.append((lo.hausdorff_max, lo.hausdorff_mean))
    maxes = [e[0] for e in errors]
    assert max(maxes) < bound
    assert max(maxes) / min(maxes) - 1 < 0.01
    assert max(e[1] for e in errors) / min(e[1] for e in errors) - 1 < 0.01


def test_cascade_keeps_a_closed_mesh_closed_and_close(sphere, monkeypatch):
    import pipeline.constants as C
    from pipeline.simplify.decimate import simplify

    monkeypatch.setattr(C, "CASCADE_MIN_FACES", 2000)
    options = DecimateOptions(target_triangles=800, hausdorff_samples=30_000, forstmann_max_faces=0)
    cascaded = simplify(sphere, options, watertight_in=True)
    assert cascaded.cascade is not None and 3000 <= cascaded.cascade <= 3300  # 4 x 800, meshoptimizer's count
    direct = simplify(sphere, DecimateOptions(target_triangles=800, cascade_ratio=0, forstmann_max_faces=0), watertight_in=True)
    assert direct.cascade is None
    assert abs(cascaded.mesh.n_triangles - 800) <= 4
    h_cascade, h_direct = hausdorff(sphere, cascaded.mesh, 30_000), hausdorff(sphere, direct.mesh, 30_000)
    assert h_cascade[0] < 1.25 * h_direct[0] and h_cascade[1] < 1.25 * h_direct[1]
    lo, rep = decimate(sphere, options)
    assert rep.watertight_out and rep.flipped_faces == 0


def cube_grid(n: int = 4, spacing: float = 1.5) -> Mesh:
    """n^3 disjoint closed unit cubes: a budget below 4 faces a cube can only be met by tearing them."""
    from tests.shapes import cube

    parts = [cube(1.0, (spacing * i, spacing * j, spacing * k)) for i in range(n) for j in range(n) for k in range(n)]
    offsets = np.cumsum([0] + [p.positions.shape[0] for p in parts[:-1]])
    m, _ = clean_mesh(np.concatenate([p.positions for p in parts]),
                      np.concatenate([p.faces + o for p, o in zip(parts, offsets)]))
    return m


def test_broken_decimation_is_reported_by_its_own_metrics():
    lo, rep = decimate(cube_grid(), DecimateOptions(target_triangles=100, hausdorff_samples=20_000))
    assert rep.hausdorff_max > 0.05 and any("Hausdorff max" in w for w in rep.warnings())


def test_flipped_lo_poly_is_reported_by_its_own_metrics(sphere):
    """A lo-poly with 5 % of its faces wound backwards (a hand-made lo-poly gone wrong) warns."""
    from pipeline.simplify.decimate import Simplified, measure

    lo, _ = decimate(sphere, DecimateOptions(target_triangles=400, hausdorff_samples=10_000))
    faces = lo.faces.copy()
    faces[::20] = faces[::20, ::-1]
    rep = measure(sphere, Simplified(Mesh(lo.positions, faces), 0, None), True,
                  DecimateOptions(keep_watertight=False, hausdorff_samples=10_000))
    assert rep.flipped_faces == faces[::20].shape[0]
    assert any("face away" in w for w in rep.warnings()) and not any("Hausdorff" in w for w in rep.warnings())


def test_sound_decimation_has_no_warnings(sphere):
    _, rep = decimate(sphere, DecimateOptions(target_triangles=800, hausdorff_samples=20_000))
    assert rep.warnings() == []


def test_sample_faces_are_found_as_an_unsorted_search_finds_them():
    """surface_samples picks each sample's face by a search in ascending key order: the same faces
    as searchsorted over the keys as they come, with runs of zero-area faces (equal cdf entries)
    and keys on the cdf's own values and ends."""
    from pipeline.simplify.decimate import _sorted_search

    rng = np.random.default_rng(1)
    for m in (1, 2, 7, 5000):
        cdf = np.cumsum(rng.random(m) * (rng.random(m) < 0.7))  # about 30 % zero-area faces
        keys = np.concatenate([rng.random(2000) * cdf[-1], cdf[rng.integers(0, m, 50)], [0.0, cdf[-1]]])
        want = np.minimum(np.searchsorted(cdf, keys, side="right"), m - 1)
        assert np.array_equal(_sorted_search(cdf, keys), want)


def test_hausdorff_matches_an_independent_measure(sphere):
    """Embree closest points give the distances pymeshlab measures from the same sample points."""
    import pymeshlab
    from pipeline.simplify.decimate import surface_samples

    lo, _ = decimate(sphere, DecimateOptions(target_triangles=300, hausdorff_samples=5000))
    points = surface_samples(sphere, 20_000)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=lo.positions, face_matrix=lo.faces.astype(np.int32)))
    ref = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, sampleedge=False, sampleface=False,
                                    samplenum=points.shape[0])
    from pipeline.simplify.decimate import closest_hits

    d = closest_hits(lo, points).distance
    assert d.max() == pytest.approx(ref["max"], rel=1e-6)
    assert d.mean() == pytest.approx(ref["mean"], rel=1e-5)


def test_closest_points_are_the_same_on_any_number_of_threads(sphere):
    """The measure's lo-poly scene queries on the reference's threads: every point's answer,
    hence the Hausdorff figures, is exactly the one-thread answer."""
    from pipeline.simplify.decimate import _scene, closest_hits, surface_samples

    lo, _ = decimate(sphere, DecimateOptions(target_triangles=300, hausdorff_samples=5000))
    points = surface_samples(sphere, 30_000)
    one, two = closest_hits(lo, points, threads=1), closest_hits(lo, points, threads=2)
    assert np.array_equal(one.triangle, two.triangle) and np.array_equal(one.distance, two.distance)
    with _scene(sphere, threads=1) as single, _scene(sphere, threads=2) as double:
        assert single.threads == 1 and double.threads == 2
        assert hausdorff(sphere, lo, 30_000, single) == hausdorff(sphere, lo, 30_000, double)


def test_cascade_mends_the_non_manifold_edges_meshoptimizer_leaves(monkeypatch):
    """meshoptimizer leaves a few non-manifold edges in a closed scan (armadillo at 10k faces);
    the cascade mends them (close_manifold) instead of collapsing the whole input."""
    import pipeline.constants as C
    from pipeline.mesh.topology import is_watertight
    from pipeline.simplify.decimate import fast_simplify, simplify

    hi = _asset("armadillo")
    mid = fast_simplify(hi, 10_000)
    assert not is_watertight(mid.positions, mid.faces)
    monkeypatch.setattr(C, "CASCADE_MIN_FACES", 10_000)
    result = simplify(hi, DecimateOptions(target_triangles=2000, forstmann_max_faces=0), watertight_in=True)
    assert result.cascade is not None and abs(result.cascade - mid.n_triangles) <= 8  # mended, not dropped
    assert is_watertight(result.mesh.positions, result.mesh.faces)
    assert hausdorff(hi, result.mesh, 20_000)[0] < 0.01


def test_split_meshoptimizer_pass_is_one_closed_mesh(monkeypatch):
    """Two slabs simplified on two threads with their cut locked join into one mesh: the cascade
    keeps the armadillo closed, outward-facing and close to the input."""
    import pipeline.constants as C
    from pipeline.mesh.topology import is_watertight
    from pipeline.simplify.decimate import signed_volume, simplify, slab_parts

    hi = _asset("armadillo")
    parts = slab_parts(hi, 2)
    assert sorted(np.concatenate(parts).tolist()) == list(range(hi.n_triangles))
    monkeypatch.setattr(C, "CASCADE_MIN_FACES", 20_000)
    monkeypatch.setattr(C, "FAST_SPLIT_MIN_FACES", 10_000)
    result = simplify(hi, DecimateOptions(target_triangles=2000, forstmann_max_faces=0), watertight_in=True)
    assert result.cascade is not None and 19_000 <= result.cascade <= 20_100
    assert is_watertight(result.mesh.positions, result.mesh.faces)
    assert signed_volume(result.mesh) > 0 and signed_volume(hi) > 0
    assert hausdorff(hi, result.mesh, 20_000)[0] < 0.01


def test_forstmann_result_is_kept_when_its_error_is_spread_and_reused_by_measure(sphere):
    from pipeline.simplify.decimate import measure, simplify

    options = DecimateOptions(target_triangles=800, hausdorff_samples=20_000)
    result = simplify(sphere, options, watertight_in=True)
    assert result.method == "forstmann" and result.trials == 1 and result.cascade is None
    assert result.mesh.n_triangles <= 800 and result.flipped == 0
    h_max, h_mean = result.hausdorff
    assert 0 < h_max <= C.FORSTMANN_MAX_OVER_MEAN * h_mean
    assert result.hausdorff == pytest.approx(hausdorff(sphere, result.mesh, 20_000), rel=1e-9)
    rep = measure(sphere, result, True, options)
    assert (rep.hausdorff_max, rep.hausdorff_mean, rep.flipped_faces) == (h_max, h_mean, 0) and rep.watertight_out


def test_concentrated_forstmann_error_runs_the_collapse_and_keeps_the_better(sphere, monkeypatch):
    from pipeline.simplify.decimate import simplify

    options = DecimateOptions(target_triangles=800, hausdorff_samples=20_000)
    # each way, refitted and not: with every measure unsound (below) all four are measured
    alone = [simplify(sphere, replace(options, forstmann_max_faces=f, refit=r), watertight_in=True)
             for f in (options.forstmann_max_faces, 0) for r in (True, False)]
    monkeypatch.setattr(C, "FORSTMANN_MAX_OVER_MEAN", 1.0)  # every max is above its mean: always escalate
    both = simplify(sphere, options, watertight_in=True)
    assert both.trials == 2
    h_max = [hausdorff(sphere, a.mesh, 20_000)[0] for a in alone]
    expected = alone[int(np.argmin(h_max))]  # none warns: the lower max
    assert (both.method, both.refit) == (expected.method, expected.refit)
    assert np.array_equal(both.mesh.faces, expected.mesh.faces) and np.array_equal(both.mesh.positions, expected.mesh.positions)
    assert both.hausdorff[0] == pytest.approx(min(h_max), rel=1e-9)


def test_forstmann_path_does_not_depend_on_units():
    from pipeline.simplify.decimate import simplify

    hi = _asset("armadillo")
    runs = []
    for scale in (0.01, 1.0, 100.0):
        scaled = Mesh(hi.positions * scale, hi.faces)
        r = simplify(scaled, DecimateOptions(target_triangles=5000, hausdorff_samples=30_000), watertight_in=True)
        assert r.method == "forstmann"
        runs.append(r.hausdorff)
    maxima, means = np.array(runs).T
    assert maxima.max() <= 1.05 * maxima.min() and means.max() <= 1.05 * means.min()


def test_forstmann_slabs_weld_into_one_closed_mesh_whatever_the_workers(monkeypatch):
    """Large inputs go through Forstmann's simplifier in slabs with locked cuts: the welded
    intermediate is one closed, outward-facing mesh near the input, the same bit for bit on one
    process or two, and the lo-poly made from it is as close as the one made directly."""
    from pipeline.simplify.decimate import forstmann_collapse, forstmann_slabs, signed_volume
    from pipeline.mesh.topology import is_watertight

    hi = _asset("armadillo")
    one = forstmann_slabs(hi, 12_000, workers=1)
    two = forstmann_slabs(hi, 12_000, workers=2)
    assert np.array_equal(one.positions, two.positions) and np.array_equal(one.faces, two.faces)
    assert 11_000 <= one.n_triangles <= 13_500  # the locked cut keeps a few more
    assert is_watertight(one.positions, one.faces) and signed_volume(one) > 0
    assert hausdorff(hi, one, 20_000)[0] < 0.003
    monkeypatch.setattr(C, "FORSTMANN_SLAB_MIN_FACES", 20_000)
    monkeypatch.setattr(C, "FORSTMANN_SLAB_INTERMEDIATE", 12_000)
    staged = forstmann_collapse(hi, 2000, workers=2)
    monkeypatch.setattr(C, "FORSTMANN_SLAB_MIN_FACES", 10 ** 9)
    direct = forstmann_collapse(hi, 2000)
    assert is_watertight(staged.positions, staged.faces) and staged.n_triangles <= 2000
    h_staged, h_direct = hausdorff(hi, staged, 30_000), hausdorff(hi, direct, 30_000)
    assert h_staged[0] <= 1.3 * h_direct[0] and h_staged[1] <= 1.1 * h_direct[1]


def test_coplanar_fraction_of_a_sample_estimates_the_whole():
    """The face-sampled estimate of a large mesh's coplanar edge fraction stays near the exact one,
    on a scan (few coplanar edges) and on a CAD-like grid of flat faces with a bent half."""
    from pipeline.simplify.decimate import coplanar_edge_fraction
    from tests.shapes import grid

    scan = _asset("armadillo")
    flat = grid(120)
    bent = flat.positions.copy()
    bent[:, 1] = np.where(bent[:, 0] > 0.5, 0.3 * np.sin(9 * bent[:, 0]) * np.cos(7 * bent[:, 2]), 0.0)  # the grid lies in XZ
    cad = Mesh(bent, flat.faces)
    for mesh in (scan, cad):
        exact = coplanar_edge_fraction(mesh, sample_faces=0)
        sampled = coplanar_edge_fraction(mesh, sample_faces=mesh.n_triangles // 4)
        assert abs(sampled - exact) < 0.03, (exact, sampled)
    assert coplanar_edge_fraction(scan, sample_faces=0) < 0.05 < 0.3 < coplanar_edge_fraction(cad, sample_faces=0)
    # a dense smooth surface (neighbours bent by 0.06 degrees, as on a 20M-face sphere) is no CAD
    # flat, and a flat part stored in float32 off the origin still is one
    dense = flat.positions.copy()
    dense[:, [0, 2]] += np.random.default_rng(1).uniform(-0.3, 0.3, (dense.shape[0], 2)) / 120  # no planar quads
    radius = (1.0 / 120) / np.radians(0.06)
    dense[:, 1] = np.sqrt(radius ** 2 - (dense[:, 0] - 0.5) ** 2 - (dense[:, 2] - 0.5) ** 2)
    assert coplanar_edge_fraction(Mesh(dense, flat.faces), sample_faces=0) < 0.5 * C.FORSTMANN_MAX_COPLANAR
    tilted = flat.positions @ np.array([[0.8, 0.6, 0.0], [-0.6, 0.8, 0.0], [0.0, 0.0, 1.0]]) + 10.0
    assert coplanar_edge_fraction(Mesh(tilted.astype(np.float32).astype(np.float64), flat.faces), sample_faces=0) > 0.9


def test_forstmann_slabs_report_the_decimate_stage_progress(monkeypatch):
    """Each slab done is reported as a share of the stage (the last share is the simplification
    of the welded intermediate), in order, whether the slabs run here or in child processes."""
    from pipeline.compute import stage_progress
    from pipeline.simplify.decimate import forstmann_slabs

    monkeypatch.setattr(C, "STAGE_PROGRESS_INTERVAL_S", 0.0)
    hi = _asset("armadillo")
    for workers in (1, 2):
        seen: list[float] = []
        stage_progress.connect(seen.append)
        try:
            forstmann_slabs(hi, 12_000, workers=workers)
        finally:
            stage_progress.connect(None)
        assert seen == [1 / 3, 2 / 3]


def faceted_cylinder(sections: int, subdivisions: int) -> Mesh:
    """A ``sections``-sided prism (every side and cap flat) split ``subdivisions`` times into four, turned off the
    axes: every face lies in one of sections + 2 planes, so a few hundred faces carry the whole shape."""
    import trimesh

    c = trimesh.creation.cylinder(radius=0.2, height=1.0, sections=sections)
    for _ in range(subdivisions):
        c = c.subdivide()
    turn, _ = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))
    return clean_mesh(np.asarray(c.vertices) @ turn.T, np.asarray(c.faces, dtype=np.int64))[0]


@pytest.mark.parametrize("sections, subdivisions, target", [(48, 3, 1000), (32, 4, 2000)])
def test_planar_regions_cost_nothing(sections, subdivisions, target):
    """Decimating a faceted solid to a budget above its facet count moves no surface: the error stays at float
    noise (optimal placement alone slides crease vertices along their creases)."""
    hi = faceted_cylinder(sections, subdivisions)
    lo, rep = decimate(hi, DecimateOptions(target_triangles=target, hausdorff_samples=50_000))
    assert rep.output_triangles <= target and rep.watertight_out
    assert rep.hausdorff_max < 5e-9


def test_cad_blade_decimates_near_losslessly_in_any_units():
    """The CGAL turbine blade (tests/data) at 16k -> 5000 faces, as written (6-digit decimals) and in float32 as
    the benchmark's binary PLY gives it to both tools: Blender's collapse is exact there to float precision (3e-8
    of the diagonal), as the collapse that keeps vertices in place is when it follows the error alone."""
    from pathlib import Path

    from pipeline.mesh.load import load_mesh

    hi = load_mesh(Path(__file__).parent / "data" / "blade.off")[0]
    maxes, steps = [], []
    for scale, dtype in ((1.0, np.float64), (0.01, np.float32), (100.0, np.float32)):
        scaled = Mesh((hi.positions * scale).astype(dtype).astype(np.float64), hi.faces)
        rep = decimate(scaled, DecimateOptions(target_triangles=5000, hausdorff_samples=100_000))[1]
        assert rep.output_triangles <= 5000
        maxes.append(rep.hausdorff_max)
        # one float32 step at the largest coordinate, as a fraction of the diagonal: the rounding
        # of the float32 inputs themselves
        steps.append(float(np.spacing(np.float32(np.abs(scaled.positions).max()))) / scaled.bbox_diagonal())
    assert max(maxes) < 2e-7
    # the same within 5 %, or apart by less than the inputs' own float32 rounding (where the
    # refitted vertices land on the flats to float precision, the rest is that rounding)
    assert max(maxes) - min(maxes) < max(0.05 * min(maxes), min(steps))


def test_fandisk_is_as_close_as_blender_at_the_same_budget():
    """fandisk (CAD: flats, creases and smooth patches) to 5000 faces: Blender 5's Decimate (collapse) measures
    3.52e-5 / 2.21e-6 of the diagonal (max / mean, this metric, 300k samples each way): ours at most its max."""
    hi = _asset("fandisk")
    rep = decimate(hi, DecimateOptions(target_triangles=5000, hausdorff_samples=300_000))[1]
    assert rep.output_triangles <= 5000
    assert rep.hausdorff_max <= 3.52e-5


def test_collapses_challenging_a_sound_forstmann_result_start_from_a_coarse_intermediate(monkeypatch):
    """fandisk (planar: MeshLab's two collapses are measured beside Forstmann's result) to 2000 faces:
    Forstmann's result is sound, so the collapses start from a meshoptimizer intermediate of
    cascade_ratio x the budget (cascade_size, with its 100k floor, gives none for 13k faces), and
    Forstmann's still wins, as it does against collapses of the whole input."""
    from pipeline.simplify import decimate as D

    hi = _asset("fandisk")
    target = 2000
    assert D.coplanar_edge_fraction(hi) >= C.FORSTMANN_MAX_COPLANAR
    options = DecimateOptions(target_triangles=target)
    assert D.challenger_size(hi.n_triangles, target, options) == 4 * target
    assert D.challenger_size(4 * target, target, options) is None and D.cascade_size(hi.n_triangles, target, options) is None
    asked = []
    real = D.fast_simplify
    monkeypatch.setattr(D, "fast_simplify", lambda mesh, faces: asked.append(faces) or real(mesh, faces))
    s = D.simplify(hi, options, True)
    assert asked == [4 * target]
    assert s.method == "forstmann" and s.trials == 3 and s.flipped == 0 and s.mesh.n_triangles <= target
    whole = D.simplify(hi, DecimateOptions(target_triangles=target, cascade_ratio=0), True)  # no intermediate at all
    assert whole.method == "forstmann" and whole.hausdorff == s.hausdorff


def test_max_error_search_collapses_its_own_intermediate_when_meshoptimizers_opens_the_mesh(sphere, monkeypatch):
    """Max-error mode on an input above MAX_ERROR_CASCADE_FACES: when the meshoptimizer intermediate
    cannot be kept closed, the search's trials start from one quadric collapse to that size (not from
    the whole input each time), and the result still meets the bound and stays closed."""
    from pipeline.simplify import decimate as D

    monkeypatch.setattr(C, "MAX_ERROR_CASCADE_FACES", 4000)
    real = D.fast_simplify
    monkeypatch.setattr(D, "fast_simplify", lambda mesh, faces: (lambda m: Mesh(m.positions, m.faces[1:]))(real(mesh, faces)))
    monkeypatch.setattr(D, "close_manifold", lambda mesh: mesh)  # the open intermediate stays open
    sources = []
    collapse = D.quadric_collapse
    monkeypatch.setattr(D, "quadric_collapse", lambda source, *a, **k: sources.append(source.n_triangles) or collapse(source, *a, **k))
    s = D.simplify(sphere, DecimateOptions(max_error=0.004, hausdorff_samples=30_000), True)
    size = sphere.n_triangles // 4
    assert sources[0] == sphere.n_triangles and all(n <= size for n in sources[1:]) and len(sources) >= 2
    assert s.cascade is not None and s.cascade <= size
    assert s.hausdorff[0] <= 0.004 and D.is_watertight(s.mesh.positions, s.mesh.faces)
