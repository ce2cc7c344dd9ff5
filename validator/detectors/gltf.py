"""glTF detector: the .glb beside the USD exists when the settings ask for it, parses, and agrees with the USD."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.schema import ASSET

from .base import Detector

# (the USD material's texture kind, the glTF material's slot, the artifact when the slot lacks it)
GLTF_TEXTURE_SLOTS = (("normal", "normalTexture", "gltf_normal_texture"),
                      ("base_color", "baseColorTexture", "gltf_base_color_texture"),
                      ("occlusion", "occlusionTexture", "gltf_occlusion_texture"))


@dataclass(frozen=True)
class GltfExportThresholds:
    """gltf_export: the .glb against the USD an engine composes."""

    # Largest distance between a corner of the glTF's bounds (meters, node translation applied)
    # and the USD's (composed points x meters_per_unit), over the USD's diagonal. Clean: float32
    # rounding of the same numbers, orders of magnitude below.
    bounds_tolerance: float = 1e-5


def glb_path(inputs):
    """Where the build writes the asset's .glb: beside its USD, same stem."""
    return inputs.usd_path.with_suffix(".glb")


def bounds_error(glb_points: np.ndarray, usd_points: np.ndarray) -> float:
    """Largest per-axis difference of the two point sets' bbox corners over usd_points' diagonal
    (1.0, the whole diagonal, when either set is empty or the diagonal is 0)."""
    if glb_points.size == 0 or usd_points.size == 0:
        return 1.0
    lo, hi = usd_points.min(axis=0), usd_points.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    if not diag > 0:
        return 1.0
    d = max(np.abs(glb_points.min(axis=0) - lo).max(), np.abs(glb_points.max(axis=0) - hi).max())
    return float(d / diag)


class GltfExport(Detector):
    name = "gltf_export"
    thresholds = GltfExportThresholds
    description = ("The glTF 2.0 file the build writes beside the USD (settings.gltf): it exists and parses "
                   "(gltf_missing), has the USD's triangle corners and bounds — meters, node translation "
                   "applied — within 1e-5 of the diagonal (gltf_mismatch), bitangent signs of exactly ±1 on "
                   "every TANGENT (gltf_tangent_sign: three.js takes them as they are), and a normalTexture, "
                   "baseColorTexture, occlusionTexture holding an image wherever the USD material has a normal, "
                   "base-colour, occlusion map (gltf_normal_texture, gltf_base_color_texture, "
                   "gltf_occlusion_texture).")
    artifacts = ("gltf_missing", "gltf_mismatch", "gltf_tangent_sign", "gltf_normal_texture", "gltf_base_color_texture",
                 "gltf_occlusion_texture")

    def applies(self, ctx):
        if "gltf" not in ctx.settings:
            return "the build predates glTF export (its settings have no gltf)"
        return None if ctx.settings["gltf"] else "settings.gltf is false"

    def check(self, ctx):
        from pipeline.export.gltf import image_mime, read_asset_glb

        path = glb_path(ctx.inputs)
        try:
            glb = read_asset_glb(path)
        except (OSError, ValueError, KeyError, IndexError, TypeError, StopIteration) as exc:
            why = f"{path.name} not found" if not path.exists() else f"cannot read {path.name}: {exc}"
            return [self.finding("gltf_missing", None, "glTF file unusable", 1, 0, message=why)]
        out = [self.finding("gltf_missing", None, "glTF file unusable", 0, 0, message=f"{path.name} read")]

        mpu = float(ctx.settings.get("meters_per_unit", ASSET["meters_per_unit"].default))
        usd_corners = 3 * ctx.faces.shape[0]
        corners_off = abs(int(glb["indices"].size) - usd_corners)
        bounds = bounds_error(glb["positions"].astype(np.float64) + glb["translation"], ctx.points * mpu)
        out.append(self.finding("gltf_mismatch", None, "triangle corners: glTF minus USD", corners_off, 0,
                                message=f"{glb['indices'].size} glTF corners, {usd_corners} in the USD"))
        out.append(self.finding("gltf_mismatch", None, "glTF bounds vs the USD's (fraction of the diagonal)",
                                bounds, ctx.config.gltf_export.bounds_tolerance,
                                message=f"bounds differ by {bounds:.3g} of the diagonal"))

        tangents, n_vertices = glb["tangents"], int(glb["positions"].shape[0])
        if tangents is None or tangents.shape != (n_vertices, 4):
            bad_w = n_vertices  # no usable TANGENT: every vertex lacks its sign
        else:
            bad_w = int((~np.isin(tangents[:, 3], (-1.0, 1.0))).sum())
        out.append(self.finding("gltf_tangent_sign", None, "TANGENT w not exactly +1 / -1 (vertices)", bad_w, 0,
                                message=f"{bad_w} vertices" if bad_w else "every w is ±1"))

        usd_textures = (ctx.inputs.usd or {}).get("textures", {})
        for kind, slot, artifact in GLTF_TEXTURE_SLOTS:
            if kind not in usd_textures:
                continue
            image = glb["textures"].get(slot)
            ok = image is not None and image_mime(image) is not None
            label = kind.replace("_", "-")
            out.append(self.finding(artifact, None, f"{label} map missing from the glTF", 0 if ok else 1, 0,
                                    message=f"{slot} embedded" if ok else
                                    f"the USD has a {label} map, the glTF material no usable {slot}"))
        return out
