"""UV unwrapping with xatlas (chart segmentation and packing).

The mesh handed to xatlas is already split at hard edges (one vertex per
(position, normal) pair) and xatlas is told to fully respect normal seams, so
every hard edge lies on a chart boundary: a normal-map seam then coincides with a
shading seam, where it is invisible.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import constants as C
from ..errors import GeometryError
from ..mesh.weld import weld_corners
from ..schema import ASSET


# Bbox diagonal of the copy of the mesh handed to xatlas (see unwrap), so UVs do not depend on units.
XATLAS_DIAGONAL = 1000.0


@dataclass(frozen=True)
class UVOptions:
    resolution: int = ASSET["map_resolution"].default  # map size the packing is made for
    padding: int = ASSET["uv_padding"].default  # texels between charts at that resolution
    max_triangles: int = C.MAX_UV_TRIANGLES  # refuse larger meshes instead of hanging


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
    joined by smooth edges — are handed to xatlas as separate meshes, so no chart
    can ever cross a hard edge that separates regions (xatlas's normal-seam weight
    alone lets a few crease edges through, e.g. on fandisk).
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
    atlas = xatlas.Atlas()
    region_faces = [np.nonzero(face_region == r)[0] for r in np.unique(face_region)]
    for face_ids in region_faces:
        (v_pos, v_nrm), index = weld_corners(corner_pos[face_ids], hint[face_ids])
        atlas.add_mesh(v_pos.astype(np.float32), index.astype(np.uint32), v_nrm.astype(np.float32))
    chart_opts = xatlas.ChartOptions()
    chart_opts.max_iterations = C.XATLAS_MAX_ITERATIONS
    chart_opts.normal_seam_weight = 1e4  # > 1000 asks xatlas to respect normal seams (darts inside a region)
    chart_opts.fix_winding = True
    pack_opts = xatlas.PackOptions()
    pack_opts.resolution = int(options.resolution)
    pack_opts.padding = int(options.padding)
    pack_opts.bilinear = True
    pack_opts.rotate_charts = True
    try:
        atlas.generate(chart_opts, pack_opts)
    except Exception as exc:
        raise GeometryError(f"xatlas failed: {exc}") from None
    if atlas.atlas_count != 1:
        raise GeometryError(f"xatlas produced {atlas.atlas_count} atlases (expected 1); raise map_resolution")
    corner_uvs = np.zeros((m, 3, 2), dtype=np.float64)
    chart = np.full(m, -1, dtype=np.int64)
    n_charts = 0
    for mesh_index, face_ids in enumerate(region_faces):
        _, out_index, uvs = atlas[mesh_index]
        if out_index.shape[0] != face_ids.shape[0]:
            raise GeometryError(f"xatlas returned {out_index.shape[0]} faces for {face_ids.shape[0]}")
        corner_uvs[face_ids] = np.asarray(uvs, dtype=np.float64)[out_index]
        for c in range(atlas.get_mesh_chart_count(mesh_index)):
            chart[face_ids[np.asarray(atlas.get_mesh_chart(mesh_index, c).faces, dtype=np.int64)]] = n_charts + c
        n_charts += atlas.get_mesh_chart_count(mesh_index)
    # xatlas counts texels from the top-left; our UVs have their origin lower-left.
    corner_uvs[..., 1] = 1.0 - corner_uvs[..., 1]
    util = atlas.utilization
    util = float(np.mean(util)) if np.ndim(util) else float(util)
    if not np.isfinite(corner_uvs).all():
        raise GeometryError("xatlas produced non-finite UVs")
    return UVLayout(corner_uvs, chart, n_charts, util)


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


def own_layout(faces: np.ndarray, corner_uvs: np.ndarray, options: UVOptions = UVOptions()) -> tuple[UVLayout, dict]:
    """The UVLayout of a lo-poly's own corner uvs (m,3,2), origin lower-left, and what the manifest
    says of them: {"source": "own", "charts", "out_of_range_corners", "overlap_fraction",
    "zero_area_faces", "warnings"}.

    Charts are the faces joined through edges whose two corners have the same uvs on both faces.
    overlap_fraction: of the texel centres (at options.resolution, at most OWN_UV_CHECK_RESOLUTION)
    inside some face's uv triangle, those inside more than one; legitimate for mirrored parts, such
    texels are baked once, for one of their faces. Corners outside [0, 1] are kept as they are (the
    maps cover [0, 1] only). Raises GeometryError for non-finite uvs.
    """
    uv = np.asarray(corner_uvs, dtype=np.float64)
    m = faces.shape[0]
    if uv.shape != (m, 3, 2):
        raise GeometryError(f"own uvs must be (faces, 3, 2), got {uv.shape}")
    if not np.isfinite(uv).all():
        raise GeometryError("the lo-poly's own uvs contain NaN/Inf")
    chart, n_charts = _uv_charts(faces, uv)
    area = 0.5 * np.abs((uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1])
                        - (uv[:, 2, 0] - uv[:, 0, 0]) * (uv[:, 1, 1] - uv[:, 0, 1]))
    outside = int(((uv < -C.OWN_UV_RANGE_TOL) | (uv > 1 + C.OWN_UV_RANGE_TOL)).any(axis=2).sum())
    res = min(int(options.resolution), C.OWN_UV_CHECK_RESOLUTION)
    covered, overlapped = _uv_coverage(uv, res)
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
    layout = UVLayout(uv.copy(), chart, n_charts, covered / float(res * res))
    report = {"source": "own", "charts": n_charts, "out_of_range_corners": outside,
              "overlap_fraction": float(overlap), "zero_area_faces": zero, "warnings": warnings}
    return layout, report


def _uv_charts(faces: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, int]:
    """(chart id per face, chart count): faces joined through shared edges with equal uvs at both ends."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from ..mesh.topology import edge_topology

    m = faces.shape[0]
    topo = edge_topology(faces)
    flat = topo.face_edges.reshape(-1)
    order = np.argsort(flat, kind="stable")
    pair = np.nonzero((flat[order][1:] == flat[order][:-1]))[0]
    c1, c2 = order[pair], order[pair + 1]  # corner slots f*3+j of the edge's start in each face
    f1, j1, f2, j2 = c1 // 3, c1 % 3, c2 // 3, c2 % 3
    same_dir = faces[f1, j1] == faces[f2, j2]  # the other face may use the edge either way round
    k2a = np.where(same_dir, j2, (j2 + 1) % 3)
    k2b = np.where(same_dir, (j2 + 1) % 3, j2)
    joined = (np.abs(uv[f1, j1] - uv[f2, k2a]).max(axis=1) == 0) & (np.abs(uv[f1, (j1 + 1) % 3] - uv[f2, k2b]).max(axis=1) == 0)
    graph = coo_matrix((np.ones(int(joined.sum())), (f1[joined], f2[joined])), shape=(m, m))
    n, label = connected_components(graph, directed=False)
    return label.astype(np.int64), int(n)


