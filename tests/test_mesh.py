import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline.errors import InputError
from pipeline.mesh.hygiene import clean_mesh, triangle_areas
from pipeline.mesh.load import load_mesh, to_y_up
from pipeline.mesh.topology import edge_topology
from tests.shapes import cube, grid, icosphere, write_obj


def test_cube_is_watertight_and_unchanged():
    m, r = clean_mesh(cube().positions, cube().faces)
    assert (m.n_vertices, m.n_triangles) == (8, 12)
    assert r.watertight and r.boundary_edges == 0 and r.non_manifold_edges == 0 and r.components == 1


def test_weld_duplicates_and_drop_degenerate_and_duplicate_faces():
    c = cube()
    # every face gets its own three vertices (a "triangle soup"), plus noise below the weld tolerance
    soup = c.positions[c.faces].reshape(-1, 3) + 1e-12
    faces = np.arange(36).reshape(12, 3)
    faces = np.concatenate([faces, faces[:2], faces[:1, ::-1], [[0, 0, 1]]])  # 2 duplicates, 1 reversed dup, 1 degenerate
    m, r = clean_mesh(soup, faces)
    assert (m.n_vertices, m.n_triangles) == (8, 12)
    assert r.welded_vertices == 36 - 8
    assert r.dropped_degenerate_faces == 1 and r.dropped_duplicate_faces == 3
    assert r.watertight


def test_zero_area_collinear_face_dropped():
    p = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], float)
    m, r = clean_mesh(p, np.array([[0, 1, 2], [0, 1, 3]]))
    assert m.n_triangles == 1 and r.dropped_degenerate_faces == 1


def test_open_grid_reports_boundary():
    g = grid(4)
    _, r = clean_mesh(g.positions, g.faces)
    assert r.boundary_edges == 16 and not r.watertight


def test_non_manifold_edge_counted_directly():
    # three triangles sharing one edge
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    _, r = clean_mesh(p, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]]))
    assert r.non_manifold_edges == 1 and not r.watertight


def test_inconsistent_winding_detected():
    c = cube()
    faces = c.faces.copy()
    faces[0] = faces[0, ::-1]
    _, r = clean_mesh(c.positions, faces)
    assert r.inconsistent_winding_edges == 3 and not r.watertight


def test_two_components():
    a, b = cube(), cube(offset=(3, 0, 0))
    m, r = clean_mesh(np.concatenate([a.positions, b.positions]), np.concatenate([a.faces, b.faces + 8]))
    assert r.components == 2 and r.watertight


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_rejected(bad):
    c = cube()
    p = c.positions.copy()
    p[3, 1] = bad
    with pytest.raises(InputError, match="NaN/Inf"):
        clean_mesh(p, c.faces)


def test_empty_and_out_of_range_rejected():
    with pytest.raises(InputError, match="empty"):
        clean_mesh(np.zeros((0, 3)), np.zeros((0, 3), int))
    with pytest.raises(InputError, match="out of range"):
        clean_mesh(cube().positions, cube().faces + 5)
    with pytest.raises(InputError, match="coincide"):
        clean_mesh(np.ones((3, 3)), np.array([[0, 1, 2]]))


def test_files_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_mesh(tmp_path / "missing.obj")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        load_mesh(tmp_path / "empty.ply")
    (tmp_path / "garbage.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 100\n")
    with pytest.raises(InputError, match="garbage.ply"):
        load_mesh(tmp_path / "garbage.ply")
    (tmp_path / "x.dae").write_text("<xml/>")
    with pytest.raises(InputError, match="unsupported"):
        load_mesh(tmp_path / "x.dae")


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".off", ".stl", ".glb", ".gltf"])
def test_every_format_loads_the_same_sphere(tmp_path, suffix):
    import trimesh

    s = icosphere(2)
    path = tmp_path / f"s{suffix}"
    if suffix == ".obj":
        write_obj(path, s)
    else:
        trimesh.Trimesh(s.positions, s.faces, process=False).export(path)
    m, r = load_mesh(path)
    assert m.n_triangles == s.n_triangles and r.watertight
    assert np.allclose(np.sort(m.positions, axis=0), np.sort(s.positions, axis=0), atol=1e-6)


def test_z_up_rotation_is_proper():
    p = np.array([[0, 0, 1.0], [1, 0, 0], [0, 1, 0]])
    q = to_y_up(p, "Z")
    assert np.allclose(q[0], [0, 1, 0])  # +Z up becomes +Y up
    assert np.isclose(np.linalg.det(q.T), np.linalg.det(p.T))  # no mirroring


def test_large_offset_keeps_areas():
    c = cube(offset=(1e5, -1e5, 1e5))
    assert np.allclose(triangle_areas(c.positions, c.faces), 0.5, rtol=1e-9)


def test_edge_topology_of_cube():
    t = edge_topology(cube().faces)
    assert t.edges.shape[0] == 18 and (t.valence == 2).all() and (t.same_direction == 0).all()


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(1e-4, 1e4), st.floats(-1e5, 1e5))
def test_random_soups_never_nan(seed, scale, offset):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(30, 3)) * scale + offset
    p[rng.integers(0, 30, 5)] = p[0]  # exact duplicates
    f = rng.integers(0, 30, size=(40, 3))
    try:
        m, r = clean_mesh(p, f)
    except InputError:
        return  # everything degenerate is a valid outcome
    assert np.isfinite(m.positions).all()
    assert m.faces.max() < m.n_vertices
    assert (triangle_areas(m.positions, m.faces) > 0).all()


