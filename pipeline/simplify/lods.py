"""A LOD chain from LOD0's finished render mesh (Garland & Heckbert 1997 quadrics, as meshoptimizer's
``meshopt_simplifyWithAttributes`` implements them; Kapoulkine, meshoptimizer).

Every LOD k > 0 is a new index buffer over LOD0's render vertices (its corners welded where position,
normal, uv and tangent are all equal: the GPU's vertex buffer). The simplifier only drops vertices and
re-points triangles at the ones left, so:

- every LOD's vertices are a subset of LOD0's (positions, normals, uvs and tangents equal, bit for
  bit), and all LODs sample LOD0's UV layout and baked maps;
- UV seams and crease splits stay closed: meshoptimizer treats vertices that share a position but
  differ in attributes as one seam vertex pair and collapses both sides of a seam together.

A LOD that stops far above its target this way (``misses_target``: more than
``LodOptions.own_layout_tolerance`` x its target), or that comes out open from a watertight LOD0
(``closed_lod``: meshoptimizer does not test the link condition), is rebuilt by the ``lods`` stage on its own
(pipeline/run/stages.py ``own_layout_lod``): its own geometry, UVs and maps (``uv_layout`` "own").

Entry point: ``build_lods(render_vertices(...), positions, options, reference)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import constants as C
from ..mesh import Mesh
from ..mesh.hygiene import drop_unreferenced
from ..mesh.weld import weld_corners

SOURCES = ("lod0", "previous")  # what LOD k is simplified from


@dataclass(frozen=True)
class LodOptions:
    """How the chain is made."""

    # Fractions of LOD0's triangle count, the first 1.0 (schema key ``lods``).
    fractions: tuple[float, ...] = (1.0,)
    # "lod0": every LOD from LOD0's index buffer; "previous": LOD k from LOD k-1's. "lod0" had the
    # lower Hausdorff at equal triangle counts on the demo set (the commit that introduced this
    # module gives the figures).
    source: str = "lod0"
    # meshoptimizer's attribute weight of the unit normals (positions are scaled to a unit extent
    # inside the simplifier); 0: geometry alone decides the collapses, which measured the lowest
    # Hausdorff (0.25 and 1.0 were tried). Crease splits stay closed either way (they are seams).
    normal_weight: float = 0.0
    # Hausdorff samples each way (simplify.decimate.hausdorff), as for LOD0.
    hausdorff_samples: int = C.HAUSDORFF_SAMPLES
    # A shared-layout LOD with more than this x its target triangles gets its own layout (misses_target).
    own_layout_tolerance: float = C.LOD_OWN_LAYOUT_TOLERANCE


@dataclass(frozen=True)
class RenderVertices:
    """LOD0 as a GPU vertex buffer: (v, 3) positions (float64), normals, (v, 2) uvs, (v, 4) tangents,
    ``position_index`` (v,) the index of each render vertex's position in LOD0's positions, and
    ``faces`` (m, 3) LOD0's triangles over the render vertices."""

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    tangents: np.ndarray
    position_index: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class Lod:
    """One LOD: its target and measured quality, and ``faces`` (t, 3): with ``uv_layout`` "lod0"
    into RenderVertices (LOD0's layout and maps); with "own" into the LOD's own mesh (its own
    layout and maps, kept by the stage that built it)."""

    index: int
    fraction: float
    target_triangles: int
    faces: np.ndarray
    hausdorff_max: float | None = None  # fraction of the hi-poly's bbox diagonal
    hausdorff_mean: float | None = None
    uv_layout: str = "lod0"  # "lod0": LOD0's UVs and maps; "own": its own
    opened: bool = False  # LOD0 is watertight and this LOD is not (closed_lod found no closed one)

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])


def misses_target(lod: Lod, tolerance: float = LodOptions.own_layout_tolerance) -> bool:
    """The LOD keeps more than ``tolerance`` x its target triangles (it is then built on its own)."""
    return lod.n_triangles > float(tolerance) * lod.target_triangles


def render_vertices(positions: np.ndarray, faces: np.ndarray, corner_normals: np.ndarray, corner_uvs: np.ndarray,
                    corner_tangents: np.ndarray) -> RenderVertices:
    """LOD0's corners welded into render vertices (mesh.weld.weld_corners, plus each corner's
    position index so that equal positions stay one position)."""
    faces = np.asarray(faces, np.int64)
    index = faces.reshape(faces.shape[0], 3, 1).astype(np.float64)
    (pidx, n, uv, t), tri = weld_corners(index, np.asarray(corner_normals, np.float64),
                                         np.asarray(corner_uvs, np.float64), np.asarray(corner_tangents, np.float64))
    pidx = pidx[:, 0].astype(np.int64)
    return RenderVertices(np.asarray(positions, np.float64)[pidx], n, uv, t, pidx, tri.astype(np.int64))


