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
