"""Baking accuracy against analytic ground truth, self-consistency, and hard cases."""
import numpy as np
import pytest

from pipeline.bake.maps import BakeOptions, LoPolySurface, bake_maps, decode_tangent_space, encode_tangent_space, tangent_basis
from pipeline.compute.queries import HiPolyScene
from pipeline.mesh import Mesh
from pipeline.surface.normals import NormalsOptions, corner_normals
from pipeline.surface.tangents import mikktspace_tangents
from pipeline.surface.uv import UVOptions, unwrap
from tests.shapes import icosphere

AMP, FREQ = 0.02, 3.0  # sine relief: h = AMP sin(2 pi FREQ x) sin(2 pi FREQ z) on [0,1]^2


def relief(x, z):
    return AMP * np.sin(2 * np.pi * FREQ * x) * np.sin(2 * np.pi * FREQ * z)


def relief_normal(x, z):
    k = 2 * np.pi * FREQ
    dhdx = AMP * k * np.cos(k * x) * np.sin(k * z)
    dhdz = AMP * k * np.sin(k * x) * np.cos(k * z)
    n = np.stack([-dhdx, np.ones_like(x), -dhdz], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def grid_mesh(n, height=relief):
    xs = np.linspace(0, 1, n + 1)
    X, Z = np.meshgrid(xs, xs, indexing="ij")
    p = np.stack([X.ravel(), height(X.ravel(), Z.ravel()), Z.ravel()], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return Mesh(p, np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)]))


@pytest.fixture(scope="module")
def sine_scene():
    hi = grid_mesh(300)
    hi_n = corner_normals(hi, NormalsOptions(90)).normals
    with HiPolyScene(hi.positions, hi.faces, processes=1) as scene:
        yield scene, hi_n


def flat_lo():
    """The unit square at y=0 facing +Y, uv = (x, 1 - z) so that +v runs along -Z (right-handed frame)."""
    m = grid_mesh(1, height=lambda x, z: 0 * x)
    pos = m.positions[m.faces]
    uv = np.stack([pos[..., 0], 1 - pos[..., 2]], -1)
    nrm = np.broadcast_to([0.0, 1.0, 0.0], pos.shape).copy()
    return LoPolySurface(pos, nrm, uv, mikktspace_tangents(pos, nrm, uv))


def bilinear(img, uv):
    """Sample an image (row 0 top) at uv like a GPU with clamp-to-edge."""
    res = img.shape[0]
    x = uv[:, 0] * res - 0.5
    y = (1 - uv[:, 1]) * res - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    c = lambda r, q: img[np.clip(r, 0, res - 1), np.clip(q, 0, res - 1)]
    return (c(y0, x0) * (1 - fx) * (1 - fy) + c(y0, x0 + 1) * fx * (1 - fy)
            + c(y0 + 1, x0) * (1 - fx) * fy + c(y0 + 1, x0 + 1) * fx * fy)


def angle_deg(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.einsum("...i,...i->...", a, b), -1, 1)))


