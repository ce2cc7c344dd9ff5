import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from pipeline import constants as C
from pipeline.compute.queries import HiPolyScene, closest_point_on_triangles
from pipeline.errors import BakeError
from pipeline.mesh import Mesh
from pipeline.mesh.ordering import spatially_ordered
from tests.shapes import icosphere

FAR = np.array([1000.0, -2000.0, 500.0])  # exercises the re-centring


def sphere():
    m = icosphere(2)
    return m.positions * 3.0 + FAR, m.faces


def brute_rays(V, F, o, d):
    """Nearest Möller–Trumbore hit in float64 over all triangles: (hit, tri, bary, t, min |det|)."""
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    tri = V[F]
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    P = np.cross(d[:, None, :], e2[None])
    det = np.einsum("ijk,jk->ij", P, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        T = o[:, None, :] - tri[None, :, 0]
        u = np.einsum("ijk,ijk->ij", T, P) * inv
        Q = np.cross(T, e1[None])
        v = np.einsum("ik,ijk->ij", d, Q) * inv
        t = np.einsum("jk,ijk->ij", e2, Q) * inv
    ok = (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & np.isfinite(t)
    t = np.where(ok, t, np.inf)
    best = t.argmin(axis=1)
    i = np.arange(o.shape[0])
    hit = np.isfinite(t[i, best])
    bary = np.stack([1 - u[i, best] - v[i, best], u[i, best], v[i, best]], axis=1)
    # distance of the hit to the nearest edge of its triangle, in barycentric units
    margin = np.min(bary, axis=1)
    return hit, best, bary, t[i, best], margin


def brute_closest(V, F, p):
    from trimesh.triangles import closest_point

    tri = V[F]
    k, m = p.shape[0], F.shape[0]
    q = closest_point(np.tile(tri, (k, 1, 1)), np.repeat(p, m, axis=0)).reshape(k, m, 3)
    dist = np.linalg.norm(q - p[:, None], axis=2)
    return dist.min(axis=1), dist


# persistent_rays=False: each cast builds its own BVH through pyembree2 (the validator's way).
BOTH_RAY_PATHS = pytest.mark.parametrize("persistent", [True, False], ids=["embreex", "pyembree2"])


@BOTH_RAY_PATHS
def test_one_triangle_ray_straight_down(persistent):
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0]]) + FAR
    s = HiPolyScene(V, np.array([[0, 1, 2]]), persistent_rays=persistent)
    o = np.array([[0.5, 0.5, 3.0], [0.5, 0.5, -3.0], [5.0, 5.0, 3.0]]) + FAR
    h = s.cast(o, np.array([[0, 0, -2.0], [0, 0, 1], [0, 0, -1]]))
    assert h.hit.tolist() == [True, True, False]
    assert h.triangle.tolist() == [0, 0, -1]
    assert np.allclose(h.t[:2], 3.0, rtol=1e-6)
    assert h.t[2] == np.inf
    # weights of corners 0, 1, 2 at (0.5, 0.5): 0.5, 0.25, 0.25
    assert np.allclose(h.bary[0], [0.5, 0.25, 0.25], atol=1e-6)
    assert (h.bary[2] == 0).all()


@BOTH_RAY_PATHS
def test_rays_agree_with_brute_force(persistent):
    V, F = sphere()
    rng = np.random.default_rng(0)
    o = FAR + rng.normal(size=(3000, 3)) * 2.5
    d = rng.normal(size=(3000, 3))
    s = HiPolyScene(V, F, persistent_rays=persistent)
    h = s.cast(o, d)
    hit, tri, bary, t, margin = brute_rays(V, F, o, d)
    clear = margin > 1e-5  # away from edges, where float32 may pick the neighbour
    sure = ~hit | clear
    assert (h.hit[sure] == hit[sure]).all()
    both = h.hit & hit & clear
    assert both.sum() > 1000
    assert (h.triangle[both] == tri[both]).all()
    assert np.allclose(h.t[both], t[both], rtol=0, atol=1e-5)
    assert np.allclose(h.bary[both], bary[both], atol=1e-5)
    assert (h.bary >= 0).all() and np.allclose(h.bary[h.hit].sum(axis=1), 1.0)


