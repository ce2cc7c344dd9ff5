"""Tests for pipeline.surface.tangents: known answers on tiny hand-built meshes, an analytic UV sphere, and
hypothesis against a literal (slow, loop-per-corner) transcription of the reference algorithm."""
from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline import constants as C
from pipeline.errors import GeometryError
from pipeline.surface.tangents import build_neighbors, degenerate_triangles, mikktspace_tangents, mikktspace_tangents_and_mask, perpendicular_unit, weld_corners

TOL = C.TANGENT_UNIT_TOL
# The vectorised port and the loop transcription sum the same float64 terms in a different
# order; on well-conditioned groups their directions then agree to ~1e-14, so 1e-9 is generous.
EQUIV_TOL = 1e-9
# Groups whose summed contribution is shorter than this are ill-conditioned (contributions
# cancel): the direction is rounding noise and only the sign is compared.
EQUIV_MIN_SUM = 1e-6
# ... and so are corners where the reference's tangent lies along the corner normal: a face whose
# dP/du is parallel to that normal leaves Gram-Schmidt only rounding residue, which mikktspace.c
# normalises (its zero test is against FLT_MIN) into an arbitrary direction, here compared by sign.
EQUIV_MAX_ALONG_NORMAL = 0.999


# ---------------------------------------------------------------- helpers
def corners(verts, faces):
    """Per-corner array (m,3,k) from per-vertex (n,k) and faces (m,3)."""
    return np.asarray(verts, dtype=np.float64)[np.asarray(faces)]


def flat_mesh(verts_xy, faces, uvs=None):
    """Triangles in the z=0 plane with normal +Z; uv = xy unless given per vertex."""
    v = np.c_[np.asarray(verts_xy, float), np.zeros(len(verts_xy))]
    P = corners(v, faces)
    N = np.zeros_like(P)
    N[..., 2] = 1.0
    UV = corners(verts_xy if uvs is None else uvs, faces)
    return P, N, UV


def assert_valid_frames(out, N):
    """Finite, unit tangents, orthogonal to unit normals, signs exactly +-1."""
    assert out.dtype == np.float64 and out.shape == N.shape[:2] + (4,)
    assert np.all(np.isfinite(out))
    T = out[..., :3]
    assert np.allclose(np.linalg.norm(T, axis=-1), 1.0, atol=TOL)
    n_len = np.linalg.norm(N, axis=-1)
    unit = np.abs(n_len - 1.0) < TOL
    assert np.all(np.abs(np.einsum("...i,...i", T, N))[unit] < TOL)
    assert np.all(np.isin(out[..., 3], (-1.0, 1.0)))


def uv_sphere(n_lon=32, n_lat=16):
    """Lat-long sphere: u = longitude / 2pi, v = 0 at the south pole to 1 at the north, seam
    vertices duplicated, exact pole positions (so the pole quads hold zero-area triangles)."""
    i, j = np.meshgrid(np.arange(n_lon + 1), np.arange(n_lat + 1), indexing="ij")
    u, v = i / n_lon, j / n_lat
    phi, theta = 2 * np.pi * u, np.pi * (1 - v)
    pos = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    pos[:, 0] = (0, 0, -1)
    pos[:, -1] = (0, 0, 1)
    idx = (i * (n_lat + 1) + j)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    pos, uv, phi = pos.reshape(-1, 3), np.stack([u, v], -1).reshape(-1, 2), phi.ravel()
    return pos[faces], pos[faces], uv[faces], faces, phi, j.ravel()


# ---------------------------------------------------------------- known answers
def test_planar_quad_uv_xy_gives_plus_x_sign_plus_one():
    P, N, UV = flat_mesh([(0, 0), (1, 0), (1, 1), (0, 1)], [(0, 1, 2), (0, 2, 3)])
    out = mikktspace_tangents(P, N, UV)
    assert np.array_equal(out, np.broadcast_to([1.0, 0.0, 0.0, 1.0], (2, 3, 4)))


def test_bitangent_convention_sign_times_n_cross_t_is_d_dv():
    # uv rotated 90 deg: u along +y, v along -x; T = +Y and sign * (Z x Y) = -X = d/dv
    P, N, UV = flat_mesh([(0, 0), (1, 0), (1, 1), (0, 1)], [(0, 1, 2), (0, 2, 3)], [(0, 0), (0, -1), (1, -1), (1, 0)])
    out = mikktspace_tangents(P, N, UV)
    assert np.allclose(out[..., :3], [0, 1, 0], atol=1e-12)
    b = out[..., 3:] * np.cross(N, out[..., :3])
    assert np.allclose(b, [-1, 0, 0], atol=1e-12)


