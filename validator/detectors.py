"""Artifact detectors: one small class each (OpenUSD compliance-checker style).

Every detector has a ``name``, a one-paragraph ``description``, the ``artifacts`` it can name,
``applies(ctx)`` (None, or the reason it is skipped for this asset) and ``check(ctx)``, which
returns Findings: a measured value against a threshold from ValidateConfig, each naming the
artifact it targets and the view it was measured in (None for file / texel / geometry checks).
A finding fails when its value is on the wrong side of its threshold.

They aim at known artifacts but measure general properties — agreement with the hi-poly, with
the other map, with the geometry's own conventions, continuity — so a corruption nobody listed
still moves some figure:

- files:      TextureFiles, NonFiniteData, UsdContract
- texels:     NormalMapTexels (tangent map vs object map vs hi-poly at texel centres), HeightMap,
              BumpVsNormalMap (bump normals from the height map vs the normal map), Padding,
              UVSeams, Cubemap
- geometry:   TangentFrames, CreaseSplits, Topology, FaceWinding
- renders:    ImageMetrics (FLIP, NaN pixels), Silhouette (IoU, holes), ShadingNormals,
              Shadows (shadow map vs Embree shadow rays), Parallax (layer convergence, real displacement),
              Displacement (the displaced lo-poly's outline vs the hi-poly's)

Texel conventions and the decode are in validator/geometry.py.
"""
from __future__ import annotations

import numpy as np

from . import geometry as G
from .context import AssetContext, Finding
from .metrics import erode, flip, grow, nan_pixels, silhouette_iou


class Detector:
    name = ""
    description = ""
    artifacts: tuple[str, ...] = ()

    def applies(self, ctx: AssetContext) -> str | None:
        """None when the detector applies to this asset, else why it is skipped."""
        return None

    def check(self, ctx: AssetContext) -> list[Finding]:
        raise NotImplementedError

    def finding(self, artifact: str, view, measure: str, value, threshold, op: str = "<=", message: str = "",
                **details) -> Finding:
        return Finding(self.name, artifact, view, measure, float(value), float(threshold), op, message,
                       details or None)

    def info(self) -> dict:
        return {"name": self.name, "description": self.description, "artifacts": list(self.artifacts)}


def _frac(mask: np.ndarray, weights: np.ndarray | None = None) -> float:
    mask = np.asarray(mask, bool)
    if mask.size == 0:
        return 0.0
    if weights is None:
        return float(mask.mean())
    w = np.asarray(weights, np.float64)
    s = w.sum()
    return float((w * mask).sum() / s) if s > 0 else 0.0


# =========================================================================== files


class TextureFiles(Detector):
    name = "texture_files"
    description = ("Every texture the USD material references resolves to a file that OpenImageIO can read, "
                   "square, and (normal maps) with at least three channels. A material whose normal map does "
                   "not resolve renders without it in an engine — silently flat.")
    artifacts = ("missing_texture",)

    def applies(self, ctx):
        return None if ctx.inputs.usd["textures"] else "the material references no textures"

    def check(self, ctx):
        out = []
        for kind, info in ctx.inputs.usd["textures"].items():
            t = ctx.inputs.textures.get(kind)
            bad, why = 0, ""
            if t is None or not t.ok:
                bad, why = 1, (t.error if t is not None else "not loaded")
            elif t.data.shape[0] != t.data.shape[1]:
                bad, why = 1, f"not square: {t.data.shape[1]}x{t.data.shape[0]}"
            elif kind != "height" and t.data.shape[2] < 3:
                bad, why = 1, f"{t.data.shape[2]} channel(s)"
            out.append(self.finding("missing_texture", None, f"{kind} texture unusable", bad, 0,
                                    message=why or f"{kind}: {info.get('file')} ok",
                                    file=info.get("file"), texture=kind))
        return out


class NonFiniteData(Detector):
    name = "non_finite"
    description = ("Counts NaN / Inf values in what an engine uploads: USD points, normals, uvs, tangents, "
                   "and every texel of the referenced textures and the cube map (EXR can hold NaN; one NaN "
                   "texel becomes a black or white sparkle under filtering, and spreads through mip levels).")
    artifacts = ("nan_geometry", "nan_texels")

    def check(self, ctx):
        out = []
        d = ctx.inputs.usd
        counts = {}
        for key in ("points", "corner_normals", "corner_uvs", "corner_tangents"):
            a = d.get(key)
            if a is not None:
                counts[key] = int((~np.isfinite(np.asarray(a))).sum())
        out.append(self.finding("nan_geometry", None, "non-finite USD values", sum(counts.values()), 0,
                                message=", ".join(f"{k}: {v}" for k, v in counts.items() if v) or "all finite",
                                per_array=counts))
        tex = {k: nan_pixels(t.data) for k, t in ctx.inputs.textures.items() if t.ok}
        if ctx.inputs.environment is not None:
            tex["environment"] = sum(nan_pixels(lvl) for lvl in ctx.inputs.environment)
        out.append(self.finding("nan_texels", None, "non-finite texels", sum(tex.values()), 0,
                                message=", ".join(f"{k}: {v}" for k, v in tex.items() if v) or "all finite",
                                per_texture=tex))
        return out


