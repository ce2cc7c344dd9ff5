import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from pipeline.bake import texels as T
from pipeline.bake.texels import coverage_mask, interpolate, rasterize_uv, sample_offsets, sample_uv, uv_to_image
from pipeline.errors import BakeError

LOWER_LEFT = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])  # covers u + v < 1
UPPER_RIGHT = np.array([[[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
QUAD = np.concatenate([LOWER_LEFT, UPPER_RIGHT])


def keys(s):
    """One integer per (pixel, sample_index)."""
    return (s.pixel[:, 0].astype(np.int64) * s.resolution + s.pixel[:, 1]) * s.samples_per_texel + s.sample_index


def test_half_square_triangle_at_4x4_covers_exactly_6_texels():
    # Texel centres (i+.5)/4: 6 lie strictly below the diagonal u + v = 1, 4 lie on it.
    # The diagonal is a right edge of the lower-left triangle (not owned), so 6 exactly.
    s = rasterize_uv(LOWER_LEFT, 4)
    assert s.count == 6
    expected = np.array([[0, 0, 0, 0], [1, 0, 0, 0], [1, 1, 0, 0], [1, 1, 1, 0]], dtype=bool)
    assert (coverage_mask(s) == expected).all()
    # ... and the other half owns the diagonal: 10
    assert rasterize_uv(UPPER_RIGHT, 4).count == 10


def test_row_zero_is_top_of_image():
    # A small triangle around uv (0.125, 0.875) (upper-left of the UV square) -> texel (row 0, col 0).
    tri = np.array([[[0.05, 0.8], [0.24, 0.8], [0.05, 0.99]]])
    s = rasterize_uv(tri, 4)
    assert s.pixel.tolist() == [[0, 0]]
    # v near 0 -> bottom row
    s = rasterize_uv(tri - [0.0, 0.75], 4)
    assert s.pixel.tolist() == [[3, 0]]
    assert np.allclose(uv_to_image(np.array([0.25, 0.75]), 4), [1.0, 1.0])
    assert np.allclose(uv_to_image(np.array([0.0, 1.0]), 8), [0.0, 0.0])


@pytest.mark.parametrize("spp", [1, 4, 16])
@pytest.mark.parametrize("flip", [False, True])
def test_two_triangle_quad_assigns_every_sample_exactly_once(spp, flip):
    quad = QUAD[:, ::-1] if flip else QUAD  # clockwise in uv (mirrored chart) works the same
    for res in (1, 3, 4, 5, 16):
        s = rasterize_uv(quad, res, spp)
        assert s.count == res * res * spp
        assert np.unique(keys(s)).size == s.count
        assert coverage_mask(s).all()


def test_spp4_gives_4_samples_per_interior_texel_on_a_fixed_grid():
    s = rasterize_uv(QUAD, 8, 4)
    counts = np.bincount(s.pixel[:, 0] * 8 + s.pixel[:, 1], minlength=64)
    assert (counts == 4).all()
    assert sorted(set(s.sample_index.tolist())) == [0, 1, 2, 3]
    assert np.allclose(sample_offsets(4), [[0.25, 0.25], [0.25, 0.75], [0.75, 0.25], [0.75, 0.75]])
    assert np.allclose(sample_offsets(16).mean(axis=0), [0.5, 0.5])
    # the first sample of a texel is its upper-left sub-cell: smaller u, larger v than the centre
    uv = sample_uv(s)
    first = s.sample_index == 0
    centre = (s.pixel[first][:, ::-1] + 0.5) / 8
    assert np.all(uv[first, 0] < centre[:, 0]) and np.all(uv[first, 1] > 1 - centre[:, 1])


@pytest.mark.parametrize("spp", [1, 4])
def test_barycentrics_reproduce_the_sample_position(spp):
    rng = np.random.default_rng(3)
    tri = rng.random((40, 3, 2))
    s = rasterize_uv(tri, 32, spp)
    assert s.count > 0
    assert np.allclose(interpolate(tri, s), sample_uv(s), atol=1e-12)
    assert (s.bary >= 0).all() and np.allclose(s.bary.sum(axis=1), 1.0)


def _vertex_grid_mesh(n, res, rng, offset=0.5):
    """n x n quads whose corners sit on texel centres (offset .5) -> samples on edges and corners."""
    xs = (np.arange(n + 1) * (res // n) + offset) / res
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    uv = np.stack([X.ravel(), Y.ravel()], axis=1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    diag = rng.random(a.size) < 0.5  # mixed diagonals
    t1 = np.where(diag[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(diag[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    faces = np.concatenate([t1, t2])
    flip = rng.random(faces.shape[0]) < 0.5  # random winding
    faces[flip] = faces[flip][:, ::-1]
    return uv[faces]


@pytest.mark.parametrize("spp", [1, 4])
def test_samples_on_shared_edges_and_vertices_belong_to_exactly_one_triangle(spp):
    rng = np.random.default_rng(0)
    res, n = 32, 8
    tri = _vertex_grid_mesh(n, res, rng)
    s = rasterize_uv(tri, res, spp)
    k = keys(s)
    assert np.unique(k).size == k.size  # nobody owned twice
    # every sample strictly inside the union (the square spanned by the corner grid) is owned once
    lo, hi = 0.5 / res, (n * (res // n) + 0.5) / res
    nside = res * int(np.sqrt(spp))
    g = (np.arange(nside) + 0.5) / nside
    inside_u = (g > lo) & (g < hi)
    inside_v = (1 - g > lo) & (1 - g < hi)
    expected = int(inside_u.sum() * inside_v.sum())
    uv = sample_uv(s)
    strict = (uv[:, 0] > lo) & (uv[:, 0] < hi) & (uv[:, 1] > lo) & (uv[:, 1] < hi)
    assert strict.sum() == expected


def test_random_layout_agrees_with_brute_force_and_each_sample_is_unique():
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(7)
    pts = rng.random((300, 2))
    d = Delaunay(pts)
    tri = pts[d.simplices]
    res = 64
    s = rasterize_uv(tri, res)
    assert np.unique(keys(s)).size == s.count
    # brute force: every texel centre against every triangle, with a margin away from edges
    g = (np.arange(res) + 0.5) / res
    U, V = np.meshgrid(g, 1 - g)  # rows top to bottom
    P = np.stack([U.ravel(), V.ravel()], axis=1)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]

    def edge(p0, p1):
        return (p1[:, 0] - p0[:, 0])[None] * (P[:, 1:2] - p0[None, :, 1]) - (p1[:, 1] - p0[:, 1])[None] * (P[:, 0:1] - p0[None, :, 0])

    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    E = np.stack([edge(b, c), edge(c, a), edge(a, b)], axis=2) * np.sign(area)[None, :, None]
    strict_in = (E > 1e-9).all(axis=2)  # (texels, triangles)
    owner = np.full(res * res, -1)
    owner[s.pixel[:, 0] * res + s.pixel[:, 1]] = s.triangle
    texel, t_id = np.nonzero(strict_in)
    assert (owner[texel] == t_id).all()
    outside_all = (E.min(axis=2) < -1e-9).all(axis=1)
    assert (owner[outside_all] == -1).all()


def test_threads_do_not_change_the_result():
    rng = np.random.default_rng(1)
    tri = rng.random((200, 3, 2))
    for spp in (1, 4):
        one = rasterize_uv(tri, 64, spp, conservative=True, threads=1)
        for threads in (2, 3):
            many = rasterize_uv(tri, 64, spp, conservative=True, threads=threads)
            for a, b in ((one.pixel, many.pixel), (one.triangle, many.triangle), (one.bary, many.bary),
                         (one.sample_index, many.sample_index), (one.snapped, many.snapped)):
                assert np.array_equal(a, b)


def test_nearly_horizontal_edges_take_the_exact_path():
    # An edge with slope 1e-14 makes the span window ill-conditioned; the result must still
    # match the sample-by-sample test: compare with the same triangles slightly rotated away.
    res = 16
    y = 0.5 + 0.5 / res  # through a row of texel centres
    tri = np.array([[[0.01, y], [0.99, y + 1e-14], [0.5, 0.95]], [[0.01, y], [0.5, 0.05], [0.99, y + 1e-14]]])
    s = rasterize_uv(tri, res)
    assert np.unique(keys(s)).size == s.count
    # the row of centres on the shared edge is owned by exactly one of the two
    row = int(np.floor((1 - y) * res))
    on_row = s.pixel[:, 0] == row
    cols = np.sort(s.pixel[on_row, 1])
    assert np.array_equal(cols, np.unique(cols))
    assert set(range(1, res - 1)) <= set(cols.tolist())


def test_degenerate_triangles_cover_nothing_and_make_no_nan():
    tri = np.array([
        [[0.2, 0.2], [0.2, 0.2], [0.2, 0.2]],  # a point
        [[0.0, 0.0], [0.5, 0.5], [1.0, 1.0]],  # collinear
        [[np.nan, 0.0], [1.0, 0.0], [0.0, 1.0]],  # NaN
        [[0.0, 0.0], [np.inf, 0.0], [0.0, 1.0]],  # Inf
    ])
    s = rasterize_uv(tri, 8, 4)
    assert s.count == 0
    c = rasterize_uv(tri, 8, 4, conservative=True)
    assert np.isfinite(c.bary).all()
    assert set(c.triangle.tolist()) <= {1}  # only the finite segment can touch texels


def test_conservative_fills_the_border_texels_with_clamped_barycentrics():
    s = rasterize_uv(LOWER_LEFT, 4, conservative=True)
    # the 4 diagonal texels (centres on the hypotenuse) are touched but not owned
    assert s.count == 10 and s.snapped.sum() == 4
    assert coverage_mask(s).sum() == 10
    snapped = s.bary[s.snapped]
    assert np.allclose(snapped[:, 0], 0.0)  # on the edge opposite corner 0
    assert np.allclose(snapped.sum(axis=1), 1.0) and (snapped >= 0).all()
    # texels beyond the diagonal that only meet the triangle at a corner are not touched
    assert not coverage_mask(s)[0, 1]


@pytest.mark.parametrize("spp", [1, 4])
def test_conservative_gives_a_sliver_smaller_than_a_texel_its_texel(spp):
    # No sample inside, but the triangle lies in texel (row 1, col 2) of a 4x4 map.
    tri = np.array([[[0.52, 0.52], [0.56, 0.53], [0.53, 0.56]]])
    assert rasterize_uv(tri, 4, spp).count == 0
    s = rasterize_uv(tri, 4, spp, conservative=True)
    assert s.count == spp
    assert (s.pixel == [1, 2]).all()
    pos = interpolate(tri, s)  # snapped positions lie on the triangle
    a, b, c = tri[0]
    assert (pos[:, 0] >= a[0] - 1e-12).all() and (pos[:, 0] <= b[0] + 1e-12).all()


def test_conservative_picks_the_nearest_touching_triangle():
    # Two charts separated by a gap inside one texel row: each border texel goes to the closer one.
    left = np.array([[[0.0, 0.0], [0.40, 0.0], [0.0, 1.0]], [[0.40, 0.0], [0.40, 1.0], [0.0, 1.0]]])
    right = left + [0.47, 0.0]  # texel 3 of 8 spans u in [0.375, 0.5): both touch it
    tri = np.concatenate([left, right])
    s = rasterize_uv(tri, 8, conservative=True)
    sn = s.snapped
    col3 = sn & (s.pixel[:, 1] == 3)
    assert col3.sum() == 8
    # centre u = 0.4375: 0.0375 from the left chart, 0.0325 from the right one
    assert set(s.triangle[col3].tolist()) <= {2, 3}
    assert np.unique(keys(s)).size == s.count


def test_interpolate_shapes_and_errors():
    s = rasterize_uv(QUAD, 2)
    vals = np.arange(2 * 3 * 4, dtype=float).reshape(2, 3, 4)
    assert interpolate(vals, s).shape == (4, 4)
    assert interpolate(vals[..., 0], s).shape == (4,)
    with pytest.raises(BakeError):
        interpolate(np.zeros((2, 4)), s)
    with pytest.raises(BakeError):
        rasterize_uv(QUAD, 4, samples_per_texel=3)
    with pytest.raises(BakeError):
        rasterize_uv(np.zeros((2, 3)), 4)


finite_or_not = st.one_of(
    st.floats(-0.5, 1.5, allow_nan=False),
    st.sampled_from([0.0, 0.25, 0.5, 1.0, np.nan, np.inf, -np.inf, 1e-300, 1e300]),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.lists(st.tuples(finite_or_not, finite_or_not), min_size=3, max_size=3), min_size=1, max_size=6),
    st.sampled_from([1, 4, 16]),
    st.booleans(),
)
def test_any_input_gives_finite_convex_barycentrics_in_range(tris, spp, conservative):
    uv = np.array(tris, dtype=np.float64)
    # make some triangles degenerate on purpose
    uv[::2, 2] = uv[::2, 1]
    s = rasterize_uv(uv, 8, spp, conservative=conservative)
    assert np.isfinite(s.bary).all()
    assert (s.bary >= 0).all() and np.allclose(s.bary.sum(axis=1), 1.0)  # (0, 3) when nothing is covered
    assert ((s.pixel >= 0) & (s.pixel < 8)).all()
    assert ((s.sample_index >= 0) & (s.sample_index < spp)).all()
    assert s.pixel.dtype == np.int32 and s.triangle.dtype == np.int32 and s.sample_index.dtype == np.int32
    # the coverage the rasteriser keeps is exactly the texels its samples fall in
    from dataclasses import replace

    assert np.array_equal(coverage_mask(s), coverage_mask(replace(s, covered=None)))


def test_samples_of_one_triangle_are_grouped_in_z_order():
    """Each triangle's samples are one run; the runs follow the Z order of the triangles' UV
    centroids (so the bake reads the hi-poly near where it read last)."""
    from pipeline.compute.morton import morton_codes

    rng = np.random.default_rng(5)
    tri = rng.random((20, 3, 2))
    s = rasterize_uv(tri, 32)
    starts = np.flatnonzero(np.diff(s.triangle, prepend=-1))
    runs = s.triangle[starts]
    assert np.unique(runs).size == runs.size  # no triangle has two runs
    # every triangle is usable here, so the codes are over all of them (the grid spans their bbox)
    centroids = T.sample_space(tri, 32).mean(axis=1)
    codes = morton_codes(np.column_stack([centroids, np.zeros(len(tri))]))
    assert (np.diff(codes[runs]) >= 0).all()
    assert T.TexelSamples is type(s)


def test_border_pass_follows_the_scan_and_threads_change_nothing():
    """The conservative pass's samples come after the scan's (which are exactly the plain
    rasteriser's), all snapped; the scan and the border pass split over threads give identical
    samples."""
    from pipeline.bake.texels import coverage_mask

    rng = np.random.default_rng(2)
    tri = rng.random((200, 3, 2)) * 0.5 + rng.random((200, 1, 2)) * 0.5
    for spp in (1, 4):
        plain = rasterize_uv(tri, 64, spp, conservative=False)
        one, two, three = (rasterize_uv(tri, 64, spp, conservative=True, threads=t) for t in (1, 2, 3))
        k = plain.count
        assert one.count > k and not one.snapped[:k].any() and one.snapped[k:].all()
        for name in ("pixel", "triangle", "bary", "sample_index", "snapped"):
            assert np.array_equal(getattr(one, name)[:k], getattr(plain, name))
            assert np.array_equal(getattr(one, name), getattr(two, name))
            assert np.array_equal(getattr(one, name), getattr(three, name))
        border = one.pixel[k:]
        assert not coverage_mask(plain)[border[:, 0], border[:, 1]].any()
        assert np.array_equal(coverage_mask(one), coverage_mask(two))


def _brute_force_samples(uv, res, spp):
    """Every (triangle, sample key) whose sample passes the fill rule on all three edges, each
    sample of the map tested with the rasteriser's own sample space, edge coefficients and
    expression F = A x + (B y + C) (texels.sample_space, texels.edge_setup), in numpy; only
    samples in the triangle's bounding box count (rounding can put F >= 0 on a sample just
    beyond a corner)."""
    n = T.grid_side(spp)
    N = res * n
    P = T.sample_space(uv, N)
    A, B, Cc, incl, valid = T.edge_setup(P)
    found = set()
    ys, xs = np.meshgrid(np.arange(N, dtype=np.float64), np.arange(N, dtype=np.float64), indexing="ij")
    for t in np.flatnonzero(valid):
        inside = ((ys >= np.ceil(P[t, :, 1].min())) & (ys <= np.floor(P[t, :, 1].max()))
                  & (xs >= np.ceil(P[t, :, 0].min())) & (xs <= np.floor(P[t, :, 0].max())))
        for e in range(3):
            f = A[t, e] * xs + (B[t, e] * ys + Cc[t, e])
            inside &= (f > 0) | ((f == 0) & incl[t, e])
        yi, xi = np.nonzero(inside)
        key = ((yi // n) * res + xi // n) * spp + (yi % n) * n + xi % n
        found.update(zip([int(t)] * key.size, key.tolist()))
    return found


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.sampled_from([1, 4, 16]), st.sampled_from([5, 16, 37]), st.booleans())
def test_row_spans_match_the_fill_rule_on_every_sample(seed, spp, res, on_grid):
    """The scan finds each row's span from the edges' half-lines (kernels.edge_span): it must
    give exactly the samples the fill rule accepts, one by one — including corners on sample
    centres (on_grid) and nearly horizontal or vertical edges."""
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 12))
    uv = rng.random((m, 3, 2)) * rng.uniform(0.05, 1.2) + rng.uniform(-0.1, 0.5, (m, 1, 2))
    side = res * T.grid_side(spp)
    if on_grid:  # corners on sample centres: edges run through samples, F == 0 there
        uv = (np.round(uv * side - 0.5) + 0.5) / side
    uv[::3, 1] = uv[::3, 0] + rng.choice([0.0, 1e-13, -1e-15]) * np.array([1.0, 0.0]) + np.array([0.3, 1e-14])
    uv[1::3, 1, 0] = uv[1::3, 0, 0] + 1e-14  # nearly vertical
    s = rasterize_uv(uv, res, spp)
    got = set(zip(s.triangle.tolist(), keys(s).tolist()))
    assert len(got) == s.count
    assert got == _brute_force_samples(uv, res, spp)


@pytest.mark.parametrize("layout", ["overlapping everywhere", "one small stacked triangle"])
def test_first_per_texel_keeps_one_sample_per_covered_texel_in_order(layout):
    """Of several samples in one texel only the earliest stays; the rest keep their order and the
    coverage is the same (many dropped: a gather; a few: the runs between them copied)."""
    from pipeline.bake.texels import coverage_mask, first_per_texel

    if layout == "overlapping everywhere":
        tri = np.random.default_rng(4).random((60, 3, 2))
    else:  # the unit square in two triangles, and a small triangle over one of its corners
        tri = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]], [[0.02, 0.02], [0.1, 0.03], [0.05, 0.1]]])
    s = rasterize_uv(tri, 48)
    got = first_per_texel(s)
    flat = s.pixel[:, 0].astype(np.int64) * 48 + s.pixel[:, 1]
    _, first = np.unique(flat, return_index=True)
    want = np.sort(first)
    assert s.count > got.count == want.size
    assert np.array_equal(got.pixel, s.pixel[want]) and np.array_equal(got.triangle, s.triangle[want])
    assert np.array_equal(got.bary, s.bary[want]) and np.array_equal(got.snapped, s.snapped[want])
    assert np.array_equal(got.sample_index, s.sample_index[want])
    assert all(getattr(got, a).dtype == getattr(s, a).dtype for a in ("pixel", "triangle", "bary", "sample_index", "snapped"))
    assert np.array_equal(coverage_mask(got), coverage_mask(s))
    assert first_per_texel(got) is got  # nothing left to drop


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.lists(st.tuples(finite_or_not, finite_or_not), min_size=3, max_size=3), min_size=1, max_size=8),
    st.booleans(),
    st.sampled_from([1, 2]),
)
def test_uv_coverage_is_the_rasterisers_coverage(tris, conservative, threads):
    """uv_coverage (the validator's padding mask, no samples made) is texel for texel the
    coverage rasterize_uv gives, degenerate, non-finite and out-of-map triangles included."""
    uv = np.array(tris, dtype=np.float64)
    uv[::3, 2] = uv[::3, 1]
    for res in (8, 33):
        want = rasterize_uv(uv, res, 1, conservative=conservative).covered
        got = T.uv_coverage(uv, res, conservative=conservative, threads=threads)
        assert got.dtype == bool and got.shape == (res, res)
        assert np.array_equal(got, want)


def test_uv_coverage_of_a_real_layout_with_sliver_rims():
    """A packed layout of many small charts (xatlas on a sphere): every border texel the
    conservative pass adds is in uv_coverage, and nothing else is."""
    from pipeline.surface.uv import UVOptions, unwrap
    from tests.shapes import icosphere

    m = icosphere(3)
    tri = m.positions[m.faces]
    flat = np.repeat(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, None], 3, axis=1)
    corner_uvs = unwrap(m.positions, m.faces, flat / np.linalg.norm(flat, axis=2, keepdims=True),
                        UVOptions(resolution=256)).corner_uvs
    want = rasterize_uv(corner_uvs, 256, 1, conservative=True)
    got = T.uv_coverage(corner_uvs, 256, conservative=True)
    assert want.snapped.any()  # the case has border texels
    assert np.array_equal(got, want.covered)
