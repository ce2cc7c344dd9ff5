"""Maps read from the hi-poly surface at each sample's hit: base colour and ambient occlusion.

The bake (bake.maps.bake_maps) finds, per sample, the hi-poly triangle and barycentrics its
texel maps to; these functions turn those hits into per-sample values, which the bake averages
per texel, dilates and stores like its other maps.

- Base colour: the hi-poly's vertex colours blended by the barycentrics, times its base-colour
  texture sampled bilinearly at the blended UV with the texture's wrap modes, the taps decoded
  from sRGB to linear before the blend (mesh.appearance). Values are linear RGB.
- Ambient occlusion: from the hit point moved ``offset`` along the hit triangle's geometric
  normal, ``rays`` cosine-weighted directions about that normal (a Hammersley set, Cranley-Patterson
  rotated by the R2 point of the sample index: the same rays every run and thread count),
  through Embree occlusion queries up to ``reach``; the value is the fraction of rays that meet
  nothing: the cosine-weighted unoccluded fraction, 1 on an open flat region. The bent normal is
  the mean direction of the free rays (Landis 2002), from the same rays, stored in the lo-poly's
  tangent space as the normal map is.
- Thickness: the same rays mirrored into the surface (from ``offset`` below the hit, about the
  inward normal), through nearest-hit queries: the mean distance to the first surface met,
  clipped at ``reach``, over ``reach``.
"""
from __future__ import annotations

import numpy as np

from .. import constants as C
from ..compute import surface_kernels
from ..compute.parallel import even_bounds, run_ranges
from ..mesh.appearance import SRGB_TO_LINEAR, Appearance, pack_textures


def base_color_values(appearance: Appearance, tri: np.ndarray, bary: np.ndarray, threads: int = 1) -> np.ndarray:
    """(3, k) linear RGB base colour of the hits (tri (k,) into appearance.corners' rows, bary (k, 3))."""
    k = int(tri.shape[0])
    texels, info, factor = pack_textures(appearance.textures if appearance.textured else ())
    colors = appearance.colors if appearance.colors is not None else np.ones((1, 4), np.float32)
    uvs = appearance.uvs if appearance.textured else np.zeros((1, 2))
    material = appearance.material if appearance.textured else np.zeros(1, np.int32)
    out = np.empty((3, k))
    corners = np.ascontiguousarray(appearance.corners)
    args = (corners, np.ascontiguousarray(colors, dtype=np.float32), np.ascontiguousarray(uvs, dtype=np.float64),
            np.ascontiguousarray(material, dtype=np.int32), texels, info, factor, SRGB_TO_LINEAR,
            appearance.colors is not None, appearance.textured, np.ascontiguousarray(tri),
            np.ascontiguousarray(bary, dtype=np.float64))
    run_ranges(lambda a, b: surface_kernels.base_colors(*args, a, b, out), even_bounds(k, _parts(k, threads)))
    return out


def ao_values(scene, positions: np.ndarray, faces: np.ndarray, tri: np.ndarray, bary: np.ndarray, rays: int,
              reach: float, offset: float, bent: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """(unoccluded fraction (k,), bent directions (k, 3) or None) of the hits (tri, bary) on the
    hi-poly (positions, faces: the scene's, in object units) through ``scene`` (a HiPolyScene of
    that mesh): ``rays`` rays per hit reaching ``reach`` object units from ``offset`` above it.
    bent: also the sum of each hit's free rays' directions (unnormalised; of all its rays when
    every one is blocked), whose direction is the bent normal."""
    fill = _hemisphere_rays(scene, positions, faces, tri, bary, rays, reach, offset, 1.0)
    directions = np.empty((int(tri.shape[0]), 3)) if bent else None
    return scene.open_fractions(int(tri.shape[0]), int(rays), fill, directions), directions


def thickness_values(scene, positions: np.ndarray, faces: np.ndarray, tri: np.ndarray, bary: np.ndarray, rays: int,
                     reach: float, offset: float) -> np.ndarray:
    """(k,) thickness of the hi-poly under the hits (tri, bary), as ao_values takes them: the
    mean over ``rays`` cosine-weighted rays into the surface (from ``offset`` below the hit) of
    the distance to the first surface met, clipped at ``reach``, over ``reach``: in [0, 1], 1 where
    nothing is met within reach."""
    fill = _hemisphere_rays(scene, positions, faces, tri, bary, rays, reach, offset, -1.0)
    return scene.reach_fractions(int(tri.shape[0]), int(rays), fill)


def _hemisphere_rays(scene, positions, faces, tri, bary, rays: int, reach: float, offset: float, side: float):
    """The ``fill`` of HiPolyScene's per-item ray queries: compute.surface_kernels.ao_rays of the hits."""
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    fac = np.ascontiguousarray(faces)
    tri = np.ascontiguousarray(tri)
    bary = np.ascontiguousarray(bary, dtype=np.float64)
    n = int(rays)

    def fill(a, b, o32, d32, tfar):
        surface_kernels.ao_rays(pos, fac, tri, bary, a, b, n, float(offset), float(reach), float(side), scene.origin,
                                float(scene.scale), C.BAKE_MIN_VECTOR_LENGTH, o32, d32, tfar)

    return fill


def _parts(k: int, threads: int) -> int:
    from .maps import MIN_SPLIT_SAMPLES

    return max(1, int(threads)) if k >= MIN_SPLIT_SAMPLES else 1
