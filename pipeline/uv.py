"""UV unwrapping with xatlas (chart segmentation and packing).

The mesh handed to xatlas is already split at hard edges (one vertex per
(position, normal) pair) and xatlas is told to fully respect normal seams, so
every hard edge lies on a chart boundary: a normal-map seam then coincides with a
shading seam, where it is invisible.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import constants as C
from .errors import GeometryError
from .weld import weld_corners


@dataclass(frozen=True)
class UVOptions:
    resolution: int = C.DEFAULT_MAP_RESOLUTION  # map size the packing is made for
    padding: int = C.DEFAULT_UV_PADDING_TEXELS  # texels between charts at that resolution
    max_triangles: int = C.MAX_UV_TRIANGLES  # refuse larger meshes instead of hanging


@dataclass(frozen=True)
class UVLayout:
    corner_uvs: np.ndarray  # (m,3,2) float64 in [0,1], origin lower-left
    chart: np.ndarray  # (m,) int64 chart id per face
    n_charts: int
    utilization: float  # fraction of the atlas covered by charts


def unwrap(positions: np.ndarray, faces: np.ndarray, corner_normals: np.ndarray, options: UVOptions = UVOptions()) -> UVLayout:
    """Unwrap the lo-poly mesh; corner_normals (m,3,3) define where charts must split."""
    import xatlas

    m = faces.shape[0]
    if m > options.max_triangles:
        raise GeometryError(f"{m} triangles exceed the UV unwrap limit of {options.max_triangles}")
    centre = positions.mean(axis=0)
    corner_pos = (positions - centre)[faces]
    (v_pos, v_nrm), index = weld_corners(corner_pos, corner_normals)
    atlas = xatlas.Atlas()
    atlas.add_mesh(v_pos.astype(np.float32), index.astype(np.uint32), v_nrm.astype(np.float32))
    chart_opts = xatlas.ChartOptions()
    chart_opts.max_iterations = C.XATLAS_MAX_ITERATIONS
    chart_opts.normal_seam_weight = 1e4  # > 1000 makes xatlas treat normal seams as hard chart borders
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
    vmapping, out_index, uvs = atlas[0]
    if out_index.shape[0] != m:
        raise GeometryError(f"xatlas returned {out_index.shape[0]} faces for {m}")
    corner_uvs = np.asarray(uvs, dtype=np.float64)[out_index]
    # xatlas counts texels from the top-left; our UVs have their origin lower-left.
    corner_uvs[..., 1] = 1.0 - corner_uvs[..., 1]
    chart = _face_charts(atlas, m)
    util = atlas.utilization
    util = float(np.mean(util)) if np.ndim(util) else float(util)
    if not np.isfinite(corner_uvs).all():
        raise GeometryError("xatlas produced non-finite UVs")
    return UVLayout(corner_uvs, chart, int(atlas.chart_count), util)


def _face_charts(atlas, m: int) -> np.ndarray:
    """Chart id of each face (-1 for faces xatlas left out of every chart)."""
    chart = np.full(m, -1, dtype=np.int64)
    for c in range(atlas.get_mesh_chart_count(0)):
        chart[np.asarray(atlas.get_mesh_chart(0, c).faces, dtype=np.int64)] = c
    return chart
