"""Vertex refit: move a decimated lo-poly's vertices onto the hi-poly's surface, faces unchanged.

A simplifier places each vertex where the quadric of the faces it has merged so far is least;
after a cascade (slabs or an intermediate mesh, then a second pass) that quadric only knows the
intermediate surface, and every pass leaves its own placement error. Here every lo vertex gets
the quadric of the hi-poly itself: the planes of the hi-poly faces whose centroids lie nearest
one of the lo faces around it (Embree closest points on the lo-poly), each face's plane weighted
by its area and shared between the lo face's three vertices by the barycentrics of its closest
point. The vertex then moves to the minimiser of that quadric plus a pull towards where it was
(constants.REFIT_REGULARISATION times the quadric's trace): where the planes pin it (a curved
patch, a CAD corner) it lands on the surface, where they do not (along a flat or a crease) it
stays put, so planar regions stay exactly planar. Vertices of open rims and non-manifold edges
do not move (the decimation keeps rims where they are), and no vertex moves farther than a share
of its shortest edge (constants.REFIT_MAX_MOVE), so two neighbours never meet: near a CAD corner
the planes of all its sides would otherwise pull several vertices into the one corner point.
The topology is the input's; the lo-poly's measure (decimate.simplify's judge) decides whether
the result is kept.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import constants as C
from ..compute.arrays import bounds
from ..mesh import Mesh


@dataclass(frozen=True)
class RefitOptions:
    samples: int = C.REFIT_SAMPLES  # hi-poly faces whose planes are fitted (a random subset beyond)
    regularisation: float = C.REFIT_REGULARISATION  # pull towards the old position, fraction of the trace
    seed: int = 0  # the subset's seed: the same input gives the same lo-poly
    threads: int | None = None  # closest-point threads (None: the process's cores)


def plane_samples(hi: Mesh, centre: np.ndarray, options: RefitOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (k,3) relative to ``centre``, unit normals (k,3), weights (k,)) of the hi-poly's
    faces (all of them, or a fixed-seed random subset of about ``options.samples``, each weighted
    by its area over the fraction kept); zero-area faces are left out."""
    from ..compute import kernels

    m = hi.n_triangles
    keep = min(1.0, max(int(options.samples), 1) / max(m, 1))
    select = np.arange(m) if keep >= 1.0 else np.flatnonzero(np.random.default_rng(options.seed).random(m) < keep)
    k = select.shape[0]
    point, normal, weight = np.empty((k, 3)), np.empty((k, 3)), np.empty(k)
    kernels.face_planes(np.ascontiguousarray(hi.positions, dtype=np.float64), np.ascontiguousarray(hi.faces),
                        select, np.asarray(centre, dtype=np.float64), point, normal, weight)
    ok = weight > 0
    if not ok.all():
        point, normal, weight = point[ok], normal[ok], weight[ok]
    return point, normal, weight / keep


def solve_vertices(quad: np.ndarray, old: np.ndarray, regularisation: float) -> tuple[np.ndarray, np.ndarray]:
    """(moved (v,) bool, new positions (k,3) of the moved vertices): argmin over x of
    x^T A x + 2 b^T x + lambda |x - old|^2, with A and b from quad (v, 10;
    kernels.vertex_plane_quadrics) and lambda = regularisation x trace(A). A vertex no plane
    reached does not move."""
    a = np.empty((quad.shape[0], 3, 3))
    a[:, 0, 0], a[:, 0, 1], a[:, 0, 2] = quad[:, 0], quad[:, 1], quad[:, 2]
    a[:, 1, 0], a[:, 1, 1], a[:, 1, 2] = quad[:, 1], quad[:, 3], quad[:, 4]
    a[:, 2, 0], a[:, 2, 1], a[:, 2, 2] = quad[:, 2], quad[:, 4], quad[:, 5]
    lam = regularisation * (quad[:, 0] + quad[:, 3] + quad[:, 5])
    reached = lam > 0
    system = a[reached] + lam[reached, None, None] * np.eye(3)
    rhs = -quad[reached, 6:9] + lam[reached, None] * old[reached]
    return reached, np.linalg.solve(system, rhs[:, :, None])[:, :, 0]