_EDGE_EPS = 1e-12


def _uv_coverage(uv: np.ndarray, res: int) -> tuple[int, int]:
    """(texel centres of a res x res grid over [0, 1]^2 inside at least one uv triangle, inside more than one)."""
    count = np.zeros((res, res), np.int32)
    p = uv * res - 0.5  # texel centre (i + 0.5) / res -> i
    lo = np.clip(np.floor(p.min(axis=1)).astype(np.int64) + 1, 0, res)
    hi = np.clip(np.floor(p.max(axis=1)).astype(np.int64) + 1, 0, res)
    for f in np.nonzero((hi > lo).all(axis=1))[0]:
        xs, ys = np.arange(lo[f, 0], hi[f, 0]), np.arange(lo[f, 1], hi[f, 1])
        X, Y = np.meshgrid(xs, ys, indexing="xy")
        (x0, y0), (x1, y1), (x2, y2) = p[f]
        d = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
        if d == 0:
            continue
        w0 = ((y1 - y2) * (X - x2) + (x2 - x1) * (Y - y2)) / d
        w1 = ((y2 - y0) * (X - x2) + (x0 - x2) * (Y - y2)) / d
        # strictly inside: a texel centre on an edge two faces share counts for neither, not both
        inside = (w0 > _EDGE_EPS) & (w1 > _EDGE_EPS) & (w0 + w1 < 1 - _EDGE_EPS)
        count[Y[inside], X[inside]] += 1
    return int((count > 0).sum()), int((count > 1).sum())