def test_uv_mirrored_quad_flips_sign_on_mirrored_triangles_and_splits_tangent():
    # two quads side by side, x in [-1, 1]; u = |x|, so the left quad is mirrored and the
    # seam vertices at x = 0 have identical (position, normal, uv) and are welded
    xy = [(-1, 0), (0, 0), (1, 0), (-1, 1), (0, 1), (1, 1)]
    uv = [(abs(x), y) for x, y in xy]
    faces = [(0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4)]
    P, N, UV = flat_mesh(xy, faces, uv)
    out = mikktspace_tangents(P, N, UV)
    left = np.array([True, True, False, False])
    assert np.all(out[left, :, 3] == -1.0) and np.all(out[~left, :, 3] == 1.0)
    # the tangent follows d/du on each side, so it splits at the welded seam vertices
    assert np.allclose(out[left, :, :3], [-1, 0, 0], atol=1e-12)
    assert np.allclose(out[~left, :, :3], [1, 0, 0], atol=1e-12)
    # the shader's bitangent sign * (N x T) is +Y = d/dv on both sides
    assert np.allclose(out[..., 3:] * np.cross(N, out[..., :3]), [0, 1, 0], atol=1e-12)


def test_group_tangent_is_angle_weighted_projected_sum():
    # two triangles at the origin, angles 90 deg and 45 deg, same uv orientation but different
    # d/du directions; both corners at the origin share one welded vertex and one group
    xy = [(0, 0), (1, 0), (0, 1), (-1, 1)]
    uv = [(0, 0), (1, 0), (0, 1), (-1, 2)]  # triangle 2: d/du = (1, 1)/sqrt2 after solving
    faces = [(0, 1, 2), (0, 2, 3)]
    P, N, UV = flat_mesh(xy, faces, uv)
    out = mikktspace_tangents(P, N, UV)
    # triangle 2: d1 = (0,1), d2 = (-1,1), t21 = (0,1), t31 = (-1,2): vOs = 2*d1 - 1*d2 = (1, 1)
    expected = (math.pi / 2) * np.array([1.0, 0, 0]) + (math.pi / 4) * np.array([1, 1, 0]) / math.sqrt(2)
    expected /= np.linalg.norm(expected)
    assert np.allclose(out[0, 0, :3], expected, atol=1e-12)
    assert np.allclose(out[1, 0, :3], expected, atol=1e-12)
    # corners that are not shared keep their own triangle's derivative
    assert np.allclose(out[0, 1, :3], [1, 0, 0], atol=1e-12)
    assert np.allclose(out[1, 2, :3], np.array([1, 1, 0]) / math.sqrt(2), atol=1e-12)


def test_weld_needs_identical_position_normal_and_uv_bits():
    P, N, UV = flat_mesh([(0, 0), (1, 0), (1, 1), (0, 1)], [(0, 1, 2), (0, 2, 3)])
    w = weld_corners(P, N, UV)
    assert w[0, 0] == w[1, 0] and w[0, 2] == w[1, 1]
    UV2 = UV.copy()
    UV2[1, 0, 0] = np.nextafter(0.0, 1.0)  # one ulp apart: a seam
    assert weld_corners(P, N, UV2)[0, 0] != weld_corners(P, N, UV2)[1, 0]
    N2 = N.copy()
    N2[1, 1] = [0.0, 0.6, 0.8]
    assert weld_corners(P, N2, UV)[0, 2] != weld_corners(P, N2, UV)[1, 1]


def test_uv_seam_splits_the_group():
    # two quads side by side with a uv seam at x = 1: the seam corners are not welded and each
    # side keeps its own d/du
    P, N, UV = flat_mesh([(0, 0), (1, 0), (1, 1), (0, 1)], [(0, 1, 2), (0, 2, 3)])
    # right quad: u = -y, v = x - 1 (d/du = -Y); its x = 1 vertices have other uvs than the left's
    P2, N2, UV2 = flat_mesh([(1, 0), (2, 0), (2, 1), (1, 1)], [(0, 1, 2), (0, 2, 3)], [(0, 0), (0, 1), (-1, 1), (-1, 0)])
    out = mikktspace_tangents(np.r_[P, P2], np.r_[N, N2], np.r_[UV, UV2])
    assert np.allclose(out[:2, :, :3], [1, 0, 0], atol=1e-12)
    assert np.allclose(out[2:, :, :3], [0, -1, 0], atol=1e-12)