def reconstruction_error(maps, n_points=20000, seed=1):
    """Angular error of the bilinearly sampled object-space map against the analytic normal."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform(0.02, 0.98, size=(n_points, 2))
    x, z = uv[:, 0], 1 - uv[:, 1]
    baked = bilinear(maps.normal_object, uv) * 2 - 1
    return angle_deg(baked, relief_normal(x, z))


@pytest.mark.parametrize("mode", ["ray", "closest"])
def test_sine_relief_error_falls_with_resolution(sine_scene, mode):
    scene, hi_n = sine_scene
    errs = []
    for res in (32, 64, 128):
        maps = bake_maps(flat_lo(), scene, hi_n, BakeOptions(res, 1, mode, 0.05, 2, ("normal_object",)))
        e = reconstruction_error(maps)
        errs.append((e.mean(), np.percentile(e, 99)))
    if mode == "ray":
        assert errs[0][0] > errs[1][0] > errs[2][0]
        assert errs[0][1] > errs[2][1]
    # closest point maps a texel to the hi point nearest to it, not the one above it: on slopes that
    # is a resolution-independent offset, so only its bound is asserted
    # stated bounds at 128^2 (ray: vertical rays hit exactly above the texel; closest point drifts on slopes)
    assert errs[2][0] < (0.3 if mode == "ray" else 1.0)
    assert errs[2][1] < (1.0 if mode == "ray" else 3.0)


def test_supersampling_approaches_the_texel_average(sine_scene):
    scene, hi_n = sine_scene
    res = 32
    # analytic texel-average normal, integrated on a fine grid inside every texel
    f = 16
    centres = (np.arange(res * f) + 0.5) / (res * f)
    U, V = np.meshgrid(centres, centres, indexing="xy")
    n = relief_normal(U, 1 - V).reshape(res, f, res, f, 3).mean(axis=(1, 3))  # row = top (v high)
    truth = n[::-1]  # the grid rows above run with v increasing; image rows run with v decreasing
    errs = []
    for spp in (1, 4, 16):
        maps = bake_maps(flat_lo(), scene, hi_n, BakeOptions(res, spp, "ray", 0.05, 2, ("normal_object",)))
        errs.append(angle_deg(maps.normal_object * 2 - 1, truth).mean())
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.25 * errs[0]


def test_height_matches_relief(sine_scene):
    scene, hi_n = sine_scene
    res = 64
    maps = bake_maps(flat_lo(), scene, hi_n, BakeOptions(res, 1, "ray", 0.05, 2, ("height",)))
    c = (np.arange(res) + 0.5) / res
    U, V = np.meshgrid(c, 1 - c, indexing="xy")  # image row r holds v = 1 - (r + 0.5)/res
    truth = relief(U, 1 - V)
    # a 300x300 grid deviates from the sine by at most AMP * (2 pi FREQ / 300)^2 / 4 ~ 2e-5
    assert np.abs(maps.height - truth).max() < 5e-5
    assert maps.stats["height_min"] == pytest.approx(-AMP, abs=1e-3)
    assert maps.stats["ray_misses"] == 0


def test_tangent_encoding_is_the_exact_inverse_of_the_decode():
    rng = np.random.default_rng(3)
    T = rng.normal(size=(1000, 3))
    N = rng.normal(size=(1000, 3))
    sign = np.where(rng.random(1000) < 0.5, -1.0, 1.0)
    n_obj = rng.normal(size=(1000, 3))
    n_obj /= np.linalg.norm(n_obj, axis=1, keepdims=True)
    basis = tangent_basis(T, N, sign)
    back = decode_tangent_space(encode_tangent_space(n_obj, *basis), *basis)
    assert angle_deg(back, n_obj).max() < 1e-5  # arccos resolves ~1e-6 deg near 1 in float64


@pytest.fixture(scope="module")
def sphere_bake():
    hi = icosphere(6, 1.0)
    lo = icosphere(2, 1.0)
    cn = corner_normals(lo, NormalsOptions(60)).normals
    layout = unwrap(lo.positions, lo.faces, cn, UVOptions(256, 4))
    tan = mikktspace_tangents(lo.positions[lo.faces], cn, layout.corner_uvs)
    surface = LoPolySurface(lo.positions[lo.faces], cn, layout.corner_uvs, tan)
    hi_n = corner_normals(hi, NormalsOptions(60)).normals
    with HiPolyScene(hi.positions, hi.faces, processes=1) as scene:
        maps = bake_maps(surface, scene, hi_n, BakeOptions(256, 1, "ray", 0.05, 4, ("normal_tangent", "normal_object", "height")))
    return surface, maps


def test_one_thread_bakes_what_two_do(sphere_bake):
    """Two threads make the dilation map and the maps' background beside the cast (and split the
    rasteriser and the dilation); one runs them in turn: the same maps, bit for bit (ray mode at
    1 spp and 4 spp, closest mode)."""
    surface, _ = sphere_bake
    hi = icosphere(6, 1.0)
    hi_n = corner_normals(hi, NormalsOptions(60)).normals
    with HiPolyScene(hi.positions, hi.faces, processes=1) as scene:
        for spp, mode, cage in ((1, "ray", 0.05), (1, "ray", 0.004), (4, "ray", 0.05), (1, "closest", 0.05)):
            got = [bake_maps(surface, scene, hi_n, BakeOptions(256, spp, mode, cage, 4, ("normal_tangent", "normal_object", "height"),
                                                               threads=threads)) for threads in (1, 2)]
            for name in ("normal_tangent", "normal_object", "height", "coverage", "miss"):
                assert np.array_equal(getattr(got[0], name), getattr(got[1], name)), (spp, mode, name)
            assert got[0].stats["ray_misses"] == got[1].stats["ray_misses"]
            assert cage > 0.01 or got[0].stats["ray_misses"] > 0  # the short cage misses: the fallback ran


def test_sphere_object_normals_are_radial_and_finite(sphere_bake):
    surface, maps = sphere_bake
    from pipeline.bake.texels import interpolate, rasterize_uv

    s = rasterize_uv(surface.corner_uvs, 256)
    p = interpolate(surface.corner_positions, s)
    baked = maps.normal_object[s.pixel[:, 0], s.pixel[:, 1]] * 2 - 1
    # rays along the lo normal hit the true sphere near the radial direction of p
    assert np.percentile(angle_deg(baked, p), 99) < 3.0
    for img in (maps.normal_tangent, maps.normal_object, maps.height):
        assert np.isfinite(img).all()
    # no black (zero-vector) texels inside charts
    assert (np.linalg.norm(maps.normal_tangent[maps.coverage] * 2 - 1, axis=1) > 0.99).all()
    # height: hi sphere is outside the inscribed lo-poly everywhere
    assert maps.height[maps.coverage].min() > -1e-3


def test_sphere_tangent_map_agrees_with_object_map(sphere_bake):
    from pipeline.bake.maps import tangent_object_consistency

    surface, maps = sphere_bake
    q = lambda img: np.round(img * 65535) / 65535  # the 16-bit files
    c = tangent_object_consistency(q(maps.normal_tangent), q(maps.normal_object), surface, 256)
    assert c["mean_deg"] < 0.5 and c["p99_deg"] < 2.0


def test_consistency_from_the_codes_written_is_the_read_back_files(sphere_bake, tmp_path):
    """The images stage judges tangent against object map from the 16-bit codes it wrote
    (textures.write_maps, scale png_code_scale), read in the kernel texel by texel: the same
    figures, to the bit, as from the two files read back; the flags are not taken for each other."""
    from pipeline.bake.maps import tangent_object_consistency
    from pipeline.export.images import png_code_scale, read_image, write_image

    surface, maps = sphere_bake
    tc = write_image(tmp_path / "t.png", maps.normal_tangent, 16)
    oc = write_image(tmp_path / "o.png", maps.normal_object, 16)
    from_files = tangent_object_consistency(read_image(tmp_path / "t.png"), read_image(tmp_path / "o.png"), surface, 256)
    from_codes = tangent_object_consistency(tc, oc, surface, 256, scale=png_code_scale(tc.dtype))
    assert from_codes == from_files and from_files["max_deg"] > 0
    # and the images stage's own figure, from the files it writes
    import dataclasses

    from pipeline.config import AssetSettings
    from pipeline.export.textures import write_maps

    s = dataclasses.replace(AssetSettings(), map_resolution=256, maps=("normal_tangent", "normal_object", "height"))
    textures, metrics = write_maps(tmp_path / "stage", "sphere", maps, surface, s)
    assert metrics["tangent_vs_object"] == tangent_object_consistency(
        read_image(tmp_path / "stage" / textures["normal_map"]), read_image(tmp_path / "stage" / textures["object_normal_map"]),
        surface, 256) == from_files
    # codes read as if they were [0, 1] values would decode to nonsense: far off the real figures
    assert tangent_object_consistency(tc.astype(np.float32), oc.astype(np.float32), surface, 256)["mean_deg"] > 1.0


def test_padding_fills_rings_around_charts(sphere_bake):
    from scipy import ndimage

    _, maps = sphere_bake
    ring = ndimage.binary_dilation(maps.coverage, iterations=4) & ~maps.coverage
    flat = np.array([0.5, 0.5, 1.0])
    # inside the padding the map continues the chart (not the flat background)
    assert (np.abs(maps.normal_tangent[ring] - flat).max(axis=1) > 1e-4).mean() > 0.5


def test_degenerate_uv_triangles_do_not_poison_the_map(sine_scene):
    scene, hi_n = sine_scene
    lo = flat_lo()
    # add a zero-uv-area sliver triangle
    pos = np.concatenate([lo.corner_positions, [[[0.2, 0, 0.2], [0.3, 0, 0.3], [0.25, 0, 0.2]]]])
    nrm = np.concatenate([lo.corner_normals, [[[0, 1.0, 0]] * 3]])
    uv = np.concatenate([lo.corner_uvs, [[[0.5, 0.5]] * 3]])
    surface = LoPolySurface(pos, nrm, uv, mikktspace_tangents(pos, nrm, uv))
    maps = bake_maps(surface, scene, hi_n, BakeOptions(64, 4, "ray", 0.05, 2, ("normal_tangent", "normal_object", "height")))
    for img in (maps.normal_tangent, maps.normal_object, maps.height):
        assert np.isfinite(img).all()


def test_thin_shell_ray_mode_picks_the_near_side():
    # hi: a slab 0.004 thick; lo: its top face. The closest point is always the top, but a ray
    # cage longer than the thickness must still stop at the first (top) hit.
    top = grid_mesh(8, height=lambda x, z: 0.002 + 0 * x)
    bottom = grid_mesh(8, height=lambda x, z: -0.002 + 0 * x)
    faces = np.concatenate([top.faces, bottom.faces[:, ::-1] + top.positions.shape[0]])
    hi = Mesh(np.concatenate([top.positions, bottom.positions]), faces)
    hi_n = corner_normals(hi, NormalsOptions(40)).normals
    with HiPolyScene(hi.positions, hi.faces, processes=1) as scene:
        for mode in ("ray", "closest"):
            maps = bake_maps(flat_lo(), scene, hi_n, BakeOptions(32, 1, mode, 0.01, 2, ("normal_object", "height")))
            n = maps.normal_object[maps.coverage] * 2 - 1
            assert (n[:, 1] > 0.999).all(), mode
            assert np.allclose(maps.height[maps.coverage], 0.002, atol=1e-6)


def test_grazing_and_missing_rays_fall_back_to_closest_point():
    # hi is a small patch; most rays of a big lo quad miss it and must take the closest point
    hi = grid_mesh(4, height=lambda x, z: 0.01 + 0 * x)
    hi = Mesh(hi.positions * [0.3, 1, 0.3], hi.faces)
    hi_n = corner_normals(hi, NormalsOptions(40)).normals
    with HiPolyScene(hi.positions, hi.faces, processes=1) as scene:
        maps = bake_maps(flat_lo(), scene, hi_n, BakeOptions(32, 1, "ray", 0.02, 2, ("normal_object", "height")))
    assert maps.miss[maps.coverage].mean() > 0.8
    assert maps.stats["ray_misses"] > 0
    assert np.isfinite(maps.normal_object).all() and np.isfinite(maps.height).all()


def test_compiled_shading_kernels_match_the_numpy_reference_including_degenerate_frames():
    """kernels.lo_points / kernels.shade against normalize_rows + tangent_basis + encode_tangent_space."""
    from pipeline import constants as C
    from pipeline.bake.maps import normalize_rows
    from pipeline.compute import kernels

    rng = np.random.default_rng(7)
    m_lo, m_hi, k = 50, 80, 4000
    hi_n = rng.normal(size=(m_hi, 3, 3))
    hi_n[0] = 0.0  # a hi triangle with zero normals: falls back to +Z
    lo_pos, lo_n = rng.normal(size=(m_lo, 3, 3)), rng.normal(size=(m_lo, 3, 3))
    lo_t = np.concatenate([rng.normal(size=(m_lo, 3, 3)), rng.choice([-1.0, 1.0], size=(m_lo, 3, 1))], axis=2)
    lo_t[1, :, :3] = lo_n[1]  # T parallel to N: singular basis, encodes +Z
    lo_n[2] = 0.0  # zero lo normal
    tri, lo_tri = rng.integers(0, m_hi, k), rng.integers(0, m_lo, k)
    tri[:50], lo_tri[50:100], lo_tri[100:150] = 0, 1, 2
    bary, lo_bary = rng.dirichlet([1, 1, 1], k), rng.dirichlet([1, 1, 1], k)

    def interp(corner, t, b):
        return np.einsum("kc,kcj->kj", b, corner[t])

    table = np.ascontiguousarray  # (m,3,c) per corner, as bake.corner_table_of
    p, n = np.empty((k, 3)), np.empty((k, 3))
    kernels.lo_points(table(np.concatenate([lo_pos, lo_n], 2)), lo_tri, lo_bary, 0, k, p, n, C.BAKE_MIN_VECTOR_LENGTH)
    assert np.allclose(p, interp(lo_pos, lo_tri, lo_bary), rtol=0, atol=1e-14)
    assert np.allclose(n, normalize_rows(interp(lo_n, lo_tri, lo_bary))[0], rtol=0, atol=1e-14)
    assert (n[100:150] == (0.0, 0.0, 1.0)).all()

    n_obj, n_tan = np.empty((3, k)), np.empty((3, k))
    frame = table(np.concatenate([lo_t, lo_n], 2))
    kernels.shade(np.ascontiguousarray(hi_n.reshape(m_hi, 9)), tri, bary, frame, lo_tri, lo_bary, 0, k, n_obj, n_tan,
                  True, True, C.BAKE_MIN_VECTOR_LENGTH, C.BAKE_MIN_BASIS_DET)
    ref_obj = normalize_rows(interp(hi_n, tri, bary))[0]
    assert np.allclose(n_obj.T, ref_obj, rtol=0, atol=1e-14) and (n_obj.T[:50] == (0.0, 0.0, 1.0)).all()
    t_i = interp(lo_t, lo_tri, lo_bary)
    basis = tangent_basis(t_i[:, :3], interp(lo_n, lo_tri, lo_bary), np.where(t_i[:, 3] >= 0, 1.0, -1.0))
    ref_tan = encode_tangent_space(ref_obj, *basis)
    assert np.allclose(n_tan.T, ref_tan, rtol=0, atol=1e-12)
    assert (n_tan.T[50:150] == (0.0, 0.0, 1.0)).all() and np.isfinite(n_tan).all()

    # the same samples shaded straight into encoded maps, one texel each
    res = 64
    pixel = np.stack(np.divmod(rng.permutation(res * res)[:k], res), axis=1).astype(np.int32)
    img_obj, img_tan = np.full((res * res, 3), -1.0, np.float32), np.full((res * res, 3), -1.0, np.float32)
    hn9 = np.ascontiguousarray(hi_n.reshape(m_hi, 9))
    kernels.shade_into_maps(hn9, tri, bary, 0, frame, lo_tri, lo_bary, pixel, res,
                            0, k, img_obj, img_tan, True, True, C.BAKE_MIN_VECTOR_LENGTH, C.BAKE_MIN_BASIS_DET)
    at = pixel[:, 0] * res + pixel[:, 1]
    assert np.allclose(img_obj[at], (n_obj.T * 0.5 + 0.5).astype(np.float32), rtol=0, atol=0)
    assert np.allclose(img_tan[at], (n_tan.T * 0.5 + 0.5).astype(np.float32), rtol=0, atol=0)
    untouched = np.ones(res * res, bool)
    untouched[at] = False
    assert (img_obj[untouched] == -1).all()

    # one ray chunk's hits [a, b) indexed from 0 (first = a), a miss (tri -1) left unwritten
    a, b = 40, 90
    chunk_tri, chunk_bary = tri[a:b].copy(), bary[a:b].copy()
    chunk_tri[7] = -1
    part_obj, part_tan = np.full_like(img_obj, -1.0), np.full_like(img_tan, -1.0)
    kernels.shade_into_maps(hn9, chunk_tri, chunk_bary, a, frame, lo_tri, lo_bary, pixel, res,
                            a, b, part_obj, part_tan, True, True, C.BAKE_MIN_VECTOR_LENGTH, C.BAKE_MIN_BASIS_DET)
    written = np.zeros(res * res, bool)
    written[at[a:b]] = True
    written[at[a + 7]] = False
    assert (part_obj[written] == img_obj[written]).all() and (part_tan[written] == img_tan[written]).all()
    assert (part_obj[~written] == -1).all() and (part_tan[~written] == -1).all()


def test_compiled_consistency_angles_match_the_numpy_decode():
    """kernels.decode_angles against decode_tangent_space + tangent_basis on random maps and frames."""
    from pipeline import constants as C
    from pipeline.bake.maps import corner_table_of, normalize_rows
    from pipeline.compute import kernels

    rng = np.random.default_rng(11)
    m, k, res = 40, 5000, 32
    lo_t = np.concatenate([rng.normal(size=(m, 3, 3)), rng.choice([-1.0, 1.0], size=(m, 3, 1))], axis=2)
    lo_n = rng.normal(size=(m, 3, 3))
    tmap, omap = rng.random((res, res, 3)), rng.random((res, res, 3))
    pixel = rng.integers(0, res, (k, 2)).astype(np.int32)
    tri = rng.integers(0, m, k).astype(np.int64)
    bary = rng.dirichlet([1, 1, 1], k)
    got = np.empty(k)
    kernels.decode_angles(tmap, omap, False, 1.0, pixel, corner_table_of(np.concatenate([lo_t, lo_n], 2)), tri, bary,
                          C.BAKE_MIN_VECTOR_LENGTH, got)
    t_i = np.einsum("kc,kcj->kj", bary, lo_t[tri])
    n_i = np.einsum("kc,kcj->kj", bary, lo_n[tri])
    decoded = decode_tangent_space(tmap[pixel[:, 0], pixel[:, 1]] * 2 - 1,
                                   *tangent_basis(t_i[:, :3], n_i, np.where(t_i[:, 3] >= 0, 1.0, -1.0)))
    o = normalize_rows(omap[pixel[:, 0], pixel[:, 1]] * 2 - 1)[0]
    want = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", decoded, o), -1, 1)))
    assert np.allclose(got, want, rtol=0, atol=1e-9) and want.max() > 90  # angles of every size


def test_spatial_face_order_bakes_the_same_maps():
    # bake.maps.bake_asset_maps bakes the hi-poly with its triangles in Morton order (memory locality):
    # the surface is the same, so the maps must be too (up to float ties on shared edges).
    from pipeline.mesh.ordering import spatial_face_order

    hi = icosphere(5, 1.0)
    rng = np.random.default_rng(3)
    hi = Mesh(hi.positions, hi.faces[rng.permutation(hi.faces.shape[0])])  # scrambled input order
    order = spatial_face_order(hi.positions, hi.faces)
    assert np.array_equal(np.sort(order), np.arange(hi.faces.shape[0]))
    lo = icosphere(2, 1.0)
    cn = corner_normals(lo, NormalsOptions(60)).normals
    layout = unwrap(lo.positions, lo.faces, cn, UVOptions(128, 4))
    surface = LoPolySurface(lo.positions[lo.faces], cn, layout.corner_uvs,
                            mikktspace_tangents(lo.positions[lo.faces], cn, layout.corner_uvs))
    opts = BakeOptions(128, 1, "ray", 0.05, 4, ("normal_tangent", "normal_object", "height"))
    maps = []
    for faces in (hi.faces, hi.faces[order]):
        m = Mesh(hi.positions, faces)
        with HiPolyScene(m.positions, m.faces, processes=1) as scene:
            maps.append(bake_maps(surface, scene, corner_normals(m, NormalsOptions(60)).normals, opts))
    a, b = maps
    for x, y in ((a.normal_tangent, b.normal_tangent), (a.normal_object, b.normal_object), (a.height, b.height)):
        assert np.abs(x - y).max() < 1e-5
    # neighbouring triangles end up near each other in the order
    c = hi.positions[hi.faces[order]].mean(axis=1)
    scrambled = hi.positions[hi.faces].mean(axis=1)
    step = lambda p: np.linalg.norm(np.diff(p, axis=0), axis=1).mean()
    assert step(c) < 0.2 * step(scrambled)


@pytest.mark.parametrize("name", ["bumpy", "cancelling_normals", "non_manifold", "open_boundary", "inconsistent_winding",
                                  "disconnected_parts", "thin_shell", "zero_area_triangles", "needle_triangles", "cube"])
@pytest.mark.parametrize("crease", [0.0, 35.0, 60.0, 90.0, 180.0])
def test_compiled_hi_preparation_matches_the_mesh_and_normals_modules(name, crease, monkeypatch):
    # bake.maps.bake_asset_maps prepares the hi-poly with bake.spatially_ordered_hi and
    # bake.hi_corner_normals: the same faces and vertices as mesh.spatially_ordered, the same
    # corner normals as normals.corner_normals up to the rounding of the face normals and angles.
    from pipeline.bake.maps import hi_corner_normals, spatially_ordered_hi
    from pipeline.mesh.ordering import spatially_ordered
    from tests import hard_cases as H
    from tests.shapes import cube

    if name == "bumpy":
        p, f = H.bumpy_sphere(3)
    elif name == "cube":
        c = cube()
        p, f = c.positions, c.faces
    else:
        p, f = getattr(H, name)()
    f = np.asarray(f, np.int64)
    f = f[np.random.default_rng(1).permutation(f.shape[0])]  # scrambled input order
    want = spatially_ordered(Mesh(np.asarray(p, np.float64), f))
    import pipeline.bake.maps as B

    monkeypatch.setattr(B, "MIN_SPLIT_SAMPLES", 1)  # these meshes are small: split them anyway
    for threads, dtype in ((1, np.int64), (3, np.uint32)):
        pos, faces = spatially_ordered_hi(p, f, threads, dtype)
        assert faces.dtype == dtype and np.array_equal(pos, want.positions) and np.array_equal(faces, want.faces)
    cn = corner_normals(want, NormalsOptions(crease))
    ref = cn.normals
    for threads in (1, 3):
        got = hi_corner_normals(pos, faces, crease, threads)
        assert got.shape == ref.shape and np.isfinite(got).all()
        assert np.abs(got - ref).max() <= 1e-14, (name, crease, np.abs(got - ref).max())
        # with its smoothing groups: the same normals, and the same partition of the corners
        normals, group = hi_corner_normals(pos, faces, crease, threads, groups=True)
        assert np.array_equal(normals, got) and group.shape == ref.shape[:2]
        pairs = np.unique(np.stack([cn.smooth_group.reshape(-1), group.reshape(-1)], 1), axis=0)
        assert len(pairs) == len(np.unique(cn.smooth_group)) == len(np.unique(group))


@pytest.mark.parametrize("name", ["bumpy", "zero_area_triangles", "needle_triangles", "huge_and_tiny"])
def test_face_normals_angles_are_the_normals_module_s_to_rounding(name):
    # the hi-poly's face terms: compiled, with numpy's arctan2 on threads; a face with an area
    # takes pi minus its first two angles as its third, a face without keeps all three
    from pipeline.bake.maps import face_normals_angles
    from pipeline.surface.normals import face_normals_and_angles
    from tests import hard_cases as H

    p, f = H.bumpy_sphere(3) if name == "bumpy" else getattr(H, name)()
    p, f = np.asarray(p, np.float64), np.asarray(f, np.int64)
    want_unit, valid, want = face_normals_and_angles(p, f)
    for threads in (1, 3):
        unit, angles = face_normals_angles(p, f, threads)
        assert np.abs(unit - want_unit).max() <= 1e-15 and np.array_equal(unit.any(axis=1), valid)
        assert np.abs(angles[:, :2] - want[:, :2]).max() <= 1e-12
        assert np.allclose(angles[valid].sum(axis=1), np.pi, rtol=0, atol=1e-15) or not valid.any()
        assert np.abs(angles[~valid] - want[~valid]).max(initial=0) <= 1e-12
        assert np.abs(angles[:, 2] - want[:, 2]).max() <= 1e-9


def _walked_corner_normals(pos, faces, crease):
    """fan_corner_normals walking every vertex's fan (what hi_corner_normals did before its
    face-order shortcut), with its groups."""
    from pipeline import constants as C
    from pipeline.bake.maps import face_normals_angles
    from pipeline.compute import kernels

    pos, faces = np.ascontiguousarray(pos, np.float64), np.ascontiguousarray(faces)
    m, n = faces.shape[0], pos.shape[0]
    unit, angles = face_normals_angles(pos, faces)
    corners, none = np.empty(3 * m, np.int64), np.empty(0, np.int64)
    off = kernels.vertex_corners(faces, n, corners, none, none)
    out, group = np.empty((m, 3, 3)), np.empty((m, 3), np.int64)
    kernels.fan_corner_normals(faces, unit, angles, off, corners, float(np.cos(np.radians(crease))),
                               C.NORMAL_EPS_SQ, none, 0, n, out, group)
    return out, group


def _record_walks(monkeypatch) -> list:
    """The vertices each fan_corner_normals call walks from now on (None: all of them), appended
    to the returned list as hi_corner_normals calls it."""
    from pipeline.compute import kernels

    walked = []
    walk = kernels.fan_corner_normals

    def recording(*args):
        vertices, v0, v1 = args[7:10]
        walked.append(None if not vertices.size else vertices[v0:v1].copy())
        return walk(*args)

    monkeypatch.setattr(kernels, "fan_corner_normals", recording)
    return walked


def _stacked_fans():
    """Two closed hexagonal fans around one vertex, nearly coplanar (all faces within a degree of
    +z): every face is in the vertex's cone, yet its corners form two smoothing groups."""
    ring = lambda phase, z: [[np.cos(a), np.sin(a), z] for a in np.linspace(0, 2 * np.pi, 7)[:-1] + phase]
    p = np.array([[0.0, 0.0, 0.0]] + ring(0.0, 0.01) + ring(0.5, 0.012))
    f = [[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)] + [[0, 7 + i, 7 + (i + 1) % 6] for i in range(6)]
    return p, np.array(f)