class UsdContract(Detector):
    name = "usd_contract"
    description = ("lopoly's export contract (pipeline.usd.contract_problems): crate layer, component "
                   "defaultPrim, Y up, triangles, faceVarying normals / st / tangents, a bound "
                   "UsdPreviewSurface, raw normal maps with scale 2 / bias -1, relative asset paths — and the "
                   "bound material's Phong parameters (read back as the renderer reads them) against the "
                   "manifest's settings.material (the reference is drawn with the USD's values, so a wrong "
                   "colour would look right to FLIP).")
    artifacts = ("usd_contract", "material_mismatch")

    def check(self, ctx):
        from pipeline.usd import contract_problems

        problems = contract_problems(ctx.inputs.usd_path)
        out = [self.finding("usd_contract", None, "contract violations", len(problems), 0,
                            message="; ".join(problems[:5]) or "keeps the contract", problems=problems)]
        want = (ctx.settings or {}).get("material")
        if want:
            from .inputs import material_params

            got = material_params(ctx.inputs)
            diffs = {}
            for key in ("diffuse", "specular"):
                if key in want:
                    diffs[key] = float(np.abs(np.subtract(got[key], want[key])).max())
            for key in ("shininess", "reflectivity"):
                if key in want:
                    diffs[key] = abs(got[key] - float(want[key])) / max(abs(float(want[key])), 1.0)
            worst = max(diffs, key=diffs.get) if diffs else None
            out.append(self.finding("material_mismatch", None, "largest difference of the USD material from "
                                    "settings.material", diffs.get(worst, 0.0), 0.01,
                                    message=f"{worst}: USD {got.get(worst)} vs settings {want.get(worst)}" if worst
                                    else "", differences=diffs))
        return out


# =========================================================================== texels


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


class NormalMapTexels(Detector):
    name = "normal_map_texels"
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

    # A texel is "green-sensitive" when inverting its green channel moves the decoded normal by more
    # than this (degrees): only there can the convention be told apart.
    SENSITIVE_DEG = 3.0
    # ... and it prefers the inverted decode when that fits the target better by this margin.
    PREFER_MARGIN_DEG = 0.5
    MIN_SENSITIVE = 30

    def _green_test(self, probe, dec, target, ok) -> tuple[float, str, dict]:
        """(share of green-sensitive texels fitting better with green inverted, artifact, details).

        Independent of how much detail the map carries: a flat texel says nothing either way, a tilted
        one votes. Charts vote by their texels: every chart preferring the inverted decode is an
        inverted green channel (a DirectX-convention map); some charts only is flipped tangent
        handedness there (their bitangent sign is wrong).
        """
        sens = (G.angle_deg(dec["tangent"], dec["tangent_green"]) > self.SENSITIVE_DEG) & ok
        if sens.sum() < self.MIN_SENSITIVE:
            return 0.0, "inverted_green_channel", {"green_sensitive_texels": int(sens.sum())}
        err = G.angle_deg(dec["tangent"], target)
        err_g = G.angle_deg(dec["tangent_green"], target)
        prefer = sens & (err_g + self.PREFER_MARGIN_DEG < err)
        share = float(prefer.sum() / sens.sum())
        n_vote = n_fixed = 0
        w_vote = w_fixed = 0
        for ch in np.unique(probe.chart[sens]):
            m = sens & (probe.chart == ch)
            k = int(m.sum())
            if k < 5:
                continue
            n_vote += 1
            w_vote += k
            if prefer[m].mean() > 0.5:
                n_fixed += 1
                w_fixed += k
        part = w_fixed / w_vote if w_vote else 0.0
        artifact = "inverted_green_channel" if (share >= 0.7 and part >= 0.8) else "tangent_handedness"
        return share, artifact, {"green_sensitive_texels": int(sens.sum()), "charts_voting": n_vote,
                                 "charts_preferring_inverted_green": n_fixed, "their_share": round(part, 3)}

    def check(self, ctx):
        cfg = ctx.config
        probe = ctx.probe
        dec = _decoded_maps(ctx, probe)
        truth = probe.truth(ctx)
        thr = cfg.normal_texel_bad_deg
        out = []
        if "t_raw" in dec:
            length = np.linalg.norm(dec["t_raw"], axis=1)
            enc_bad = (np.abs(length - 1.0) > 0.1) | (dec["t_raw"][:, 2] < 0.0)
            out.append(self.finding("normal_map_encoding", None, "fraction of tangent texels not unit +z vectors",
                                    enc_bad.mean(), cfg.normal_texel_bad_fraction,
                                    message=f"median |2t-1| = {np.median(length):.3f}",
                                    median_length=float(np.median(length)), texels=int(len(length))))
        if "o_raw" in dec:
            length = np.linalg.norm(dec["o_raw"], axis=1)
            out.append(self.finding("normal_map_encoding", None, "fraction of object texels not unit vectors",
                                    (np.abs(length - 1.0) > 0.1).mean(), cfg.normal_texel_bad_fraction,
                                    median_length=float(np.median(length)), texels=int(len(length))))
        ok = truth["ok"] if truth is not None else np.ones(len(probe.p), bool)
        targets = []
        if truth is not None:
            targets.append(("hi-poly", truth["normal"]))
        if "object" in dec:
            targets.append(("object map", dec["object"]))
        if "tangent" in dec:
            for label, target in targets:
                share, g_artifact, g_det = self._green_test(probe, dec, target, ok)
                g_failed = share > cfg.green_prefer_share_max
                err = G.angle_deg(dec["tangent"], target)[ok]
                err_g = G.angle_deg(dec["tangent_green"], target)[ok]
                frac = float((err > thr).mean()) if err.size else 0.0
                frac_g = float((err_g > thr).mean()) if err_g.size else 0.0
                explained = g_failed and frac_g < 0.5 * frac  # inverting green fixes most wrong texels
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


class HeightMap(Detector):
    name = "height_map"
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
        cfg = ctx.config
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
        lo, hi = np.percentile(h_true, [1, 99]) if h_true.size else (0.0, 0.0)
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


