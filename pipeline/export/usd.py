"""Write the lo-poly asset as one USD layer, read it back as an engine would, validate it.

Layout of ``<asset>.usd`` (binary crate, one root layer, every prim typed)::

    /<Asset>                      Xform, kind=component, assetInfo (name, identifier), the stage's defaultPrim;
                                  with a LOD chain: variant set "LOD" (LOD0, LOD1, ...; selection LOD0)
        Mesh                      Mesh: triangles, faceVarying normals / st / tangents; with a LOD
                                  chain authored in each LOD variant (same path, lopoly:lodScreenSize,
                                  every LOD bound to the one Material below)
        Materials                 Scope
            Material              Material (+ lopoly:* custom attributes)
                PreviewSurface    Shader UsdPreviewSurface, specular workflow
                StReader          Shader UsdPrimvarReader_float2 (varname <- Material input)
                NormalTexture     Shader UsdUVTexture -> PreviewSurface.inputs:normal
                HeightTexture     Shader UsdUVTexture .r -> PreviewSurface.inputs:displacement
                ObjectNormalTexture  Shader UsdUVTexture, not wired (found by name)
                BaseColorTexture  Shader UsdUVTexture .rgb -> PreviewSurface.inputs:diffuseColor
                OcclusionTexture  Shader UsdUVTexture .r -> PreviewSurface.inputs:occlusion
                BentNormalTexture  Shader UsdUVTexture, not wired (found by name)
                ThicknessTexture  Shader UsdUVTexture, not wired (found by name)
            Material_LOD<k>       a LOD with its own UV layout (UsdMeshData.material): the same prims,
                                  its own textures, bound to that LOD's Mesh alone
        Environment               DomeLight, latlong texture (only when an environment map is given)

With ``payload`` (setting usd_payload) the geometry is authored in ``<asset>_geometry.usd``
instead: without a chain its Mesh under its own /<Asset> defaultPrim, which the root prim loads as
a payload; with one, each LOD's Mesh under /LOD0, /LOD1, ..., and each variant of the root prim's
``LOD`` variant set (in the root layer) loads its LOD's prim as a payload. The root layer keeps the
rest, so the variants can be listed and chosen before any geometry is loaded.

Encodings (the contract between the baker and whoever reads the file):

- Tangent-space normal map: OpenGL (+Y), texel = n * 0.5 + 0.5, raw colour space;
  ``scale = (2, 2, 2, 1)``, ``bias = (-1, -1, -1, 0)`` decode it to [-1, 1].
- Height map: normalised texel t = (h - min) / (max - min). The texture's
  ``scale = (height_scale,)*3 + (1,)`` and ``bias = (height_bias,)*3 + (0,)`` make
  ``outputs:r`` the signed displacement ``h = t * height_scale + height_bias`` in object
  units along the normal (so height_scale = max - min, height_bias = min). The same two
  numbers are on the Material as ``lopoly:heightScale`` / ``lopoly:heightBias``.
- Base colour: 8-bit sRGB-encoded PNG (tagged sRGB), ``sourceColorSpace = "sRGB"``, scale 1
  and bias 0: the texture's ``outputs:rgb`` is the linear albedo (``inputs:diffuseColor`` keeps
  the material's constant as its value, which the connection overrides).
- Ambient occlusion: 8-bit raw PNG of the unoccluded fraction, ``outputs:r`` -> ``inputs:occlusion``.
- Phong shininess s becomes ``roughness = sqrt(2 / (s + 2))``: the Beckmann slope that
  Walter et al. 2007 ("Microfacet models for refraction") pair with a Phong exponent,
  authored as roughness as the product issue asks. A renderer that squares roughness into
  its alpha sees a narrower lobe than that Phong lobe; the raw exponent is kept as
  ``lopoly:shininess`` for one that wants the exact value. ``reflectivity`` is authored as
  ``inputs:metallic`` — a hint only: the specular workflow ignores it — and as
  ``lopoly:reflectivity``.

Validation runs the OpenUSD validation framework (every validator in
``UsdValidation.ValidationRegistry``: 30 in usd-core 26.11) and the Omniverse Asset
Validator (the 40 rules its default plugin registers plus 3 non-default asset-path
rules), and by default lopoly's own contract_problems() for what neither counts as an
error: an unbound mesh, a wrong kind, a normal map's scale/bias (only a warning there),
"../" paths. An absolute texture path is caught only by the asset validator's
AnchoredAssetPathsChecker, which is off by default, hence enabled here; a token-typed
``inputs:varname`` is an error for usdShadeValidators:ShaderSdrCompliance (Sdr types it
string since USD 21.11), so the reader's varname is a string connected to a Material input.
"""
from __future__ import annotations

import math
import os
import re
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
from pxr import Gf, Kind, Sdf, Tf, Usd, UsdGeom, UsdShade, UsdValidation, Vt

from .. import constants as C
from ..errors import ExportError
from ..schema import MATERIAL

STAGE = "usd"


@dataclass(frozen=True)
class MaterialSpec:
    """What the lo-poly surface looks like; texture names are relative to the USD file."""

    # Linear RGB albedo (defaults: the material keys of pipeline/schema.py).
    diffuse: tuple[float, float, float] = MATERIAL["diffuse"].default
    # Linear RGB F0 (specular workflow).
    specular: tuple[float, float, float] = MATERIAL["specular"].default
    # Phong exponent; exported as roughness = sqrt(2 / (shininess + 2)).
    shininess: float = MATERIAL["shininess"].default
    # 0..1; exported as inputs:metallic (a hint, ignored by the specular workflow) and lopoly:reflectivity.
    reflectivity: float = MATERIAL["reflectivity"].default
    # Tangent-space normal map beside the USD (OpenGL +Y, raw), e.g. "textures/a_normal.png".
    normal_map: str | None = None
    # Bit depth of the normal map image (recorded as lopoly:normalMapBits).
    normal_map_bits: int = 16
    # Object-space normal map, authored as an unwired UsdUVTexture named ObjectNormalTexture.
    object_normal_map: str | None = None
    # Normalised height PNG; displacement = value * height_scale + height_bias (object units).
    height_map: str | None = None
    height_scale: float = 1.0
    height_bias: float = 0.0
    # Base colour (8-bit sRGB PNG), wired to inputs:diffuseColor with sourceColorSpace "sRGB".
    base_color_map: str | None = None
    # Ambient occlusion (8-bit raw PNG, the unoccluded fraction), wired to inputs:occlusion.
    occlusion_map: str | None = None
    # Bent normals (tangent space, encoded as normal_map), an unwired UsdUVTexture named BentNormalTexture.
    bent_normal_map: str | None = None
    # Thickness (8-bit raw, fraction of the bake's reach), an unwired UsdUVTexture named ThicknessTexture.
    thickness_map: str | None = None
    # Signed mean curvature (8-bit raw, 0.5 flat), an unwired UsdUVTexture named CurvatureTexture whose
    # scale / bias (2 R, -R with R = curvature_range) give H in 1 / object units, convex positive.
    curvature_map: str | None = None
    curvature_range: float = 1.0
    # Latlong EXR lighting the asset (UsdLux.DomeLight), optional.
    environment_map: str | None = None


