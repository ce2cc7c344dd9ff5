"""Per-corner MikkTSpace tangent frames for triangle meshes.

Algorithm: M. S. Mikkelsen, "Simulation of Wrinkled Surfaces Revisited", MSc thesis,
University of Copenhagen, 2008, as implemented by his reference ``mikktspace.c``
(``genTangSpaceDefault``, angular threshold 180 degrees), which Blender (through its C++ port
``mikktspace.hh``), Unity, Unreal and glTF all use. This module is a vectorised numpy port of
that algorithm for triangles; the steps and their names follow the reference:

1. *Weld* (``GenerateSharedVerticesIndexList``): corners whose position, normal and uv have
   identical bit patterns are one MikkTSpace vertex.
2. *Degenerate triangles* (``DegenPrologue``): a triangle with two equal corner positions takes
   no part in steps 3-6.
3. *Triangle derivatives* (``InitTriInfo``, thesis eq. 18-19): un-normalised ``vOs`` / ``vOt``
   from position and uv differences; the orientation flag is ``signed uv area > 0``; ``vOs`` is
   normalised and multiplied by -1 on non-preserving triangles; a triangle whose uv area or
   derivative magnitudes fail ``NotZero`` is ``GROUP_WITH_ANY``.
4. *Neighbours* (``BuildNeighborsFast``): edges over welded vertices, paired greedily in triangle
   order with an unpaired, oppositely directed copy of the same edge.
5. *Groups* (``Build4RuleGroups`` / ``AssignRecur``): the corners around one welded vertex that
   are connected through shared edges and have the same orientation form a group; a
   ``GROUP_WITH_ANY`` triangle takes the orientation of the first group that reaches it.
6. *Tangent per group* (``EvalTspace``): the normalised sum over the group's good triangles of
   ``angle at the vertex * normalise(vOs projected onto the plane of the vertex normal)``, the
   angle measured between the two edges projected onto that plane; sign = +1 if the group is
   orientation preserving, else -1.
7. *Degenerate epilogue* (``DegenEpilogue``): a corner of a degenerate triangle copies the tangent
   of the first corner of a good triangle with the same welded vertex.

How the vectorisation stays exact: step 5's recursion is, for triangles whose orientation is
fixed, a connected-components problem over (corner, welded vertex, orientation) adjacency, solved
with ``mesh.topology.connected_labels``. Only ``GROUP_WITH_ANY`` triangles make the
reference order dependent (their orientation is decided by whichever group reaches them first);
those alone are resolved by a sequential walk that visits the components in the order
``Build4RuleGroups`` would seed them. Step 4's greedy pairing is vectorised for edges used by at
most two triangles and walked sequentially for the rare non-manifold ones.

Deviations, all deliberate:

- Arithmetic is float64 (the reference works in float32), so results agree with a float32 run to
  float32 rounding; decisions on the edge of a threshold (uv area exactly ~0) can differ.
- With a 180 degree threshold the reference's sub-group split (``fCosS > fThresCos``) can only
  exclude a member whose projected derivative is *exactly* antiparallel, where the outcome is
  float32 rounding noise; like Blender's port we give every corner of a group the group tangent.
- Where the reference leaves its default frame (tangent (1, 0, 0), sign -1: a corner that no
  group reached, or a degenerate corner with no matching good corner) or a zero vector (a group
  whose contributions cancel), we return a unit vector perpendicular to the normal (the x axis,
  or the y axis when the normal is near x, made orthogonal to the normal) so the result is never
  zero, NaN or non-orthogonal; its sign is +1, or the group's sign for a cancelled group.
- Quads are not handled (the pipeline is triangles only): the quad rules of the reference
  (``QUAD_ONE_DEGEN_TRI``, shortest-diagonal split, averaged quad corners) never apply.

Checked corner by corner against Blender 5.0.1's ``Mesh.calc_tangents`` by
``lopoly/bench/check_tangents_blender.py``, and against a literal loop transcription of the
reference in ``tests/test_tangents.py``.
"""
from __future__ import annotations

