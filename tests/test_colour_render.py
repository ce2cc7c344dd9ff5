"""Colour in the renders (validator/render.py, shaders/mesh.frag): base-colour maps, occlusion maps and
vertex colours against analytic answers, the hi-poly reference's vertex colours, and the render
detector that judges a candidate's base colour through the renders (rendered_base_color).

The analytic scene: a 2 x 2 quad in the z = 0 plane facing the camera head-on, lit by one white
directional light along +z (n.l = 1 everywhere), no specular, no ground: every covered pixel is
exactly ``albedo * (ambient * occlusion + 1)``.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.mesh.appearance import SRGB_TO_LINEAR, linear_to_srgb, srgb_to_linear
from tests.conftest import draw
from validator.render import RenderError, coloured, variant_defines
from validator.scene import (Camera, Effects, Light, Material, RenderMesh, decode_base_color, decode_occlusion,
                             srgb_declared)

AMBIENT = (0.25, 0.25, 0.25)
LIGHT = Light(direction=(0.0, 0.0, 1.0), color=(1.0, 1.0, 1.0))
# float32 shading against float64 arithmetic
TOL = 2e-6


def quad(colors=None) -> RenderMesh:
    p = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float64)
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)
    t = np.tile([1.0, 0.0, 0.0, 1.0], (4, 1))
    return RenderMesh(positions=p, normals=n, uvs=uv, tangents=t, indices=np.array([[0, 1, 2], [0, 2, 3]]),
                      colors=colors)


CAMERA = Camera(eye=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0), fov_y_deg=40.0, near=1.0, far=10.0)


def plain(**kw) -> Material:
    return Material(diffuse=(0.8, 0.8, 0.8), specular=(0.0, 0.0, 0.0), shininess=0.0, **kw)


def render(renderer, mesh, material, effects=Effects(), ambient=AMBIENT, lights=(LIGHT,)):
    return draw(renderer, mesh, material, CAMERA, lights, effects, size=(64, 64), ground=False, ambient=ambient)


def inner(res) -> np.ndarray:
    """(k, 3) colours of the pixels well inside the quad (the quad spans about +-20 px of the centre)."""
    return res.color[16:48, 16:48].reshape(-1, 3)


def codes_texture(codes, h: int = 8, w: int = 8) -> np.ndarray:
    """(h, w, 3) raw texels of 8-bit codes, as read_image gives an 8-bit file."""
    return np.broadcast_to(np.asarray(codes, np.float32) / 255.0, (h, w, 3)).copy()


def test_decode_base_color_decodes_srgb_once_and_applies_scale_bias():
    raw = codes_texture((200, 100, 50))
    got = decode_base_color(raw, "sRGB")
    assert np.array_equal(got[0, 0], SRGB_TO_LINEAR[[200, 100, 50]].astype(np.float32))
    assert np.allclose(decode_base_color(raw, "raw")[0, 0], np.array([200, 100, 50]) / 255.0)
    assert np.allclose(decode_base_color(raw, "auto")[0, 0], got[0, 0])  # 8-bit colour file: sRGB
    half = decode_base_color(raw, "sRGB", scale=(0.5, 0.5, 0.5, 1.0), bias=(0.1, 0.0, 0.0, 0.0))
    assert np.allclose(half[0, 0], got[0, 0] * 0.5 + np.array([0.1, 0.0, 0.0]), atol=1e-7)
    grey = decode_base_color(raw[..., :1], "raw")
    assert grey.shape == (8, 8, 3) and np.allclose(grey[0, 0], 200 / 255.0)
    assert srgb_declared(None) and srgb_declared("sRGB") and not srgb_declared("RAW")
    occ = decode_occlusion(np.full((4, 4, 1), 0.25, np.float32), scale=(2.0, 1, 1, 1), bias=(0.1, 0, 0, 0))
    assert occ.shape == (4, 4) and np.allclose(occ, 0.6)


def test_base_color_map_renders_the_analytic_lambert_value(renderer):
    """A uniform sRGB texture: every pixel is decode(code) * (ambient + n.l), decoded exactly once."""
    codes = (200, 100, 50)
    albedo = SRGB_TO_LINEAR[list(codes)]
    mat = plain(base_color_map=decode_base_color(codes_texture(codes), "sRGB"))
    res = render(renderer, quad(), mat)
    assert res.defines["HAS_BASE_COLOR_MAP"] == "1" and res.defines["HAS_OCCLUSION_MAP"] == "0"
    px = inner(res)
    want = albedo * (AMBIENT[0] + 1.0)
    assert np.abs(px - want).max() < TOL, (px[0], want)
    # neither the raw codes (not decoded) nor a second decode, nor the material's constant (red channel)
    for wrong in (codes[0] / 255.0, srgb_to_linear(albedo[0]), 0.8):
        assert np.abs(px[:, 0] - wrong * (AMBIENT[0] + 1.0)).min() > 0.2
    # the unlit albedo view shows the decoded texel itself
    view = render(renderer, quad(), mat, Effects(debug_view="albedo"))
    assert np.abs(inner(view) - albedo).max() < TOL


def test_base_color_map_orientation_follows_the_uv_convention(renderer):
    """Top rows of the texture (v = 1) land at the top of the image; left columns (u = 0) at the left."""
    tex = np.zeros((8, 8, 3), np.float32)
    tex[:4, :, 0] = 1.0  # top half red
    tex[4:, :, 2] = 1.0  # bottom half blue
    tex[:, :4, 1] = 0.5  # left half some green
    res = render(renderer, quad(), plain(base_color_map=tex), Effects(debug_view="albedo"))
    c = res.color
    assert np.allclose(c[20, 20], (1.0, 0.5, 0.0), atol=1e-5)   # top-left
    assert np.allclose(c[44, 44], (0.0, 0.0, 1.0), atol=1e-5)   # bottom-right
    assert np.allclose(c[20, 44], (1.0, 0.0, 0.0), atol=1e-5)   # top-right
    assert np.allclose(c[44, 20], (0.0, 0.5, 1.0), atol=1e-5)   # bottom-left


def test_occlusion_scales_the_ambient_term_only(renderer):
    albedo = np.array([0.6, 0.4, 0.2], np.float32)
    base = np.broadcast_to(albedo, (8, 8, 3)).copy()
    occ = np.full((8, 8), 0.5, np.float32)
    lit_ao = inner(render(renderer, quad(), plain(base_color_map=base, occlusion_map=occ)))
    lit = inner(render(renderer, quad(), plain(base_color_map=base)))
    # exactly half the ambient contribution is gone; the direct light is untouched
    assert np.abs((lit - lit_ao) - 0.5 * AMBIENT[0] * albedo).max() < TOL
    assert np.abs(lit_ao - albedo * (0.5 * AMBIENT[0] + 1.0)).max() < TOL
    ambient_only = inner(render(renderer, quad(), plain(base_color_map=base, occlusion_map=occ), lights=()))
    assert np.abs(ambient_only - 0.5 * AMBIENT[0] * albedo).max() < TOL
    direct_only = render(renderer, quad(), plain(base_color_map=base, occlusion_map=occ), ambient=(0.0, 0.0, 0.0))
    assert np.abs(inner(direct_only) - albedo).max() < TOL
    # without a base-colour map the occlusion scales the constant's ambient the same way
    const = inner(render(renderer, quad(), plain(occlusion_map=occ), lights=()))
    assert np.abs(const - 0.5 * AMBIENT[0] * 0.8).max() < TOL


def test_occlusion_scales_the_environment_reflection(renderer):
    env = np.full((6, 4, 4, 3), 0.5, np.float32)
    mat = Material(diffuse=(0.0, 0.0, 0.0), specular=(0.0, 0.0, 0.0), shininess=0.0, reflectivity=1.0,
                   environment=env, occlusion_map=np.full((8, 8), 0.5, np.float32))
    res = render(renderer, quad(), mat, Effects(reflection=True), ambient=(0.0, 0.0, 0.0))
    assert np.abs(inner(res) - 0.25).max() < TOL
    res = render(renderer, quad(), mat.without_occlusion(), Effects(reflection=True), ambient=(0.0, 0.0, 0.0))
    assert np.abs(inner(res) - 0.5).max() < TOL


def test_vertex_colours_are_the_albedo(renderer):
    colors = np.array([[0.2, 0.4, 0.6]] * 4)
    res = render(renderer, quad(colors), plain())
    assert res.defines["HAS_VERTEX_COLOR"] == "1"
    assert np.abs(inner(res) - colors[0] * (AMBIENT[0] + 1.0)).max() < TOL
    # interpolated across the triangles: a left-right ramp in red, as the rasteriser interpolates it
    ramp = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 0, 0]], np.float64)
    res = render(renderer, quad(ramp), plain(), Effects(debug_view="albedo"))
    row = res.color[32, :, 0]
    covered = res.mask[32]
    assert np.all(np.diff(row[covered]) > 0) and row[covered][0] < 0.05 and row[covered][-1] > 0.95


def test_colour_free_variants_are_the_uncoloured_define_set(renderer):
    mesh = quad()
    d = variant_defines(Effects(), mesh, plain(), (LIGHT,))
    assert {d[k] for k in ("HAS_BASE_COLOR_MAP", "HAS_OCCLUSION_MAP", "HAS_VERTEX_COLOR")} == {"0"}
    assert not coloured(d)
    # a constant base-colour map equal to the diffuse constant renders the very same bits
    const = render(renderer, mesh, plain())
    mapped = render(renderer, mesh, plain(base_color_map=np.full((4, 4, 3), np.float32(0.8))))
    assert np.array_equal(const.color, mapped.color)
    # colour data on a mesh without uvs, or under per-vertex lighting, is refused
    no_uv = RenderMesh(positions=mesh.positions, normals=mesh.normals, uvs=None, tangents=None, indices=mesh.indices)
    with pytest.raises(RenderError):
        variant_defines(Effects(), no_uv, plain(base_color_map=np.ones((2, 2, 3))), ())
    with pytest.raises(RenderError):
        variant_defines(Effects(shading="gouraud"), quad(np.ones((4, 3)) * 0.5), plain(), ())


@pytest.mark.parametrize("data", ["vertex_colours", "maps", "both"])
def test_deferred_shading_carries_the_albedo_and_occlusion(renderer, data):
    """Dense meshes are lit after a surface pass: their albedo and occlusion reach the lighting
    through the G-buffer, giving the forward image (shadows, ground and a second light included)."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4)
    p = np.asarray(s.vertices)
    colors = 0.5 + 0.4 * np.stack([np.sin(3 * p[:, 0]), np.cos(2 * p[:, 1]), np.sin(p[:, 2] + 1)], 1)
    uv = np.stack([0.5 + 0.45 * p[:, 0], 0.5 + 0.45 * p[:, 1]], 1)
    mesh = RenderMesh(positions=p, normals=p, uvs=uv, tangents=None, indices=s.faces,
                      colors=None if data == "maps" else colors)
    u, v = np.meshgrid(np.linspace(0, 1, 32), np.linspace(0, 1, 32))
    maps = dict(base_color_map=np.stack([u, v, 1 - u], -1), occlusion_map=0.3 + 0.7 * v) if data != "vertex_colours" else {}
    mat = Material(specular=(0.3,) * 3, shininess=20.0, **maps)
    lo, hi = mesh.bounds()
    cam = Camera.frame_bbox(lo, hi, 30.0, 35.0)
    lights = [Light.from_angles(40, 50, casts_shadows=True), Light.from_angles(-70, 30, color=(0.3, 0.4, 0.5))]
    fwd = draw(renderer, mesh, mat, cam, lights, Effects(shadows=True), size=(160, 128), deferred=False)
    dfr = draw(renderer, mesh, mat, cam, lights, Effects(shadows=True), size=(160, 128), deferred=True)
    assert fwd.mask.sum() > 2000 and np.array_equal(fwd.coverage, dfr.coverage)
    assert np.abs(fwd.color - dfr.color).max() < 1e-5
    # and the colour data is really drawn: the plain material's image differs
    plain_mesh = RenderMesh(positions=p, normals=p, uvs=uv, tangents=None, indices=s.faces)
    grey = draw(renderer, plain_mesh, Material(specular=(0.3,) * 3, shininess=20.0), cam, lights, Effects(shadows=True),
                size=(160, 128), deferred=True)
    assert np.abs(grey.color - dfr.color)[dfr.mask].mean() > 0.05