@dataclass(frozen=True)
class UsdMeshData:
    """Export-ready triangle mesh with per-corner attributes.

    points: (n, 3) float64 object units, Y up, already re-centred (written as float32).
    face_indices: (m, 3) int, counter-clockwise = front (rightHanded).
    corner_normals: (m, 3, 3) unit normals per triangle corner (faceVarying).
    corner_uvs: (m, 3, 2) per corner, origin lower-left.
    corner_tangents: (m, 3, 4) xyz tangent, w = bitangent sign (+1 / -1, glTF convention).
    translate: object-space offset the caller removed when re-centring; authored (double
        precision) as the Mesh prim's xformOp:translate when non-zero, so the asset keeps
        its place while points stay small in float32 and the root Xform stays free for
        whoever references the asset.
    """

    points: np.ndarray
    face_indices: np.ndarray
    corner_normals: np.ndarray
    corner_uvs: np.ndarray
    corner_tangents: np.ndarray
    translate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # A LOD's screen size (share of the view's height its bounding sphere covers below which it
    # is drawn), authored as the Mesh's lopoly:lodScreenSize; None: not a LOD of a chain.
    screen_size: float | None = None
    # A LOD k > 0 with its own UV layout: its own material (its own textures), authored as
    # Materials/Material_LOD<k> and bound to that LOD's Mesh alone; None: the asset's one Material.
    material: MaterialSpec | None = None


def roughness_from_shininess(shininess: float) -> float:
    """UsdPreviewSurface roughness for a Phong exponent: sqrt(2 / (s + 2)), in (0, 1] for s >= 0."""
    return float(math.sqrt(2.0 / (max(float(shininess), 0.0) + 2.0)))


def prim_name(asset_name: str) -> str:
    """A valid ASCII USD prim identifier for an asset name.

    Characters outside [A-Za-z0-9_] become '_'; a leading digit gets a '_' prefix (so
    "3d-scan.v2" -> "_3d_scan_v2", where Tf.MakeValidIdentifier would drop the digit).
    """
    name = re.sub(r"[^A-Za-z0-9_]", "_", asset_name or "")
    if not name.strip("_"):
        name = "asset"
    if name[0].isdigit():
        name = "_" + name
    assert Tf.IsValidIdentifier(name), name
    return name


# --------------------------------------------------------------------------- write


def _fail(asset: str, cause: str) -> ExportError:
    return ExportError(cause, asset=asset, stage=STAGE)


def _check_mesh(asset: str, mesh: UsdMeshData) -> tuple[np.ndarray, ...]:
    pts = np.asarray(mesh.points, dtype=np.float64)
    faces = np.asarray(mesh.face_indices)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise _fail(asset, f"points must be (n, 3) with n > 0, got {pts.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
        raise _fail(asset, f"face_indices must be (m, 3) with m > 0, got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise _fail(asset, f"face_indices must be integers, got {faces.dtype}")
    if faces.min() < 0 or faces.max() >= pts.shape[0]:
        raise _fail(asset, "face_indices out of range of points")
    m = faces.shape[0]
    arrays = []
    for label, arr, k in (
        ("corner_normals", mesh.corner_normals, 3),
        ("corner_uvs", mesh.corner_uvs, 2),
        ("corner_tangents", mesh.corner_tangents, 4),
    ):
        a = np.asarray(arr, dtype=np.float64)
        if a.shape != (m, 3, k):
            raise _fail(asset, f"{label} must be {(m, 3, k)}, got {a.shape}")
        if not np.isfinite(a).all():
            raise _fail(asset, f"{label} has non-finite values")
        arrays.append(a)
    if not np.isfinite(pts).all():
        raise _fail(asset, "points have non-finite values")
    t = np.asarray(mesh.translate, dtype=np.float64)
    if t.shape != (3,) or not np.isfinite(t).all():
        raise _fail(asset, f"translate must be 3 finite floats, got {mesh.translate!r}")
    if np.abs(pts).max() > np.finfo(np.float32).max:
        raise _fail(asset, "points overflow float32")
    w = arrays[2][..., 3]
    if not np.isin(w, C.TANGENT_SIGN_VALUES).all():
        raise _fail(asset, "corner_tangents w must be exactly +1 or -1 (bitangent sign)")
    return (pts, faces.astype(np.int64), *arrays, t)


def _relative_asset_path(asset: str, name: str) -> str:
    """``./name`` in posix form; absolute paths and paths leaving the asset folder are refused."""
    text = str(name).replace("\\", "/")
    p = PurePosixPath(text)
    if p.is_absolute() or (len(text) > 1 and text[1] == ":") or "://" in text:
        raise _fail(asset, f"texture path must be relative to the USD file, got {name!r}")
    if ".." in p.parts:
        raise _fail(asset, f"texture path must stay inside the asset folder, got {name!r}")
    parts = [q for q in p.parts if q not in (".", "")]
    if not parts:
        raise _fail(asset, f"empty texture path {name!r}")
    return "./" + "/".join(parts)


def _check_material(asset: str, material: MaterialSpec) -> None:
    """Refuse what would make an invalid or non-portable material, before any file is touched."""
    for label, value in (("diffuse", material.diffuse), ("specular", material.specular)):
        v = np.asarray(value, dtype=np.float64)
        if v.shape != (3,) or not np.isfinite(v).all():
            raise _fail(asset, f"{label} must be 3 finite floats, got {value!r}")
    for label, value in (("shininess", material.shininess), ("reflectivity", material.reflectivity),
                         ("height_scale", material.height_scale), ("height_bias", material.height_bias)):
        if not math.isfinite(float(value)):
            raise _fail(asset, f"{label} must be finite, got {value!r}")
    if material.shininess < 0:
        raise _fail(asset, f"shininess must be >= 0, got {material.shininess!r}")
    for name in (material.normal_map, material.object_normal_map, material.height_map,
                 material.base_color_map, material.occlusion_map, material.bent_normal_map, material.thickness_map,
                 material.curvature_map, material.environment_map):
        if name is not None:
            _relative_asset_path(asset, name)


def _author_mesh(stage, path, mesh_arrays, screen_size: float | None):
    """Define the Mesh prim at ``path`` (in the stage's current edit target) from _check_mesh's arrays."""
    pts, faces, normals, uvs, tangents, translate = mesh_arrays
    m = faces.shape[0]
    usd_mesh = UsdGeom.Mesh.Define(stage, path)
    points32 = pts.astype(np.float32)
    usd_mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points32))
    usd_mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(m, 3, dtype=np.int32)))
    usd_mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1).astype(np.int32)))
    usd_mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    usd_mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    usd_mesh.CreateDoubleSidedAttr(False)
    if np.any(translate != 0.0):
        usd_mesh.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, translate)))
    lo, hi = points32.min(axis=0), points32.max(axis=0)
    usd_mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    usd_mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals.reshape(-1, 3).astype(np.float32)))
    usd_mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    pv_api = UsdGeom.PrimvarsAPI(usd_mesh)
    st = pv_api.CreatePrimvar(C.USD_ST_PRIMVAR, Sdf.ValueTypeNames.TexCoord2fArray,
                              UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray.FromNumpy(uvs.reshape(-1, 2).astype(np.float32)))
    tan = pv_api.CreatePrimvar("tangents", Sdf.ValueTypeNames.Float4Array, UsdGeom.Tokens.faceVarying)
    tan.Set(Vt.Vec4fArray.FromNumpy(tangents.reshape(-1, 4).astype(np.float32)))
    if screen_size is not None:
        usd_mesh.GetPrim().CreateAttribute(f"{C.USD_CUSTOM_NAMESPACE}:{C.USD_LOD_SCREEN_SIZE}",
                                           Sdf.ValueTypeNames.Float, custom=True).Set(float(screen_size))
    return usd_mesh