def simplify_render_mesh(rv: RenderVertices, faces: np.ndarray, target_triangles: int,
                         normal_weight: float = LodOptions.normal_weight) -> np.ndarray:
    """``faces`` (over ``rv``'s vertices) simplified by meshoptimizer towards ``target_triangles``
    (no error bound: it stops at the count, or earlier when no collapse is left that keeps the
    topology, the seams and the winding). Returns (t, 3) int64 faces over the same vertices."""
    import almeshopt

    p = rv.positions
    lo, hi = p.min(axis=0), p.max(axis=0)
    diagonal = float(np.linalg.norm(hi - lo))
    scale = 1.0 / diagonal if diagonal > 0 and math.isfinite(diagonal) else 1.0
    vertices = np.ascontiguousarray((p - 0.5 * (lo + hi)) * scale, dtype=np.float32)
    attributes = np.ascontiguousarray(rv.normals, dtype=np.float32)
    weights = np.full(3, float(normal_weight), dtype=np.float32)
    indices = np.ascontiguousarray(faces, dtype=np.uint32).reshape(-1)
    kept, _error = almeshopt.simplify_with_attributes(indices, vertices, attributes, weights,
                                                      int(target_triangles) * 3, target_error=1.0)
    return np.asarray(kept, dtype=np.int64).reshape(-1, 3)


def closed_lod(rv: RenderVertices, sources: tuple[np.ndarray, ...], target: int, faces: np.ndarray,
               positions: np.ndarray, normal_weight: float) -> tuple[np.ndarray, bool]:
    """(faces, opened): ``faces`` (simplify_render_mesh of sources[0] to ``target``) when its
    geometry is watertight, else the first watertight result of the simplification of each of
    ``sources`` in turn (LOD0's index buffer, the previous LOD's) to ``target``, then stopped a
    little earlier (targets up to constants.LOD_CLOSED_TRIES steps of 2 % above), else ``faces``
    with opened True (the lods stage then builds that LOD on its own): meshoptimizer does not test
    the link condition, so now and then one collapse leaves an edge of four faces in a coarse LOD
    of a closed LOD0."""
    from ..mesh.topology import is_watertight

    mesh = lod_mesh(rv, faces, positions)
    if is_watertight(mesh.positions, mesh.faces):
        return faces, False
    step = max(1, int(math.ceil(0.02 * target)))
    for i in range(C.LOD_CLOSED_TRIES + 1):
        for k, source in enumerate(sources):
            if (i == 0 and k == 0) or (k > 0 and source is sources[0]):
                continue  # the first is ``faces``; the previous LOD may be LOD0 itself
            again = simplify_render_mesh(rv, source, target + i * step, normal_weight)
            mesh = lod_mesh(rv, again, positions)
            if is_watertight(mesh.positions, mesh.faces):
                return again, False
    return faces, True


def lod_mesh(rv: RenderVertices, faces: np.ndarray, positions: np.ndarray) -> Mesh:
    """A LOD's geometry as a Mesh over LOD0's ``positions`` (unreferenced ones dropped)."""
    p, f, _ = drop_unreferenced(np.asarray(positions, np.float64), rv.position_index[faces])
    return Mesh(p, f)


def build_lods(rv: RenderVertices, positions: np.ndarray, options: LodOptions, reference=None) -> list[Lod]:
    """LOD1.. of ``options.fractions`` (LOD0 is ``rv.faces`` itself and is not returned), each to
    round(fraction x LOD0's triangles) (at least 4), measured against ``reference`` (a
    simplify.decimate.Reference: the hi-poly and its closest-point scene) when given.

    positions: LOD0's positions (rv.position_index points into them).
    """
    from .decimate import hausdorff

    if options.source not in SOURCES:
        raise ValueError(f"LodOptions.source must be one of {SOURCES}, got {options.source!r}")
    from ..mesh.topology import is_watertight

    n0 = int(rv.faces.shape[0])
    out: list[Lod] = []
    previous = rv.faces
    lod0 = lod_mesh(rv, rv.faces, positions)
    closed = len(options.fractions) > 1 and is_watertight(lod0.positions, lod0.faces)
    for k, fraction in enumerate(options.fractions[1:], start=1):
        target = max(4, int(round(float(fraction) * n0)))
        source = rv.faces if options.source == "lod0" else previous
        faces = simplify_render_mesh(rv, source, target, options.normal_weight)
        opened = False
        if closed:
            faces, opened = closed_lod(rv, (source, previous), target, faces, positions, options.normal_weight)
        h = (None, None)
        if reference is not None:
            h = hausdorff(reference.mesh, lod_mesh(rv, faces, positions), options.hausdorff_samples, reference.scene)
        out.append(Lod(k, float(fraction), target, faces, *(None if x is None else float(x) for x in h), opened=opened))
        previous = faces
    return out


def corner_arrays(rv: RenderVertices, faces: np.ndarray) -> tuple[np.ndarray, ...]:
    """(positions (p, 3), faces (t, 3) into them, corner normals (t, 3, 3), uvs (t, 3, 2), tangents
    (t, 3, 4)) of one LOD, as the exporters take a lo-poly: its positions a subset of LOD0's (in
    LOD0's position order), its corner attributes LOD0's render vertices'."""
    pidx = rv.position_index[faces]
    used, inverse = np.unique(pidx, return_inverse=True)
    first = np.zeros(used.size, np.int64)
    first[inverse.reshape(-1)] = faces.reshape(-1)
    return (rv.positions[first], inverse.reshape(-1, 3).astype(np.int64), rv.normals[faces], rv.uvs[faces],
            rv.tangents[faces])
