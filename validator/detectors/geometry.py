"""Geometry detectors: the exported lo-poly's tangents, normal splits, topology, winding and placement."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.schema import ASSET

from .. import geometry as G
from .base import Detector, table_key, weighted_fraction


@dataclass(frozen=True)
class TangentFramesThresholds:
    """tangent_frames: the USD tangents against the uv mapping of their triangles."""

    # Corners with the wrong handedness (w) or a tangent against +u, as a fraction of the mapped
    # area. Clean: 0.
    tangent_bad_area_fraction: float = table_key(0.01, float, 0.0, 1.0)
    # Fixed: a corner's handedness / direction is judged only where |cos| between its frame and the
    # uv gradient exceeds decided_cos (degenerate or sheared mappings say nothing); T is a unit
    # vector within unit_tolerance and orthogonal to N within |cos| <= orthogonal_cos.
    decided_cos: float = 0.2
    unit_tolerance: float = 0.01
    orthogonal_cos: float = 0.1


class TangentFrames(Detector):
    name = "tangent_frames"
    thresholds = TangentFramesThresholds
    description = ("The USD tangents against the geometry they claim to describe: each corner's bitangent sign "
                   "must equal the handedness of its triangle's uv mapping (sign of (N x T) . dP/dv) and its "
                   "tangent must point along +u (T . dP/du > 0); w must be exactly +-1 and T unit and "
                   "orthogonal to N. Measured as fractions of the mapped area.")
    artifacts = ("tangent_handedness", "tangent_direction")

    def applies(self, ctx):
        if ctx.corner("corner_tangents") is None or ctx.corner("corner_uvs") is None:
            return "no tangents / uvs"
        return None

    def check(self, ctx):
        cfg = ctx.config.tangent_frames
        P = ctx.corner_positions
        uv = ctx.corner("corner_uvs")
        tan = ctx.corner("corner_tangents")
        N = ctx.drawn_corner_normals  # an engine pairs the tangents with the normals it shades with
        J, good = G.uv_jacobians(P, uv)
        dpdu, dpdv = J[..., 0], J[..., 1]
        _, area2 = G.face_normals(P)
        T = tan[..., :3]
        w = tan[..., 3]
        b_geo = G.unit(dpdv)[0][:, None, :]
        u_geo = G.unit(dpdu)[0][:, None, :]
        nxt = G.unit(np.cross(N, T))[0]
        hand = np.einsum("mck,mck->mc", nxt, np.broadcast_to(b_geo, nxt.shape))
        along = np.einsum("mck,mck->mc", G.unit(T)[0], np.broadcast_to(u_geo, T.shape))
        decided_h = good[:, None] & (np.abs(hand) > cfg.decided_cos)
        decided_u = good[:, None] & (np.abs(along) > cfg.decided_cos)
        bad_h = decided_h & (np.sign(hand) != np.sign(w))
        bad_u = decided_u & (along < 0)
        bad_w = ~np.isin(w, (-1.0, 1.0))
        tl = np.linalg.norm(T, axis=-1)
        bad_t = ((np.abs(tl - 1.0) > cfg.unit_tolerance)
                 | (np.abs(np.einsum("mck,mck->mc", G.unit(T)[0], N)) > cfg.orthogonal_cos))
        wgt = np.repeat(area2[:, None], 3, 1)
        out = [
            self.finding("tangent_handedness", None, "area fraction of corners whose sign disagrees with the uv "
                         "handedness", weighted_fraction(bad_h | bad_w, wgt), cfg.tangent_bad_area_fraction,
                         message=f"{int(bad_h.any(1).sum())} triangles, {int(bad_w.sum())} corners with w not +-1",
                         triangles=int(bad_h.any(1).sum())),
            self.finding("tangent_direction", None, "area fraction of corners whose tangent is not along +u or not "
                         "a unit vector orthogonal to N", weighted_fraction(bad_u | bad_t, wgt),
                         cfg.tangent_bad_area_fraction,
                         message=f"{int(bad_u.any(1).sum())} triangles against +u, {int(bad_t.sum())} corners "
                         "not unit / orthogonal", triangles=int(bad_u.any(1).sum())),
        ]
        return out


@dataclass(frozen=True)
class CreaseSplitsThresholds:
    """crease_splits: the USD normals' split structure against settings.crease_angle (the
    pipeline's crease_angle default, pipeline/schema.py, when the manifest has none)."""

    # Edges within this margin (degrees) of the crease angle are not judged.
    crease_margin_deg: float = table_key(4.0, float, 0.0, 90.0)
    # A face whose corner normals differ by more than this counts as split across an edge.
    crease_split_deg: float = table_key(1.0, float, 0.0, 90.0)
    # Fraction of the length of edges that should be hard but are smooth (missing splits) / of all
    # interior edges that are split but should be smooth (extra splits, faceting). Clean: 0 / 0 (the
    # pipeline applies exactly this rule); averaged or faceted normals: ~1.
    crease_missing_fraction: float = table_key(0.02, float, 0.0, 1.0)
    crease_extra_fraction: float = table_key(0.02, float, 0.0, 1.0)