def lod_material_name(k: int, own: bool) -> str:
    """The Material of LOD k in the Materials scope: ``Material``, or ``Material_LOD<k>`` for a LOD
    with its own material (UsdMeshData.material)."""
    return f"{C.USD_LOD_MATERIAL_PREFIX}{lod_variant(k)}" if own else C.USD_MATERIAL_PRIM


def _author_lod_variants(stage, root_prim, mesh_path, lods, bind) -> None:
    """The ``LOD`` variant set on root_prim: per LOD (arrays, screen size, own material), LOD0
    first, a variant authoring the Mesh at mesh_path, passed to bind(k, prim); selection LOD0."""
    vset = root_prim.GetVariantSets().AddVariantSet(C.USD_LOD_VARIANT_SET)
    for k, (arrays, screen_size, _material) in enumerate(lods):
        vset.AddVariant(lod_variant(k))
        vset.SetVariantSelection(lod_variant(k))
        with vset.GetVariantEditContext():
            bind(k, _author_mesh(stage, mesh_path, arrays, screen_size).GetPrim())
    vset.SetVariantSelection(lod_variant(0))


def _set_stage_metrics(stage, meters_per_unit: float) -> None:
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))


def geometry_prim(root_name: str, lod: int | None) -> Sdf.Path:
    """The prim of the payload layer that the root prim (lod None) or LOD ``lod``'s variant loads."""
    return Sdf.Path.absoluteRootPath.AppendChild(root_name if lod is None else lod_variant(lod))


def _author_geometry_layer(stage, root_name: str, mesh_arrays, lods, meters_per_unit: float) -> None:
    """The payload layer (``<asset>_geometry.usd``): without a chain /<Asset> (its defaultPrim)
    holding the Mesh; with one, /LOD0, /LOD1, ... (LOD0 the defaultPrim) each holding its LOD's
    Mesh. Each Mesh is bound by path to <its prim>/Materials/Material (a LOD with its own material:
    Material_LOD<k>), which the payload maps onto the root prim's /<Asset>/Materials/... of the
    root layer in the composed stage."""
    _set_stage_metrics(stage, meters_per_unit)
    parts = ([(None, mesh_arrays, None, None)] if not lods
             else [(k, arrays, size, own) for k, (arrays, size, own) in enumerate(lods)])
    for k, arrays, screen_size, own in parts:
        prim_path = geometry_prim(root_name, k)
        prim = UsdGeom.Xform.Define(stage, prim_path)
        if k in (None, 0):
            stage.SetDefaultPrim(prim.GetPrim())
        mesh = _author_mesh(stage, prim_path.AppendChild(C.USD_MESH_PRIM), arrays, screen_size).GetPrim()
        UsdShade.MaterialBindingAPI.Apply(mesh)
        mesh.CreateRelationship(UsdShade.Tokens.materialBinding, custom=False).SetTargets(
            [prim_path.AppendChild(C.USD_MATERIALS_SCOPE).AppendChild(lod_material_name(k or 0, own is not None))])