class BumpVsNormalMap(Detector):
    name = "bump_vs_normal_map"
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
        cfg, probe, ids = ctx.config, ctx.probe, ctx.uv_ids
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
        if sel.size < 100:
            return [self.finding("bump_normal_mismatch", None, "texels judged", 0, 0, message="too few interior texels")]
        # height gradient in uv (row 0 is the top: v decreases with the row)
        dh = np.stack([(H(r, c + 1) - H(r, c - 1)) * (res / 2.0), (H(r - 1, c) - H(r + 1, c)) * (res / 2.0)], 1)
        n = probe.n[sel]
        # The displaced surface S(u, v) = P + h n, with P the lo-poly's (flat) triangle and n its
        # interpolated unit normal: dS/du = dP/du + h dn/du + dh/du n (and for v). Its normal is the
        # bump normal; with n_u = n_v = 0 and P's normal taken as n this is the classic n - grad h,
        # which leaves out the lo-poly's own facet-to-normal angles (large where the lo-poly follows
        # the relief with tilted triangles, which is not a disagreement of the maps).
        Jn, _ = G.uv_jacobians(ctx.corner("corner_normals"), ctx.corner("corner_uvs"))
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
        if ang.size < 100:
            return [self.finding("bump_normal_mismatch", None, "texels with relief judged", 0, 0,
                                 message=f"only {ang.size} of {sel.size} interior texels have relief")]
        frac = float((ang > cfg.bump_bad_deg).mean())
        med = float(np.median(ang))
        msg = f"{frac:.1%} of {ang.size} relief texels (of {sel.size} interior) > {cfg.bump_bad_deg:g} deg"
        return [self.finding("bump_normal_mismatch", None, "median angle at relief, height-map bump normal vs normal "
                             "map (deg)", med, cfg.bump_median_deg, message=msg, texels=int(ang.size)),
                self.finding("bump_normal_mismatch", None, f"fraction of relief texels > {cfg.bump_bad_deg:g} deg apart",
                             frac, cfg.bump_bad_fraction, message=msg, texels=int(ang.size))]


class Padding(Detector):
    name = "padding"
    description = ("Texels just outside the charts are read by bilinear filtering (and by every coarser mip "
                   "level). The ring of texels next to a chart whose squares no uv triangle touches (so the "
                   "baker did not bake them; the exact conservative coverage of the uvs) must continue the chart "
                   "— the baker's dilation copies the nearest baked texel — instead of holding background. A "
                   "ring texel is wrong when it differs from every baked 8-neighbour by more than "
                   "padding_bad_deg (decoded normals; zero vectors count as 180 deg) or padding_bad_height "
                   "(fraction of the height range).")
    artifacts = ("missing_padding",)
    MAX_TEXELS = 60000

    def applies(self, ctx):
        if ctx.uv_ids is None:
            return "no uvs or no map"
        return None

    def check(self, ctx):
        from scipy import ndimage

        cfg = ctx.config
        covered = ctx.uv_ids >= 0
        baked = ctx.uv_touched | covered
        res = covered.shape[0]
        ring = ndimage.binary_dilation(covered, structure=np.ones((3, 3), bool)) & ~baked
        rr, rc = np.nonzero(ring)
        if rr.size > self.MAX_TEXELS:  # a fraction is judged: a uniform sample is as good
            pick = np.random.default_rng(3).choice(rr.size, size=self.MAX_TEXELS, replace=False)
            rr, rc = rr[pick], rc[pick]
        out = []
        for kind, t in ctx.inputs.textures.items():
            if not t.ok or t.data.shape[0] != res or t.data.shape[1] != res:
                continue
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


class UVSeams(Detector):
    name = "uv_seams"
    description = ("Along every smooth edge that is a UV seam (the two faces share the normals but not the uvs) "
                   "the normal map is sampled from both charts with GL bilinear filtering at points on the edge, "
                   "decoded with each side's own frame, and the two world normals compared: a visible seam "
                   "(missing padding, a chart with flipped handedness, frames that disagree across the seam, "
                   "a map shifted against its uvs) makes them differ.")
    artifacts = ("normal_map_seam",)
    SAMPLES_PER_EDGE = 6

    def applies(self, ctx):
        if ctx.corner("corner_uvs") is None or ctx.corner("corner_normals") is None:
            return "no uvs or normals"
        if not ({"normal", "object_normal"} & {k for k, t in ctx.inputs.textures.items() if t.ok}):
            return "no readable normal map"
        return None

    def check(self, ctx):
        cfg = ctx.config
        e = ctx.edges
        uv = ctx.corner("corner_uvs")
        nrm = ctx.corner("corner_normals")
        tan = ctx.corner("corner_tangents")
        f0, f1 = e.faces[:, 0], e.faces[:, 1]
        s0, s1 = e.slots[:, 0], e.slots[:, 1]
        uv_diff = np.maximum(np.abs(uv[f0, s0[:, 0]] - uv[f1, s1[:, 0]]).max(1),
                             np.abs(uv[f0, s0[:, 1]] - uv[f1, s1[:, 1]]).max(1))
        smooth = np.maximum(G.angle_deg(nrm[f0, s0[:, 0]], nrm[f1, s1[:, 0]]),
                            G.angle_deg(nrm[f0, s0[:, 1]], nrm[f1, s1[:, 1]])) < 1.0
        seam = np.flatnonzero((uv_diff > 1e-6) & smooth)
        if seam.size == 0:
            return [self.finding("normal_map_seam", None, "fraction of seam length with a normal jump", 0.0,
                                 cfg.seam_bad_fraction, message="no smooth uv seams")]
        k = self.SAMPLES_PER_EDGE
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
                                    f"{cfg.seam_bad_deg:g} deg", _frac(bad, length), cfg.seam_bad_fraction,
                                    message=f"median jump {np.median(ang):.2f} deg over {seam.size} seam edges",
                                    median_deg=float(np.median(ang)), p95_deg=float(np.percentile(ang, 95)),
                                    seam_edges=int(seam.size), texture=kind))
        return out