class CreaseSplits(Detector):
    name = "crease_splits"
    thresholds = CreaseSplitsThresholds
    description = ("The USD normals' split structure against settings.crease_angle (the rule the pipeline "
                   "promises): across an edge clearly flatter than the crease angle the two faces must share "
                   "their corner normals (else: faceting, an extra split); across an edge clearly sharper they "
                   "must differ wherever the faces are not joined around the vertex through smooth edges (else: "
                   "a missing split — normals averaged over a hard edge). Edges within crease_margin_deg of the "
                   "angle are not judged. Fractions of edge length.")
    artifacts = ("missing_crease_split", "extra_crease_split")

    def applies(self, ctx):
        if ctx.corner("corner_normals") is None:
            return "no normals"
        return None

    def check(self, ctx):
        from pipeline.mesh.topology import connected_labels

        cfg = ctx.config.crease_splits
        crease = float(ctx.settings.get("crease_angle", ASSET["crease_angle"].default))
        e = ctx.edges
        N = ctx.corner("corner_normals")
        fn, _ = G.face_normals(ctx.corner_positions)
        f0, f1 = e.faces[:, 0], e.faces[:, 1]
        dihedral = G.angle_deg(fn[f0], fn[f1])
        smooth = dihedral < crease - cfg.crease_margin_deg
        hard = dihedral > crease + cfg.crease_margin_deg
        p = ctx.points
        length = np.linalg.norm(p[e.verts[:, 1]] - p[e.verts[:, 0]], axis=1)
        split = np.stack([G.angle_deg(N[f0, e.slots[:, 0, k]], N[f1, e.slots[:, 1, k]]) > cfg.crease_split_deg
                          for k in range(2)], 1)  # (e, 2) per endpoint
        extra = smooth & split.any(1)
        # corners joined around a vertex through edges that are not clearly hard
        m = ctx.faces.shape[0]
        soft = np.flatnonzero(~hard)
        rows = np.concatenate([f0[soft] * 3 + e.slots[soft, 0, k] for k in range(2)])
        cols = np.concatenate([f1[soft] * 3 + e.slots[soft, 1, k] for k in range(2)])
        group = connected_labels(3 * m, rows, cols)[1]
        need = np.stack([group[f0 * 3 + e.slots[:, 0, k]] != group[f1 * 3 + e.slots[:, 1, k]] for k in range(2)], 1)
        need &= hard[:, None]
        missing = need & ~split
        w_need = (need * length[:, None]).sum()
        f_missing = float((missing * length[:, None]).sum() / w_need) if w_need > 0 else 0.0
        w_smooth = (smooth * length).sum()
        f_extra = float((extra * length).sum() / w_smooth) if w_smooth > 0 else 0.0
        return [
            self.finding("missing_crease_split", None, "fraction of required hard-edge splits that are smooth",
                         f_missing, cfg.crease_missing_fraction,
                         message=f"{int(missing.any(1).sum())} of {int(need.any(1).sum())} hard edges smooth "
                         f"(crease angle {crease:g} deg)", hard_edges=int(hard.sum()),
                         missing_edges=int(missing.any(1).sum())),
            self.finding("extra_crease_split", None, "fraction of smooth-edge length with split normals", f_extra,
                         cfg.crease_extra_fraction,
                         message=f"{int(extra.sum())} of {int(smooth.sum())} smooth edges split",
                         split_edges=int(extra.sum()), smooth_edges=int(smooth.sum())),
        ]


@dataclass(frozen=True)
class TopologyThresholds:
    """topology: the lo-poly's open boundary and non-manifold edges against the hi-poly's."""

    # Boundary length beyond the hi-poly's over sqrt(surface area) (a hole of 1 % of the side of a
    # cube is 0.016), and new non-manifold / mis-wound edges.
    boundary_extra_max: float = table_key(0.02, float, 0.0, 1e6)
    non_manifold_extra_max: int = table_key(0, int, 0, 1 << 40)