def test_tangent_is_unit_and_orthogonal_to_curved_normals():
    P, N, UV, *_ = uv_sphere(12, 6)
    rng = np.random.default_rng(0)
    N = N + 0.2 * rng.normal(size=N.shape)  # normals that disagree with the geometry
    N /= np.linalg.norm(N, axis=-1, keepdims=True)
    assert_valid_frames(mikktspace_tangents(P, N, UV), N)


def test_degenerate_uv_triangle_inherits_from_neighbours():
    # quad with uv = xy plus a triangle whose uv is collinear (zero uv area -> GROUP_WITH_ANY);
    # its corners at vertices 1 and 2 weld with the quad's, its corner at vertex 4 is alone
    xy = [(0, 0), (1, 0), (1, 1), (0, 1), (2, 0.5)]
    uv = [(0, 0), (1, 0), (1, 1), (0, 1), (1, 0.5)]
    faces = [(0, 1, 2), (0, 2, 3), (1, 4, 2)]
    P, N, UV = flat_mesh(xy, faces, uv)
    out, defined = mikktspace_tangents_and_mask(P, N, UV)
    assert np.allclose(out[2, [0, 2]], [1, 0, 0, 1], atol=1e-12)
    assert defined[2, 0] and defined[2, 2] and not defined[2, 1]
    # the lonely corner gets the fallback: unit, perpendicular to the normal, sign +1
    assert np.allclose(out[2, 1], [1, 0, 0, 1])
    assert_valid_frames(out, N)


def test_degenerate_uv_triangle_adopts_the_mirrored_orientation():
    xy = [(0, 0), (1, 0), (1, 1), (0, 1), (2, 0.5)]
    uv = [(0, 0), (-1, 0), (-1, 1), (0, 1), (-1, 0.5)]  # u = -x: mirrored
    faces = [(0, 1, 2), (0, 2, 3), (1, 4, 2)]
    P, N, UV = flat_mesh(xy, faces, uv)
    out = mikktspace_tangents(P, N, UV)
    assert np.all(out[:2, :, 3] == -1.0)
    assert np.allclose(out[2, [0, 2]], [-1, 0, 0, -1], atol=1e-12)


def test_degenerate_uv_triangle_bridges_two_fans():
    # fan around the origin: two good triangles separated by a zero-uv-area triangle; the group
    # started at the first walks through it into the second, so all three corners share a tangent
    xy = [(0, 0), (1, 0), (0.5, 1), (-0.5, 1), (-1, 0)]
    uv = [(0, 0), (1, 0), (0.5, 1), (-1.0, 2.0), (-1, 0)]
    uv[3] = (uv[2][0] * 2, uv[2][1] * 2)  # collinear with origin and vertex 2 -> zero uv area
    faces = [(0, 1, 2), (0, 2, 3), (0, 3, 4)]
    P, N, UV = flat_mesh(xy, faces, uv)
    out, defined = mikktspace_tangents_and_mask(P, N, UV)
    assert defined[:, 0].all()
    assert np.allclose(out[0, 0], out[1, 0]) and np.allclose(out[0, 0], out[2, 0])
    ref = reference_mikktspace(P, N, UV)
    assert np.allclose(out[:, :, :3], ref["tangent"], atol=1e-12)


def test_zero_area_triangle_copies_the_matching_corner_and_is_never_nan():
    xy = [(0, 0), (1, 0), (1, 1), (0, 1)]
    faces = [(0, 1, 2), (0, 2, 3), (1, 2, 2)]  # third: two corners at the same position
    P, N, UV = flat_mesh(xy, faces)
    assert degenerate_triangles(P).tolist() == [False, False, True]
    out, defined = mikktspace_tangents_and_mask(P, N, UV)
    assert defined.all()
    assert np.array_equal(out[2], out[0, [1, 2, 2]])


