"""The compiled hygiene (pipeline/mesh/kernels.py) against the numpy formulation it replaced,
kept here as the reference: the same welded positions and faces, the same report, and a
watertight verdict equal to manifold3d's; the memory estimate refuses in one line."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import pipeline.constants as C
import pipeline.mesh.load
from pipeline.errors import InputError
from pipeline.mesh.hygiene import clean_mesh, drop_unreferenced, lexicographic_order, triangle_areas
from pipeline.mesh.load import check_memory, load_mesh
from pipeline.mesh.topology import edge_topology, is_watertight, row_keys
from tests.hard_cases import CASES
from tests.shapes import cube, icosphere


# ------------------------------------------------------------ reference (the former numpy code)
def ref_weld(positions, faces, tolerance):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    origin = positions.min(axis=0)
    keys = np.floor((positions - origin) / tolerance).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if first.shape[0] > 1:
        pairs = cKDTree(positions[first] - origin).query_pairs(tolerance, output_type="ndarray")
        if pairs.shape[0]:
            n = first.shape[0]
            graph = coo_matrix((np.ones(pairs.shape[0], np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
            _, label = connected_components(graph, directed=False)
            _, group_first = np.unique(label, return_index=True)
            first, inverse = first[group_first], label[inverse]
    return positions[first], inverse[faces]


def ref_clean(positions, faces):
    """(positions, faces, degenerate, duplicate, unreferenced, boundary, non_manifold, inconsistent, components)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    diagonal = math.hypot(*(positions.max(0) - positions.min(0)))
    p, f = ref_weld(positions, faces, C.WELD_TOLERANCE_REL * diagonal)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    degenerate = repeated | (triangle_areas(p, f) <= (C.ZERO_AREA_REL * diagonal) ** 2)
    kept = f[~degenerate]
    _, first = np.unique(row_keys(np.sort(kept, axis=1), int(p.shape[0])), return_index=True)
    first.sort()
    good = kept[first]
    p, good, unref = drop_unreferenced(p, good)
    topo = edge_topology(good)
    ring = np.concatenate([good[:, [0, 1]], good[:, [1, 2]]])
    n = p.shape[0]
    _, labels = connected_components(coo_matrix((np.ones(ring.shape[0]), (ring[:, 0], ring[:, 1])), shape=(n, n)),
                                     directed=False)
    return (p, good, int(degenerate.sum()), int(kept.shape[0] - first.shape[0]), unref,
            int((topo.valence == 1).sum()), int((topo.valence > 2).sum()),
            int(((topo.valence == 2) & (topo.same_direction != 0)).sum()), int(np.unique(labels).shape[0]))


def assert_same_as_reference(positions, faces):
    try:
        mesh, r = clean_mesh(positions, faces)
    except InputError:
        with pytest.raises((InputError, ValueError, IndexError)):
            ref = ref_clean(np.asarray(positions, float), np.asarray(faces, np.int64))
            if ref[1].shape[0] == 0:
                raise InputError("empty")
        return None
    p, f, deg, dup, unref, boundary, nm, inc, comp = ref_clean(np.asarray(positions, float), np.asarray(faces, np.int64))
    assert np.array_equal(mesh.positions, p) and np.array_equal(mesh.faces, f)
    assert (r.dropped_degenerate_faces, r.dropped_duplicate_faces, r.dropped_unreferenced_vertices) == (deg, dup, unref)
    assert (r.boundary_edges, r.non_manifold_edges, r.inconsistent_winding_edges, r.components) == (boundary, nm, inc, comp)
    assert r.welded_vertices == positions.shape[0] - (p.shape[0] + unref)
    # manifold3d's verdict, asked only when the edges allow it (as the hygiene did before)
    assert r.watertight == (boundary == 0 and nm == 0 and inc == 0 and is_watertight(mesh.positions, mesh.faces))
    return mesh, r


@pytest.mark.parametrize("hard", CASES, ids=[c.name for c in CASES])
def test_hard_cases_clean_as_the_reference(hard):
    assert_same_as_reference(*hard.build()[:2])


def test_soups_duplicates_and_pinched_vertices():
    c = cube()
    soup = c.positions[c.faces].reshape(-1, 3) + 1e-12
    faces = np.arange(36).reshape(12, 3)
    faces = np.concatenate([faces, faces[:2], faces[:1, ::-1], [[0, 0, 1]]])
    assert_same_as_reference(soup, faces)
    # two tetrahedra sharing one vertex: closed, every edge paired, one pinched vertex
    t = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    tf = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    mesh, r = assert_same_as_reference(np.concatenate([t, -t[1:]]), np.concatenate([tf, np.where(tf == 0, 0, tf + 3)[:, ::-1]]))
    assert r.watertight and r.components == 1


