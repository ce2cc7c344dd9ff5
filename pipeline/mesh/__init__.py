"""Meshes in: read any supported input file, clean it for every later stage, and its topology
and spatial orders.

- ``load``: read a file (fast binary readers, ``readers``, else trimesh), Y up, size limits;
- ``hygiene``: weld, drop degenerate and duplicate faces, report what remains open or non-manifold;
- ``topology``: edges with their valence, components, the watertight verdict;
- ``appearance``: vertex colours, UVs and textures kept per input vertex;
- ``ordering``: Morton face orders; ``weld``: welding per-corner attributes;
- ``kernels``: the compiled loops of the hygiene.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..compute.arrays import extent


@dataclass(frozen=True)
class Mesh:
    """An indexed triangle mesh.

    positions: (n, 3) float64, object units, Y up.
    faces: (m, 3) int64 indices into positions, counter-clockwise = front.
    appearance: the input file's colours, UVs and textures (mesh.appearance.Appearance, its
    corners row for row with faces), or None (not asked for, or the file has none).
    """

    positions: np.ndarray
    faces: np.ndarray
    appearance: object = None

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.positions.shape[0])

    def bbox_diagonal(self) -> float:
        if self.n_vertices == 0:
            return 0.0
        return float(np.linalg.norm(extent(self.positions)))
