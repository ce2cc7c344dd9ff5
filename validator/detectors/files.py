"""File-level detectors: the textures resolve and read, no non-finite data, the USD export contract."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..inputs import SCALAR_KINDS, material_params
from ..metrics import nan_pixels
from .base import Detector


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
            elif kind not in SCALAR_KINDS and t.data.shape[2] < 3:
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


@dataclass(frozen=True)
class UsdContractThresholds:
    """usd_contract: the bound material against settings.material."""

    # Largest difference allowed between a USD material parameter and settings.material: absolute
    # for the diffuse / specular colours, relative to max(|value|, 1) for shininess / reflectivity.
    material_tolerance: float = 0.01


class UsdContract(Detector):
    name = "usd_contract"
    thresholds = UsdContractThresholds
    description = ("lopoly's export contract (pipeline.export.usd.contract_problems): crate layer, component "
                   "defaultPrim, Y up, triangles, faceVarying normals / st / tangents, a bound "
                   "UsdPreviewSurface, raw normal maps with scale 2 / bias -1, relative asset paths — and the "
                   "bound material's Phong parameters (read back as the renderer reads them) against the "
                   "manifest's settings.material (the reference is drawn with the USD's values, so a wrong "
                   "colour would look right to FLIP).")
    artifacts = ("usd_contract", "material_mismatch")

    def check(self, ctx):
        from pipeline.export.usd import contract_problems

        problems = contract_problems(ctx.inputs.usd_path)
        out = [self.finding("usd_contract", None, "contract violations", len(problems), 0,
                            message="; ".join(problems[:5]) or "keeps the contract", problems=problems)]
        want = (ctx.settings or {}).get("material")
        if want:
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
                                    "settings.material", diffs.get(worst, 0.0),
                                    ctx.config.usd_contract.material_tolerance,
                                    message=f"{worst}: USD {got.get(worst)} vs settings {want.get(worst)}" if worst
                                    else "", differences=diffs))
        return out