@pytest.mark.parametrize("shrink", [1e-3, 1e-6, 1e-8, 0.0])
def test_short_edges_and_slivers_keep_manifold3ds_verdict(shrink):
    s = icosphere(3)
    p = s.positions.copy()
    a, b, c = s.faces[0]
    p[b] = p[a] + (p[b] - p[a]) * shrink  # an edge shrunk towards nothing (welded at 0)
    assert_same_as_reference(p, s.faces)
    q = s.positions.copy()
    q[a] = (q[b] + q[c]) / 2 + (q[a] - (q[b] + q[c]) / 2) * shrink  # a sliver
    assert_same_as_reference(q, s.faces)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1e-3, 1.0, 1e4]), st.booleans())
def test_random_soups_clean_as_the_reference(seed, scale, near):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(40, 3)) * scale
    p[rng.integers(0, 40, 8)] = p[rng.integers(0, 40, 8)]  # exact duplicates
    if near:  # copies a fraction of the weld tolerance apart, across cell walls
        p[rng.integers(0, 40, 8)] = p[rng.integers(0, 40, 8)] + rng.normal(size=(8, 3)) * 1e-9 * scale
    f = rng.integers(0, 40, size=(60, 3))
    f = np.concatenate([f, f[:5][:, ::-1], f[5:8]])  # duplicated faces, both windings
    assert_same_as_reference(p, f)


def test_lexicographic_order_is_a_stable_lexsort():
    rng = np.random.default_rng(3)
    for span in (4, 1000, 2**40):  # exact packed key, and a prefix with runs to fix up
        k = rng.integers(0, span, size=(5000, 3))
        k[:2000, 0] = 7  # one long run of equal leading bits
        k[100:200] = k[50]  # equal rows: ties in index order
        assert np.array_equal(lexicographic_order(k), np.lexsort((k[:, 2], k[:, 1], k[:, 0])))


def test_memory_estimate_refuses_in_one_line(tmp_path, monkeypatch):
    with pytest.raises(InputError) as err:
        check_memory("big.ply", 20_971_520, available=2 << 30)
    assert "big.ply: 20971520 triangles need an estimated" in str(err.value) and "\n" not in str(err.value)
    check_memory("big.ply", 20_971_520, available=24 << 30)  # 20M fits this machine's 24 GB
    assert C.MAX_INPUT_TRIANGLES >= 20_971_520
    s = icosphere(2)
    import trimesh

    path = tmp_path / "s.ply"
    trimesh.Trimesh(s.positions, s.faces, process=False).export(path)
    monkeypatch.setattr(pipeline.mesh.load, "available_memory", lambda: 1 << 20)
    with pytest.raises(InputError, match="s.ply: 320 triangles need an estimated"):
        load_mesh(path)
    monkeypatch.setattr(pipeline.mesh.load, "available_memory", lambda: None)  # unknown: not refused
    assert load_mesh(path)[0].n_triangles == 320


def _edges_by_stable_sort(faces):
    """boundary_and_other_edges' answer from topology._edge_runs (the stable sort of every corner
    edge): the definition the compiled pass must reproduce."""
    from pipeline.mesh.topology import _edge_runs

    a, _, _, _, order, starts, counts = _edge_runs(faces)
    two = starts[counts == 2]
    consistent = a[order[two]] != a[order[two + 1]]
    return np.sort(order[starts[counts == 1]]), int((counts > 2).sum() + (~consistent).sum())


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 40), m=st.integers(1, 80), seed=st.integers(0, 2 ** 31), doubled=st.booleans())
def test_compiled_boundary_edges_match_the_stable_sort(n, m, seed, doubled):
    """Boundary corner edges and the count of non-manifold or mis-wound edges of random soups
    (repeated vertices, faces given twice and reversed): exactly the stable sort's answer; and the
    validator's boundary_length, whose area now comes from the compiled doubled areas, equals the
    numpy computation it replaced, bit for bit."""
    from pipeline.mesh.topology import boundary_and_other_edges
    from validator import geometry as G

    rng = np.random.default_rng(seed)
    f = rng.integers(0, n, (m, 3)).astype(np.int64)
    if doubled:
        f = np.concatenate([f, f[:, ::-1], f[: m // 2]])
    once, other = boundary_and_other_edges(f)
    want_once, want_other = _edges_by_stable_sort(f)
    assert np.array_equal(once, want_once) and other == want_other
    p = rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-3, 4)
    _, area2 = G.face_normals(p[f])
    assert G.boundary_length(p, f)[2] == float(area2.sum() / 2.0)
