"""The colour and occlusion detectors (validator/detectors/colour.py) on a clean and a bad case each,
and the base-colour / occlusion corruptions of scripts/make_broken_builds.py caught by a whole
validation with the right artifact.

The clean case is one painted asset built here once per module: a slab with a tower on it (the
tower occludes the slab around its foot), vertex colours of a smooth mid-tone field (sRGB and
linear differ there), baking the base colour and ambient occlusion. The render detector
(rendered_base_color) also runs on the same shape with a textured hi-poly instead.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.test_detectors import context, run
from tests.test_validate import load_broken_module
from validator import detectors as D

COLOUR_CASES = ("base_color_linear", "base_color_missing", "base_color_rb_swapped", "base_color_blank", "maps_swapped",
                "occlusion_unwired", "occlusion_inverted", "gltf_occlusion_dropped")
# what the render detector names on each base-colour corruption, exactly
RENDERED = {"base_color_linear": {"rendered_base_color_mismatch", "rendered_base_color_transfer"},
            "base_color_missing": {"rendered_base_color_mismatch", "rendered_base_color_missing"},
            "base_color_rb_swapped": {"rendered_base_color_mismatch", "rendered_base_color_channels"},
            "base_color_blank": {"rendered_base_color_mismatch", "rendered_base_color_missing"}}

PAINT_TOML = """
[defaults]
map_resolution = 256
uv_padding = 4
maps = ["normal_tangent", "normal_object", "base_color", "ao"]
effects = ["normal_map"]
ao_rays = 64
ao_distance = 0.15

[assets.paint]
target_triangles = 400
"""


def colour_field(p: np.ndarray) -> np.ndarray:
    """Linear RGB, mid-tones (0.1-0.8) varying smoothly over the asset."""
    return np.stack([0.45 + 0.3 * np.sin(2.5 * p[:, 0]), 0.4 + 0.3 * np.cos(2.0 * p[:, 2]),
                     0.3 + 0.2 * np.sin(3.0 * p[:, 1] + p[:, 0])], 1)


def paint_mesh():
    """A 2 x 0.3 x 2 slab with a 0.6-wide tower standing 1.2 above it, one closed vertex-coloured surface."""
    import trimesh

    from pipeline.mesh.appearance import linear_to_srgb

    slab = trimesh.creation.box(extents=(2.0, 0.3, 2.0))
    tower = trimesh.creation.box(extents=(0.6, 1.3, 0.6))
    tower.apply_translation((0.2, 0.7, -0.1))  # its foot inside the slab: one closed surface
    both = trimesh.boolean.union([slab, tower], engine="manifold").subdivide_to_size(0.06)
    codes = np.round(linear_to_srgb(colour_field(np.asarray(both.vertices))) * 255).astype(np.uint8)
    both.visual.vertex_colors = np.concatenate([codes, np.full((len(codes), 1), 255, np.uint8)], 1)
    return both


def textured_paint_mesh():
    """paint_mesh's shape without vertex colours, textured instead: a 128 x 128 smooth mid-tone
    image (factor 1) on a planar projection of x and z (plus a little y) into [0.1, 0.9]."""
    import trimesh
    from PIL import Image

    m = paint_mesh()
    p = np.asarray(m.vertices)
    uv = np.stack([(p[:, 0] + 1.0) / 2.0 * 0.8 + 0.1, (p[:, 2] + 1.0) / 2.0 * 0.7 + 0.1 * (p[:, 1] + 0.15) + 0.1], 1)
    u, v = np.meshgrid((np.arange(128) + 0.5) / 128, (np.arange(128) + 0.5) / 128)
    img = np.stack([0.5 + 0.4 * np.sin(2 * np.pi * u), 0.5 + 0.4 * np.cos(2 * np.pi * v), 0.3 + 0.2 * u], -1)
    texels = np.concatenate([np.round(img * 255).astype(np.uint8), np.full((128, 128, 1), 255, np.uint8)], -1)
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(texels, "RGBA"),
                                                   baseColorFactor=[1.0, 1.0, 1.0, 1.0])
    m.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return m


def two_texture_paint_scene():
    """textured_paint_mesh cut at x = 0 into two parts (a glTF node each), the part at x >= 0
    with its texture's channels rotated (another image): a hi-poly of two base-colour textures."""
    import trimesh
    from PIL import Image

    m = textured_paint_mesh()
    texels = np.asarray(m.visual.material.baseColorTexture.convert("RGBA"))
    right = np.asarray(m.triangles_center)[:, 0] >= 0.0
    scene = trimesh.Scene()
    for k, (faces, image) in enumerate(((~right, texels), (right, texels[..., [1, 2, 0, 3]]))):
        part = m.submesh([np.flatnonzero(faces)], append=True)
        part.visual = trimesh.visual.TextureVisuals(
            uv=part.visual.uv, material=trimesh.visual.material.PBRMaterial(
                baseColorTexture=Image.fromarray(np.ascontiguousarray(image), "RGBA"), baseColorFactor=[1.0, 1.0, 1.0, 1.0]))
        scene.add_geometry(part, geom_name=f"part{k}")
    return scene


