"""UV unwrapping with xatlas (chart segmentation and packing).

The mesh handed to xatlas is already split at hard edges (one vertex per
(position, normal) pair) and xatlas is told to fully respect normal seams, so
every hard edge lies on a chart boundary: a normal-map seam then coincides with a
shading seam, where it is invisible.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import constants as C
from ..compute.parallel import threads_on_this_cpu
from ..errors import GeometryError
from ..mesh.weld import weld_corners
from ..schema import ASSET


# Bbox diagonal of the copy of the mesh handed to xatlas (see unwrap), so UVs do not depend on units.
XATLAS_DIAGONAL = 1000.0
# Distance between consecutive regions' copies in that frame (see region_offsets): far above
# xatlas's colocation epsilon (kEpsilon = 1e-4), small beside the diagonal, so float32 keeps
# every region's shape.
XATLAS_REGION_GAP = 2.0


@dataclass(frozen=True)
class UVOptions:
    resolution: int = ASSET["map_resolution"].default  # map size the packing is made for
    padding: int = ASSET["uv_padding"].default  # texels between charts at that resolution
    # xatlas packs on a grid ``pack_scale`` times coarser than the map (resolution // pack_scale
    # texels, padding // pack_scale rounded up; see pack_grid for when): each coarse texel covers
    # pack_scale^2 map texels, so the gutters are still at least ``padding`` map texels, and
    # packing costs far less. 1: pack on the map's own texel grid.
    pack_scale: int = C.UV_PACK_SCALE
    max_triangles: int = C.MAX_UV_TRIANGLES  # refuse larger meshes instead of hanging
    # cores xatlas may use. It starts one task thread per core whatever it is given, and on a
    # small layout they mostly wait (busily) on each other: with 1 they all stay on the calling
    # thread's CPU (compute.parallel.threads_on_this_cpu), the same layout on one core, and a
    # second asset's core left to it. None: one thread per core, on any core.
    threads: int | None = None


@dataclass(frozen=True)
class UVLayout:
    corner_uvs: np.ndarray  # (m,3,2) float64 in [0,1], origin lower-left
    chart: np.ndarray  # (m,) int64 chart id per face
    n_charts: int
    utilization: float  # fraction of the atlas covered by charts


def unwrap(
    positions: np.ndarray,
    faces: np.ndarray,
    corner_normals: np.ndarray,
    options: UVOptions = UVOptions(),
    face_region: np.ndarray | None = None,
) -> UVLayout:
    """Unwrap the lo-poly mesh into one atlas.

    corner_normals (m,3,3) mark normal seams; face_region (m,) — regions of faces
    joined by smooth edges — are handed to xatlas as disconnected parts of its mesh
    (region_offsets), so no chart can ever cross a hard edge that separates regions
    (xatlas's normal-seam weight alone lets a few crease edges through, e.g. on fandisk).
    """
    import xatlas

    m = faces.shape[0]
    if m > options.max_triangles:
        raise GeometryError(f"{m} triangles exceed the UV unwrap limit of {options.max_triangles}")
    if face_region is None:
        face_region = np.zeros(m, dtype=np.int64)
    centre = positions.mean(axis=0)
    # xatlas works in float32 with absolute epsilons (xatlas.cpp kEpsilon = 1e-4, kAreaEpsilon =
    # FLT_EPSILON), so the layout depended on the input's units: a bumpy sphere 1e-4 units across
    # unwrapped to nothing ("xatlas produced 0 atlases", tests/test_stability.py scale_1e-4), at
    # 1e-3 to 2 degenerate charts. It gets a copy scaled to a fixed diagonal (XATLAS_DIAGONAL):
    # layouts are identical for diagonals 1 .. 3000, and the 1e-2 sphere on a 1e2
    # triangle (hard_cases.huge_and_tiny) keeps its charts from a diagonal of ~30 up.
    extent = float(np.linalg.norm(positions.max(axis=0) - positions.min(axis=0))) if m else 0.0
    scale = XATLAS_DIAGONAL / extent if extent > 0 else 1.0
    corner_pos = ((positions - centre) * scale)[faces]
    hint = seam_hint_normals(positions, faces, corner_normals)
    with threads_on_this_cpu(options.threads):  # the atlas starts its threads when it is made
        return _xatlas_layout(xatlas, m, corner_pos, hint, face_region, options)


def _xatlas_layout(xatlas, m: int, corner_pos: np.ndarray, hint: np.ndarray, face_region: np.ndarray,
                   options: UVOptions) -> UVLayout:
    """unwrap's xatlas call on its scaled copy (corner positions (m,3,3), seam-hint normals)."""
    atlas = xatlas.Atlas()
    # One xatlas mesh: xatlas's task scheduler can run a task from a queue that a later add_mesh
    # has just reallocated (it keeps a pointer to the task past its lock), which crashed the
    # unwrap now and then when every region was a mesh of its own. The regions stay apart in it:
    # each is welded only with itself and moved by its own offset (region_offsets), so no two
    # regions share a vertex or a colocated position, and no chart can join them.
    rank = np.unique(face_region, return_inverse=True)[1].reshape(-1)
    (v_rank, v_pos, v_nrm), index = weld_corners(np.broadcast_to(rank.astype(np.float64)[:, None, None], (m, 3, 1)),
                                                 corner_pos, hint)
    v_pos = v_pos + region_offsets(v_rank[:, 0])
    atlas.add_mesh(v_pos.astype(np.float32), index.astype(np.uint32), v_nrm.astype(np.float32))
    chart_opts = xatlas.ChartOptions()
    chart_opts.max_iterations = C.XATLAS_MAX_ITERATIONS
    chart_opts.normal_seam_weight = 1e4  # > 1000 asks xatlas to respect normal seams (darts inside a region)
    chart_opts.fix_winding = True
    pack_opts = xatlas.PackOptions()
    pack_opts.resolution, pack_opts.padding = pack_grid(options, m)
    pack_opts.bilinear = True
    pack_opts.rotate_charts = True
    try:
        atlas.generate(chart_opts, pack_opts)
    except Exception as exc:
        raise GeometryError(f"xatlas failed: {exc}") from None
    if atlas.atlas_count != 1:
        raise GeometryError(f"xatlas produced {atlas.atlas_count} atlases (expected 1); raise map_resolution")
    _, out_index, uvs = atlas[0]
    if out_index.shape[0] != m:
        raise GeometryError(f"xatlas returned {out_index.shape[0]} faces for {m}")
    corner_uvs = np.asarray(uvs, dtype=np.float64)[out_index]
    chart = np.full(m, -1, dtype=np.int64)
    n_charts = atlas.get_mesh_chart_count(0)
    for c in range(n_charts):
        chart[np.asarray(atlas.get_mesh_chart(0, c).faces, dtype=np.int64)] = c
    # xatlas counts texels from the top-left; our UVs have their origin lower-left.
    corner_uvs[..., 1] = 1.0 - corner_uvs[..., 1]
    util = atlas.utilization
    util = float(np.mean(util)) if np.ndim(util) else float(util)
    if not np.isfinite(corner_uvs).all():
        raise GeometryError("xatlas produced non-finite UVs")
    return UVLayout(corner_uvs, chart, n_charts, util)


def region_offsets(rank: np.ndarray) -> np.ndarray:
    """(v,3) translation of each vertex of region ``rank`` (its place among the regions) in the
    copy handed to xatlas: rank x XATLAS_REGION_GAP along a direction no mesh lattice follows
    (1, sqrt 2, sqrt 3), so adjacent regions' shared crease vertices end up far beyond xatlas's
    colocation epsilon from each other, and each region keeps its own shape exactly."""
    direction = np.array([1.0, math.sqrt(2.0), math.sqrt(3.0)]) / math.sqrt(6.0)
    return np.asarray(rank, dtype=np.float64)[:, None] * XATLAS_REGION_GAP * direction


def pack_grid(options: UVOptions, triangles: int) -> tuple[int, int]:
    """(resolution, padding) of the grid xatlas packs a layout of ``triangles`` on (see
    UVOptions.pack_scale): the map's own when the coarser grid would be below
    constants.UV_PACK_MIN_RESOLUTION texels or the layout has fewer than
    constants.UV_PACK_COARSE_MIN_TRIANGLES triangles."""
    scale = max(1, int(options.pack_scale))
    res, pad = int(options.resolution), int(options.padding)
    if scale == 1 or res // scale < C.UV_PACK_MIN_RESOLUTION or triangles < C.UV_PACK_COARSE_MIN_TRIANGLES:
        return res, pad
    return res // scale, -(-pad // scale)


def seam_hint_normals(positions: np.ndarray, faces: np.ndarray, corner_normals: np.ndarray) -> np.ndarray:
    """Corner normals for xatlas only, with every hard edge a normal seam at both ends.

    Where a crease ends inside a smooth region (a "dart"), its tip vertex has one
    normal for all faces, so xatlas would see a seam at one end only and may grow
    a chart across the crease. There the first face's corner gets that face's own
    normal in xatlas's copy, which makes the seam complete; the exported normals
    are unchanged.
    """
    from ..mesh.topology import edge_topology

    topo = edge_topology(faces)
    hint = corner_normals.copy()
    order = np.argsort(topo.face_edges.reshape(-1), kind="stable")
    starts = np.searchsorted(topo.face_edges.reshape(-1)[order], np.arange(topo.edges.shape[0]))
    two = np.nonzero(topo.valence == 2)[0]
    f1, f2 = order[starts[two]] // 3, order[starts[two] + 1] // 3
    tri = positions[faces[f1]]
    own = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    own /= np.maximum(np.linalg.norm(own, axis=1, keepdims=True), 1e-300)
    for end in (0, 1):
        v = topo.edges[two, end]
        s1 = np.argmax(faces[f1] == v[:, None], axis=1)
        s2 = np.argmax(faces[f2] == v[:, None], axis=1)
        n1, n2 = corner_normals[f1, s1], corner_normals[f2, s2]
        other_end = topo.edges[two, 1 - end]
        o1 = corner_normals[f1, np.argmax(faces[f1] == other_end[:, None], axis=1)]
        o2 = corner_normals[f2, np.argmax(faces[f2] == other_end[:, None], axis=1)]
        split_other = np.abs(o1 - o2).max(axis=1) > 0  # a seam at the other end: this edge is hard
        dart_tip = split_other & (np.abs(n1 - n2).max(axis=1) == 0)
        hint[f1[dart_tip], s1[dart_tip]] = own[dart_tip]
    return hint


def own_layout(faces: np.ndarray, corner_uvs: np.ndarray, covered: int, overlapped: int,
               resolution: int) -> tuple[UVLayout, dict]:
    """The UVLayout of a lo-poly's own corner uvs (m,3,2), origin lower-left, and what the manifest
    says of them: {"source": "own", "charts", "out_of_range_corners", "overlap_fraction",
    "zero_area_faces", "warnings"}.

    Charts are mesh.topology.uv_charts (faces joined through edges with the same uvs on both
    sides). covered / overlapped: the texels of a ``resolution``² grid under at least one / more
    than one uv triangle (bake.texels.layout_coverage); overlaps are legitimate for mirrored parts,
    such texels are baked once, for one of their faces. Corners outside [0, 1] are kept as they
    are (the maps cover [0, 1] only). Raises GeometryError for non-finite uvs.
    """
    from ..mesh.topology import uv_charts

    uv = np.asarray(corner_uvs, dtype=np.float64)
    m = faces.shape[0]
    if uv.shape != (m, 3, 2):
        raise GeometryError(f"own uvs must be (faces, 3, 2), got {uv.shape}")
    if not np.isfinite(uv).all():
        raise GeometryError("the lo-poly's own uvs contain NaN/Inf")
    chart = uv_charts(faces, uv, tol=0.0)
    n_charts = int(chart.max()) + 1 if m else 0
    area = 0.5 * np.abs((uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1])
                        - (uv[:, 2, 0] - uv[:, 0, 0]) * (uv[:, 1, 1] - uv[:, 0, 1]))
    outside = int(((uv < -C.OWN_UV_RANGE_TOL) | (uv > 1 + C.OWN_UV_RANGE_TOL)).any(axis=2).sum())
    overlap = overlapped / covered if covered else 0.0
    warnings = []
    if overlapped:
        warnings.append(f"{overlap:.1%} of the lo-poly's covered texels lie under more than one face of its own "
                        "uvs (mirrored or stacked parts): each is baked once, for one of them")
    if outside:
        warnings.append(f"{outside} corners of the lo-poly's own uvs lie outside [0, 1]: the maps cover [0, 1] only")
    zero = int((area <= 0).sum())
    if zero:
        warnings.append(f"{zero} faces of the lo-poly's own uvs have zero uv area: they get no texels")
    layout = UVLayout(uv.copy(), chart, n_charts, covered / float(resolution * resolution))
    report = {"source": "own", "charts": n_charts, "out_of_range_corners": outside,
              "overlap_fraction": float(overlap), "zero_area_faces": zero, "warnings": warnings}
    return layout, report