def test_zero_area_triangle_without_a_match_gets_the_fallback():
    P = np.array([[[0.0, 0, 0], [0, 0, 0], [0, 0, 0]], [[1.0, 2, 3], [1, 2, 3], [4, 5, 6]]])
    N = np.array([[[1.0, 0, 0]] * 3, [[0.0, 0.6, 0.8]] * 3])
    UV = np.zeros((2, 3, 2))
    out, defined = mikktspace_tangents_and_mask(P, N, UV)
    assert not defined.any()
    assert_valid_frames(out, N)
    assert np.all(out[..., 3] == 1.0)


def test_all_zero_uv_gives_fallback_frames():
    P, N, _ = uv_sphere(8, 4)[:3]
    out, defined = mikktspace_tangents_and_mask(P, N, np.zeros(P.shape[:2] + (2,)))
    assert not defined.any()
    assert_valid_frames(out, N)


def test_uv_sphere_tangent_along_d_du_sign_plus_one():
    P, N, UV, faces, phi, j = uv_sphere(64, 32)
    out, defined = mikktspace_tangents_and_mask(P, N, UV)
    assert_valid_frames(out, N)
    assert np.all(out[..., 3] == 1.0)
    ring = (j[faces] > 0) & (j[faces] < 32)  # off the poles, where d/du vanishes
    # one of the two pole triangles of each pole quad is zero-area; its corners copy from welded
    # good corners, except the two pole corners at the u = 0 / u = 1 seam that no good triangle has
    assert defined[ring].all() and (~defined).sum() == 2
    f_phi = phi[faces]
    east = np.stack([-np.sin(f_phi), np.cos(f_phi), np.zeros_like(f_phi)], -1)
    T = out[..., :3]
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(T, east), axis=-1), np.einsum("...i,...i", T, east)))
    # every triangle's d/du is the horizontal chord of its longitude step, i.e. east turned by
    # half a step (180/64 deg); projected onto the vertex's tangent plane it turns by no more,
    # so the positively weighted group sum lies within half a step of east
    assert angle[ring].max() <= 180.0 / 64 + 1e-9
    # on the equator the projection removes that turn entirely: exactly east
    assert angle[j[faces] == 16].max() < 1e-9


def test_invariant_to_triangle_order_and_corner_rotation():
    P, N, UV, *_ = uv_sphere(16, 8)
    rng = np.random.default_rng(1)
    perm = rng.permutation(P.shape[0])
    rot = rng.integers(0, 3, size=P.shape[0])
    idx = (np.arange(3)[None, :] + rot[:, None]) % 3
    Pp, Np, UVp = (np.take_along_axis(a[perm], idx[..., None], axis=1) for a in (P, N, UV))
    base = mikktspace_tangents(P, N, UV)
    moved = mikktspace_tangents(Pp, Np, UVp)
    back = np.empty_like(moved)
    back[perm[:, None], idx] = moved
    # same sums in another order: equal to rounding
    assert np.allclose(back, base, atol=1e-12)
    assert np.array_equal(back[..., 3], base[..., 3])


def test_welded_corners_of_one_group_get_bit_identical_frames():
    P, N, UV, *_ = uv_sphere(8, 4)
    out = mikktspace_tangents(P, N, UV)
    w = weld_corners(P, N, UV).reshape(-1)
    flat = out.reshape(-1, 4)
    first = np.unique(w, return_index=True)[1]
    assert np.array_equal(flat, flat[first][np.searchsorted(np.unique(w), w)])


def test_non_manifold_edge_pairs_greedily_like_the_reference():
    # three triangles on edge (0,1): the first pairs with the first opposite one, the rest stay open
    xy = [(0, 0), (1, 0), (0.5, 1), (0.5, -1), (0.2, -0.8)]
    faces = [(0, 1, 2), (1, 0, 3), (1, 0, 4)]
    P, N, UV = flat_mesh(xy, faces)
    nb, nb_edge = build_neighbors(weld_corners(P, N, UV)[~degenerate_triangles(P)])
    assert nb[0, 0] == 1 and nb[1, 0] == 0 and nb[2, 0] == -1
    ref = reference_mikktspace(P, N, UV)
    out = mikktspace_tangents(P, N, UV)
    assert np.allclose(out[..., :3], ref["tangent"], atol=1e-12)


def test_empty_input():
    out = mikktspace_tangents(np.zeros((0, 3, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3, 2)))
    assert out.shape == (0, 3, 4) and out.dtype == np.float64


