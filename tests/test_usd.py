"""pipeline/export/usd.py: write -> read round trip, file conventions, and both validators (clean and bad files)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Sdf, Usd, UsdShade

from pipeline import constants as C
from pipeline.errors import ExportError
from pipeline.export import usd as U


# --------------------------------------------------------------------------- fixtures


def cube_mesh() -> U.UsdMeshData:
    """Unit cube, 8 points, 12 CCW-outward triangles, flat corner normals, per-face UVs.

    Faces alternate tangent sign (w = +1 / -1) as a UV-mirrored island would.
    """
    p = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    faces, normals, uvs, tangents = [], [], [], []
    for axis in range(3):
        for s in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = s
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            v = np.cross(n, u)
            idx = [i for i in range(8) if np.sign(p[i, axis]) == s]
            angle = [math.atan2(p[i] @ v, p[i] @ u) for i in idx]
            q = [idx[j] for j in np.argsort(angle)]  # CCW around n
            sign = 1.0 if len(faces) % 4 == 0 else -1.0
            for tri in ((q[0], q[1], q[2]), (q[0], q[2], q[3])):
                faces.append(tri)
                normals.append([n] * 3)
                uvs.append([[p[i] @ u + 0.5, p[i] @ v + 0.5] for i in tri])
                tangents.append([[*u, sign]] * 3)
    return U.UsdMeshData(
        points=p + 1e-3,  # not exactly representable: exercises the float32 cast
        face_indices=np.array(faces, dtype=np.int64),
        corner_normals=np.array(normals),
        corner_uvs=np.array(uvs) * 0.9 + 0.05,
        corner_tangents=np.array(tangents),
    )


def write_png(path: Path, channels: int, value=0.5, bits: int = 16) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pixels = np.full((8, 8, channels), value, dtype=np.float32)
    if channels >= 3:
        pixels[..., 2] = 1.0  # flat tangent-space normal (0.5, 0.5, 1)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(8, 8, channels, oiio.UINT16 if bits == 16 else oiio.UINT8))
    assert out.write_image(pixels)
    out.close()


def write_exr(path: Path) -> None:
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(16, 8, 3, oiio.HALF))
    assert out.write_image(np.ones((8, 16, 3), dtype=np.float32))
    out.close()


MAPS = U.MaterialSpec(
    diffuse=(0.5, 0.25, 0.125),
    specular=(0.05, 0.05, 0.05),
    shininess=64.0,
    reflectivity=0.3,
    normal_map="textures/crate_normal.png",
    object_normal_map="textures/crate_object_normal.png",
    height_map="textures/crate_height.png",
    height_scale=0.02,
    height_bias=-0.0125,
    environment_map="textures/studio.exr",
)


def write_textures(folder: Path) -> None:
    write_png(folder / MAPS.normal_map, 3)
    write_png(folder / MAPS.object_normal_map, 3)
    write_png(folder / MAPS.height_map, 1)
    write_exr(folder / MAPS.environment_map)


@pytest.fixture
def plain(tmp_path) -> Path:
    path = tmp_path / "crate" / "crate.usd"
    U.write_asset_usd(path, "crate", cube_mesh(), U.MaterialSpec(), meters_per_unit=0.01)
    return path


@pytest.fixture
def mapped(tmp_path) -> Path:
    folder = tmp_path / "crate"
    write_textures(folder)
    path = folder / "crate.usd"
    U.write_asset_usd(path, "crate", cube_mesh(), MAPS)
    return path


def edit(path: Path, fn) -> None:
    """Apply fn(stage) to the file on disk and save it (to make deliberately broken assets)."""
    layer = Sdf.Layer.FindOrOpen(str(path))
    layer.Reload(force=True)
    stage = Usd.Stage.Open(layer)
    fn(stage)
    assert layer.Save()


# --------------------------------------------------------------------------- round trip


def test_cube_round_trips_at_float32(plain):
    mesh = cube_mesh()
    got = U.read_asset_usd(plain)
    assert got["translate"] == (0.0, 0.0, 0.0)
    np.testing.assert_array_equal(got["points"], mesh.points.astype(np.float32))
    np.testing.assert_array_equal(got["face_indices"], mesh.face_indices)
    np.testing.assert_array_equal(got["corner_normals"], mesh.corner_normals.astype(np.float32))
    np.testing.assert_array_equal(got["corner_uvs"], mesh.corner_uvs.astype(np.float32))
    np.testing.assert_array_equal(got["corner_tangents"], mesh.corner_tangents.astype(np.float32))
    assert got["corner_normals"].shape == (12, 3, 3)  # 36 corners, faceVarying
    np.testing.assert_allclose(got["extent"], [mesh.points.min(0), mesh.points.max(0)], atol=1e-7)


def test_tangent_signs_survive(plain):
    w = U.read_asset_usd(plain)["corner_tangents"][..., 3]
    assert set(np.unique(w)) == {-1.0, 1.0}
    np.testing.assert_array_equal(w, cube_mesh().corner_tangents[..., 3])


def test_file_conventions(plain):
    assert plain.read_bytes()[:8] == b"PXR-USDC"
    got = U.read_asset_usd(plain)
    assert got["format"] == "usdc"
    assert got["default_prim"] == "/crate" and got["kind"] == "component"
    assert got["up_axis"] == "Y" and got["meters_per_unit"] == 0.01
    assert got["subdivision_scheme"] == "none" and got["orientation"] == "rightHanded"
    assert got["double_sided"] is False
    stage = Usd.Stage.Open(str(plain))
    types = {str(p.GetPath()): p.GetTypeName() for p in stage.Traverse()}
    assert types == {
        "/crate": "Xform", "/crate/Mesh": "Mesh", "/crate/Materials": "Scope",
        "/crate/Materials/Material": "Material", "/crate/Materials/Material/PreviewSurface": "Shader",
    }
    mesh = stage.GetPrimAtPath("/crate/Mesh")
    assert mesh.HasAPI(UsdShade.MaterialBindingAPI)
    assert mesh.GetAttribute("primvars:st").GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray
    assert mesh.GetAttribute("primvars:tangents").GetTypeName() == Sdf.ValueTypeNames.Float4Array
    assert mesh.GetAttribute("points").GetTypeName() == Sdf.ValueTypeNames.Point3fArray
    assert [p.name for p in plain.parent.iterdir()] == ["crate.usd"]  # no temp file left


def test_asset_name_is_sanitised(tmp_path):
    path = tmp_path / "3d-scan.v2.usd"
    U.write_asset_usd(path, "3d-scan.v2", cube_mesh(), U.MaterialSpec())
    assert U.read_asset_usd(path)["default_prim"] == "/_3d_scan_v2"
    assert U.prim_name("Über Statue") == "_ber_Statue"
    assert U.prim_name("") == "asset"


def test_material_without_maps(plain):
    got = U.read_asset_usd(plain)
    surf = got["material"]["surface"]
    assert surf["useSpecularWorkflow"] == 1
    assert surf["diffuseColor"] == pytest.approx((0.7, 0.7, 0.7))
    assert surf["specularColor"] == pytest.approx((0.04, 0.04, 0.04))
    assert surf["roughness"] == pytest.approx(math.sqrt(2 / 34), rel=1e-6)
    assert got["textures"] == {} and got["environment"] is None
    assert got["material"]["connections"] == {}
    assert (got["height_scale"], got["height_bias"], got["shininess"]) == (1.0, 0.0, 32.0)


def test_material_with_maps(mapped):
    got = U.read_asset_usd(mapped)
    folder = mapped.parent
    tex = got["textures"]
    assert set(tex) == {"normal", "height", "object_normal"}
    normal = tex["normal"]
    assert normal["file"] == "./textures/crate_normal.png"
    assert Path(normal["resolved"]) == folder / "textures" / "crate_normal.png"
    assert normal["sourceColorSpace"] == "raw"
    assert normal["scale"] == (2.0, 2.0, 2.0, 1.0) and normal["bias"] == (-1.0, -1.0, -1.0, 0.0)
    assert normal["wrapS"] == normal["wrapT"] == C.USD_TEXTURE_WRAP
    assert normal["st_primvar"] == "st"
    height = tex["height"]
    assert height["sourceColorSpace"] == "raw" and Path(height["resolved"]).is_file()
    # displacement = texel * height_scale + height_bias, in object units
    assert height["scale"][:3] == pytest.approx((0.02,) * 3) and height["bias"][:3] == pytest.approx((-0.0125,) * 3)
    assert got["height_scale"] == 0.02 and got["height_bias"] == -0.0125
    assert got["reflectivity"] == 0.3 and got["shininess"] == 64.0 and got["normal_map_bits"] == 16
    conns = got["material"]["connections"]
    assert conns["normal"].endswith("/NormalTexture.outputs:rgb")
    assert conns["displacement"].endswith("/HeightTexture.outputs:r")
    assert not any("ObjectNormalTexture" in c for c in conns.values())  # findable, not wired
    assert Path(tex["object_normal"]["resolved"]).is_file()
    env = got["environment"]
    assert env["file"] == "./textures/studio.exr" and env["format"] == "latlong" and Path(env["resolved"]).is_file()


def test_rewrite_in_same_process_is_seen(plain):
    U.read_asset_usd(plain)
    moved = cube_mesh()
    moved = U.UsdMeshData(moved.points * 2, moved.face_indices, moved.corner_normals, moved.corner_uvs,
                          moved.corner_tangents)
    U.write_asset_usd(plain, "crate", moved, U.MaterialSpec())
    np.testing.assert_array_equal(U.read_asset_usd(plain)["points"], moved.points.astype(np.float32))


# --------------------------------------------------------------------------- atomic write, bad input


def test_failed_write_keeps_previous_file(plain, monkeypatch):
    before = plain.read_bytes()
    bad = U.MaterialSpec(normal_map="/abs/normal.png")
    with pytest.raises(ExportError, match="relative"):
        U.write_asset_usd(plain, "crate", cube_mesh(), bad)

    def boom(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(U, "_author_stage", boom)
    with pytest.raises(ExportError, match="disk on fire") as info:
        U.write_asset_usd(plain, "crate", cube_mesh(), U.MaterialSpec())
    assert info.value.asset == "crate" and info.value.stage == "usd"
    assert plain.read_bytes() == before
    assert [p.name for p in plain.parent.iterdir()] == ["crate.usd"]


@pytest.mark.parametrize("breakage", ["tangent_w_zero", "index_out_of_range", "nan_normal", "bad_shape"])
def test_bad_mesh_is_refused(tmp_path, breakage):
    m = cube_mesh()
    t, f, n, uv = m.corner_tangents.copy(), m.face_indices.copy(), m.corner_normals.copy(), m.corner_uvs
    if breakage == "tangent_w_zero":
        t[0, 0, 3] = 0.0
    elif breakage == "index_out_of_range":
        f[0, 0] = 8
    elif breakage == "nan_normal":
        n[1, 1, 1] = np.nan
    else:
        uv = uv[:-1]
    with pytest.raises(ExportError):
        U.write_asset_usd(tmp_path / "x.usd", "x", U.UsdMeshData(m.points, f, n, uv, t), U.MaterialSpec())
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------- validation


def test_validators_are_loaded():
    names = {v.GetMetadata().name for v in U.usd_validators()}
    assert len(names) >= 25
    assert {"usdValidation:StageMetadataChecker", "usdShadeValidators:NormalMapTextureValidator",
            "usdShadeValidators:ShaderSdrCompliance", "usdUtilsValidators:MissingReferenceValidator"} <= names
    rules = {r.__name__ for r in U.asset_validator_rules()}
    assert len(rules) >= 40
    assert {"DefaultPrimChecker", "UsdMaterialBindingApi", "AnchoredAssetPathsChecker"} <= rules


def test_clean_asset_without_maps_validates(plain):
    assert U.validate_usd(plain) == []


def test_clean_asset_with_maps_validates(mapped):
    assert U.validate_usd(mapped) == []


def test_missing_default_prim_is_reported_by_both_validators(plain):
    edit(plain, lambda stage: stage.ClearDefaultPrim())
    messages = U.validate_usd(plain, contract=False)
    assert any(m.startswith("UsdValidation usdValidation:StageMetadataChecker") for m in messages)
    assert any(m.startswith("AssetValidator DefaultPrimChecker") for m in messages)


def test_absolute_texture_path_is_reported(mapped):
    absolute = str(mapped.parent / MAPS.normal_map)
    edit(mapped, lambda stage: stage.GetPrimAtPath("/crate/Materials/Material/NormalTexture")
         .GetAttribute("inputs:file").Set(Sdf.AssetPath(absolute)))
    messages = U.validate_usd(mapped, contract=False)
    assert any(m.startswith("AssetValidator AnchoredAssetPathsChecker") for m in messages)


def test_missing_texture_and_srgb_normal_map_are_reported(mapped):
    (mapped.parent / MAPS.height_map).unlink()
    edit(mapped, lambda stage: stage.GetPrimAtPath("/crate/Materials/Material/NormalTexture")
         .GetAttribute("inputs:sourceColorSpace").Set("sRGB"))
    messages = U.validate_usd(mapped, contract=False)
    assert any("MissingReferenceValidator" in m and "crate_height.png" in m for m in messages)
    assert any("NormalMapTextureValidator" in m and "raw" in m for m in messages)


def test_token_varname_is_rejected_by_sdr_compliance(mapped):
    def retype(stage):
        reader = stage.GetPrimAtPath("/crate/Materials/Material/StReader")
        reader.RemoveProperty("inputs:varname")
        reader.CreateAttribute("inputs:varname", Sdf.ValueTypeNames.Token).Set("st")

    edit(mapped, retype)
    messages = U.validate_usd(mapped, contract=False)
    assert any("ShaderSdrCompliance" in m and "varname" in m for m in messages)


def test_missing_binding_is_a_contract_problem(plain):
    edit(plain, lambda stage: stage.GetPrimAtPath("/crate/Mesh").RemoveProperty("material:binding"))
    assert U.validate_usd(plain, contract=False) == []  # neither validator requires a binding
    assert any("no material bound" in m for m in U.validate_usd(plain))


def test_translate_is_kept_in_double_on_the_mesh(tmp_path):
    m = cube_mesh()
    centre = (1000.25, -2.5, 1e6 + 0.125)  # far from the origin: float32 could not hold it
    path = tmp_path / "far.usd"
    U.write_asset_usd(path, "far", U.UsdMeshData(m.points, m.face_indices, m.corner_normals, m.corner_uvs,
                                                 m.corner_tangents, translate=centre), U.MaterialSpec())
    got = U.read_asset_usd(path)
    assert got["translate"] == centre
    np.testing.assert_array_equal(got["points"], m.points.astype(np.float32))
    stage = Usd.Stage.Open(str(path))
    assert not stage.GetPrimAtPath("/far").GetAttribute("xformOpOrder").HasAuthoredValue()  # root left free
    assert U.validate_usd(path) == []
