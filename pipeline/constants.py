"""Every tolerance and convention of the pipeline, each with the reason for its value."""
from __future__ import annotations

# --- Space ---------------------------------------------------------------
# USD output is right-handed, Y up. Inputs with Z up are rotated once at load.
OUTPUT_UP_AXIS = "Y"
DEFAULT_METERS_PER_UNIT = 1.0

# --- Hygiene -------------------------------------------------------------
# Vertices closer than this fraction of the bbox diagonal are welded: scans and
# CAD exports carry duplicated seam vertices that are identical up to float noise.
WELD_TOLERANCE_REL = 1e-7
# A face with area below (this * diagonal)^2 is zero-area; quadric collapse in
# pymeshlab segfaults on such faces, so they are removed before decimation.
ZERO_AREA_REL = 1e-12
# Inputs above this triangle count are refused before loading the rest of the
# pipeline, so a corrupt or absurd file cannot exhaust memory.
MAX_INPUT_TRIANGLES = 5_000_000

# --- Normals -------------------------------------------------------------
# Below this squared length an accumulated normal is considered cancelled
# (opposite faces) and the face normal is used instead of dividing by ~0.
NORMAL_EPS_SQ = 1e-24
DEFAULT_CREASE_ANGLE_DEG = 40.0

# --- UVs -----------------------------------------------------------------
DEFAULT_MAP_RESOLUTION = 1024
DEFAULT_UV_PADDING_TEXELS = 4
# xatlas can take minutes on pathological inputs; the lo-poly mesh we unwrap is
# bounded so that the chart search always terminates in reasonable time.
MAX_UV_TRIANGLES = 400_000
XATLAS_MAX_ITERATIONS = 1

# --- Decimation ----------------------------------------------------------
# Max-error mode searches the face budget; it stops after this many trials.
MAX_ERROR_SEARCH_STEPS = 8
DEFAULT_TARGET_TRIANGLES = 5000
# Hausdorff sampling: pymeshlab samples this many points on each surface.
HAUSDORFF_SAMPLES = 200_000

# --- USD -----------------------------------------------------------------
# The root layer is binary crate: smaller and faster to open than usda, and the
# format engines' importers are tested against most.
USD_LAYER_FORMAT = "usdc"
# Prim layout under the defaultPrim /<Asset> (a component-kind Xform).
USD_MESH_PRIM = "Mesh"
USD_MATERIALS_SCOPE = "Materials"
USD_MATERIAL_PRIM = "Material"
USD_SURFACE_SHADER = "PreviewSurface"
USD_ST_READER = "StReader"
USD_NORMAL_TEXTURE = "NormalTexture"
USD_HEIGHT_TEXTURE = "HeightTexture"
# Authored but wired to nothing: a renderer that wants object-space normals finds it by name.
USD_OBJECT_NORMAL_TEXTURE = "ObjectNormalTexture"
USD_DOME_LIGHT = "Environment"
# UV primvar name; the reader's varname is a string connected to this Material
# input (inputs:varname is string-typed in the Sdr definition since USD 21.11).
USD_ST_PRIMVAR = "st"
USD_ST_MATERIAL_INPUT = "frame:stPrimvarName"
# Baked atlases are not tileable: clamp keeps the bilinear filter from reading
# the opposite edge of the image at a chart touching the border.
USD_TEXTURE_WRAP = "clamp"
# Normal maps store n * 0.5 + 0.5; UsdUVTexture returns texel * scale + bias,
# so (2, 2, 2, 1) and (-1, -1, -1, 0) decode to [-1, 1] (UsdPreviewSurface spec,
# checked by usdShadeValidators:NormalMapTextureValidator).
USD_NORMAL_MAP_SCALE = (2.0, 2.0, 2.0, 1.0)
USD_NORMAL_MAP_BIAS = (-1.0, -1.0, -1.0, 0.0)
# A missing normal texture reads as the unperturbed tangent-space normal (0, 0, 1).
USD_NORMAL_MAP_FALLBACK = (0.5, 0.5, 1.0, 1.0)
# Namespace of the custom attributes on the Material (height scale/bias, Phong inputs).
USD_CUSTOM_NAMESPACE = "lopoly"
# Tangent w must be exactly a bitangent sign (glTF/MikkTSpace convention).
TANGENT_SIGN_VALUES = (-1.0, 1.0)
