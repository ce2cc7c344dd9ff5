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
    faces = mesh.faces
    m = faces.shape[0]
    face_n, valid, angles = face_normals_and_angles(mesh.positions, faces)
    topo, smooth, f1, f2 = smooth_edge_mask(faces, face_n, options.crease_angle_deg)
    group, region = _join_corners(faces, topo.edges, smooth, f1, f2)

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
    return CornerNormals(n.reshape(m, 3, 3), hard, group.reshape(m, 3), region)


def authored_corner_normals(mesh: Mesh, given: np.ndarray, options: NormalsOptions = NormalsOptions()) -> CornerNormals:
    """The corner normals a file gives (``given`` (m,3,3), a hand-made lo-poly's authored shading),
    kept as they are: an interior edge is smooth where both its faces give both its ends the same
    normal (cosine above constants.AUTHORED_NORMAL_COSINE) and hard where they differ, as the
    artist split them. A corner without a usable normal (zero, not finite) takes corner_normals'
    normal for it (crease angle from ``options``)."""
    faces = mesh.faces
    m = faces.shape[0]
    n = np.asarray(given, dtype=np.float64).reshape(m * 3, 3).copy()
    length = np.linalg.norm(n, axis=1)
    usable = np.isfinite(length) & (length > 0.5)
    if not usable.all():
        n[~usable] = corner_normals(mesh, options).normals.reshape(-1, 3)[~usable]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    face_n, _, _ = face_normals_and_angles(mesh.positions, faces)
    topo, smooth, f1, f2 = smooth_edge_mask(faces, face_n, 180.0)  # manifold, consistently wound
    idx = np.nonzero(smooth)[0]
    for c1, c2 in _edge_corners(faces, topo.edges, f1, f2, idx):
        smooth[idx] &= np.einsum("ij,ij->i", n[c1], n[c2]) > C.AUTHORED_NORMAL_COSINE
    group, region = _join_corners(faces, topo.edges, smooth, f1, f2)
    hard = topo.edges[~smooth & (topo.valence >= 2)]
    return CornerNormals(n.reshape(m, 3, 3), hard, group.reshape(m, 3), region)


def _join_corners(faces: np.ndarray, edges: np.ndarray, smooth: np.ndarray, f1: np.ndarray,
                  f2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(smoothing group (3m,) of each corner, region (m,) of each face): corners joined across the
    ``smooth`` edges (``edges`` (e,2) their vertices, f1/f2 their two faces; corner id = face * 3 +
    slot), faces joined through them."""
    from ..mesh.topology import connected_labels

    m = faces.shape[0]
    e = np.nonzero(smooth)[0]
    pairs = _edge_corners(faces, edges, f1, f2, e)
    rows, cols = np.concatenate([c1 for c1, _ in pairs]), np.concatenate([c2 for _, c2 in pairs])
    _, group = connected_labels(3 * m, rows, cols)
    _, region = connected_labels(m, f1[e], f2[e])
    return group, region


def _edge_corners(faces: np.ndarray, edges: np.ndarray, f1: np.ndarray, f2: np.ndarray,
                  e: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each end (0, 1) of the edges ``e`` (rows of ``edges``, f1/f2 their two faces): the corner
    ids (face * 3 + slot) of that end's vertex in f1 and in f2."""
    out = []
    for end in (0, 1):
        vert = edges[e, end][:, None]
        out.append((f1[e] * 3 + np.argmax(faces[f1[e]] == vert, axis=1),
                    f2[e] * 3 + np.argmax(faces[f2[e]] == vert, axis=1)))
    return out