def _author_material(stage, asset: str, mat_path, material: MaterialSpec):
    """Define the Material at ``mat_path`` (UsdPreviewSurface, its textures, lopoly:* attributes)
    from ``material``; returns the UsdShade.Material."""
    mat = UsdShade.Material.Define(stage, mat_path)
    surf = UsdShade.Shader.Define(stage, mat_path.AppendChild(C.USD_SURFACE_SHADER))
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*map(float, material.diffuse)))
    surf.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    surf.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*map(float, material.specular)))
    surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(roughness_from_shininess(material.shininess))
    surf.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(float(np.clip(material.reflectivity, 0.0, 1.0)))
    surf_out = surf.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    mat.CreateSurfaceOutput().ConnectToSource(surf_out)

    textures = [material.normal_map, material.height_map, material.object_normal_map, material.base_color_map,
                material.occlusion_map, material.bent_normal_map, material.thickness_map, material.curvature_map]
    if any(t is not None for t in textures):
        st_input = mat.CreateInput(C.USD_ST_MATERIAL_INPUT, Sdf.ValueTypeNames.String)
        st_input.Set(C.USD_ST_PRIMVAR)
        reader = UsdShade.Shader.Define(stage, mat_path.AppendChild(C.USD_ST_READER))
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).ConnectToSource(st_input)
        st_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

        def texture(name: str, file: str, scale, bias, fallback=None, color_space: str = "raw"):
            tex = UsdShade.Shader.Define(stage, mat_path.AppendChild(name))
            tex.CreateIdAttr("UsdUVTexture")
            tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(_relative_asset_path(asset, file)))
            tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_out)
            tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(color_space)
            tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(C.USD_TEXTURE_WRAP)
            tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(C.USD_TEXTURE_WRAP)
            tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*map(float, scale)))
            tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*map(float, bias)))
            if fallback is not None:
                tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*map(float, fallback)))
            return tex

        if material.normal_map is not None:
            tex = texture(C.USD_NORMAL_TEXTURE, material.normal_map, C.USD_NORMAL_MAP_SCALE,
                          C.USD_NORMAL_MAP_BIAS, C.USD_NORMAL_MAP_FALLBACK)
            rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
            surf.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(rgb)
        if material.height_map is not None:
            s, b = float(material.height_scale), float(material.height_bias)
            tex = texture(C.USD_HEIGHT_TEXTURE, material.height_map, (s, s, s, 1.0), (b, b, b, 0.0))
            r = tex.CreateOutput("r", Sdf.ValueTypeNames.Float)
            surf.CreateInput("displacement", Sdf.ValueTypeNames.Float).ConnectToSource(r)
            disp_out = surf.CreateOutput("displacement", Sdf.ValueTypeNames.Token)
            mat.CreateDisplacementOutput().ConnectToSource(disp_out)
        if material.object_normal_map is not None:
            tex = texture(C.USD_OBJECT_NORMAL_TEXTURE, material.object_normal_map, C.USD_NORMAL_MAP_SCALE,
                          C.USD_NORMAL_MAP_BIAS)
            tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        if material.base_color_map is not None:
            tex = texture(C.USD_BASE_COLOR_TEXTURE, material.base_color_map, (1, 1, 1, 1), (0, 0, 0, 0),
                          color_space="sRGB")
            rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
            surf.GetInput("diffuseColor").ConnectToSource(rgb)
        if material.occlusion_map is not None:
            tex = texture(C.USD_OCCLUSION_TEXTURE, material.occlusion_map, (1, 1, 1, 1), (0, 0, 0, 0))
            r = tex.CreateOutput("r", Sdf.ValueTypeNames.Float)
            surf.CreateInput("occlusion", Sdf.ValueTypeNames.Float).ConnectToSource(r)
        if material.bent_normal_map is not None:
            tex = texture(C.USD_BENT_NORMAL_TEXTURE, material.bent_normal_map, C.USD_NORMAL_MAP_SCALE,
                          C.USD_NORMAL_MAP_BIAS)
            tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        if material.thickness_map is not None:
            tex = texture(C.USD_THICKNESS_TEXTURE, material.thickness_map, (1, 1, 1, 1), (0, 0, 0, 0))
            tex.CreateOutput("r", Sdf.ValueTypeNames.Float)
        if material.curvature_map is not None:
            r = float(material.curvature_range)
            tex = texture(C.USD_CURVATURE_TEXTURE, material.curvature_map, (2 * r, 2 * r, 2 * r, 1), (-r, -r, -r, 0))
            tex.CreateOutput("r", Sdf.ValueTypeNames.Float)

    mat_prim = mat.GetPrim()
    ns = C.USD_CUSTOM_NAMESPACE
    for attr_name, value in (
        ("heightScale", float(material.height_scale)),
        ("heightBias", float(material.height_bias)),
        ("reflectivity", float(material.reflectivity)),
        ("shininess", float(material.shininess)),
    ):
        mat_prim.CreateAttribute(f"{ns}:{attr_name}", Sdf.ValueTypeNames.Double, custom=True).Set(value)
    mat_prim.CreateAttribute(f"{ns}:normalMapBits", Sdf.ValueTypeNames.Int, custom=True).Set(
        int(material.normal_map_bits))
    return mat


def _author_stage(stage, asset: str, root_name: str, mesh_arrays, material: MaterialSpec,
                  meters_per_unit: float, source_name: str, identifier: str, lods=(),
                  payload: str | None = None) -> None:
    """lods: (arrays, screen size, own MaterialSpec or None) of every LOD, LOD0 first, when there is
    a chain (else empty: mesh_arrays is the one Mesh, authored directly under the root as without
    LODs); a LOD's own material is authored beside the asset's one (lod_material_name) and bound to
    it. payload: the geometry layer's asset path; the root prim then gets that payload instead of
    any Mesh."""
    _set_stage_metrics(stage, meters_per_unit)

    root_path = Sdf.Path.absoluteRootPath.AppendChild(root_name)
    root = UsdGeom.Xform.Define(stage, root_path)
    stage.SetDefaultPrim(root.GetPrim())
    model = Usd.ModelAPI(root.GetPrim())
    model.SetKind(Kind.Tokens.component)
    model.SetAssetName(source_name)  # the input's own name, whatever characters it has
    model.SetAssetIdentifier(Sdf.AssetPath(identifier))

    # --- mesh (a chain's meshes are authored in the LOD variants, once the material exists)
    mesh_path = root_path.AppendChild(C.USD_MESH_PRIM)
    usd_mesh = None if lods or payload else _author_mesh(stage, mesh_path, mesh_arrays, None)
    if payload is not None and not lods:
        root.GetPrim().GetPayloads().AddPayload(Sdf.Payload(payload, geometry_prim(root_name, None)))
    elif payload is not None:  # the LOD variant set above the payloads: chosen before anything loads
        vset = root.GetPrim().GetVariantSets().AddVariantSet(C.USD_LOD_VARIANT_SET)
        for k in range(len(lods)):
            vset.AddVariant(lod_variant(k))
            vset.SetVariantSelection(lod_variant(k))
            with vset.GetVariantEditContext():
                root.GetPrim().GetPayloads().AddPayload(Sdf.Payload(payload, geometry_prim(root_name, k)))
        vset.SetVariantSelection(lod_variant(0))

    # --- material(s)
    scope = UsdGeom.Scope.Define(stage, root_path.AppendChild(C.USD_MATERIALS_SCOPE))
    mat = _author_material(stage, asset, scope.GetPath().AppendChild(C.USD_MATERIAL_PRIM), material)
    bound = {k: _author_material(stage, asset, scope.GetPath().AppendChild(lod_material_name(k, True)), own)
             for k, (_arrays, _size, own) in enumerate(lods) if own is not None}

    if usd_mesh is not None:
        UsdShade.MaterialBindingAPI.Apply(usd_mesh.GetPrim()).Bind(mat)
    elif payload is None:  # the LOD variant set: one Mesh at the same path per variant, all bound to the one material
        _author_lod_variants(stage, root.GetPrim(), mesh_path, lods,
                             lambda k, prim: UsdShade.MaterialBindingAPI.Apply(prim).Bind(bound.get(k, mat)))

    # --- environment
    if material.environment_map is not None:
        from pxr import UsdLux  # imported only where an asset has an environment

        dome = UsdLux.DomeLight.Define(stage, root_path.AppendChild(C.USD_DOME_LIGHT))
        dome.CreateTextureFileAttr(Sdf.AssetPath(_relative_asset_path(asset, material.environment_map)))
        dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)