def test_bad_input_raises_geometry_error():
    P, N, UV = flat_mesh([(0, 0), (1, 0), (1, 1)], [(0, 1, 2)])
    with pytest.raises(GeometryError):
        mikktspace_tangents(P[:, :2], N, UV)
    with pytest.raises(GeometryError):
        mikktspace_tangents(P, N, UV[..., :1])
    bad = UV.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(GeometryError):
        mikktspace_tangents(P, N, bad)


def test_perpendicular_unit():
    n = np.array([[1.0, 0, 0], [0, 0, 1], [0.6, 0.8, 0], [0, 0, 0], [1e-30, 0, 0]])
    t = perpendicular_unit(n)
    assert np.allclose(np.linalg.norm(t, axis=1), 1.0)
    assert np.allclose(np.einsum("ij,ij->i", t, n), 0.0)
    assert np.allclose(t[1], [1, 0, 0])


# ---------------------------------------------------------------- literal transcription of the reference
def _sub(a, b):
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def _scale(s, a):
    return [s * a[0], s * a[1], s * a[2]]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _vnz(a):
    return any(abs(x) > C.MIKK_NOT_ZERO for x in a)


def _normalize_nz(a):
    return _scale(1.0 / math.sqrt(_dot(a, a)), a) if _vnz(a) else a


def _project(n, v):
    return _normalize_nz(_sub(v, _scale(_dot(n, v), n)))


