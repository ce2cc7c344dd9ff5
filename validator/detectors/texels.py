"""Texel detectors: the baked maps judged at texel centres against the hi-poly, each other and the uvs.

Texel conventions and the decode are in validator/geometry.py.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .. import geometry as G
from .base import Detector, table_key, weighted_fraction

if TYPE_CHECKING:
    from ..context import AssetContext


def probe_texels(ctx: AssetContext, probe, data: np.ndarray) -> np.ndarray:
    """Values of a texture at the probe texels: exact texels at the uv raster's resolution, else
    GL bilinear at the texel centres' uvs (a map saved at another size than its siblings)."""
    ids = ctx.uv_ids
    if data.shape[0] == ids.shape[0] and data.shape[1] == ids.shape[1]:
        return data[probe.rows, probe.cols]
    uv = G.texel_uv(probe.rows, probe.cols, ids.shape[0], ids.shape[1])
    return G.bilinear(data, uv)


def _decoded_maps(ctx: AssetContext, probe) -> dict:
    """Decoded normals at the probe texels: tangent map (world), green-flipped, object map, raw lengths."""
    out = {}
    tex = ctx.inputs.textures
    t = tex.get("normal")
    if t is not None and t.ok and probe.t_interp is not None and t.data.shape[2] >= 3:
        raw = np.nan_to_num(probe_texels(ctx, probe, t.data[..., :3]).astype(np.float64) * 2.0 - 1.0)
        out["t_raw"] = raw
        out["tangent"] = G.decode_tangent_space(raw, probe.t_interp, probe.sign, probe.n_interp)
        flipped = raw * np.array([1.0, -1.0, 1.0])
        out["tangent_green"] = G.decode_tangent_space(flipped, probe.t_interp, probe.sign, probe.n_interp)
    o = tex.get("object_normal")
    if o is not None and o.ok and o.data.shape[2] >= 3:
        raw = np.nan_to_num(probe_texels(ctx, probe, o.data[..., :3]).astype(np.float64) * 2.0 - 1.0)
        out["o_raw"] = raw
        out["object"] = G.unit(raw)[0]
    return out


@dataclass(frozen=True)
class NormalMapTexelsThresholds:
    """normal_map_texels: the tangent-space map decoded with the USD frames vs the object-space map
    and vs the hi-poly normal at the probed texel centres (ValidateConfig.probe_texels of them)."""

    # A texel is wrong beyond this angle (degrees)...
    normal_texel_bad_deg: float = table_key(12.0, float, 0.0, 180.0)
    # ... and the map fails when more than this fraction of the probed texels (area-uniform) is
    # wrong. Clean: <= 0.003 % (the probe finds the hi-poly as the baker does, at the baked texel
    # centres); green inverted 18-43 %, uvs flipped in v: most. Also the largest fraction of texels
    # that may fail the encoding test (not unit vectors, or a tangent-space z below 0).
    normal_texel_bad_fraction: float = table_key(0.03, float, 0.0, 1.0)
    # Share of the green-sensitive probed texels that fit the hi-poly / object map better decoded
    # with green inverted. Clean: 0 (exact texels); an inverted green channel: ~1; flipped
    # handedness on a third of the charts: ~0.3.
    green_prefer_share_max: float = table_key(0.05, float, 0.0, 1.0)
    # Fixed parts of the rule:
    # a texel is green-sensitive when inverting its green channel moves the decoded normal by more
    # than this (degrees): only there can the convention be told apart ...
    sensitive_deg: float = 3.0
    # ... and prefers the inverted decode when that fits the target better by this margin (degrees);
    prefer_margin_deg: float = 0.5
    # below this many green-sensitive texels the green test measures nothing (share 0);
    min_sensitive: int = 30
    # a chart votes with at least this many green-sensitive texels, and prefers the inverted decode
    # when more than chart_prefer_share of them do;
    chart_min_texels: int = 5
    chart_prefer_share: float = 0.5
    # the preference is an inverted green channel (every chart) when at least inverted_share of the
    # sensitive texels and inverted_chart_share of the voting charts' texels prefer it, else flipped
    # tangent handedness on the charts that prefer it;
    inverted_share: float = 0.7
    inverted_chart_share: float = 0.8
    # wrong texels are named by the green test's artifact when that test fails and inverting green
    # leaves fewer than this share of them wrong;
    explained_share: float = 0.5
    # a texel is not a unit vector when its decoded length is off 1 by more than this.
    unit_tolerance: float = 0.1


