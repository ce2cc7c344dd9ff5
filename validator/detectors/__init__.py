"""Artifact detectors: one small class each (OpenUSD compliance-checker style), and their registry.

The protocol is in ``base`` (Detector); each family is a module, each detector's thresholds a
frozen dataclass beside it that ValidateConfig (validator/thresholds.py) nests under the
detector's name. A finding fails when its value is on the wrong side of its threshold.

They aim at known artifacts but measure general properties — agreement with the hi-poly, with
the other map, with the geometry's own conventions, continuity — so a corruption nobody listed
still moves some figure:

- files:      TextureFiles, NonFiniteData, UsdContract
- texels:     NormalMapTexels (tangent map vs object map vs hi-poly at texel centres), HeightMap,
              BumpVsNormalMap (bump normals from the height map vs the normal map), Padding,
              UVSeams
- colour:     DeclaredMaps (the base-colour / occlusion maps asked for are wired), BaseColorTexels
              (the base-colour map vs the hi-poly's colours: mismatch, colour space, swapped maps),
              OcclusionTexels (the occlusion map vs occlusion traced again: mismatch, swapped maps),
              RenderedBaseColor (the rendered albedo vs the hi-poly's colours, per view: mismatch,
              channel order, sRGB transfer, missing / blank map)
- cubemap:    Cubemap (face edges, orientation, sky gradient, mip levels)
- gltf:       GltfExport (the .glb beside the USD: present, readable, the USD's corners and bounds,
              tangent signs, normal texture)
- lods:       LodChain (each LOD of the USD's LOD variant set and its .glb: variants, error against the
              hi-poly within the LOD's own bound, triangles, extent, material, LOD0's corners and uvs)
- stage:      StageContract (extent, default prim, kind, metrics, asset paths, time samples, hidden
              faces, subdivision, material binding of the composed stage)
- geometry:   TangentFrames, CreaseSplits, Topology, FaceWinding, Placement (bounds vs the hi-poly's)
- renders:    ImageMetrics (FLIP, NaN pixels), Silhouette (IoU, holes), ShadingNormals,
              Shadows (shadow map vs Embree shadow rays), Parallax (layer convergence, real displacement),
              Displacement (the displaced lo-poly's outline vs the hi-poly's)

DETECTORS lists them in the order they run and the report shows them.
"""
from __future__ import annotations

from .base import Detector
from .colour import BaseColorTexels, DeclaredMaps, OcclusionTexels, RenderedBaseColor
from .cubemap import Cubemap, cube_orientation_gain, cube_seam_ratios, cube_sky_error
from .files import NonFiniteData, TextureFiles, UsdContract
from .gltf import GltfExport
from .lods import LodChain
from .geometry import CreaseSplits, FaceWinding, Placement, TangentFrames, Topology
from .renders import Displacement, ImageMetrics, Parallax, ShadingNormals, Shadows, Silhouette, view_flip
from .stage import StageContract
from .texels import BumpVsNormalMap, HeightMap, NormalMapTexels, Padding, UVSeams

DETECTORS: tuple[type[Detector], ...] = (
    TextureFiles, NonFiniteData, UsdContract, StageContract, GltfExport, LodChain,
    NormalMapTexels, HeightMap, BumpVsNormalMap, Padding, UVSeams, DeclaredMaps, BaseColorTexels, OcclusionTexels,
    Cubemap,
    TangentFrames, CreaseSplits, Topology, FaceWinding, Placement,
    ImageMetrics, Silhouette, ShadingNormals, Shadows, Parallax, Displacement, RenderedBaseColor,
)


def detector_names() -> list[str]:
    """The names of DETECTORS, in order."""
    return [d.name for d in DETECTORS]


def all_detectors() -> list[Detector]:
    """One fresh instance of every detector, in DETECTORS order."""
    return [d() for d in DETECTORS]


__all__ = ["Detector", "DETECTORS", "detector_names", "all_detectors", "view_flip", "cube_seam_ratios",
           "cube_orientation_gain", "cube_sky_error"] + [d.__name__ for d in DETECTORS]