def reference_mikktspace(P, N, UV):
    """mikktspace.c's genTangSpaceDefault for triangles, one Python object per corner, written
    step by step after the reference (recursive AssignRecur, greedy neighbour scan, O(n^2)
    degenerate search). Group tangents as in Blender's port (no sub-group split).
    Returns dict of tangent (m,3,3), sign (m,3), status (m,3) ('group' | 'default' | 'zero'),
    sum_norm (m,3) = length of the group's un-normalised sum."""
    m = len(P)
    P, N, UV = np.asarray(P, float).tolist(), np.asarray(N, float).tolist(), np.asarray(UV, float).tolist()
    ids: dict[bytes, int] = {}
    w = [[ids.setdefault(np.array(P[t][k] + N[t][k] + UV[t][k]).tobytes(), len(ids)) for k in range(3)] for t in range(m)]
    degen = [P[t][0] == P[t][1] or P[t][0] == P[t][2] or P[t][1] == P[t][2] for t in range(m)]
    good = [t for t in range(m) if not degen[t]]
    k = len(good)

    vos, orient, gwa = [], [], []
    for t in good:
        (p0, p1, p2), (u0, u1, u2) = P[t], UV[t]
        t21x, t21y, t31x, t31y = u1[0] - u0[0], u1[1] - u0[1], u2[0] - u0[0], u2[1] - u0[1]
        d1, d2 = _sub(p1, p0), _sub(p2, p0)
        area = t21x * t31y - t21y * t31x
        v_os = _sub(_scale(t31y, d1), _scale(t21y, d2))
        v_ot = [-t31x * d1[i] + t21x * d2[i] for i in range(3)]
        o = area > 0
        out_os, bad = [0.0, 0.0, 0.0], True
        if abs(area) > C.MIKK_NOT_ZERO:
            len_os, len_ot = math.sqrt(_dot(v_os, v_os)), math.sqrt(_dot(v_ot, v_ot))
            fs = 1.0 if o else -1.0
            if len_os > C.MIKK_NOT_ZERO:
                out_os = _scale(fs / len_os, v_os)
            if len_os / abs(area) > C.MIKK_NOT_ZERO and len_ot / abs(area) > C.MIKK_NOT_ZERO:
                bad = False
        vos.append(out_os)
        orient.append(o)
        gwa.append(bad)

    wg = [w[t] for t in good]
    entries = sorted(
        ((min(wg[t][e], wg[t][(e + 1) % 3]), max(wg[t][e], wg[t][(e + 1) % 3]), t, e) for t in range(k) for e in range(3))
    )
    nb = [[-1] * 3 for _ in range(k)]
    for i, (lo, hi, ta, ea) in enumerate(entries):
        if nb[ta][ea] != -1:
            continue
        a0, a1 = wg[ta][ea], wg[ta][(ea + 1) % 3]
        for lo2, hi2, tb, eb in entries[i + 1 :]:
            if (lo2, hi2) != (lo, hi):
                break
            if nb[tb][eb] == -1 and wg[tb][eb] == a1 and wg[tb][(eb + 1) % 3] == a0:
                nb[ta][ea], nb[tb][eb] = tb, ta
                break

    group_of = [[-1] * 3 for _ in range(k)]
    groups: list[tuple[int, bool]] = []

    def assign(t, g):
        rep, g_orient = groups[g]
        i = wg[t].index(rep)
        if group_of[t][i] == g:
            return True
        if group_of[t][i] != -1:
            return False
        if gwa[t] and group_of[t] == [-1, -1, -1]:
            orient[t] = g_orient
        if orient[t] != g_orient:
            return False
        group_of[t][i] = g
        if nb[t][i] >= 0:
            assign(nb[t][i], g)
        if nb[t][(i + 2) % 3] >= 0:
            assign(nb[t][(i + 2) % 3], g)
        return True

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * k + 100))
    try:
        for t in range(k):
            for i in range(3):
                if not gwa[t] and group_of[t][i] == -1:
                    g = len(groups)
                    groups.append((wg[t][i], orient[t]))
                    group_of[t][i] = g
                    if nb[t][i] >= 0:
                        assign(nb[t][i], g)
                    if nb[t][(i + 2) % 3] >= 0:
                        assign(nb[t][(i + 2) % 3], g)
    finally:
        sys.setrecursionlimit(limit)

    sums = [[0.0, 0.0, 0.0] for _ in groups]
    for t in range(k):
        if gwa[t]:
            continue
        for i in range(3):
            g = group_of[t][i]
            n = N[good[t]][i]
            p = P[good[t]]
            v1 = _project(n, _sub(p[(i + 2) % 3], p[i]))
            v2 = _project(n, _sub(p[(i + 1) % 3], p[i]))
            angle = math.acos(min(1.0, max(-1.0, _dot(v1, v2))))
            c = _project(n, vos[t])
            sums[g] = [sums[g][a] + angle * c[a] for a in range(3)]

    tangent = [[[1.0, 0.0, 0.0] for _ in range(3)] for _ in range(m)]
    sign = [[-1.0] * 3 for _ in range(m)]
    status = [["default"] * 3 for _ in range(m)]
    sum_norm = [[0.0] * 3 for _ in range(m)]
    for t in range(k):
        for i in range(3):
            g = group_of[t][i]
            if g < 0:
                continue
            s = sums[g]
            tangent[good[t]][i] = _normalize_nz(s)
            sign[good[t]][i] = 1.0 if groups[g][1] else -1.0
            status[good[t]][i] = "group" if _vnz(s) else "zero"
            sum_norm[good[t]][i] = math.sqrt(_dot(s, s))
    good_corners = [(good[t], i) for t in range(k) for i in range(3)]
    for t in range(m):
        if not degen[t]:
            continue
        for i in range(3):
            for ts, i_s in good_corners:
                if w[ts][i_s] == w[t][i]:
                    tangent[t][i], sign[t][i] = tangent[ts][i_s], sign[ts][i_s]
                    status[t][i], sum_norm[t][i] = status[ts][i_s], sum_norm[ts][i_s]
                    break
    return dict(tangent=np.array(tangent), sign=np.array(sign), status=np.array(status), sum_norm=np.array(sum_norm))


def assert_matches_reference(P, N, UV):
    out, defined = mikktspace_tangents_and_mask(P, N, UV)
    ref = reference_mikktspace(P, N, UV)
    along_normal = np.abs(np.einsum("...i,...i->...", ref["tangent"], N)) / np.maximum(np.linalg.norm(N, axis=-1), 1e-300)
    conditioned = (ref["sum_norm"] > EQUIV_MIN_SUM) & (along_normal < EQUIV_MAX_ALONG_NORMAL)
    group = ref["status"] == "group"
    default = ref["status"] == "default"
    # where the reference defines a well-conditioned frame: same direction, same sign
    sel = group & conditioned
    assert np.all(defined[sel])
    assert np.allclose(out[..., :3][sel], ref["tangent"][sel], atol=EQUIV_TOL)
    assert np.array_equal(out[..., 3][group], ref["sign"][group])
    # where the reference leaves its default frame we return the fallback with sign +1
    assert not np.any(defined[default])
    assert np.all(out[..., 3][default] == 1.0)
    # a cancelled group keeps its sign
    zero = ref["status"] == "zero"
    assert np.array_equal(out[..., 3][zero], ref["sign"][zero])


