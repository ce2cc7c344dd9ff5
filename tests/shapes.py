"""Tiny hand-built meshes with known answers, shared by the tests."""
from __future__ import annotations

import numpy as np

from pipeline.mesh import Mesh


def cube(size: float = 1.0, offset=(0.0, 0.0, 0.0)) -> Mesh:
    """Unit cube, 8 vertices, 12 outward-facing triangles."""
    p = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=np.float64) * size
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = []
    for a, b, c, d in quads:
        faces += [(a, b, c), (a, c, d)]
    return Mesh(p + np.asarray(offset), np.array(faces, dtype=np.int64))


def icosphere(subdivisions: int = 3, radius: float = 1.0) -> Mesh:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Mesh(np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64))


def grid(n: int = 8, size: float = 1.0) -> Mesh:
    """Open n x n quad grid in the XZ plane facing +Y."""
    xs = np.linspace(0, size, n + 1)
    X, Z = np.meshgrid(xs, xs, indexing="ij")
    p = np.stack([X.ravel(), np.zeros(X.size), Z.ravel()], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    return Mesh(p, faces.astype(np.int64))


def write_obj(path, mesh: Mesh) -> None:
    with open(path, "w") as f:
        for v in mesh.positions:
            f.write(f"v {v[0]:.17g} {v[1]:.17g} {v[2]:.17g}\n")
        for t in mesh.faces + 1:
            f.write(f"f {t[0]} {t[1]} {t[2]}\n")
