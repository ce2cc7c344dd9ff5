"""Stage-contract detector: what engines rely on in the composed stage (validator.composed.stage_facts)."""
from __future__ import annotations

from dataclasses import dataclass

from ..composed import MODEL_KINDS, relative_asset_path
from .base import Detector, table_key


@dataclass(frozen=True)
class StageContractThresholds:
    """stage_contract: the composed stage against what an engine relies on."""

    # Largest distance of a mesh's authored extent from its points' bounds, over their diagonal.
    # Clean: 0 (the build writes the float32 points' bounds); float rounding stays far below.
    extent_tolerance: float = table_key(1e-4, float, 0.0, 1e6)
    # Share of the authored faces under the default prim an engine does not draw (holeIndices,
    # invisible or proxy / guide meshes). Clean: 0 (the build hides none).
    hidden_face_fraction: float = table_key(0.0, float, 0.0, 1.0)


def extent_findings(facts: dict) -> tuple[float, str]:
    """(worst extent error, message) over the meshes of ``facts``."""
    worst, msg = 0.0, "every extent bounds its points"
    for m in facts["meshes"]:
        e = m["extent_error"]
        if e > worst:
            worst = e
            if m["extent"] is None or m["extent"].shape != (2, 3):
                msg = f"{m['path']}: no extent authored (engines frustum-cull with it)"
            else:
                size = m["extent"][1] - m["extent"][0]
                pts = m["points"]
                real = pts.max(axis=0) - pts.min(axis=0)
                ratio = float((size ** 2).sum() ** 0.5 / max((real ** 2).sum() ** 0.5, 1e-30))
                msg = (f"{m['path']}: stale extent, {100 * ratio:.0f} % of the points' bounds (off by {100 * e:.3g} % "
                       "of the diagonal; engines frustum-cull with it)")
    return worst, msg


def hidden_faces(facts: dict) -> tuple[float, str, int]:
    """(fraction of authored faces not drawn, message, count) over the meshes of ``facts``."""
    total = sum(m["faces"] for m in facts["meshes"])
    hidden, why = 0, []
    for m in facts["meshes"]:
        if m["not_drawn"] is not None:
            hidden += m["faces"]
            why.append(f"{m['path']} not drawn ({m['not_drawn']}, {m['faces']} faces)")
        elif m["holes"]:
            hidden += m["holes"]
            why.append(f"{m['holes']} of {m['faces']} faces of {m['path']} hidden by holeIndices")
    return (hidden / total if total else 0.0), "; ".join(why) or "every face is drawn", hidden


def texture_path_problems(facts: dict) -> list[str]:
    """One line per asset path that does not resolve or is not relative to its layer."""
    out = []
    for a in facts["asset_paths"]:
        if not a["resolved"]:
            out.append(f"{a['attribute']}: @{a['authored']}@ does not resolve")
        elif not relative_asset_path(a["authored"]):
            out.append(f"{a['attribute']}: @{a['authored']}@ is not relative to the layer")
    return out


class StageContract(Detector):
    name = "stage_contract"
    thresholds = StageContractThresholds
    description = ("The composed stage against what engines rely on: every mesh's extent bounds its points (engines "
                   "frustum-cull with it), a default prim of a valid model kind (component, assembly, group, "
                   "subcomponent), metersPerUnit and upAxis authored, every asset path resolving and relative, no "
                   "time samples (the build writes none), no faces hidden from an engine (holeIndices, invisible or "
                   "proxy / guide meshes), no subdivision scheme (an engine would draw a catmullClark mesh "
                   "subdivided, not the cage judged here), every drawn mesh bound to the material drawn, and every "
                   "primvar that material reads (its UsdPrimvarReaders' varname) authored on the mesh (without it an "
                   "engine samples the textures at the reader's fallback).")
    artifacts = ("stale_extent", "no_default_prim", "invalid_kind", "stage_metrics_missing", "texture_path",
                 "time_samples", "hidden_faces", "subdivided_mesh", "material_binding", "missing_primvar")

    def check(self, ctx):
        cfg = ctx.config.stage_contract
        facts = ctx.inputs.stage
        out = []
        worst, msg = extent_findings(facts)
        out.append(self.finding("stale_extent", None, "largest extent distance from the points' bounds / diagonal",
                                min(worst, 1e30), cfg.extent_tolerance, message=msg))
        default = facts["default_prim"]
        out.append(self.finding("no_default_prim", None, "default prim missing", int(default is None), 0,
                                message=f"defaultPrim {default}" if default else "no defaultPrim: a reference "
                                "to the file without a prim path brings nothing"))
        kind = facts["kind"]
        out.append(self.finding("invalid_kind", None, "default prim kind not a model kind",
                                int(default is not None and kind not in MODEL_KINDS), 0,
                                message=f"kind {kind!r} (valid: {', '.join(MODEL_KINDS)})"))
        missing = [k for k, v in facts["metrics_authored"].items() if not v]
        out.append(self.finding("stage_metrics_missing", None, "stage metrics not authored", len(missing), 0,
                                message=(f"{', '.join(missing)} not authored (engines assume "
                                         f"{facts['meters_per_unit']:g} m / unit, {facts['up_axis']} up)")
                                if missing else "metersPerUnit and upAxis authored"))
        bad = texture_path_problems(facts)
        out.append(self.finding("texture_path", None, "asset paths unresolved or not relative", len(bad), 0,
                                message="; ".join(bad[:5]) or f"{len(facts['asset_paths'])} asset paths resolve",
                                problems=bad))
        ts = facts["time_sampled"]
        out.append(self.finding("time_samples", None, "time-sampled attributes", len(ts), 0,
                                message=("time samples on " + ", ".join(ts[:5])) if ts else "no time samples"))
        frac, msg, n = hidden_faces(facts)
        out.append(self.finding("hidden_faces", None, "share of authored faces an engine does not draw", frac,
                                cfg.hidden_face_fraction, message=msg, faces=n))
        subdiv = [m for m in facts["meshes"] if m["not_drawn"] is None and m["subdivision_scheme"] != "none"]
        out.append(self.finding("subdivided_mesh", None, "drawn meshes with a subdivision scheme", len(subdiv), 0,
                                message="; ".join(f"an engine subdivides {m['path']} ({m['subdivision_scheme']}); "
                                                  "judged here is its cage" for m in subdiv) or "no subdivision"))
        drawn_material = (ctx.inputs.usd.get("material") or {}).get("path")
        other = [m for m in facts["meshes"] if m["not_drawn"] is None and m["material"] != drawn_material]
        out.append(self.finding("material_binding", None, "drawn meshes not bound to the material drawn", len(other),
                                0, message="; ".join(f"{m['path']} binds {m['material']}, drawn is {drawn_material}"
                                                     for m in other) or f"every drawn mesh binds {drawn_material}"))
        lacking = [(m["path"], n) for m in facts["meshes"] if m["not_drawn"] is None for n in m["primvars_missing"]]
        out.append(self.finding("missing_primvar", None, "primvars the bound material reads that the mesh lacks",
                                len(lacking), 0, message="; ".join(f"{p} has no primvars:{n}, which its material reads"
                                                                   for p, n in lacking[:5])
                                or "every primvar the materials read is on the mesh"))
        return out