@pytest.mark.parametrize("name", ["bumpy", "non_manifold", "open_boundary", "inconsistent_winding", "cube",
                                  "stacked_fans", "grid"])
@pytest.mark.parametrize("crease", [0.0, 1e-9, 30.0, 89.0, 180.0, 270.0])
def test_hi_corner_normals_take_smooth_fans_in_face_order_with_the_walk_s_values(name, crease, monkeypatch):
    # hi_corner_normals writes a vertex whose whole fan lies in a cone of half the crease angle
    # and is one manifold cycle straight from its vertex normal; every other vertex walks its fan.
    # Either way the normals and the groups are the walk's own, bit for bit.
    from pipeline.bake.maps import hi_corner_normals
    from tests import hard_cases as H
    from tests.shapes import cube

    walked = _record_walks(monkeypatch)

    if name == "bumpy":
        p, f = H.bumpy_sphere(3)
    elif name == "cube":
        c = cube()
        p, f = c.positions, c.faces
    elif name == "stacked_fans":
        p, f = _stacked_fans()
    elif name == "grid":
        p, f = H.grid(12, 1.0, H.wave)
    else:
        p, f = getattr(H, name)()
    f = np.asarray(f, np.int64)
    want, want_group = _walked_corner_normals(p, f, crease)
    for threads in (1, 3):
        walked.clear()
        got, group = hi_corner_normals(p, f, crease, threads, groups=True)
        assert np.array_equal(got, want), (name, crease, np.abs(got - want).max())
        assert np.array_equal(group, want_group)
        if not 0 < crease <= 180:
            assert walked and all(w is None for w in walked)  # no cone: every fan walked
        elif name == "bumpy" and crease >= 30:
            assert walked == []  # smooth and closed: no fan walked
        elif name == "stacked_fans":
            assert 0 in np.concatenate(walked)  # in its cone, but two groups: walked
        elif name in ("open_boundary", "grid"):
            edges = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
            pairs, count = np.unique(edges, axis=0, return_counts=True)
            rim = np.unique(pairs[count == 1])
            assert rim.size and set(rim.tolist()) <= set(np.concatenate(walked).tolist())  # open fans are walked


