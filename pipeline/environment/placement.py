"""Where the scene stands around one asset: the ground quad, the probe, the ring of library
assets, whether the asset gets a cube map, and the manifest's ``scene`` record.

``scene`` environment: the other assets of the library (their hi-poly input meshes, at their own
``meters_per_unit`` converted into this asset's units, resting on the ground) stand on a
ring around the asset, in name order, evenly spaced in azimuth starting at
azimuth 180/n degrees (azimuth 0 = +Z, 90 = +X, as ``validator.scene.Camera.frame_bbox``);
each one's distance from the asset centre is this asset's XZ half-diagonal + gap + its own.
The asset itself is never in its own environment (the probe is inside it); it still casts
shadows onto the ground of the bake.
"""
from __future__ import annotations

import math

from ..scene import Ground, SceneSettings


# ------------------------------------------------------------ geometry (pure)
def ground_height(bbox_lo, bbox_hi, ground: Ground) -> float:
    """y of the ground plane: the asset's lowest point + height_offset bbox diagonals."""
    diag = math.dist(tuple(bbox_lo), tuple(bbox_hi))
    return float(bbox_lo[1]) + ground.height_offset * diag


def probe_point(bbox_lo, bbox_hi, scene: SceneSettings) -> tuple[float, float, float]:
    """The cube map's centre: the configured point or the asset's bbox centre."""
    if scene.probe is not None:
        return tuple(float(x) for x in scene.probe)
    return tuple(0.5 * (float(a) + float(b)) for a, b in zip(bbox_lo, bbox_hi))


def ground_quad(bbox_lo, bbox_hi, ground: Ground):
    """(positions (4,3) float64, faces (2,3) int64) of the ground quad, normal +Y (counter-clockwise from above).

    Centred under the asset's bbox centre, ``half_size`` bbox diagonals to each edge.
    """
    import numpy as np

    lo, hi = np.asarray(bbox_lo, np.float64), np.asarray(bbox_hi, np.float64)
    c = 0.5 * (lo + hi)
    h = ground.half_size * float(np.linalg.norm(hi - lo))
    y = ground_height(lo, hi, ground)
    p = np.array([[c[0] - h, y, c[2] - h], [c[0] - h, y, c[2] + h],
                  [c[0] + h, y, c[2] + h], [c[0] + h, y, c[2] - h]])
    return p, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)


def layout_library(bbox_lo, bbox_hi, ground_y: float, others: list, gap: float) -> list[dict]:
    """Place other assets on a ring around this one (see the module comment).

    others: list of (name, lo (3,), hi (3,), scale) — each one's bbox in its own units and
    the factor to this asset's units. Returns, per asset in the given order, a dict
    {name, scale, translate (3,), azimuth_deg, distance} so that ``p * scale + translate``
    places a point of that asset.
    """
    import numpy as np

    lo, hi = np.asarray(bbox_lo, np.float64), np.asarray(bbox_hi, np.float64)
    c = 0.5 * (lo + hi)
    diag = float(np.linalg.norm(hi - lo))
    r_self = 0.5 * float(np.hypot(hi[0] - lo[0], hi[2] - lo[2]))
    n = len(others)
    placed = []
    for i, (name, olo, ohi, scale) in enumerate(others):
        olo, ohi = np.asarray(olo, np.float64) * scale, np.asarray(ohi, np.float64) * scale
        r_other = 0.5 * float(np.hypot(ohi[0] - olo[0], ohi[2] - olo[2]))
        az = 2.0 * math.pi * (i + 0.5) / n
        dist = r_self + gap * diag + r_other
        centre_xz = 0.5 * (olo + ohi)
        t = np.array([c[0] + dist * math.sin(az) - centre_xz[0], ground_y - olo[1],
                      c[2] + dist * math.cos(az) - centre_xz[2]])
        placed.append({"name": name, "scale": float(scale), "translate": [float(x) for x in t],
                       "azimuth_deg": math.degrees(az), "distance": dist})
    return placed


def scene_record(scene: SceneSettings, bbox_lo, bbox_hi, placed: list[dict] | None = None) -> dict:
    """The manifest's ``scene`` entry: what the validator lights its renders with.

    Keys: lights [{type, direction, position, color, intensity, casts_shadows}], ground
    {enabled, height (absolute y, object units), height_offset, albedo, half_size, centre},
    environment {type, zenith, horizon, ground, intensity, file, assets (placements of a
    "scene" environment)}, probe, cubemap_resolution, reflections.
    """
    lo = [float(x) for x in bbox_lo]
    hi = [float(x) for x in bbox_hi]
    env = scene.environment
    g = scene.ground
    return {
        "lights": [light.as_dict() for light in scene.lights],
        "ground": {
            "enabled": g.enabled,
            "height": ground_height(lo, hi, g),
            "height_offset": g.height_offset,
            "albedo": list(g.albedo),
            "half_size": g.half_size,
            "centre": [0.5 * (lo[0] + hi[0]), ground_height(lo, hi, g), 0.5 * (lo[2] + hi[2])],
        },
        "environment": {
            "type": env.type,
            "zenith": list(env.zenith),
            "horizon": list(env.horizon),
            "ground": list(env.ground),
            "intensity": env.intensity,
            "file": env.file,
            "assets": placed if env.type == "scene" else None,
        },
        "probe": list(probe_point(lo, hi, scene)),
        "cubemap_resolution": scene.cubemap_resolution,
        "reflections": scene.reflections,
    }