class Cubemap(Detector):
    name = "cubemap"
    description = ("The baked environment cube map (OpenGL faces +X -X +Y -Y +Z -Z): the step between texels "
                   "across each of the 12 face edges vs the step just inside the faces (a rotated, mirrored or "
                   "swapped face, or a seam, makes it jump); each face is also tried in its 7 other "
                   "orientations — one that continues its neighbours much better names a rotated face; and for "
                   "a sky environment each face is compared with the sky gradient in the directions its texels "
                   "claim. Every mip level is checked, and each glossy level's face means against level 0's.")
    artifacts = ("cubemap_seam", "cubemap_face_orientation", "cubemap_mip_mismatch")

    def applies(self, ctx):
        return None if ctx.inputs.environment is not None else (ctx.inputs.environment_note or "no cube map")

    def check(self, ctx):
        cfg = ctx.config
        out = []
        for lvl, faces in enumerate(ctx.inputs.environment):
            faces = np.nan_to_num(np.asarray(faces, np.float64))
            if faces.shape[1] < 16:  # a few texels per edge: steps are the lobe, not continuity
                continue
            ratios, _ = cube_seam_ratios(faces)
            worst = int(np.argmax(ratios))
            out.append(self.finding("cubemap_seam", None, f"level {lvl}: worst edge step ratio", ratios.max(),
                                    cfg.cubemap_seam_ratio, message=f"edge {CUBE_EDGE_NAMES[worst]}",
                                    ratios=[round(float(r), 3) for r in ratios]))
            if lvl == 0:
                gains = [cube_orientation_gain(faces, f) for f in range(6)]
                f = int(np.argmax([g[0] for g in gains]))
                out.append(self.finding("cubemap_face_orientation", None,
                                        "best re-orientation gain of a face", gains[f][0],
                                        cfg.cubemap_orientation_gain,
                                        message=f"face {FACE_NAMES[f]} fits better as {gains[f][1]}",
                                        gains={FACE_NAMES[i]: round(g[0], 3) for i, g in enumerate(gains)}))
        levels = ctx.inputs.environment
        if len(levels) > 1:
            # prefiltering with a normalised lobe keeps each face's mean radiance (up to what the
            # lobe carries over its edges): a level from another map, or mis-ordered faces, does not
            base = np.nan_to_num(np.asarray(levels[0], np.float64)).mean(axis=(1, 2))  # (6, 3)
            scale = max(float(np.abs(base).mean()), 1e-6)
            worst, at = 0.0, (0, 0)
            for lvl in range(1, len(levels)):
                if levels[lvl].shape[1] < 8:  # lobes wider than ~0.2 rad carry radiance across faces
                    continue
                m = np.nan_to_num(np.asarray(levels[lvl], np.float64)).mean(axis=(1, 2))
                err = np.abs(m - base).max(axis=1) / scale
                f = int(np.argmax(err))
                if err[f] > worst:
                    worst, at = float(err[f]), (lvl, f)
            out.append(self.finding("cubemap_mip_mismatch", None, "worst face-mean difference of a glossy level "
                                    "(>= 8 texels) vs level 0 (fraction of the mean radiance)", worst, cfg.cubemap_mip_mean_max,
                                    message=f"level {at[0]}, face {FACE_NAMES[at[1]]}", levels=len(levels)))
        sky = (ctx.inputs.entry.get("scene") or {}).get("environment") or {}
        if sky.get("type") in ("sky", "scene") and sky.get("zenith") is not None:
            err = cube_sky_error(ctx.inputs.environment[0], sky)
            f = int(np.argmax(err))
            out.append(self.finding("cubemap_face_orientation", None, "worst face error vs the sky gradient",
                                    err[f], cfg.cubemap_sky_error_max, message=f"face {FACE_NAMES[f]}",
                                    per_face={FACE_NAMES[i]: round(float(e), 4) for i, e in enumerate(err)}))
        return out


FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
CUBE_EDGE_NAMES: list[str] = []