# --------------------------------------------------------------------------- the hi-poly reference


def coloured_box(path):
    """A PLY box subdivided, its vertex colours red on the +x half and blue on the -x half (sRGB codes)."""
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0)).subdivide().subdivide()
    x = np.asarray(box.vertices)[:, 0]
    codes = np.where(x[:, None] > 0, [[230, 40, 40, 255]], [[40, 40, 230, 255]]).astype(np.uint8)
    box.visual.vertex_colors = codes
    box.export(path)
    return box


def test_reference_carries_and_draws_the_hi_polys_vertex_colours(renderer, tmp_path):
    from validator.inputs import load_reference

    coloured_box(tmp_path / "box.ply")
    ref = load_reference(tmp_path / "box.ply", "Y", 30.0, cache_dir=str(tmp_path / "cache"))
    assert ref.render.colors is not None and not ref.textured and not ref.cached
    red, blue = SRGB_TO_LINEAR[[230, 40, 40]], SRGB_TO_LINEAR[[40, 40, 230]]
    x = ref.render.positions[:, 0] + ref.render.translate[0]
    assert np.allclose(ref.render.colors[x > 0.01], red, atol=1e-6)
    assert np.allclose(ref.render.colors[x < -0.01], blue, atol=1e-6)
    again = load_reference(tmp_path / "box.ply", "Y", 30.0, cache_dir=str(tmp_path / "cache"))
    assert again.cached and np.array_equal(again.render.colors, ref.render.colors)
    assert again.plain_render.colors is None and np.array_equal(again.plain_render.positions, again.render.positions)
    cam = Camera(eye=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0), fov_y_deg=30.0, near=1.0, far=10.0)
    res = draw(renderer, ref.render, plain(), cam, (), Effects(debug_view="albedo"), size=(64, 64), ground=False)
    assert np.allclose(res.color[32, 22], blue, atol=1e-5) and np.allclose(res.color[32, 42], red, atol=1e-5)