def lod_variant(k: int) -> str:
    """The name of LOD k's variant in the ``LOD`` variant set: LOD0, LOD1, ..."""
    return f"LOD{int(k)}"


def write_asset_usd(path: Path, asset_name: str, mesh: UsdMeshData, material: MaterialSpec,
                    meters_per_unit: float = 1.0, source_name: str | None = None,
                    lods: list[UsdMeshData] | tuple = (), payload: bool = False) -> None:
    """Write ``path`` (e.g. OUT/<asset>/<asset>.usd) as one binary-crate USD layer, atomically.

    The root prim's assetInfo: ``name`` = source_name (the input file's own name; the asset name
    when None), ``identifier`` = ``./<file name>``.

    lods: LOD1.. meshes. With any, the root prim holds a variant set ``LOD`` (variants LOD0 =
    ``mesh``, LOD1, ...; selection LOD0), each authoring the Mesh at the same path
    ``/<Asset>/Mesh`` with its ``lopoly:lodScreenSize`` and bound to the one Material of the
    ``Materials`` scope, which lies outside the variants (a LOD with its own ``material``: to its
    own Material_LOD<k> beside it); without, the Mesh is authored directly.

    payload: the geometry goes into ``<stem>_geometry.usd`` beside ``path`` (written first,
    atomically too): the Mesh, which the root prim loads as a payload, or one prim per LOD, which
    each variant of the root prim's ``LOD`` variant set loads as a payload (the variant set stays in
    the root layer, above the payloads, so a LOD is chosen before any geometry loads); the root
    layer keeps the root prim (kind, assetInfo), the Materials scope and the environment.

    Preconditions: ``mesh`` as documented on UsdMeshData (finite, in range, tangent w = ±1);
    texture names in ``material`` are relative to ``path``'s folder (the files themselves
    may be written before or after; validate_usd checks that they resolve).
    The layer is saved to a temporary file in the same folder and moved over ``path``
    with os.replace, so ``path`` is either the previous complete file or the new one.
    Raises ExportError (stage "usd") on bad input or a failed write; no temp file is left.
    """
    path = Path(path)
    if not (isinstance(meters_per_unit, (int, float)) and math.isfinite(meters_per_unit)
            and meters_per_unit > 0):
        raise _fail(asset_name, f"metersPerUnit must be a positive number, got {meters_per_unit!r}")
    arrays = _check_mesh(asset_name, mesh)
    chain = ([(arrays, mesh.screen_size, None)]
             + [(_check_mesh(asset_name, m), m.screen_size, m.material) for m in lods] if lods else [])
    for spec in [material] + [m.material for m in lods if m.material is not None]:
        _check_material(asset_name, spec)
    root_name = prim_name(asset_name)
    path.parent.mkdir(parents=True, exist_ok=True)

    source = source_name if source_name is not None else asset_name
    if payload:
        geometry = path.with_name(f"{path.stem}{C.USD_GEOMETRY_SUFFIX}{path.suffix}")
        _save_layer(geometry, asset_name, lambda stage: _author_geometry_layer(stage, root_name, arrays, chain,
                                                                               meters_per_unit))
        _save_layer(path, asset_name, lambda stage: _author_stage(
            stage, asset_name, root_name, arrays, material, meters_per_unit, source, f"./{path.name}", chain,
            payload=f"./{geometry.name}"))
    else:
        _save_layer(path, asset_name, lambda stage: _author_stage(
            stage, asset_name, root_name, arrays, material, meters_per_unit, source, f"./{path.name}", chain))


def _save_layer(path: Path, asset_name: str, author) -> None:
    """author(stage) on a new binary-crate layer saved atomically as ``path`` (see write_asset_usd)."""
    # The temp name is reserved by mkstemp (no race with a parallel writer) and ends in
    # .usdc, so nothing globbing *.usd picks it up; Sdf.Layer.CreateNew reuses the file.
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp.usdc", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        layer = Sdf.Layer.CreateNew(str(tmp), args={"format": C.USD_LAYER_FORMAT})
        if layer is None:
            raise _fail(asset_name, f"could not create layer {tmp}")
        stage = Usd.Stage.Open(layer)
        author(stage)
        if not layer.Save():
            raise _fail(asset_name, f"could not save layer {tmp}")
        del stage, layer
        with open(tmp, "rb") as f:  # the bytes are on disk before the name points at them
            os.fsync(f.fileno())
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o644)  # mkstemp made it 0600
        os.replace(tmp, path)
    except ExportError:
        tmp.unlink(missing_ok=True)
        raise
    except Exception as exc:  # pxr raises Tf.ErrorException; OSError from the file system
        tmp.unlink(missing_ok=True)
        raise _fail(asset_name, f"writing {path.name} failed: {exc}") from exc
    # A layer of this name still open in this process would shadow the new file.
    existing = Sdf.Layer.Find(str(path))
    if existing is not None:
        existing.Reload(force=True)


# --------------------------------------------------------------------------- read


def _open_stage(path: Path):
    """Open ``path`` fresh from disk (reloading a layer this process still holds)."""
    existing = Sdf.Layer.Find(str(path))
    if existing is not None:
        existing.Reload(force=True)
    return Usd.Stage.Open(str(path))


def layer_format(path: Path) -> str:
    """"usdc" when the file starts with the crate magic b"PXR-USDC", else "usda"/"usdz"/"unknown"."""
    with open(path, "rb") as f:
        head = f.read(8)
    if head == C.USD_CRATE_MAGIC:
        return "usdc"
    if head.startswith(b"#usda"):
        return "usda"
    if head.startswith(b"PK"):
        return "usdz"
    return "unknown"


def _mesh_translate(mesh) -> np.ndarray:
    """The Mesh prim's own local translation (points + this = position in the asset's space)."""
    m = np.asarray(mesh.GetLocalTransformation(Usd.TimeCode.Default()), dtype=np.float64)
    return m[3, :3]  # Gf matrices are row-major with the translation in the last row