def test_one_shot_rays_match_the_persistent_scene():
    V, F = sphere()
    rng = np.random.default_rng(7)
    o = FAR + rng.normal(size=(20_000, 3)) * 2.5
    d = rng.normal(size=(20_000, 3))
    tmax = rng.uniform(0.0, 6.0, 20_000)
    a = HiPolyScene(V, F).cast(o, d, tmax)
    b = HiPolyScene(V, F, persistent_rays=False).cast(o, d, tmax)
    assert a.hit.sum() > 2000
    assert np.array_equal(a.hit, b.hit) and np.array_equal(a.triangle, b.triangle)
    assert np.abs(a.t[a.hit] - b.t[a.hit]).max() < 1e-5
    assert np.abs(a.bary - b.bary).max() < 1e-3  # robust (embreex) vs pyembree2's own u, v
    with pytest.raises(BakeError, match="persistent_rays"):
        HiPolyScene(V, F, persistent_rays=False).cast_cage(np.zeros((6, 3, 1)), np.zeros(1, np.int64),
                                                           np.ones((1, 3)) / 3, 0.1)


@BOTH_RAY_PATHS
def test_a_ray_starting_on_the_surface_hits_it_at_zero(persistent):
    # The validator's face-winding rays start on lo-poly faces that often lie on the hi-poly's.
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [0.0, 0, 1], [2, 0, 1], [0, 2, 1]]) + FAR
    s = HiPolyScene(V, np.array([[0, 1, 2], [3, 4, 5]]), persistent_rays=persistent)
    o = np.array([[0.5, 0.5, 0.0], [0.5, 0.5, 0.0], [0.3, 0.2, 1.0]]) + FAR
    h = s.cast(o, np.array([[0, 0, 1.0], [0, 0, -1], [0, 0, -1]]), 0.5)
    assert h.hit.all() and h.triangle.tolist() == [0, 0, 1]
    assert np.abs(h.t).max() < 1e-6


def test_threads_and_chunks_do_not_change_rays(monkeypatch):
    V, F = sphere()
    rng = np.random.default_rng(1)
    o = FAR + rng.normal(size=(50_000, 3)) * 2.5
    d = rng.normal(size=(50_000, 3))
    one = HiPolyScene(V, F, threads=1).cast(o, d)
    monkeypatch.setattr(C, "RAY_CHUNK", 1000)
    two = HiPolyScene(V, F, threads=2).cast(o, d)
    assert np.array_equal(one.triangle, two.triangle)
    assert np.array_equal(one.t, two.t)


@BOTH_RAY_PATHS
def test_tmax_limits_the_hit(persistent):
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0]])
    s = HiPolyScene(V, np.array([[0, 1, 2]]), persistent_rays=persistent)
    o = np.array([[0.5, 0.5, 1.0]] * 3)
    d = np.array([[0, 0, -1.0]] * 3)
    h = s.cast(o, d, tmax=np.array([0.5, 1.5, np.inf]))
    assert h.hit.tolist() == [False, True, True]