def test_uncoloured_reference_is_welded_as_before(tmp_path):
    """No colours: one GPU vertex per smoothing group, no colour attribute (the colourless program)."""
    import trimesh

    from pipeline.mesh.load import load_mesh
    from pipeline.surface.normals import NormalsOptions, corner_normals
    from validator.inputs import load_reference

    trimesh.creation.icosphere(subdivisions=2).export(tmp_path / "ball.ply")
    ref = load_reference(tmp_path / "ball.ply", "Y", 30.0, cache_dir="none")
    assert ref.render.colors is None and ref.plain_render is ref.render
    mesh, _ = load_mesh(tmp_path / "ball.ply", "Y")
    groups = corner_normals(mesh, NormalsOptions(30.0)).smooth_group
    assert ref.render.positions.shape[0] == np.unique(groups).size


FACTOR = (153 / 255, 1.0, 1.0, 1.0)  # linear RGBA (glTF baseColorFactor; trimesh keeps it in 8 bits)


def textured_plate(path):
    """A 2 x 2 plate (a 4 x 4 grid, z = 0, facing +z) whose uvs run over [0, 2] in u (the texture
    twice across) and [0, 1] in v, with an 8 x 8 RGBA texture (left half red, right half green) times
    baseColorFactor FACTOR; written as .glb (its sampler: REPEAT)."""
    import trimesh
    from PIL import Image

    n = 5
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1)
    uv = np.stack([(x.ravel() + 1.0), (y.ravel() + 1.0) / 2.0], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    texels = np.zeros((8, 8, 4), np.uint8)
    texels[:, :4] = (220, 30, 30, 255)
    texels[:, 4:] = (30, 180, 90, 255)
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(texels, "RGBA"),
                                                   baseColorFactor=list(FACTOR))
    mesh = trimesh.Trimesh(verts, faces, process=False, visual=trimesh.visual.TextureVisuals(uv=uv, material=material))
    mesh.export(path)
    return texels