class Topology(Detector):
    name = "topology"
    thresholds = TopologyThresholds
    description = ("Open boundaries and non-manifold edges of the exported lo-poly against the hi-poly it "
                   "replaces: decimation keeps a closed mesh closed, so boundary length the hi-poly does not "
                   "have means missing faces or cracks (measured as extra boundary length / sqrt(surface "
                   "area)), and edges shared by more than two faces or by two faces wound the same way are "
                   "new non-manifold edges.")
    artifacts = ("missing_faces", "non_manifold")

    def check(self, ctx):
        cfg = ctx.config.topology
        L_lo, other_lo, area = G.boundary_length(ctx.points, ctx.faces)
        out = []
        ref = ctx.reference
        if ref is not None:
            L_hi, other_hi = ref.boundary_length, ref.non_manifold
        else:
            L_hi, other_hi = 0.0, 0
        extra = max(L_lo - L_hi, 0.0) / max(np.sqrt(area), 1e-12)
        out.append(self.finding("missing_faces", None, "boundary length beyond the hi-poly's / sqrt(area)", extra,
                                cfg.boundary_extra_max, message=f"lo-poly boundary {L_lo:.4g}, hi-poly {L_hi:.4g}",
                                lo_boundary=L_lo, hi_boundary=L_hi))
        out.append(self.finding("non_manifold", None, "non-manifold / inconsistently wound edges beyond the "
                                "hi-poly's", max(other_lo - other_hi, 0), cfg.non_manifold_extra_max,
                                message=f"lo-poly {other_lo}, hi-poly {other_hi}"))
        return out


@dataclass(frozen=True)
class FaceWindingThresholds:
    """face_winding: each face's winding against its own corner normals and the hi-poly under it."""

    # Area fractions of faces wound against their own corner normals / facing against the hi-poly
    # surface they sit on. Clean demo: 0 / <= 0.01 % (decimation flips).
    winding_own_fraction: float = table_key(0.002, float, 0.0, 1.0)
    winding_hi_fraction: float = table_key(0.01, float, 0.0, 1.0)
    # Fixed: the hi-poly under a face is searched along +- its mean corner normal up to this many
    # bbox diagonals (AssetContext.face_rays), and faces against it when the cosine of the two face
    # normals is below against_cos.
    hi_reach_diagonals: float = 0.05
    against_cos: float = -0.25


class FaceWinding(Detector):
    name = "face_winding"
    thresholds = FaceWindingThresholds
    description = ("Each lo-poly face's winding (counter-clockwise = front, the USD's rightHanded orientation) "
                   "against its own corner normals and against the hi-poly surface it approximates (the face "
                   "normal of the hi-poly triangle nearest its centroid along +- its corner normals, within 5 % "
                   "of the diagonal). Back-face culling hides a flipped face in any "
                   "engine. Fractions of the surface area.")
    artifacts = ("flipped_faces",)

    def check(self, ctx):
        cfg = ctx.config.face_winding
        fn, area2 = G.face_normals(ctx.corner_positions)
        out = []
        N = ctx.corner("corner_normals")
        if N is not None:
            own = np.einsum("mk,mk->m", fn, N.mean(axis=1)) < 0
            out.append(self.finding("flipped_faces", None, "area fraction wound against their own normals",
                                    weighted_fraction(own, area2), cfg.winding_own_fraction,
                                    message=f"{int(own.sum())} faces",
                                    faces=int(own.sum())))
        ref = ctx.reference
        if ref is not None and N is not None:
            # the hi-poly triangle under each face: the nearer hit of rays from the centroid along
            # +-(mean corner normal) (ctx.face_rays)
            ok = ctx.face_rays[2]
            up, down = ctx.face_hits
            pick_up = up.hit & (~down.hit | (up.t <= down.t))
            tri = np.where(pick_up, up.triangle, np.where(down.hit, down.triangle, -1))
            tri = np.where(ok, tri, -1)
            found = tri >= 0
            hfn, _ = G.face_normals(ref.positions[ref.faces[tri[found]]])
            vs_hi = np.zeros(len(fn), bool)
            vs_hi[found] = np.einsum("mk,mk->m", fn[found], hfn) < cfg.against_cos
            out.append(self.finding("flipped_faces", None, "area fraction facing against the hi-poly",
                                    weighted_fraction(vs_hi, area2), cfg.winding_hi_fraction,
                                    message=f"{int(vs_hi.sum())} faces "
                                    f"({int((~found).sum())} with no hi-poly surface within "
                                    f"{100 * cfg.hi_reach_diagonals:g} % of the diagonal)",
                                    faces=int(vs_hi.sum())))
        return out