def _tangled_fan(rng):
    """A closed fan of 3-8 faces around vertex 0, nearly flat (within a degree of +z), with up to two
    random changes that keep it in vertex 0's cone but may break its topology: a chord face (two
    corners sharing a next vertex), a face twice, a face removed (an open fan), a face across a
    spoke (an edge of three faces), a second fan around vertex 0 (two cycles); the faces in a random
    order, each with its corners rotated (the same winding)."""
    k = int(rng.integers(3, 9))
    ring = lambda k, phase, z0: [[np.cos(a), np.sin(a), z0 + 0.005 * rng.random()]
                                 for a in np.linspace(0, 2 * np.pi, k + 1)[:-1] + phase]
    p = [[0.0, 0.0, 0.0]] + ring(k, 0.0, 0.01)
    f = [[0, 1 + i, 1 + (i + 1) % k] for i in range(k)]
    for change in rng.choice(6, int(rng.integers(0, 3)), replace=False):
        if change == 0 and k >= 4:  # chord: 0 -> i -> i + 2
            i = int(rng.integers(k))
            f.append([0, 1 + i, 1 + (i + 2) % k])
        elif change == 1:
            f.append(list(f[int(rng.integers(len(f)))]))
        elif change == 2 and len(f) > 2:
            f.pop(int(rng.integers(len(f))))
        elif change == 3:  # a third face on the spoke 0 - 1, from a new vertex above the ring
            p.append([0.5, -0.3, 0.02])
            f.append([0, len(p) - 1, 1])
        elif change == 4:  # a second closed fan around vertex 0
            j = int(rng.integers(3, 7))
            base = len(p)
            p += ring(j, 0.3, 0.012)
            f += [[0, base + i, base + (i + 1) % j] for i in range(j)]
    f = np.array(f, np.int64)[rng.permutation(len(f))]  # any face order, each face's corners rotated
    shift = rng.integers(0, 3, len(f))[:, None]
    return np.array(p), np.take_along_axis(f, (np.arange(3)[None, :] + shift) % 3, axis=1)