class NormalMapTexels(Detector):
    name = "normal_map_texels"
    thresholds = NormalMapTexelsThresholds
    description = ("At random texel centres inside the charts (uniform over the mapped area) the tangent-space "
                   "map is decoded with the USD's own interpolated MikkTSpace frame and compared texel by "
                   "texel with the object-space map and with the hi-poly normal the baker should have stored "
                   "there (found as the baker finds it: a ray along the lo-poly normal from the cage, closest "
                   "point on a miss; crease-split hi-poly normals). A texel is wrong beyond "
                   "normal_texel_bad_deg. Independently of how much detail the map has, the texels whose "
                   "normal depends on the green channel vote: fitting better with green inverted everywhere is "
                   "an inverted green channel, on some charts only flipped tangent handedness there. Texels "
                   "that are not unit vectors name a wrong encoding (e.g. sRGB-encoded).")
    artifacts = ("inverted_green_channel", "tangent_handedness", "normal_map_mismatch",
                 "object_normal_map_mismatch", "normal_map_encoding")

    def applies(self, ctx):
        if not ({"normal", "object_normal"} & set(ctx.inputs.textures)):
            return "no normal maps"
        if ctx.probe is None:
            return "no uvs or no readable map"
        return None

    def _green_test(self, lim: NormalMapTexelsThresholds, probe, dec, target, ok) -> tuple[float, str, dict]:
        """(share of green-sensitive texels fitting better with green inverted, artifact, details).

        Independent of how much detail the map carries: a flat texel says nothing either way, a tilted
        one votes. Charts vote by their texels: every chart preferring the inverted decode is an
        inverted green channel (a DirectX-convention map); some charts only is flipped tangent
        handedness there (their bitangent sign is wrong).
        """
        sens = (G.angle_deg(dec["tangent"], dec["tangent_green"]) > lim.sensitive_deg) & ok
        if sens.sum() < lim.min_sensitive:
            return 0.0, "inverted_green_channel", {"green_sensitive_texels": int(sens.sum())}
        err = G.angle_deg(dec["tangent"], target)
        err_g = G.angle_deg(dec["tangent_green"], target)
        prefer = sens & (err_g + lim.prefer_margin_deg < err)
        share = float(prefer.sum() / sens.sum())
        n_vote = n_fixed = 0
        w_vote = w_fixed = 0
        for ch in np.unique(probe.chart[sens]):
            m = sens & (probe.chart == ch)
            k = int(m.sum())
            if k < lim.chart_min_texels:
                continue
            n_vote += 1
            w_vote += k
            if prefer[m].mean() > lim.chart_prefer_share:
                n_fixed += 1
                w_fixed += k
        part = w_fixed / w_vote if w_vote else 0.0
        inverted = share >= lim.inverted_share and part >= lim.inverted_chart_share
        artifact = "inverted_green_channel" if inverted else "tangent_handedness"
        return share, artifact, {"green_sensitive_texels": int(sens.sum()), "charts_voting": n_vote,
                                 "charts_preferring_inverted_green": n_fixed, "their_share": round(part, 3)}

    def check(self, ctx):
        cfg = ctx.config.normal_map_texels
        probe = ctx.probe
        dec = _decoded_maps(ctx, probe)
        truth = probe.truth(ctx)
        thr = cfg.normal_texel_bad_deg
        out = []
        if "t_raw" in dec:
            length = np.linalg.norm(dec["t_raw"], axis=1)
            enc_bad = (np.abs(length - 1.0) > cfg.unit_tolerance) | (dec["t_raw"][:, 2] < 0.0)
            out.append(self.finding("normal_map_encoding", None, "fraction of tangent texels not unit +z vectors",
                                    enc_bad.mean(), cfg.normal_texel_bad_fraction,
                                    message=f"median |2t-1| = {np.median(length):.3f}",
                                    median_length=float(np.median(length)), texels=int(len(length))))
        if "o_raw" in dec:
            length = np.linalg.norm(dec["o_raw"], axis=1)
            out.append(self.finding("normal_map_encoding", None, "fraction of object texels not unit vectors",
                                    (np.abs(length - 1.0) > cfg.unit_tolerance).mean(), cfg.normal_texel_bad_fraction,
                                    median_length=float(np.median(length)), texels=int(len(length))))
        ok = truth["ok"] if truth is not None else np.ones(len(probe.p), bool)
        targets = []
        if truth is not None:
            targets.append(("hi-poly", truth["normal"]))
        if "object" in dec:
            targets.append(("object map", dec["object"]))
        if "tangent" in dec:
            for label, target in targets:
                share, g_artifact, g_det = self._green_test(cfg, probe, dec, target, ok)
                g_failed = share > cfg.green_prefer_share_max
                err = G.angle_deg(dec["tangent"], target)[ok]
                err_g = G.angle_deg(dec["tangent_green"], target)[ok]
                frac = float((err > thr).mean()) if err.size else 0.0
                frac_g = float((err_g > thr).mean()) if err_g.size else 0.0
                explained = g_failed and frac_g < cfg.explained_share * frac
                out.append(self.finding(g_artifact if explained else "normal_map_mismatch", None,
                                        f"fraction of tangent-map texels off the {label} normal", frac,
                                        cfg.normal_texel_bad_fraction,
                                        message=f"median {np.median(err):.2f} deg, p99 {np.percentile(err, 99):.1f} deg",
                                        median_deg=float(np.median(err)), p99_deg=float(np.percentile(err, 99)),
                                        texels=int(err.size), fraction_off_with_green_inverted=frac_g))
                out.append(self.finding(g_artifact, None, f"share of green-sensitive texels fitting the {label} "
                                        "normal better with green inverted", share, cfg.green_prefer_share_max,
                                        message=f"{g_det.get('green_sensitive_texels')} sensitive texels", **g_det))
        if "object" in dec and truth is not None:
            err = G.angle_deg(dec["object"], truth["normal"])[ok]
            frac = float((err > thr).mean()) if err.size else 0.0
            out.append(self.finding("object_normal_map_mismatch", None,
                                    "fraction of object-map texels off the hi-poly normal", frac,
                                    cfg.normal_texel_bad_fraction,
                                    message=f"median {np.median(err):.2f} deg", median_deg=float(np.median(err)),
                                    texels=int(err.size)))
        return out


