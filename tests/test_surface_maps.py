"""Maps read at the hi-poly hits (pipeline/bake/surface_maps.py): base colour from vertex colours
and from textures (bilinear in linear space, wrap modes), through bake_maps, the spatial order of
prepare_hi_poly and the images stage; ambient occlusion against the closed form of a floor beside
a wall, converging as the rays grow, exactly 1 on open flat ground."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.bake.maps import BakeOptions, LoPolySurface, bake_maps, prepare_hi_poly
from pipeline.compute.surface_kernels import hemisphere_directions
from pipeline.mesh import Mesh
from pipeline.mesh.appearance import (WRAP_CLAMP, WRAP_MIRROR, WRAP_REPEAT, Appearance, SurfaceTexture,
                                      linear_to_srgb, srgb_to_linear)
from pipeline.surface.tangents import mikktspace_tangents
from tests.shapes import grid


def flat_lo(size: float = 1.0):
    """The square [0, size]^2 at y = 0 facing +Y, uv = (x, 1 - z) / size."""
    pos = np.array([[[0, 0, 0], [0, 0, 1], [1, 0, 1]], [[0, 0, 0], [1, 0, 1], [1, 0, 0]]], float) * size
    uv = np.stack([pos[..., 0], size - pos[..., 2]], -1) / size
    nrm = np.broadcast_to([0.0, 1.0, 0.0], pos.shape).copy()
    return LoPolySurface(pos, nrm, uv, mikktspace_tangents(pos, nrm, uv))


def texel_centres(res: int):
    """(res, res, 2) (x, z) on the flat lo-poly at each texel centre (row 0 = top = v 1 = z 0)."""
    c = (np.arange(res) + 0.5) / res
    return np.stack(np.meshgrid(c, c, indexing="xy"), -1)  # [row, col] = (x = col, z = row)


def bake(hi: Mesh, options: BakeOptions, appearance=None, lo=None):
    with prepare_hi_poly(hi.positions, hi.faces, 90.0, 2, 1, appearance) as h:
        return bake_maps(lo or flat_lo(), h.scene, h.normals, options, hi_positions=h.positions, hi_faces=h.faces,
                         appearance=h.appearance)


def colour_field(p):
    """A linear RGB field, affine in x and z: vertex colours reproduce it exactly by interpolation."""
    return np.stack([0.1 + 0.8 * p[:, 0], 0.9 - 0.7 * p[:, 2], np.full(len(p), 0.25)], 1)


def test_vertex_colour_transfer_is_the_interpolated_field():
    hi = grid(24)
    rgba = np.concatenate([colour_field(hi.positions), np.ones((hi.n_vertices, 1))], 1).astype(np.float32)
    look = Appearance(hi.faces.copy(), rgba)
    res = 32
    for spp in (1, 4):  # the fused cast at one sample per texel, the gathered hits at four
        baked = bake(hi, BakeOptions(resolution=res, samples_per_texel=spp, maps=("base_color",), padding=2,
                                     cage_distance=0.1), look)
        xz = texel_centres(res)
        want = colour_field(np.stack([xz[..., 0], np.zeros((res, res)), xz[..., 1]], -1).reshape(-1, 3))
        got = baked.base_color.reshape(-1, 3)
        inside = baked.coverage.reshape(-1)
        tol = 1e-5 if spp == 1 else 1e-3  # supersamples average an affine field to its centre value
        assert np.abs(got[inside] - want[inside]).max() < tol
        assert baked.base_color.shape == (res, res, 3) and "warnings" not in baked.stats


def test_base_color_into_a_map_equals_the_values_and_their_mean():
    from pipeline.bake.surface_maps import base_color_into, base_color_values

    hi = grid(24)
    rgba = np.concatenate([colour_field(hi.positions), np.ones((hi.n_vertices, 1))], 1).astype(np.float32)
    look = Appearance(hi.faces.copy(), rgba)
    rng = np.random.default_rng(3)
    k, res = 40000, 256  # over MIN_SPLIT_SAMPLES: two parts on two threads
    tri = rng.integers(0, hi.n_triangles, k).astype(np.int32)
    bary = rng.dirichlet((1, 1, 1), k)
    flat = rng.choice(res * res, k, replace=False)  # one hit per texel, in no order
    pixel = np.stack([flat // res, flat % res], 1).astype(np.int32)
    values = base_color_values(look, tri, bary, threads=2)
    for threads in (1, 2):
        img = np.full((res * res, 3), -1.0, np.float32)
        mean = base_color_into(look, tri, bary, pixel, img, threads)
        assert np.array_equal(img[flat], values.T.astype(np.float32))
        assert (img[np.setdiff1d(np.arange(res * res), flat)] == -1).all()  # no other texel written
        assert np.allclose(mean, values.mean(axis=1), rtol=0, atol=1e-12)
    with pytest.raises(ValueError):
        base_color_into(look, tri, bary, pixel[:-1], img, 1)


def reference_sample(texels, u, v, wrap_s, wrap_t):
    """Bilinear sample (numpy) with the texel taps decoded from sRGB first."""
    h, w = texels.shape[:2]
    lin = srgb_to_linear(texels[..., :3] / 255.0)
    x, y = u * w - 0.5, (1 - v) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]

    def wrap(i, n, mode):
        if mode == WRAP_CLAMP:
            return np.clip(i, 0, n - 1)
        if mode == WRAP_MIRROR:
            p = np.mod(i, 2 * n)
            return np.where(p < n, p, 2 * n - 1 - p)
        return np.mod(i, n)

    def tap(dy, dx):
        return lin[wrap(y0 + dy, h, wrap_t), wrap(x0 + dx, w, wrap_s)]

    return (tap(0, 0) * (1 - fx) * (1 - fy) + tap(0, 1) * fx * (1 - fy) + tap(1, 0) * (1 - fx) * fy
            + tap(1, 1) * fx * fy)


@pytest.mark.parametrize("wrap", [(WRAP_REPEAT, WRAP_REPEAT), (WRAP_CLAMP, WRAP_MIRROR), (WRAP_MIRROR, WRAP_CLAMP)])
def test_texture_transfer_samples_bilinearly_in_linear_space_with_wrap_modes(wrap):
    hi = grid(4)
    # hi-poly UVs run past [0, 1] (from -0.75 to 1.75 across the square): the wrap modes decide
    uv = np.stack([hi.positions[:, 0], 1 - hi.positions[:, 2]], 1) * 2.5 - 0.75
    texels = np.random.default_rng(5).integers(0, 256, (5, 3, 4)).astype(np.uint8)
    look = Appearance(hi.faces.copy(), None, uv, np.zeros(hi.n_vertices, np.int32),
                      (SurfaceTexture(texels, (1.0, 0.5, 1.0, 1.0), *wrap),))
    res = 40
    baked = bake(hi, BakeOptions(resolution=res, maps=("base_color",), padding=1, cage_distance=0.1), look)
    xz = texel_centres(res).reshape(-1, 2)
    want = reference_sample(texels, xz[:, 0] * 2.5 - 0.75, (1 - xz[:, 1]) * 2.5 - 0.75, *wrap)
    want[:, 1] *= 0.5  # the factor (linear)
    inside = baked.coverage.reshape(-1)
    assert np.abs(baked.base_color.reshape(-1, 3)[inside] - want[inside]).max() < 1e-5


def test_texture_filter_blends_linear_values_not_srgb_codes():
    # halfway between a black and a white texel is linear 0.5 (sRGB code 188), not code 128
    hi = grid(1)
    texels = np.array([[[0, 0, 0, 255], [255, 255, 255, 255]]], np.uint8)  # 1 x 2
    uv = np.full((hi.n_vertices, 2), 0.5)  # every hit reads u = 0.5: the two texel centres' midpoint
    look = Appearance(hi.faces.copy(), None, uv, np.zeros(hi.n_vertices, np.int32),
                      (SurfaceTexture(texels, wrap_s=WRAP_CLAMP, wrap_t=WRAP_CLAMP),))
    baked = bake(hi, BakeOptions(resolution=8, maps=("base_color",), padding=1, cage_distance=0.1), look)
    assert np.allclose(baked.base_color[baked.coverage], 0.5, atol=1e-6)
    assert round(float(linear_to_srgb(0.5)) * 255) == 188


def test_base_color_without_appearance_warns_and_bakes_nothing():
    baked = bake(grid(2), BakeOptions(resolution=8, maps=("normal_tangent", "base_color"), cage_distance=0.1))
    assert baked.base_color is None and baked.normal_tangent is not None
    assert any("base_color not baked" in w for w in baked.stats["warnings"])


# ------------------------------------------------------------ ambient occlusion
REACH = 0.5


def floor_and_wall() -> Mesh:
    """Floor y = 0 (x in [0, 2.5], z in [-1, 2], facing +Y) meeting a wall x = 0 (y in [0, 1.5],
    facing +X): for points of the unit square, further than REACH from every other edge."""
    fl = np.array([[0, 0, -1], [0, 0, 2], [2.5, 0, 2], [2.5, 0, -1]], float)
    wall = np.array([[0, 0, -1], [0, 1.5, -1], [0, 1.5, 2], [0, 0, 2]], float)
    p = np.concatenate([fl, wall])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    return Mesh(p, f)


def wall_ao(d: np.ndarray, reach: float) -> np.ndarray:
    """Cosine-weighted unoccluded fraction on the floor at distance d from an (effectively
    infinite) wall, rays up to ``reach``: a ray's projection on the floor is uniform on the unit
    disk (Malley), and it meets the wall within reach iff that projection's component towards
    the wall exceeds a = d / reach: the disk's circular segment beyond a, over pi."""
    a = np.clip(d / reach, 0.0, 1.0)
    return 1.0 - (np.arccos(a) - a * np.sqrt(1.0 - a * a)) / math.pi


