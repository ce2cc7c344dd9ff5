"""Crease-aware per-corner normals.

Face normals are averaged with corner-angle weights (Thürmer & Wüthrich 1998,
"Computing vertex normals from polygonal facets"), but only within a smoothing
group: the corners around a vertex that are joined through smooth edges. An edge
whose dihedral angle exceeds the crease angle — or that is a boundary or
non-manifold edge — separates groups, so the normal is split there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import constants as C
from ..mesh import Mesh
from ..mesh.topology import edge_topology
from ..schema import ASSET


@dataclass(frozen=True)
class NormalsOptions:
    crease_angle_deg: float = ASSET["crease_angle"].default  # dihedral angle above which an edge is hard


@dataclass(frozen=True)
class CornerNormals:
    normals: np.ndarray  # (m,3,3) float64 unit normal of each triangle corner
    hard_edges: np.ndarray  # (h,2) int64 sorted vertex pairs of hard (crease or non-manifold) edges; boundaries excluded
    smooth_group: np.ndarray  # (m,3) int64 id of the smoothing group each corner belongs to
    face_region: np.ndarray  # (m,) int64 id of the region of faces joined through smooth edges


def face_normals_and_angles(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit face normals (m,3), validity (m,) and interior corner angles (m,3) in radians.

    Computed on re-centred float64 coordinates: a 1e5 offset would otherwise eat
    the digits the cross products need.
    """
    p = positions - positions.mean(axis=0)
    tri = p[faces]
    e01, e02 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    n = np.cross(e01, e02)
    length = np.linalg.norm(n, axis=1)
    valid = length > 0
    unit = np.zeros_like(n)
    unit[valid] = n[valid] / length[valid, None]
    angles = np.zeros(faces.shape, dtype=np.float64)
    for i in range(3):
        a = tri[:, (i + 1) % 3] - tri[:, i]
        b = tri[:, (i + 2) % 3] - tri[:, i]
        # atan2(|a x b|, a.b) stays accurate for needle triangles where acos(dot) does not.
        angles[:, i] = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))
    return unit, valid, angles


def smooth_edge_mask(faces: np.ndarray, face_n: np.ndarray, crease_angle_deg: float):
    """For each undirected edge: (topology, smooth?) — smooth iff manifold, consistently wound, dihedral <= crease."""
    topo = edge_topology(faces)
    # the two faces of each valence-2 edge
    order = np.argsort(topo.face_edges.reshape(-1), kind="stable")
    edge_of_slot = topo.face_edges.reshape(-1)[order]
    face_of_slot = order // 3
    starts = np.searchsorted(edge_of_slot, np.arange(topo.edges.shape[0]))
    two = topo.valence == 2
    f1 = np.full(topo.edges.shape[0], -1, dtype=np.int64)
    f2 = np.full(topo.edges.shape[0], -1, dtype=np.int64)
    f1[two] = face_of_slot[starts[two]]
    f2[two] = face_of_slot[starts[two] + 1]
    smooth = two & (topo.same_direction == 0)
    cos_limit = np.cos(np.radians(crease_angle_deg))
    idx = np.nonzero(smooth)[0]
    dots = np.einsum("ij,ij->i", face_n[f1[idx]], face_n[f2[idx]])
    smooth[idx] = dots >= cos_limit - 1e-12
    return topo, smooth, f1, f2


def corner_normals(mesh: Mesh, options: NormalsOptions = NormalsOptions()) -> CornerNormals:
    """Per-corner unit normals with hard edges split; never NaN.

    A group whose weighted normals cancel (opposite faces meeting) falls back to
    each corner's own face normal; a zero-area face takes its group's normal, and
    +Y if it has none.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = mesh.faces
    m = faces.shape[0]
    face_n, valid, angles = face_normals_and_angles(mesh.positions, faces)
    topo, smooth, f1, f2 = smooth_edge_mask(faces, face_n, options.crease_angle_deg)

    # Join corners across smooth edges: corner id = face * 3 + slot.
    e = np.nonzero(smooth)[0]
    a, b = topo.edges[e, 0], topo.edges[e, 1]
    rows, cols = [], []
    for vert in (a, b):
        slot1 = np.argmax(faces[f1[e]] == vert[:, None], axis=1)
        slot2 = np.argmax(faces[f2[e]] == vert[:, None], axis=1)
        rows.append(f1[e] * 3 + slot1)
        cols.append(f2[e] * 3 + slot2)
    rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    graph = coo_matrix((np.ones(rows.shape[0]), (rows, cols)), shape=(3 * m, 3 * m))
    _, group = connected_components(graph, directed=False)

    weighted = (face_n[:, None, :] * angles[:, :, None]).reshape(-1, 3)
    sums = np.zeros((group.max() + 1, 3))
    np.add.at(sums, group, weighted)
    n = sums[group]
    length_sq = np.einsum("ij,ij->i", n, n)
    own = np.repeat(face_n, 3, axis=0)
    cancelled = length_sq <= C.NORMAL_EPS_SQ
    n[cancelled] = own[cancelled]
    length = np.linalg.norm(n, axis=1)
    still_zero = length == 0
    n[still_zero] = (0.0, 1.0, 0.0)
    length[still_zero] = 1.0
    n /= length[:, None]
    hard = topo.edges[~smooth & (topo.valence >= 2)]  # boundaries are open, not hard
    face_graph = coo_matrix((np.ones(e.shape[0]), (f1[e], f2[e])), shape=(m, m))
    _, region = connected_components(face_graph, directed=False)
    return CornerNormals(n.reshape(m, 3, 3), hard, group.reshape(m, 3), region.astype(np.int64))