@dataclass(frozen=True)
class HeightMapThresholds:
    """height_map: the height map's displacement vs the ray distance to the hi-poly at the probed
    texels, as an error relative to the true height range."""

    # Fails beyond this median / 90th percentile. Clean: ~1e-5 (16-bit quantisation); scale x 2.5:
    # ~0.5. The 90th percentile's limit must be at least the median's.
    height_rel_median_max: float = table_key(0.05, float, 0.0, 100.0)
    height_rel_p90_max: float = table_key(0.15, float, 0.0, 100.0)
    # Fixed: the true height range is between these percentiles of the true heights.
    range_percentiles: tuple[float, float] = (1.0, 99.0)


class HeightMap(Detector):
    name = "height_map"
    thresholds = HeightMapThresholds
    description = ("The height map's displacement (texel * scale + bias, as the USD material decodes it) at the "
                   "probed texel centres vs the signed distance from the lo-poly to the hi-poly along the "
                   "lo-poly normal there (the baker's ray), relative to the true height range: catches a "
                   "wrong scale or bias, an inverted map, a map of another asset or shifted uvs.")
    artifacts = ("height_scale",)

    def applies(self, ctx):
        t = ctx.inputs.textures.get("height")
        if t is None or not t.ok:
            return "no height map"
        if ctx.probe is None or ctx.reference is None:
            return "no uvs or no hi-poly reference"
        return None

    def check(self, ctx):
        cfg = ctx.config.height_map
        probe = ctx.probe
        truth = probe.truth(ctx)
        d = ctx.inputs.usd
        texel = probe_texels(ctx, probe, ctx.inputs.textures["height"].data[..., 0])
        scale = float(d.get("height_scale") if d.get("height_scale") is not None else 1.0)
        bias = float(d.get("height_bias") if d.get("height_bias") is not None else 0.0)
        h_file = np.nan_to_num(texel.astype(np.float64)) * scale + bias
        ok = truth["ok"]
        h_true = truth["height"][ok]
        h_file = h_file[ok]
        lo, hi = np.percentile(h_true, list(cfg.range_percentiles)) if h_true.size else (0.0, 0.0)
        rng = max(hi - lo, 1e-6 * ctx.diagonal)
        rel = np.abs(h_file - h_true) / rng
        A = np.stack([h_true, np.ones_like(h_true)], 1)
        slope, intercept = np.linalg.lstsq(A, h_file, rcond=None)[0] if h_true.size > 2 else (1.0, 0.0)
        det = dict(true_range=[float(lo), float(hi)], file_range=[bias, bias + scale], fit_slope=float(slope),
                   fit_intercept=float(intercept), texels=int(h_true.size))
        msg = f"file = {slope:.3f} x true + {intercept:.3g} (true range {lo:.3g}..{hi:.3g})"
        return [self.finding("height_scale", None, "median |h_file - h_true| / height range", np.median(rel),
                             cfg.height_rel_median_max, message=msg, **det),
                self.finding("height_scale", None, "p90 |h_file - h_true| / height range", np.percentile(rel, 90),
                             cfg.height_rel_p90_max, message=msg)]


