"""Colour and occlusion detectors: the base-colour and ambient-occlusion maps judged at texel centres
against the hi-poly (its own colours, occlusion traced again), and the maps the settings ask for
against what the material wires.

- DeclaredMaps: a map the manifest's settings ask for (and the bake made) that the USD material
  does not wire: the asset renders grey / unoccluded in an engine, silently.
- BaseColorTexels: at the probe texels (validator.context.TexelProbe: the hi-poly point the baker
  finds), the base-colour map decoded as its ``sourceColorSpace`` declares against the hi-poly's
  own colour there (vertex colours x texture, blended as the baker blends them,
  pipeline.bake.surface_maps.base_color_values); read the other way (linear stored where sRGB is
  declared, or the reverse) it fitting better names the colour space; the map being the
  occlusion map's file or texels, or grey where the hi-poly is colourful, names swapped maps.
- OcclusionTexels: the occlusion map against ambient occlusion traced again at the probe texels
  (the baker's rays, ``ao_rays_reference`` of them, from where the settings' ``ao_origin`` says),
  allowing the noise of both ray counts; a colour image (three differing channels) or the
  base-colour map's file wired as occlusion names swapped maps.
- RenderedBaseColor: through the renders, per view, the unlit albedo the candidate draws (its
  base-colour map as an engine samples it) against the reference's (the hi-poly's vertex
  colours and / or its textures, each part with its own), where both show the same surface; a miss is named by the simple model that explains
  it: swapped channels, one sRGB decode too many / too few, a flat (missing or blank) map. The
  lit renders compare colour too (the FLIP of ImageMetrics) but never draw the occlusion map: the
  reference has no baked occlusion to match it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.compute.arrays import extent
from pipeline.schema import ASSET

from .base import Detector, table_key
from .texels import probe_texels

# settings.maps entry -> the USD material's texture kind (pipeline.export.usd.read_asset_usd) wiring it:
# the PreviewSurface input normal, displacement, diffuseColor, occlusion (the object-space map and the
# other baked maps ride on their own texture prims, wired to no surface input)
WIRED_MAPS = {"normal_tangent": "normal", "height": "height", "base_color": "base_color", "ao": "occlusion"}


def _same_file(ctx, a: str, b: str) -> bool:
    ta, tb = ctx.inputs.textures.get(a), ctx.inputs.textures.get(b)
    return bool(ta is not None and tb is not None and ta.path is not None and tb.path is not None
                and ta.path.resolve() == tb.path.resolve())


def _unjudgeable(ctx, kind: str, label: str) -> str | None:
    """Why the ``kind`` map cannot be judged at the probe texels against the hi-poly, or None."""
    t = ctx.inputs.textures.get(kind)
    if t is None or not t.ok:
        return f"no readable {label} map"
    if ctx.probe is None:
        return "no uvs"
    if ctx.reference is None:
        return f"no hi-poly: {ctx.reference_error}"
    return None


def _probe_hits(ctx):
    """(probe, truth, ok): the probe texels and the hi-poly hits found for them, ok where found."""
    probe = ctx.probe
    truth = probe.truth(ctx) if probe is not None else None
    if truth is None:
        return probe, None, None
    return probe, truth, truth["ok"]


class DeclaredMaps(Detector):
    name = "declared_maps"
    description = ("Each tangent-space normal / height / base-colour / ambient-occlusion map the manifest's "
                   "settings.maps asks for — and the bake made (a hi-poly without colours bakes no base colour, "
                   "and says so in its warnings) — is wired into the USD material (normal / displacement / "
                   "diffuseColor / occlusion through a UsdUVTexture whose st reads a primvar). A map baked but "
                   "not wired renders flat, grey or unoccluded in every engine, with no error — on a smooth asset "
                   "it may even look right.")
    artifacts = ("map_not_wired",)

    def _expected(self, ctx) -> list[str]:
        maps = (ctx.settings or {}).get("maps") or ()
        warnings = " ".join(ctx.inputs.entry.get("warnings") or ())
        return [m for m in WIRED_MAPS if m in maps and f"{m} not baked" not in warnings]

    def applies(self, ctx):
        return None if self._expected(ctx) else "the settings ask for no map a surface input wires"

    def check(self, ctx):
        out = []
        for m in self._expected(ctx):
            kind = WIRED_MAPS[m]
            info = ctx.inputs.usd["textures"].get(kind)
            if info is None:
                wired, message = False, f"settings.maps has {m} but the material wires no {kind} texture"
            elif not info.get("st_primvar"):  # its st input reads no primvar: sampled at its fallback uv
                wired, message = False, (f"{m}: the {kind} texture's st input reads no primvar (an engine samples "
                                         "it at one uv everywhere)")
            else:
                wired, message = True, f"{m}: wired as {kind}, read at primvar {info['st_primvar']}"
            out.append(self.finding("map_not_wired", None, f"{m} map asked for and not wired", 0 if wired else 1, 0,
                                    message=message, map=m))
        return out


@dataclass(frozen=True)
class BaseColorTexelsThresholds:
    """base_color_texels: the base-colour map vs the hi-poly's colours at the probe texels."""

    # Mean absolute difference (linear RGB, per channel) allowed between the map, decoded as its
    # sourceColorSpace declares, and the hi-poly's colour at the probe texels. Clean: ~0.001-0.01
    # (8-bit quantisation, texels at chart borders); linear values stored in an sRGB-declared map:
    # ~0.1-0.2 for mid-tone colours.
    base_color_error_max: float = table_key(0.05, float, 0.0, 1.0)
    # Fixed parts of the rule: the colour space is named wrong when the other decode fits better
    # by this mean difference (colours near 0 and 1, the same in either space, cannot tell) ...
    color_space_margin: float = 0.01
    # ... and the map is the occlusion map when its texels differ from that map's by less than this
    # (mean, every channel against the occlusion value) while it misses the hi-poly's colours;
    swapped_match_max: float = 0.02
    # ... or when it is grey (one channel, or channels within grey_spread_max of each other, mean)
    # where the hi-poly's colours spread more than colourful_spread_min across channels (mean);
    grey_spread_max: float = 0.01
    colourful_spread_min: float = 0.05
    # fewer probe texels with a hi-poly hit than this judge nothing.
    min_texels: int = 100


