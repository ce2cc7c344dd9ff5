"""Decimation by quadric edge collapse (Garland & Heckbert 1997, "Surface Simplification
Using Quadric Error Metrics"), as implemented by MeshLab and called through pymeshlab.

Quality is measured, not assumed: the symmetric Hausdorff distance between hi and lo
(sampled both ways by pymeshlab, max and mean as fractions of the bbox diagonal) and
the number of lo faces whose normal points against the hi-poly surface nearby.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import constants as C
from .errors import GeometryError
from .mesh import Mesh, clean_mesh, is_watertight


# Max-error search: a measured error below this fraction of the bound is treated as exact (zero).
NOISE_FLOOR = 1e-3


@dataclass(frozen=True)
class DecimateOptions:
    target_triangles: int | None = None  # absolute face budget
    target_ratio: float | None = None  # budget as fraction of input faces
    max_error: float | None = None  # search the budget so Hausdorff max <= this fraction of the diagonal
    keep_watertight: bool = True  # preserve topology so a closed input stays closed
    hausdorff_samples: int = C.HAUSDORFF_SAMPLES  # sample points per direction


@dataclass(frozen=True)
class DecimationReport:
    input_triangles: int
    output_triangles: int
    hausdorff_max: float  # fraction of the hi-poly bbox diagonal, symmetric
    hausdorff_mean: float  # fraction of the diagonal, mean of both directions
    flipped_faces: int  # lo faces facing away from the nearby hi-poly surface
    watertight_in: bool
    watertight_out: bool
    trials: int  # decimations run (more than 1 in max-error mode)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _meshlab_mesh(mesh: Mesh):
    import pymeshlab

    return pymeshlab.Mesh(
        vertex_matrix=np.ascontiguousarray(mesh.positions, dtype=np.float64),
        face_matrix=np.ascontiguousarray(mesh.faces, dtype=np.int32),
    )


def quadric_collapse(mesh: Mesh, target_faces: int, keep_topology: bool = True) -> Mesh:
    """One pymeshlab quadric edge collapse to ``target_faces`` faces (input must be clean: no zero-area faces)."""
    import pymeshlab

    # MeshLab's collapse is not scale-invariant (absolute epsilons in its quadrics): the same
    # sphere decimated 1280 -> 300 had a Hausdorff error of 0.5 % of its diagonal at unit size
    # but 1.4 % at 1e-2, 15 % at 1e-3 and 26 % at 1e-4 (tests/test_stability.py scale_1e-4).
    # Collapse a copy scaled by the power of two that brings the diagonal into [0.7, 1.4]:
    # exact in float64 both ways, and a no-op for inputs already near unit size.
    diagonal = mesh.bbox_diagonal()
    scale = 2.0 ** -round(math.log2(diagonal)) if diagonal > 0 and math.isfinite(diagonal) else 1.0
    ms = pymeshlab.MeshSet()
    ms.add_mesh(_meshlab_mesh(Mesh(mesh.positions * scale, mesh.faces)))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(target_faces),
        qualitythr=0.3,  # penalise slivers: they break UV charts and tangent frames later
        preserveboundary=True,
        boundaryweight=1.0,
        preservenormal=True,  # refuse collapses that flip a face
        preservetopology=keep_topology,
        optimalplacement=True,
        planarquadric=True,  # keeps flat regions from collapsing into slivers
        autoclean=True,
    )
    out = ms.current_mesh()
    return Mesh(np.asarray(out.vertex_matrix(), dtype=np.float64) / scale, np.asarray(out.face_matrix(), dtype=np.int64))


def surface_samples(mesh: Mesh, samples: int, seed: int = 0) -> np.ndarray:
    """(k,3) points on ``mesh``: its vertices (an even stride of them beyond ``samples``) plus
    ``samples`` area-weighted uniform points on its faces, from a fixed seed."""
    stride = max(1, -(-mesh.n_vertices // max(int(samples), 1)))
    tri = mesh.positions[mesh.faces]
    cdf = np.cumsum(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1))
    rng = np.random.default_rng(seed)
    face = np.minimum(np.searchsorted(cdf, rng.random(int(samples)) * cdf[-1], side="right"), len(cdf) - 1)
    r1, r2 = np.sqrt(rng.random(int(samples))), rng.random(int(samples))
    t = tri[face]
    points = t[:, 0] + (t[:, 1] - t[:, 0]) * (r1 * (1 - r2))[:, None] + (t[:, 2] - t[:, 0]) * (r1 * r2)[:, None]
    return np.concatenate([mesh.positions[::stride], points])


def hausdorff(hi: Mesh, lo: Mesh, samples: int = C.HAUSDORFF_SAMPLES) -> tuple[float, float]:
    """Symmetric Hausdorff (max, mean) as fractions of hi's bbox diagonal, sampled both ways.

    The sample points are ours (surface_samples, fixed seed) and pymeshlab measures only their
    distances: its own face sampling draws from an unseedable generator, so two calls in one
    process gave different results (hausdorff_max 0.011495 then 0.011507 for the same needles
    mesh, tests/test_stability.py), and the max-error search could pick a different budget.
    """
    import pymeshlab

    out = []
    for a, b in ((hi, lo), (lo, hi)):
        points = surface_samples(a, samples)
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(points, dtype=np.float64)))
        ms.add_mesh(_meshlab_mesh(b))
        out.append(ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, sampleedge=False,
                                             sampleface=False, samplenum=points.shape[0]))
    diagonal = hi.bbox_diagonal()
    return max(out[0]["max"], out[1]["max"]) / diagonal, 0.5 * (out[0]["mean"] + out[1]["mean"]) / diagonal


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


def count_flipped(hi: Mesh, lo: Mesh) -> int:
    """Lo faces whose normal has a negative dot with the normal of the nearest hi face (by centroid).

    Nearest-centroid is an approximation of the closest surface point; it is exact
    enough to catch a collapse that turned a face inside out.
    """
    from scipy.spatial import cKDTree

    centre = hi.positions.mean(axis=0)
    hi_centroids = (hi.positions[hi.faces] - centre).mean(axis=1)
    lo_centroids = (lo.positions[lo.faces] - centre).mean(axis=1)
    _, nearest = cKDTree(hi_centroids).query(lo_centroids)
    hi_n, _ = face_normals(hi)
    lo_n, valid = face_normals(lo)
    return int(((np.einsum("ij,ij->i", hi_n[nearest], lo_n) < 0) & valid).sum())


def budget(n_input: int, options: DecimateOptions) -> int:
    if options.target_triangles is not None:
        return max(4, min(n_input, options.target_triangles))
    if options.target_ratio is not None:
        return max(4, min(n_input, round(n_input * options.target_ratio)))
    return max(4, min(n_input, C.DEFAULT_TARGET_TRIANGLES))


def _finish(mesh: Mesh) -> Mesh:
    """Re-run hygiene on the collapse result: autoclean can leave unreferenced vertices."""
    clean, _ = clean_mesh(mesh.positions, mesh.faces)
    return clean


@dataclass(frozen=True)
class Simplified:
    mesh: Mesh
    trials: int  # decimations run (more than 1 in max-error mode)
    hausdorff: tuple[float, float] | None  # (max, mean) already measured by the max-error search


def simplify(hi: Mesh, options: DecimateOptions) -> Simplified:
    """Simplify ``hi`` to the budget, or to the smallest budget found that meets ``max_error``.

    Max-error mode: Hausdorff error of quadric simplification falls roughly as
    1/faces, so each trial predicts the next budget from a power law fitted in
    log-log space (regula falsi between the best failing and passing budgets),
    which converges in 3-5 trials where bisection needed 9. Every trial is
    measured against ``hi`` itself; large inputs are first collapsed once to an
    intermediate mesh (4x finer than any budget tried) so that each trial
    collapses fewer edges.
    """
    n_in = hi.n_triangles
    trials = 0

    def collapse(source: Mesh, target: int) -> Mesh:
        nonlocal trials
        trials += 1
        return source if target >= source.n_triangles else _finish(quadric_collapse(source, target, options.keep_watertight))

    if options.max_error is None:
        return Simplified(collapse(hi, budget(n_in, options)), trials, None)

    bound = options.max_error
    source = hi
    if n_in > C.MAX_ERROR_CASCADE_FACES:
        source = collapse(hi, max(n_in // 4, C.MAX_ERROR_CASCADE_FACES))
    n_src = source.n_triangles
    passing: tuple[int, Mesh, tuple[float, float]] | None = None
    failing: tuple[int, float] | None = None
    target = min(n_src, C.MAX_ERROR_FIRST_GUESS)
    for _ in range(C.MAX_ERROR_SEARCH_STEPS):
        lo = collapse(source, target)
        h = hausdorff(hi, lo, options.hausdorff_samples)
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
        lo = collapse(hi, n_in) if n_src < n_in else source
        return Simplified(lo, trials, hausdorff(hi, lo, options.hausdorff_samples))
    return Simplified(passing[1], trials, passing[2])


def measure(hi: Mesh, simplified: Simplified, watertight_in: bool, options: DecimateOptions) -> DecimationReport:
    """Quality of a simplification: Hausdorff (reused from the search when known), flips, watertightness."""
    lo = simplified.mesh
    if lo.n_triangles == 0:
        raise GeometryError("decimation removed every face")
    h_max, h_mean = simplified.hausdorff or hausdorff(hi, lo, options.hausdorff_samples)
    watertight_out = is_watertight(lo.positions, lo.faces) if watertight_in else False
    if watertight_in and options.keep_watertight and not watertight_out:
        raise GeometryError("decimation opened a watertight mesh")
    return DecimationReport(
        input_triangles=hi.n_triangles,
        output_triangles=lo.n_triangles,
        hausdorff_max=float(h_max),
        hausdorff_mean=float(h_mean),
        flipped_faces=count_flipped(hi, lo),
        watertight_in=bool(watertight_in),
        watertight_out=bool(watertight_out),
        trials=simplified.trials,
    )


def decimate(hi: Mesh, options: DecimateOptions, watertight_in: bool | None = None) -> tuple[Mesh, DecimationReport]:
    """simplify() then measure(): the lo-poly mesh and its quality report."""
    if watertight_in is None:
        watertight_in = is_watertight(hi.positions, hi.faces)
    simplified = simplify(hi, options)
    return simplified.mesh, measure(hi, simplified, watertight_in, options)