@BOTH_RAY_PATHS
def test_grazing_zero_and_nan_rays_miss_without_nan(persistent):
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0]])
    s = HiPolyScene(V, np.array([[0, 1, 2]]), persistent_rays=persistent)
    o = np.array([[-1.0, 0.5, 0.0], [0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [np.nan, 0, 1], [0.5, 0.5, 1.0], [0.5, 0.5, 1]])
    d = np.array([[1.0, 0, 0], [0, 0, 0], [np.nan, 0, -1], [0, 0, -1], [np.inf, 0, -1], [0, 0, -1]])
    h = s.cast(o, d, tmax=np.array([np.inf] * 5 + [-1.0]))
    assert h.hit.tolist() == [False] * 6
    assert (h.triangle == -1).all()
    for a in (h.bary, h.t):
        assert not np.isnan(a).any()
    assert s.cast(np.zeros((0, 3)), np.zeros((0, 3))).hit.shape == (0,)


def test_closest_agrees_with_brute_force():
    V, F = sphere()
    rng = np.random.default_rng(2)
    p = FAR + rng.normal(size=(400, 3)) * 3.0
    s = HiPolyScene(V, F, processes=1)
    c = s.closest(p)
    best, dist = brute_closest(V, F, p)
    assert c.valid.all()
    assert np.allclose(c.distance, best, rtol=1e-6, atol=0)
    # the returned triangle is a closest one (ties at shared edges are fine)
    assert np.allclose(dist[np.arange(400), c.triangle], best, rtol=1e-6)
    # point = barycentric combination of the triangle's corners, at the reported distance
    recon = np.einsum("ij,ijk->ik", c.bary, V[F[c.triangle]])
    assert np.allclose(recon, c.point, atol=1e-9)
    assert np.allclose(np.linalg.norm(c.point - p, axis=1), c.distance, rtol=1e-12)
    assert (c.bary >= 0).all() and np.allclose(c.bary.sum(axis=1), 1.0)


@pytest.mark.parametrize("spread", [0.02, 0.3, 3.0])
def test_closest_near_few_points_is_the_whole_mesh_answer(monkeypatch, spread):
    # Few points on a big mesh: pyembree2 over the triangles near them (growing reach, then the
    # whole mesh). Forced on a small sphere; spreads from on-surface to far outside.
    V, F = icosphere(4).positions * 3.0 + FAR, icosphere(4).faces
    rng = np.random.default_rng(11)
    dirs = rng.normal(size=(300, 3))
    p = FAR + dirs / np.linalg.norm(dirs, axis=1, keepdims=True) * 3.0 * (1 + rng.normal(size=(300, 1)) * spread)
    p[:5] = V[F[:5]].mean(axis=1)  # exactly on the surface
    best, dist = brute_closest(V, F, p)
    monkeypatch.setattr(C, "CLOSEST_NEAR_MIN_TRIANGLES", 0)
    near = HiPolyScene(V, F, processes=1).closest(p)
    monkeypatch.setattr(C, "CLOSEST_NEAR_MAX_POINTS", 0)
    whole = HiPolyScene(V, F, processes=1).closest(p)
    assert near.valid.all()
    assert np.allclose(near.distance, best, rtol=1e-6, atol=1e-9)
    assert np.allclose(dist[np.arange(len(p)), near.triangle], best, rtol=1e-6, atol=1e-9)
    assert np.abs(near.distance - whole.distance).max() <= 1e-9 * 3.0
    recon = np.einsum("ij,ijk->ik", near.bary, V[F[near.triangle]])
    assert np.allclose(recon, near.point, atol=1e-9)


def test_triangles_near_cells_keeps_every_triangle_within_reach():
    from pipeline.compute import kernels

    m = icosphere(3)
    V, F = m.positions, m.faces.astype(np.uint32)
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(40, 3)) * 0.8
    for reach in (0.01, 0.1, 0.4):
        lo = pts.min(axis=0) - reach
        extent = pts.max(axis=0) - pts.min(axis=0) + 2 * reach
        cell = 0.5 * reach
        dims = np.ceil(extent / cell).astype(np.int64) + 1
        grid = np.zeros(tuple(dims), np.uint8)
        kernels.mark_point_cells(pts, lo, cell, reach, dims, grid)
        near = np.empty(len(F), np.bool_)
        kernels.triangles_near_cells(V, F, lo, cell, dims, grid, near)
        _, dist = brute_closest(V, F.astype(np.int64), pts)  # (points, triangles)
        within = (dist <= reach).any(axis=0)
        assert within.any() or reach < 0.05
        assert not (within & ~near).any()  # never drops a triangle within reach
        assert near.sum() < len(F) or reach > 0.3  # and does cull
        # by blocks of triangles (in spatial order and not): exactly the same set
        ordered = spatially_ordered(Mesh(V, F))
        for pos, faces in ((ordered.positions, ordered.faces.astype(np.uint32)), (V, F)):
            plain = np.empty(len(F), np.bool_)
            kernels.triangles_near_cells(pos, faces, lo, cell, dims, grid, plain)
            assert plain.sum() == near.sum()  # the same surface: as many triangles near
            for block, max_cells in ((16, 512), (7, 4), (64, 10**9)):
                boxes = kernels.block_boxes(pos, faces, block)
                blocked = np.empty(len(F), np.bool_)
                kernels.triangles_near_cells_blocked(pos, faces, boxes, block, max_cells, 0, len(boxes), lo, cell, dims,
                                                     grid, blocked)
                assert np.array_equal(blocked, plain)