class BaseColorTexels(Detector):
    name = "base_color_texels"
    thresholds = BaseColorTexelsThresholds
    description = ("At random texel centres inside the charts the base-colour map, decoded as its "
                   "sourceColorSpace declares (sRGB: decoded to linear), is compared with the hi-poly's own "
                   "colour at the point the baker's ray finds (vertex colours x texture, interpolated as the "
                   "baker does). Too far off is base_color_mismatch; the map fitting better read in the "
                   "other colour space (linear values stored in an sRGB-declared 8-bit file, or sRGB codes "
                   "declared raw) is base_color_color_space; the map being the occlusion map (its file, "
                   "or its texels) or a grey map where the hi-poly is colourful is swapped_maps.")
    artifacts = ("base_color_mismatch", "base_color_color_space", "swapped_maps")

    def applies(self, ctx):
        why = _unjudgeable(ctx, "base_color", "base-colour")
        if why:
            return why
        if ctx.hi_appearance is None:
            return "the hi-poly has no colours or textures to compare with"
        return None

    def check(self, ctx):
        from pipeline.bake.surface_maps import base_color_values
        from pipeline.mesh.appearance import srgb_to_linear

        lim: BaseColorTexelsThresholds = ctx.config.base_color_texels
        probe, truth, ok = _probe_hits(ctx)
        info = ctx.inputs.usd["textures"]["base_color"]
        declared = str(info.get("sourceColorSpace") or "auto")
        data = ctx.inputs.textures["base_color"].data
        if ok is None or ok.sum() < lim.min_texels:
            return [self.finding("base_color_mismatch", None, "probe texels with a hi-poly hit", 0, 0,
                                 message="too few texels found the hi-poly: not judged")]
        with ctx.timed("base_color_texels"):
            want = base_color_values(ctx.hi_appearance, truth["tri"][ok], truth["bary"][ok]).T  # (k, 3) linear
            raw = probe_texels(ctx, probe, data).astype(np.float64)[ok]
            rgb = raw[:, :3] if raw.shape[1] >= 3 else np.repeat(raw[:, :1], 3, axis=1)
            rgb = np.clip(np.nan_to_num(rgb), 0.0, 1.0)
            as_srgb, as_raw = srgb_to_linear(rgb), rgb
            srgb_declared = declared.lower() != "raw"  # "sRGB", and "auto" on an 8-bit file, decode sRGB
            got, other = (as_srgb, as_raw) if srgb_declared else (as_raw, as_srgb)
            err = float(np.abs(got - want).mean())
            err_other = float(np.abs(other - want).mean())
            same = _same_file(ctx, "base_color", "occlusion")
            why = "its file is the occlusion map's" if same else ""
            occ = ctx.inputs.textures.get("occlusion")
            if not why and err > lim.base_color_error_max:
                if occ is not None and occ.ok:
                    occ_raw = np.nan_to_num(probe_texels(ctx, probe, occ.data).astype(np.float64)[ok][:, :1])
                    occ_diff = float(np.abs(rgb - occ_raw).mean())
                    if occ_diff < lim.swapped_match_max:
                        why = f"its texels are within {occ_diff:.4f} of the occlusion map's"
                spread = float(np.abs(rgb - rgb[:, :1]).mean())
                want_spread = float(np.abs(want - want[:, :1]).mean())
                if not why and (raw.shape[1] < 3 or spread < lim.grey_spread_max) and want_spread > lim.colourful_spread_min:
                    why = (f"a grey {raw.shape[1]}-channel map (channel spread {spread:.4f}) where the hi-poly's "
                           f"colours spread {want_spread:.4f}: a scalar map (occlusion, thickness) wired as colour")
            swapped = bool(why)
        space_gain = err - err_other
        other_name = "raw (linear)" if srgb_declared else "sRGB"
        return [
            self.finding("base_color_mismatch", None, "mean |map - hi-poly colour| (linear)", err,
                         lim.base_color_error_max,
                         message=f"decoded as {declared}: mean difference {err:.4f} from the hi-poly's colours",
                         texels=int(ok.sum()), declared=declared, error_other_space=err_other),
            self.finding("base_color_color_space", None, f"how much better the map fits read as {other_name}",
                         space_gain, lim.color_space_margin,
                         message=(f"declared {declared}, but read as {other_name} it fits the hi-poly's colours "
                                  f"better: {err_other:.4f} vs {err:.4f}") if space_gain > lim.color_space_margin
                         else f"declared {declared} fits ({err:.4f}; as {other_name}: {err_other:.4f})"),
            self.finding("swapped_maps", None, "base-colour map is another map", int(swapped), 0,
                         message=f"the base-colour texture is another map: {why}" if swapped
                         else "the base-colour texture is a colour map of its own"),
        ]