def test_cosine_directions_are_unit_upper_and_cosine_distributed():
    out = np.empty((4096, 3))
    hemisphere_directions(4096, 0.37, 0.81, out)
    assert np.allclose(np.linalg.norm(out, axis=1), 1.0) and (out[:, 2] >= 0).all()
    assert out[:, 2].mean() == pytest.approx(2 / 3, abs=1e-3)  # E[cos] of a cosine-weighted hemisphere
    assert np.abs(out[:, :2].mean(axis=0)).max() < 1e-2


def test_ao_converges_to_the_wall_closed_form_and_is_one_in_the_open():
    hi, res = floor_and_wall(), 48
    xz = texel_centres(res)
    want = wall_ao(xz[..., 0], REACH)
    errors = []
    for rays in (4, 16, 64, 256):
        baked = bake(hi, BakeOptions(resolution=res, maps=("ao",), padding=1, cage_distance=0.1, ao_rays=rays,
                                     ao_distance=REACH))
        inside = baked.coverage
        errors.append(float(np.abs(baked.ao[inside] - want[inside]).mean()))
        open_ground = inside & (xz[..., 0] > REACH + 1.0 / res)
        assert (baked.ao[open_ground] == 1.0).all()  # nothing within reach: every ray free
        assert baked.stats["ao_rays_per_sample"] == rays
    assert errors[0] > errors[1] > errors[2] > errors[3], errors
    assert errors[-1] < 0.01, errors
    # against the wall half the hemisphere is blocked
    assert baked.ao[inside & (xz[..., 0] < 1.0 / res)].mean() == pytest.approx(0.5, abs=0.05)