def test_closest_on_a_thin_blade_with_ambiguous_sides():
    # Two parallel triangles 1e-3 apart: the closest one flips with the side of the point.
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1e-3], [1, 0, 1e-3], [0, 1, 1e-3]], float) + FAR
    F = np.array([[0, 1, 2], [3, 5, 4]])
    s = HiPolyScene(V, F)
    p = np.array([[0.2, 0.2, -0.5], [0.2, 0.2, 0.5], [0.2, 0.2, 0.0004], [0.2, 0.2, 0.0006]]) + FAR
    c = s.closest(p)
    assert c.triangle.tolist() == [0, 1, 0, 1]
    assert np.allclose(c.distance, [0.5, 0.499, 0.0004, 0.0004], rtol=1e-6)


def test_worker_processes_give_the_in_process_answer(monkeypatch):
    V, F = sphere()
    rng = np.random.default_rng(3)
    p = FAR + rng.normal(size=(3000, 3)) * 3.0
    # the worker processes serve scenes without a ray BVH (persistent_rays=False): the others
    # answer on their own BVH (test below)
    local = HiPolyScene(V, F, processes=1, persistent_rays=False).closest(p)
    monkeypatch.setattr(C, "CLOSEST_PARALLEL_MIN_POINTS", 100)
    with HiPolyScene(V, F, processes=2, persistent_rays=False) as s:
        par = s.closest(p)
        assert s._pool is not None  # the parallel path ran
        again = s.closest(p[:500])  # pool is reused
    assert np.array_equal(par.triangle, local.triangle)
    assert np.allclose(par.distance, local.distance, rtol=0, atol=0)
    assert np.array_equal(again.triangle, local.triangle[:500])


@pytest.mark.parametrize("threads", [1, 2])
def test_closest_on_the_ray_bvh_is_the_exact_nearest(threads):
    # Embree's point query on the scene's own BVH (point_query.py) against pyembree2's answer and
    # against brute force over every triangle: the same distance to float64 rounding, never farther.
    V, F = sphere()
    rng = np.random.default_rng(5)
    p = FAR + np.concatenate([rng.normal(size=(2000, 3)) * 3.0, rng.normal(size=(500, 3)) * 40.0,
                              V[rng.integers(0, len(V), 300)] + rng.normal(size=(300, 3)) * 1e-3])
    s = HiPolyScene(V, F, threads=threads, processes=1)
    assert s._handle is not None  # the BVH path is the one measured
    got = s.closest(p)
    ref = HiPolyScene(V, F, processes=1, persistent_rays=False).closest(p)
    corners = V[F]
    brute = np.min([closest_point_on_triangles(p, np.broadcast_to(corners[j], (len(p), 3, 3)))[2]
                    for j in range(len(F))], axis=0)
    assert got.valid.all()
    assert np.allclose(got.distance, brute, rtol=1e-12, atol=1e-12)
    assert (got.distance <= ref.distance + 1e-12).all()
    assert np.allclose(got.point, got.bary[:, :, None].__mul__(corners[got.triangle]).sum(axis=1), atol=1e-9)


def test_non_finite_points_are_invalid_without_nan():
    V, F = sphere()
    s = HiPolyScene(V, F)
    c = s.closest(np.array([[np.nan, 0, 0], [np.inf, 0, 0], FAR]))
    assert c.valid.tolist() == [False, False, True]
    assert c.triangle[:2].tolist() == [-1, -1]
    assert not np.isnan(c.point).any() and not np.isnan(c.bary).any() and not np.isnan(c.distance).any()
    assert np.allclose(c.distance[2], 3.0, rtol=0.02)  # centre of a radius-3 icosphere
    assert s.closest(np.zeros((0, 3))).triangle.shape == (0,)


