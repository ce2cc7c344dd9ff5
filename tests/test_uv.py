import numpy as np
import pytest

from pipeline.errors import GeometryError
from pipeline.mesh.load import load_mesh
from pipeline.simplify.decimate import DecimateOptions, decimate
from pipeline.surface.normals import NormalsOptions, corner_normals
from pipeline.surface.uv import UVOptions, unwrap
from tests.shapes import cube, icosphere

ASSETS = __import__("pathlib").Path(__file__).resolve().parents[1] / "assets_in"  # fandisk.off is a copy of the CGAL mesh


def uv_area(corner_uvs):
    e1 = corner_uvs[:, 1] - corner_uvs[:, 0]
    e2 = corner_uvs[:, 2] - corner_uvs[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def hard_edges_on_chart_borders(mesh, cn, layout):
    """For every hard edge, the two faces' uv corners at its endpoints differ (a seam) ."""
    f = mesh.faces
    hard = {tuple(e) for e in cn.hard_edges.tolist()}
    seen = {}
    bad = 0
    for fi in range(f.shape[0]):
        for i in range(3):
            a, b = f[fi, i], f[fi, (i + 1) % 3]
            key = (min(a, b), max(a, b))
            if key not in hard:
                continue
            uv = {a: layout.corner_uvs[fi, i], b: layout.corner_uvs[fi, (i + 1) % 3]}
            if key in seen:
                other = seen[key]
                same = all(np.allclose(uv[v], other[v]) for v in key)
                bad += same
            else:
                seen[key] = uv
    return bad


def test_cube_charts_split_at_every_hard_edge():
    c = cube()
    cn = corner_normals(c, NormalsOptions(40))
    layout = unwrap(c.positions, c.faces, cn.normals, UVOptions(256, 2), cn.face_region)
    assert layout.n_charts == 6
    assert hard_edges_on_chart_borders(c, cn, layout) == 0
    assert (layout.corner_uvs >= 0).all() and (layout.corner_uvs <= 1).all()
    # every triangle keeps a positive-area, non-overlapping footprint; 6 equal squares fill less than the atlas
    assert (np.abs(uv_area(layout.corner_uvs)) > 1e-4).all()
    assert 0.2 < layout.utilization <= 1.0


def test_fandisk_hard_edges_on_borders():
    hi, rep = load_mesh(ASSETS / "fandisk.off")
    lo, _ = decimate(hi, DecimateOptions(target_triangles=2000, hausdorff_samples=10_000), rep.watertight)
    cn = corner_normals(lo, NormalsOptions(40))
    assert cn.hard_edges.shape[0] > 50
    layout = unwrap(lo.positions, lo.faces, cn.normals, UVOptions(512, 4), cn.face_region)
    # Creases that separate smooth regions are always chart borders (regions are disconnected parts of the
    # one xatlas mesh: no chart holds faces of two regions); a crease that dies out inside a smooth region
    # (a dart) may stay inside a chart.
    assert hard_edges_on_chart_borders(lo, cn, layout) <= 0.04 * cn.hard_edges.shape[0]
    assert (layout.chart >= 0).all()
    assert all(np.unique(cn.face_region[layout.chart == c]).size == 1 for c in range(layout.n_charts))
    assert np.isfinite(layout.corner_uvs).all()


@pytest.mark.parametrize("res, pad, subdivisions", [(256, 4, 2), (1024, 4, 4), (1024, 3, 4)])
def test_padding_separates_charts_by_texels(res, pad, subdivisions):
    """At 256 xatlas packs on the map's grid; the 5120-triangle sphere at 1024 on a grid
    UV_PACK_SCALE times coarser, where the gutters must still be ``pad`` map texels (odd padding
    rounds up on the coarse grid)."""
    from pipeline.surface.uv import pack_grid

    s = icosphere(subdivisions)
    assert (pack_grid(UVOptions(res, pad), s.n_triangles)[0] < res) == (res == 1024)
    cn = corner_normals(s, NormalsOptions(40))
    layout = unwrap(s.positions, s.faces, cn.normals, UVOptions(res, pad))
    # minimum distance between uv points of different charts, in texels
    pts = layout.corner_uvs.reshape(-1, 2) * res
    chart = np.repeat(layout.chart, 3)
    from scipy.spatial import cKDTree

    if layout.n_charts > 1:
        d = np.inf
        for c in range(layout.n_charts):
            tree = cKDTree(pts[chart != c])
            d = min(d, tree.query(pts[chart == c])[0].min())
        assert d >= pad - 1  # xatlas pads charts' rasterised footprints; corner points keep >= pad - 1


def test_region_offsets_part_the_regions():
    """Each region moves rigidly (one offset for all its vertices) and consecutive regions at least
    XATLAS_REGION_GAP apart, far beyond xatlas's colocation epsilon (1e-4)."""
    from pipeline.surface.uv import XATLAS_REGION_GAP, region_offsets

    rank = np.array([0, 0, 1, 1, 2, 7])
    off = region_offsets(rank)
    assert np.array_equal(off[0], np.zeros(3)) and np.array_equal(off[0], off[1]) and np.array_equal(off[2], off[3])
    assert np.isclose(np.linalg.norm(off[4] - off[2]), XATLAS_REGION_GAP)
    assert np.isclose(np.linalg.norm(off[5]), 7 * XATLAS_REGION_GAP) and XATLAS_REGION_GAP > 1e3 * 1e-4


def test_pack_grid():
    from pipeline import constants as C
    from pipeline.surface.uv import pack_grid

    many = C.UV_PACK_COARSE_MIN_TRIANGLES
    assert pack_grid(UVOptions(1024, 4, pack_scale=2), many) == (512, 2)
    assert pack_grid(UVOptions(1024, 3, pack_scale=2), many) == (512, 2)
    assert pack_grid(UVOptions(1024, 4, pack_scale=1), many) == (1024, 4)
    assert pack_grid(UVOptions(1024, 4, pack_scale=2), many - 1) == (1024, 4)
    small = 2 * C.UV_PACK_MIN_RESOLUTION - 2
    assert pack_grid(UVOptions(small, 4, pack_scale=2), many) == (small, 4)


def test_limit_is_a_clear_error():
    s = icosphere(2)
    cn = corner_normals(s)
    with pytest.raises(GeometryError, match="UV unwrap limit"):
        unwrap(s.positions, s.faces, cn.normals, UVOptions(max_triangles=10))


def test_own_layout_counts_overlaps_not_shared_edges():
    """Two triangles splitting the unit square share the diagonal, on which texel centres lie:
    each such centre belongs to one of them (the rasteriser's top-left rule), so no overlap; the
    same two stacked on one another: every covered texel overlaps."""
    from pipeline.bake.texels import layout_coverage
    from pipeline.surface.uv import own_layout

    faces = np.array([[0, 1, 2], [0, 2, 3]])
    split = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    layout, report = own_layout(faces, split, *layout_coverage(split, 4), 4)
    assert report["overlap_fraction"] == 0.0 and report["charts"] == 1 and report["warnings"] == []
    assert layout.utilization == 1.0  # every centre, the 4 on the diagonal once each
    stacked = np.array([split[0], split[0]])
    _, report = own_layout(faces, stacked, *layout_coverage(stacked, 4), 4)
    assert report["overlap_fraction"] == 1.0 and report["charts"] == 2 and len(report["warnings"]) == 1


def test_one_core_gives_the_same_layout():
    """UVOptions.threads = 1 keeps xatlas's task threads on one CPU: the layout is the one it makes
    on every core, chart for chart."""
    hi, rep = load_mesh(ASSETS / "fandisk.off")
    lo, _ = decimate(hi, DecimateOptions(target_triangles=2000, hausdorff_samples=10_000), rep.watertight)
    cn = corner_normals(lo, NormalsOptions(40))
    free = unwrap(lo.positions, lo.faces, cn.normals, UVOptions(512, 4), cn.face_region)
    one = unwrap(lo.positions, lo.faces, cn.normals, UVOptions(512, 4, threads=1), cn.face_region)
    assert np.array_equal(one.corner_uvs, free.corner_uvs)
    assert np.array_equal(one.chart, free.chart) and one.n_charts == free.n_charts > 10