def test_header_declared_size_is_refused_before_loading(tmp_path):
    import trimesh

    from pipeline.mesh.load import peek_triangle_count

    s = icosphere(2)
    for suffix in (".ply", ".off", ".stl"):
        path = tmp_path / f"s{suffix}"
        trimesh.Trimesh(s.positions, s.faces, process=False).export(path)
        assert peek_triangle_count(path) == s.n_triangles
        with pytest.raises(InputError, match="over the limit of 100"):
            load_mesh(path, max_triangles=100)
    # a header that lies about a huge size is refused without allocating it
    (tmp_path / "huge.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
                                        b"property float y\nproperty float z\nelement face 4000000000\n"
                                        b"property list uchar int vertex_indices\nend_header\n")
    with pytest.raises(InputError, match="declares 4000000000 faces"):
        load_mesh(tmp_path / "huge.ply")


def test_spatial_face_order_is_a_stable_permutation_on_degenerate_inputs():
    from pipeline.mesh.ordering import spatial_face_order

    p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert spatial_face_order(p, np.zeros((0, 3), np.int64)).tolist() == []
    assert spatial_face_order(p, np.array([[0, 1, 2]])).tolist() == [0]
    same = np.array([[0, 1, 2]] * 5)  # one centroid: the input order is kept
    assert spatial_face_order(p, same).tolist() == [0, 1, 2, 3, 4]
    far = p * 1e30 + 1e300  # extreme coordinates stay finite and ordered
    assert sorted(spatial_face_order(far, np.array([[0, 1, 2], [2, 1, 0]])).tolist()) == [0, 1]


def test_spatially_ordered_keeps_the_triangles_and_numbers_vertices_by_first_use():
    from pipeline.mesh import Mesh
    from pipeline.mesh.ordering import spatial_face_order, spatially_ordered

    rng = np.random.default_rng(4)
    p = rng.random((60, 3))
    f = np.array([rng.choice(50, 3, replace=False) for _ in range(80)])  # vertices 50..59 unused
    m = spatially_ordered(Mesh(p, f))
    order = spatial_face_order(p, f)
    assert np.array_equal(m.positions[m.faces], p[f[order]])  # the same corners, bit for bit
    flat = m.faces.ravel()
    _, first = np.unique(flat, return_index=True)
    assert np.array_equal(flat[np.sort(first)], np.arange(m.n_vertices))  # numbered by first use
    assert m.n_vertices == np.unique(f).size and m.faces.dtype == np.int64


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_weld_corners_matches_numpy_unique_rows(m, levels, seed):
    # few distinct values per channel, so corners repeat; -0.0 and 0.0 are different bits and stay apart
    from pipeline.mesh.weld import weld_corners

    rng = np.random.default_rng(seed)
    values = np.array([0.0, -0.0, 1.5, np.nan, 1e-300])[:levels + 1]
    a = rng.choice(values, size=(m, 3, 3))
    b = rng.choice(values, size=(m, 3, 2)).astype(np.float32)
    vertices, index = weld_corners(a, b)
    key = np.concatenate([a.reshape(-1, 3).view(np.uint64), b.reshape(-1, 2).astype(np.float64).view(np.uint64)], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    assert np.array_equal(vertices[0].view(np.uint64), a.reshape(-1, 3)[first].view(np.uint64))
    assert np.array_equal(vertices[1].view(np.uint32), b.reshape(-1, 2)[first].view(np.uint32))
    assert np.array_equal(index, inverse.reshape(m, 3).astype(np.uint32))


def test_back_to_back_pairs_are_flagged_both_and_nothing_else():
    from pipeline.mesh.hygiene import back_to_back_faces

    faces = np.array([
        [0, 1, 2], [2, 1, 0],  # a back-to-back pair (the second a reflection of the first)
        [3, 4, 5], [4, 5, 3],  # the same face twice in the same winding (a rotation): a duplicate, not a pair
        [6, 7, 8], [7, 6, 8], [8, 7, 6],  # three faces on one set: not a pair
        [0, 1, 3],  # a face of its own
        [9, 9, 10], [10, 9, 9],  # repeated vertices: never flagged
    ])
    assert back_to_back_faces(faces, 11).tolist() == [True, True] + [False] * 8


def test_collapse_leftover_fin_is_removed_whole_and_the_mesh_stays_closed():
    # a closed icosphere with a back-to-back pair on three of its vertices (a fin as Forstmann's
    # collapse leaves one): both faces go and the sphere is exactly as it was
    from pipeline.mesh import Mesh
    from pipeline.mesh.topology import is_watertight
    from pipeline.simplify.decimate import _finish

    s = icosphere(2)
    fin = np.array([[0, 1, 5], [5, 1, 0]])
    out = _finish(Mesh(s.positions, np.concatenate([s.faces[:7], fin, s.faces[7:]])))
    assert np.array_equal(out.faces, s.faces) and np.array_equal(out.positions, s.positions)
    assert is_watertight(out.positions, out.faces)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 300), st.integers(1, 2**30), st.integers(0, 2**32 - 1))
def test_stable_order_is_numpys_stable_argsort(k, top, seed):
    # few distinct codes for small tops: many ties, which must keep the order given
    from pipeline.compute.morton import stable_order

    codes = np.random.default_rng(seed).integers(0, top, size=k)
    assert np.array_equal(stable_order(codes), np.argsort(codes, kind="stable"))