def _corner_array(values, interpolation: str, indices: np.ndarray, k: int) -> np.ndarray:
    """(m, 3, k) per-corner values from a faceVarying / vertex / constant / uniform array."""
    a = np.asarray(values, dtype=np.float64).reshape(-1, k)
    m = indices.shape[0]
    if interpolation in ("faceVarying",):
        return a.reshape(m, 3, k)
    if interpolation in ("vertex", "varying"):
        return a[indices]
    if interpolation == "uniform":
        return np.repeat(a[:, None, :], 3, axis=1)
    if interpolation == "constant":
        return np.broadcast_to(a[0], (m, 3, k)).copy()
    raise ValueError(f"unknown interpolation {interpolation!r}")


def _value(v):
    """pxr value -> plain Python / numpy."""
    if v is None:
        return None
    if isinstance(v, Sdf.AssetPath):
        return v.path
    if isinstance(v, (Gf.Vec2f, Gf.Vec3f, Gf.Vec4f, Gf.Vec2d, Gf.Vec3d, Gf.Vec4d)):
        return tuple(float(x) for x in v)
    if isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


def _texture_info(shader) -> dict:
    info: dict = {"prim": str(shader.GetPath()), "id": shader.GetShaderId()}
    for name in ("sourceColorSpace", "wrapS", "wrapT", "scale", "bias", "fallback"):
        inp = shader.GetInput(name)
        info[name] = _value(inp.Get()) if inp else None
    file_input = shader.GetInput("file")
    asset = file_input.Get() if file_input else None
    info["file"] = asset.path if asset is not None else None
    info["resolved"] = asset.resolvedPath if asset is not None and asset.resolvedPath else None
    st = shader.GetInput("st")
    info["st_primvar"] = None
    if st and st.HasConnectedSource():
        reader = UsdShade.Shader(st.GetConnectedSources()[0][0].source.GetPrim())
        vn = reader.GetInput("varname")
        info["st_primvar"] = resolve_input_value(vn) if vn else None
    return info


def resolve_input_value(inp):
    """Value of a shader input, following connections to Material / NodeGraph inputs."""
    vals = inp.GetValueProducingAttributes()
    if not vals:
        return None
    attr = vals[0]
    if UsdShade.Output.IsOutput(attr):
        return None
    return _value(attr.Get())


def _connected_shader(inp):
    if not inp or not inp.HasConnectedSource():
        return None, None
    src = inp.GetConnectedSources()[0][0]
    return UsdShade.Shader(src.source.GetPrim()), str(src.sourceName)


def _dome_light_type():
    """The TfType of UsdLux.DomeLight: declared by its plug-in, so it is found without importing
    pxr.UsdLux (imported only where a stage has one), or through that import where not."""
    found = Tf.Type.FindByName("UsdLuxDomeLight")
    if found.isUnknown:
        from pxr import UsdLux

        found = Tf.Type.Find(UsdLux.DomeLight)
    return found


def read_asset_usd(path: Path) -> dict:
    """Read ``path`` back as an engine sees it (composed stage, bound material, resolved textures).

    Returns a dict:
      asset_name, default_prim (path str), kind, up_axis, meters_per_unit, format ("usdc"/"usda"),
      points (n, 3) float32 (local to the Mesh), translate (the Mesh's local offset: the
      asset-space position of a point is points + translate), face_indices (m, 3) int64, corner_normals (m, 3, 3),
      corner_uvs (m, 3, 2), corner_tangents (m, 3, 4) (float32, expanded to per-corner whatever
      the authored interpolation), extent (2, 3), subdivision_scheme, orientation, double_sided,
      material: {path, surface: {input: value}, connections: {input: "shader.output"}},
      textures: {"normal" | "height" | "object_normal" | "base_color" | "occlusion" | "bent_normal" |
      "thickness" | "curvature":
      {file, resolved, scale, bias, ...}},
      height_scale, height_bias, reflectivity, shininess, normal_map_bits,
      environment: {file, resolved, format} or None.
    Raises ExportError if the file cannot be opened or holds no mesh.
    """
    path = Path(path)
    name = path.stem
    stage = _open_stage(path)
    if stage is None:
        raise _fail(name, f"cannot open {path}")
    default = stage.GetDefaultPrim()
    top = default if default else stage.GetPseudoRoot()
    meshes = [p for p in Usd.PrimRange(top) if p.IsA(UsdGeom.Mesh)]
    if not meshes:
        raise _fail(name, f"{path} holds no Mesh")
    mesh = UsdGeom.Mesh(meshes[0])
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), dtype=np.int64)
    if not (counts == 3).all():
        raise _fail(name, "mesh is not all triangles")
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64).reshape(-1, 3)
    points = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float32)

    normals_attr = mesh.GetNormalsAttr()
    corner_normals = None
    if normals_attr and normals_attr.HasAuthoredValue():
        corner_normals = _corner_array(normals_attr.Get(), str(mesh.GetNormalsInterpolation()), faces, 3)
    pv_api = UsdGeom.PrimvarsAPI(mesh)

    def primvar(pname: str, k: int):
        pv = pv_api.GetPrimvar(pname)
        if not pv or not pv.HasAuthoredValue():
            return None
        return _corner_array(pv.ComputeFlattened(), str(pv.GetInterpolation()), faces, k).astype(np.float32)

    out: dict = {
        "asset_name": default.GetName() if default else None,
        "default_prim": str(default.GetPath()) if default else None,
        "kind": Usd.ModelAPI(default).GetKind() if default else None,
        "up_axis": str(UsdGeom.GetStageUpAxis(stage)),
        "meters_per_unit": float(UsdGeom.GetStageMetersPerUnit(stage)),
        "format": layer_format(path),
        "mesh_path": str(mesh.GetPath()),
        "points": points,
        "translate": tuple(float(x) for x in _mesh_translate(mesh)),
        "face_indices": faces,
        "corner_normals": None if corner_normals is None else corner_normals.astype(np.float32),
        "corner_uvs": primvar(C.USD_ST_PRIMVAR, 2),
        "corner_tangents": primvar("tangents", 4),
        "extent": np.asarray(mesh.GetExtentAttr().Get(), dtype=np.float32),
        "subdivision_scheme": str(mesh.GetSubdivisionSchemeAttr().Get()),
        "orientation": str(mesh.GetOrientationAttr().Get()),
        "double_sided": bool(mesh.GetDoubleSidedAttr().Get()),
        "material": None,
        "textures": {},
        "height_scale": None,
        "height_bias": None,
        "reflectivity": None,
        "shininess": None,
        "normal_map_bits": None,
        "environment": None,
    }

    material, _rel = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
    if material:
        surface = material.ComputeSurfaceSource()[0]
        mat_info: dict = {"path": str(material.GetPath()), "surface": {}, "connections": {},
                          "surface_shader": str(surface.GetPath()) if surface else None}
        if surface:
            for inp in surface.GetInputs():
                src, src_name = _connected_shader(inp)
                if src is not None:
                    mat_info["connections"][inp.GetBaseName()] = f"{src.GetPath()}.outputs:{src_name}"
                    mat_info["surface"][inp.GetBaseName()] = None
                else:
                    mat_info["surface"][inp.GetBaseName()] = _value(inp.Get())
            for key, input_name in (("normal", "normal"), ("height", "displacement"), ("base_color", "diffuseColor"),
                                    ("occlusion", "occlusion")):
                src, _ = _connected_shader(surface.GetInput(input_name))
                if src is not None and src.GetShaderId() == "UsdUVTexture":
                    out["textures"][key] = _texture_info(src)
        for key, prim_name in (("object_normal", C.USD_OBJECT_NORMAL_TEXTURE), ("bent_normal", C.USD_BENT_NORMAL_TEXTURE),
                                ("thickness", C.USD_THICKNESS_TEXTURE), ("curvature", C.USD_CURVATURE_TEXTURE)):
            obj = stage.GetPrimAtPath(material.GetPath().AppendChild(prim_name))
            if obj and obj.IsA(UsdShade.Shader):
                out["textures"][key] = _texture_info(UsdShade.Shader(obj))
        out["material"] = mat_info
        mprim = material.GetPrim()
        ns = C.USD_CUSTOM_NAMESPACE
        for key, attr_name in (("height_scale", "heightScale"), ("height_bias", "heightBias"),
                               ("reflectivity", "reflectivity"), ("shininess", "shininess"),
                               ("normal_map_bits", "normalMapBits")):
            attr = mprim.GetAttribute(f"{ns}:{attr_name}")
            out[key] = attr.Get() if attr and attr.HasAuthoredValue() else None
        if out["height_scale"] is None and "height" in out["textures"]:
            out["height_scale"] = out["textures"]["height"]["scale"][0]
            out["height_bias"] = out["textures"]["height"]["bias"][0]

    dome_type = _dome_light_type()
    for prim in Usd.PrimRange(top):
        if prim.IsA(dome_type):
            from pxr import UsdLux

            dome = UsdLux.DomeLight(prim)
            tex = dome.GetTextureFileAttr().Get()
            out["environment"] = {
                "prim": str(prim.GetPath()),
                "file": tex.path if tex is not None else None,
                "resolved": tex.resolvedPath if tex is not None and tex.resolvedPath else None,
                "format": str(dome.GetTextureFormatAttr().Get()),
            }
            break
    return out