def test_ao_needs_its_distance():
    from pipeline.errors import BakeError

    with pytest.raises(BakeError, match="ao_distance"):
        bake(grid(2), BakeOptions(resolution=8, maps=("ao",), cage_distance=0.1))


# ------------------------------------------------------------ end to end: files, manifest, USD
def test_build_bakes_colour_and_ao_files_wired_in_usd(tmp_path, capsys):
    import json

    import trimesh
    from pxr import Usd, UsdShade

    from lopoly.cli import main
    from pipeline.export.images import image_colorspace, read_image
    from pipeline.export.usd import read_asset_usd, validate_usd

    src = tmp_path / "in"
    src.mkdir()
    ball = trimesh.creation.icosphere(subdivisions=4)
    # linear red-to-blue along y, stored as 8-bit sRGB codes in the PLY
    t = (ball.vertices[:, 1] + 1) / 2
    lin = np.stack([1 - t, np.full_like(t, 0.2), t], 1)
    codes = np.round(linear_to_srgb(lin) * 255).astype(np.uint8)
    ball.visual.vertex_colors = np.concatenate([codes, np.full((len(codes), 1), 255, np.uint8)], 1)
    ball.export(src / "ball.ply")
    trimesh.creation.box().export(src / "plain.ply")
    (src / "assets.toml").write_text(
        '[defaults]\ntarget_triangles = 200\nmap_resolution = 64\nmaps = ["normal_tangent", "base_color", "ao", "bent_normal", "thickness", '
        '"curvature"]\nao_rays = 16\n')
    out = tmp_path / "out"
    assert main(["build", str(src), "-o", str(out), "--jobs", "1", "--quiet"]) == 0
    capsys.readouterr()
    manifest = json.loads((out / "manifest.json").read_text())["assets"]
    # the box has no colours: a warning, no base colour file, and still its AO
    assert manifest["plain"]["status"] == "warning"
    assert any("base_color not baked" in w for w in manifest["plain"]["warnings"])
    assert not (out / "plain" / "plain_base_color.png").exists() and (out / "plain" / "plain_ao.png").exists()
    assert manifest["ball"]["status"] == "ok", manifest["ball"]["warnings"]
    assert manifest["ball"]["bake"]["base_color_source"]["vertex_colors"] is True

    folder = out / "ball"
    colour = read_image(folder / "ball_base_color.png")
    assert image_colorspace(folder / "ball_base_color.png") == "srgb_rec709_scene"
    ao = read_image(folder / "ball_ao.png")
    assert ao.ndim == 2 or ao.shape[2] == 1
    assert np.allclose(ao, 1.0, atol=1.5 / 255)  # a convex ball occludes nothing
    # the colours span the field's range: red at one pole, blue at the other, decoded from sRGB
    lin_img = srgb_to_linear(colour[..., :3]).reshape(-1, 3)
    assert lin_img[:, 0].max() > 0.9 and lin_img[:, 2].max() > 0.9
    assert np.abs(lin_img[:, 1] - 0.2).max() < 0.02
    assert validate_usd(folder / "ball.usd") == []

    info = read_asset_usd(folder / "ball.usd")
    base = info["textures"]["base_color"]
    assert base["file"] == "./ball_base_color.png" and base["sourceColorSpace"] == "sRGB"
    assert info["textures"]["occlusion"]["file"] == "./ball_ao.png"
    assert info["textures"]["occlusion"]["sourceColorSpace"] == "raw"
    assert info["textures"]["thickness"]["file"] == "./ball_thickness.png"
    assert manifest["ball"]["bake"]["thickness_reach"] > 0
    # curvature: a texture whose scale / bias turn the 8-bit value into H (1 / object units)
    curv = info["textures"]["curvature"]
    span = manifest["ball"]["bake"]["curvature_range"]
    assert curv["file"] == "./ball_curvature.png" and curv["sourceColorSpace"] == "raw"
    assert curv["scale"][0] == pytest.approx(2 * span) and curv["bias"][0] == pytest.approx(-span)
    assert manifest["ball"]["bake"]["curvature_range_relative"] > 0
    curv_img = read_image(folder / "ball_curvature.png")
    assert np.median(curv_img) > 0.5  # a convex ball: bright
    bent = info["textures"]["bent_normal"]
    assert bent["file"] == "./ball_bent_normal.png" and bent["sourceColorSpace"] == "raw"
    assert bent["scale"] == (2.0, 2.0, 2.0, 1.0) and bent["bias"] == (-1.0, -1.0, -1.0, 0.0)
    # on a convex ball nothing blocks: the bent normal is the surface normal, (0, 0, 1) in tangent space
    bent_img = read_image(folder / "ball_bent_normal.png") * 2 - 1
    assert np.median(bent_img[..., 2]) > 0.99
    # the validator reads every one of these textures (resolves, reads, square, channels)
    main(["validate", str(out), "--report", str(tmp_path / "report")])
    capsys.readouterr()
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    text = json.dumps(report)
    assert "missing_texture" in text  # the texture-file findings are there ...
    for kind in ("base_color", "occlusion", "bent_normal", "thickness", "curvature"):
        assert f"{kind}: ./ball_" in text, kind  # ... each of the new textures read ("kind: file ok")
    assert "texture unusable = 1" not in text and "not loaded" not in text
    stage = Usd.Stage.Open(str(folder / "ball.usd"))
    surf = next(UsdShade.Shader(p) for p in stage.Traverse() if p.GetName() == "PreviewSurface")
    src_diffuse = surf.GetInput("diffuseColor").GetConnectedSources()[0][0]
    assert src_diffuse.source.GetPrim().GetName() == "BaseColorTexture" and src_diffuse.sourceName == "rgb"
    src_occ = surf.GetInput("occlusion").GetConnectedSources()[0][0]
    assert src_occ.source.GetPrim().GetName() == "OcclusionTexture" and src_occ.sourceName == "r"