def _build(root: Path, mesh, file: str) -> Path:
    from pipeline.config import discover_jobs, load_config
    from pipeline.run.batch import BatchOptions, run_batch

    src = root / "in"
    src.mkdir()
    mesh.export(src / file)
    (src / "assets.toml").write_text(PAINT_TOML)
    out = root / "out"
    manifest = run_batch(discover_jobs(src, load_config(src / "assets.toml")), out, BatchOptions(jobs=1))
    entry = manifest["assets"]["paint"]
    assert entry["status"] == "ok", (entry.get("error"), entry.get("warnings"))
    return out


@pytest.fixture(scope="module")
def paint_build(tmp_path_factory) -> Path:
    return _build(tmp_path_factory.mktemp("paint"), paint_mesh(), "paint.ply")


@pytest.fixture(scope="module")
def texture_build(tmp_path_factory) -> Path:
    """The painted asset's shape with a textured hi-poly (.glb) instead of vertex colours."""
    return _build(tmp_path_factory.mktemp("texture"), textured_paint_mesh(), "paint.glb")


@pytest.fixture(scope="module")
def two_texture_build(tmp_path_factory) -> Path:
    """The painted asset's shape as a glTF of two parts, each with its own texture."""
    return _build(tmp_path_factory.mktemp("two-texture"), two_texture_paint_scene(), "paint.glb")


@pytest.fixture(scope="module")
def paint_broken(paint_build, tmp_path_factory) -> tuple[Path, dict]:
    dest = tmp_path_factory.mktemp("paint-broken")
    index = load_broken_module().make_broken_builds(paint_build, dest, corruptions=list(COLOUR_CASES))
    assert set(index) == set(COLOUR_CASES), sorted(index)
    return dest, index


def failed_of(detector, ctx) -> tuple[set, list]:
    return run(detector, ctx)


def test_clean_painted_asset_fails_no_colour_detector(paint_build, renderer):
    for det in (D.DeclaredMaps(), D.BaseColorTexels(), D.OcclusionTexels(), D.RenderedBaseColor()):
        failed, findings = run(det, context(paint_build, "paint", renderer))
        assert not failed, [(f.artifact, f.measure, f.value, f.threshold) for f in findings if f.failed]
    # the figures behind the verdicts: a close colour fit, the other colour space far off
    _, findings = run(D.BaseColorTexels(), context(paint_build, "paint", renderer))
    mismatch = next(f for f in findings if f.artifact == "base_color_mismatch")
    assert mismatch.value < 0.01 and mismatch.details["error_other_space"] > 0.05, mismatch
    _, findings = run(D.OcclusionTexels(), context(paint_build, "paint", renderer))
    err = next(f for f in findings if f.measure.startswith("mean |map"))
    assert err.details["error"] < 0.06 and err.value < 0.0, err  # within the ray noise
    traced_somewhere = next(f for f in findings if f.measure.startswith("|mean map"))
    assert "traced 0.9" in traced_somewhere.message or "traced 0.8" in traced_somewhere.message
    # through the renders: the candidate's albedo matches the reference's vertex colours closely,
    # over most of each view, and no wrong model fits better
    _, findings = run(D.RenderedBaseColor(), context(paint_build, "paint", renderer))
    mismatch = [f for f in findings if f.artifact == "rendered_base_color_mismatch"]
    assert len(mismatch) >= 3
    for f in mismatch:
        d = f.details
        assert f.value < 0.01 and d["pixels"] > 10_000, f
        assert min(d["error_channels"], d["error_darker"], d["error_brighter"]) > 0.05, f
        assert d["ref_spread"] > 0.1 and abs(d["spread"] - d["ref_spread"]) < 0.01, f