def test_a_face_tangent_along_the_corner_normal_is_no_frame():
    """Regression (found by hypothesis): the last face's dP/du is (2, 2, 2), parallel to its third
    corner's normal (1, 1, 1)/sqrt(3); the literal reference normalises the rounding residue into
    -n there, we return a valid fallback frame, and both agree on every other corner."""
    P = np.zeros((7, 3, 3))
    P[6] = [[0, 0, 0], [0, 1, 0], [-2, -1, -2]]
    N = np.tile([0.0, 0.0, 1.0], (7, 3, 1))
    N[6, 2] = np.full(3, 1 / np.sqrt(3))
    UV = np.zeros((7, 3, 2))
    UV[6] = [[0, 0], [1, 2], [0, 2]]
    assert_matches_reference(P, N, UV)
    out = mikktspace_tangents(P, N, UV)
    assert abs(np.dot(out[6, 2, :3], N[6, 2])) < 1e-9  # a tangent, not the normal


def test_reference_agrees_on_sphere_with_noise():
    P, N, UV, *_ = uv_sphere(10, 5)
    rng = np.random.default_rng(3)
    UV = UV + 0.01 * rng.normal(size=UV.shape) * (rng.random(UV.shape[:2])[..., None] < 0.2)
    assert_matches_reference(P, N, UV)


# ---------------------------------------------------------------- hypothesis
@st.composite
def random_meshes(draw, unit_normals=True):
    """Small soups on an integer grid: shared vertices (welds), repeated indices and repeated
    positions (zero-area triangles), collinear or repeated uvs (GROUP_WITH_ANY), per-corner uv
    and normal overrides (seams), repeated triangles (non-manifold edges), mixed windings."""
    nv = draw(st.integers(3, 7))
    coord = st.integers(-2, 2)
    pos = np.array(draw(st.lists(st.tuples(coord, coord, coord), min_size=nv, max_size=nv)), float)
    uvc = st.integers(0, 2)
    uv = np.array(draw(st.lists(st.tuples(uvc, uvc), min_size=nv, max_size=nv)), float)
    nrm = draw(
        st.lists(
            st.tuples(*[st.floats(-1, 1, allow_nan=False) for _ in range(3)]).filter(
                lambda v: sum(x * x for x in v) > 0.01
            ),
            min_size=nv,
            max_size=nv,
        )
    )
    nrm = np.array(nrm, float)
    if unit_normals:
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    idx = st.integers(0, nv - 1)
    faces = np.array(draw(st.lists(st.tuples(idx, idx, idx), min_size=1, max_size=12)), int)
    P, N, UV = pos[faces], nrm[faces], uv[faces]
    m = len(faces)
    seams = draw(st.lists(st.tuples(st.integers(0, m - 1), st.integers(0, 2), uvc, uvc), max_size=3))
    for t, c, a, b in seams:
        UV[t, c] = (a, b)
    return P, N, UV


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_meshes())
def test_random_meshes_never_nan_and_frames_valid(mesh):
    P, N, UV = mesh
    assert_valid_frames(mikktspace_tangents(P, N, UV), N)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_meshes())
def test_random_meshes_match_the_literal_reference(mesh):
    assert_matches_reference(*mesh)


@settings(max_examples=100, deadline=None)
@given(
    st.integers(1, 30).flatmap(
        lambda m: st.tuples(
            *[
                st.lists(st.floats(lo, hi, allow_nan=False, allow_infinity=False), min_size=m * 3 * d, max_size=m * 3 * d)
                for lo, hi, d in ((-1e6, 1e6, 3), (-1.0, 1.0, 3), (-1e3, 1e3, 2))
            ]
        )
    )
)
def test_arbitrary_floats_never_nan(arrays):
    p, n, t = (np.array(a, float) for a in arrays)
    m = p.size // 9
    P, N, UV = p.reshape(m, 3, 3), n.reshape(m, 3, 3), t.reshape(m, 3, 2)
    out = mikktspace_tangents(P, N, UV)
    assert np.all(np.isfinite(out))
    assert np.allclose(np.linalg.norm(out[..., :3], axis=-1), 1.0, atol=TOL)
    assert np.all(np.isin(out[..., 3], (-1.0, 1.0)))