def test_hi_corner_normals_shortcut_matches_the_walk_on_tangled_fans(monkeypatch):
    # fans in their vertex's cone, closed and manifold or tangled in the ways a scan's rare bad
    # vertices are: the shortcut takes the first, the walk the others, and the normals and the
    # groups are the walk's bit for bit either way
    from pipeline.bake.maps import hi_corner_normals

    walked = _record_walks(monkeypatch)
    rng = np.random.default_rng(5)
    taken = left = 0
    for trial in range(300):
        p, f = _tangled_fan(rng)
        want, want_group = _walked_corner_normals(p, f, 30.0)
        walked.clear()
        got, group = hi_corner_normals(p, f, 30.0, 1 + trial % 2, groups=True)
        assert np.array_equal(got, want) and np.array_equal(group, want_group), trial
        centre_walked = any(w is None or 0 in w for w in walked)
        taken += not centre_walked
        left += centre_walked
    assert taken > 50 and left > 50  # both paths were taken for the centre vertex, many times


def test_hi_corner_normals_of_faces_repeating_a_vertex_go_to_the_normals_module():
    from pipeline.bake.maps import hi_corner_normals

    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float64)
    f = np.array([[0, 1, 2], [1, 3, 2], [1, 1, 3]])
    want = corner_normals(Mesh(p, f), NormalsOptions(40.0))
    assert np.array_equal(hi_corner_normals(p, f, 40.0), want.normals)
    normals, group = hi_corner_normals(p, f, 40.0, groups=True)
    assert np.array_equal(normals, want.normals) and np.array_equal(group, want.smooth_group)