def _dir_to_texel(d: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest (face, row, col) of directions (GL table, see scene.cube_face_directions)."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    ax = np.argmax(np.abs(d), axis=1)
    face = np.where(ax == 0, np.where(x > 0, 0, 1), np.where(ax == 1, np.where(y > 0, 2, 3), np.where(z > 0, 4, 5)))
    ma = np.abs(d[np.arange(len(d)), ax])
    sc = np.select([face == 0, face == 1, face == 2, face == 3, face == 4, face == 5], [-z, z, x, x, x, -x])
    tc = np.select([face == 0, face == 1, face == 2, face == 3, face == 4, face == 5], [-y, -y, z, -z, -y, -y])
    col = np.clip(((sc / ma + 1) / 2 * s).astype(np.int64), 0, s - 1)
    row = np.clip(((tc / ma + 1) / 2 * s).astype(np.int64), 0, s - 1)
    return face, row, col


def _border(s: int):
    """(side name, rows, cols, inward drow, dcol) of each face's four borders."""
    r = np.arange(s)
    return [("top", np.zeros(s, int), r, 1, 0), ("bottom", np.full(s, s - 1), r, -1, 0),
            ("left", r, np.zeros(s, int), 0, 1), ("right", r, np.full(s, s - 1), 0, -1)]


def cube_seam_ratios(faces: np.ndarray) -> tuple[np.ndarray, dict]:
    """Per face border (24 = 6 faces x 4 sides, each of the 12 edges seen from both faces):
    mean |across-edge step| / mean |inward step|, with a floor of 1 % of the map's range."""
    from .scene import cube_face_directions

    s = faces.shape[1]
    dirs = cube_face_directions(s)
    floor = 0.01 * max(float(np.ptp(faces)), 1e-12)
    ratios, steps = [], {}
    names = []
    for f in range(6):
        for name, rows, cols, dr, dc in _border(s):
            d = dirs[f, rows, cols]
            d_in = dirs[f, rows + dr, cols + dc]
            g, gr, gc = _dir_to_texel(2.0 * d - d_in, s)
            v = faces[f, rows, cols]
            across = np.abs(v - faces[g, gr, gc]).mean()
            inward = np.abs(v - faces[f, rows + dr, cols + dc]).mean()
            ratios.append((across + floor) / (inward + floor))
            steps[(f, name)] = across
            names.append(f"{FACE_NAMES[f]} {name}")
    if not CUBE_EDGE_NAMES:
        CUBE_EDGE_NAMES.extend(names)
    return np.asarray(ratios), steps


_ORIENTATIONS = [("rotated 90", lambda a: np.rot90(a, 1)), ("rotated 180", lambda a: np.rot90(a, 2)),
                 ("rotated 270", lambda a: np.rot90(a, 3)), ("flipped left-right", lambda a: a[:, ::-1]),
                 ("flipped up-down", lambda a: a[::-1]), ("transposed", lambda a: np.swapaxes(a, 0, 1)),
                 ("anti-transposed", lambda a: np.rot90(a, 2).swapaxes(0, 1))]


def cube_orientation_gain(faces: np.ndarray, f: int) -> tuple[float, str]:
    """How much better face f continues its neighbours re-oriented: (identity step / best other step, name)."""
    def step(fc):
        _, st = cube_seam_ratios(fc)
        return sum(v for (g, _), v in st.items() if g == f)

    base = step(faces)
    floor = 0.01 * max(float(np.ptp(faces)), 1e-12) * 4
    best, best_name = np.inf, "as it is"
    for name, fn in _ORIENTATIONS:
        fc = faces.copy()
        fc[f] = fn(faces[f])
        v = step(fc)
        if v < best:
            best, best_name = v, name
    return float((base + floor) / (best + floor)), best_name


def cube_sky_error(faces: np.ndarray, sky: dict, min_y: float = 0.05) -> np.ndarray:
    """Per face: median |texel - sky(direction)| / sky range over its texels above the horizon.

    pipeline/scene.py's sky gradient ``horizon + (zenith - horizon) * y``; only directions with
    y > min_y are compared (below the horizon the bake sees the ground quad and the asset's
    shadow, not the sky). Faces with no such texel (-Y) get 0.
    """
    from .scene import cube_face_directions

    s = faces.shape[1]
    d = cube_face_directions(s)
    z, h = (np.asarray(sky[k], np.float64) for k in ("zenith", "horizon"))
    k = float(sky.get("intensity", 1.0))
    y = d[..., 1:2]
    exp = (h + (z - h) * np.clip(y, 0.0, 1.0)) * k
    rng = max(float(np.ptp(exp[d[..., 1] > min_y])), 1e-6) if (d[..., 1] > min_y).any() else 1.0
    out = np.zeros(6)
    for f in range(6):
        m = d[f, ..., 1] > min_y
        if m.any():
            out[f] = np.median(np.abs(np.nan_to_num(faces[f][m]) - exp[f][m]).mean(-1)) / rng
    return out


# =========================================================================== geometry


class TangentFrames(Detector):
    name = "tangent_frames"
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
        cfg = ctx.config
        P = ctx.corner_positions
        uv = ctx.corner("corner_uvs")
        tan = ctx.corner("corner_tangents")
        N = ctx.corner("corner_normals")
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
        decided_h = good[:, None] & (np.abs(hand) > 0.2)
        decided_u = good[:, None] & (np.abs(along) > 0.2)
        bad_h = decided_h & (np.sign(hand) != np.sign(w))
        bad_u = decided_u & (along < 0)
        bad_w = ~np.isin(w, (-1.0, 1.0))
        tl = np.linalg.norm(T, axis=-1)
        bad_t = (np.abs(tl - 1.0) > 1e-2) | (np.abs(np.einsum("mck,mck->mc", G.unit(T)[0], N)) > 0.1)
        wgt = np.repeat(area2[:, None], 3, 1)
        out = [
            self.finding("tangent_handedness", None, "area fraction of corners whose sign disagrees with the uv "
                         "handedness", _frac(bad_h | bad_w, wgt), cfg.tangent_bad_area_fraction,
                         message=f"{int(bad_h.any(1).sum())} triangles, {int(bad_w.sum())} corners with w not +-1",
                         triangles=int(bad_h.any(1).sum())),
            self.finding("tangent_direction", None, "area fraction of corners whose tangent is not along +u or not "
                         "a unit vector orthogonal to N", _frac(bad_u | bad_t, wgt), cfg.tangent_bad_area_fraction,
                         message=f"{int(bad_u.any(1).sum())} triangles against +u, {int(bad_t.sum())} corners "
                         "not unit / orthogonal", triangles=int(bad_u.any(1).sum())),
        ]
        return out


class CreaseSplits(Detector):
    name = "crease_splits"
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
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        cfg = ctx.config
        crease = float(ctx.settings.get("crease_angle", 40.0))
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
        g = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(3 * m, 3 * m))
        group = connected_components(g, directed=False)[1]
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


class Topology(Detector):
    name = "topology"
    description = ("Open boundaries and non-manifold edges of the exported lo-poly against the hi-poly it "
                   "replaces: decimation keeps a closed mesh closed, so boundary length the hi-poly does not "
                   "have means missing faces or cracks (measured as extra boundary length / sqrt(surface "
                   "area)), and edges shared by more than two faces or by two faces wound the same way are "
                   "new non-manifold edges.")
    artifacts = ("missing_faces", "non_manifold")

    @staticmethod
    def boundary_length(points, faces) -> tuple[float, int, float]:
        e = G.manifold_edges(faces)
        f = np.asarray(faces)
        a, b = f.reshape(-1), f[:, [1, 2, 0]].reshape(-1)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        key = lo * (int(f.max()) + 1) + hi
        _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
        once = counts[inv] == 1
        p = np.asarray(points, np.float64)
        length = float(np.linalg.norm(p[a[once]] - p[b[once]], axis=1).sum())
        _, area2 = G.face_normals(p[f])
        return length, e.other, float(area2.sum() / 2.0)

    def check(self, ctx):
        cfg = ctx.config
        L_lo, other_lo, area = self.boundary_length(ctx.points, ctx.faces)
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