def test_bad_meshes_raise_bake_error():
    with pytest.raises(BakeError):
        HiPolyScene(np.zeros((0, 3)), np.zeros((0, 3), int))
    with pytest.raises(BakeError):
        HiPolyScene(np.zeros((3, 3)), np.array([[0, 1, 3]]))
    with pytest.raises(BakeError):
        HiPolyScene(np.array([[np.nan, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))


coord = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
point3 = st.tuples(coord, coord, coord)


@settings(max_examples=200, deadline=None)
@given(point3, point3, point3, point3, st.sampled_from(["none", "repeat", "collinear", "point"]))
# found by hypothesis: inside, v + w <= 1 but 1 - v - w rounded to -1.1e-16
@example((0.0, -1.0, -1.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.25, -1.0), "none")
def test_closest_point_on_degenerate_triangles_is_finite_and_closest(p, a, b, c, kind):
    a, b, c, p = map(np.array, (a, b, c, p))
    if kind == "repeat":
        c = b
    elif kind == "collinear":
        c = a + 0.37 * (b - a)
    elif kind == "point":
        b = c = a
    q, bary, dist = closest_point_on_triangles(p[None], np.stack([a, b, c])[None])
    assert np.isfinite(q).all() and np.isfinite(bary).all() and np.isfinite(dist).all()
    assert (bary >= 0).all() and np.isclose(bary.sum(), 1.0)
    assert np.allclose(bary @ np.stack([a, b, c]), q, atol=1e-9)
    # no farther than any corner or the centroid, and on the closed triangle
    for x in (a, b, c, (a + b + c) / 3):
        assert dist[0] <= np.linalg.norm(p - x) + 1e-9


def test_closest_point_in_2d_is_clamped():
    tri = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]] * 3)
    p = np.array([[2.0, 2.0], [0.25, 0.25], [-1.0, 0.5]])
    q, bary, dist = closest_point_on_triangles(p, tri)
    assert np.allclose(q, [[0.5, 0.5], [0.25, 0.25], [0.0, 0.5]])
    assert np.allclose(bary, [[0, 0.5, 0.5], [0.5, 0.25, 0.25], [0.5, 0, 0.5]])
    assert np.allclose(dist, [np.sqrt(4.5), 0.0, 1.0])


def _degenerate_mesh():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0], [5, 5, 5]], float)
    F = np.array([[0, 1, 2], [1, 3, 4], [5, 5, 5], [0, 0, 1]])  # good, collinear, point, repeated
    return V, F


ray_coord = st.one_of(st.floats(-4, 4, allow_nan=False), st.sampled_from([0.0, 1.0, np.nan, np.inf]))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(*[ray_coord] * 6), min_size=1, max_size=20))
def test_rays_and_points_on_degenerate_meshes_never_give_nan(rays):
    V, F = _degenerate_mesh()
    s = HiPolyScene(V, F, threads=1)
    r = np.array(rays, dtype=float)
    h = s.cast(r[:, :3], r[:, 3:])
    assert not np.isnan(h.t).any() and not np.isnan(h.bary).any()
    assert set(h.triangle[h.hit].tolist()) <= {0}  # only the proper triangle can be hit
    assert (h.t[h.hit] >= 0).all() and np.isinf(h.t[~h.hit]).all()
    c = s.closest(r[:, :3])
    for a in (c.point, c.bary, c.distance):
        assert not np.isnan(a).any()
    finite = np.isfinite(r[:, :3]).all(axis=1)
    assert (c.valid == finite).all()


def test_cage_rays_are_the_rays_cast_would_get():
    """cast_cage(table, tri, bary, cage) against cast(p + cage n, -n, 2 cage) with p, n interpolated."""
    from pipeline.bake.maps import corner_table_of, normalize_rows

    V, F = sphere()
    lo = icosphere(1, radius=3.03)  # a coarser shell around the hi sphere (radius 3 at FAR), like a lo-poly
    corners_n = lo.positions[lo.faces] / 3.03
    corners_p = lo.positions[lo.faces] + FAR
    corners_n[0] = 0.0  # a zero normal: +Z, as the bake's interpolation gives it
    rng = np.random.default_rng(3)
    k = 20_000
    tri = rng.integers(0, lo.faces.shape[0], k).astype(np.int64)
    bary = rng.dirichlet([1, 1, 1], k)
    tri[:10] = 0
    p = np.einsum("kc,kcj->kj", bary, corners_p[tri])
    n = normalize_rows(np.einsum("kc,kcj->kj", bary, corners_n[tri]))[0]
    cage = 0.3
    s = HiPolyScene(V, F)
    a = s.cast(p + n * cage, -n, 2 * cage)
    b = s.cast_cage(corner_table_of(np.concatenate([corners_p, corners_n], axis=2)), tri, bary, cage)
    assert a.hit[20:].mean() > 0.99 and np.array_equal(a.hit, b.hit)
    same = a.triangle == b.triangle
    assert same.mean() > 0.999  # a float32 rounding of the direction may pick an edge's neighbour
    assert np.allclose(a.t[same], b.t[same], rtol=0, atol=1e-6)
    assert np.allclose(a.bary[same], b.bary[same], rtol=0, atol=1e-5)

    # with a consumer: the same hits, chunk by chunk, each row exactly once
    got = {"hit": np.zeros(k, bool), "tri": np.full(k, -2, np.int32), "t": np.full(k, np.nan), "rows": np.zeros(k, int)}

    def consume(lo_row, hi_row, hits):
        got["hit"][lo_row:hi_row] = hits.hit
        got["tri"][lo_row:hi_row] = hits.triangle
        got["t"][lo_row:hi_row] = hits.t
        got["rows"][lo_row:hi_row] += 1

    assert s.cast_cage(corner_table_of(np.concatenate([corners_p, corners_n], axis=2)), tri, bary, cage, consume) is None
    assert (got["rows"] == 1).all()
    assert np.array_equal(got["hit"], b.hit) and np.array_equal(got["tri"], b.triangle) and np.array_equal(got["t"], b.t)