@dataclass(frozen=True)
class OcclusionTexelsThresholds:
    """occlusion_texels: the occlusion map vs ambient occlusion traced again at the probe texels."""

    # Mean absolute difference allowed between the occlusion map and the traced occlusion, beyond
    # the mean of both estimates' ray noise (binomial standard deviations of the baked ao_rays and
    # the reference's rays, per texel). Clean: under the noise; the base colour as occlusion, an
    # inverted or sRGB-encoded map: 0.1 and more wherever anything occludes.
    occlusion_error_max: float = table_key(0.04, float, 0.0, 1.0)
    # Largest |mean(map) - mean(traced)| over the probe texels: noise averages out of the mean,
    # so a bias (an sRGB-encoded map: brighter; a wrong reach) shows here first.
    occlusion_bias_max: float = table_key(0.03, float, 0.0, 1.0)
    # Fixed parts of the rule: rays per probe texel of the traced reference (as the baker: a
    # Hammersley set about the hit facet's normal, up to ao_distance);
    ao_rays_reference: int = 256
    # of at most this many probe texels (the means' noise is ~1 / sqrt of it: 0.002 at 0.1 spread);
    max_texels: int = 4000
    # an occlusion map whose three channels differ by more than this (mean) is a colour image;
    colour_spread_max: float = 0.02
    # fewer probe texels with a hi-poly hit than this judge nothing.
    min_texels: int = 100