def test_reference_draws_the_hi_polys_texture(renderer, tmp_path):
    from validator.inputs import load_reference

    texels = textured_plate(tmp_path / "plate.glb")
    ref = load_reference(tmp_path / "plate.glb", "Y", 30.0, cache_dir=str(tmp_path / "cache"))
    assert ref.textured and ref.texture is not None and ref.render.uvs is not None
    again = load_reference(tmp_path / "plate.glb", "Y", 30.0, cache_dir=str(tmp_path / "cache"))
    assert again.cached and np.array_equal(again.texture.texels, ref.texture.texels)
    assert again.texture.wrap_s == ref.texture.wrap_s and np.array_equal(again.render.uvs, ref.render.uvs)
    mat = again.base_color_material(specular=(0.0, 0.0, 0.0))
    assert mat.base_color_wrap == ("repeat", "repeat")
    assert np.allclose(again.texture.factor, FACTOR)
    assert np.allclose(mat.base_color_map[0, 0], SRGB_TO_LINEAR[texels[0, 0, :3]] * FACTOR[:3], atol=1e-7)
    cam = Camera(eye=(0.0, 0.0, 4.0), target=(0.0, 0.0, 0.0), fov_y_deg=40.0, near=1.0, far=10.0)
    res = draw(renderer, again.render, mat, cam, (), Effects(debug_view="albedo"), size=(64, 64), ground=False)
    red, green = SRGB_TO_LINEAR[[220, 30, 30]] * FACTOR[:3], SRGB_TO_LINEAR[[30, 180, 90]] * FACTOR[:3]
    # u runs 0..2 across the plate: the red half shows up twice (repeat), around u = 1/4 and 1 + 1/4
    row = res.color[32]
    xs = np.flatnonzero(res.mask[32])
    width = xs[-1] - xs[0] + 1
    at = lambda u: row[xs[0] + int(u / 2.0 * width)]  # noqa: E731
    assert np.allclose(at(0.25), red, atol=1e-5) and np.allclose(at(1.25), red, atol=1e-5)
    assert np.allclose(at(0.75), green, atol=1e-5) and np.allclose(at(1.75), green, atol=1e-5)
    clamped = draw(renderer, again.render, replace(mat, base_color_wrap=("clamp", "clamp")), cam, (),
                   Effects(debug_view="albedo"), size=(64, 64), ground=False)
    assert np.allclose(clamped.color[32, xs[0] + int(0.25 / 2.0 * width)], red, atol=1e-5)
    assert np.allclose(clamped.color[32, xs[0] + int(1.25 / 2.0 * width)], green, atol=1e-5)  # no second red