def test_closest_samples_match_closest_of_the_interpolated_points(monkeypatch):
    """closest_samples (worker path: points written into shared memory, triangle + bary back, heights
    computed from them; and the in-process path) against closest(p) of the same interpolated points."""
    from pipeline.bake.maps import corner_table_of
    import pipeline.compute.queries as Q

    V, F = sphere()
    lo = icosphere(1, radius=3.03)
    corners_p = lo.positions[lo.faces] + FAR
    corners_n = lo.positions[lo.faces] / 3.03
    corners_p[5, 1] = np.nan  # samples of triangle 5 have no finite position
    rng = np.random.default_rng(5)
    k = 3000
    tri = rng.integers(0, lo.faces.shape[0], k).astype(np.int64)
    tri[:4] = 5
    bary = rng.dirichlet([1, 1, 1], k)
    table = corner_table_of(np.concatenate([corners_p, corners_n], axis=2))
    p = np.einsum("kc,kcj->kj", bary, corners_p[tri])
    n = np.einsum("kc,kcj->kj", bary, corners_n[tri])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # the worker processes serve scenes without a ray BVH (persistent_rays=False)
    ref = HiPolyScene(V, F, processes=1, persistent_rays=False).closest(p)
    ref_height = np.where(ref.valid, np.einsum("ij,ij->i", ref.point - p, n), 0.0)
    bad = tri == 5
    assert np.array_equal(~ref.valid, bad) and bad[:4].all()

    local = HiPolyScene(V, F, processes=1, persistent_rays=False).closest_samples(table, tri, bary)
    monkeypatch.setattr(C, "CLOSEST_PARALLEL_MIN_POINTS", 100)
    with HiPolyScene(V, F, processes=2, persistent_rays=False) as s:
        shared = s.closest_samples(table, tri, bary)
        assert s._pool is not None  # the worker path ran
    for got_tri, got_bary, got_height in (local, shared):
        assert np.array_equal(got_tri, ref.triangle) and (got_tri[bad] == -1).all()
        assert np.allclose(got_bary, ref.bary, rtol=0, atol=1e-12)
        assert np.allclose(got_height, ref_height, rtol=0, atol=1e-12) and (got_height[bad] == 0).all()
    # on the ray BVH (point_query.py): the same heights (a tie between triangles may pick the other)
    bvh_tri, _, bvh_height = HiPolyScene(V, F, threads=2, processes=2).closest_samples(table, tri, bary)
    assert (bvh_tri[bad] == -1).all() and (bvh_tri[~bad] >= 0).all()
    assert np.allclose(bvh_height, ref_height, rtol=0, atol=1e-9) and (bvh_height[bad] == 0).all()

    # the workers' triangle + bary job refines in blocks: same answers with blocks smaller than k
    monkeypatch.setattr(C, "CLOSEST_REFINE_BLOCK", 700)
    pc = np.ascontiguousarray((p[~bad] - s.origin) * s.scale)
    full = Q.closest_local(s._p2_mesh, s._pos, s._faces, pc)
    t_out, b_out = np.empty(pc.shape[0], np.int32), np.empty((pc.shape[0], 3))
    Q.closest_local(s._p2_mesh, s._pos, s._faces, pc, out=(t_out, b_out, None, None))
    assert np.array_equal(t_out, full[0]) and np.array_equal(b_out, full[1])