def test_renders_draw_the_colours_from_the_usd(paint_build, renderer):
    """The candidate's base colour comes from the bound material's texture (decoded sRGB once), its
    occlusion map from the occlusion texture; the reference draws the hi-poly's vertex colours."""
    from pipeline.mesh.appearance import srgb_to_linear
    from validator.inputs import candidate_material
    from validator.scene import read_image

    ctx = context(paint_build, "paint", renderer)
    try:
        assert ctx.why_no_colour is None
        info = ctx.inputs.usd["textures"]["base_color"]
        assert info["sourceColorSpace"] == "sRGB" and Path(info["resolved"]).name == "paint_base_color.png"
        png = read_image(info["resolved"])[..., :3]
        assert np.allclose(ctx.material.base_color_map, srgb_to_linear(png), atol=1e-6)
        assert ctx.material.occlusion_map is None  # the comparison renders: no occlusion
        engine, _ = candidate_material(ctx.inputs)
        ao = read_image(ctx.inputs.usd["textures"]["occlusion"]["resolved"])[..., 0]
        assert np.allclose(engine.occlusion_map, ao, atol=1e-6) and ao.min() < 0.9
        assert ctx.reference.render.colors is not None
        view = ctx.views[0].name
        ref = ctx.render(view, "ref_albedo")
        px = ref.color[ref.mask]
        assert px.std(axis=0).min() > 0.02  # the vertex colours vary over the asset
        lit = ctx.render(view, "ref")
        assert lit.defines["HAS_VERTEX_COLOR"] == "1" and ctx.render(view, "cand").defines["HAS_BASE_COLOR_MAP"] == "1"
    finally:
        ctx.close()


def test_textured_hi_poly_is_drawn_with_its_texture(texture_build, renderer, tmp_path):
    """The reference draws the hi-poly's own texture: the clean build's albedo matches it, its R/B
    swap is named."""
    ctx = context(texture_build, "paint", renderer)
    assert ctx.why_no_colour is None and ctx.reference.texture is not None and ctx.reference.render.colors is None
    _albedo_matches_and_a_swap_is_named(ctx, texture_build, renderer, tmp_path)


def _albedo_matches_and_a_swap_is_named(ctx, build: Path, renderer, tmp_path) -> None:
    """The clean build's rendered albedo matches the reference's (ctx: its context); the build
    with red and blue exchanged in its base-colour map fails with the expected artifacts."""
    failed, findings = run(D.RenderedBaseColor(), ctx)
    assert not failed, [(f.view, f.artifact, f.value) for f in findings if f.failed]
    mismatch = [f for f in findings if f.artifact == "rendered_base_color_mismatch"]
    assert mismatch and all(f.value < 0.01 and f.details["ref_spread"] > 0.1 for f in mismatch), mismatch
    index = load_broken_module().make_broken_builds(build, tmp_path, corruptions=["base_color_rb_swapped"])
    failed, _ = run(D.RenderedBaseColor(), context(tmp_path / "base_color_rb_swapped", "paint", renderer))
    assert failed == set(index["base_color_rb_swapped"]["expected"]) | {"rendered_base_color_mismatch"}


def test_hi_poly_of_two_textures_is_drawn_part_by_part(two_texture_build, renderer, tmp_path):
    """A hi-poly whose two parts have textures of their own: the reference draws each part with its
    own (it was left uncompared before), the clean build's albedo matches, its R/B swap is named."""
    ctx = context(two_texture_build, "paint", renderer)
    assert ctx.why_no_colour is None and len(ctx.reference.textures) == 2 and ctx.reference.texture is None
    _albedo_matches_and_a_swap_is_named(ctx, two_texture_build, renderer, tmp_path)


@pytest.mark.parametrize("corruption", sorted(RENDERED))
def test_rendered_base_color_names_each_corruption(paint_broken, renderer, corruption):
    dest, _ = paint_broken
    failed, findings = run(D.RenderedBaseColor(), context(dest / corruption, "paint", renderer))
    assert failed == RENDERED[corruption], [(f.view, f.artifact, f.value, f.message) for f in findings if f.failed]


def test_base_color_in_the_wrong_colour_space(paint_broken, renderer):
    dest, _ = paint_broken
    failed, _ = run(D.BaseColorTexels(), context(dest / "base_color_linear", "paint", renderer))
    assert "base_color_color_space" in failed and "swapped_maps" not in failed


