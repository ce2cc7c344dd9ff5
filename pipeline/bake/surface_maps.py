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
  nothing: the cosine-weighted unoccluded fraction, 1 on an open flat region. With ``ao_origin =
  "lo"`` the same rays start instead from the lo-poly's texel point (moved ``offset`` along its
  interpolated unit normal) about that normal: the occlusion the lo-poly's own surface sees of
  the hi-poly, which also counts hi-poly relief standing above the lo-poly. The bent normal is
  the mean direction of the free rays (Landis 2002), from the same rays, stored in the lo-poly's
  tangent space as the normal map is.
- Thickness: the same rays mirrored into the surface (from ``offset`` below the hit, about the
  inward normal), through nearest-hit queries: the mean distance to the first surface met,
  clipped at ``reach``, over ``reach``.
- Curvature: the signed mean curvature H of the hi-poly (``vertex_mean_curvature``: the
  cotangent Laplace-Beltrami operator over mixed Voronoi areas, Meyer, Desbrun, Schroeder & Barr
  2003, "Discrete differential-geometry operators for triangulated 2-manifolds"), once per vertex,
  blended at each hit by its barycentrics. Convention: H = (k1 + k2) / 2 with the outward normal,
  convex positive (a sphere of radius r: +1/r everywhere; its inside-out copy: -1/r), in 1 / object
  units.  Stored (``curvature_encode``) as 0.5 + 0.5 * clip(H / R, -1, 1), 0.5 = flat, with R a
  robust range: the CURVATURE_RANGE_PERCENTILE-th percentile of |H| over the samples; R x the
  hi-poly's bbox diagonal is dimensionless, so a mesh scaled by any factor bakes the same map.
"""
from __future__ import annotations

import numpy as np

from .. import constants as C
from ..compute import surface_kernels
from ..compute.parallel import even_bounds, run_ranges
from ..mesh.appearance import SRGB_TO_LINEAR, Appearance, pack_textures


_NO_MAP, _NO_VALUES = np.empty((0, 3), np.float32), np.empty((3, 0))  # the kernel's unused output


def _base_color_args(appearance: Appearance, tri: np.ndarray, bary: np.ndarray) -> tuple:
    """surface_kernels.base_colors' arguments up to the hits (tri, bary), from ``appearance``."""
    texels, info, factor = pack_textures(appearance.textures if appearance.textured else ())
    colors = appearance.colors if appearance.colors is not None else np.ones((1, 4), np.float32)
    uvs = appearance.uvs if appearance.textured else np.zeros((1, 2))
    material = appearance.material if appearance.textured else np.zeros(1, np.int32)
    return (np.ascontiguousarray(appearance.corners), np.ascontiguousarray(colors, dtype=np.float32),
            np.ascontiguousarray(uvs, dtype=np.float64), np.ascontiguousarray(material, dtype=np.int32), texels, info,
            factor, SRGB_TO_LINEAR, appearance.colors is not None, appearance.textured, np.ascontiguousarray(tri),
            np.ascontiguousarray(bary, dtype=np.float64))


def base_color_values(appearance: Appearance, tri: np.ndarray, bary: np.ndarray, threads: int = 1) -> np.ndarray:
    """(3, k) linear RGB base colour of the hits (tri (k,) into appearance.corners' rows, bary (k, 3))."""
    k = int(tri.shape[0])
    out = np.empty((3, k))
    args = _base_color_args(appearance, tri, bary)
    bounds = even_bounds(k, _parts(k, threads))
    none, sums = np.empty((0, 2), np.int32), np.zeros((len(bounds) - 1, 3))  # a row per part: no shared writes
    run_ranges(lambda a, b: surface_kernels.base_colors(*args, none, 0, a, b, out, _NO_MAP,
                                                        sums[np.searchsorted(bounds, a)]), bounds)
    return out