def test_compact_vertices_keeps_the_used_ones_in_order_of_first_use():
    from pipeline.compute import kernels

    V = np.arange(30, dtype=float).reshape(10, 3)
    F = np.array([[7, 2, 9], [2, 7, 4]], np.uint32)
    pos, faces = kernels.compact_vertices(V, F)
    assert faces.dtype == F.dtype and faces.tolist() == [[0, 1, 2], [1, 0, 3]]
    assert np.array_equal(pos, V[[7, 2, 9, 4]])
    assert np.array_equal(pos[faces], V[F])  # the same triangles


def test_scene_geometry_through_embrees_api_is_embreex_own(monkeypatch):
    # HiPolyScene hands Embree the geometry through its C API (queries.EmbreeC, numpy copies
    # into Embree's buffers); declined, embreex's TriangleMesh copies it. Both scenes give the
    # same hits, bit for bit, robust or not.
    from pipeline.compute import queries as Q

    V, F = spatially_ordered(Mesh(*sphere())).positions, spatially_ordered(Mesh(*sphere())).faces
    rng = np.random.default_rng(7)
    o = FAR + rng.normal(size=(5000, 3)) * 1.0  # mostly inside the radius-3 sphere: most rays hit
    d = rng.normal(size=(5000, 3))
    for robust in (True, False):
        fast = HiPolyScene(V, F, processes=1, robust=robust)
        assert Q.EmbreeC.scene_handles(fast._scene) is not None and not hasattr(fast, "_mesh")
        with monkeypatch.context() as mp:
            mp.setattr(Q.EmbreeC, "attach", staticmethod(lambda *a, **k: None))
            slow = HiPolyScene(V, F, processes=1, robust=robust)
        assert hasattr(slow, "_mesh")
        a, b = fast.cast(o, d), slow.cast(o, d)
        assert a.hit.sum() > 4500
        for x, y in ((a.hit, b.hit), (a.triangle, b.triangle), (a.bary, b.bary), (a.t, b.t)):
            assert np.array_equal(x, y)


def test_embree_handles_are_declined_for_anything_but_an_embreex_scene():
    import embreex.rtcore_scene as ers

    from pipeline.compute import queries as Q

    class NotAScene:
        is_committed = 0

    assert Q.EmbreeC.scene_handles(NotAScene()) is None
    s = ers.EmbreeScene()
    s.is_committed = 1
    assert Q.EmbreeC.attach(s, np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.uint32)) is None


def test_few_points_per_triangle_stay_in_process(monkeypatch):
    # every worker builds a BVH of the whole mesh: a batch with few points per triangle is
    # answered in-process (one build), with the same answer
    from pipeline.compute import queries as Q

    V, F = sphere()
    rng = np.random.default_rng(5)
    p = FAR + rng.normal(size=(300, 3)) * 3.0
    monkeypatch.setattr(C, "CLOSEST_PARALLEL_MIN_POINTS", 10)
    monkeypatch.setattr(Q, "CLOSEST_PARALLEL_MIN_SHARE", 2.0)  # 300 points < 2 x 320 triangles
    with HiPolyScene(V, F, processes=2, persistent_rays=False) as s:  # the workers serve scenes without a ray BVH
        few = s.closest(p)
        assert s._pool is None
    monkeypatch.setattr(Q, "CLOSEST_PARALLEL_MIN_SHARE", 0.5)
    with HiPolyScene(V, F, processes=2, persistent_rays=False) as s:
        pooled = s.closest(p)
        assert s._pool is not None
    assert np.array_equal(few.triangle, pooled.triangle) and np.array_equal(few.distance, pooled.distance)


def test_point_query_refuses_arrays_its_callback_cannot_read():
    from pipeline.compute.point_query import closest_triangles
    from pipeline.compute.queries import EmbreeC

    V, F = sphere()
    s = HiPolyScene(V, F, threads=1, processes=1)
    lib, pts = EmbreeC.lib(), np.zeros((4, 3))
    for pos, faces in ((s._pos, s._faces.astype(np.int64)), (s._pos.astype(np.float32), s._faces),
                       (s._pos, s._faces[:, ::-1]), (s._pos[:5], s._faces)):
        with pytest.raises(ValueError, match="closest_triangles"):
            closest_triangles(lib, s._handle, pos, faces, pts)
    assert (closest_triangles(lib, s._handle, s._pos, s._faces, pts) >= 0).all()
