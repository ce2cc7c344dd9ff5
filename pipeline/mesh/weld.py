"""Weld per-corner attributes into an indexed vertex buffer for the GPU.

Corners become one vertex only where every attribute (position, normal, uv,
tangent) is bit-identical, so splits appear exactly at creases, UV seams and
tangent-sign changes.
"""
from __future__ import annotations

import numpy as np


def weld_corners(*corner_attributes: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """(m,3,c_i) arrays -> (list of (v,c_i) vertex arrays, (m,3) uint32 index buffer)."""
    m = corner_attributes[0].shape[0]
    flat = [np.ascontiguousarray(a.reshape(m * 3, -1)) for a in corner_attributes]
    key = np.concatenate([f.astype(np.float64).view(np.uint64) for f in flat], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    vertices = [f[first] for f in flat]
    return vertices, inverse.reshape(m, 3).astype(np.uint32)