# --------------------------------------------------------------------------- validate


def usd_validators() -> list:
    """Every validator registered with OpenUSD's validation framework (plugins loaded on demand)."""
    return list(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())


def asset_validator_rules() -> list:
    """The Omniverse Asset Validator rules run by validate_usd.

    Every rule its default plugin registers (CategoryRuleRegistry: Basic, Geometry, Layer,
    Layout, Material, Other, Physics) plus the public asset-path rules it leaves off by
    default (AnchoredAssetPathsChecker, PortableAssetPathChecker, SupportedFileTypesChecker),
    which state our "all asset paths relative" requirement. Not included: rules that
    contradict the conventions (Z-up, metres-only), and abstract bases/adapters.
    """
    import omni.asset_validator as av

    rules = list(av.CategoryRuleRegistry().rules)
    for extra in (av.AnchoredAssetPathsChecker, av.PortableAssetPathChecker, av.SupportedFileTypesChecker):
        if extra not in rules:
            rules.append(extra)
    return rules


def _asset_paths(stage) -> list[tuple[str, str]]:
    """(property path, authored asset path) for every asset-valued attribute on the stage."""
    found = []
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            if attr.GetTypeName() == Sdf.ValueTypeNames.Asset:
                v = attr.Get()
                if v is not None and v.path:
                    found.append((str(attr.GetPath()), v.path))
            elif attr.GetTypeName() == Sdf.ValueTypeNames.AssetArray:
                for v in attr.Get() or []:
                    if v.path:
                        found.append((str(attr.GetPath()), v.path))
    return found


