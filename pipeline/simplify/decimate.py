"""Decimation: Forstmann's quadric simplifier, checked by its measured error, else a quadric
edge collapse (after a meshoptimizer pass for large inputs).

Inputs of at most constants.FORSTMANN_MAX_FACES faces are first simplified by fast-simplification
(Sven Forstmann's quadric simplifier: Garland-Heckbert error with optimal placement, in passes of
a growing error threshold; large inputs in slabs first, forstmann_slabs), and that lo-poly is
measured against the hi-poly at once; it is kept
unless the measure shows error concentrated in a few places or flipped faces (constants say
when), in which case the quadric collapse below runs too and the better result is kept. Each
result has its vertices refitted to the hi-poly's own planes first (refit.py), which undoes
most of the placement error a cascade of passes accumulates.

The collapse is Garland & Heckbert 1997 ("Surface Simplification Using Quadric Error
Metrics") as implemented by MeshLab (vcglib) and called through pymeshlab, run on a copy
normalised to a fixed bbox diagonal (constants.QUADRIC_DIAGONAL says why; Forstmann's
thresholds are absolute, so it runs on the same copy). Inputs larger than
max(CASCADE_RATIO x the budget, CASCADE_MIN_FACES) first go through meshoptimizer's simplifier
(Kapoulkine, meshoptimizer; the same quadric error with vertices kept in place, linear time)
down to that size: the usual cascade, so the slow collapse with optimal placement only sees a
few times the budget.

Quality is measured, not assumed: the symmetric Hausdorff distance between hi and lo
(exact closest points through Embree from area-weighted samples of each surface, max and
mean as fractions of the hi-poly bbox diagonal) and the number of lo faces whose normal
points against the hi-poly surface at its closest point.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, replace

import numpy as np

from .. import constants as C
from ..compute.arrays import bounds, used_rows
from ..errors import GeometryError
from ..mesh import Mesh
from ..mesh.hygiene import back_to_back_faces, drop_bad_faces, drop_unreferenced
from ..mesh.topology import double_areas, edge_topology, is_watertight
from ..schema import ASSET


# Max-error search: a measured error below this fraction of the bound is treated as exact (zero).
NOISE_FLOOR = 1e-3


@dataclass(frozen=True)
class DecimateOptions:
    target_triangles: int | None = None  # absolute face budget
    target_ratio: float | None = None  # budget as fraction of input faces
    max_error: float | None = None  # search the budget so Hausdorff max <= this fraction of the diagonal
    keep_watertight: bool = True  # preserve topology so a closed input stays closed
    hausdorff_samples: int = C.HAUSDORFF_SAMPLES  # sample points per direction
    cascade_ratio: float = C.CASCADE_RATIO  # meshoptimizer first, down to this x the budget (0: collapse only)
    forstmann_max_faces: int = C.FORSTMANN_MAX_FACES  # Forstmann's simplifier first up to this input size (0: never)
    workers: int = 1  # processes Forstmann's slabs may run in at once, the refit's and the measure's threads (the time only, never the result)
    refit: bool = True  # refit every decimated lo-poly's vertices to the hi-poly (simplify/refit.py)


@dataclass(frozen=True)
class DecimationReport:
    input_triangles: int
    output_triangles: int
    hausdorff_max: float  # fraction of the hi-poly bbox diagonal, symmetric
    hausdorff_mean: float  # fraction of the diagonal, mean of both directions
    flipped_faces: int  # lo faces facing away (constants.FLIPPED_COSINE) from the hi-poly at their centroid's closest point
    watertight_in: bool
    watertight_out: bool
    trials: int  # decimations run (more than 1 in max-error mode)

    def as_dict(self) -> dict:
        return dict(self.__dict__)

    def warnings(self) -> list[str]:
        """What in this report shows a broken lo-poly (constants.WARN_*); empty when it looks sound."""
        out = []
        if self.flipped_faces > C.WARN_FLIPPED_FRACTION * max(self.output_triangles, 1):
            out.append(f"{self.flipped_faces} of {self.output_triangles} lo-poly faces face away from the hi-poly "
                       f"(over {C.WARN_FLIPPED_FRACTION:.0%})")
        if self.hausdorff_max > C.WARN_HAUSDORFF_MAX:
            out.append(f"Hausdorff max {self.hausdorff_max:.2%} of the diagonal (over {C.WARN_HAUSDORFF_MAX:.0%})")
        return out


def quadric_collapse(mesh: Mesh, target_faces: int, keep_topology: bool = True, in_place: bool = False) -> Mesh:
    """One pymeshlab quadric edge collapse to ``target_faces`` faces.

    in_place: no optimal placement and no planar term: each collapse keeps an existing vertex
    position. On CAD flats and creases the quadric is singular, and its minimiser (exact in the
    quadric) can slide a vertex along the plane or crease past its neighbours, which moves the
    surface; kept in place, a collapse inside a flat moves nothing. On curved surfaces optimal
    placement is the better of the two, so simplify() measures both where the input is flat.

    The input must be clean (no zero-area faces: MeshLab's collapse can crash on them). The
    collapse runs on a copy centred on its bbox centre, scaled to a bbox diagonal of exactly
    constants.QUADRIC_DIAGONAL and snapped to a grid of constants.QUADRIC_GRID, so the same
    shape in other units or at another position gives the same collapse (see the constants);
    the output is mapped back to the input's frame.
    """
    import pymeshlab

    centre, normalised, scale = _normalised(mesh)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(normalised, dtype=np.float64),
                               face_matrix=np.ascontiguousarray(mesh.faces, dtype=np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(target_faces),
        # penalise slivers: they break UV charts and tangent frames later; in place, the collapses
        # follow their error alone (MeshLab divides the error by the worst triangle quality up to this
        # threshold, and counts errors below its epsilon as zero, so at 0.3 a nearly exact collapse
        # into a poor triangle waited behind inexact ones)
        qualitythr=1e-3 if in_place else 0.3,
        preserveboundary=True,
        boundaryweight=1.0,
        preservenormal=True,  # refuse collapses that flip a face
        preservetopology=keep_topology,
        optimalplacement=not in_place,
        planarquadric=not in_place,  # keeps flat regions from collapsing into slivers
        planarweight=0.001,  # pymeshlab keeps a value left out from its previous call: always pass both
        qualityweight=False,
        autoclean=True,
    )
    out = ms.current_mesh()
    return Mesh(np.asarray(out.vertex_matrix(), dtype=np.float64) / scale + centre,
                np.asarray(out.face_matrix(), dtype=np.int64))


def _normalised(mesh: Mesh, target_diagonal: float = C.QUADRIC_DIAGONAL) -> tuple[np.ndarray, np.ndarray, float]:
    """(centre, positions centred, scaled to a bbox diagonal of ``target_diagonal`` and snapped to
    QUADRIC_GRID, scale): the copy the quadric simplifiers run on, the same whatever the units."""
    lo, hi = bounds(mesh.positions)
    centre = 0.5 * (lo + hi)
    diagonal = float(np.linalg.norm(hi - lo))
    scale = target_diagonal / diagonal if diagonal > 0 and math.isfinite(diagonal) else 1.0
    return centre, np.round((mesh.positions - centre) * (scale / C.QUADRIC_GRID)) * C.QUADRIC_GRID, scale


def forstmann_collapse(mesh: Mesh, target_faces: int, workers: int = 1,
                       diagonals: tuple[float, ...] = C.FORSTMANN_DIAGONALS) -> Mesh:
    """fast-simplification (Forstmann's quadric simplifier) to about ``target_faces`` faces, on a
    normalised copy (_normalised: its error thresholds are absolute) of the first of
    ``diagonals`` that gives at most ``target_faces`` faces (else the last), mapped back to the
    input's frame. No promise on flips or topology: simplify() checks.

    Inputs above constants.FORSTMANN_SLAB_MIN_FACES are first brought to an intermediate in
    slabs (forstmann_slabs, up to ``workers`` child processes at once); ``workers`` changes
    only the time, never the result. Open rims stay where they are (preserve_border), as in
    the quadric collapse.
    """
    source = mesh
    intermediate = max(C.FORSTMANN_SLAB_INTERMEDIATE, C.CASCADE_RATIO * int(target_faces))
    if mesh.n_triangles > C.FORSTMANN_SLAB_MIN_FACES and 2 * intermediate < mesh.n_triangles:
        source = forstmann_slabs(mesh, intermediate, workers, diagonals[0])
    faces_in = np.ascontiguousarray(source.faces, dtype=np.int32)
    for diagonal in diagonals:
        centre, normalised, scale = _normalised(source, diagonal)
        points, faces = _forstmann((normalised, faces_in, int(target_faces)))
        if faces.shape[0] <= target_faces:
            break
    return Mesh(points / scale + centre, faces)


def _forstmann(task: tuple[np.ndarray, np.ndarray, int]) -> tuple[np.ndarray, np.ndarray]:
    """One fast_simplification.simplify call: (points (n,3) float64, faces (m,3) int64)."""
    import fast_simplification

    positions, faces, target = task
    points, kept = fast_simplification.simplify(np.ascontiguousarray(positions), np.ascontiguousarray(faces, dtype=np.int32),
                                                target_count=int(target), agg=C.FORSTMANN_AGGRESSIVENESS,
                                                preserve_border=True)
    return np.asarray(points, dtype=np.float64), np.asarray(kept, dtype=np.int64).reshape(-1, 3)


def forstmann_slabs(mesh: Mesh, target_faces: int, workers: int = 1,
                    diagonal: float = C.FORSTMANN_DIAGONALS[0]) -> Mesh:
    """Forstmann's simplifier on ceil(faces / constants.FORSTMANN_SLAB_FACES) slabs of ``mesh``
    (at least two; slab_parts), each to its share of ``target_faces``, with every cut locked:
    the slabs keep their cut vertices exactly, and are welded back into one mesh there.

    Runs on a copy normalised to ``diagonal`` (one for all slabs, so the cut vertices agree to
    the bit), in up to ``workers`` child processes at once (the simplifier holds the GIL); the
    result does not depend on ``workers``.
    """
    centre, normalised, scale = _normalised(mesh, diagonal)
    parts = slab_parts(mesh, max(2, -(-mesh.n_triangles // C.FORSTMANN_SLAB_FACES)))
    tasks = []
    for part in parts:
        faces = mesh.faces[part]
        used = used_rows(mesh.n_vertices, faces)
        local = np.cumsum(used, dtype=np.int64) - 1  # input vertex -> its index among the slab's
        share = max(1, round(target_faces * part.shape[0] / mesh.n_triangles))
        tasks.append((normalised[used], local[faces].astype(np.int32), share))
    from ..compute import stage_progress
    from ..compute.parallel import map_in_processes

    # the slabs are most of the decimation's time: each one done is a share of the stage's progress
    results = map_in_processes(_forstmann, tasks, workers, lambda done: stage_progress.report(done, len(tasks) + 1))
    offsets = np.cumsum([0] + [points.shape[0] for points, _ in results])
    points = np.concatenate([points for points, _ in results])
    faces = np.concatenate([faces + offset for (_, faces), offset in zip(results, offsets)])
    welded, inverse = np.unique(points, axis=0, return_inverse=True)
    return _finish(Mesh(welded / scale + centre, inverse.reshape(-1)[faces]))


def coplanar_edge_fraction(mesh: Mesh, sample_faces: int | None = None) -> float:
    """Fraction of the interior edges (exactly two faces) whose two faces' unit normals agree to
    within constants.COPLANAR_COSINE_GAP (cosine above 1 - gap); 0 for a mesh without one.

    Meshes of more than ``sample_faces`` faces (None: as many as keep constants.COPLANAR_SAMPLE_PAIRS
    edges; 0: every face) are measured on a fixed-seed random subset of their faces, each kept with
    probability p = sample_faces / faces: an edge counts when both its faces are kept (probability
    p^2 whether coplanar or not), so the estimate is unbiased.
    """
    faces = mesh.faces
    if sample_faces is None:
        sample_faces = int(math.sqrt(C.COPLANAR_SAMPLE_PAIRS * faces.shape[0] / 1.5))
    if faces.shape[0] > sample_faces > 0:
        keep = np.random.default_rng(0).random(faces.shape[0]) < sample_faces / faces.shape[0]
        faces = faces[keep]
    if faces.shape[0] == 0:
        return 0.0
    topo = edge_topology(faces)
    incidence = topo.face_edges.reshape(-1)
    order = np.argsort(incidence, kind="stable")
    edge, face = incidence[order], order // 3
    pair = (edge[1:] == edge[:-1]) & (topo.valence[edge[:-1]] == 2)
    if not pair.any():
        return 0.0
    n, _ = face_normals(Mesh(mesh.positions, faces))
    cos = np.einsum("ij,ij->i", n[face[:-1][pair]], n[face[1:][pair]])
    return float(np.mean(cos > 1.0 - C.COPLANAR_COSINE_GAP))


def fast_simplify(mesh: Mesh, target_faces: int) -> Mesh:
    """meshoptimizer's simplifier (almeshopt.simplify) to about ``target_faces`` faces.

    Vertices stay where they are (a subset of the input's, float64 kept); the collapse order is
    decided in float32 on a copy centred and scaled to a unit diagonal, so it does not depend on
    units. No error bound: it stops at the face count (or where no collapse is left). Faces left
    with zero area are dropped, so the result is fit for quadric_collapse.

    Inputs of at least constants.FAST_SPLIT_MIN_FACES are cut into constants.FAST_SPLIT_PARTS
    slabs along the bbox's longest axis, each simplified with its cut locked (concurrently on the
    process's thread pool: meshoptimizer releases the GIL), so the slabs still share the vertices
    along every cut and their union is one mesh; the cuts keep the input's density there. The
    number of slabs is fixed, so the result does not depend on the machine's core count.
    """
    import almeshopt

    lo, hi = bounds(mesh.positions)
    diagonal = float(np.linalg.norm(hi - lo))
    scale = 1.0 / diagonal if diagonal > 0 and math.isfinite(diagonal) else 1.0
    vertices = np.ascontiguousarray((mesh.positions - 0.5 * (lo + hi)) * scale, dtype=np.float32)
    parts = slab_parts(mesh, C.FAST_SPLIT_PARTS) if mesh.n_triangles >= C.FAST_SPLIT_MIN_FACES else None
    if parts is None:
        indices = np.ascontiguousarray(mesh.faces, dtype=np.uint32).reshape(-1)
        kept, _ = almeshopt.simplify(indices, vertices, int(target_faces) * 3, target_error=1.0)
        faces = np.asarray(kept, dtype=np.int64).reshape(-1, 3)
    else:
        from ..compute.parallel import run_ranges

        out: list = [None] * len(parts)
        options = almeshopt.SIMPLIFY_LOCK_BORDER | almeshopt.SIMPLIFY_SPARSE

        def work(a: int, b: int) -> None:
            for i in range(a, b):
                part = np.ascontiguousarray(mesh.faces[parts[i]], dtype=np.uint32).reshape(-1)
                share = max(1, round(target_faces * parts[i].shape[0] / mesh.n_triangles))
                out[i] = almeshopt.simplify(part, vertices, share * 3, target_error=1.0, options=options)[0]

        run_ranges(work, np.arange(len(parts) + 1))
        faces = np.concatenate([np.asarray(k, dtype=np.int64).reshape(-1, 3) for k in out])
    faces, _, _ = drop_bad_faces(mesh.positions, faces, (C.ZERO_AREA_REL * diagonal) ** 2)
    positions, faces, _ = drop_unreferenced(mesh.positions, faces)
    return Mesh(positions, faces)


def slab_parts(mesh: Mesh, parts: int) -> list[np.ndarray]:
    """Face indices of ``parts`` slabs of (nearly) equal face count along the bbox's longest axis
    (by face centroid), each in input order."""
    lo, hi = bounds(mesh.positions)
    extent = hi - lo
    axis = int(np.argmax(extent))
    key = mesh.positions[:, axis][mesh.faces].sum(axis=1)
    m = key.shape[0]
    cuts = np.array([(i + 1) * (m // parts) + min(i + 1, m % parts) for i in range(parts - 1)], np.int64)
    if cuts.shape[0] == 0:
        return [np.arange(key.shape[0])]
    order = np.argpartition(key, cuts)  # ranks split at cuts, in linear time (no full sort)
    return [np.sort(chunk) for chunk in np.split(order, cuts)]


def close_manifold(mesh: Mesh) -> Mesh:
    """Make a mesh that should be closed closed again, with MeshLab's repair filters: remove the
    faces on non-manifold edges and vertices, fill the small holes left (at most 30 edges) and
    orient the faces coherently.

    meshoptimizer's collapses do not test the link condition, so a few of them leave a
    non-manifold edge in an intermediate that must stay watertight; this touches only those.
    """
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(mesh.positions, dtype=np.float64),
                               face_matrix=np.ascontiguousarray(mesh.faces, dtype=np.int32)))
    ms.meshing_repair_non_manifold_edges(method="Remove Faces")
    ms.meshing_repair_non_manifold_vertices()
    ms.meshing_close_holes(maxholesize=30, selfintersection=False)
    ms.meshing_re_orient_faces_coherently()  # a filled hole can come out wound against its rim
    out = ms.current_mesh()
    mended = _finish(Mesh(np.asarray(out.vertex_matrix(), dtype=np.float64), np.asarray(out.face_matrix(), dtype=np.int64)))
    if signed_volume(mended) * signed_volume(mesh) < 0:  # the re-orientation chose the inside
        mended = Mesh(mended.positions, mended.faces[:, ::-1].copy())
    return mended


def signed_volume(mesh: Mesh) -> float:
    """Signed enclosed volume (positive for outward-facing faces of a closed mesh), about the bbox centre."""
    p = mesh.positions - 0.5 * np.add(*bounds(mesh.positions))
    t = p[mesh.faces]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def surface_samples(mesh: Mesh, samples: int, seed: int = 0) -> np.ndarray:
    """(k,3) points on ``mesh``: its vertices (an even stride of them beyond ``samples``) plus
    ``samples`` area-weighted uniform points on its faces, from a fixed seed."""
    from ..compute import kernels

    pos, fac = _kernel_arrays(mesh.positions, mesh.faces)
    stride = max(1, -(-mesh.n_vertices // max(int(samples), 1)))
    cdf = np.cumsum(double_areas(pos, fac))
    rng = np.random.default_rng(seed)
    face = _sorted_search(cdf, rng.random(int(samples)) * cdf[-1])
    r1, r2 = np.sqrt(rng.random(int(samples))), rng.random(int(samples))
    corners = mesh.positions[::stride]
    out = np.empty((corners.shape[0] + face.shape[0], 3))
    out[:corners.shape[0]] = corners
    kernels.triangle_points(pos, fac, face, r1, r2, out[corners.shape[0]:])
    return out


def _sorted_search(cdf: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """min(searchsorted(cdf, keys, side="right"), len(cdf) - 1) for each key, searched for the keys
    in ascending order and put back in the keys' order: the same indices, found faster than for
    the keys as drawn (the measurement is in this function's commit)."""
    order = np.argsort(keys)
    face = np.empty(keys.shape[0], np.int64)
    face[order] = np.searchsorted(cdf, keys[order], side="right")
    return np.minimum(face, len(cdf) - 1, out=face)


def _kernel_arrays(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(positions float64, faces uint32), C-contiguous, as the sampling kernels take them: one
    compiled signature each, whether the faces are the hi-poly scene's (uint32, used as they are)
    or a lo-poly's (int64, copied); int64 is kept for a mesh of 2^32 vertices or more."""
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    return pos, np.ascontiguousarray(faces, dtype=np.uint32 if pos.shape[0] <= np.iinfo(np.uint32).max else np.int64)


def _scene(mesh: Mesh, threads: int = 1):
    """A closest-point scene of ``mesh`` in this process, its queries on ``threads`` threads (no
    worker processes; each point's answer is the same on any number of threads)."""
    from ..compute.queries import HiPolyScene

    return HiPolyScene(mesh.positions, mesh.faces, threads=max(1, int(threads)), processes=1)


def _threads_of(scene) -> int:
    """The threads a HiPolyScene's caller gave it: what a scene built beside it may use too."""
    return int(getattr(scene, "threads", 1) or 1)


def closest_hits(scene_or_mesh, points: np.ndarray, threads: int = 1):
    """queries.ClosestHits of points on a HiPolyScene, or on a Mesh (a scene built for the call,
    queried on ``threads`` threads)."""
    if isinstance(scene_or_mesh, Mesh):
        with _scene(scene_or_mesh, threads) as scene:
            return scene.closest(points)
    return scene_or_mesh.closest(points)


def hausdorff(hi: Mesh, lo: Mesh, samples: int = C.HAUSDORFF_SAMPLES, hi_scene=None) -> tuple[float, float]:
    """Symmetric Hausdorff (max, mean) as fractions of hi's bbox diagonal, sampled both ways.

    Each direction measures the exact distance (Embree closest point, re-evaluated in float64)
    from surface_samples of one mesh (fixed seed: the same call gives the same figures) to the
    other surface. max: the larger of the two directions' maxima; mean: the mean of their means.
    hi_scene: a queries.HiPolyScene of ``hi`` to reuse (built here, on one thread, when None); the
    lo-poly's scene queries on as many threads as it.
    """
    d_lo_hi = closest_hits(hi if hi_scene is None else hi_scene, surface_samples(lo, samples)).distance
    return _symmetric(hi, lo, samples, d_lo_hi, _threads_of(hi_scene))


def _symmetric(hi: Mesh, lo: Mesh, samples: int, d_lo_hi: np.ndarray, threads: int = 1) -> tuple[float, float]:
    """hausdorff() from the lo -> hi distances already measured: adds the hi -> lo direction (the
    lo-poly's scene queried on ``threads`` threads)."""
    d_hi_lo = closest_hits(lo, surface_samples(hi, samples), threads).distance
    diagonal = hi.bbox_diagonal()
    return (max(float(d_hi_lo.max()), float(d_lo_hi.max())) / diagonal,
            0.5 * (float(d_hi_lo.mean()) + float(d_lo_hi.mean())) / diagonal)


def face_normals(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals (m,3) and a validity mask (zero-area faces get (0,0,0), False)."""
    p = mesh.positions - mesh.positions.mean(axis=0)
    tri = p[mesh.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1)
    valid = length > 0
    n[valid] /= length[valid, None]
    n[~valid] = 0.0
    return n, valid


def count_flipped(hi: Mesh, lo: Mesh, hi_scene=None) -> int:
    """Lo faces whose normal points away from the normal of the hi face holding the closest
    hi-poly point to the lo face's centroid (cosine below constants.FLIPPED_COSINE; zero-area lo
    faces are not counted).

    hi_scene: a queries.HiPolyScene of ``hi`` to reuse (built here when None).
    """
    return _flipped(hi, lo, closest_hits(hi if hi_scene is None else hi_scene, lo.positions[lo.faces].mean(axis=1)))


def _flipped(hi: Mesh, lo: Mesh, hits) -> int:
    """count_flipped() from the closest hi-poly points of the lo centroids (queries.ClosestHits)."""
    return int(_flipped_faces(hi, lo, hits).sum())


def _flipped_faces(hi: Mesh, lo: Mesh, hits) -> np.ndarray:
    """(m,) bool: the lo faces count_flipped() counts, from the closest hi-poly points of the lo centroids."""
    hi_n = _unit_normals(hi.positions[hi.faces[np.maximum(hits.triangle, 0)]])
    lo_n, valid = face_normals(lo)
    return (np.einsum("ij,ij->i", hi_n, lo_n) < C.FLIPPED_COSINE) & valid & hits.valid


def _unit_normals(tri: np.ndarray) -> np.ndarray:
    """Unit normals of (k,3,3) triangles, each re-centred on its first corner (zero for zero area)."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1)
    return np.divide(n, length[:, None], out=np.zeros_like(n), where=length[:, None] > 0)


def budget(n_input: int, options: DecimateOptions) -> int:
    if options.target_triangles is not None:
        return max(4, min(n_input, options.target_triangles))
    if options.target_ratio is not None:
        return max(4, min(n_input, round(n_input * options.target_ratio)))
    return max(4, min(n_input, ASSET["target_triangles"].default))


def _finish(mesh: Mesh) -> Mesh:
    """Drop what a collapse can leave behind: unreferenced vertices, zero-area and duplicated
    faces, and both faces of a back-to-back pair (hygiene.back_to_back_faces: the load has already
    kept one face of any such pair of the input, so in a collapse's output it is the collapse's)."""
    faces = mesh.faces
    pairs = back_to_back_faces(faces, mesh.n_vertices)
    if pairs.any():
        faces = faces[~pairs]
    faces, _, _ = drop_bad_faces(mesh.positions, faces, (C.ZERO_AREA_REL * mesh.bbox_diagonal()) ** 2)
    positions, faces, _ = drop_unreferenced(mesh.positions, faces)
    return Mesh(positions, faces)


@dataclass(frozen=True)
class Simplified:
    mesh: Mesh
    trials: int  # decimations run (more than 1 in max-error mode or when Forstmann's was checked and refused)
    hausdorff: tuple[float, float] | None  # (max, mean) already measured (max-error search, Forstmann check)
    cascade: int | None = None  # faces of the intermediate the last collapse ran from (meshoptimizer's; see _search_budget), None when there was none
    flipped: int | None = None  # flipped faces already counted (Forstmann check), None when not
    method: str = "quadric_collapse"  # what made the mesh: "forstmann", "quadric_collapse", "quadric_collapse_in_place", "input" (no decimation)
    refit: bool = False  # its vertices were refitted to the hi-poly (simplify/refit.py)


@dataclass(frozen=True)
class Reference:
    """The hi-poly the error is measured against: a mesh and a queries.HiPolyScene of exactly it (its
    triangle ids are the mesh's; e.g. the bake's spatially ordered copy, the same surface)."""

    mesh: Mesh
    scene: object


def cascade_size(n_input: int, target: int, options: DecimateOptions, floor: int | None = None) -> int | None:
    """Faces of the meshoptimizer intermediate for a collapse to ``target``: cascade_ratio x the
    budget, at least ``floor`` (None: constants.CASCADE_MIN_FACES); None for no cascade."""
    if options.cascade_ratio <= 0:
        return None
    size = max(int(math.ceil(options.cascade_ratio * target)), C.CASCADE_MIN_FACES if floor is None else floor)
    return size if n_input > size else None


def challenger_size(n_input: int, target: int, options: DecimateOptions) -> int | None:
    """cascade_size without its floor: the intermediate the collapses of a planar surface start
    from when a sound Forstmann result is already measured."""
    return cascade_size(n_input, target, options, floor=0)


def simplify(hi: Mesh, options: DecimateOptions, watertight_in: bool | None = None,
             reference: Reference | None = None) -> Simplified:
    """Simplify ``hi`` to the budget, or to the smallest budget found that meets ``max_error``.

    reference: ``hi`` (or the same surface in another face order) with its scene, to measure
    candidates against; one is built here when a measure is needed and none is given.

    Budget mode: inputs of at most ``options.forstmann_max_faces`` faces first go through
    forstmann_collapse (with constants.FORSTMANN_FLAT_DIAGONALS for a planar surface), measured at once (its Hausdorff and flips are returned, measure() reuses
    them); it is kept for a surface that is not planar (coplanar_edge_fraction below
    FORSTMANN_MAX_COPLANAR), within the budget, watertight when the input is (after close_manifold
    when it left a non-manifold edge), with no flip and a max at most FORSTMANN_MAX_OVER_MEAN x its
    mean. Otherwise (and for larger inputs): meshoptimizer to
    cascade_size() faces when the input is larger, then one quadric collapse to the budget, and
    for a planar surface a second one that keeps vertices in place (quadric_collapse, in_place);
    when a Forstmann result was refused or there are two collapses, every candidate is measured
    and the one with fewer of the report's warnings, then the lower max, is kept (_rank). When a
    sound Forstmann result of a planar surface is among them, the collapses start from
    challenger_size() faces instead of cascade_size() (meshoptimizer keeps the input's vertices,
    so the in-place collapse can still be exact on flats).
    With ``options.refit`` every decimated candidate first has its vertices refitted to ``hi``
    (refit.refit: faces unchanged) and is measured so; when that measure shows a flip or
    concentrated error, the unrefitted candidate is measured too and competes with it
    (``Simplified.refit`` says which one was kept). In max-error mode the budget is searched
    unrefitted and the result refitted after, kept when its measure is sound and within the
    bound. When ``watertight_in`` is True and the cascade opened the
    mesh (meshoptimizer does not promise to keep a closed manifold closed), the collapse runs
    from ``hi`` itself instead (after close_manifold could not mend it), so a watertight input
    stays watertight whenever MeshLab's topology-preserving collapse alone would keep it so.

    Max-error mode: Hausdorff error of quadric simplification falls roughly as
    1/faces, so each trial predicts the next budget from a power law fitted in
    log-log space (regula falsi between the best failing and passing budgets),
    which converges in 3-5 trials where bisection needed 9. Every trial is
    measured against ``hi`` itself; inputs above constants.MAX_ERROR_CASCADE_FACES are first
    simplified once to an intermediate of a quarter of their faces (at least that many;
    _search_budget says how), so that each trial collapses fewer edges.
    """
    n_in = hi.n_triangles
    trials = [0]

    def collapse(source: Mesh, target: int) -> Mesh:
        trials[0] += 1
        return source if target >= source.n_triangles else _finish(quadric_collapse(source, target, options.keep_watertight))

    def fitted(lo: Mesh) -> Mesh:
        if not options.refit or lo is hi or lo.n_triangles == 0:
            return lo
        from .refit import RefitOptions, refit

        def facing_away(mesh: Mesh) -> np.ndarray:  # the faces the measure counts as flipped
            r = measured_against()
            return _flipped_faces(r.mesh, mesh, r.scene.closest(mesh.positions[mesh.faces].mean(axis=1)))

        return refit(hi, lo, RefitOptions(threads=options.workers), facing_away)

    def intermediate(target: int) -> Mesh:
        mid = fast_simplify(hi, target)
        if watertight_in and options.keep_watertight and not is_watertight(mid.positions, mid.faces):
            mid = close_manifold(mid)
            if not is_watertight(mid.positions, mid.faces):
                return hi
        return mid

    stack = contextlib.ExitStack()

    def measured_against() -> Reference:
        nonlocal reference
        if reference is None:
            reference = Reference(hi, stack.enter_context(_scene(hi, options.workers)))
        return reference

    with stack:
        def judge(lo: Mesh) -> tuple[tuple[float, float], int]:
            return _quality(measured_against(), lo, options.hausdorff_samples)

        def measured(raw: Simplified) -> list[Simplified]:
            # refitted and measured; when that shows a flip or concentrated error, the refit may be
            # the cause, so the unrefitted mesh is measured too and both go to _rank
            fit = fitted(raw.mesh)
            h, flips = judge(fit)
            out = [replace(raw, mesh=fit, hausdorff=h, flipped=flips, refit=fit is not raw.mesh)]
            if fit is not raw.mesh and not _sound(h, flips):
                h_raw, flips_raw = judge(raw.mesh)
                out.append(replace(raw, hausdorff=h_raw, flipped=flips_raw))
            return out

        if options.max_error is not None:
            lo, h, source = _search_budget(hi, measured_against().scene, options, collapse, intermediate)
            found = Simplified(lo, trials[0], h, None if source is hi else source.n_triangles,
                               method="input" if lo is hi else "quadric_collapse")
            if lo is hi or lo is source or not options.refit:
                return found
            # the refit only lowers the error the budget was searched for: kept when sound and within it
            fit = measured(replace(found, hausdorff=None))[0]
            if fit.refit and _sound(fit.hausdorff, fit.flipped) and fit.hausdorff[0] <= max(h[0], options.max_error):
                return fit
            return found

        target = budget(n_in, options)
        if target >= n_in:
            return Simplified(hi, 0, None, None, method="input")
        flat = coplanar_edge_fraction(hi) >= C.FORSTMANN_MAX_COPLANAR
        candidates = []
        if n_in <= options.forstmann_max_faces:
            trials[0] += 1
            diagonals = C.FORSTMANN_FLAT_DIAGONALS if flat else C.FORSTMANN_DIAGONALS
            lo = _finish(forstmann_collapse(hi, target, options.workers, diagonals))
            closed = not (watertight_in and options.keep_watertight) or is_watertight(lo.positions, lo.faces)
            if not closed and lo.n_triangles:  # it too leaves the odd non-manifold edge: mended as the cascade's
                lo = close_manifold(lo)
                closed = is_watertight(lo.positions, lo.faces)
            if lo.n_triangles and lo.n_triangles <= target and closed:
                fast = measured(Simplified(lo, trials[0], None, None, None, "forstmann"))
                sound = [c for c in fast if _sound(c.hausdorff, c.flipped)]
                if sound and not flat:
                    return sound[0]
                candidates.extend(fast)
        # with a sound Forstmann result in hand, MeshLab's collapses only challenge it: they start from
        # a coarser intermediate, whose vertices are still the input's (what keeps the in-place one exact)
        challenging = any(_sound(c.hausdorff, c.flipped) for c in candidates)
        size = (challenger_size if challenging else cascade_size)(n_in, target, options)
        source = hi if size is None else intermediate(size)
        mid = None if source is hi else source.n_triangles
        slow = [Simplified(collapse(source, target), trials[0], None, mid)]
        if flat:  # on CAD flats the collapse that keeps vertices in place can be exact where optimal placement is not
            trials[0] += 1
            kept = _finish(quadric_collapse(source, target, options.keep_watertight, in_place=True))
            slow.append(Simplified(kept, trials[0], None, mid, method="quadric_collapse_in_place"))
        if not candidates and len(slow) == 1 and not options.refit:
            return slow[0]
        for candidate in slow:
            candidates.extend(measured(candidate))
        return replace(min(candidates, key=_rank), trials=trials[0])


def _sound(h: tuple[float, float], flips: int) -> bool:
    """A measured lo-poly with no flipped face and its error not concentrated (Hausdorff max at
    most constants.FORSTMANN_MAX_OVER_MEAN x its mean): Forstmann's is kept as it is."""
    return flips == 0 and h[0] <= C.FORSTMANN_MAX_OVER_MEAN * h[1]


def _rank(candidate: Simplified) -> tuple[int, float]:
    """Order of two measured candidates: fewer of the report's warnings (flips, Hausdorff max; see
    DecimationReport.warnings), then the lower Hausdorff max."""
    (h_max, _), flips = candidate.hausdorff, candidate.flipped
    warned = int(flips > C.WARN_FLIPPED_FRACTION * candidate.mesh.n_triangles) + int(h_max > C.WARN_HAUSDORFF_MAX)
    return warned, h_max


def _quality(reference: Reference, lo: Mesh, samples: int) -> tuple[tuple[float, float], int]:
    """((Hausdorff max, mean), flipped faces) of ``lo`` against the reference: one closest-point
    call on the hi-poly for the lo samples and the lo centroids (a scene without its ray BVH builds
    one per call, the cost that grows with the hi-poly)."""
    from ..compute.queries import ClosestHits

    centroids = lo.positions[lo.faces].mean(axis=1)
    lo_samples = surface_samples(lo, samples)
    hits = reference.scene.closest(np.concatenate([lo_samples, centroids]))
    k = lo_samples.shape[0]
    at_centroids = ClosestHits(hits.valid[k:], hits.triangle[k:], hits.bary[k:], hits.point[k:], hits.distance[k:])
    return (_symmetric(reference.mesh, lo, samples, hits.distance[:k], _threads_of(reference.scene)),
            _flipped(reference.mesh, lo, at_centroids))


def _search_budget(hi: Mesh, hi_scene, options: DecimateOptions, collapse, intermediate):
    """simplify()'s max-error mode (see there): (lo, its (max, mean) Hausdorff, the source it was collapsed from).

    Inputs above constants.MAX_ERROR_CASCADE_FACES are first simplified once to the source every
    trial collapses from: meshoptimizer's intermediate, or (without a cascade, or where that one
    could not be kept closed) one quadric collapse to the same size."""
    n_in = hi.n_triangles
    source = hi
    if n_in > C.MAX_ERROR_CASCADE_FACES:
        size = max(n_in // 4, C.MAX_ERROR_CASCADE_FACES)
        source = intermediate(size) if options.cascade_ratio > 0 else hi
        if source is hi:  # no meshoptimizer intermediate that stays closed: one collapse makes it
            source = collapse(hi, size)
    bound = options.max_error
    n_src = source.n_triangles
    passing: tuple[int, Mesh, tuple[float, float]] | None = None
    failing: tuple[int, float] | None = None
    target = min(n_src, C.MAX_ERROR_FIRST_GUESS)
    for _ in range(C.MAX_ERROR_SEARCH_STEPS):
        lo = collapse(source, target)
        h = hausdorff(hi, lo, options.hausdorff_samples, hi_scene)
        if h[0] <= bound:
            if passing is None or target < passing[0]:
                passing = (target, lo, h)
        elif failing is None or target > failing[0]:
            failing = (target, h[0])
        if target >= n_src and h[0] > bound:
            break  # even the finest source misses the bound
        if passing and failing:
            if passing[0] <= failing[0] * C.MAX_ERROR_BUDGET_TOLERANCE:
                break
            # interpolate log(n) at log(bound) between the bracketing trials
            (n0, e0), (n1, e1) = failing, (passing[0], passing[2][0])
            # An error that is only sampling noise (the uncollapsed mesh measures ~1e-16, not 0)
            # has no power law: interpolating towards log(1e-16) moved 2 % per trial and ended
            # with no decimation at all (bumpy sphere of 1280 faces, max_error 0.006: 8 trials
            # 160..186 failing, result 1280, where 300 faces meet the bound). Bisect instead.
            if e1 <= NOISE_FLOOR * bound or e0 <= e1:
                nxt = math.sqrt(n0 * n1)
            else:
                frac = (math.log(e0) - math.log(bound)) / (math.log(e0) - math.log(e1))
                nxt = math.exp(math.log(n0) + frac * (math.log(n1) - math.log(n0)))
            nxt = min(max(nxt, n0 * 1.02), n1 / 1.02)  # stay strictly inside the bracket
        else:
            e = h[0]
            nxt = target * (e / bound) * (1.1 if e > bound else 1.0) if e > NOISE_FLOOR * bound else target / 4
            nxt = min(max(nxt, target / 8), target * 8)
        target = int(min(n_src, max(4, round(nxt))))
    if passing is None:
        lo = hi if n_src < n_in else source  # even the finest source misses the bound: no decimation
        return lo, hausdorff(hi, lo, options.hausdorff_samples, hi_scene), source
    return passing[1], passing[2], source


def measure(hi: Mesh, simplified: Simplified, watertight_in: bool, options: DecimateOptions,
            hi_scene=None) -> DecimationReport:
    """Quality of a simplification: Hausdorff and flips (reused from simplify() when it measured
    them), watertightness.

    hi: the hi-poly (faces of any integer type); hi_scene: a queries.HiPolyScene of exactly
    ``hi`` (its triangle ids are ``hi``'s) to reuse for the closest points, e.g. the bake's (one
    is built here, and closed again, when needed and None).
    """
    lo = simplified.mesh
    if lo.n_triangles == 0:
        raise GeometryError("decimation removed every face")
    if simplified.hausdorff is not None and simplified.flipped is not None:
        h, flips = simplified.hausdorff, simplified.flipped
    elif hi_scene is None:
        with _scene(hi, options.workers) as own:
            return measure(hi, simplified, watertight_in, options, own)
    elif simplified.hausdorff is None:
        h, flips = _quality(Reference(hi, hi_scene), lo, options.hausdorff_samples)
    else:  # the max-error search measured the Hausdorff: only the flips are left
        h, flips = simplified.hausdorff, _flipped(hi, lo, hi_scene.closest(lo.positions[lo.faces].mean(axis=1)))
    watertight_out = is_watertight(lo.positions, lo.faces) if watertight_in else False
    if watertight_in and options.keep_watertight and not watertight_out:
        raise GeometryError("decimation opened a watertight mesh")
    return DecimationReport(
        input_triangles=hi.n_triangles,
        output_triangles=lo.n_triangles,
        hausdorff_max=float(h[0]),
        hausdorff_mean=float(h[1]),
        flipped_faces=int(flips),
        watertight_in=bool(watertight_in),
        watertight_out=bool(watertight_out),
        trials=simplified.trials,
    )


def decimate(hi: Mesh, options: DecimateOptions, watertight_in: bool | None = None) -> tuple[Mesh, DecimationReport]:
    """simplify() then measure(): the lo-poly mesh and its quality report."""
    if watertight_in is None:
        watertight_in = is_watertight(hi.positions, hi.faces)
    simplified = simplify(hi, options, watertight_in)
    return simplified.mesh, measure(hi, simplified, watertight_in, options)
