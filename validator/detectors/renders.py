"""Render detectors: the candidate (lo-poly + maps) against the hi-poly reference, view by view."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .. import geometry as G
from ..metrics import flip_inputs, flip_map, flip_summary, nan_pixels, silhouette_iou
from .base import Detector, table_key

if TYPE_CHECKING:
    from ..context import AssetContext


def request_flip(ctx: AssetContext, view: str) -> None:
    """Render the view's reference and candidate (if not yet) and start their FLIP map on
    ctx.helper (a spare core's process, or here when it is asked for); view_flip takes it."""
    if ("flip", view) in ctx._renders or ("flip_pending", view) in ctx._renders:
        return
    ref, cand = ctx.render(view, "ref"), ctx.render(view, "cand")
    with ctx.timed("flip"):
        asset = ref.mask | cand.mask
        ground_edge = ((ref.ground >= 0.5) != (cand.ground >= 0.5)) & ~asset
        inputs = flip_inputs(ref.color, cand.color, asset, ignore=ground_edge)
        pending = None if inputs.crop is None else ctx.helper.submit(flip_map, inputs.ref, inputs.cand)
        ctx._renders[("flip_pending", view)] = (inputs, pending)


def view_flip(ctx: AssetContext, view: str) -> dict:
    """FLIP of (reference, candidate) in a view (metrics.flip_summary's dict), memoised on the
    context (the report shows its map)."""
    key = ("flip", view)
    if key not in ctx._renders:
        request_flip(ctx, view)
        inputs, pending = ctx._renders.pop(("flip_pending", view))
        with ctx.timed("flip"):
            ctx._renders[key] = flip_summary(inputs, None if pending is None else pending.value())
    return ctx._renders[key]


class _NeedsReference(Detector):
    def applies(self, ctx):
        return None if ctx.reference is not None else (ctx.reference_error or "no hi-poly reference")


@dataclass(frozen=True)
class ImageMetricsThresholds:
    """image_metrics: FLIP and NaN pixels of candidate vs reference, per view."""

    # FLIP mean over the asset's pixels (union of both silhouettes). Clean demo assets 0.012-0.082,
    # test library 0.009-0.044 (decimation, normal-map filtering at 512²); brick_wall's POM 0.17.
    flip_mean_max: float = table_key(0.16, float, 0.0, 1.0)
    nan_pixels_max: int = table_key(0, int, 0, 1 << 40)  # NaN / Inf pixels in either render


class ImageMetrics(_NeedsReference):
    name = "image_metrics"
    thresholds = ImageMetricsThresholds
    description = ("Per view, reference (hi-poly, same lights / material / camera, no maps) vs candidate "
                   "(lo-poly + its maps, the chosen effects): NVIDIA FLIP mean over the asset's pixels on "
                   "tone-mapped sRGB images, and NaN / Inf pixels in either render. FLIP is not judged in a view "
                   "too coarse to judge (the asset's narrowest extent under min_resolved_px pixels).")
    artifacts = ("flip_error", "nan_pixels")

    def prefetch(self, ctx):
        # every judged view's FLIP starts on the spare core while the other detectors run
        for v in ctx.views:
            if not ctx.too_coarse(v.name):
                request_flip(ctx, v.name)

    def check(self, ctx):
        cfg = ctx.config.image_metrics
        out = []
        for v in ctx.views:
            if not ctx.too_coarse(v.name):  # else validate_asset reports the view as too coarse to judge
                f = view_flip(ctx, v.name)
                out.append(self.finding("flip_error", v.name, "FLIP mean over the asset", f["mean_asset"],
                                        cfg.flip_mean_max, message=f"p95 {f['p95_asset']:.3f}, frame mean "
                                        f"{f['mean_frame']:.4f}", p95=f["p95_asset"], frame_mean=f["mean_frame"]))
            n = nan_pixels(ctx.render(v.name, "cand").color) + nan_pixels(ctx.render(v.name, "ref").color)
            out.append(self.finding("nan_pixels", v.name, "NaN / Inf pixels", n, cfg.nan_pixels_max))
        return out


@dataclass(frozen=True)
class SilhouetteThresholds:
    """silhouette: the candidate's coverage against the reference's, per view."""

    # Silhouette IoU of candidate vs reference. Clean: 0.978-0.999 (decimation); flipped or missing
    # faces punch holes and drop it.
    silhouette_iou_min: float = table_key(0.95, float, 0.0, 1.0)
    # Holes: reference pixels (eroded by hole_erode_px) the candidate leaves empty, enclosed by its
    # coverage or deeper than deep_factor x hole_erode_px inside the reference, as a fraction of
    # them. Clean: < 0.5 %.
    hole_erode_px: int = table_key(3, int, 0, 64)
    hole_fraction: float = table_key(0.01, float, 0.0, 1.0)
    deep_factor: int = 3  # fixed


class Silhouette(_NeedsReference):
    name = "silhouette"
    thresholds = SilhouetteThresholds
    description = ("Per view, the candidate's coverage against the reference's: intersection over union, and "
                   "holes — reference pixels the candidate leaves uncovered (flipped faces culled, missing faces, "
                   "cracks) that are enclosed by the candidate's coverage or lie deep (3 x hole_erode_px) inside "
                   "the reference, so a silhouette that decimation moved does not count. A view too coarse to "
                   "judge (the asset's narrowest extent under min_resolved_px pixels) is reported as such.")
    artifacts = ("silhouette_mismatch", "silhouette_holes")

    def check(self, ctx):
        from ..morphology import erode, fill_holes

        cfg = ctx.config.silhouette
        out = []
        for v in ctx.views:
            if ctx.too_coarse(v.name):
                continue  # validate_asset reports the view as too coarse to judge
            ref, cand = ctx.render(v.name, "ref"), ctx.render(v.name, "cand")
            iou = silhouette_iou(ref.mask, cand.mask)
            inner = erode(ref.mask, cfg.hole_erode_px)
            # a hole is enclosed by the candidate's coverage, or lies deep inside the reference
            # (a silhouette that decimation moved by a few pixels is neither). Depth is not used:
            # at grazing views a lo-poly under a relief (drawn by parallax) is far "behind" the
            # hi-poly along the ray without being a hole; missing faces are judged by Topology.
            enclosed = fill_holes(cand.mask)
            deep = erode(ref.mask, cfg.deep_factor * cfg.hole_erode_px)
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


@dataclass(frozen=True)
class ShadingNormalsThresholds:
    """shading_normals: the candidate's shading normals (debug view) against the hi-poly's."""

    # Judged where candidate and reference see the same surface (depths within normal_depth_rel
    # diagonals, both silhouettes eroded by edge_erode_px): pixels whose normal differs by more than
    # normal_bad_deg from every reference normal within normal_shift_px pixels (sub-pixel relief such
    # as brick_wall's 5-texel bevels lands a pixel off in either render: 7.9 % of its pixels without
    # the shift). Clean: <= 0.5 %; averaged creases, sRGB-encoded maps: > 6 %.
    normal_depth_rel: float = table_key(0.01, float, 0.0, 10.0)
    normal_shift_px: int = table_key(1, int, 0, 4)
    normal_bad_deg: float = table_key(35.0, float, 0.0, 180.0)
    normal_bad_fraction: float = table_key(0.06, float, 0.0, 1.0)
    edge_erode_px: int = 2  # fixed


class ShadingNormals(_NeedsReference):
    name = "shading_normals"
    thresholds = ShadingNormalsThresholds
    description = ("Per view, the shading normal the candidate's shader ends up with (debug view: normal map, "
                   "parallax, frames all applied) against the hi-poly's, at pixels where both show the same "
                   "surface (depths within normal_depth_rel diagonals, silhouettes eroded): the fraction off "
                   "by more than normal_bad_deg from every reference normal within normal_shift_px pixels. Catches what the texel checks cannot see in isolation: a "
                   "frame/map mismatch, averaged creases, inverted faces, wrong normal-map space.")
    artifacts = ("shading_normal_mismatch",)

    def check(self, ctx):
        from ..morphology import erode

        cfg = ctx.config.shading_normals
        out = []
        for v in ctx.views:
            c, r = ctx.render(v.name, "cand"), ctx.render(v.name, "ref")
            both = erode(c.mask, cfg.edge_erode_px) & erode(r.mask, cfg.edge_erode_px)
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


@dataclass(frozen=True)
class ShadowsThresholds:
    """shadows: the shadow map's visibility against Embree shadow rays from the reconstructed
    positions (against the candidate's own geometry, which is what its shadow map holds)."""

    # Lit pixels in shadow (acne) and shadowed pixels lit (peter-panning / light leaks), outside a
    # band of shadow_edge_band_px around the exact shadow edge; receivers facing the light less than
    # shadow_min_cos are not judged. Clean: <= 0.12 %; no bias: acne ~50 %; a 30-texel normal
    # offset: leaks ~16 %.
    shadow_edge_band_px: int = table_key(4, int, 0, 64)
    shadow_min_cos: float = table_key(0.2, float, 0.0, 1.0)
    shadow_acne_fraction: float = table_key(0.02, float, 0.0, 1.0)
    shadow_leak_fraction: float = table_key(0.05, float, 0.0, 1.0)
    # Fixed: the first max_lights shadow-casting lights are judged; silhouettes (asset and ground)
    # are eroded by edge_erode_px; shadow rays start ray_offset_diagonals bbox diagonals off the
    # surface, along its normal and towards the light.
    max_lights: int = 2
    edge_erode_px: int = 1
    ray_offset_diagonals: float = 2e-4


class Shadows(Detector):
    name = "shadows"
    thresholds = ShadowsThresholds
    description = ("Per view and shadow-casting light, the shadow map's visibility (debug view) against exact "
                   "visibility: Embree shadow rays towards the light from each pixel's world position "
                   "(reconstructed from the depth buffer, validator.render.world_positions) against the "
                   "candidate's own geometry — what its shadow map holds. Lit receivers in shadow are acne, "
                   "shadowed receivers lit are peter-panning / light leaks; pixels within shadow_edge_band_px of "
                   "an exact shadow edge (PCF penumbra) and receivers facing the light less than shadow_min_cos "
                   "are not judged.")
    artifacts = ("shadow_acne", "peter_panning")

    def applies(self, ctx):
        if not ctx.selection.chosen.shadows:
            return f"shadows not used ({ctx.selection.reasons.get('shadows')})"
        return None

    def check(self, ctx):
        from ..morphology import dilate, erode
        from ..render import world_positions

        cfg = ctx.config.shadows
        out = []
        casting = [i for i, l in enumerate(ctx.lights) if l.casts_shadows][: cfg.max_lights]
        scene = ctx.lo_scene
        fn, _ = G.face_normals(ctx.corner_positions)
        eps = cfg.ray_offset_diagonals * ctx.diagonal
        for v in ctx.views:
            cam = ctx.cameras[v.name]
            for i in casting:
                L = np.asarray(ctx.lights[i].direction, np.float64)
                res = ctx.render(v.name, f"cand_shadow{i}")
                vis = res.color[..., 0]
                asset = erode(res.mask, cfg.edge_erode_px)
                ground = erode(res.ground >= 0.5, cfg.edge_erode_px) & ~dilate(res.mask, cfg.edge_erode_px)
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
                edge = dilate(lit, 1) & dilate(shadowed, 1)
                band = dilate(edge, max(cfg.shadow_edge_band_px, 1))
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


@dataclass(frozen=True)
class DisplacementThresholds:
    """displacement: the outline of the lo-poly displaced by the height map vs the hi-poly's."""

    # Per view, the mean distance (px) from the reference boundary to the displaced render's may be
    # at most displacement_fraction of the bare lo-poly's, or displacement_floor_px: the floor is
    # for a lo-poly already on the hi-poly's outline (a decimation refitted to it), where half of an
    # almost zero distance would leave no room for the boundary's sub-pixel noise; it stays several
    # times above what clean builds measure and below what a height map at 2.5x its scale gives
    # (the measurements are in the commit that set it).
    displacement_fraction: float = table_key(0.5, float, 0.0, 10.0)
    displacement_floor_px: float = table_key(0.15, float, 0.0, 1e3)


class Displacement(_NeedsReference):
    name = "displacement"
    thresholds = DisplacementThresholds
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
        from ..morphology import boundary, distance_to

        cfg = ctx.config.displacement
        mesh, level = ctx.displaced_mesh
        out = []
        for v in ctx.views:
            ref, lo = ctx.render(v.name, "ref").mask, ctx.render(v.name, "cand").mask
            disp = ctx.render(v.name, "displaced_uv").mask
            edge = boundary(ref)
            if not edge.any():
                continue
            d_lo = float(distance_to(boundary(lo))[edge].mean())
            d_disp = float(distance_to(boundary(disp))[edge].mean())
            allowed = max(cfg.displacement_fraction * d_lo, cfg.displacement_floor_px)
            out.append(self.finding("displacement_silhouette", v.name, "mean distance from the reference outline to "
                                    "the displaced lo-poly's (px)", d_disp, allowed,
                                    message=f"bare lo-poly {d_lo:.2f} px; tessellation level {level} "
                                    f"({mesh.n_triangles} triangles)", bare_lo_px=d_lo))
        return out


@dataclass(frozen=True)
class ParallaxThresholds:
    """parallax: at the grazing view, the surface point the march ends at vs the march with more
    layers and vs the lo-poly really displaced by the height map."""

    # 90th percentiles in texels: vs converged_layer_factor x the layers (stair-stepping) and vs the
    # displaced lo-poly (swimming). Clean tile: 0.02 / 1.8; steep with 4 layers: 7 / 9; brick_wall
    # (POM marching across its 78 charts): 1.2 / 60.
    parallax_step_texels: float = table_key(1.5, float, 0.0, 1e6)
    parallax_swim_texels: float = table_key(4.0, float, 0.0, 1e6)
    # Fixed: the converged march has this many times the layers, at most max_layers (the renderer's
    # limit); silhouettes are eroded by edge_erode_px (stair-stepping) / swim_erode_px (swimming).
    converged_layer_factor: int = 4
    max_layers: int = 256
    edge_erode_px: int = 2
    swim_erode_px: int = 3


class Parallax(Detector):
    name = "parallax"
    thresholds = ParallaxThresholds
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
        from ..morphology import erode
        from ..render import world_positions

        cfg = ctx.config.parallax
        v = ctx.grazing_view.name
        L = ctx.selection.chosen.parallax_layers
        L4 = min(cfg.converged_layer_factor * L, cfg.max_layers)
        tw = ctx.texel_world
        a = ctx.render(v, f"cand_uv{L}")
        b = ctx.render(v, f"cand_uv{L4}")
        both = erode(a.mask, cfg.edge_erode_px) & erode(b.mask, cfg.edge_erode_px)
        pa, oka = ctx.uv_to_surface(a.color[both][:, :2], displaced=True)
        pb, okb = ctx.uv_to_surface(b.color[both][:, :2], displaced=True)
        ok = oka & okb
        d = np.linalg.norm(pa - pb, axis=1)[ok] / tw
        out = [self.finding("parallax_stair_stepping", v, f"p90 distance between the points seen with {L} and "
                            f"{L4} layers (texels)", np.percentile(d, 90) if d.size else 0.0,
                            cfg.parallax_step_texels, pixels=int(d.size), texel_world=tw)]
        mesh, level = ctx.displaced_mesh
        real = ctx.render(v, "displaced_uv")
        both = erode(a.mask, cfg.swim_erode_px) & erode(real.mask, cfg.swim_erode_px)
        seen_real = world_positions(real.depth, ctx.cameras[v])[both]
        seen_pom, ok = ctx.uv_to_surface(a.color[both][:, :2], displaced=True)
        d = np.where(ok, np.linalg.norm(seen_pom - seen_real, axis=1) / tw, np.inf)
        off = float((~ok).mean()) if ok.size else 0.0
        with np.errstate(invalid="ignore"):  # numpy interpolates two off-chart (inf) pixels to inf - inf
            p90 = float(np.percentile(d, 90)) if d.size else 0.0
            median = float(np.median(d)) if d.size else 0.0
        if np.isnan(p90):  # the 90th percentile lies among the pixels marched off every chart
            p90 = float("inf")
        out.append(self.finding("parallax_swimming", v, "p90 distance from the point the march sees to the really "
                                "displaced surface (texels)", p90, cfg.parallax_swim_texels,
                                message=f"median {median:.2f} texels, {off:.1%} of pixels "
                                f"marched off every chart; tessellation level {level} ({mesh.n_triangles} triangles)",
                                pixels=int(d.size), off_chart=off, texel_world=tw))
        return out