def base_color_into(appearance: Appearance, tri: np.ndarray, bary: np.ndarray, pixel: np.ndarray, img: np.ndarray,
                    threads: int = 1) -> np.ndarray:
    """base_color_values written straight into a map: img (res*res, 3) float32, row
    pixel[s] (row, col) of a res x res map = hit s's colour (one hit per texel; other rows are left
    as they are). Returns the hits' mean colour (3,) (the sum of each part of the hits, summed)."""
    k = int(tri.shape[0])
    res = int(round(np.sqrt(img.shape[0])))
    if res * res != img.shape[0] or img.shape[1] != 3 or pixel.shape[0] != k or k == 0:
        raise ValueError(f"base_color_into: a map of {img.shape} rows for {k} hits of {pixel.shape[0]} texels")
    args = _base_color_args(appearance, tri, bary)
    bounds = even_bounds(k, _parts(k, threads))
    sums = np.zeros((len(bounds) - 1, 3))
    run_ranges(lambda a, b: surface_kernels.base_colors(*args, pixel, res, a, b, _NO_VALUES, img,
                                                        sums[np.searchsorted(bounds, a)]), bounds)
    return sums.sum(axis=0) / k


def ao_values(scene, positions: np.ndarray, faces: np.ndarray, tri: np.ndarray, bary: np.ndarray, rays: int,
              reach: float, offset: float, bent: bool = False,
              origins: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """(unoccluded fraction (k,), bent directions (k, 3) or None) of the hits (tri, bary) on the
    hi-poly (positions, faces: the scene's, in object units) through ``scene`` (a HiPolyScene of
    that mesh): ``rays`` rays per hit reaching ``reach`` object units from ``offset`` above it.
    bent: also the sum of each hit's free rays' directions (unnormalised; of all its rays when
    every one is blocked), whose direction is the bent normal.
    origins: (points (k, 3), unit normals (k, 3)) to cast from instead of the hits (the lo-poly's
    texel points, ``ao_origin = "lo"``): the rays about those normals, from ``offset`` above the
    points, the same directions per sample as from the hits."""
    if origins is None:
        fill = _hemisphere_rays(scene, positions, faces, tri, bary, rays, reach, offset, 1.0)
    else:
        fill = _hemisphere_rays_at(scene, *origins, rays, reach, offset)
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


def vertex_mean_curvature(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n,) signed mean curvature H per vertex of the mesh (positions (n, 3) float64, faces (m, 3)),
    in 1 / the positions' units, convex positive: H = -<K, n> / 2 with K the cotangent
    Laplace-Beltrami of the position (the mean-curvature normal, 2 H times the inward normal on a
    sphere) over the vertex's mixed Voronoi area (Meyer et al. 2003: the Voronoi share of each
    non-obtuse triangle, half an obtuse triangle at its obtuse corner, a quarter at the others)
    and n the area-weighted vertex normal (the faces' winding decides outward).

    Boundary vertices (on an edge of one face), where the operator is not the curvature, take the
    mean of their interior neighbours' H (0 when they have none); vertices of no or only
    degenerate faces get 0. Never NaN."""
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = p.shape[0]
    if f.shape[0] == 0:
        return np.zeros(n)
    v = p[f]  # (m, 3, 3)
    e = np.stack([v[:, 2] - v[:, 1], v[:, 0] - v[:, 2], v[:, 1] - v[:, 0]], 1)  # e[:, i]: the edge opposite corner i
    cross = np.cross(e[:, 1], e[:, 2])  # (m, 3): (v1 - v0) x (v2 - v0), 2 x area x the unit normal
    double_area = np.linalg.norm(cross, axis=1)
    ok = double_area > C.BAKE_MIN_VECTOR_LENGTH * np.maximum(np.einsum("mij,mij->m", e, e), 1e-300)
    # cot of corner i: <a, b> / |a x b| with a, b its two edges leaving it
    dots = np.stack([-np.einsum("ij,ij->i", e[:, 1], e[:, 2]), -np.einsum("ij,ij->i", e[:, 2], e[:, 0]),
                     -np.einsum("ij,ij->i", e[:, 0], e[:, 1])], 1)
    cot = np.where(ok[:, None], dots / np.where(ok, double_area, 1.0)[:, None], 0.0)
    # K_i * area_i = 1/2 sum over the faces around i of cot_k (x_j - x_i) + cot_j (x_k - x_i)
    lap = np.zeros((n, 3))
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        contrib = 0.5 * (cot[:, k, None] * (v[:, j] - v[:, i]) + cot[:, j, None] * (v[:, k] - v[:, i]))
        for c in range(3):
            lap[:, c] += np.bincount(f[:, i], weights=contrib[:, c], minlength=n)
    # mixed areas
    sq = np.einsum("mij,mij->mi", e, e)  # squared length of the edge opposite each corner
    obtuse = dots < 0  # corner i obtuse
    any_obtuse = obtuse.any(axis=1)
    area = 0.5 * double_area
    mixed = np.empty((f.shape[0], 3))
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        voronoi = 0.125 * (sq[:, k] * cot[:, k] + sq[:, j] * cot[:, j])  # edges i-j (opposite k), i-k (opposite j)
        mixed[:, i] = np.where(any_obtuse, np.where(obtuse[:, i], 0.5 * area, 0.25 * area), voronoi)
    mixed[~ok] = 0.0
    vertex_area = np.zeros(n)
    normal = np.zeros((n, 3))
    for i in range(3):
        vertex_area += np.bincount(f[:, i], weights=mixed[:, i], minlength=n)
        for c in range(3):
            normal[:, c] += np.bincount(f[:, i], weights=np.where(ok, cross[:, c], 0.0), minlength=n)
    unit, has_normal = _unit_rows(normal)
    good = has_normal & (vertex_area > 0)
    h = np.zeros(n)
    h[good] = -0.5 * np.einsum("ij,ij->i", lap[good], unit[good]) / vertex_area[good]
    boundary = _boundary_vertices(f, n)
    if boundary.any():
        inner = ~boundary & good
        edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        edges = np.concatenate([edges, edges[:, ::-1]])  # both directions: each vertex hears each neighbour
        take = boundary[edges[:, 0]] & inner[edges[:, 1]]
        total = np.bincount(edges[take, 0], weights=h[edges[take, 1]], minlength=n)
        count = np.bincount(edges[take, 0], minlength=n)
        h[boundary] = np.where(count[boundary] > 0, total[boundary] / np.maximum(count[boundary], 1), 0.0)
    return h


def _unit_rows(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    length = np.linalg.norm(v, axis=1)
    ok = length > 0
    return v / np.where(ok, length, 1.0)[:, None], ok


def _boundary_vertices(faces: np.ndarray, n: int) -> np.ndarray:
    """(n,) bool: vertices on an edge that one face alone uses."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    keys = edges[:, 0] * np.int64(n) + edges[:, 1]
    uniq, counts = np.unique(keys, return_counts=True)
    single = uniq[counts == 1]
    out = np.zeros(n, dtype=bool)
    out[single // n] = True
    out[single % n] = True
    return out


def curvature_values(vertex_h: np.ndarray, faces: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(k,) mean curvature at the hits (tri (k,) into faces, bary (k, 3)): vertex_h blended."""
    corners = np.asarray(faces)[np.asarray(tri)]
    return np.einsum("ij,ij->i", np.asarray(vertex_h)[corners], bary)


def curvature_range(values: np.ndarray, diagonal: float) -> float:
    """R of ``curvature_encode`` (1 / object units): the CURVATURE_RANGE_PERCENTILE-th percentile
    of |values|, at least CURVATURE_MIN_RANGE_REL / diagonal (a flat surface: the map all 0.5)."""
    spread = float(np.percentile(np.abs(values), C.CURVATURE_RANGE_PERCENTILE)) if values.size else 0.0
    return max(spread, C.CURVATURE_MIN_RANGE_REL / float(diagonal))


def curvature_encode(values: np.ndarray, value_range: float) -> np.ndarray:
    """0.5 + 0.5 * clip(H / R, -1, 1): 0.5 flat, 1 convex at R or beyond, 0 concave."""
    return 0.5 + 0.5 * np.clip(np.asarray(values) / float(value_range), -1.0, 1.0)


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


def _hemisphere_rays_at(scene, points, normals, rays: int, reach: float, offset: float):
    """The ``fill`` of HiPolyScene's per-item ray queries: compute.surface_kernels.ao_rays_at."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    n = int(rays)

    def fill(a, b, o32, d32, tfar):
        surface_kernels.ao_rays_at(pts, nrm, a, b, n, float(offset), float(reach), scene.origin, float(scene.scale),
                                   o32, d32, tfar)

    return fill


def _parts(k: int, threads: int) -> int:
    from .maps import MIN_SPLIT_SAMPLES

    return max(1, int(threads)) if k >= MIN_SPLIT_SAMPLES else 1