def contract_problems(path: Path) -> list[str]:
    """Violations of lopoly's export contract that neither validator treats as an error.

    Checked: crate format; defaultPrim a component-kind Xform; upAxis Y and an authored
    metersPerUnit; every prim typed; each Mesh triangles-only with subdivisionScheme none,
    rightHanded, single-sided, faceVarying normals / st (texCoord2f) / tangents (float4),
    MaterialBindingAPI applied and a bound Material whose surface is UsdPreviewSurface;
    normal-map textures raw with scale (2,2,2,1) and bias (-1,-1,-1,0) (the OpenUSD validator
    only warns, and only for 8-bit images); every asset path anchored with "./".
    Returns "lopoly contract: ..." lines; [] when the file keeps the contract.
    """
    path = Path(path)
    out: list[str] = []

    def bad(msg: str) -> None:
        out.append(f"lopoly contract: {msg}")

    if layer_format(path) != C.USD_LAYER_FORMAT:
        bad(f"root layer is {layer_format(path)}, not binary crate ({C.USD_LAYER_FORMAT})")
    stage = _open_stage(path)
    if stage is None:
        return out + [f"lopoly contract: cannot open {path}"]
    default = stage.GetDefaultPrim()
    if not default:
        bad("no defaultPrim")
    else:
        if not default.IsA(UsdGeom.Xform):
            bad(f"defaultPrim {default.GetPath()} is {default.GetTypeName() or 'untyped'}, not Xform")
        if Usd.ModelAPI(default).GetKind() != Kind.Tokens.component:
            bad(f"defaultPrim kind is {Usd.ModelAPI(default).GetKind()!r}, not 'component'")
    if UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.y or not stage.HasAuthoredMetadata("upAxis"):
        bad(f"upAxis is {UsdGeom.GetStageUpAxis(stage)!r} (authored: {stage.HasAuthoredMetadata('upAxis')}), not 'Y'")
    if not stage.HasAuthoredMetadata("metersPerUnit"):
        bad("metersPerUnit not authored")
    meshes = []
    for prim in stage.Traverse():
        if not prim.GetTypeName():
            bad(f"prim {prim.GetPath()} is untyped")
        if prim.IsA(UsdGeom.Mesh):
            meshes.append(UsdGeom.Mesh(prim))
    if not meshes:
        bad("no Mesh")
    fv = UsdGeom.Tokens.faceVarying
    for mesh in meshes:
        where = mesh.GetPath()
        counts = mesh.GetFaceVertexCountsAttr().Get()
        if counts is None or not (np.asarray(counts) == 3).all():
            bad(f"{where}: not all faces are triangles")
        if mesh.GetSubdivisionSchemeAttr().Get() != UsdGeom.Tokens.none:
            bad(f"{where}: subdivisionScheme is {mesh.GetSubdivisionSchemeAttr().Get()!r}, not 'none'")
        if mesh.GetOrientationAttr().Get() != UsdGeom.Tokens.rightHanded:
            bad(f"{where}: orientation is not rightHanded")
        if mesh.GetDoubleSidedAttr().Get():
            bad(f"{where}: doubleSided")
        if not mesh.GetNormalsAttr().HasAuthoredValue() or mesh.GetNormalsInterpolation() != fv:
            bad(f"{where}: normals missing or not faceVarying")
        pv_api = UsdGeom.PrimvarsAPI(mesh)
        for name, type_name in ((C.USD_ST_PRIMVAR, Sdf.ValueTypeNames.TexCoord2fArray),
                                ("tangents", Sdf.ValueTypeNames.Float4Array)):
            pv = pv_api.GetPrimvar(name)
            if not pv or not pv.HasAuthoredValue():
                bad(f"{where}: primvars:{name} missing")
            elif pv.GetTypeName() != type_name or pv.GetInterpolation() != fv:
                bad(f"{where}: primvars:{name} is {pv.GetTypeName()} {pv.GetInterpolation()}, "
                    f"not {type_name} faceVarying")
        if not mesh.GetPrim().HasAPI(UsdShade.MaterialBindingAPI):
            bad(f"{where}: MaterialBindingAPI not applied")
        material, _rel = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
        if not material:
            bad(f"{where}: no material bound")
            continue
        surface = material.ComputeSurfaceSource()[0]
        if not surface or surface.GetShaderId() != "UsdPreviewSurface":
            bad(f"{material.GetPath()}: surface is not a UsdPreviewSurface")
            continue
        normal_src, _ = _connected_shader(surface.GetInput("normal"))
        if normal_src is not None:
            info = _texture_info(normal_src)
            if info["sourceColorSpace"] != "raw":
                bad(f"{normal_src.GetPath()}: normal map sourceColorSpace is {info['sourceColorSpace']!r}, not 'raw'")
            if info["scale"] != C.USD_NORMAL_MAP_SCALE or info["bias"] != C.USD_NORMAL_MAP_BIAS:
                bad(f"{normal_src.GetPath()}: normal map scale/bias {info['scale']}/{info['bias']}, "
                    f"not {C.USD_NORMAL_MAP_SCALE}/{C.USD_NORMAL_MAP_BIAS}")
    for prop, asset in _asset_paths(stage):
        if not asset.startswith("./"):
            bad(f"{prop}: asset path @{asset}@ is not relative './...'")
    return out


def lod_variants(stage) -> list[str]:
    """The variant names of the default prim's ``LOD`` variant set, in LOD order ([] without one)."""
    default = stage.GetDefaultPrim()
    if not default or not default.GetVariantSets().HasVariantSet(C.USD_LOD_VARIANT_SET):
        return []
    names = default.GetVariantSets().GetVariantSet(C.USD_LOD_VARIANT_SET).GetVariantNames()
    return sorted(names, key=lambda n: (len(n), n))


@contextmanager
def variant_selected_copy(path: Path, variant: str):
    """A copy of the layer ``path`` beside it (so its relative paths resolve) whose default prim
    selects ``variant`` of the LOD variant set; removed on exit."""
    path = Path(path)
    source = Sdf.Layer.FindOrOpen(str(path))
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.stem}.{variant}.", suffix=".tmp.usdc", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        layer = Sdf.Layer.CreateNew(str(tmp), args={"format": C.USD_LAYER_FORMAT})
        layer.TransferContent(source)
        layer.GetPrimAtPath(Sdf.Path.absoluteRootPath.AppendChild(layer.defaultPrim)).variantSelections[
            C.USD_LOD_VARIANT_SET] = variant
        layer.Save()
        del layer
        yield tmp
    finally:
        tmp.unlink(missing_ok=True)


def validate_usd(path: Path, *, contract: bool = True, with_variants: bool = True) -> list[str]:
    """Every error / failure on ``path`` from pxr.UsdValidation and the Omniverse Asset Validator.

    A LOD chain is validated once per LOD (with_variants): the file as it is (LOD0 selected), and
    a copy selecting each other LOD (variant_selected_copy), whose lines start with the variant.

    Runs all registered UsdValidation validators on the composed stage (layer, stage and
    prim validators) and the asset validator rules of asset_validator_rules() on the file.
    With ``contract`` (default) also lopoly's own contract_problems(), for what neither
    validator counts as an error (e.g. an unbound mesh, a wrong kind).
    Returns one "<source> <rule>: message" line per problem; [] when clean. Warnings and
    infos are not returned.
    """
    path = Path(path)
    messages: list[str] = []
    if not path.is_file():
        return [f"file not found: {path}"]
    stage = _open_stage(path)
    if stage is None:
        return [f"cannot open {path} as USD"]
    variants = lod_variants(stage)
    if variants and with_variants:
        for variant in variants[1:]:  # the stage as composed with each other LOD selected
            with variant_selected_copy(path, variant) as copy:
                messages += [f"{variant}: {m}" for m in validate_usd(copy, contract=contract, with_variants=False)]

    context = UsdValidation.ValidationContext(usd_validators())
    for err in context.Validate(stage):
        if err.GetType() == UsdValidation.ValidationErrorType.Error:
            validator = err.GetValidator()
            vname = validator.GetMetadata().name if validator else err.GetName()
            messages.append(f"UsdValidation {vname}: {err.GetMessage()}")
    del stage

    import omni.asset_validator as av

    engine = av.ValidationEngine(init_rules=False)
    for rule in asset_validator_rules():
        engine.enable_rule(rule)
    results = engine.validate(str(path))
    for issue in results.issues():
        if issue.severity in (av.IssueSeverity.ERROR, av.IssueSeverity.FAILURE):
            rule = issue.rule.__name__ if issue.rule is not None else "engine"
            at = f" ({issue.at})" if issue.at is not None else ""
            messages.append(f"AssetValidator {rule}: {issue.message}{at}")
    if contract:
        messages.extend(contract_problems(path))
    return messages


def recentre(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split float64 points into (centre, points - centre): float32 export then keeps full precision."""
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    return centre, points - centre