def wall_bent_direction(d: float, reach: float) -> np.ndarray:
    """The bent normal (mean free direction) on the floor at distance d from the wall of
    ``floor_and_wall``, object space: the cosine-weighted directions are uniform on the unit disk
    in projection (Malley), the wall blocks those whose component towards it (-x) exceeds
    d / reach; the mean of the free ones, by a fine grid over the disk."""
    g = (np.arange(1200) + 0.5) / 600 - 1
    px, pz = np.meshgrid(g, g)
    inside = px ** 2 + pz ** 2 < 1
    free = inside & (px > -d / reach)
    up = np.sqrt(np.clip(1 - px ** 2 - pz ** 2, 0, 1))
    v = np.array([px[free].mean(), up[free].mean(), pz[free].mean()])
    return v / np.linalg.norm(v)


def test_bent_normals_lean_away_from_the_wall_as_the_closed_form_says():
    from pipeline.bake.maps import decode_tangent_space

    hi, res, lo = floor_and_wall(), 24, flat_lo()
    baked = bake(hi, BakeOptions(resolution=res, maps=("bent_normal", "ao"), padding=1, cage_distance=0.1, ao_rays=256,
                                 ao_distance=REACH), lo=lo)
    xz = texel_centres(res)
    inside = baked.coverage
    t = baked.bent_normal[inside].reshape(-1, 3) * 2 - 1
    T = np.broadcast_to(lo.corner_tangents[0, 0, :3], t.shape)
    N = np.broadcast_to(lo.corner_normals[0, 0], t.shape)
    B = lo.corner_tangents[0, 0, 3] * np.cross(N, T)
    got = decode_tangent_space(t, T, B, N)
    columns = {x: wall_bent_direction(x, REACH) for x in np.unique(xz[..., 0][inside])}
    want = np.array([columns[x] for x in xz[..., 0][inside]])
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", got, want), -1, 1)))
    assert angle.mean() < 1.0 and angle.max() < 4.0, (angle.mean(), angle.max())
    near = xz[..., 0][inside] < 0.1
    assert (got[near, 0] > 0.3).all()  # beside the wall they lean away from it, towards +x
    assert baked.ao is not None and baked.stats["ao_rays_per_sample"] == 256


