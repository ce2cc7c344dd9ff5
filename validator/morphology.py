"""Binary image morphology the detectors use, on (h, w) bool masks.

Each function gives what the scipy.ndimage call named in its docstring gives (scipy's default
cross-shaped structure, pixels outside the image False), which the tests check on random
masks. They are written here because importing scipy.ndimage loads scipy's array-API layer,
a large share of a fresh validator process's start-up, for a few loops over small images.
"""
from __future__ import annotations

import numpy as np

from pipeline.compute.kernels import kernel


def dilate(mask: np.ndarray, iterations: int = 1, square: bool = False) -> np.ndarray:
    """``ndimage.binary_dilation(mask, iterations=iterations)``: every pixel within
    ``iterations`` steps of a True pixel through edge neighbours (``square``: with the 3 x 3
    square structure instead, through corners too). iterations <= 0: a copy."""
    out = np.array(mask, dtype=bool, copy=True)
    for _ in range(max(int(iterations), 0)):
        if square:
            _grow_rows(out)
            _grow_columns(out)
        else:
            prev = out.copy()
            _grow_rows(out, prev)
            _grow_columns(out, prev)
    return out


def erode(mask: np.ndarray, iterations: int = 1) -> np.ndarray:
    """``ndimage.binary_erosion(mask, iterations=iterations, border_value=0)``: the pixels whose
    every pixel within ``iterations`` edge steps is True, the outside of the image counting
    as False. iterations <= 0: a copy."""
    if iterations <= 0:
        return np.array(mask, dtype=bool, copy=True)
    outside_false = np.pad(np.asarray(mask, dtype=bool), 1, constant_values=False)
    return ~dilate(~outside_false, iterations)[1:-1, 1:-1]


def boundary(mask: np.ndarray) -> np.ndarray:
    """The True pixels with an edge neighbour (or the image's edge) outside ``mask``:
    ``mask & ~ndimage.binary_erosion(mask)``."""
    return np.asarray(mask, dtype=bool) & ~erode(mask, 1)


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """``ndimage.binary_fill_holes(mask)``: ``mask`` with every region of False pixels that is
    not connected to the image's edge through edge neighbours made True."""
    from pipeline.mesh.topology import connected_labels

    mask = np.asarray(mask, dtype=bool)
    h, w = mask.shape
    if h < 3 or w < 3:
        return mask.copy()
    background = ~mask
    ids = np.arange(h * w).reshape(h, w)
    across = background[:, :-1] & background[:, 1:]
    down = background[:-1, :] & background[1:, :]
    a = np.concatenate([ids[:, :-1][across], ids[:-1, :][down]])
    b = np.concatenate([ids[:, 1:][across], ids[1:, :][down]])
    _, labels = connected_labels(h * w, a, b)
    labels = labels.reshape(h, w)
    edge = np.concatenate([labels[0][background[0]], labels[-1][background[-1]],
                           labels[:, 0][background[:, 0]], labels[:, -1][background[:, -1]]])
    outside = np.zeros(h * w, dtype=bool)
    outside[edge] = True
    return ~(background & outside[labels])


def distance_to(features: np.ndarray) -> np.ndarray:
    """(h, w) float64: the Euclidean distance, in pixels, from every pixel's centre to the nearest
    True pixel of ``features`` (0 on them): ``ndimage.distance_transform_edt(~features)``. With
    no True pixel at all every distance is inf (where scipy returns distances to the image's
    corner)."""
    features = np.ascontiguousarray(features, dtype=bool)
    if not features.any():
        return np.full(features.shape, np.inf)
    squared = np.empty(features.shape)
    _squared_distances(features, squared)
    return np.sqrt(squared)


def _grow_rows(out: np.ndarray, source: np.ndarray | None = None) -> None:
    """out |= source shifted one pixel left and right (source: out itself, as it was)."""
    source = out.copy() if source is None else source
    out[:, 1:] |= source[:, :-1]
    out[:, :-1] |= source[:, 1:]


def _grow_columns(out: np.ndarray, source: np.ndarray | None = None) -> None:
    """out |= source shifted one pixel up and down (source: out itself, as it was)."""
    source = out.copy() if source is None else source
    out[1:] |= source[:-1]
    out[:-1] |= source[1:]


@kernel()
def _squared_distances(features, out):
    # Exact squared Euclidean distance transform, separable (Felzenszwalb & Huttenlocher): the
    # distance along each column to its nearest feature, then along each row the lower envelope
    # of the parabolas (x - q)^2 + g(q)^2 over the columns q that have a feature at all.
    h, w = features.shape
    far = h + w + 1.0
    g = np.empty((h, w))
    for x in range(w):
        d = far
        for y in range(h):
            d = 0.0 if features[y, x] else d + 1.0
            g[y, x] = d
        d = far
        for y in range(h - 1, -1, -1):
            d = 0.0 if features[y, x] else d + 1.0
            if d < g[y, x]:
                g[y, x] = d
    site = np.empty(w, np.int64)
    start = np.empty(w + 1)
    f = np.empty(w)
    for y in range(h):
        k = -1
        for q in range(w):
            if g[y, q] >= far:
                continue  # no feature in this column
            f[q] = g[y, q] * g[y, q]
            s = -np.inf  # where q's parabola starts to be the lowest (start[0] is -inf: the loop stops at k = 0)
            while k >= 0:
                p = site[k]
                s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
                if s > start[k]:
                    break
                k -= 1
            k += 1
            site[k] = q
            start[k] = s
            start[k + 1] = np.inf
        j = 0
        for x in range(w):
            while start[j + 1] < x:
                j += 1
            p = site[j]
            out[y, x] = (x - p) * (x - p) + f[p]