def test_a_shared_hi_poly_bakes_what_bake_asset_maps_builds_itself():
    # the lead builds the hi-poly's scene once per asset (bake.prepare_hi_poly) and shares it: the
    # bake from it is the bake bake_asset_maps makes with its own, and the scene stays usable
    from pipeline.bake.maps import prepare_hi_poly
    from pipeline.bake.maps import bake_asset_maps
    from pipeline.config import AssetSettings
    from tests import hard_cases as H

    p, f = H.bumpy_sphere(4)
    hi = Mesh(np.asarray(p, np.float64), np.asarray(f, np.int64))
    lo = icosphere(2, 1.0)
    cn = corner_normals(lo, NormalsOptions(60)).normals
    layout = unwrap(lo.positions, lo.faces, cn, UVOptions(128, 4))
    surface = LoPolySurface(lo.positions[lo.faces], cn, layout.corner_uvs,
                            mikktspace_tangents(lo.positions[lo.faces], cn, layout.corner_uvs))
    s = AssetSettings(map_resolution=128, uv_padding=4)
    alone = bake_asset_maps(hi, surface, s, 2)
    with prepare_hi_poly(hi.positions, hi.faces, s.crease_angle, 2, 1) as shared:
        baked = bake_asset_maps(hi, surface, s, 2, hi_bake=shared)
        near = shared.scene.closest(hi.positions[:50])
        assert near.valid.all() and near.distance.max() < 1e-9
    assert np.array_equal(alone.normal_tangent, baked.normal_tangent)
    assert np.array_equal(alone.normal_object, baked.normal_object)
    assert np.array_equal(alone.miss, baked.miss)