def slab(h: float) -> Mesh:
    """Two parallel planes h apart, facing out: y = 0 (up) and y = -h (down), x, z in [-2, 3]."""
    top = np.array([[-2, 0, -2], [-2, 0, 3], [3, 0, 3], [3, 0, -2]], float)
    p = np.concatenate([top, top - [0, h, 0]])
    return Mesh(p, np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]]))


def slab_thickness(h: float, reach: float) -> float:
    """Mean of min(h / cos, reach) / reach over cosine-weighted directions into a slab of
    thickness h (cos has density 2 cos): with a = h / reach <= 1, a^2 + 2 a (1 - a) = 2a - a^2."""
    a = min(h / reach, 1.0)
    return 2 * a - a * a


def test_thickness_of_a_slab_converges_to_the_closed_form():
    res, errors = 24, []
    for rays in (4, 16, 64, 256):
        baked = bake(slab(0.2), BakeOptions(resolution=res, maps=("thickness",), padding=1, cage_distance=0.1,
                                            ao_rays=rays, ao_distance=REACH))
        inside = baked.coverage
        errors.append(float(np.abs(baked.thickness[inside] - slab_thickness(0.2, REACH)).mean()))
        assert baked.stats["thickness_reach"] == REACH
    assert errors[0] > errors[1] > errors[2] > errors[3], errors
    assert errors[-1] < 0.005, errors
    # a slab thicker than the reach: every ray runs its full reach
    thick = bake(slab(0.8), BakeOptions(resolution=res, maps=("thickness",), padding=1, cage_distance=0.1,
                                        ao_rays=16, ao_distance=REACH))
    assert (thick.thickness[thick.coverage] == 1.0).all()


