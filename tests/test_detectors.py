"""Every detector of validator/detectors/ on a clean and a bad case (OpenUSD checker style).

Clean cases are the assets of the test library (tests/test_validate.py builds it once per
session); bad cases are the broken copies of scripts/make_broken_builds.py, a validator config
that makes the renderer misbehave (shadow biases, parallax march), or — for what a file cannot
easily hold — data corrupted after loading. Each test runs one detector on one context and checks
the artifact it names; the clean case must not fail anything of that detector.
"""
from __future__ import annotations

import json
import shutil

import numpy as np

from tests.test_validate import broken_builds, good_build  # noqa: F401  (session fixtures)
from tests.test_validate import CASES  # noqa: F401  (used by the broken_builds fixture)
from validator import detectors as D
from validator.context import AssetContext
from validator.inputs import load_asset
from validator.scene import cube_face_directions
from validator.thresholds import ValidateConfig


def context(out, asset, renderer, mutate=None, **cfg) -> AssetContext:
    entry = json.loads((out / "manifest.json").read_text())["assets"][asset]
    inputs = load_asset(out, asset, entry)
    if mutate is not None:
        mutate(inputs)
    return AssetContext(inputs, ValidateConfig(**cfg), renderer)


def run(detector, ctx) -> tuple[set, list]:
    """(failed artifacts, findings) of one detector on one context."""
    assert detector.applies(ctx) is None, detector.applies(ctx)
    try:
        findings = detector.check(ctx)
    finally:
        ctx.close()
    assert findings and all(f.detector == detector.name for f in findings)
    return {f.artifact for f in findings if f.failed}, findings


def check_pair(detector, clean_ctx, bad_ctx, artifact):
    failed, findings = run(detector, clean_ctx)
    assert not failed, [(f.artifact, f.measure, f.value, f.threshold) for f in findings if f.failed]
    failed, findings = run(detector, bad_ctx)
    assert artifact in failed, [(f.artifact, f.measure, f.value, f.threshold) for f in findings]
    assert artifact in detector.artifacts and detector.description


def broken(broken_builds, corruption):  # noqa: F811
    dest, index = broken_builds
    assert corruption in index
    return dest / corruption


# --------------------------------------------------------------------------- files


def test_texture_files(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.TextureFiles(), context(good_build, "box", renderer),
               context(broken(broken_builds, "texture_missing"), "box", renderer), "missing_texture")


def test_non_finite(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.NonFiniteData(), context(good_build, "box", renderer),
               context(broken(broken_builds, "nan_texels"), "box", renderer), "nan_texels")

    def nan_points(inputs):
        inputs.usd["points"] = inputs.usd["points"].copy()
        inputs.usd["points"][3] = np.nan

    ctx = context(good_build, "box", renderer, mutate=nan_points)
    _ = ctx.mesh  # still renderable: the point is replaced (and noted) for rendering
    assert any("non-finite point" in n for n in ctx.notes)
    failed, _ = run(D.NonFiniteData(), ctx)
    assert failed == {"nan_geometry"}


def test_usd_contract(good_build, renderer, tmp_path):  # noqa: F811
    from pxr import Usd, UsdGeom

    out = tmp_path / "out"
    shutil.copytree(good_build, out)
    usd = out / "box" / "box.usd"
    stage = Usd.Stage.Open(str(usd))
    UsdGeom.Mesh(stage.GetPrimAtPath("/box/Mesh")).GetDoubleSidedAttr().Set(True)
    stage.GetRootLayer().Save()
    del stage
    check_pair(D.UsdContract(), context(good_build, "box", renderer), context(out, "box", renderer), "usd_contract")


def rewrite_glb(path, edit) -> None:
    """Parse the .glb at ``path``, let ``edit(doc, payload) -> payload`` change it, write it back."""
    from pipeline.export.gltf import glb_bytes, parse_glb

    doc, payload = parse_glb(path.read_bytes())
    path.write_bytes(glb_bytes(doc, edit(doc, payload)))