def test_base_color_declared_raw_over_srgb_codes(paint_build, renderer):
    """The reverse mistake: the sRGB file declared raw (its codes read as linear values)."""
    def raw(inputs):
        inputs.usd["textures"]["base_color"]["sourceColorSpace"] = "raw"

    failed, _ = run(D.BaseColorTexels(), context(paint_build, "paint", renderer, mutate=raw))
    assert "base_color_color_space" in failed


def test_swapped_maps_named_by_both_detectors(paint_broken, renderer):
    dest, _ = paint_broken
    for det in (D.BaseColorTexels(), D.OcclusionTexels()):
        ctx = context(dest / "maps_swapped", "paint", renderer)
        if det.applies(ctx) is not None:  # the base colour is now one channel: still read
            pytest.fail(det.applies(ctx))
        failed, _ = run(det, ctx)
        assert "swapped_maps" in failed, det.name


def test_occlusion_wired_nowhere(paint_broken, renderer):
    dest, _ = paint_broken
    failed, _ = run(D.DeclaredMaps(), context(dest / "occlusion_unwired", "paint", renderer))
    assert failed == {"map_not_wired"}


def test_occlusion_inverted(paint_broken, renderer):
    dest, _ = paint_broken
    failed, _ = run(D.OcclusionTexels(), context(dest / "occlusion_inverted", "paint", renderer))
    assert "occlusion_mismatch" in failed and "swapped_maps" not in failed


def test_gltf_carries_the_colour_and_occlusion_maps(paint_build, paint_broken, renderer):
    failed, findings = run(D.GltfExport(), context(paint_build, "paint", renderer))
    assert not failed
    assert {"gltf_base_color_texture", "gltf_occlusion_texture"} <= {f.artifact for f in findings}
    dest, _ = paint_broken
    failed, _ = run(D.GltfExport(), context(dest / "gltf_occlusion_dropped", "paint", renderer))
    assert failed == {"gltf_occlusion_texture"}


def test_detectors_skip_what_has_no_colour(paint_build, renderer, tmp_path):
    """A build without these maps: the colour detectors say why they do not apply."""
    out = tmp_path / "plain"
    shutil.copytree(paint_build, out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["assets"]["paint"]["settings"]["maps"] = ["normal_tangent", "normal_object"]
    (out / "manifest.json").write_text(json.dumps(manifest))

    def drop(inputs):
        for kind in ("base_color", "occlusion"):
            inputs.usd["textures"].pop(kind)
            inputs.textures.pop(kind)

    ctx = context(out, "paint", renderer, mutate=drop)
    for det in (D.BaseColorTexels(), D.OcclusionTexels(), D.RenderedBaseColor()):
        assert det.applies(ctx) is not None
    # the tangent-space map is still asked for, and wired: declared_maps judges that one, and passes
    assert D.DeclaredMaps().applies(ctx) is None
    assert [f.artifact for f in D.DeclaredMaps().check(ctx) if not f.failed] == ["map_not_wired"]
    # no colour compared: both sides draw the material's constant, with the colourless programs
    view = ctx.views[0].name
    for kind in ("cand", "ref"):
        d = ctx.render(view, kind).defines
        assert (d["HAS_BASE_COLOR_MAP"], d["HAS_OCCLUSION_MAP"], d["HAS_VERTEX_COLOR"]) == ("0", "0", "0"), kind
    ctx.close()


def test_clean_painted_asset_passes_validation(paint_build, renderer):
    from validator.validate import validate_build

    report = validate_build(paint_build, renderer=renderer)
    assert report.passed, [f.line() for f in report.failures()]
    a = report.assets["paint"]
    ran = {f.detector for f in a.findings}
    assert {"declared_maps", "base_color_texels", "occlusion_texels"} <= ran


@pytest.mark.parametrize("corruption", COLOUR_CASES)
def test_colour_corruption_is_caught_with_the_right_artifact(paint_broken, renderer, corruption):
    from validator.validate import validate_build

    dest, index = paint_broken
    report = validate_build(dest / corruption, renderer=renderer)
    a = report.assets["paint"]
    got = {f.artifact for f in a.failed_findings}
    assert a.verdict == "fail"
    for artifact in index[corruption]["expected"]:
        assert artifact in got, f"{corruption}: expected {artifact}, got {sorted(got)}"
    assert "detector_error" not in got