@pytest.mark.parametrize("unit, channels", [(True, 3), (False, 3), (False, 1)])
def test_accumulate_map_is_the_per_texel_sum_normalised_or_mean(unit, channels):
    """The compiled accumulation of several samples per texel gives, bit for bit, np.bincount's sums
    normalised (bake.maps.normalize_rows, its fallback where a sum is zero) or divided by the counts,
    and leaves texels no sample falls in untouched."""
    from pipeline import constants as C
    from pipeline.bake.maps import normalize_rows
    from pipeline.compute import kernels

    rng = np.random.default_rng(1)
    res, k = 64, 20000
    pixel = rng.integers(0, res, (k, 2)).astype(np.int32)
    pixel[:, 0] = np.minimum(pixel[:, 0], res - 2)  # the last row stays empty
    values = rng.normal(size=(channels, k))
    pixel[:40], values[:, :40] = (3, 5), 0.0
    pixel[40:], values[:, 40:] = np.where((pixel[40:] == (3, 5)).all(axis=1)[:, None], (4, 5), pixel[40:]), values[:, 40:]
    scale, offset = (0.5, 0.5) if unit else (1.0, 0.0)
    img = np.full((res * res, channels), -7.0, np.float32)
    kernels.accumulate_map(img, res, pixel, values, unit, scale, offset, C.BAKE_MIN_VECTOR_LENGTH)
    flat = pixel[:, 0].astype(np.int64) * res + pixel[:, 1]
    counts = np.bincount(flat, minlength=res * res)
    cov = np.flatnonzero(counts > 0)
    want = np.full_like(img, -7.0)
    sums = np.stack([np.bincount(flat, weights=values[j], minlength=res * res)[cov] for j in range(channels)], 1)
    want[cov] = (normalize_rows(sums)[0] if unit else sums / counts[cov, None]) * scale + offset
    assert np.array_equal(img, want)
    assert (img[(res - 1) * res:] == -7.0).all()
    if unit:
        assert tuple(img[3 * res + 5]) == (0.5, 0.5, 1.0)  # a zero sum: the fallback (0, 0, 1)