@dataclass(frozen=True)
class BumpVsNormalMapThresholds:
    """bump_vs_normal_map: bump normals from the height map vs the normal map, at interior probe
    texels with relief (either normal more than bump_relief_deg off the surface's)."""

    # Median angle (bump_median_deg) and fraction beyond bump_bad_deg (bump_bad_fraction). Clean
    # brick_wall: median 3.4 deg, 10 % > 25 deg (2-texel central differences against point samples
    # at the bevels); green channel flipped 10.4 deg / 30 %, uv v flipped 11.1 deg / 33 %, height
    # map scaled 2.5x 8.1 deg.
    bump_relief_deg: float = table_key(5.0, float, 0.0, 90.0)
    bump_median_deg: float = table_key(6.0, float, 0.0, 180.0)
    bump_bad_deg: float = table_key(25.0, float, 0.0, 180.0)
    bump_bad_fraction: float = table_key(0.2, float, 0.0, 1.0)
    # Fixed: fewer interior texels (or texels with relief) than this are not judged.
    min_texels: int = 100


class BumpVsNormalMap(Detector):
    name = "bump_vs_normal_map"
    thresholds = BumpVsNormalMapThresholds
    description = ("Bump mapping as a cross-check: at the probe texels whose 4 neighbours lie in the same "
                   "chart, the normal of the lo-poly displaced by the height map along its interpolated normal, "
                   "P + h n (height by central differences of texel * scale + bias; the triangle's and the "
                   "normals' uv Jacobians), against "
                   "the tangent-space map decoded with the exported frames. Where both maps exist they describe "
                   "one relief, so they must agree: the median angle and the fraction of texels more than "
                   "bump_bad_deg apart. Catches a height map and a normal map that disagree (scale, sign, green "
                   "channel, maps of different bakes).")
    artifacts = ("bump_normal_mismatch",)

    def applies(self, ctx):
        tex = ctx.inputs.textures
        h, t = tex.get("height"), tex.get("normal")
        if h is None or not h.ok or t is None or not t.ok:
            return "needs both a height map and a tangent-space normal map"
        if ctx.probe is None or ctx.probe.t_interp is None or h.data.shape[:2] != ctx.uv_ids.shape:
            return "no uvs, no tangents, or a height map at another resolution than the uv raster"
        return None

    def check(self, ctx):
        cfg, probe, ids = ctx.config.bump_vs_normal_map, ctx.probe, ctx.uv_ids
        res = ids.shape[0]
        d = ctx.inputs.usd
        scale = float(d.get("height_scale") if d.get("height_scale") is not None else 1.0)
        bias = float(d.get("height_bias") if d.get("height_bias") is not None else 0.0)
        height = ctx.inputs.textures["height"].data[..., 0]

        def H(rr, cc):  # displacement at texels (looked up where needed, not over the whole map)
            return np.nan_to_num(height[rr, cc].astype(np.float64)) * scale + bias

        def chart_at(rr, cc):
            t = ids[rr, cc]
            return np.where(t >= 0, ctx.charts[np.maximum(t, 0)] if ctx.charts is not None else 0, -1)

        r, c = probe.rows, probe.cols
        inner = (r > 0) & (r < res - 1) & (c > 0) & (c < res - 1)
        r, c, sel = r[inner], c[inner], np.flatnonzero(inner)
        same = np.ones(r.size, bool)
        own = chart_at(r, c)
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            same &= chart_at(r + dr, c + dc) == own
        r, c, sel = r[same], c[same], sel[same]
        J, ok_uv = G.uv_jacobians(ctx.corner_positions, ctx.corner("corner_uvs"))
        tri = probe.tri[sel]
        keep = ok_uv[tri]
        r, c, sel, tri = r[keep], c[keep], sel[keep], tri[keep]
        if sel.size < cfg.min_texels:
            return [self.finding("bump_normal_mismatch", None, "texels judged", 0, 0, message="too few interior texels")]
        # height gradient in uv (row 0 is the top: v decreases with the row)
        dh = np.stack([(H(r, c + 1) - H(r, c - 1)) * (res / 2.0), (H(r - 1, c) - H(r + 1, c)) * (res / 2.0)], 1)
        n = probe.n[sel]
        # The displaced surface S(u, v) = P + h n, with P the lo-poly's (flat) triangle and n its
        # interpolated unit normal: dS/du = dP/du + h dn/du + dh/du n (and for v). Its normal is the
        # bump normal; with n_u = n_v = 0 and P's normal taken as n this is the classic n - grad h,
        # which leaves out the lo-poly's own facet-to-normal angles (large where the lo-poly follows
        # the relief with tilted triangles, which is not a disagreement of the maps).
        Jn, _ = G.uv_jacobians(ctx.drawn_corner_normals, ctx.corner("corner_uvs"))
        dn = Jn[tri] - n[:, :, None] * np.einsum("ki,kij->kj", n, Jn[tri])[:, None, :]  # d(unit n)/duv
        h = H(r, c)[:, None, None]
        dS = J[tri] + h * dn + n[:, :, None] * dh[:, None, :]
        bump, _ = G.unit(np.cross(dS[:, :, 0], dS[:, :, 1]))
        bump *= np.where(np.einsum("ki,ki->k", bump, n) < 0, -1.0, 1.0)[:, None]  # mirrored uvs
        decoded = _decoded_maps(ctx, probe)["tangent"][sel]
        # judged where there is relief: either normal tilted > bump_relief_deg from the surface's
        # (on flat texels both maps say "flat" whatever is wrong with their slopes)
        relief = np.maximum(G.angle_deg(bump, n), G.angle_deg(decoded, n)) > cfg.bump_relief_deg
        ang = G.angle_deg(bump[relief], decoded[relief])
        if ang.size < cfg.min_texels:
            return [self.finding("bump_normal_mismatch", None, "texels with relief judged", 0, 0,
                                 message=f"only {ang.size} of {sel.size} interior texels have relief")]
        frac = float((ang > cfg.bump_bad_deg).mean())
        med = float(np.median(ang))
        msg = f"{frac:.1%} of {ang.size} relief texels (of {sel.size} interior) > {cfg.bump_bad_deg:g} deg"
        return [self.finding("bump_normal_mismatch", None, "median angle at relief, height-map bump normal vs normal "
                             "map (deg)", med, cfg.bump_median_deg, message=msg, texels=int(ang.size)),
                self.finding("bump_normal_mismatch", None, f"fraction of relief texels > {cfg.bump_bad_deg:g} deg apart",
                             frac, cfg.bump_bad_fraction, message=msg, texels=int(ang.size))]


