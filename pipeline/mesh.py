"""Load a triangle mesh and make it clean enough for every later stage.

Hygiene follows the order the native libraries need: reject non-finite input,
weld duplicated vertices, then drop degenerate (repeated-index or zero-area) and
duplicated faces — pymeshlab's quadric collapse segfaults on collapsed faces —
and report what remains non-manifold or open. Edge valences are counted here
directly because manifold3d may silently drop faces it cannot use; manifold3d is
asked only the yes/no watertight question.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import constants as C
from .errors import InputError

SUPPORTED_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".gltf", ".glb")
# Supported bbox diagonal of an input, object units. Every stage scales to unit size where its
# library is not scale-invariant, so a mesh scaled by 2^-100 .. 2^100 bakes bit-identical maps
# (tests/test_stability.py); far beyond (~1e+-150) float64 squared lengths leave their range,
# every face looks degenerate or the height map overflows, so such input is refused up front.
MIN_EXTENT, MAX_EXTENT = 1e-30, 1e30


@dataclass(frozen=True)
class Mesh:
    """An indexed triangle mesh.

    positions: (n, 3) float64, object units, Y up.
    faces: (m, 3) int64 indices into positions, counter-clockwise = front.
    """

    positions: np.ndarray
    faces: np.ndarray

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.positions.shape[0])

    def bbox_diagonal(self) -> float:
        if self.n_vertices == 0:
            return 0.0
        return float(np.linalg.norm(self.positions.max(0) - self.positions.min(0)))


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


# ---------------------------------------------------------------- loading
def read_mesh_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read positions (n,3) and triangle faces (m,3) from any supported format.

    Polygons are fan-triangulated by the reader; multi-mesh files (glTF scenes)
    are flattened with their node transforms applied.
    """
    path = Path(path)
    if path.name.endswith(".*"):
        raise InputError(f"no input file {path.name[:-2]}.{{{','.join(s[1:] for s in SUPPORTED_SUFFIXES)}}} in {path.parent}")
    if path.exists() and not path.is_file():
        kind = "a folder" if path.is_dir() else "a pipe, socket or device"
        raise InputError(f"not a regular file: {path} is {kind}")
    if not path.is_file():
        raise InputError(f"file not found: {path}")
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise InputError(f"unsupported format '{path.suffix}' (expected one of {', '.join(SUPPORTED_SUFFIXES)})")
    size = path.stat().st_size
    if size == 0:
        raise InputError(f"file is empty: {path.name}")
    declared = peek_triangle_count(path) if path.suffix.lower() == ".stl" else None
    if declared is not None and size < 84 + 50 * declared:
        # trimesh would retry it as ASCII STL and fail with an unrelated error (a missing text-encoding module)
        raise InputError(f"{path.name} is truncated: its binary STL header declares {declared} triangles "
                         f"({84 + 50 * declared} bytes), the file has {size}")
    from .readers import read_fast

    fast = read_fast(path)  # binary PLY / STL with numpy; None: trimesh reads it
    if fast is not None:
        return fast
    import trimesh  # pure-Python readers: a corrupt file raises instead of crashing the process

    try:
        loaded = trimesh.load(str(path), force="mesh", process=False, skip_materials=True)
    except Exception as exc:  # every reader has its own exception types
        raise InputError(f"cannot read {path.name}: {type(exc).__name__}: {exc}".rstrip(": ")) from None
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    if faces.ndim != 2 or (faces.size and faces.shape[1] != 3):
        raise InputError(f"{path.name}: expected triangles, got faces of shape {faces.shape}")
    return vertices.reshape(-1, 3), faces.reshape(-1, 3)


def to_y_up(positions: np.ndarray, up_axis: str) -> np.ndarray:
    """Rotate so that the input's up axis becomes +Y (right-handed, no mirroring)."""
    if up_axis == "Y":
        return positions
    if up_axis == "Z":  # (x, y, z) -> (x, z, -y): a +90° rotation about X
        return np.stack([positions[:, 0], positions[:, 2], -positions[:, 1]], axis=1)
    raise InputError(f"unknown up axis '{up_axis}'")