def test_a_few_overlapping_texels_keep_their_first_sample(sine_scene):
    """A flat carrier plus a stray triangle stacked on a corner of its UV square: at one sample per
    texel, the few doubly covered texels keep the carrier's sample (the first) and the whole map is
    baked one sample per texel (stats say how many were dropped), the same maps as the carrier
    alone there; a layout stacked whole (every texel twice) keeps every sample."""
    from pipeline import constants as C
    from pipeline.bake.texels import rasterize_uv

    scene, hi_n = sine_scene
    lo = flat_lo()
    corner = np.array([[[0.0, 0.0], [0.02, 0.0], [0.0, 0.02]]])  # covers a few texels of the lower-left corner
    pos = np.concatenate([lo.corner_positions, lo.corner_positions[:1]])
    nrm = np.concatenate([lo.corner_normals, lo.corner_normals[:1]])
    uv = np.concatenate([lo.corner_uvs, corner])
    stray = LoPolySurface(pos, nrm, uv, mikktspace_tangents(pos, nrm, uv))
    options = BakeOptions(256, 1, "ray", 0.3, 4, ("normal_tangent",))
    alone, got = bake_maps(lo, scene, hi_n, options), bake_maps(stray, scene, hi_n, options)
    samples = rasterize_uv(uv, 256, 1, conservative=True)
    extra = samples.count - int(samples.covered.sum())
    assert 0 < extra <= C.BAKE_STRAY_OVERLAP_FRACTION * samples.count
    assert got.stats["overlap_samples_dropped"] == extra and got.stats["samples"] == alone.stats["samples"]
    assert np.array_equal(got.normal_tangent, alone.normal_tangent)
    stacked = LoPolySurface(*(np.concatenate([a, a]) for a in (lo.corner_positions, lo.corner_normals,
                                                              lo.corner_uvs, lo.corner_tangents)))
    twice = bake_maps(stacked, scene, hi_n, options)
    assert twice.stats["overlap_samples_dropped"] == 0 and twice.stats["samples"] == 2 * twice.stats["texels"]