@dataclass(frozen=True)
class PaddingThresholds:
    """padding: texels next to a chart that no uv triangle touches (so the baker did not bake them)
    but bilinear filtering reads must continue the chart, not hold background."""

    # A ring texel is wrong when its decoded normal differs from every baked 8-neighbour by more
    # than padding_bad_deg (height maps: padding_bad_height, a fraction of the height range); the
    # map fails beyond padding_bad_fraction of them. Clean: <= 2.9 %; padding removed: most of them.
    padding_bad_deg: float = table_key(20.0, float, 0.0, 180.0)
    padding_bad_height: float = table_key(0.2, float, 0.0, 100.0)
    padding_bad_fraction: float = table_key(0.15, float, 0.0, 1.0)
    # Fixed: at most this many ring texels are judged (a uniform sample of the others).
    max_texels: int = 60000


class Padding(Detector):
    name = "padding"
    thresholds = PaddingThresholds
    description = ("Texels just outside the charts are read by bilinear filtering (and by every coarser mip "
                   "level). The ring of texels next to a chart whose squares no uv triangle touches (so the "
                   "baker did not bake them; the exact conservative coverage of the uvs) must continue the chart "
                   "— the baker's dilation copies the nearest baked texel — instead of holding background. A "
                   "ring texel is wrong when it differs from every baked 8-neighbour by more than "
                   "padding_bad_deg (decoded normals; zero vectors count as 180 deg) or padding_bad_height "
                   "(fraction of the height range).")
    artifacts = ("missing_padding",)

    def applies(self, ctx):
        if ctx.uv_ids is None:
            return "no uvs or no map"
        return None

    def check(self, ctx):
        from ..morphology import dilate

        cfg = ctx.config.padding
        covered = ctx.uv_ids >= 0
        baked = ctx.uv_touched | covered
        res = covered.shape[0]
        ring = dilate(covered, 1, square=True) & ~baked
        rr, rc = np.nonzero(ring)
        if rr.size > cfg.max_texels:  # a fraction is judged: a uniform sample is as good
            pick = np.random.default_rng(3).choice(rr.size, size=cfg.max_texels, replace=False)
            rr, rc = rr[pick], rc[pick]
        out = []
        for kind, t in ctx.inputs.textures.items():
            if kind not in ("normal", "object_normal", "height") or not t.ok or t.data.shape[0] != res \
                    or t.data.shape[1] != res:
                continue  # (the padding of the colour, AO, bent-normal and thickness maps is not judged yet)
            if kind == "height":
                data = t.data[..., 0]
                span = max(float(np.ptp(np.nan_to_num(data[covered]))) if covered.any() else 0.0, 1e-9)
                thr = cfg.padding_bad_height * span
            else:
                data = t.data[..., :3]
                thr = cfg.padding_bad_deg
            cos_thr = np.cos(np.radians(thr))

            def decoded(rows, cols):
                v = np.nan_to_num(data[rows, cols].astype(np.float32))
                if kind == "height":
                    return v
                return G.unit(v * 2.0 - 1.0)[0].astype(np.float32)

            v = decoded(rr, rc)
            best = np.full(rr.size, -np.inf if kind != "height" else np.inf, np.float32)
            judged = np.zeros(rr.size, bool)
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    if dy == 0 and dx == 0:
                        continue
                    r2, c2 = np.clip(rr + dy, 0, res - 1), np.clip(rc + dx, 0, res - 1)
                    m = baked[r2, c2]
                    judged |= m
                    w = decoded(r2, c2)
                    if kind == "height":
                        best = np.where(m, np.minimum(best, np.abs(v - w)), best)
                    else:
                        best = np.where(m, np.maximum(best, np.einsum("ij,ij->i", v, w)), best)
            bad = judged & ((best > thr) if kind == "height" else (best < cos_thr))
            frac = float(bad.sum() / max(judged.sum(), 1))
            out.append(self.finding("missing_padding", None, f"{kind}: fraction of unbaked border texels that do "
                                    "not continue their chart", frac, cfg.padding_bad_fraction,
                                    message=f"{int(bad.sum())} of {int(judged.sum())} texels differ from every "
                                    f"baked neighbour by > {thr:.3g}{' deg' if kind != 'height' else ''}",
                                    ring_texels=int(judged.sum()), bad_texels=int(bad.sum()), texture=kind))
        return out