def test_gltf_export(good_build, broken_builds, renderer, tmp_path):  # noqa: F811
    check_pair(D.GltfExport(), context(good_build, "box", renderer),
               context(broken(broken_builds, "gltf_scaled"), "box", renderer), "gltf_mismatch")
    out = tmp_path / "out"
    shutil.copytree(good_build, out)
    glb = out / "box" / "box.glb"

    def zero_w(doc, payload):
        from pipeline.export.gltf import accessor_array

        index = doc["meshes"][0]["primitives"][0]["attributes"]["TANGENT"]
        acc = doc["accessors"][index]
        tangents = accessor_array(doc, payload, index).copy()
        tangents[::7, 3] = 0.0
        start = doc["bufferViews"][acc["bufferView"]]["byteOffset"]
        data = bytearray(payload)
        data[start:start + tangents.nbytes] = tangents.tobytes()
        return bytes(data)

    def no_normal_texture(doc, payload):
        del doc["materials"][0]["normalTexture"]
        return payload

    for edit, artifact in ((zero_w, "gltf_tangent_sign"), (no_normal_texture, "gltf_normal_texture")):
        shutil.copy(good_build / "box" / "box.glb", glb)
        rewrite_glb(glb, edit)
        failed, _ = run(D.GltfExport(), context(out, "box", renderer))
        assert failed == {artifact}, (artifact, failed)
    glb.write_bytes(b"glTF" + bytes(16))
    assert run(D.GltfExport(), context(out, "box", renderer))[0] == {"gltf_missing"}
    glb.unlink()
    failed, findings = run(D.GltfExport(), context(out, "box", renderer))
    assert failed == {"gltf_missing"} and "not found" in findings[0].message

    manifest = json.loads((out / "manifest.json").read_text())
    manifest["assets"]["box"]["settings"]["gltf"] = False
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert D.GltfExport().applies(context(out, "box", renderer)) == "settings.gltf is false"
    del manifest["assets"]["box"]["settings"]["gltf"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert "predates" in D.GltfExport().applies(context(out, "box", renderer))


# --------------------------------------------------------------------------- texels


def test_normal_map_texels_green(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.NormalMapTexels(), context(good_build, "blob", renderer),
               context(broken(broken_builds, "green_flipped"), "blob", renderer), "inverted_green_channel")


def test_normal_map_texels_handedness_and_encoding(broken_builds, renderer):  # noqa: F811
    failed, _ = run(D.NormalMapTexels(), context(broken(broken_builds, "tangent_sign_charts"), "box", renderer))
    assert "tangent_handedness" in failed and "inverted_green_channel" not in failed
    failed, _ = run(D.NormalMapTexels(), context(broken(broken_builds, "normal_srgb"), "box", renderer))
    assert "normal_map_encoding" in failed


def test_height_map(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.HeightMap(), context(good_build, "tile", renderer),
               context(broken(broken_builds, "height_scaled"), "tile", renderer), "height_scale")


def test_bump_vs_normal_map(good_build, broken_builds, renderer):  # noqa: F811
    """Bump normals from the height map agree with the normal map; a green channel flipped breaks that."""
    check_pair(D.BumpVsNormalMap(), context(good_build, "tile", renderer),
               context(broken(broken_builds, "green_flipped"), "tile", renderer), "bump_normal_mismatch")


def test_displacement_approaches_the_hi_poly_silhouette(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.Displacement(), context(good_build, "tile", renderer),
               context(broken(broken_builds, "height_scaled"), "tile", renderer), "displacement_silhouette")


def test_padding(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.Padding(), context(good_build, "tile", renderer),
               context(broken(broken_builds, "padding_removed"), "tile", renderer), "missing_padding")


def test_uv_seams(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.UVSeams(), context(good_build, "blob", renderer),
               context(broken(broken_builds, "tangent_sign_charts"), "blob", renderer), "normal_map_seam")


def _synthetic_sky(size: int = 64) -> np.ndarray:
    """A continuous environment with features in every direction (gradient, a sun, coloured lobes)."""
    d = cube_face_directions(size)
    sky = 0.3 + 0.5 * np.clip(d[..., 1:2], 0, 1) * np.array([0.3, 0.5, 1.0])
    for centre, colour in (((0.6, 0.7, 0.4), (4.0, 3.5, 3.0)), ((1, 0.1, 0), (0.8, 0.1, 0.1)),
                           ((0, 0.2, -1), (0.1, 0.8, 0.1)), ((-1, -0.3, 0.2), (0.1, 0.1, 0.9))):
        c = np.asarray(centre, float) / np.linalg.norm(centre)
        sky = sky + np.asarray(colour) * np.exp(-(1 - d @ c) * 12)[..., None]
    return sky.astype(np.float32)


def test_cubemap_functions():
    faces = _synthetic_sky(64).astype(np.float64)
    ratios, _ = D.cube_seam_ratios(faces)
    assert ratios.max() < 2.0  # continuous across all 12 edges
    assert max(D.cube_orientation_gain(faces, f)[0] for f in range(6)) < 1.5
    rotated = faces.copy()
    rotated[0] = np.rot90(faces[0])
    gain, fix = D.cube_orientation_gain(rotated, 0)
    assert gain > 3.0 and fix == "rotated 270"  # rotating back by 270 = -90 degrees fixes it
    seam = faces.copy()
    seam[4] *= 1.5
    assert D.cube_seam_ratios(seam)[0].max() > 4.0


def test_cubemap(good_build, broken_builds, renderer):  # noqa: F811
    # the baked cube map of the reflective blob, and the same with +X rotated
    check_pair(D.Cubemap(), context(good_build, "blob", renderer),
               context(broken(broken_builds, "cubemap_face_rotated"), "blob", renderer), "cubemap_face_orientation")

    # a synthetic environment: clean, then with a seam (one face brighter)
    def env(seam: bool):
        def mutate(inputs):
            faces = _synthetic_sky(64)
            if seam:
                faces[4] = faces[4] * 1.5
            inputs.environment = (faces,)
            inputs.entry = dict(inputs.entry, scene=None)  # not the manifest's sky any more
        return mutate

    check_pair(D.Cubemap(), context(good_build, "blob", renderer, mutate=env(False)),
               context(good_build, "blob", renderer, mutate=env(True)), "cubemap_seam")


# --------------------------------------------------------------------------- geometry


def test_tangent_frames(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.TangentFrames(), context(good_build, "box", renderer),
               context(broken(broken_builds, "tangent_sign_charts"), "box", renderer), "tangent_handedness")


def test_crease_splits(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.CreaseSplits(), context(good_build, "box", renderer),
               context(broken(broken_builds, "crease_removed"), "box", renderer), "missing_crease_split")
    check_pair(D.CreaseSplits(), context(good_build, "blob", renderer),
               context(broken(broken_builds, "faceted"), "blob", renderer), "extra_crease_split")


def test_topology(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.Topology(), context(good_build, "box", renderer),
               context(broken(broken_builds, "faces_deleted"), "box", renderer), "missing_faces")


def test_face_winding(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.FaceWinding(), context(good_build, "blob", renderer),
               context(broken(broken_builds, "faces_flipped"), "blob", renderer), "flipped_faces")


# --------------------------------------------------------------------------- renders


def test_image_metrics(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.ImageMetrics(), context(good_build, "blob", renderer),
               context(broken(broken_builds, "green_flipped"), "blob", renderer), "flip_error")


def test_silhouette(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.Silhouette(), context(good_build, "box", renderer),
               context(broken(broken_builds, "faces_flipped"), "box", renderer), "silhouette_holes")


def test_shading_normals(good_build, broken_builds, renderer):  # noqa: F811
    check_pair(D.ShadingNormals(), context(good_build, "box", renderer),
               context(broken(broken_builds, "crease_removed"), "box", renderer), "shading_normal_mismatch")


def test_shadows_acne_and_peter_panning(good_build, renderer):  # noqa: F811
    no_bias = dict(shadow_slope_bias=0.0, shadow_constant_bias=0.0, shadow_normal_offset=0.0)
    check_pair(D.Shadows(), context(good_build, "blob", renderer), context(good_build, "blob", renderer, **no_bias),
               "shadow_acne")
    huge_bias = dict(shadow_constant_bias=20000.0, shadow_normal_offset=30.0)
    failed, _ = run(D.Shadows(), context(good_build, "tile", renderer, **huge_bias))
    assert "peter_panning" in failed and "shadow_acne" not in failed


def test_parallax(good_build, renderer):  # noqa: F811
    # Steep parallax with 1 layer per height range of sideways travel (the shader multiplies the
    # count by ceil(tan(view angle)), so at the grazing view this is a dozen layers, not one).
    check_pair(D.Parallax(), context(good_build, "tile", renderer),
               context(good_build, "tile", renderer, parallax_mode="steep", parallax_layers=1),
               "parallax_stair_stepping")

    def flip_top_handedness(inputs):
        """The march of the top face goes the wrong way along v: what it sees swims off the real relief."""
        tan = inputs.usd["corner_tangents"].copy()
        n = inputs.usd["corner_normals"]
        top = n[..., 1].mean(axis=1) > 0.7
        tan[top, :, 3] *= -1.0
        inputs.usd["corner_tangents"] = tan

    failed, findings = run(D.Parallax(), context(good_build, "tile", renderer, mutate=flip_top_handedness))
    assert "parallax_swimming" in failed, [(f.artifact, f.value) for f in findings]


def test_registry_names_and_descriptions():
    names = D.detector_names()
    assert len(names) == len(set(names)) == len(D.DETECTORS)
    for det in D.all_detectors():
        assert det.name and len(det.description) > 80 and det.artifacts


def test_thresholds_nest_under_the_detector_names():
    cfg = ValidateConfig()
    with_numbers = [d for d in D.DETECTORS if d.thresholds is not None]
    assert len(with_numbers) == 24  # all but texture_files, non_finite, declared_maps (a single bad value fails)
    for d in with_numbers:
        assert isinstance(getattr(cfg, d.name), d.thresholds), d.name
