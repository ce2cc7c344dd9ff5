"""Spatial face orders: faces along a Morton curve of their centroids, vertices renumbered in
face order, so that neighbouring triangles are close in memory."""
from __future__ import annotations

import numpy as np

from ..compute.morton import morton_order
from . import Mesh


def spatial_face_order(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Permutation of the faces along a Morton (Z-order) curve of their centroids on a 1024³ grid
    of the bbox (stable: ties keep the input order). The bake gathers hi-poly normals by hit
    triangle id texel after texel: neighbouring texels hit neighbouring triangles, which are then
    close in memory too. The order changes which triangle holds a face, not the surface."""
    f = np.asarray(faces, np.int64)
    if f.shape[0] < 2:
        return np.arange(f.shape[0])
    return morton_order(np.asarray(positions, np.float64)[f].mean(axis=1))


def morton_face_keys(positions: np.ndarray, faces: np.ndarray, threads: int = 1,
                     min_split: int = 1) -> tuple[np.ndarray, int]:
    """(keys, shift): per face t, ``code << shift | t`` with code spatial_face_order's Morton code
    (the centroid (p0 + p1 + p2) / 3 on a 1024³ grid of the centroids' bbox; the same float64
    operations), compiled; faces split over ``threads`` threads from ``min_split`` faces. The keys
    are unique, so any sort of them gives the stable order of the codes (``keys & (2**shift - 1)``
    after sorting: spatial_face_order). Faces: (m, 3) integer, m >= 1, 30 + shift <= 62."""
    from ..compute import kernels
    from ..compute.parallel import even_bounds, run_ranges

    pos = np.ascontiguousarray(positions, dtype=np.float64)
    fac = np.ascontiguousarray(faces)
    m = fac.shape[0]
    shift = max(1, int(m - 1).bit_length())
    if m < 1 or 30 + shift > 62:
        raise ValueError(f"morton_face_keys: {m} faces")
    parts = even_bounds(m, max(1, int(threads)) if m >= min_split else 1)
    c = np.empty((m, 3))
    boxes = np.empty((len(parts) - 1, 6))
    run_ranges(lambda a, b: kernels.face_centroids(pos, fac, a, b, c, boxes[np.searchsorted(parts, a)]), parts)
    lo, hi = boxes[:, :3].min(axis=0), boxes[:, 3:].max(axis=0)
    span = float((hi - lo).max())
    keys = np.empty(m, np.int64)
    run_ranges(lambda a, b: kernels.morton_face_keys(c, lo, span, shift, a, b, keys), parts)
    return keys, shift


def spatially_ordered(mesh: Mesh) -> Mesh:
    """The same surface with its faces in spatial_face_order and its vertices renumbered in the
    order those faces first use them (vertices no face uses are left out): the bake's hi-poly.

    With the vertices in face order too, the passes that read a run of triangles' corners read
    nearby memory (the ray misses' closest points, their candidate pass, vertex compaction); the
    queries give the same triangles and barycentrics as on the unordered mesh."""
    from ..compute.kernels import compact_vertices

    faces = np.ascontiguousarray(mesh.faces[spatial_face_order(mesh.positions, mesh.faces)], dtype=np.int64)
    positions, faces = compact_vertices(np.ascontiguousarray(mesh.positions, dtype=np.float64), faces)
    return Mesh(positions, faces)