def peek_triangle_count(path: Path) -> int | None:
    """Face count from the file header (PLY, OFF, binary STL) without reading the body; None if unknown.

    Lets an absurd input be refused before it is loaded into memory.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():  # a FIFO named like a mesh would block open() forever; read_mesh_file reports it
        return None
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return None
    if suffix == ".ply" and head.startswith(b"ply"):
        for line in head.split(b"\n"):
            parts = line.split()
            if len(parts) == 3 and parts[0] == b"element" and parts[1] == b"face" and parts[2].isdigit():
                return int(parts[2])
            if line.strip() == b"end_header":
                break
    elif suffix == ".off":
        lines = [l for l in head.split(b"\n") if l.strip() and not l.lstrip().startswith(b"#")]
        first = lines[0].split() if lines else []
        counts = first[1:] if first and first[0].endswith(b"OFF") and len(first) > 1 else (lines[1].split() if len(lines) > 1 else [])
        if len(counts) >= 2 and counts[1].isdigit():
            return int(counts[1])
    elif suffix == ".stl" and len(head) >= 84 and not head[:5].lower() == b"solid":
        return int(np.frombuffer(head[80:84], dtype="<u4")[0])
    return None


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


# ---------------------------------------------------------------- hygiene
def lexicographic_order(keys: np.ndarray) -> np.ndarray:
    """The stable permutation sorting the rows of ``keys`` ((n, 3) non-negative int64)
    lexicographically: np.lexsort((keys[:, 2], keys[:, 1], keys[:, 0])), computed as one 1-D
    sort of the rows' leading bits with the row number in the low bits, then each run of equal
    leading bits (rare: points in one thin slab) put in order by a compiled pass."""
    from .mesh_kernels import fix_prefix_runs

    n = keys.shape[0]
    if n == 0 or keys.min() < 0:  # (a cell index beyond int64 wrapped around)
        return np.lexsort((keys[:, 2], keys[:, 1], keys[:, 0])) if n else np.zeros(0, np.int64)
    bits = [int(s).bit_length() for s in keys.max(axis=0)]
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
    from .mesh_kernels import cell_runs, grid_cells, neighbour_pairs

    positions = np.ascontiguousarray(positions, dtype=np.float64)
    origin = positions.min(axis=0)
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
            from scipy.sparse import coo_matrix
            from scipy.sparse.csgraph import connected_components

            n = first.shape[0]
            graph = coo_matrix((np.ones(pairs.shape[0], np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
            _, label = connected_components(graph, directed=False)
            # labels are numbered in order of first appearance, so each group keeps its first cell
            _, group_first = np.unique(label, return_index=True)
            first, inverse, welded = first[group_first], label[inverse], welded[group_first]
    return first, inverse, welded


def triangle_areas(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of each face, (m,) float64; coordinates re-centred first so large offsets keep precision."""
    p = positions - positions.mean(axis=0)
    tri = p[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def row_keys(rows: np.ndarray, base: int) -> np.ndarray:
    """Encode rows of small non-negative ints as one int64 each (np.unique on 1-D keys avoids its slow axis=0 path).

    Falls back to a void view when base ** width would overflow int64.
    """
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    if float(base) ** rows.shape[1] < 2.0**62:
        key = np.zeros(rows.shape[0], dtype=np.int64)
        for col in range(rows.shape[1]):
            key = key * base + rows[:, col]
        return key
    return rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()


def drop_bad_faces(positions: np.ndarray, faces: np.ndarray, min_area: float) -> tuple[np.ndarray, int, int]:
    """Remove faces with a repeated index or area <= min_area (``triangle_areas``), then
    duplicated faces.

    Duplicates are the same vertex set in either winding; the first occurrence stays, and the
    faces keep their order. Returns (faces, n_degenerate, n_duplicate).
    """
    from .mesh_kernels import welded_faces

    identity = np.arange(positions.shape[0], dtype=np.int64)
    faces, degenerate = welded_faces(identity, np.ascontiguousarray(faces, dtype=np.int64),
                                     _recentred(positions), float(min_area))
    return _drop_flagged_and_duplicates(faces, degenerate, positions.shape[0])


def _recentred(positions: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(positions - positions.mean(axis=0), dtype=np.float64)  # as triangle_areas


def _drop_flagged_and_duplicates(faces: np.ndarray, degenerate: np.ndarray, n_vertices: int) -> tuple[np.ndarray, int, int]:
    from .mesh_kernels import face_hashes, repeated_values

    kept = faces[~degenerate] if degenerate.any() else faces
    hashes = face_hashes(kept, int(n_vertices))
    shared = repeated_values(np.sort(hashes))  # equal hashes: the only candidates for duplicates
    n_duplicate = 0
    if shared.shape[0]:
        candidates = np.flatnonzero(np.isin(hashes, shared))
        sub = np.sort(kept[candidates], axis=1)
        _, first = np.unique(row_keys(sub, int(n_vertices)), return_index=True)
        duplicate = np.ones(candidates.shape[0], dtype=bool)
        duplicate[first] = False  # np.unique's first index is the earliest occurrence
        n_duplicate = int(duplicate.sum())
        if n_duplicate:
            keep = np.ones(kept.shape[0], dtype=bool)
            keep[candidates[duplicate]] = False
            kept = kept[keep]
    return kept, int(degenerate.sum()), n_duplicate


def drop_unreferenced(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    used = np.zeros(positions.shape[0], dtype=bool)
    used[faces.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    return positions[used], remap[faces], int((~used).sum())


@dataclass(frozen=True)
class EdgeTopology:
    """Undirected edges of a triangle mesh with their valence.

    edges: (e, 2) sorted vertex pairs; valence: (e,) faces per edge;
    face_edges: (m, 3) edge index of each face's edge (corner i -> i+1);
    same_direction: (e,) count of faces using the edge as (lo, hi) minus those using (hi, lo).
    """

    edges: np.ndarray
    valence: np.ndarray
    face_edges: np.ndarray
    same_direction: np.ndarray


def edge_topology(faces: np.ndarray) -> EdgeTopology:
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    lo_hi = np.sort(directed, axis=1)
    forward = (directed[:, 0] == lo_hi[:, 0]).astype(np.int64) * 2 - 1
    n = int(faces.max()) + 1 if faces.size else 1
    _, first, inverse, valence = np.unique(row_keys(lo_hi, n), return_index=True, return_inverse=True, return_counts=True)
    edges = lo_hi[first]
    inverse = inverse.reshape(-1)
    same_direction = np.bincount(inverse, weights=forward, minlength=edges.shape[0]).astype(np.int64)
    return EdgeTopology(edges, valence, inverse.reshape(-1, 3), same_direction)


def count_components(n_vertices: int, faces: np.ndarray) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    ring = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(ring.shape[0]), (ring[:, 0], ring[:, 1])), shape=(n_vertices, n_vertices))
    used = np.zeros(n_vertices, dtype=bool)
    used[faces.reshape(-1)] = True
    n, labels = connected_components(graph, directed=False)
    return int(np.unique(labels[used]).shape[0])


def is_watertight(positions: np.ndarray, faces: np.ndarray) -> bool:
    """manifold3d's verdict: the mesh is a closed, oriented 2-manifold."""
    import manifold3d

    m = manifold3d.Mesh(
        vert_properties=np.ascontiguousarray(positions - positions.mean(axis=0), dtype=np.float32),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
    )
    try:
        solid = manifold3d.Manifold(m)
    except manifold3d.ManifoldError:  # raised instead of an error status by some manifold3d versions
        return False
    return solid.status() == manifold3d.Error.NoError and solid.num_tri() == faces.shape[0]


def clean_mesh(positions: np.ndarray, faces: np.ndarray, max_triangles: int = C.MAX_INPUT_TRIANGLES) -> tuple[Mesh, HygieneReport]:
    """Validate and clean raw arrays; return the clean mesh and what was done."""
    positions = np.asarray(positions, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    validate_arrays(positions, faces, max_triangles)
    diagonal = math.hypot(*(positions.max(0) - positions.min(0)))  # no overflow / underflow on the way
    if diagonal == 0.0:
        raise InputError("all vertices coincide (bounding box diagonal is 0)")
    if not MIN_EXTENT <= diagonal <= MAX_EXTENT:
        raise InputError(f"the mesh spans {diagonal:.3g} units (bounding box diagonal), outside the supported "
                         f"{MIN_EXTENT:g} .. {MAX_EXTENT:g}: rescale the input")
    from .mesh_kernels import edge_scan, halfedge_keys, welded_faces

    n_in_v, n_in_f = positions.shape[0], faces.shape[0]
    first, inverse, welded_pos = _weld(positions, C.WELD_TOLERANCE_REL * diagonal)
    if welded_pos.shape[0] == n_in_v:  # nothing merged: input vertex v is welded vertex inverse[v]
        recentred = np.ascontiguousarray(positions - welded_pos.mean(axis=0))
    else:
        recentred = _recentred(welded_pos)[inverse]
    welded, degenerate = welded_faces(inverse, faces, recentred, (C.ZERO_AREA_REL * diagonal) ** 2)
    del recentred
    good_faces, n_degenerate, n_duplicate = _drop_flagged_and_duplicates(welded, degenerate, welded_pos.shape[0])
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
    return Mesh(clean_pos, clean_faces), report


def _spread_bits_3d(x: np.ndarray) -> np.ndarray:
    """10-bit integers -> their bits spread three apart (x9 . . x8 . . ... x0): one Morton axis."""
    x = x.astype(np.int64) & 0x3FF
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    return (x | (x << 2)) & 0x09249249


def spatial_face_order(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Permutation of the faces along a Morton (Z-order) curve of their centroids on a 1024³ grid
    of the bbox (stable: ties keep the input order). The bake gathers hi-poly normals by hit
    triangle id texel after texel: neighbouring texels hit neighbouring triangles, which are then
    close in memory too. The order changes which triangle holds a face, not the surface."""
    f = np.asarray(faces, np.int64)
    if f.shape[0] < 2:
        return np.arange(f.shape[0])
    return np.argsort(morton_codes(np.asarray(positions, np.float64)[f].mean(axis=1)), kind="stable")


def morton_codes(points: np.ndarray) -> np.ndarray:
    """(k,) int64 Morton (Z-order) codes of (k,3) finite points on a 1024^3 grid of their bbox's cube."""
    c = np.asarray(points, np.float64)
    lo, hi = c.min(axis=0), c.max(axis=0)
    span = float((hi - lo).max())
    q = np.zeros_like(c, dtype=np.int64) if not span > 0 else np.floor((c - lo) / span * 1023.0).astype(np.int64)
    return _spread_bits_3d(q[:, 0]) | (_spread_bits_3d(q[:, 1]) << 1) | (_spread_bits_3d(q[:, 2]) << 2)


def spatially_ordered(mesh: Mesh) -> Mesh:
    """The same surface with its faces in spatial_face_order and its vertices renumbered in the
    order those faces first use them (vertices no face uses are left out): the bake's hi-poly.

    With the vertices in face order too, the passes that read a run of triangles' corners read
    nearby memory (the ray misses' closest points, their candidate pass, vertex compaction); the
    queries give the same triangles and barycentrics as on the unordered mesh."""
    from .kernels import compact_vertices

    faces = np.ascontiguousarray(mesh.faces[spatial_face_order(mesh.positions, mesh.faces)], dtype=np.int64)
    positions, faces = compact_vertices(np.ascontiguousarray(mesh.positions, dtype=np.float64), faces)
    return Mesh(positions, faces)


def available_memory() -> int | None:
    """Bytes the kernel says can be allocated without swapping (MemAvailable), or None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def load_memory_estimate(n_triangles: int) -> int:
    """Peak resident bytes load_mesh is expected to need for an input of n_triangles
    (constants.LOAD_BYTES_PER_TRIANGLE, LOAD_BYTES_FIXED: an upper bound of the peak, see there)."""
    return C.LOAD_BYTES_FIXED + C.LOAD_BYTES_PER_TRIANGLE * int(n_triangles)


def check_memory(name: str, n_triangles: int, available: int | None = None) -> None:
    """Raise InputError (one line) when loading n_triangles is estimated not to fit in memory."""
    available = available_memory() if available is None else available
    need = load_memory_estimate(n_triangles)
    if available is not None and need > available:
        raise InputError(f"{name}: {n_triangles} triangles need an estimated {need / 2**30:.1f} GiB to load, "
                         f"{available / 2**30:.1f} GiB of memory is available")


def load_mesh(path: Path, up_axis: str = "Y", max_triangles: int = C.MAX_INPUT_TRIANGLES) -> tuple[Mesh, HygieneReport]:
    """Read, convert to Y up, validate and clean one input file (refusing more than max_triangles,
    and inputs whose memory estimate exceeds the available memory: from the header's count
    before reading when the format has one, else after reading)."""
    path = Path(path)
    declared = peek_triangle_count(path)
    if declared is not None and declared > max_triangles:
        raise InputError(f"{path.name} declares {declared} faces, over the limit of {max_triangles} (max_input_triangles)")
    if declared is not None:
        check_memory(path.name, declared)
    positions, faces = read_mesh_file(path)
    if declared is None and faces.shape[0] <= max_triangles:
        check_memory(path.name, faces.shape[0])
    return clean_mesh(to_y_up(positions, up_axis), faces, max_triangles)
