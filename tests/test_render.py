"""validator/render.py + validator/scene.py: the headless renderer against analytic answers.

Every scene is synthetic (analytic spheres, a cube, a height-field grid; maps built in numpy),
so each test knows the exact image it should get. One Renderer (one EGL context, the ``renderer``
fixture of tests/conftest.py) is shared by the module; every render goes through ``draw``
(tests/conftest.py) which also checks that no pixel is NaN / Inf.

Tolerances (and why):
- LAMBERT_TOL: a 64 x 128 lat-long sphere is a polyhedron inside the true sphere: the eye ray hits
  it at a slightly different point whose interpolated normal differs from the true one by the
  chord sag (~(pi / 64)^2 / 8 ~ 3e-4 rad), growing towards the silhouette as 1 / cos. Measured:
  1e-4 at the centre, 1.1e-3 where n.v = 0.4, 2.7e-3 at n.v = 0.2, 5.7e-3 at n.v = 0.1; so
  1.5e-3 inside n.v > 0.4 and 1e-2 in the band 0.1 < n.v <= 0.4.
- SAME_IMAGE_TOL = 1e-3: the brief's bound for "renders identically" (flat tangent map vs none,
  object-space map of the geometric normals vs none, tangent map vs its object-space equivalent).
  Map comparisons use pixels with n.v > INNER_FACING: at grazing pixels near the poles the uv
  derivatives are huge, trilinear filtering averages texels of many triangles, and a mipmapped
  normal is no longer the interpolated one (true of any mipmapped normal map, not a decode error).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from tests.conftest import draw, flat_cube  # renderer: the module-scoped fixture of tests/conftest.py
from validator.render import RenderError, assemble, load_source, variant_defines, world_positions
from validator.scene import (
    Camera,
    Effects,
    Light,
    Material,
    RenderMesh,
    cube_face_directions,
    environment_lod,
    gl_rows,
)

LAMBERT_TOL = 1.5e-3
LAMBERT_BAND_TOL = 1e-2
SAME_IMAGE_TOL = 1e-3
INNER_FACING = 0.3


# --------------------------------------------------------------------------- fixtures / helpers


class UVSphere:
    """Unit sphere on a lat-long grid: u = longitude / 2pi (1 - that when mirrored), v = (lat + pi/2) / pi,
    both squeezed into [margin, 1 - margin] so the chart does not touch the map border (a baked
    atlas has dilated padding there; without it clamp-to-edge filtering at the seam, which faces
    the camera, would differ from the interpolated attributes by half a filter footprint).

    Per-vertex analytic normal (= position) and tangent (dP/du normalised, sign +1; mirrored: the
    tangent flips and the sign is -1, so B = sign * cross(N, T) still points north). Degenerate
    pole triangles are dropped. ``texels`` interpolates per-vertex grid values at the texel
    centres of an (h, w) map with the barycentrics of the triangle holding each texel — the
    same affine interpolation the rasteriser does, so a map of interpolated normals reproduces
    the vertex normals exactly (bilinear filtering is exact on affine functions); texels in the
    margin extend the border triangles affinely (the padding a baker's dilation provides).
    """

    def __init__(self, n_lat: int, n_lon: int, mirrored: bool = False, margin: float = 1 / 32):
        self.n_lat, self.n_lon, self.mirrored, self.margin = n_lat, n_lon, mirrored, margin
        lat = np.linspace(-math.pi / 2, math.pi / 2, n_lat + 1)
        lon = np.linspace(0.0, 2 * math.pi, n_lon + 1)
        LAT, LON = np.meshgrid(lat, lon, indexing="ij")
        P = np.stack([np.cos(LAT) * np.sin(LON), np.sin(LAT), np.cos(LAT) * np.cos(LON)], -1)
        T = np.stack([np.cos(LON), np.zeros_like(LON), -np.sin(LON)], -1)
        u = LON / (2 * math.pi)
        sign = 1.0
        if mirrored:
            u, T, sign = 1.0 - u, -T, -1.0
        v = (LAT + math.pi / 2) / math.pi
        uv = margin + (1 - 2 * margin) * np.stack([u, v], -1)
        self.grid = {"P": P, "N": P.copy(), "T": T, "uv": uv}
        idx = np.arange((n_lat + 1) * (n_lon + 1)).reshape(n_lat + 1, n_lon + 1)
        a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
        c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
        faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        flat = P.reshape(-1, 3)
        area = np.linalg.norm(np.cross(flat[faces[:, 1]] - flat[faces[:, 0]], flat[faces[:, 2]] - flat[faces[:, 0]]), axis=1)
        faces = faces[area > 1e-12]
        tangents = np.concatenate([T.reshape(-1, 3), np.full((flat.shape[0], 1), sign)], 1)
        self.mesh = RenderMesh(positions=flat, normals=flat, uvs=self.grid["uv"].reshape(-1, 2), tangents=tangents,
                               indices=faces)
        self.sign = sign

    def texels(self, values: np.ndarray, h: int, w: int) -> np.ndarray:
        """(n_lat+1, n_lon+1, k) grid values -> (h, w, k) at texel centres (row 0 = top, v = 1)."""
        col, row = np.meshgrid(np.arange(w), np.arange(h))
        u = ((col + 0.5) / w - self.margin) / (1 - 2 * self.margin)
        v = (1.0 - (row + 0.5) / h - self.margin) / (1 - 2 * self.margin)
        lon_frac = 1.0 - u if self.mirrored else u
        x, y = lon_frac * self.n_lon, v * self.n_lat
        j = np.clip(np.floor(x).astype(int), 0, self.n_lon - 1)
        i = np.clip(np.floor(y).astype(int), 0, self.n_lat - 1)
        s, t = x - j, y - i
        va, vb, vc, vd = values[i, j], values[i, j + 1], values[i + 1, j + 1], values[i + 1, j]
        lower = (s >= t)[..., None]  # outside the grid this picks the triangle of the nearest border edge
        s, t = s[..., None], t[..., None]
        abc = (1 - s) * va + (s - t) * vb + t * vc
        acd = (1 - t) * va + s * vc + (t - s) * vd
        return np.where(lower, abc, acd)


def bump_tangent_map(h: int, w: int, k: int = 6, amp: float = 0.35) -> np.ndarray:
    """A smooth non-trivial tangent-space map (encoded), tilting +-amp in both x and y."""
    col, row = np.meshgrid(np.arange(w), np.arange(h))
    u, v = (col + 0.5) / w, 1.0 - (row + 0.5) / h
    t = np.stack([amp * np.sin(2 * math.pi * k * u), amp * np.cos(2 * math.pi * k * v / 2), np.ones_like(u)], -1)
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    return (t * 0.5 + 0.5).astype(np.float32)


def head_on_camera(distance: float = 6.0, fov: float = 25.0) -> Camera:
    return Camera(eye=(0.0, 0.0, distance), target=(0.0, 0.0, 0.0), fov_y_deg=fov, near=1.0, far=20.0)


def sphere_rays(cam: Camera, h: int, w: int):
    """Analytic unit sphere at the origin seen by ``cam``: (normal (h,w,3), hit mask, view dir (h,w,3))."""
    r, u, f = cam.basis()
    t = math.tan(math.radians(cam.fov_y_deg) / 2)
    x = ((np.arange(w) + 0.5) / w * 2 - 1) * t * (w / h)
    y = (1 - (np.arange(h) + 0.5) / h * 2) * t
    d = f + x[None, :, None] * r + y[:, None, None] * u
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = np.asarray(cam.eye)
    b = d @ o
    disc = b * b - (o @ o - 1.0)
    hit = disc > 0
    s = -b - np.sqrt(np.where(hit, disc, 0.0))
    p = o + s[..., None] * d
    return p, hit, d


def inner_disc(cam: Camera, h: int, w: int, min_facing: float = INNER_FACING) -> np.ndarray:
    """(h, w) bool: pixels of the analytic unit sphere whose normal is more than acos(min_facing) from grazing."""
    n, hit, d = sphere_rays(cam, h, w)
    return hit & (-(n * d).sum(-1) > min_facing)


def project(cam: Camera, point, h: int, w: int) -> tuple[int, int]:
    """(row, col) of a world point."""
    clip = cam.projection_matrix(w / h) @ cam.view_matrix() @ np.append(np.asarray(point, float), 1.0)
    ndc = clip[:3] / clip[3]
    return int((1 - ndc[1]) / 2 * h), int((ndc[0] + 1) / 2 * w)


# --------------------------------------------------------------------------- context and programs


def test_context_is_headless_egl_llvmpipe(renderer):
    info = renderer.info
    assert "llvmpipe" in info["GL_RENDERER"], info["GL_RENDERER"]
    with open("/proc/self/maps") as f:
        assert "libEGL" in f.read()
    assert renderer.ctx.version_code >= 330


def test_each_define_set_compiles_once(renderer):
    sph = UVSphere(8, 16)
    cam = head_on_camera()
    lights = [Light(direction=(0, 1, 1), casts_shadows=True)]
    variants = [Effects(), Effects(shading="flat"), Effects(shadows=True, pcf_kernel=5)]
    keys = set()
    for eff in variants:
        d = variant_defines(eff, sph.mesh, Material(), lights)
        keys.add(("mesh.vert", "mesh.frag", tuple(sorted(d.items()))))
    before = renderer.cache_stats
    compiled_before = renderer.compile_count
    for _ in range(3):
        for eff in variants:
            draw(renderer, sph.mesh, Material(), cam, lights, eff, size=(32, 32), ground=False)
    after = renderer.cache_stats
    new_keys = set(after) - set(before)
    assert renderer.compile_count - compiled_before == len(new_keys) <= len(variants) + 1  # + the shadow pass
    assert renderer.compile_count == len(after)
    for key in keys:
        assert after[key]["compiles"] == 1
        assert after[key]["hits"] - before.get(key, {"hits": -1})["hits"] >= 2
    assert all(v["compiles"] == 1 for v in after.values())
    # the same define set with the items in another order is the same program
    d = variant_defines(variants[0], sph.mesh, Material(), lights)
    p1 = renderer.program("mesh.vert", "mesh.frag", d)
    p2 = renderer.program("mesh.vert", "mesh.frag", dict(reversed(list(d.items()))))
    assert p1 is p2


def test_shader_assembly_has_version_defines_and_line_directives():
    src = assemble(load_source("mesh.frag"), {"HAS_SHADOWS": "1", "A_B": "2"})
    lines = src.splitlines()
    assert lines[0] == "#version 330 core"
    assert lines[1:3] == ["#define A_B 2", "#define HAS_SHADOWS 1"]
    assert "#line 1 0" in lines and "#line 1 1" in lines  # main file, then the include
    assert not any(line.lstrip().startswith("#include") for line in lines)


def test_effects_validation_and_missing_data_is_refused():
    with pytest.raises(ValueError):
        Effects(shading="gouraud", normal_map="tangent")
    with pytest.raises(ValueError):
        Effects(pcf_kernel=4)
    with pytest.raises(ValueError):
        Effects(parallax="offset", parallax_self_shadow=True)
    sph = UVSphere(4, 8)
    hi = RenderMesh.from_mesh(sph.mesh.positions, sph.mesh.indices)
    with pytest.raises(RenderError):
        variant_defines(Effects(normal_map="tangent"), sph.mesh, Material(), ())
    with pytest.raises(RenderError):
        variant_defines(Effects(normal_map="object"), hi, Material(normal_map=np.ones((2, 2, 3)), normal_map_space="object"), ())
    with pytest.raises(RenderError):
        variant_defines(Effects(shadows=True), sph.mesh, Material(), (Light(),))
    with pytest.raises(RenderError):
        variant_defines(Effects(reflection=True), sph.mesh, Material(), ())
    full = Effects.full(sph.mesh, Material(height_map=np.zeros((4, 4))), [Light(casts_shadows=True)])
    assert full.parallax == "pom" and full.shadows and full.normal_map is None and full.shading == "phong"


# --------------------------------------------------------------------------- shading


def test_lambert_profile_of_a_sphere_lit_head_on(renderer):
    sph = UVSphere(64, 128)
    cam = head_on_camera()
    h = w = 256
    res = draw(renderer, sph.mesh, Material(diffuse=(1, 1, 1), specular=(0, 0, 0)), cam,
               [Light(direction=(0, 0, 1))], Effects(), size=(w, h), ground=False, ambient=(0, 0, 0))
    n, hit, d = sphere_rays(cam, h, w)
    expected = np.clip(n @ np.array([0.0, 0.0, 1.0]), 0, None)
    facing = -(n * d).sum(-1)
    inner = hit & (facing > 0.4) & res.mask
    band = hit & (facing > 0.1) & (facing <= 0.4) & res.mask
    assert inner.sum() > 0.99 * (hit & (facing > 0.4)).sum()
    err = np.abs(res.color[..., 0] - expected)
    assert err[inner].max() < LAMBERT_TOL, err[inner].max()
    assert err[band].max() < LAMBERT_BAND_TOL, err[band].max()
    # coverage = the analytic disc up to the silhouette pixels
    assert abs(int(res.mask.sum()) - int(hit.sum())) < 0.02 * hit.sum()
    # depth: eye-space distance of the front surface at the centre pixel
    assert abs(res.depth[h // 2, w // 2] - 5.0) < 2e-3
    assert np.isinf(res.depth[0, 0])
    p = world_positions(res.depth, cam)
    assert np.abs(np.linalg.norm(p[inner], axis=-1) - 1.0).max() < 2e-3


def test_shading_models(renderer):
    sph = UVSphere(12, 24)
    cam = head_on_camera()
    mat = Material(diffuse=(0.8, 0.6, 0.4), specular=(0, 0, 0))
    light = [Light(direction=(0.3, 0.5, 1.0))]
    out = {s: draw(renderer, sph.mesh, mat, cam, light, Effects(shading=s), size=(128, 128), ground=False)
           for s in ("constant", "flat", "gouraud", "phong")}
    m = out["phong"].mask
    assert np.allclose(out["constant"].color[out["constant"].mask], mat.diffuse, atol=1e-6)
    # flat: one colour per triangle -> far fewer distinct values than per-pixel shading
    n_flat = len(np.unique(out["flat"].color[m][:, 0].round(5)))
    n_phong = len(np.unique(out["phong"].color[m][:, 0].round(5)))
    assert n_flat < 0.5 * sph.mesh.n_triangles < n_phong
    # gouraud and phong agree on a smooth sphere up to interpolation error, and are not identical
    diff = np.abs(out["gouraud"].color - out["phong"].color)[m]
    assert 1e-4 < diff.max() < 0.1


# --------------------------------------------------------------------------- normal maps


def test_flat_tangent_map_renders_like_no_normal_map(renderer):
    sph = UVSphere(24, 48)
    flat = np.broadcast_to(np.array([0.5, 0.5, 1.0], np.float32), (64, 128, 3))
    cam = head_on_camera()
    light = [Light(direction=(0.4, 0.6, 1.0))]
    base = draw(renderer, sph.mesh, Material(shininess=40, specular=(0.3,) * 3), cam, light, Effects(), size=(192, 192))
    mapped = draw(renderer, sph.mesh, Material(shininess=40, specular=(0.3,) * 3, normal_map=flat), cam, light,
                  Effects(normal_map="tangent"), size=(192, 192))
    assert np.abs(base.color - mapped.color).max() < SAME_IMAGE_TOL


@pytest.mark.parametrize("mirrored", [False, True])
def test_object_space_map_of_geometric_normals_renders_like_no_normal_map(renderer, mirrored):
    sph = UVSphere(24, 48, mirrored=mirrored)
    h, w = 256, 512
    n = sph.texels(sph.grid["N"], h, w)  # interpolated, unnormalised: what the rasteriser interpolates
    obj = (n * 0.5 + 0.5).astype(np.float32)
    cam = head_on_camera()
    light = [Light(direction=(0.4, 0.6, 1.0))]
    mat = dict(shininess=40, specular=(0.3,) * 3)
    base = draw(renderer, sph.mesh, Material(**mat), cam, light, Effects(), size=(192, 192), ground=False)
    mapped = draw(renderer, sph.mesh, Material(**mat, normal_map=obj, normal_map_space="object"), cam, light,
                  Effects(normal_map="object"), size=(192, 192), ground=False)
    inner = inner_disc(cam, 192, 192)
    assert np.abs(base.color - mapped.color)[inner].max() < SAME_IMAGE_TOL


@pytest.mark.parametrize("mirrored", [False, True])
def test_tangent_map_decodes_like_its_object_space_equivalent(renderer, mirrored):
    """MikkTSpace decode: n = normalize(t.x T + t.y B + t.z N), B = sign * cross(N, T), unnormalised.

    The object-space map is built in numpy from the tangent map with that formula at every texel
    (the inverse of what a baker does); both must shade the same, on a UV-mirrored sphere too.
    """
    sph = UVSphere(24, 48, mirrored=mirrored)
    h, w = 256, 512
    tmap = bump_tangent_map(h, w)
    t = tmap.astype(np.float64) * 2 - 1
    N = sph.texels(sph.grid["N"], h, w)
    T = sph.texels(sph.grid["T"], h, w)
    B = sph.sign * np.cross(N, T)
    n = t[..., :1] * T + t[..., 1:2] * B + t[..., 2:] * N
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    cam = head_on_camera()
    light = [Light(direction=(0.4, 0.6, 1.0))]
    mat = dict(shininess=40, specular=(0.3,) * 3)
    tan = draw(renderer, sph.mesh, Material(**mat, normal_map=tmap), cam, light, Effects(normal_map="tangent"),
               size=(192, 192), ground=False)
    obj = draw(renderer, sph.mesh, Material(**mat, normal_map=(n * 0.5 + 0.5).astype(np.float32),
                                            normal_map_space="object"),
               cam, light, Effects(normal_map="object"), size=(192, 192), ground=False)
    plain = draw(renderer, sph.mesh, Material(**mat), cam, light, Effects(), size=(192, 192), ground=False)
    assert np.abs(tan.color - plain.color).max() > 0.1  # the map is not trivial
    diff = np.abs(tan.color - obj.color)[inner_disc(cam, 192, 192)]
    assert diff.max() < SAME_IMAGE_TOL, diff.max()


def test_flipping_green_changes_the_image(renderer):
    sph = UVSphere(24, 48)
    tmap = bump_tangent_map(128, 256)
    flipped = tmap.copy()
    flipped[..., 1] = 1.0 - flipped[..., 1]
    cam = head_on_camera()
    light = [Light(direction=(0.4, 0.6, 1.0))]
    a = draw(renderer, sph.mesh, Material(normal_map=tmap), cam, light, Effects(normal_map="tangent"), size=(128, 128))
    b = draw(renderer, sph.mesh, Material(normal_map=flipped), cam, light, Effects(normal_map="tangent"), size=(128, 128))
    diff = np.abs(a.color - b.color)[a.mask]
    assert diff.mean() > 0.01 and diff.max() > 0.1


def test_debug_views(renderer):
    sph = UVSphere(32, 64)
    cam = head_on_camera()
    h = w = 128
    n, hit, d = sphere_rays(cam, h, w)
    inner = hit & (-(n * d).sum(-1) > 0.3)
    res = draw(renderer, sph.mesh, Material(), cam, [], Effects(debug_view="normals"), size=(w, h), ground=False)
    assert np.abs(res.color - (n * 0.5 + 0.5))[inner & res.mask].max() < 0.01
    assert res.normals is None  # only read back on request
    # The normals read back from a lit pass's second colour target are the debug view's, exactly.
    lit = draw(renderer, sph.mesh, Material(), cam, [Light(direction=(0.4, 0.6, 1.0))], Effects(), size=(w, h),
               ground=False, normals=True)
    assert np.array_equal(lit.coverage, res.coverage)
    m = res.mask
    assert np.abs(lit.normals[m] * 0.5 + 0.5 - res.color[m]).max() < 1e-6
    assert np.abs(np.linalg.norm(lit.normals[inner & m], axis=-1) - 1.0).max() < 1e-4
    res = draw(renderer, sph.mesh, Material(), cam, [], Effects(debug_view="uv"), size=(w, h), ground=False)
    lon = np.arctan2(n[..., 0], n[..., 2]) % (2 * math.pi)
    raw = np.stack([lon / (2 * math.pi), np.arcsin(np.clip(n[..., 1], -1, 1)) / math.pi + 0.5], -1)
    uv_expected = sph.margin + (1 - 2 * sph.margin) * raw
    ok = inner & res.mask & (np.abs(n[..., 0]) > 0.05)  # off the u seam (lon = 0 faces the camera)
    assert np.abs(res.color[..., :2] - uv_expected)[ok].max() < 0.01
    assert res.color[..., 2][res.mask].max() == 0.0
    res = draw(renderer, sph.mesh, Material(), cam, [], Effects(debug_view="tangents"), size=(w, h), ground=False)
    t_expected = np.stack([np.cos(lon), np.zeros_like(lon), -np.sin(lon)], -1)
    assert np.abs(res.color - (t_expected * 0.5 + 0.5))[inner & res.mask].max() < 0.02


# --------------------------------------------------------------------------- shadows


def _ray_hits_box(origins, direction, lo, hi):
    """(k,) bool: rays origins + t * direction (t > 0) hit the box [lo, hi]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.asarray(direction, float)
        t0 = (np.asarray(lo) - origins) * inv
        t1 = (np.asarray(hi) - origins) * inv
    tmin = np.nanmax(np.minimum(t0, t1), axis=-1)
    tmax = np.nanmin(np.maximum(t0, t1), axis=-1)
    return (tmax >= np.maximum(tmin, 0.0))


def test_cube_above_ground_shadows_the_ground_under_it_only(renderer):
    cube = flat_cube(1.0)
    light = Light(direction=(0.25, 1.0, 0.15), casts_shadows=True)
    cam = Camera.frame_bbox(np.array([-1.5, -1.5, -1.5]), np.array([1.5, 0.5, 1.5]), 30, 40)
    mat = Material(diffuse=(0.8, 0.8, 0.8), specular=(0, 0, 0))
    size = (256, 256)
    for pcf in (1, 3, 5):
        eff = Effects(shadows=True, pcf_kernel=pcf, shadow_resolution=1024)
        vis = draw(renderer, cube, mat, cam, [light], Effects(shadows=True, pcf_kernel=pcf, shadow_resolution=1024,
                                                               debug_view="shadow"), size=size, ground_offset=1.0)
        lit = draw(renderer, cube, mat, cam, [light], eff, size=size, ground_offset=1.0, ambient=(0.05,) * 3)
        ground = vis.ground > 0.5
        p = world_positions(vis.depth, cam)[ground]
        assert np.abs(p[:, 1] - (-1.5)).max() < 1e-3  # the plane is 1 unit under the cube
        deep = _ray_hits_box(p, light.direction, (-0.45, -0.45, -0.45), (0.45, 0.45, 0.45))
        clear = ~_ray_hits_box(p, light.direction, (-0.56, -0.56, -0.56), (0.56, 0.56, 0.56))
        v = vis.color[..., 0][ground]
        assert deep.sum() > 300, deep.sum()  # a visible patch of ground lies in the umbra
        assert v[deep].max() < 0.02, v[deep].max()
        assert v[clear].min() > 0.98, v[clear].min()
        c = lit.color[..., 0][ground]
        assert c[deep].mean() < 0.25 * c[clear].mean()
        # the lit top face of the cube is not self-shadowed (no acne)
        top = vis.mask & (world_positions(vis.depth, cam)[..., 1] > 0.499)
        assert top.sum() > 100 and vis.color[..., 0][top].min() > 0.98


def test_shadows_off_and_two_casting_lights(renderer):
    cube = flat_cube(1.0)
    cam = Camera.frame_bbox(np.array([-2.0, -0.5, -2.0]), np.array([2.0, 0.5, 2.0]), 0, 50)
    lights = [Light.from_angles(60, 45, casts_shadows=True, color=(0.5,) * 3),
              Light.from_angles(-60, 45, casts_shadows=True, color=(0.5,) * 3)]
    one = draw(renderer, cube, Material(), cam, lights, Effects(shadows=True), size=(128, 128))
    none = draw(renderer, cube, Material(), cam, lights, Effects(), size=(128, 128))
    g = one.ground > 0.5
    darker = (none.color[..., 0] - one.color[..., 0])[g]
    assert (darker > 0.1).sum() > 100 and darker.min() > -1e-5
    assert set(one.timings) >= {"upload", "shadow", "main", "readback", "total"}
    # the passes are timed one after another inside the total (all in milliseconds)
    assert sum(one.timings[k] for k in ("upload", "shadow", "main", "readback")) <= one.timings["total"]


# --------------------------------------------------------------------------- parallax


def _height_grid(n: int, field, scale: float, bias: float, displaced: bool) -> RenderMesh:
    """[-1, 1]^2 grid in XZ facing +Y with u along +X, v along -Z (T = +X, sign +1); optionally displaced."""
    s = np.linspace(0, 1, n + 1)
    U, V = np.meshgrid(s, s, indexing="xy")
    y = field(U, V) * scale + bias if displaced else np.zeros_like(U)
    P = np.stack([U * 2 - 1, y, 1 - 2 * V], -1).reshape(-1, 3)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    N = np.tile([0.0, 1.0, 0.0], (len(P), 1))
    if displaced:
        fn = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
        N = np.zeros_like(P)
        for k in range(3):
            np.add.at(N, F[:, k], fn)
        N /= np.linalg.norm(N, axis=1, keepdims=True)
    T = np.tile([1.0, 0.0, 0.0, 1.0], (len(P), 1))
    return RenderMesh(P, N, np.stack([U, V], -1).reshape(-1, 2), T, F)


def _field(u, v):
    return 0.5 + 0.5 * np.sin(2 * np.pi * 3 * u) * np.cos(2 * np.pi * 2 * v)


def test_parallax_matches_real_displacement(renderer):
    """The uv seen through each parallax mode vs the uv of the actually displaced surface (debug uv)."""
    res = 512
    rows, cols = np.mgrid[0:res, 0:res]
    hmap = _field((cols + 0.5) / res, 1 - (rows + 0.5) / res)  # row 0 = top = v 1
    scale, bias = 0.15, -0.05  # heights in [-0.05, 0.10]: both inward and outward
    mat = Material(height_map=hmap, height_scale=scale, height_bias=bias)
    flat = _height_grid(4, _field, scale, bias, displaced=False)
    real = _height_grid(192, _field, scale, bias, displaced=True)
    cam = Camera.frame_bbox(np.array([-1, -0.2, -1]), np.array([1, 0.2, 1]), 20, 40, ground=False)
    size = (256, 256)
    ref = draw(renderer, real, mat, cam, [], Effects(debug_view="uv"), size=size, ground=False)
    p90 = {}
    for mode in (None, "offset", "steep", "pom"):
        out = draw(renderer, flat, mat, cam, [], Effects(debug_view="uv", parallax=mode, parallax_layers=48),
                   size=size, ground=False)
        both = (ref.coverage > 0.5) & (out.coverage > 0.5)
        err = np.abs(out.color[..., :2] - ref.color[..., :2]).max(-1)[both]
        p90[mode] = float(np.percentile(err, 90))
    assert p90[None] > 0.02  # the height field really moves what is seen
    assert p90["offset"] < 0.6 * p90[None]
    assert p90["steep"] < 0.004
    assert p90["pom"] < 0.001
    assert p90["pom"] <= p90["steep"] < p90["offset"]


def test_parallax_modes_run_and_differ_from_no_parallax(renderer):
    res = 256
    rows, cols = np.mgrid[0:res, 0:res]
    hmap = _field((cols + 0.5) / res, 1 - (rows + 0.5) / res)
    sph = UVSphere(24, 48)
    mat = Material(height_map=hmap, height_scale=0.08, height_bias=-0.04, normal_map=bump_tangent_map(res, res))
    cam = head_on_camera()
    light = [Light.from_angles(70, 10)]
    base = draw(renderer, sph.mesh, mat, cam, light, Effects(normal_map="tangent"), size=(128, 128), ground=False)
    images = {}
    for mode in ("offset", "steep", "pom"):
        for self_shadow in ((False, True) if mode != "offset" else (False,)):
            eff = Effects(normal_map="tangent", parallax=mode, parallax_self_shadow=self_shadow, parallax_layers=16)
            images[mode, self_shadow] = draw(renderer, sph.mesh, mat, cam, light, eff, size=(128, 128), ground=False)
            assert np.abs(images[mode, self_shadow].color - base.color).max() > 0.05, (mode, self_shadow)
    # self-shadowing only darkens
    for mode in ("steep", "pom"):
        d = images[mode, False].color - images[mode, True].color
        assert d.min() > -1e-5 and d.max() > 0.05


# --------------------------------------------------------------------------- reflection


FACE_COLOURS = np.array([[1, 0, 0], [0, 1, 1], [0, 1, 0], [1, 0, 1], [0, 0, 1], [1, 1, 0]], np.float32)  # +X -X +Y -Y +Z -Z


def test_cube_face_directions_follow_the_gl_table():
    d = cube_face_directions(4)
    major = np.argmax(np.abs(d), axis=-1)
    for face in range(6):
        assert (major[face] == face // 2).all()
        assert (np.sign(d[face][..., face // 2]) == (1 if face % 2 == 0 else -1)).all()
    # side faces: row 0 is the top (+Y); +Y face: row 0 is -Z ... (GL t axis)
    assert d[0, 0, 1, 1] > 0 and d[4, 0, 1, 1] > 0 and d[2, 0, 1, 2] < 0
    # +X face: column 0 is +Z (sc = -rz), +Z face: column 0 is -X
    assert d[0, 1, 0, 2] > 0 and d[4, 1, 0, 0] < 0


def test_mirror_sphere_reflects_the_direction_coloured_cube_map(renderer):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=5)
    mesh = RenderMesh.from_mesh(s.vertices, s.faces)
    env = np.repeat(np.repeat(FACE_COLOURS[:, None, None, :], 16, 1), 16, 2)
    mat = Material(diffuse=(0, 0, 0), specular=(0, 0, 0), reflectivity=1.0, environment=env)
    cam = head_on_camera(distance=20.0, fov=8.0)
    h = w = 256
    res = draw(renderer, mesh, mat, cam, [], Effects(reflection=True), size=(w, h), ground=False)
    c = 1 / math.sqrt(2)
    # the normal halfway between the view axis (+Z) and a direction reflects the view ray into it
    for face, normal in ((0, (c, 0, c)), (1, (-c, 0, c)), (2, (0, c, c)), (3, (0, -c, c)), (4, (0, 0, 1))):
        row, col = project(cam, normal, h, w)
        got = res.color[row - 2:row + 3, col - 2:col + 3].reshape(-1, 3)
        assert np.abs(got - FACE_COLOURS[face]).max() < 1e-3, (face, got.mean(0))
    # +X colour on the whole side facing +X (screen right), -X on the left
    n, hit, d = sphere_rays(cam, h, w)
    r = d - 2 * (d * n).sum(-1, keepdims=True) * n
    right = hit & res.mask & (r[..., 0] > np.abs(r[..., 1:]).max(-1) + 0.05)
    left = hit & res.mask & (-r[..., 0] > np.abs(r[..., 1:]).max(-1) + 0.05)
    assert right.sum() > 200 and left.sum() > 200
    assert np.abs(res.color[right] - FACE_COLOURS[0]).max() < 1e-3
    assert np.abs(res.color[left] - FACE_COLOURS[1]).max() < 1e-3
    assert (np.argwhere(right)[:, 1] > w // 2).all()


def test_reflection_lod_follows_shininess_with_mip_levels(renderer):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3)
    mesh = RenderMesh.from_mesh(s.vertices, s.faces)
    level0 = np.full((6, 32, 32, 3), (1.0, 0.0, 0.0), np.float32)
    level1 = np.full((6, 16, 16, 3), (0.0, 1.0, 0.0), np.float32)
    cam = head_on_camera()
    assert environment_lod(1e7, 32, 2) == 0.0 and environment_lod(0.0, 32, 2) == 1.0
    for shininess, colour in ((1e7, (1, 0, 0)), (0.0, (0, 1, 0))):
        mat = Material(diffuse=(0, 0, 0), specular=(0, 0, 0), shininess=shininess, reflectivity=1.0,
                       environment=(level0, level1))
        res = draw(renderer, mesh, mat, cam, [], Effects(reflection=True), size=(64, 64), ground=False)
        assert np.abs(res.color[res.mask] - colour).max() < 1e-4


# --------------------------------------------------------------------------- camera, MSAA, assets, speed


@pytest.mark.parametrize("elevation", [1.0, 15.0, 89.5, 90.0, -30.0])
def test_frame_bbox_keeps_the_asset_in_view(renderer, elevation):
    cube = flat_cube(1.0, centre=(10.0, 5.0, -3.0))
    lo, hi = cube.bounds()
    cam = Camera.frame_bbox(lo, hi, 35.0, elevation)
    res = draw(renderer, cube, Material(), cam, [Light.from_angles(20, 60, casts_shadows=True)],
               Effects(shadows=True), size=(96, 96))
    m = res.mask
    assert m.sum() > 500
    assert not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())  # nothing clipped at the border


def test_msaa_is_optional_and_resolves_coverage(renderer):
    sph = UVSphere(16, 32)
    cam = head_on_camera()
    off = draw(renderer, sph.mesh, Material(), cam, [Light()], Effects(), size=(64, 64), ground=False)
    on = draw(renderer, sph.mesh, Material(), cam, [Light()], Effects(), size=(64, 64), ground=False, samples=4)
    assert set(np.unique(off.coverage)) <= {0.0, 1.0}
    frac = (on.coverage > 0) & (on.coverage < 1)
    assert frac.sum() > 20
    again = draw(renderer, sph.mesh, Material(), cam, [Light()], Effects(), size=(64, 64), ground=False)
    assert np.array_equal(off.color, again.color)  # deterministic without MSAA


def test_usd_asset_round_trip_with_textures(renderer, tmp_path):
    import OpenImageIO as oiio

    from pipeline.export.usd import MaterialSpec, UsdMeshData, read_asset_usd, write_asset_usd

    # a quad facing +Z, uv [0,1]^2; the normal map's top half (v > 0.5) tilts towards +x
    p = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    mesh = UsdMeshData(points=p, face_indices=faces, corner_normals=np.tile([0, 0, 1.0], (2, 3, 1)),
                       corner_uvs=uv[faces], corner_tangents=np.tile([1, 0, 0, 1.0], (2, 3, 1)))
    nm = np.zeros((64, 64, 3), np.float32)
    nm[:] = (0.5, 0.5, 1.0)
    tilt = np.array([0.6, 0.0, 0.8]) * 0.5 + 0.5
    nm[:32] = tilt
    (tmp_path / "textures").mkdir()
    out = oiio.ImageOutput.create(str(tmp_path / "textures" / "n.png"))
    out.open(str(tmp_path / "textures" / "n.png"), oiio.ImageSpec(64, 64, 3, oiio.UINT16))
    out.write_image(nm)
    out.close()
    write_asset_usd(tmp_path / "q.usd", "q", mesh, MaterialSpec(normal_map="textures/n.png", specular=(0, 0, 0)))
    d = read_asset_usd(tmp_path / "q.usd")
    rmesh = RenderMesh.from_usd_dict(d)
    mat = Material.from_usd_dict(d)
    assert mat.normal_map.shape == (64, 64, 3) and abs(mat.normal_map[0, 0, 0] - tilt[0]) < 1e-4
    cam = Camera(eye=(0, 0, 5), target=(0, 0, 0), fov_y_deg=30, near=1, far=10)
    light = [Light(direction=(1, 0, 1))]
    res = draw(renderer, rmesh, mat, cam, light, Effects(normal_map="tangent"), size=(64, 64), ground=False,
               ambient=(0, 0, 0))
    # top of the image = v near 1 = the tilted half, facing the light more
    top, bottom = res.color[20, 32, 0], res.color[44, 32, 0]
    n_top = np.array([0.6, 0, 0.8])
    l = np.array([1, 0, 1]) / math.sqrt(2)
    assert abs(top - 0.7 * n_top @ l) < 2e-3 and abs(bottom - 0.7 * l[2]) < 2e-3
    assert np.array_equal(gl_rows(gl_rows(nm)), nm)


def test_hi_poly_reference_without_uvs(renderer):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3)
    hi = RenderMesh.from_mesh(s.vertices + 100.0, s.faces)  # far from the origin: re-centred for float32
    assert hi.uvs is None and abs(hi.translate[0] - 100.0) < 1e-9
    lo, hi_ = hi.bounds()
    cam = Camera.frame_bbox(lo, hi_, 0, 20)
    res = draw(renderer, hi, Material(), cam, [Light(casts_shadows=True)], Effects(shadows=True), size=(64, 64))
    assert res.mask.sum() > 500 and res.defines["HAS_UV"] == "0"


@pytest.mark.parametrize("case", ["shadows", "two_lights", "reflection", "no_ground"])
def test_deferred_shading_gives_the_forward_image(renderer, case):
    # Dense meshes without maps (the hi-poly reference) are lit per pixel after a surface pass:
    # the same inputs reach the same lighting code, so the images must agree to float rounding.
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4)
    mesh = RenderMesh.from_mesh(s.vertices * [1.0, 0.6, 1.0] + [0.3, 1.0, -0.2], s.faces)
    lo, hi = mesh.bounds()
    cam = Camera.frame_bbox(lo, hi, 30.0, 35.0)
    lights = [Light.from_angles(40, 50, casts_shadows=True)]
    mat, eff, ground = Material(specular=(0.4,) * 3, shininess=24.0), Effects(shadows=True), True
    if case == "two_lights":
        lights += [Light.from_angles(-70, 30, casts_shadows=True, color=(0.3, 0.4, 0.5))]
    elif case == "reflection":
        env = np.random.default_rng(0).uniform(0, 1, (6, 16, 16, 3)).astype(np.float32)
        mat = Material(shininess=50.0, reflectivity=0.6, environment=(env, env[:, ::2, ::2]))
        eff = Effects(shadows=True, reflection=True)
    elif case == "no_ground":
        ground = False
    fwd = draw(renderer, mesh, mat, cam, lights, eff, size=(160, 128), ground=ground, normals=True, deferred=False)
    dfr = draw(renderer, mesh, mat, cam, lights, eff, size=(160, 128), ground=ground, normals=True, deferred=True)
    assert fwd.mask.sum() > 2000 and (fwd.ground > 0.5).sum() > (1000 if ground else -1)
    for a, b in ((fwd.coverage, dfr.coverage), (fwd.ground, dfr.ground), (fwd.depth, dfr.depth), (fwd.normals, dfr.normals)):
        assert np.array_equal(a, b)
    assert np.abs(fwd.color - dfr.color).max() < 1e-5
    # not deferrable: a debug view or a normal map is always drawn forward
    from validator.render import deferrable

    assert not deferrable(Effects(debug_view="normals")) and deferrable(Effects(shadows=True))


def test_shadow0_of_a_lit_render_is_the_shadow_debug_view(renderer):
    # The shadow check reads light 0's shadow-map visibility from the candidate's own render
    # instead of drawing the "shadow" debug view: the two must agree texel for texel.
    cube = flat_cube(1.0)
    lo, hi = cube.bounds()
    cam = Camera.frame_bbox(lo, hi, 25.0, 40.0)
    lights = [Light.from_angles(50, 35, casts_shadows=True), Light.from_angles(-60, 60, casts_shadows=True, color=(0.4,) * 3)]
    lit = draw(renderer, cube, Material(), cam, lights, Effects(shadows=True), size=(128, 128), normals=True)
    dbg = draw(renderer, cube, Material(), cam, lights, Effects(shadows=True, debug_view="shadow"), size=(128, 128))
    assert np.array_equal(lit.coverage, dbg.coverage) and np.array_equal(lit.ground, dbg.ground)
    seen = (lit.coverage + lit.ground) > 0.5
    assert np.abs(lit.shadow0[seen] - dbg.color[..., 0][seen]).max() < 1e-6
    assert (lit.shadow0[seen] < 0.5).sum() > 200  # the cube's shadow is in it
    unshadowed = draw(renderer, cube, Material(), cam, lights, Effects(), size=(128, 128), normals=True)
    assert (unshadowed.shadow0[seen] == 1.0).all()


def _texture_level(tex, level: int, shape: tuple) -> np.ndarray:
    """Mip ``level`` of a float 2D texture read back through glGetTexImage (moderngl's read(level)
    knows only the levels its own build_mipmaps made)."""
    import ctypes

    from validator.render import _GL, _GL_FLOAT, _GL_FLOAT_FORMATS, _GL_TEXTURE_2D

    gl = _GL.lib()
    gl.glGetTexImage.argtypes = [ctypes.c_uint, ctypes.c_int, ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p]
    out = np.empty(shape, np.float32)
    tex.use(location=0)
    gl.glGetTexImage(_GL_TEXTURE_2D, level, _GL_FLOAT_FORMATS[1 if len(shape) == 2 else shape[2]][1], _GL_FLOAT,
                     out.ctypes.data)
    assert gl.glGetError() == 0
    return out


def test_a_mip_chain_texture_is_deleted_with_its_release(renderer):
    """_texture_2d's power-of-two textures are GL names of the renderer's own, wrapped as external
    textures (which moderngl never deletes): their release() deletes the name, once."""
    import ctypes

    from validator.render import _GL, _texture_2d

    gl = _GL.lib()
    gl.glIsTexture.restype = ctypes.c_ubyte
    tex = _texture_2d(renderer.ctx, np.ones((8, 8, 3), np.float32))
    name = tex.glo
    assert tex.size == (8, 8) and gl.glIsTexture(name) == 1
    tex.release()
    assert gl.glIsTexture(name) == 0
    tex.release()  # a second release is a no-op
    assert gl.glGetError() == 0


@pytest.mark.parametrize("shape", [(64, 64, 3), (32, 128), (16, 4, 4)])
def test_uploaded_mip_chain_is_the_one_gl_generates(renderer, shape):
    """Power-of-two textures get their mip levels from box_mip_chain instead of glGenerateMipmap:
    every level of the uploaded chain equals the driver's own within float rounding (1 ulp of 1)."""
    from validator.render import _texture_2d, box_mip_chain

    rng = np.random.default_rng(3)
    image = rng.random(shape).astype(np.float32)
    comps = 1 if image.ndim == 2 else image.shape[2]
    ours = _texture_2d(renderer.ctx, image)
    theirs = renderer.ctx.texture((shape[1], shape[0]), comps, np.ascontiguousarray(image[::-1]).tobytes(), dtype="f4")
    theirs.build_mipmaps()
    chain = box_mip_chain(image[::-1])
    assert len(chain) == int(math.log2(max(shape[:2]))) + 1 and chain[-1].shape[:2] == (1, 1)
    try:
        for level, want in enumerate(chain):
            got = _texture_level(ours, level, want.shape)
            assert np.array_equal(got, want)
            assert np.abs(got - _texture_level(theirs, level, want.shape)).max() <= 2.0 ** -23
    finally:
        ours.release()
        theirs.release()