def two_textured_plates(path):
    """Two 2 x 2 plates side by side (x in [-2, 0] and [0, 2], z = 0, facing +z), each a part of its
    own with its own 4 x 4 texture (one colour each) and uvs over [0, 1]; written as .glb."""
    import trimesh
    from PIL import Image

    colours = ((200, 40, 40, 255), (40, 60, 210, 255))
    scene = trimesh.Scene()
    for k, (x0, rgba) in enumerate(zip((-2.0, 0.0), colours)):
        n = 4
        x, y = np.meshgrid(np.linspace(x0, x0 + 2.0, n), np.linspace(-1, 1, n))
        verts = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1)
        uv = np.stack([(x.ravel() - x0) / 2.0, (y.ravel() + 1.0) / 2.0], 1)
        idx = np.arange(n * n).reshape(n, n)
        a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
        faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        texels = np.zeros((4, 4, 4), np.uint8)
        texels[:] = rgba
        material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(texels, "RGBA"))
        scene.add_geometry(trimesh.Trimesh(verts, faces, process=False,
                                           visual=trimesh.visual.TextureVisuals(uv=uv, material=material)),
                           geom_name=f"plate{k}")
    scene.export(path)
    return colours


@pytest.mark.parametrize("lit, deferred", [(False, False), (True, False), (True, True)])
def test_reference_draws_each_parts_own_texture(renderer, tmp_path, lit, deferred, monkeypatch):
    """A hi-poly of two parts with a texture each: the reference keeps both (Reference.textures),
    groups its triangles by part (RenderMesh.parts, through the cache too) and draws each part's
    albedo from its own texture, forward and deferred."""
    from validator.inputs import load_reference

    colours = two_textured_plates(tmp_path / "plates.glb")
    ref = load_reference(tmp_path / "plates.glb", "Y", 30.0, cache_dir=str(tmp_path / "cache"))
    again = load_reference(tmp_path / "plates.glb", "Y", 30.0, cache_dir=str(tmp_path / "cache"))
    assert not ref.cached and again.cached
    for r in (ref, again):
        assert r.textured and r.texture is None and len(r.textures) == 2
        assert r.render.parts.tolist() == [0, 18, 36] and r.plain_render.parts is None
    assert all(np.array_equal(a.texels, b.texels) for a, b in zip(ref.textures, again.textures))
    mat = again.base_color_material(specular=(0.0, 0.0, 0.0))
    assert mat.base_color_map is None and len(mat.base_color_parts) == 2
    cam = Camera(eye=(0.0, 0.0, 6.0), target=(0.0, 0.0, 0.0), fov_y_deg=50.0, near=1.0, far=10.0)
    # unlit albedo, or lit head-on: albedo * (ambient + n.l) (deferred: the surface pass writes the albedo)
    effects, lights, scale = (Effects(), (LIGHT,), AMBIENT[0] + 1.0) if lit else (Effects(debug_view="albedo"), (), 1.0)
    gbuffers = []
    monkeypatch.setattr(type(renderer), "_gbuffer_target",
                        lambda self, *a, _f=type(renderer)._gbuffer_target: gbuffers.append(1) or _f(self, *a))
    res = draw(renderer, again.render, mat, cam, lights, effects, size=(96, 64), ground=False, ambient=AMBIENT,
               deferred=deferred)
    assert bool(gbuffers) == deferred  # the surface pass (into the G-buffer) drew the parts
    xs = np.flatnonzero(res.mask[32])
    left, right = res.color[32, xs[0] + 5], res.color[32, xs[-1] - 5]
    assert np.allclose(left, SRGB_TO_LINEAR[list(colours[0][:3])] * scale, atol=1e-5)
    assert np.allclose(right, SRGB_TO_LINEAR[list(colours[1][:3])] * scale, atol=1e-5)
    with pytest.raises(RenderError, match="base-colour parts"):
        draw(renderer, replace(again.render, parts=None), mat, cam, (), Effects(debug_view="albedo"),
             size=(32, 32), ground=False)
