"""Per-view image metrics: NVIDIA FLIP, silhouette IoU, NaN / Inf pixel counts.

FLIP (Andersson et al. 2020, "FLIP: A Difference Evaluator for Alternating Images") is run in
its LDR mode, which expects sRGB-encoded images in [0, 1] — what a display shows. The renders
are linear radiance, so they are tone mapped first: clamped to [0, 1] (the scenes are lit to
stay below 1 except specular highlights, which saturate on a display too) and sRGB-encoded
(IEC 61966-2-1). FLIP's spatial filters depend on the viewing condition: 67 pixels per degree
(FLIP's default: a 0.7 m viewing distance from a 4K 31" monitor).

The mean is taken over the asset's pixels (the union of both silhouettes, grown by a few
pixels): the background and most of the ground are identical in both images and would only
dilute it. To save time (FLIP's cost is per pixel) it is evaluated on the
bounding box of every pixel where the images differ, plus a margin wider than FLIP's filters;
outside it both images are equal and the error is 0.
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import numpy as np

# FLIP's widest filter at 67 ppd (the edge/point detector's 3-sigma support) is ~10 px; 24 px margin.
FLIP_MARGIN_PX = 24
# Asset mask growth for the mean (pixels whose FLIP value includes the silhouette edge).
MASK_GROW_PX = 2
# Two pixels "differ" when any linear channel differs by more than this (float noise is ~1e-7).
DIFF_EPS = 1e-4
# magma_lut's file in the validator's cache folder (inputs._cache_root)
MAGMA_LUT_FILE = "magma_lut.npy"


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB OETF of linear values clamped to [0, 1] (float32)."""
    x = np.clip(np.nan_to_num(np.asarray(linear, np.float32), nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055).astype(np.float32)


def tonemap(linear: np.ndarray) -> np.ndarray:
    """What the report shows and FLIP compares: clamp + sRGB."""
    return srgb_encode(linear)


def nan_pixels(color: np.ndarray) -> int:
    """Pixels with any non-finite channel."""
    a = np.asarray(color)
    if np.isfinite(a).all():  # the usual answer, cheaper than counting (no per-pixel count array)
        return 0
    return int((~np.isfinite(a)).any(axis=-1).sum())


def silhouette_iou(ref_mask: np.ndarray, cand_mask: np.ndarray) -> float:
    union = np.logical_or(ref_mask, cand_mask).sum()
    if union == 0:
        return 1.0
    return float(np.logical_and(ref_mask, cand_mask).sum() / union)


@dataclass(frozen=True)
class FlipInputs:
    """What FLIP compares in one view: the tone-mapped crop of each image (None when the images
    do not differ), its [r0, r1, c0, c1] in the frame, the frame's (h, w) and the asset's pixels
    the mean is taken over."""

    ref: np.ndarray | None
    cand: np.ndarray | None
    crop: list[int] | None
    shape: tuple[int, int]
    area: np.ndarray


def flip_inputs(ref_linear: np.ndarray, cand_linear: np.ndarray, asset_mask: np.ndarray,
                ignore: np.ndarray | None = None) -> FlipInputs:
    """FLIP of tone-mapped images, step 1 of 3: what flip_map compares (flip_map runs on the crops,
    here or on a helper process; flip_summary makes the view's figures of its map).

    asset_mask: (h, w) bool, the asset's pixels in either image. ignore: (h, w) bool pixels taken
    from the reference in both images (e.g. where only one render has ground: the receiver quad's
    extent follows the drawn mesh's bbox).
    """
    from .morphology import dilate

    ref = tonemap(ref_linear)
    cand = tonemap(cand_linear)
    if ignore is not None and ignore.any():
        cand = cand.copy()
        cand[ignore] = ref[ignore]
    h, w = asset_mask.shape
    area = dilate(asset_mask, MASK_GROW_PX)
    diff = np.abs(ref - cand).max(axis=-1) > DIFF_EPS
    if not diff.any():
        return FlipInputs(None, None, None, (h, w), area)
    rows, cols = np.nonzero(diff)
    r0, r1 = max(rows.min() - FLIP_MARGIN_PX, 0), min(rows.max() + FLIP_MARGIN_PX + 1, h)
    c0, c1 = max(cols.min() - FLIP_MARGIN_PX, 0), min(cols.max() + FLIP_MARGIN_PX + 1, w)
    return FlipInputs(np.ascontiguousarray(ref[r0:r1, c0:c1]), np.ascontiguousarray(cand[r0:r1, c0:c1]),
                      [int(r0), int(r1), int(c0), int(c1)], (h, w), area)


def flip_map(ref: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """FLIP's LDR error map (h, w) float32 of two sRGB (h, w, 3) float32 images. A pure function
    of its arrays, so a helper process (validator.spare_core) can compute it."""
    import flip_evaluator

    m, _, _ = flip_evaluator.evaluate(ref, cand, "LDR", inputsRGB=True, applyMagma=False, computeMeanError=False)
    return np.asarray(m, np.float32).reshape(ref.shape[:2])


def flip_summary(inputs: FlipInputs, crop_map: np.ndarray | None) -> dict:
    """{"mean_asset", "mean_frame", "p95_asset", "map" (h, w) float32, "crop"} of a view from its
    flip_inputs and flip_map of their crops (None when there is no crop)."""
    err_map = np.zeros(inputs.shape, np.float32)
    if inputs.crop is not None:
        r0, r1, c0, c1 = inputs.crop
        err_map[r0:r1, c0:c1] = crop_map
    vals = err_map[inputs.area]
    return {
        "mean_asset": float(vals.mean()) if vals.size else 0.0,
        "p95_asset": float(np.percentile(vals, 95)) if vals.size else 0.0,
        "mean_frame": float(err_map.mean()),
        "map": err_map,
        "crop": inputs.crop,
    }


def magma(values: np.ndarray) -> np.ndarray:
    """(h, w) in [0, 1] -> (h, w, 3) sRGB magma colours (FLIP's error-map palette), as
    matplotlib's colormap maps them (entry floor(v * 256), the last for 1)."""
    lut = magma_lut()
    v = np.clip(np.nan_to_num(np.asarray(values, np.float32)), 0.0, 1.0) * np.float32(lut.shape[0])
    return lut[np.minimum(v.astype(np.intp), lut.shape[0] - 1)]


@functools.lru_cache(maxsize=1)
def magma_lut() -> np.ndarray:
    """(256, 3) float32 sRGB entries of matplotlib's magma colormap (a grey ramp without
    matplotlib). Read from matplotlib once per machine and kept as MAGMA_LUT_FILE in the
    validator's cache folder, so a fresh validation worker does not import matplotlib for it."""
    from .inputs import _cache_root

    root = _cache_root("")
    path = None if root is None else root / MAGMA_LUT_FILE
    if path is not None and path.is_file():
        try:
            lut = np.load(path)
            if lut.shape == (256, 3) and lut.dtype == np.float32:
                return lut
        except (OSError, ValueError):  # a truncated or foreign file: rebuilt below
            pass
    try:
        from matplotlib import colormaps

        lut = colormaps["magma"](np.arange(256))[:, :3].astype(np.float32)
    except ImportError:
        return np.repeat(np.linspace(0.0, 1.0, 256, dtype=np.float32)[:, None], 3, axis=1)
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.npy")
            np.save(tmp, lut)
            os.replace(tmp, path)
        except OSError:  # a read-only cache: the palette is still right, only not kept
            pass
    return lut


__all__ = ["srgb_encode", "tonemap", "flip", "silhouette_iou", "nan_pixels", "magma", "grow", "erode"]
