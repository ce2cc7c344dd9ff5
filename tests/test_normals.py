import numpy as np
from hypothesis import given, settings, strategies as st

from pipeline.mesh import Mesh
from pipeline.mesh.weld import weld_corners
from pipeline.surface.normals import NormalsOptions, corner_normals
from tests.shapes import cube, grid, icosphere


def test_cube_keeps_24_corner_normals():
    c = cube()
    cn = corner_normals(c, NormalsOptions(40.0))
    assert cn.hard_edges.shape[0] == 18 - 6  # 12 cube edges hard, 6 quad diagonals smooth
    (pos, nrm), index = weld_corners(c.positions[c.faces], cn.normals)
    assert pos.shape[0] == 24
    # every corner normal is an axis direction equal to its face normal
    assert np.allclose(np.abs(cn.normals).max(axis=2), 1.0)


def test_cube_fully_smooth_above_90_degrees():
    c = cube()
    cn = corner_normals(c, NormalsOptions(91.0))
    (pos, nrm), _ = weld_corners(c.positions[c.faces], cn.normals)
    assert pos.shape[0] == 8
    # corner normal points along the diagonal from the centre (angle weights make it exactly symmetric)
    d = c.positions[c.faces] - 0.5
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    assert np.allclose(cn.normals, d, atol=1e-12)


def test_sphere_is_smooth_and_radial():
    s = icosphere(3)
    cn = corner_normals(s, NormalsOptions(40.0))
    assert cn.hard_edges.shape[0] == 0
    radial = s.positions[s.faces] / np.linalg.norm(s.positions[s.faces], axis=2, keepdims=True)
    err = np.degrees(np.arccos(np.clip(np.einsum("ijk,ijk->ij", cn.normals, radial), -1, 1)))
    assert err.max() < 0.5


def test_angle_weighting_is_tessellation_independent():
    # a vertex at a cube corner: splitting one face into more triangles must not move the smooth normal
    c = cube()
    cn1 = corner_normals(c, NormalsOptions(179.0))
    p = np.vstack([c.positions, [[0.5, 0.5, 0.0]]])  # centre of the z=0 face
    faces = [f for f in c.faces.tolist() if not all(c.positions[v][2] == 0 for v in f)]
    z0 = [0, 2, 6, 4]  # z=0 quad, wound so normal is -Z
    for i in range(4):
        faces.append([8, z0[i], z0[(i + 1) % 4]])
    m2 = Mesh(p, np.array(faces))
    cn2 = corner_normals(m2, NormalsOptions(179.0))
    corner0 = lambda mesh, cn: cn.normals[mesh.faces == 0][0]
    assert np.allclose(corner0(c, cn1), corner0(m2, cn2), atol=1e-12)


def test_opposite_faces_cancel_without_nan():
    # two triangles on the same vertices with opposite winding: smooth averaging cancels to zero
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 2], [2, 1, 3], [0, 2, 1]])
    cn = corner_normals(Mesh(p, f), NormalsOptions(180.0))
    assert np.isfinite(cn.normals).all()
    assert np.allclose(np.linalg.norm(cn.normals, axis=2), 1.0)


def test_crease_threshold_on_bent_grid():
    g = grid(4)
    p = g.positions.copy()
    fold = p[:, 0] > 0.5 + 1e-9
    p[fold, 1] = (p[fold, 0] - 0.5) * np.tan(np.radians(30))  # fold by 30 degrees along x = 0.5
    m = Mesh(p, g.faces)
    assert corner_normals(m, NormalsOptions(20.0)).hard_edges.shape[0] == 4
    assert corner_normals(m, NormalsOptions(40.0)).hard_edges.shape[0] == 0


def test_large_offset_same_normals():
    s = icosphere(2)
    a = corner_normals(s).normals
    b = corner_normals(Mesh(s.positions + 1e5, s.faces)).normals
    assert np.abs(a - b).max() < 1e-9


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 180.0))
def test_random_meshes_give_unit_normals(seed, crease):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(12, 3))
    p[3] = p[2]  # coincident vertex gives a zero-area face
    f = rng.integers(0, 12, size=(20, 3))
    cn = corner_normals(Mesh(p, f), NormalsOptions(crease))
    assert np.isfinite(cn.normals).all()
    assert np.allclose(np.linalg.norm(cn.normals, axis=2), 1.0)
