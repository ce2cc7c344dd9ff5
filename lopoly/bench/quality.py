"""One decimation-error metric for every lo-poly the benchmarks compare, whoever made it.

Symmetric Hausdorff distance measured by pymeshlab (``get_hausdorff_distance``), independent of
the pipeline's own metric (pipeline/decimate.hausdorff draws its own sample points): pymeshlab
samples ``samples`` points on the faces of each mesh in turn (its generator cannot be seeded, so
repeated calls differ in the last digits) and measures their distance to the other mesh.  Max =
the larger of the two directions' maxima, mean = the average of the two directions' means, both
as fractions of the hi-poly's bounding-box diagonal.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

SAMPLES = 300_000


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(positions (n,3) float64, faces (m,3) int32) of a triangle-mesh file, as pymeshlab reads it."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int32)


def bbox_diagonal(positions: np.ndarray) -> float:
    return float(np.linalg.norm(positions.max(axis=0) - positions.min(axis=0)))


def symmetric_hausdorff(hi: tuple, lo: tuple, samples: int = SAMPLES) -> dict:
    """{"max", "mean"} of the symmetric Hausdorff distance between two (positions, faces) meshes,
    as fractions of ``hi``'s bbox diagonal (see the module docstring)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    for v, f in (hi, lo):
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(v, dtype=np.float64),
                                   face_matrix=np.ascontiguousarray(f, dtype=np.int32)))
    runs = [ms.get_hausdorff_distance(sampledmesh=a, targetmesh=b, samplevert=False, sampleedge=False,
                                      sampleface=True, samplenum=int(samples),
                                      maxdist=pymeshlab.PercentageValue(100.0))
            for a, b in ((0, 1), (1, 0))]
    diagonal = bbox_diagonal(hi[0])
    return {"max": max(r["max"] for r in runs) / diagonal, "mean": 0.5 * sum(r["mean"] for r in runs) / diagonal}


def usd_lo_poly(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(world positions (n,3) float64, faces (m,3) int64) of the one triangle Mesh prim of a USD file
    (transforms composed, triangles only; a polygon with more corners is fanned)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    if len(meshes) != 1:
        raise ValueError(f"{path}: expected one Mesh prim, found {len(meshes)}")
    mesh = UsdGeom.Mesh(meshes[0])
    points = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
    xf = np.asarray(UsdGeom.XformCache().GetLocalToWorldTransform(meshes[0]), dtype=np.float64)
    world = points @ xf[:3, :3] + xf[3, :3]  # USD matrices act on row vectors
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), dtype=np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64)
    if np.all(counts == 3):
        return world, indices.reshape(-1, 3)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    faces = [indices[[s, s + k, s + k + 1]] for s, c in zip(starts, counts) for k in range(1, c - 1)]
    return world, np.asarray(faces, dtype=np.int64).reshape(-1, 3)