import numpy as np

from .. import constants as C
from ..errors import GeometryError
from ..mesh.weld import equal_rows

__all__ = [
    "mikktspace_tangents",
    "mikktspace_tangents_and_mask",
    "weld_corners",
    "degenerate_triangles",
    "triangle_derivatives",
    "build_neighbors",
    "build_groups",
    "perpendicular_unit",
]


# ---------------------------------------------------------------- small helpers
def _not_zero(x: np.ndarray) -> np.ndarray:
    """The reference's ``NotZero``: |x| > FLT_MIN, elementwise."""
    return np.abs(x) > C.MIKK_NOT_ZERO


def _normalize_if_not_zero(v: np.ndarray) -> np.ndarray:
    """(n,3) -> (n,3): ``v / |v|`` where the reference's ``VNotZero(v)`` holds, else ``v`` unchanged."""
    v = np.asarray(v, dtype=np.float64)
    nz = np.any(_not_zero(v), axis=-1)
    length = np.sqrt(np.einsum("ij,ij->i", v, v))
    out = v.copy()
    np.divide(v, length[:, None], out=out, where=nz[:, None] & (length[:, None] > 0))
    return out


def _project_normalize(n: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n,3), (n,3) -> (n,3): ``v - (n.v) n``, normalised where not zero (the reference's projection)."""
    d = np.einsum("ij,ij->i", n, v)
    return _normalize_if_not_zero(v - d[:, None] * n)


def perpendicular_unit(normals: np.ndarray) -> np.ndarray:
    """(n,3) float64 -> (n,3) float64 unit vectors perpendicular to each normal.

    The x axis made orthogonal to the (normalised) normal, or the y axis when the normal is within
    45 degrees of x. A zero normal gets the x axis. Used wherever MikkTSpace has no tangent to give.
    """
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    len_sq = np.einsum("ij,ij->i", n, n)
    ok = len_sq > C.NORMAL_EPS_SQ
    nhat = np.zeros_like(n)
    nhat[ok] = n[ok] / np.sqrt(len_sq[ok])[:, None]
    x = -nhat[:, 0:1] * nhat
    x[:, 0] += 1.0
    y = -nhat[:, 1:2] * nhat
    y[:, 1] += 1.0
    x_sq = np.einsum("ij,ij->i", x, x)
    t = np.where((x_sq >= C.TANGENT_FALLBACK_MIN_SQ)[:, None], x, y)
    return t / np.sqrt(np.einsum("ij,ij->i", t, t))[:, None]


# ---------------------------------------------------------------- step 1-2
def weld_corners(corner_positions: np.ndarray, corner_normals: np.ndarray, corner_uvs: np.ndarray) -> np.ndarray:
    """MikkTSpace vertex identity of every corner.

    corner_positions (m,3,3), corner_normals (m,3,3), corner_uvs (m,3,2), float64.
    Returns (m,3) int64: equal ids exactly where the 8 floats (position, normal, uv) have identical
    bit patterns, as the reference's hash-and-compare weld does (so -0.0 and +0.0 differ).
    """
    m = corner_positions.shape[0]
    attrs = np.concatenate(
        [corner_positions.reshape(-1, 3), corner_normals.reshape(-1, 3), corner_uvs.reshape(-1, 2)], axis=1
    )
    bits = np.ascontiguousarray(attrs, dtype=np.float64).view(np.uint64)  # (3m, 8)
    return equal_rows(bits)[0].reshape(m, 3)


def degenerate_triangles(corner_positions: np.ndarray) -> np.ndarray:
    """(m,3,3) float64 -> (m,) bool: two corner positions compare equal (the reference's ``MARK_DEGENERATE``)."""
    p = corner_positions
    return (
        np.all(p[:, 0] == p[:, 1], axis=1) | np.all(p[:, 0] == p[:, 2], axis=1) | np.all(p[:, 1] == p[:, 2], axis=1)
    )


# ---------------------------------------------------------------- step 3
def triangle_derivatives(
    corner_positions: np.ndarray, corner_uvs: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First-order derivatives of each triangle (the reference's ``InitTriInfo``).

    corner_positions (k,3,3) float64, corner_uvs (k,3,2) float64.
    Returns ``(vOs, orient, group_with_any)``:
      vOs (k,3) float64 -- d(position)/du normalised and multiplied by -1 on non-preserving
        triangles (so it points along d/du either way), zero where the uv area or |vOs| is zero;
      orient (k,) bool -- signed uv area > 0 (orientation preserving);
      group_with_any (k,) bool -- uv area or a derivative magnitude fails ``NotZero``: the
        triangle adds nothing to tangents and adopts the orientation of the group that reaches it.
    """
    p, t = corner_positions, corner_uvs
    d1 = p[:, 1] - p[:, 0]
    d2 = p[:, 2] - p[:, 0]
    t21 = t[:, 1] - t[:, 0]
    t31 = t[:, 2] - t[:, 0]
    area = t21[:, 0] * t31[:, 1] - t21[:, 1] * t31[:, 0]  # fSignedAreaSTx2
    v_os = t31[:, 1:2] * d1 - t21[:, 1:2] * d2  # eq. 18
    v_ot = -t31[:, 0:1] * d1 + t21[:, 0:1] * d2  # eq. 19
    orient = area > 0
    area_ok = _not_zero(area)
    len_os = np.sqrt(np.einsum("ij,ij->i", v_os, v_os))
    len_ot = np.sqrt(np.einsum("ij,ij->i", v_ot, v_ot))
    scale = np.zeros_like(len_os)
    write = area_ok & _not_zero(len_os)
    scale[write] = np.where(orient[write], 1.0, -1.0) / len_os[write]
    vos = v_os * scale[:, None]
    abs_area = np.where(area_ok, np.abs(area), 1.0)
    mag_s = len_os / abs_area
    mag_t = len_ot / abs_area
    good = area_ok & _not_zero(mag_s) & _not_zero(mag_t)
    return vos, orient, ~good


# ---------------------------------------------------------------- step 4
def build_neighbors(welded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge neighbours over welded vertices (the reference's ``BuildNeighborsFast``).

    welded (k,3) int64: welded vertex ids of non-degenerate triangles (three distinct ids each).
    Edge e of triangle t runs from corner e to corner (e+1)%3. Returns ``(nb, nb_edge)``, both
    (k,3) int64: the triangle paired across edge e (-1 if none) and that triangle's edge index.
    Pairing is greedy in triangle order: an edge takes the first later, still unpaired copy of the
    same undirected edge that runs the opposite way, so inconsistently wound and surplus
    (non-manifold) copies stay unpaired exactly as in the reference.
    """
    k = welded.shape[0]
    nb = np.full((k, 3), -1, dtype=np.int64)
    nb_edge = np.full((k, 3), -1, dtype=np.int64)
    if k == 0:
        return nb, nb_edge
    a = welded.reshape(-1)
    b = np.roll(welded, -1, axis=1).reshape(-1)
    n_vert = int(welded.max()) + 1
    key = np.minimum(a, b) * n_vert + np.maximum(a, b)
    order = np.argsort(key, kind="stable")  # entries are generated in triangle order
    sk = key[order]
    start = np.flatnonzero(np.r_[True, sk[1:] != sk[:-1]])
    count = np.diff(np.r_[start, sk.size])

    # edges used exactly twice: pair when oppositely directed
    two = start[count == 2]
    p, q = order[two], order[two + 1]
    opposite = (a[p] == b[q]) & (b[p] == a[q])
    p, q = p[opposite], q[opposite]
    nb.reshape(-1)[p] = q // 3
    nb_edge.reshape(-1)[p] = q % 3
    nb.reshape(-1)[q] = p // 3
    nb_edge.reshape(-1)[q] = p % 3

    # edges used three or more times: the reference's greedy scan, entry by entry
    flat_nb = nb.reshape(-1)
    flat_edge = nb_edge.reshape(-1)
    for s, c in zip(start[count > 2].tolist(), count[count > 2].tolist()):
        entries = order[s : s + c].tolist()
        for i, ea in enumerate(entries):
            if flat_nb[ea] != -1:
                continue
            for eb in entries[i + 1 :]:
                if flat_nb[eb] == -1 and a[ea] == b[eb] and b[ea] == a[eb]:
                    flat_nb[ea], flat_edge[ea] = eb // 3, eb % 3
                    flat_nb[eb], flat_edge[eb] = ea // 3, ea % 3
                    break
    return nb, nb_edge


# ---------------------------------------------------------------- step 5
def _corner_links(nb: np.ndarray, nb_edge: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat corner index pairs (c, c') meeting at the same welded vertex across a paired edge.

    Edge e of t joins t's corner e to the neighbour's corner (f+1)%3 and t's corner (e+1)%3 to
    the neighbour's corner f, f = nb_edge[t, e]. Every link appears once from each side.
    """
    t, e = np.nonzero(nb >= 0)
    u, f = nb[t, e], nb_edge[t, e]
    src = np.concatenate([3 * t + e, 3 * t + (e + 1) % 3])
    dst = np.concatenate([3 * u + (f + 1) % 3, 3 * u + f])
    return src, dst


def _fixed_orientation_components(
    src: np.ndarray, dst: np.ndarray, orient: np.ndarray, group_with_any: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Groups as they would be without ``GROUP_WITH_ANY`` triangles.

    src, dst: corner links from :func:`_corner_links`; orient, group_with_any (k,) bool.
    For a triangle whose orientation is fixed, ``AssignRecur`` takes exactly the corners linked
    to the seed through same-orientation good corners, i.e. a connected component. Returns
    (3k,) int64 component of each good corner (-1 on ``GROUP_WITH_ANY`` corners) and (c,) bool
    orientation of each component.
    """
    from ..mesh.topology import connected_labels

    n_c = 3 * orient.size
    good_c = ~np.repeat(group_with_any, 3)
    orient_c = np.repeat(orient, 3)
    keep = good_c[src] & good_c[dst] & (orient_c[src] == orient_c[dst])
    _, label = connected_labels(n_c, src[keep], dst[keep])
    comp = np.full(n_c, -1, dtype=np.int64)
    uniq, comp[good_c] = np.unique(label[good_c], return_inverse=True)
    comp_orient = np.zeros(uniq.size, dtype=bool)
    comp_orient[comp[good_c]] = orient_c[good_c]
    return comp, comp_orient


def _walk_group_with_any(
    comp: np.ndarray,
    comp_orient: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    nb: np.ndarray,
    nb_edge: np.ndarray,
    group_with_any: np.ndarray,
) -> np.ndarray:
    """Add ``GROUP_WITH_ANY`` corners to groups exactly as the sequential reference does.

    A ``GROUP_WITH_ANY`` triangle takes the orientation of the first group that reaches any of
    its corners, and lets that group through to further triangles around the vertex, so it can
    merge components. Components are atomic (AssignRecur always takes all of one) and only those
    linked to a ``GROUP_WITH_ANY`` corner are affected, so only those are walked, in the order
    ``Build4RuleGroups`` seeds them (smallest corner index). Within one group's walk the order
    does not matter: a group touches one corner per triangle (the one at its vertex).
    Returns (3k,) int64: the seed component labelling each corner's group, -1 if none reached it.
    """
    n_c = comp.size
    gwa_c = np.repeat(group_with_any, 3)
    to_gwa = ~gwa_c[src] & gwa_c[dst]
    adj_comp, adj_gwa = comp[src[to_gwa]], dst[to_gwa]
    if adj_comp.size == 0:  # no group reaches a GROUP_WITH_ANY corner
        return comp
    srt = np.argsort(adj_comp, kind="stable")
    adj_comp, adj_gwa = adj_comp[srt], adj_gwa[srt]
    cut = np.flatnonzero(np.r_[True, adj_comp[1:] != adj_comp[:-1]])
    gwa_of_comp = {c: g.tolist() for c, g in zip(adj_comp[cut].tolist(), np.split(adj_gwa, cut[1:]))}
    seed = np.full(comp_orient.size, n_c, dtype=np.int64)
    np.minimum.at(seed, comp[~gwa_c], np.flatnonzero(~gwa_c))
    walk = sorted(gwa_of_comp, key=lambda c: seed[c])

    # AssignRecur's two neighbours of each corner around its vertex: across edge i (L) and
    # across edge i-1 (R), as flat corner indices of the neighbour triangle (-1: none)
    nb_r, nb_edge_r = nb[:, [2, 0, 1]], nb_edge[:, [2, 0, 1]]
    nbr_l = np.where(nb >= 0, 3 * nb + (nb_edge + 1) % 3, -1).reshape(-1).tolist()
    nbr_r = np.where(nb_r >= 0, 3 * nb_r + nb_edge_r, -1).reshape(-1).tolist()

    gwa_t = group_with_any.tolist()
    comp_l, comp_orient_l = comp.tolist(), comp_orient.tolist()
    cg = comp.tolist()  # group label per corner, = seed component
    tri_orient = [None] * group_with_any.size  # decided orientation of GROUP_WITH_ANY triangles
    merged_into = list(range(comp_orient.size))
    done = [False] * comp_orient.size
    for c0 in walk:
        if done[c0]:
            continue
        done[c0] = True
        o = comp_orient_l[c0]
        stack = list(gwa_of_comp[c0])
        while stack:
            x = stack.pop()
            if cg[x] != -1:
                continue
            t = x // 3
            if tri_orient[t] is None:  # first group to reach it decides its orientation
                tri_orient[t] = o
            if tri_orient[t] != o:
                continue
            cg[x] = c0
            for y in (nbr_l[x], nbr_r[x]):
                if y < 0:
                    continue
                if gwa_t[y // 3]:
                    stack.append(y)
                    continue
                c2 = comp_l[y]
                if not done[c2] and comp_orient_l[c2] == o:
                    done[c2] = True
                    merged_into[c2] = c0
                    stack.extend(gwa_of_comp[c2])
    out = np.asarray(cg, dtype=np.int64)
    out[~gwa_c] = np.asarray(merged_into, dtype=np.int64)[out[~gwa_c]]
    return out


def build_groups(
    nb: np.ndarray, nb_edge: np.ndarray, orient: np.ndarray, group_with_any: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Tangent-space groups of corners (the reference's ``Build4RuleGroups`` / ``AssignRecur``).

    nb, nb_edge (k,3) int64 from :func:`build_neighbors`; orient, group_with_any (k,) bool from
    :func:`triangle_derivatives`. Returns ``(corner_group, group_orient)``: (k,3) int64 group id
    of each corner (-1 where no group reached a ``GROUP_WITH_ANY`` corner) and (g,) bool
    orientation of each group.
    """
    k = nb.shape[0]
    src, dst = _corner_links(nb, nb_edge)
    comp, comp_orient = _fixed_orientation_components(src, dst, orient, group_with_any)
    if group_with_any.any():
        comp = _walk_group_with_any(comp, comp_orient, src, dst, nb, nb_edge, group_with_any)
    assigned = comp >= 0
    uniq, inv = np.unique(comp[assigned], return_inverse=True)
    out = np.full(3 * k, -1, dtype=np.int64)
    out[assigned] = inv
    return out.reshape(k, 3), comp_orient[uniq]


# ---------------------------------------------------------------- step 6
def _corner_angles(p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(k,3,3) positions, (k,3,3) normals -> (k,3) angle at each corner between its two edges
    projected onto the plane of the corner normal (the reference's ``EvalTspace`` weight)."""
    prev = p[:, [2, 0, 1]] - p
    nxt = p[:, [1, 2, 0]] - p
    nf = n.reshape(-1, 3)
    v1 = _project_normalize(nf, prev.reshape(-1, 3))
    v2 = _project_normalize(nf, nxt.reshape(-1, 3))
    cos = np.clip(np.einsum("ij,ij->i", v1, v2), -1.0, 1.0)
    return np.arccos(cos).reshape(-1, 3)


def _group_tangents(
    p: np.ndarray, n: np.ndarray, vos: np.ndarray, group_with_any: np.ndarray, corner_group: np.ndarray, n_groups: int
) -> np.ndarray:
    """(g,3) float64: normalised angle-weighted sum of projected ``vOs`` over each group's good
    corners; a zero row where the sum fails ``VNotZero``."""
    good_c = np.repeat(~group_with_any, 3) & (corner_group.reshape(-1) >= 0)
    nf = n.reshape(-1, 3)[good_c]
    vf = np.repeat(vos, 3, axis=0)[good_c]
    w = _corner_angles(p, n).reshape(-1)[good_c]
    contrib = _project_normalize(nf, vf) * w[:, None]
    g = corner_group.reshape(-1)[good_c]
    acc = np.stack([np.bincount(g, weights=contrib[:, j], minlength=n_groups) for j in range(3)], axis=1)
    return _normalize_if_not_zero(acc)


# ---------------------------------------------------------------- public
def _check_inputs(corner_positions, corner_normals, corner_uvs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.asarray(corner_positions, dtype=np.float64)
    n = np.asarray(corner_normals, dtype=np.float64)
    t = np.asarray(corner_uvs, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (3, 3):
        raise GeometryError(f"corner_positions must be (m,3,3), got {p.shape}", stage="tangents")
    if n.shape != p.shape:
        raise GeometryError(f"corner_normals must be {p.shape}, got {n.shape}", stage="tangents")
    if t.shape != (p.shape[0], 3, 2):
        raise GeometryError(f"corner_uvs must be ({p.shape[0]},3,2), got {t.shape}", stage="tangents")
    for name, a in (("corner_positions", p), ("corner_normals", n), ("corner_uvs", t)):
        if not np.all(np.isfinite(a)):
            raise GeometryError(f"{name} holds non-finite values", stage="tangents")
    return p, n, t


def mikktspace_tangents(corner_positions: np.ndarray, corner_normals: np.ndarray, corner_uvs: np.ndarray) -> np.ndarray:
    """(m,3,3) float64 positions, (m,3,3) unit normals, (m,3,2) uvs per triangle corner -> (m,3,4) float64: xyz unit tangent, w = bitangent sign (+1/-1).

    See :func:`mikktspace_tangents_and_mask`, which this returns the first result of.
    """
    return mikktspace_tangents_and_mask(corner_positions, corner_normals, corner_uvs)[0]


def mikktspace_tangents_and_mask(
    corner_positions: np.ndarray, corner_normals: np.ndarray, corner_uvs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-corner MikkTSpace frames and where MikkTSpace actually defines them.

    Inputs as :func:`mikktspace_tangents`. Returns ``(frames, defined)``: frames (m,3,4) float64
    (xyz unit tangent, w = bitangent sign +1/-1) and defined (m,3) bool, False on the corners
    where the reference leaves its default frame ((1,0,0), sign -1) or a zero tangent and we
    return the perpendicular fallback instead (a zero-uv-area corner no group reached, a
    degenerate corner with no matching good corner, a group whose contributions cancel).

    Contract: what ``mikktspace.c`` ``genTangSpaceDefault`` returns through ``setTSpaceBasic`` for
    the same triangles, corner for corner, up to float32-vs-float64 rounding and the deliberate
    deviations listed in the module docstring. Corners are the unit: triangle i's corner j reads
    ``corner_*[i, j]`` and is written to ``result[i, j]``. UV origin is lower-left; the tangent
    points along d(position)/du and the shader's bitangent is ``w * cross(N, T)``.

    Preconditions: finite inputs (else :class:`GeometryError`); normals should be unit length
    (the projection assumes it, as the reference does). Any triangle list is accepted, including
    zero-area, zero-uv-area, non-manifold and inconsistently wound triangles.

    Guarantees: never NaN or Inf; ``|T| = 1``; ``T . N = 0`` to 1e-6 where N is unit;
    ``w`` is exactly +1.0 or -1.0. Welded corners (identical position, normal and uv bits) in
    the same group get bit-identical results, so a GPU vertex buffer can weld them.

    Not invariant to triangle order only where the reference is not: ``GROUP_WITH_ANY``
    (zero-uv-area) triangles, degenerate triangles copying "the first" matching corner, and
    edges shared by three or more triangles.
    """
    p, n, t = _check_inputs(corner_positions, corner_normals, corner_uvs)
    m = p.shape[0]
    out = np.zeros((m, 3, 4), dtype=np.float64)
    if m == 0:
        return out, np.zeros((0, 3), dtype=bool)
    with np.errstate(all="ignore"):
        welded = weld_corners(p, n, t)
        degen = degenerate_triangles(p)
        good = np.flatnonzero(~degen)
        pg, ng, tg, wg = p[good], n[good], t[good], welded[good]

        tangent_g = np.zeros((good.size, 3, 3))
        sign_g = np.ones((good.size, 3))
        found_g = np.zeros((good.size, 3), dtype=bool)
        if good.size:
            vos, orient, gwa = triangle_derivatives(pg, tg)
            nb, nb_edge = build_neighbors(wg)
            corner_group, group_orient = build_groups(nb, nb_edge, orient, gwa)
            gt = _group_tangents(pg, ng, vos, gwa, corner_group, group_orient.size)
            has = corner_group >= 0
            gid = corner_group[has]
            tangent_g[has] = gt[gid]
            sign_g[has] = np.where(group_orient[gid], 1.0, -1.0)
            found_g[has] = np.any(_not_zero(gt[gid]), axis=1)

        tangent = np.zeros((m, 3, 3))
        sign = np.ones((m, 3))
        found = np.zeros((m, 3), dtype=bool)
        tangent[good], sign[good], found[good] = tangent_g, sign_g, found_g

        # degenerate epilogue: copy from the first good corner with the same welded vertex
        bad = np.flatnonzero(degen)
        if bad.size and good.size:
            ids, first = np.unique(wg.reshape(-1), return_index=True)
            want = welded[bad].reshape(-1)
            pos = np.minimum(np.searchsorted(ids, want), ids.size - 1)
            hit = ids[pos] == want
            src = first[pos]
            tb = np.zeros((want.size, 3))
            sb = np.ones(want.size)
            fb = np.zeros(want.size, dtype=bool)
            tb[hit] = tangent_g.reshape(-1, 3)[src[hit]]
            sb[hit] = sign_g.reshape(-1)[src[hit]]
            fb[hit] = found_g.reshape(-1)[src[hit]]
            tangent[bad], sign[bad], found[bad] = tb.reshape(-1, 3, 3), sb.reshape(-1, 3), fb.reshape(-1, 3)

        # never zero, NaN or non-unit: anything the reference leaves unset gets a perpendicular
        tf, nf, ff = tangent.reshape(-1, 3), n.reshape(-1, 3), found.reshape(-1)
        length = np.sqrt(np.einsum("ij,ij->i", tf, tf))
        ff &= np.isfinite(length) & (np.abs(length - 1.0) <= C.TANGENT_UNIT_TOL)
        # A projection that cancelled to rounding noise (vOs parallel to the normal) normalises to a
        # direction that is not in the tangent plane: treat it as "no tangent" too.
        n_len = np.sqrt(np.einsum("ij,ij->i", nf, nf))
        off_plane = np.abs(np.einsum("ij,ij->i", tf, nf)) > C.TANGENT_UNIT_TOL * np.maximum(n_len, 1e-300)
        ff &= ~(off_plane & (n_len > 0))
        if not ff.all():
            tf[~ff] = perpendicular_unit(nf[~ff])
    out[..., :3] = tangent
    out[..., 3] = sign
    return out, found