class OcclusionTexels(Detector):
    name = "occlusion_texels"
    thresholds = OcclusionTexelsThresholds
    description = ("At random texel centres inside the charts the occlusion map is compared with ambient "
                   "occlusion traced again through Embree from the hi-poly point the baker's ray finds (or the "
                   "lo-poly texel, as settings.ao_origin says), ao_rays_reference cosine-weighted rays up to "
                   "settings.ao_distance: a mean difference beyond both estimates' ray noise plus "
                   "occlusion_error_max, or a mean bias over occlusion_bias_max, is occlusion_mismatch; a "
                   "colour image or the base-colour map's file wired as occlusion is swapped_maps.")
    artifacts = ("occlusion_mismatch", "swapped_maps")

    def applies(self, ctx):
        return _unjudgeable(ctx, "occlusion", "occlusion")

    def _traced(self, ctx, probe, truth, ok, rays: int) -> np.ndarray:
        from pipeline import constants as C
        from pipeline.bake.surface_maps import ao_values
        from pipeline.compute.queries import HiPolyScene

        ref = ctx.reference
        s = ctx.settings or {}
        diagonal = float(np.linalg.norm(extent(np.asarray(ref.positions, np.float64))))
        reach = float(s.get("ao_distance", ASSET["ao_distance"].default)) * diagonal
        origins = None
        if s.get("ao_origin", ASSET["ao_origin"].default) == "lo":
            origins = (probe.p[ok], probe.n[ok])
        with ctx.timed("embree"):
            scene = HiPolyScene(ref.positions, ref.faces, processes=1)
        try:
            with ctx.timed("occlusion_rays"):
                ao, _ = ao_values(scene, ref.positions, ref.faces, truth["tri"][ok], truth["bary"][ok], rays, reach,
                                  C.AO_RAY_OFFSET_REL * diagonal, origins=origins)
        finally:
            scene.close()
        return ao

    def check(self, ctx):
        lim: OcclusionTexelsThresholds = ctx.config.occlusion_texels
        data = ctx.inputs.textures["occlusion"].data
        probe, truth, ok = _probe_hits(ctx)
        colour = data.shape[2] >= 3 and float(np.abs(data[..., :3] - data[..., :1]).mean()) > lim.colour_spread_max
        same = _same_file(ctx, "occlusion", "base_color")
        swapped = same or colour
        out = [self.finding("swapped_maps", None, "occlusion map is a colour image / the base-colour map",
                            int(swapped), 0,
                            message=("the occlusion texture is the base-colour map's file" if same else
                                     "the occlusion texture is a colour image (its channels differ)") if swapped
                            else "the occlusion texture is one grey channel")]
        if ok is None or ok.sum() < lim.min_texels:
            out.append(self.finding("occlusion_mismatch", None, "probe texels with a hi-poly hit", 0, 0,
                                    message="too few texels found the hi-poly: not judged"))
            return out
        n_ref = int(lim.ao_rays_reference)
        ok = ok & (np.cumsum(ok) <= lim.max_texels)  # the probe is in random order: its first ones
        traced = self._traced(ctx, probe, truth, ok, n_ref)
        got = np.clip(np.nan_to_num(probe_texels(ctx, probe, data).astype(np.float64)[ok][:, 0]), 0.0, 1.0)
        n_bake = max(1, int((ctx.settings or {}).get("ao_rays", ASSET["ao_rays"].default)))
        var = traced * (1.0 - traced)
        noise = float(np.sqrt(var / n_bake + var / n_ref).mean())
        err = float(np.abs(got - traced).mean())
        bias = float(got.mean() - traced.mean())
        out += [
            self.finding("occlusion_mismatch", None, "mean |map - traced occlusion| beyond the ray noise",
                         err - noise, lim.occlusion_error_max,
                         message=f"mean difference {err:.4f} (ray noise {noise:.4f}) over {int(ok.sum())} texels",
                         error=err, noise=noise, rays_baked=n_bake, rays_reference=n_ref),
            self.finding("occlusion_mismatch", None, "|mean map - mean traced occlusion|", abs(bias),
                         lim.occlusion_bias_max,
                         message=f"map mean {got.mean():.4f}, traced {traced.mean():.4f}"),
        ]
        return out


@dataclass(frozen=True)
class RenderedBaseColorThresholds:
    """rendered_base_color: the candidate's rendered albedo against the reference's, per view."""

    # Mean |candidate - reference| (linear RGB, per channel) of the unlit albedo renders over the
    # pixels where both show the same surface.
    rendered_color_error_max: float = table_key(0.05, float, 0.0, 1.0)
    # Fixed parts of the rule: when the render misses, a diagnosis is named when its model of the
    # candidate (a permutation of the reference's channels; the reference's colours decoded from
    # sRGB once more or encoded once more) fits the candidate (mean difference within
    # rendered_color_error_max) and fits it better than the reference by this mean difference ...
    rendered_color_margin: float = 0.02
    # ... or, for a missing / blank map, when the candidate's albedo spreads less than
    # flat_spread_max across the pixels (standard deviation per channel, mean) where the
    # reference's spreads more than varied_spread_min;
    flat_spread_max: float = 0.005
    varied_spread_min: float = 0.02
    # same-surface pixels: depths within same_surface_depth_rel bbox diagonals, both silhouettes
    # eroded by edge_erode_px; a view with fewer than min_pixels of them judges nothing.
    same_surface_depth_rel: float = 0.01
    edge_erode_px: int = 2
    min_pixels: int = 200


# the channel orders a wrong swizzle gives (the identity left out)
_PERMUTATIONS = ((0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))


