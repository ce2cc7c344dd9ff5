"""Make a loaded triangle mesh clean enough for every later stage.

Hygiene follows the order the native libraries need: reject non-finite input,
weld duplicated vertices, then drop degenerate (repeated-index or zero-area) and
duplicated faces — pymeshlab's quadric collapse segfaults on collapsed faces —
and report what remains non-manifold or open. Edge valences are counted here
directly because manifold3d may silently drop faces it cannot use; manifold3d is
asked only the yes/no watertight question.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import constants as C
from ..compute.arrays import bounds, extent, used_rows
from ..errors import InputError
from . import Mesh
from .topology import row_keys

# Supported bbox diagonal of an input, object units. Every stage scales to unit size where its
# library is not scale-invariant, so a mesh scaled by 2^-100 .. 2^100 bakes bit-identical maps
# (tests/test_stability.py); far beyond (~1e+-150) float64 squared lengths leave their range,
# every face looks degenerate or the height map overflows, so such input is refused up front.
MIN_EXTENT, MAX_EXTENT = 1e-30, 1e30


@dataclass(frozen=True)
class HygieneReport:
    """What load-time cleaning changed and what it found."""

    input_vertices: int
    input_triangles: int
    welded_vertices: int
    dropped_degenerate_faces: int
    dropped_duplicate_faces: int
    dropped_unreferenced_vertices: int
    boundary_edges: int
    non_manifold_edges: int
    inconsistent_winding_edges: int
    components: int
    watertight: bool
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["warnings"] = list(self.warnings)
        return d


def validate_arrays(positions: np.ndarray, faces: np.ndarray, max_triangles: int = C.MAX_INPUT_TRIANGLES) -> None:
    """Raise InputError for input no stage can work with."""
    if positions.shape[0] == 0 or faces.shape[0] == 0:
        raise InputError(f"mesh is empty ({positions.shape[0]} vertices, {faces.shape[0]} faces)")
    bad = ~np.isfinite(positions).all(axis=1)
    if bad.any():
        raise InputError(f"{int(bad.sum())} vertices have NaN/Inf coordinates (first: vertex {int(np.argmax(bad))})")
    if faces.min() < 0 or faces.max() >= positions.shape[0]:
        raise InputError(f"face indices out of range [0, {positions.shape[0]})")
    if faces.shape[0] > max_triangles:
        raise InputError(f"{faces.shape[0]} triangles exceed the limit of {max_triangles} (max_input_triangles)")


def lexicographic_order(keys: np.ndarray) -> np.ndarray:
    """The stable permutation sorting the rows of ``keys`` ((n, 3) non-negative int64)
    lexicographically: np.lexsort((keys[:, 2], keys[:, 1], keys[:, 0])), computed as one 1-D
    sort of the rows' leading bits with the row number in the low bits, then each run of equal
    leading bits (rare: points in one thin slab) put in order by a compiled pass."""
    from .kernels import fix_prefix_runs

    n = keys.shape[0]
    if n == 0 or keys.min() < 0:  # (a cell index beyond int64 wrapped around)
        return np.lexsort((keys[:, 2], keys[:, 1], keys[:, 0])) if n else np.zeros(0, np.int64)
    bits = [int(s).bit_length() for s in bounds(keys)[1]]
    index_bits = max(1, (n - 1).bit_length())
    shift = max(0, sum(bits) + index_bits - 63)  # leading bits of the concatenated key dropped
    prefix = np.zeros(n, np.int64)
    low = 0  # bit position of this axis' lowest bit in the concatenated key
    for c in (2, 1, 0):
        if low >= shift:
            prefix |= keys[:, c] << (low - shift)
        elif shift - low < 63:
            prefix |= keys[:, c] >> (shift - low)
        low += bits[c]
    composite = np.sort((prefix << index_bits) | np.arange(n, dtype=np.int64))
    order = composite & ((1 << index_bits) - 1)
    if shift:
        long_runs = fix_prefix_runs(order, composite >> index_bits, keys)
        for a, b in long_runs:
            run = order[a:b]  # in index order already: lexsort's stability keeps it for ties
            order[a:b] = run[np.lexsort((keys[run, 2], keys[run, 1], keys[run, 0]))]
    return order


def weld_vertices(positions: np.ndarray, faces: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices that fall in the same cell of a grid of size ``tolerance``, and
    cells whose first vertices are closer than ``tolerance``.

    Returns (positions, faces) with the first vertex of each merged group of cells kept, the
    cells in lexicographic order of their integer coordinates (as np.unique(axis=0) orders them).
    The second step matters: copies of one seam vertex carrying float noise (1e-9 apart,
    far below the tolerance) land on both sides of a cell wall for a fraction ~noise /
    tolerance of the vertices, which left cracks in a welded soup (tests/hard_cases.py
    ``near_duplicate_vertices``: 1 of 162 vertices stayed split, 4 open edges, not
    watertight). Two points within ``tolerance`` lie in neighbouring cells (each axis within 1),
    and at most one first vertex per cell means at most 26 neighbours each, so the pair search
    (mesh_kernels.neighbour_pairs, the distance test of cKDTree.query_pairs) stays linear even
    when millions of vertices coincide.
    """
    first, inverse = weld_map(positions, tolerance)
    return positions[first], inverse[faces]