@dataclass(frozen=True)
class PlacementThresholds:
    """placement: the drawn lo-poly's bounds against the hi-poly's, both in the hi-poly's frame."""

    # Largest per-axis difference of the two bounding boxes' sizes / of their centres, over the
    # hi-poly's bbox diagonal. Decimation keeps the bounds (a uniform scale s moves the largest
    # axis by at least (s - 1) / sqrt(3) of the diagonal: 1.06 gives >= 0.035).
    bounds_size_max: float = table_key(0.02, float, 0.0, 1e6)
    bounds_offset_max: float = table_key(0.02, float, 0.0, 1e6)


def bounds_comparison(cand_lo, cand_hi, ref_lo, ref_hi) -> dict:
    """Plain figures of two bounding boxes: size_error (largest per-axis size difference / the
    reference diagonal), offset (centre distance / that diagonal), scale (diagonal ratio), per-axis
    size ratios, and permuted_size_error (size_error with both boxes' sizes sorted: small when only
    the axes were exchanged, i.e. a rotation by a multiple of 90 degrees)."""
    cl, ch, rl, rh = (np.asarray(a, np.float64) for a in (cand_lo, cand_hi, ref_lo, ref_hi))
    cs, rs = ch - cl, rh - rl
    diag = max(float(np.linalg.norm(rs)), 1e-30)
    return {"size_error": float(np.abs(cs - rs).max() / diag),
            "permuted_size_error": float(np.abs(np.sort(cs) - np.sort(rs)).max() / diag),
            "offset": float(np.linalg.norm((cl + ch) / 2 - (rl + rh) / 2) / diag),
            "scale": float(np.linalg.norm(cs) / diag),
            "axis_ratios": [float(c / r) if r > 0 else float("inf") for c, r in zip(cs, rs)],
            "centre_shift": ((cl + ch) / 2 - (rl + rh) / 2).tolist()}


def placement_message(b: dict, cfg: PlacementThresholds) -> tuple[str, str]:
    """(size message, offset message) in words: larger / smaller / rotated, moved by how much."""
    pct = 100.0 * (b["scale"] - 1.0)
    axes = ", ".join(f"{a} x{r:.3g}" for a, r in zip("xyz", b["axis_ratios"]))
    if b["size_error"] > cfg.bounds_size_max and b["permuted_size_error"] <= cfg.bounds_size_max:
        size = f"candidate bounds match the reference only with their axes exchanged: rotated ({axes})"
    elif abs(pct) >= 0.05:
        size = f"candidate bounds {abs(pct):.1f} % {'larger' if pct > 0 else 'smaller'} than the reference ({axes})"
    else:
        size = f"candidate bounds the size of the reference ({axes})"
    shift = ", ".join(f"{v:.4g}" for v in b["centre_shift"])
    return size, f"candidate bounds centre {100 * b['offset']:.2f} % of the diagonal from the reference's ({shift})"


class Placement(Detector):
    name = "placement"
    thresholds = PlacementThresholds
    description = ("The lo-poly as an engine draws it (full local-to-world transform, stage metersPerUnit and "
                   "upAxis brought back into the hi-poly's frame as the build converted it) against the hi-poly in "
                   "that frame: the two bounding boxes' sizes per axis and their centres, over the hi-poly's "
                   "diagonal. A scaled, moved or rotated asset (an extra xformOp, a wrong metersPerUnit or upAxis) "
                   "fails here by name.")
    artifacts = ("bounds_mismatch", "bounds_offset")

    def applies(self, ctx):
        return None if ctx.reference is not None else "no hi-poly reference"

    def check(self, ctx):
        cfg = ctx.config.placement
        ref_lo, ref_hi = ctx.reference.render.bounds()  # the hi-poly's referenced vertices
        lo, hi = ctx.bounds
        b = bounds_comparison(lo, hi, ref_lo, ref_hi)
        size_msg, offset_msg = placement_message(b, cfg)
        return [self.finding("bounds_mismatch", None, "largest per-axis bounds size difference / hi-poly diagonal",
                             b["size_error"], cfg.bounds_size_max, message=size_msg, **b),
                self.finding("bounds_offset", None, "bounds centre distance / hi-poly diagonal", b["offset"],
                             cfg.bounds_offset_max, message=offset_msg)]
