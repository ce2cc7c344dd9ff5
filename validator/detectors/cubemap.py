"""The baked environment cube map: continuity across face edges, face orientation, sky, mip levels."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene import cube_face_directions
from .base import Detector, table_key


@dataclass(frozen=True)
class CubemapThresholds:
    """cubemap: the baked environment cube map's faces, orientation, sky and mip levels."""

    # A texel step across a face edge vs the step just inside the faces. Clean vase: 1.1 (level 0)
    # .. 1.9 (16²); a face rotated 90 deg: > 3.
    cubemap_seam_ratio: float = table_key(3.0, float, 1.0, 1e6)
    # A face whose content fits its neighbours better in another orientation by this factor.
    cubemap_orientation_gain: float = table_key(2.0, float, 1.0, 1e6)
    # Sky / scene environments: per face, the median error against the configured sky gradient
    # above the horizon (directions with y > sky_min_y), as a fraction of the gradient's range (a
    # face showing another direction).
    cubemap_sky_error_max: float = table_key(0.15, float, 0.0, 1e6)
    # Glossy mip levels of >= mip_min_texels texels: per face, |level mean - level 0 mean| / mean
    # radiance. Demo vase: 0.002 (32²) .. 0.02 (8²); a level from another map is off by tens of percent.
    cubemap_mip_mean_max: float = table_key(0.08, float, 0.0, 1e6)
    # Fixed: levels with fewer texels per edge than seam_min_texels are not judged for seams (a few
    # texels per edge: the steps are the lobe, not continuity); glossy levels below mip_min_texels
    # not for their means (lobes wider than ~0.2 rad carry radiance across faces).
    seam_min_texels: int = 16
    mip_min_texels: int = 8
    sky_min_y: float = 0.05


class Cubemap(Detector):
    name = "cubemap"
    thresholds = CubemapThresholds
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
        cfg = ctx.config.cubemap
        out = []
        for lvl, faces in enumerate(ctx.inputs.environment):
            faces = np.nan_to_num(np.asarray(faces, np.float64))
            if faces.shape[1] < cfg.seam_min_texels:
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
                if levels[lvl].shape[1] < cfg.mip_min_texels:
                    continue
                m = np.nan_to_num(np.asarray(levels[lvl], np.float64)).mean(axis=(1, 2))
                err = np.abs(m - base).max(axis=1) / scale
                f = int(np.argmax(err))
                if err[f] > worst:
                    worst, at = float(err[f]), (lvl, f)
            out.append(self.finding("cubemap_mip_mismatch", None, "worst face-mean difference of a glossy level "
                                    f"(>= {cfg.mip_min_texels} texels) vs level 0 (fraction of the mean radiance)",
                                    worst, cfg.cubemap_mip_mean_max,
                                    message=f"level {at[0]}, face {FACE_NAMES[at[1]]}", levels=len(levels)))
        sky = (ctx.inputs.entry.get("scene") or {}).get("environment") or {}
        if sky.get("type") in ("sky", "scene") and sky.get("zenith") is not None:
            err = cube_sky_error(ctx.inputs.environment[0], sky, cfg.sky_min_y)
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


def cube_sky_error(faces: np.ndarray, sky: dict, min_y: float = CubemapThresholds.sky_min_y) -> np.ndarray:
    """Per face: median |texel - sky(direction)| / sky range over its texels above the horizon.

    pipeline/scene.py's sky gradient ``horizon + (zenith - horizon) * y``; only directions with
    y > min_y are compared (below the horizon the bake sees the ground quad and the asset's
    shadow, not the sky). Faces with no such texel (-Y) get 0.
    """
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