@dataclass(frozen=True)
class UVSeamsThresholds:
    """uv_seams: along smooth edges whose two sides have different uvs, the normal decoded from
    either side (bilinear at points on the edge) must agree."""

    # Within seam_bad_deg on all but seam_bad_fraction of the seam length. Clean: <= 0.1 %; a chart
    # with flipped handedness or NaN texels next to a seam: a few % and up (the less relief the map
    # holds, the less a flipped chart shows).
    seam_bad_deg: float = table_key(15.0, float, 0.0, 180.0)
    seam_bad_fraction: float = table_key(0.01, float, 0.0, 1.0)
    # Fixed: points sampled per seam edge; an edge is smooth when its corner normals on the two
    # sides are within smooth_deg, and a seam when their uvs differ by more than uv_tolerance.
    samples_per_edge: int = 6
    smooth_deg: float = 1.0
    uv_tolerance: float = 1e-6


class UVSeams(Detector):
    name = "uv_seams"
    thresholds = UVSeamsThresholds
    description = ("Along every smooth edge that is a UV seam (the two faces share the normals but not the uvs) "
                   "the normal map is sampled from both charts with GL bilinear filtering at points on the edge, "
                   "decoded with each side's own frame, and the two world normals compared: a visible seam "
                   "(missing padding, a chart with flipped handedness, frames that disagree across the seam, "
                   "a map shifted against its uvs) makes them differ.")
    artifacts = ("normal_map_seam",)

    def applies(self, ctx):
        if ctx.corner("corner_uvs") is None or ctx.corner("corner_normals") is None:
            return "no uvs or normals"
        if not ({"normal", "object_normal"} & {k for k, t in ctx.inputs.textures.items() if t.ok}):
            return "no readable normal map"
        return None

    def check(self, ctx):
        cfg = ctx.config.uv_seams
        e = ctx.edges
        uv = ctx.corner("corner_uvs")
        nrm = ctx.corner("corner_normals")
        tan = ctx.corner("corner_tangents")
        f0, f1 = e.faces[:, 0], e.faces[:, 1]
        s0, s1 = e.slots[:, 0], e.slots[:, 1]
        uv_diff = np.maximum(np.abs(uv[f0, s0[:, 0]] - uv[f1, s1[:, 0]]).max(1),
                             np.abs(uv[f0, s0[:, 1]] - uv[f1, s1[:, 1]]).max(1))
        smooth = np.maximum(G.angle_deg(nrm[f0, s0[:, 0]], nrm[f1, s1[:, 0]]),
                            G.angle_deg(nrm[f0, s0[:, 1]], nrm[f1, s1[:, 1]])) < cfg.smooth_deg
        seam = np.flatnonzero((uv_diff > cfg.uv_tolerance) & smooth)
        if seam.size == 0:
            return [self.finding("normal_map_seam", None, "fraction of seam length with a normal jump", 0.0,
                                 cfg.seam_bad_fraction, message="no smooth uv seams")]
        k = cfg.samples_per_edge
        ts = (np.arange(k) + 0.5) / k
        p = ctx.points
        length = np.linalg.norm(p[e.verts[seam, 1]] - p[e.verts[seam, 0]], axis=1)

        def side(faces, slots, arr):
            a0, a1 = arr[faces, slots[:, 0]], arr[faces, slots[:, 1]]
            return a0[:, None] * (1 - ts)[None, :, None] + a1[:, None] * ts[None, :, None]

        out = []
        for kind in ("normal", "object_normal"):
            t = ctx.inputs.textures.get(kind)
            if t is None or not t.ok or (kind == "normal" and tan is None):
                continue
            img = t.data[..., :3]
            normals = []
            for faces, slots in ((f0[seam], s0[seam]), (f1[seam], s1[seam])):
                u = side(faces, slots, uv).reshape(-1, 2)
                texel = np.nan_to_num(G.bilinear(img, u).astype(np.float64)) * 2.0 - 1.0
                if kind == "normal":
                    N = side(faces, slots, nrm).reshape(-1, 3)
                    T = side(faces, slots, tan[..., :3]).reshape(-1, 3)
                    w = side(faces, slots, tan[..., 3:]).reshape(-1)
                    normals.append(G.decode_tangent_space(texel, T, np.where(w >= 0, 1.0, -1.0), N))
                else:
                    normals.append(G.unit(texel)[0])
            ang = G.angle_deg(normals[0], normals[1]).reshape(-1, k).mean(axis=1)
            bad = ang > cfg.seam_bad_deg
            out.append(self.finding("normal_map_seam", None, f"{kind}: fraction of seam length with a jump > "
                                    f"{cfg.seam_bad_deg:g} deg", weighted_fraction(bad, length), cfg.seam_bad_fraction,
                                    message=f"median jump {np.median(ang):.2f} deg over {seam.size} seam edges",
                                    median_deg=float(np.median(ang)), p95_deg=float(np.percentile(ang, 95)),
                                    seam_edges=int(seam.size), texture=kind))
        return out