def rendered_colour_fit(cand: np.ndarray, ref: np.ndarray) -> dict:
    """How the candidate's albedo pixels ``cand`` (k, 3) fit the reference's ``ref`` (k, 3), both
    linear RGB: "error" mean |cand - ref|; "channels" (error, order) of the best channel permutation
    of ref; "darker" / "brighter" the error against ref decoded from sRGB once more (a map decoded
    twice) / encoded once more (a map not decoded); "spread" / "ref_spread" the mean per-channel
    standard deviation of each."""
    from pipeline.mesh.appearance import linear_to_srgb, srgb_to_linear

    c, r = np.asarray(cand, np.float64), np.clip(np.asarray(ref, np.float64), 0.0, 1.0)
    perm = min(((float(np.abs(c - r[:, list(p)]).mean()), p) for p in _PERMUTATIONS), key=lambda e: e[0])
    return {"error": float(np.abs(c - r).mean()), "channels": perm,
            "darker": float(np.abs(c - srgb_to_linear(r)).mean()),
            "brighter": float(np.abs(c - linear_to_srgb(r)).mean()),
            "spread": float(c.std(axis=0).mean()), "ref_spread": float(r.std(axis=0).mean())}


class RenderedBaseColor(Detector):
    name = "rendered_base_color"
    thresholds = RenderedBaseColorThresholds
    description = ("Per view, the unlit albedo the candidate renders (its base-colour map, decoded from sRGB once, "
                   "at its uvs) against the reference's (the hi-poly's vertex colours x texture), where both show the same "
                   "surface: a mean difference over rendered_color_error_max is rendered_base_color_mismatch, "
                   "and the miss is named when a simple model of it fits: a permutation of the channels "
                   "(rendered_base_color_channels), one sRGB decode too many or too few "
                   "(rendered_base_color_transfer), a flat albedo where the reference varies — a missing or "
                   "blank map (rendered_base_color_missing). Applies when the settings ask for a base-colour map "
                   "and the hi-poly has vertex colours or base-colour textures (each part drawn with its own).")
    artifacts = ("rendered_base_color_mismatch", "rendered_base_color_channels", "rendered_base_color_transfer",
                 "rendered_base_color_missing")

    def applies(self, ctx):
        return ctx.why_no_colour

    def check(self, ctx):
        from ..morphology import erode

        lim: RenderedBaseColorThresholds = ctx.config.rendered_base_color
        out = []
        for v in ctx.views:
            if ctx.too_coarse(v.name):
                continue  # validate_asset reports the view as too coarse to judge
            c, r = ctx.render(v.name, "cand_albedo"), ctx.render(v.name, "ref_albedo")
            both = erode(c.mask, lim.edge_erode_px) & erode(r.mask, lim.edge_erode_px)
            with np.errstate(invalid="ignore"):
                both &= np.abs(c.depth - r.depth) < lim.same_surface_depth_rel * ctx.diagonal
            k = int(both.sum())
            if k < lim.min_pixels:
                out.append(self.finding("rendered_base_color_mismatch", v.name, "same-surface pixels", 0, 0,
                                        message=f"{k} pixels show the same surface in both renders: not judged"))
                continue
            fit = rendered_colour_fit(c.color[both], r.color[both])
            err, missed = fit["error"], fit["error"] > lim.rendered_color_error_max
            perm_err, order = fit["channels"]
            transfer = min(fit["darker"], fit["brighter"])

            def gain(model_err: float) -> float:  # what a diagnosis is judged by (0 when it does not fit)
                return err - model_err if missed and model_err <= lim.rendered_color_error_max else 0.0

            which = "decoded once too often (darker)" if fit["darker"] <= fit["brighter"] else "not decoded (brighter)"
            flat = fit["spread"] < lim.flat_spread_max and fit["ref_spread"] > lim.varied_spread_min
            rgb = "".join("RGB"[i] for i in order)  # the reference's channels in the candidate's order
            out += [
                self.finding("rendered_base_color_mismatch", v.name, "mean |candidate - reference albedo| (linear)",
                             err, lim.rendered_color_error_max, message=f"over {k} px", pixels=k,
                             error_channels=perm_err, channel_order=rgb, error_darker=fit["darker"],
                             error_brighter=fit["brighter"], spread=fit["spread"], ref_spread=fit["ref_spread"]),
                self.finding("rendered_base_color_channels", v.name, "how much better a channel permutation fits",
                             gain(perm_err), lim.rendered_color_margin,
                             message=f"the reference's channels read as {rgb} fit: {perm_err:.4f} vs {err:.4f}"),
                self.finding("rendered_base_color_transfer", v.name, "how much better one sRGB decode more / less fits",
                             gain(transfer), lim.rendered_color_margin,
                             message=f"{which}: {transfer:.4f} vs {err:.4f}"),
                self.finding("rendered_base_color_missing", v.name, "flat albedo where the reference varies",
                             int(missed and flat), 0,
                             message=f"albedo spread {fit['spread']:.4f}, the reference's {fit['ref_spread']:.4f}"),
            ]
        return out