def refit(hi: Mesh, lo: Mesh, options: RefitOptions = RefitOptions(), facing_away=None) -> Mesh:
    """``lo`` with its vertices refitted to ``hi`` (see the module docstring): the same faces,
    each vertex at its regularised least-squares point of the hi-poly planes nearest it, except
    where that would fold a face over (unfold).

    facing_away: None, or a function of a Mesh with ``lo``'s faces giving the (m,) bool faces
    that face away from the hi-poly (the decimation's flip measure): the vertices of every face
    the refit turns away, and that did not face away before, are put back too."""
    from ..compute import kernels
    from ..compute.queries import HiPolyScene

    if lo.n_triangles == 0 or hi.n_triangles == 0:
        return lo
    lo_min, lo_max = bounds(lo.positions)
    centre = 0.5 * (lo_min + lo_max)  # the quadrics are summed about here (no large offsets in d)
    point, normal, weight = plane_samples(hi, centre, options)
    old = lo.positions - centre
    with HiPolyScene(old, lo.faces, threads=options.threads, processes=1) as scene:
        hits = scene.closest(point)
    quad = np.zeros((lo.n_vertices, 10))
    kernels.vertex_plane_quadrics(np.ascontiguousarray(lo.faces), hits.triangle, hits.bary, point, normal, weight, quad)
    quad[rim_vertices(lo.faces, lo.n_vertices)] = 0.0  # open rims stay where the decimation left them
    moved, new = solve_vertices(quad, old, options.regularisation)
    step = new - old[moved]
    reach = C.REFIT_MAX_MOVE * shortest_edges(lo.positions, lo.faces)[moved]
    length = np.linalg.norm(step, axis=1)
    far = length > reach  # held to a share of the vertex's shortest edge: no two neighbours can meet
    step[far] *= (reach[far] / length[far])[:, None]
    positions = lo.positions.copy()  # the others keep their bits
    positions[moved] = old[moved] + step + centre
    positions = unfold(lo.positions, positions, lo.faces)
    if facing_away is not None:
        positions = _keep_facing(lo, positions, facing_away)
    return Mesh(positions, lo.faces)


def _keep_facing(lo: Mesh, positions: np.ndarray, facing_away) -> np.ndarray:
    """``positions`` with the vertices of the faces facing_away finds turned away by the move
    (and not before it) put back, repeated up to constants.REFIT_UNFOLD_PASSES times (then the
    unrefitted positions)."""
    before = facing_away(lo)
    out = positions.copy()
    for _ in range(C.REFIT_UNFOLD_PASSES):
        turned = facing_away(Mesh(out, lo.faces)) & ~before
        if not turned.any():
            return out
        back = np.unique(lo.faces[turned])
        out[back] = lo.positions[back]
    return lo.positions.copy()


def unfold(before: np.ndarray, after: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``after`` with the vertices of every face that the move turned by more than
    constants.REFIT_MAX_TURN_DEG (or collapsed to no area) put back where they were ``before``,
    repeated until no face turns (a put-back vertex can turn its other faces): the refit never
    folds a face over."""
    from .decimate import face_normals

    out = after.copy()
    n0, ok0 = face_normals(Mesh(before, faces))
    cos_max = np.cos(np.radians(C.REFIT_MAX_TURN_DEG))
    for _ in range(C.REFIT_UNFOLD_PASSES):
        n1, ok1 = face_normals(Mesh(out, faces))
        bad = ok0 & (~ok1 | (np.einsum("ij,ij->i", n0, n1) < cos_max))
        if not bad.any():
            return out
        back = np.unique(faces[bad])
        out[back] = before[back]
    return before.copy()  # did not settle: no refit at all


def shortest_edges(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n,) the length of each vertex's shortest edge (inf for a vertex no face uses)."""
    a, b = faces.reshape(-1), np.roll(faces, -1, axis=1).reshape(-1)
    length = np.linalg.norm(np.take(positions, a, axis=0) - np.take(positions, b, axis=0), axis=1)
    out = np.full(positions.shape[0], np.inf)
    np.minimum.at(out, a, length)
    np.minimum.at(out, b, length)
    return out


def rim_vertices(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(n,) bool: the vertices of the edges that do not join exactly two faces (open rims and
    non-manifold edges)."""
    from ..mesh.topology import edge_topology

    topo = edge_topology(faces)
    out = np.zeros(n_vertices, dtype=bool)
    out[topo.edges[topo.valence != 2].reshape(-1)] = True
    return out