@pytest.mark.parametrize("spp", [1, 4])
def test_the_new_maps_change_no_other_map(spp):
    """Asking for base colour, AO, bent normals and thickness keeps the hits: the normal and height
    maps are bit-identical to a bake without them."""
    from tests.test_bake import grid_mesh

    hi = grid_mesh(40)  # the sine relief
    look = Appearance(hi.faces.copy(), np.ones((hi.n_vertices, 4), np.float32))
    old = ("normal_tangent", "normal_object", "height")
    runs = [bake(hi, BakeOptions(resolution=32, samples_per_texel=spp, maps=maps, padding=2, cage_distance=0.05,
                                 ao_rays=8, ao_distance=0.2), look)
            for maps in (old, old + ("base_color", "ao", "bent_normal", "thickness"))]
    for name in ("normal_tangent", "normal_object", "height", "coverage", "miss"):
        assert np.array_equal(getattr(runs[0], name), getattr(runs[1], name)), name
    assert runs[0].ao is None and runs[1].ao is not None and runs[1].thickness is not None


# ------------------------------------------------------------ curvature
def sphere_lo(radius: float):
    """A coarse icosphere of ``radius`` as the lo-poly, xatlas-free: each face its own uv cell."""
    import trimesh

    from pipeline.surface.normals import NormalsOptions, corner_normals

    ball = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    m = len(ball.faces)
    side = int(math.ceil(math.sqrt(m)))
    cell = np.array([[0.1, 0.1], [0.9, 0.1], [0.1, 0.9]])
    uv = np.array([(cell + [i % side, i // side]) / side for i in range(m)])
    pos = ball.vertices[ball.faces]
    nrm = corner_normals(Mesh(ball.vertices, ball.faces), NormalsOptions(180.0)).normals
    return LoPolySurface(pos, nrm, uv, mikktspace_tangents(pos, nrm, uv))


def test_mean_curvature_of_a_sphere_is_one_over_r_and_convex_positive():
    import trimesh

    from pipeline.bake.surface_maps import vertex_mean_curvature

    for r in (0.01, 1.0, 100.0):
        ball = trimesh.creation.icosphere(subdivisions=4, radius=r)
        h = vertex_mean_curvature(ball.vertices, ball.faces)
        assert np.abs(h * r - 1.0).max() < 1e-4, (r, np.abs(h * r - 1.0).max())
        inside_out = vertex_mean_curvature(ball.vertices, ball.faces[:, ::-1])  # normals inwards: concave
        assert np.abs(inside_out * r + 1.0).max() < 1e-4


def test_mean_curvature_of_a_torus_follows_the_closed_form_and_changes_sign():
    """Torus with R = 1.5, r = 1: H = (R + 2 r cos t) / (2 r (R + r cos t)), from +0.7 on the outer
    equator to -0.5 on the inner one (a saddle there: concave across, convex around)."""
    import trimesh

    from pipeline.bake.surface_maps import vertex_mean_curvature

    big, small = 1.5, 1.0
    torus = trimesh.creation.torus(major_radius=big, minor_radius=small, major_sections=128, minor_sections=64)
    h = vertex_mean_curvature(torus.vertices, torus.faces)
    cos_t = (np.hypot(torus.vertices[:, 0], torus.vertices[:, 1]) - big) / small
    want = (big + 2 * small * cos_t) / (2 * small * (big + small * cos_t))
    assert np.abs(h - want).max() < 0.01 and np.abs(h - want).mean() < 0.002
    assert h[cos_t > 0.99].min() > 0.68 and h[cos_t < -0.99].max() < -0.45  # the sign follows the surface


def test_mean_curvature_of_an_open_tube_is_one_over_2r_up_to_its_boundary():
    """An open cylinder of radius 2 (no caps): H = 1 / (2 r) = 0.25 everywhere, the boundary rings
    taking their interior neighbours' value."""
    from pipeline.bake.surface_maps import vertex_mean_curvature

    rings, sections, radius = 12, 96, 2.0
    a = np.arange(sections) * 2 * np.pi / sections
    pos = np.array([[radius * np.cos(t), y, -radius * np.sin(t)] for y in np.linspace(0, 3, rings) for t in a])
    faces = []
    for i in range(rings - 1):
        for j in range(sections):
            p, q = i * sections + j, i * sections + (j + 1) % sections
            faces += [[p, q, q + sections], [p, q + sections, p + sections]]
    faces = np.array(faces)
    normal = np.cross(pos[faces[:, 1]] - pos[faces[:, 0]], pos[faces[:, 2]] - pos[faces[:, 0]])
    outward = np.einsum("ij,ij->i", normal, pos[faces].mean(axis=1) * [1, 0, 1]) > 0
    assert outward.all()
    h = vertex_mean_curvature(pos, faces)
    assert np.abs(h - 0.25).max() < 1e-3, np.abs(h - 0.25).max()


def test_curvature_map_of_a_sphere_is_scale_invariant():
    import trimesh

    maps = []
    for r in (1.0, 100.0):
        ball = trimesh.creation.icosphere(subdivisions=5, radius=r)
        hi = Mesh(np.asarray(ball.vertices), np.asarray(ball.faces))
        baked = bake(hi, BakeOptions(resolution=64, maps=("curvature",), padding=1, cage_distance=0.05 * r),
                     lo=sphere_lo(r))
        inside = baked.coverage
        assert baked.stats["curvature_range"] * r == pytest.approx(1.0, abs=1e-3)
        # the bbox diagonal of a sphere is 2 sqrt(3) r: the range relative to it is 2 sqrt(3)
        assert baked.stats["curvature_range_relative"] == pytest.approx(2 * math.sqrt(3), rel=1e-3)
        assert (baked.curvature[inside] > 0.99).all()  # H = R everywhere: the top of the encoding
        assert (baked.curvature >= 0.5).all()  # padding copies covered texels, beyond it flat (0.5)
        maps.append(baked.curvature)
    assert np.abs(maps[0] - maps[1]).max() < 1e-4


def test_curvature_map_encodes_sign_and_flat_is_half():
    """A flat grid bakes 0.5 everywhere; the encoding puts -R .. R on 0 .. 1 (saturating beyond);
    the hit's curvature is the vertex curvature blended by its barycentrics (the torus: at face
    centroids, the mean of the face's three vertices, negative on the inner equator)."""
    import trimesh

    from pipeline.bake.surface_maps import curvature_encode

    flat = bake(grid(6), BakeOptions(resolution=16, maps=("curvature",), padding=1, cage_distance=0.1))
    assert np.allclose(flat.curvature, 0.5)
    torus = trimesh.creation.torus(major_radius=1.5, minor_radius=1.0, major_sections=96, minor_sections=48)
    values = np.array([-1.0, -0.25, 0.0, 0.25, 0.7, 3.0])
    assert np.allclose(curvature_encode(values, 0.7), [0.0, 0.5 - 0.25 / 1.4, 0.5, 0.5 + 0.25 / 1.4, 1.0, 1.0])
    from pipeline.bake.surface_maps import curvature_values, vertex_mean_curvature

    h = vertex_mean_curvature(torus.vertices, torus.faces)
    tri = np.arange(len(torus.faces))
    at_centroids = curvature_values(h, torus.faces, tri, np.full((len(tri), 3), 1 / 3))
    assert np.allclose(at_centroids, h[torus.faces].mean(axis=1))
    assert at_centroids.min() < -0.45 and at_centroids.max() > 0.65


# ------------------------------------------------------------ ao_origin
def test_ao_from_the_lo_poly_equals_ao_from_the_hits_when_they_coincide():
    """The flat lo-poly lies on the floor of ``floor_and_wall``: its texel points are the hits and
    its normal their facet's, so both origins cast the same rays (up to the rounding of the two
    interpolations)."""
    hi, res = floor_and_wall(), 32
    runs = {origin: bake(hi, BakeOptions(resolution=res, maps=("ao", "bent_normal"), padding=1, cage_distance=0.1,
                                         ao_rays=64, ao_distance=REACH, ao_origin=origin))
            for origin in ("hi", "lo")}
    inside = runs["hi"].coverage
    assert np.abs(runs["hi"].ao[inside] - runs["lo"].ao[inside]).max() <= 1 / 64  # one ray of 64 at most
    assert np.abs(runs["hi"].ao[inside] - runs["lo"].ao[inside]).mean() < 1e-3
    assert np.abs(runs["hi"].bent_normal[inside] - runs["lo"].bent_normal[inside]).mean() < 1e-3


def test_ao_from_the_lo_poly_sees_the_relief_above_it():
    """A sine relief over the flat lo-poly at its mean height: from the lo-poly's texel points,
    the relief standing above the lo-poly blocks the rays (AO near 0), while from the hits on it
    the same texels see the sky; where the relief dips below, the lo-poly's points stand above the
    valley and see at least as much sky as the hits at its bottom."""
    from tests.test_bake import grid_mesh

    amp = 0.03

    def relief(x, z):
        return amp * np.sin(2 * np.pi * 2 * x) * np.sin(2 * np.pi * 2 * z)

    hi, res = grid_mesh(96, relief), 48
    runs = {origin: bake(hi, BakeOptions(resolution=res, maps=("ao", "height"), padding=1, cage_distance=0.1,
                                         ao_rays=64, ao_distance=0.2, ao_origin=origin))
            for origin in ("hi", "lo")}
    inside = runs["hi"].coverage
    height = runs["hi"].height
    above = inside & (height > 0.3 * amp)  # the hi-poly stands above the lo-poly here
    below = inside & (height < -0.3 * amp)
    assert above.sum() > 100 and below.sum() > 100
    assert runs["lo"].ao[above].max() < 0.05 and runs["hi"].ao[above].mean() > 0.8
    assert runs["lo"].ao[below].mean() > runs["hi"].ao[below].mean() + 0.02
    assert np.array_equal(runs["hi"].height, runs["lo"].height)  # the origin changes no other map


def test_ao_origin_is_checked():
    from pipeline.errors import BakeError

    with pytest.raises(BakeError, match="ao_origin"):
        bake(grid(2), BakeOptions(resolution=8, maps=("ao",), cage_distance=0.1, ao_distance=0.5, ao_origin="mid"))


def test_mean_curvature_agrees_with_pymeshlab():
    """pymeshlab's discrete mean curvature (VCG, the same Meyer et al. operator and sign): on the
    torus to 1e-4, on a jittered bumpy sphere (obtuse triangles) to 1 % of |H| on average (the
    two differ at a few vertices in how an obtuse corner's area and the normal are taken)."""
    import pymeshlab
    import trimesh

    from pipeline.bake.surface_maps import vertex_mean_curvature

    def theirs(v, f):
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(np.asarray(v, np.float64), np.asarray(f, np.int32)))
        ms.compute_scalar_by_discrete_curvature_per_vertex(curvaturetype=0)  # 0: mean curvature
        return ms.current_mesh().vertex_scalar_array()

    torus = trimesh.creation.torus(major_radius=1.5, minor_radius=1.0, major_sections=128, minor_sections=64)
    assert np.abs(vertex_mean_curvature(torus.vertices, torus.faces) - theirs(torus.vertices, torus.faces)).max() < 1e-4
    ball = trimesh.creation.icosphere(subdivisions=4)
    rng = np.random.default_rng(3)
    v = ball.vertices * (1 + 0.05 * np.sin(5 * ball.vertices[:, :1])) + rng.normal(0, 0.004, ball.vertices.shape)
    h, q = vertex_mean_curvature(v, ball.faces), theirs(v, ball.faces)
    assert np.abs(h - q).mean() < 0.01 * np.abs(q).mean()
    assert np.mean(np.sign(h) == np.sign(q)) > 0.999