class FaceWinding(Detector):
    name = "face_winding"
    description = ("Each lo-poly face's winding (counter-clockwise = front, the USD's rightHanded orientation) "
                   "against its own corner normals and against the hi-poly surface it approximates (the face "
                   "normal of the hi-poly triangle nearest its centroid along +- its corner normals, within 5 % "
                   "of the diagonal). Back-face culling hides a flipped face in any "
                   "engine. Fractions of the surface area.")
    artifacts = ("flipped_faces",)

    def check(self, ctx):
        cfg = ctx.config
        fn, area2 = G.face_normals(ctx.corner_positions)
        out = []
        N = ctx.corner("corner_normals")
        if N is not None:
            own = np.einsum("mk,mk->m", fn, N.mean(axis=1)) < 0
            out.append(self.finding("flipped_faces", None, "area fraction wound against their own normals",
                                    _frac(own, area2), cfg.winding_own_fraction, message=f"{int(own.sum())} faces",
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
            vs_hi[found] = np.einsum("mk,mk->m", fn[found], hfn) < -0.25
            out.append(self.finding("flipped_faces", None, "area fraction facing against the hi-poly",
                                    _frac(vs_hi, area2), cfg.winding_hi_fraction, message=f"{int(vs_hi.sum())} faces "
                                    f"({int((~found).sum())} with no hi-poly surface within 5 % of the diagonal)",
                                    faces=int(vs_hi.sum())))
        return out


# =========================================================================== renders


def view_flip(ctx: AssetContext, view: str) -> dict:
    """FLIP of (reference, candidate) in a view, memoised on the context (the report shows its map)."""
    key = ("flip", view)
    if key not in ctx._renders:
        ref, cand = ctx.render(view, "ref"), ctx.render(view, "cand")
        with ctx.timed("flip"):
            asset = ref.mask | cand.mask
            ground_edge = ((ref.ground >= 0.5) != (cand.ground >= 0.5)) & ~asset
            ctx._renders[key] = flip(ref.color, cand.color, asset, ignore=ground_edge)
    return ctx._renders[key]


class _NeedsReference(Detector):
    def applies(self, ctx):
        return None if ctx.reference is not None else (ctx.reference_error or "no hi-poly reference")


class ImageMetrics(_NeedsReference):
    name = "image_metrics"
    description = ("Per view, reference (hi-poly, same lights / material / camera, no maps) vs candidate "
                   "(lo-poly + its maps, the chosen effects): NVIDIA FLIP mean over the asset's pixels on "
                   "tone-mapped sRGB images, and NaN / Inf pixels in either render.")
    artifacts = ("flip_error", "nan_pixels")

    def check(self, ctx):
        cfg = ctx.config
        out = []
        for v in ctx.views:
            f = view_flip(ctx, v.name)
            out.append(self.finding("flip_error", v.name, "FLIP mean over the asset", f["mean_asset"],
                                    cfg.flip_mean_max, message=f"p95 {f['p95_asset']:.3f}, frame mean "
                                    f"{f['mean_frame']:.4f}", p95=f["p95_asset"], frame_mean=f["mean_frame"]))
            n = nan_pixels(ctx.render(v.name, "cand").color) + nan_pixels(ctx.render(v.name, "ref").color)
            out.append(self.finding("nan_pixels", v.name, "NaN / Inf pixels", n, cfg.nan_pixels_max))
        return out


class Silhouette(_NeedsReference):
    name = "silhouette"
    description = ("Per view, the candidate's coverage against the reference's: intersection over union, and "
                   "holes — reference pixels the candidate leaves uncovered (flipped faces culled, missing faces, "
                   "cracks) that are enclosed by the candidate's coverage or lie deep (3 x hole_erode_px) inside "
                   "the reference, so a silhouette that decimation moved does not count.")
    artifacts = ("silhouette_mismatch", "silhouette_holes")

    def check(self, ctx):
        from scipy import ndimage

        cfg = ctx.config
        out = []
        for v in ctx.views:
            ref, cand = ctx.render(v.name, "ref"), ctx.render(v.name, "cand")
            iou = silhouette_iou(ref.mask, cand.mask)
            inner = erode(ref.mask, cfg.hole_erode_px)
            # a hole is enclosed by the candidate's coverage, or lies deep inside the reference
            # (a silhouette that decimation moved by a few pixels is neither). Depth is not used:
            # at grazing views a lo-poly under a relief (drawn by parallax) is far "behind" the
            # hi-poly along the ray without being a hole; missing faces are judged by Topology.
            enclosed = ndimage.binary_fill_holes(cand.mask)
            deep = erode(ref.mask, 3 * cfg.hole_erode_px)
            hole = inner & ~cand.mask & (enclosed | deep)
            frac = float(hole.sum() / max(inner.sum(), 1))
            out.append(self.finding("silhouette_mismatch", v.name, "silhouette IoU", iou, cfg.silhouette_iou_min,
                                    op=">="))
            out.append(self.finding("silhouette_holes", v.name, "fraction of the reference seen through",
                                    frac, cfg.hole_fraction, message=f"{int(hole.sum())} px", pixels=int(hole.sum())))
        return out


def shifted_min_angle(cand: np.ndarray, ref: np.ndarray, ref_mask: np.ndarray, judged: np.ndarray, shift: int,
                      good_deg: float = 0.0) -> np.ndarray:
    """Degrees from each judged candidate normal to the nearest reference normal within ``shift`` pixels.

    cand, ref: (h, w, 3) normals; ref_mask: (h, w) where the reference has surface; judged: (h, w)
    pixels to report. Returns the angles at the judged pixels (row-major order). Pixels whose
    unshifted angle is already <= good_deg keep it (the shifts are searched for the others only).
    """
    h, w = judged.shape
    ys, xs = np.nonzero(judged)
    best = G.angle_deg(cand[ys, xs].reshape(-1, 3), ref[ys, xs].reshape(-1, 3))
    todo = np.flatnonzero(best > good_deg)
    if todo.size == 0 or shift <= 0:
        return best
    ys, xs = ys[todo], xs[todo]
    c = cand[ys, xs].reshape(-1, 3)
    for dy in range(-shift, shift + 1):
        for dx in range(-shift, shift + 1):
            if dy == 0 and dx == 0:
                continue
            y2, x2 = np.clip(ys + dy, 0, h - 1), np.clip(xs + dx, 0, w - 1)
            ang = G.angle_deg(c, ref[y2, x2].reshape(-1, 3))
            best[todo] = np.minimum(best[todo], np.where(ref_mask[y2, x2], ang, np.inf))
    return best


class ShadingNormals(_NeedsReference):
    name = "shading_normals"
    description = ("Per view, the shading normal the candidate's shader ends up with (debug view: normal map, "
                   "parallax, frames all applied) against the hi-poly's, at pixels where both show the same "
                   "surface (depths within normal_depth_rel diagonals, silhouettes eroded): the fraction off "
                   "by more than normal_bad_deg from every reference normal within normal_shift_px pixels. Catches what the texel checks cannot see in isolation: a "
                   "frame/map mismatch, averaged creases, inverted faces, wrong normal-map space.")
    artifacts = ("shading_normal_mismatch",)

    def check(self, ctx):
        cfg = ctx.config
        out = []
        for v in ctx.views:
            c, r = ctx.render(v.name, "cand"), ctx.render(v.name, "ref")
            both = erode(c.mask, 2) & erode(r.mask, 2)
            with np.errstate(invalid="ignore"):
                both &= np.abs(c.depth - r.depth) < cfg.normal_depth_rel * ctx.diagonal
            a = shifted_min_angle(c.normals, r.normals, r.mask, both, cfg.normal_shift_px,
                                  good_deg=cfg.normal_bad_deg)
            frac = float((a > cfg.normal_bad_deg).mean()) if a.size else 0.0
            out.append(self.finding("shading_normal_mismatch", v.name,
                                    f"fraction of pixels with normals > {cfg.normal_bad_deg:g} deg apart", frac,
                                    cfg.normal_bad_fraction,
                                    message=f"median {np.median(a) if a.size else 0:.1f} deg over {a.size} px",
                                    median_deg=float(np.median(a)) if a.size else 0.0, pixels=int(a.size)))
        return out


class Shadows(Detector):
    name = "shadows"
    description = ("Per view and shadow-casting light, the shadow map's visibility (debug view) against exact "
                   "visibility: Embree shadow rays towards the light from each pixel's world position "
                   "(reconstructed from the depth buffer, validator.render.world_positions) against the "
                   "candidate's own geometry — what its shadow map holds. Lit receivers in shadow are acne, "
                   "shadowed receivers lit are peter-panning / light leaks; pixels within shadow_edge_band_px of "
                   "an exact shadow edge (PCF penumbra) and receivers facing the light less than shadow_min_cos "
                   "are not judged.")
    artifacts = ("shadow_acne", "peter_panning")
    MAX_LIGHTS = 2

    def applies(self, ctx):
        if not ctx.selection.chosen.shadows:
            return f"shadows not used ({ctx.selection.reasons.get('shadows')})"
        return None

    def check(self, ctx):
        from scipy import ndimage

        from .render import world_positions

        cfg = ctx.config
        out = []
        casting = [i for i, l in enumerate(ctx.lights) if l.casts_shadows][: self.MAX_LIGHTS]
        scene = ctx.lo_scene
        fn, _ = G.face_normals(ctx.corner_positions)
        eps = 2e-4 * ctx.diagonal
        for v in ctx.views:
            cam = ctx.cameras[v.name]
            for i in casting:
                L = np.asarray(ctx.lights[i].direction, np.float64)
                res = ctx.render(v.name, f"cand_shadow{i}")
                vis = res.color[..., 0]
                asset = erode(res.mask, 1)
                ground = erode(res.ground >= 0.5, 1) & ~grow(res.mask, 1)
                pos = world_positions(res.depth, cam)
                h, w = vis.shape
                n = np.zeros((h, w, 3))
                n[ground] = (0.0, 1.0, 0.0)
                with ctx.timed("shadow_rays"):
                    idx = np.flatnonzero(asset.reshape(-1))
                    p_a = pos.reshape(-1, 3)[idx]
                    eye = np.asarray(cam.eye)
                    prim = scene.cast(np.broadcast_to(eye, p_a.shape), p_a - eye)
                    tri_ok = prim.hit
                    nn = np.zeros_like(p_a)
                    nn[tri_ok] = fn[prim.triangle[tri_ok]]
                    flip_n = np.einsum("ij,ij->i", nn, eye - p_a) < 0
                    nn[flip_n] *= -1
                    n.reshape(-1, 3)[idx] = nn
                    recv = (asset | ground) & (np.einsum("hwk,k->hw", n, L) > cfg.shadow_min_cos)
                    ridx = np.flatnonzero(recv.reshape(-1))
                    p_r = pos.reshape(-1, 3)[ridx]
                    o = p_r + n.reshape(-1, 3)[ridx] * eps + L * eps
                    hits = scene.cast(o, np.broadcast_to(L, o.shape))
                lit = np.zeros((h, w), bool)
                lit.reshape(-1)[ridx] = ~hits.hit
                shadowed = recv & ~lit
                edge = (ndimage.binary_dilation(lit, iterations=1) & ndimage.binary_dilation(shadowed, iterations=1))
                band = ndimage.binary_dilation(edge, iterations=max(cfg.shadow_edge_band_px, 1))
                judged_lit = lit & ~band & asset
                judged_dark = shadowed & ~band
                acne = judged_lit & (vis < 0.5)
                leak = judged_dark & (vis > 0.5)
                fa = float(acne.sum() / max(judged_lit.sum(), 1))
                fl = float(leak.sum() / max(judged_dark.sum(), 1))
                tag = f" (light {i})" if len(casting) > 1 else ""
                out.append(self.finding("shadow_acne", v.name, f"fraction of lit asset pixels in shadow{tag}", fa,
                                        cfg.shadow_acne_fraction, message=f"{int(acne.sum())} of "
                                        f"{int(judged_lit.sum())} px", pixels=int(acne.sum()), light=i))
                out.append(self.finding("peter_panning", v.name, f"fraction of shadowed pixels lit{tag}", fl,
                                        cfg.shadow_leak_fraction, message=f"{int(leak.sum())} of "
                                        f"{int(judged_dark.sum())} px", pixels=int(leak.sum()), light=i))
        return out


class Displacement(_NeedsReference):
    name = "displacement"
    description = ("Displacement mapping as a cross-check of the height map: the lo-poly tessellated and displaced "
                   "along its normals by the height map (texel * scale + bias) must approach the hi-poly's "
                   "silhouette. Per view, the mean distance (pixels) from each pixel of the reference's silhouette "
                   "boundary to the nearest boundary pixel of the displaced render may be at most "
                   "displacement_fraction of the bare lo-poly's, or displacement_floor_px. Measured from the "
                   "reference's side only, so the thin cracks that split normals tear at hard edges (extra "
                   "boundary inside the surface) cannot count against it; a wrong scale, sign or bias moves the "
                   "whole outline.")
    artifacts = ("displacement_silhouette",)

    def applies(self, ctx):
        why = super().applies(ctx)
        if why:
            return why
        if ctx.material.height_map is None or ctx.corner("corner_uvs") is None or ctx.corner("corner_normals") is None:
            return "no height map (or no uvs / normals)"
        return None

    def check(self, ctx):
        from scipy import ndimage

        def boundary(mask):
            return mask & ~ndimage.binary_erosion(mask)

        cfg = ctx.config
        mesh, level = ctx.displaced_mesh
        out = []
        for v in ctx.views:
            ref, lo = ctx.render(v.name, "ref").mask, ctx.render(v.name, "cand").mask
            disp = ctx.render(v.name, "displaced_uv").mask
            edge = boundary(ref)
            if not edge.any():
                continue
            d_lo = float(ndimage.distance_transform_edt(~boundary(lo))[edge].mean())
            d_disp = float(ndimage.distance_transform_edt(~boundary(disp))[edge].mean())
            allowed = max(cfg.displacement_fraction * d_lo, cfg.displacement_floor_px)
            out.append(self.finding("displacement_silhouette", v.name, "mean distance from the reference outline to "
                                    "the displaced lo-poly's (px)", d_disp, allowed,
                                    message=f"bare lo-poly {d_lo:.2f} px; tessellation level {level} "
                                    f"({mesh.n_triangles} triangles)", bare_lo_px=d_lo))
        return out


class Parallax(Detector):
    name = "parallax"
    description = ("At the grazing view, the uv the parallax march ends at (debug view) with the configured "
                   "layer count vs four times as many (stair-stepping: the march has not converged), and vs the "
                   "uv of the lo-poly really tessellated and displaced by the height map along its normals "
                   "(swimming: the march does not follow the displacement it encodes — wrong frame, direction "
                   "or scale in the shader's reading). 90th percentiles, in texels of the height map.")
    artifacts = ("parallax_stair_stepping", "parallax_swimming")

    def applies(self, ctx):
        if ctx.selection.chosen.parallax is None:
            return f"parallax not used ({ctx.selection.reasons.get('parallax')})"
        return None

    def check(self, ctx):
        from .render import world_positions

        cfg = ctx.config
        v = ctx.grazing_view.name
        L = ctx.selection.chosen.parallax_layers
        L4 = min(4 * L, 256)
        tw = ctx.texel_world
        a = ctx.render(v, f"cand_uv{L}")
        b = ctx.render(v, f"cand_uv{L4}")
        both = erode(a.mask, 2) & erode(b.mask, 2)
        pa, oka = ctx.uv_to_surface(a.color[both][:, :2], displaced=True)
        pb, okb = ctx.uv_to_surface(b.color[both][:, :2], displaced=True)
        ok = oka & okb
        d = np.linalg.norm(pa - pb, axis=1)[ok] / tw
        out = [self.finding("parallax_stair_stepping", v, f"p90 distance between the points seen with {L} and "
                            f"{L4} layers (texels)", np.percentile(d, 90) if d.size else 0.0,
                            cfg.parallax_step_texels, pixels=int(d.size), texel_world=tw)]
        mesh, level = ctx.displaced_mesh
        real = ctx.render(v, "displaced_uv")
        both = erode(a.mask, 3) & erode(real.mask, 3)
        seen_real = world_positions(real.depth, ctx.cameras[v])[both]
        seen_pom, ok = ctx.uv_to_surface(a.color[both][:, :2], displaced=True)
        d = np.where(ok, np.linalg.norm(seen_pom - seen_real, axis=1) / tw, np.inf)
        off = float((~ok).mean()) if ok.size else 0.0
        p90 = float(np.percentile(d, 90)) if d.size else 0.0
        out.append(self.finding("parallax_swimming", v, "p90 distance from the point the march sees to the really "
                                "displaced surface (texels)", p90, cfg.parallax_swim_texels,
                                message=f"median {np.median(d) if d.size else 0:.2f} texels, {off:.1%} of pixels "
                                f"marched off every chart; tessellation level {level} ({mesh.n_triangles} triangles)",
                                pixels=int(d.size), off_chart=off, texel_world=tw))
        return out


# =========================================================================== registry

DETECTORS: tuple[type[Detector], ...] = (
    TextureFiles, NonFiniteData, UsdContract,
    NormalMapTexels, HeightMap, BumpVsNormalMap, Padding, UVSeams, Cubemap,
    TangentFrames, CreaseSplits, Topology, FaceWinding,
    ImageMetrics, Silhouette, ShadingNormals, Shadows, Parallax, Displacement,
)


def detector_names() -> list[str]:
    return [d.name for d in DETECTORS]


def all_detectors() -> list[Detector]:
    return [d() for d in DETECTORS]


__all__ = ["Detector", "DETECTORS", "detector_names", "all_detectors", "view_flip", "cube_seam_ratios",
           "cube_orientation_gain", "cube_sky_error"] + [d.__name__ for d in DETECTORS]