def weld_map(positions: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """weld_vertices as indices: (first, inverse), the kept vertex of each group and each
    vertex's group, so that the welded mesh is (positions[first], inverse[faces])."""
    first, inverse, _ = _weld(positions, tolerance)
    return first, inverse


def _weld(positions: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(first, inverse, positions[first])."""
    if tolerance <= 0:
        _, first, inverse = np.unique(positions, axis=0, return_index=True, return_inverse=True)
        return first, inverse.reshape(-1), positions[first]
    from .kernels import cell_runs, grid_cells, neighbour_pairs

    positions = np.ascontiguousarray(positions, dtype=np.float64)
    origin = bounds(positions)[0]
    keys = grid_cells(positions, origin, float(tolerance))
    order = lexicographic_order(keys)
    inverse = np.empty(keys.shape[0], np.int64)
    first = cell_runs(order, keys, inverse)
    del keys, order
    welded = positions[first]
    if first.shape[0] > 1:
        # the first vertices' cells again, from their positions (the same arithmetic, read in order)
        pairs = neighbour_pairs(grid_cells(welded, origin, float(tolerance)), welded - origin, tolerance ** 2)
        if pairs.shape[0]:
            from .topology import connected_labels

            _, label = connected_labels(first.shape[0], pairs[:, 0], pairs[:, 1])
            # labels are numbered in order of first appearance, so each group keeps its first cell
            _, group_first = np.unique(label, return_index=True)
            first, inverse, welded = first[group_first], label[inverse], welded[group_first]
    return first, inverse, welded


def triangle_areas(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of each face, (m,) float64; coordinates re-centred first so large offsets keep precision."""
    p = positions - positions.mean(axis=0)
    tri = p[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def drop_bad_faces(positions: np.ndarray, faces: np.ndarray, min_area: float) -> tuple[np.ndarray, int, int]:
    """Remove faces with a repeated index or area <= min_area (``triangle_areas``), then
    duplicated faces.

    Duplicates are the same vertex set in either winding; the first occurrence stays, and the
    faces keep their order. Returns (faces, n_degenerate, n_duplicate).
    """
    from .kernels import welded_faces

    identity = np.arange(positions.shape[0], dtype=np.int64)
    faces, degenerate = welded_faces(identity, np.ascontiguousarray(faces, dtype=np.int64),
                                     _recentred(positions), float(min_area))
    return _drop_flagged_and_duplicates(faces, degenerate, positions.shape[0])[:3]


def _recentred(positions: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(positions - positions.mean(axis=0), dtype=np.float64)  # as triangle_areas


def _drop_flagged_and_duplicates(faces: np.ndarray, degenerate: np.ndarray, n_vertices: int,
                                 want_rows: bool = False) -> tuple[np.ndarray, int, int, np.ndarray | None]:
    """(kept faces, n_degenerate, n_duplicate, rows): rows, when ``want_rows``, the index in
    ``faces`` of each kept face (what carries per-face data along), else None."""
    kept = faces[~degenerate] if degenerate.any() else faces
    rows = (np.flatnonzero(~degenerate) if degenerate.any() else np.arange(faces.shape[0])) if want_rows else None
    candidates = _shared_vertex_sets(kept, n_vertices)
    n_duplicate = 0
    if candidates.shape[0]:
        sub = np.sort(kept[candidates], axis=1)
        _, first = np.unique(row_keys(sub, int(n_vertices)), return_index=True)
        duplicate = np.ones(candidates.shape[0], dtype=bool)
        duplicate[first] = False  # np.unique's first index is the earliest occurrence
        n_duplicate = int(duplicate.sum())
        if n_duplicate:
            keep = np.ones(kept.shape[0], dtype=bool)
            keep[candidates[duplicate]] = False
            kept = kept[keep]
            if want_rows:
                rows = rows[keep]
    return kept, int(degenerate.sum()), n_duplicate, rows


def _shared_vertex_sets(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Indices of the faces whose vertex-set hash (kernels.face_hashes) another face shares: the
    only candidates for faces on the same vertex set (hashes can collide: callers compare the sets)."""
    from .kernels import face_hashes, repeated_values

    hashes = face_hashes(faces, int(n_vertices))
    shared = repeated_values(np.sort(hashes))
    return np.flatnonzero(np.isin(hashes, shared)) if shared.shape[0] else np.zeros(0, dtype=np.int64)


def back_to_back_faces(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(m,) bool: the faces of every vertex set that occurs exactly twice, once in each winding
    (both faces of such a pair are flagged).

    Such a pair is a sheet of zero thickness: a collapse that folds a thin fin leaves one, and
    dropping only one face of it (as drop_bad_faces does with duplicates) leaves a non-manifold
    edge and a hole. A face that repeats a vertex is never flagged."""
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    out = np.zeros(faces.shape[0], dtype=bool)
    candidates = _shared_vertex_sets(faces, n_vertices)
    if candidates.shape[0] == 0:
        return out
    sub = faces[candidates]
    proper = (sub[:, 0] != sub[:, 1]) & (sub[:, 1] != sub[:, 2]) & (sub[:, 0] != sub[:, 2])
    candidates, sub = candidates[proper], sub[proper]
    _, group, count = np.unique(row_keys(np.sort(sub, axis=1), int(n_vertices)), return_inverse=True,
                                return_counts=True)
    group = group.reshape(-1)
    # winding of (a, b, c) against its sorted order: +1 when an even permutation of it
    a, b, c = sub[:, 0], sub[:, 1], sub[:, 2]
    even = ((a < b) & (b < c)) | ((b < c) & (c < a)) | ((c < a) & (a < b))
    winding = np.where(even, 1.0, -1.0)
    opposite = (count[group] == 2) & (np.bincount(group, weights=winding)[group] == 0.0)
    out[candidates[opposite]] = True
    return out


def drop_unreferenced(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    used = used_rows(positions.shape[0], faces)
    remap = np.cumsum(used) - 1
    return positions[used], remap[faces], int((~used).sum())


def clean_mesh(positions: np.ndarray, faces: np.ndarray, max_triangles: int = C.MAX_INPUT_TRIANGLES,
               appearance=None) -> tuple[Mesh, HygieneReport]:
    """Validate and clean raw arrays; return the clean mesh and what was done.

    appearance: a mesh.appearance.Appearance whose corners are row for row ``faces``; the clean
    mesh carries it with the faces it keeps (the welding never touches it: each corner keeps its
    own input vertex's colour and UV)."""
    positions = np.asarray(positions, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    validate_arrays(positions, faces, max_triangles)
    diagonal = math.hypot(*extent(positions))  # no overflow / underflow on the way
    if diagonal == 0.0:
        raise InputError("all vertices coincide (bounding box diagonal is 0)")
    if not MIN_EXTENT <= diagonal <= MAX_EXTENT:
        raise InputError(f"the mesh spans {diagonal:.3g} units (bounding box diagonal), outside the supported "
                         f"{MIN_EXTENT:g} .. {MAX_EXTENT:g}: rescale the input")
    from .kernels import edge_scan, halfedge_keys, welded_faces

    n_in_v, n_in_f = positions.shape[0], faces.shape[0]
    first, inverse, welded_pos = _weld(positions, C.WELD_TOLERANCE_REL * diagonal)
    if welded_pos.shape[0] == n_in_v:  # nothing merged: input vertex v is welded vertex inverse[v]
        recentred = np.ascontiguousarray(positions - welded_pos.mean(axis=0))
    else:
        recentred = _recentred(welded_pos)[inverse]
    welded, degenerate = welded_faces(inverse, faces, recentred, (C.ZERO_AREA_REL * diagonal) ** 2)
    del recentred
    good_faces, n_degenerate, n_duplicate, rows = _drop_flagged_and_duplicates(
        welded, degenerate, welded_pos.shape[0], want_rows=appearance is not None)
    del welded, degenerate, inverse
    if good_faces.shape[0] == 0:
        raise InputError("no faces left after removing degenerate ones")
    bits = max(1, (welded_pos.shape[0] - 1).bit_length())
    if 2 * bits + 1 > 63:
        raise InputError(f"{welded_pos.shape[0]} vertices: more than the hygiene's 2^31")
    boundary, non_manifold, inconsistent, components, used = edge_scan(
        np.sort(halfedge_keys(good_faces, bits)), bits, welded_pos.shape[0])
    boundary, non_manifold, inconsistent, components = int(boundary), int(non_manifold), int(inconsistent), int(components)
    if used.all():
        clean_pos, clean_faces, n_unref = welded_pos, good_faces, 0
    else:
        clean_pos, clean_faces, n_unref = drop_unreferenced(welded_pos, good_faces)
    # Closed: every edge has exactly two faces, using it in opposite directions (an edge used
    # twice in the same direction means neighbouring faces disagree on winding). On a mesh
    # cleaned as above (no repeated-index, no duplicated faces, every vertex used) that is
    # manifold3d's verdict too (is_watertight; tests/test_mesh_fast.py compares them on open,
    # pinched, non-manifold, mis-wound, sliver and real meshes): its constructor fails only on
    # an unpaired half-edge and, in the version pinned, does not collapse short edges or
    # slivers, and building a Manifold is far slower than the whole hygiene.
    watertight = boundary == 0 and non_manifold == 0 and inconsistent == 0
    warnings = []
    if boundary:
        warnings.append(f"{boundary} open boundary edges")
    if non_manifold:
        warnings.append(f"{non_manifold} non-manifold edges")
    if inconsistent:
        warnings.append(f"{inconsistent} edges with inconsistent winding")
    report = HygieneReport(
        input_vertices=n_in_v,
        input_triangles=n_in_f,
        welded_vertices=n_in_v - welded_pos.shape[0],
        dropped_degenerate_faces=n_degenerate,
        dropped_duplicate_faces=n_duplicate,
        dropped_unreferenced_vertices=n_unref,
        boundary_edges=boundary,
        non_manifold_edges=non_manifold,
        inconsistent_winding_edges=inconsistent,
        components=components,
        watertight=bool(watertight),
        warnings=tuple(warnings),
    )
    return Mesh(clean_pos, clean_faces, None if appearance is None else appearance.take_faces(rows)), report


