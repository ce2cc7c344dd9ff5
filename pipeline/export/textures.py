"""The ``images`` stage: the baked maps written beside the asset's USD, and the bake's metrics."""
from __future__ import annotations

import concurrent.futures as cf
import os
from pathlib import Path

import numpy as np

from ..bake.maps import tangent_object_consistency
from ..mesh.appearance import linear_to_srgb
from .images import png_code_scale, write_image


def write_maps(folder: Path, name: str, baked, surface, s, threads: int | None = None) -> tuple[dict, dict]:
    """Write the baked maps beside the USD; return (MaterialSpec texture fields, bake metrics).

    The files are encoded on ``threads`` threads at once (OpenImageIO releases the GIL while
    it compresses, so the encodes overlap). The
    tangent/object consistency figure is computed from the 16-bit codes written to the files
    (what an engine decodes; the same values read_image reads back from them).
    """
    textures: dict = {}
    metrics = dict(baked.stats)
    files: list[tuple[str, np.ndarray, int] | tuple[str, np.ndarray, int, str]] = []  # (file name, pixels, bits[, colour space])
    if baked.normal_tangent is not None:
        textures["normal_map"] = f"{name}_normal.png"
        textures["normal_map_bits"] = 16
        files.append((textures["normal_map"], baked.normal_tangent, 16))
    if baked.normal_object is not None:
        textures["object_normal_map"] = f"{name}_normal_object.png"
        files.append((textures["object_normal_map"], baked.normal_object, 16))
    if baked.height is not None:
        h_min, h_max = metrics["height_min"], metrics["height_max"]
        span = h_max - h_min
        normalised = np.clip((baked.height - h_min) / span, 0.0, 1.0) if span > 0 else np.zeros_like(baked.height)
        files.append((f"{name}_height.exr", baked.height.astype(np.float32), 32))
        textures["height_map"] = f"{name}_height.png"
        textures["height_scale"] = float(span)
        textures["height_bias"] = float(h_min)
        files.append((textures["height_map"], normalised, 16))
    if baked.base_color is not None:  # linear, stored sRGB-encoded (8-bit sRGB PNG)
        textures["base_color_map"] = f"{name}_base_color.png"
        files.append((textures["base_color_map"], linear_to_srgb(baked.base_color), 8, "srgb"))
    if baked.ao is not None:
        textures["occlusion_map"] = f"{name}_ao.png"
        files.append((textures["occlusion_map"], baked.ao, 8, "raw"))
    if baked.bent_normal is not None:
        textures["bent_normal_map"] = f"{name}_bent_normal.png"
        files.append((textures["bent_normal_map"], baked.bent_normal, 16))
    if baked.thickness is not None:  # the fraction of bake.thickness_reach (object units)
        textures["thickness_map"] = f"{name}_thickness.png"
        files.append((textures["thickness_map"], baked.thickness, 8))
    if baked.curvature is not None:  # 0.5 + 0.5 H / bake.curvature_range, 0.5 flat
        textures["curvature_map"] = f"{name}_curvature.png"
        textures["curvature_range"] = float(metrics["curvature_range"])
        files.append((textures["curvature_map"], baked.curvature, 8))
    if s.bake_mode == "ray":
        files.append((f"{name}_bake_miss.png", baked.miss.astype(np.float64), 8))
    written = {}  # file name -> the PNG codes written, for the two normal maps
    with cf.ThreadPoolExecutor(max_workers=max(1, int(threads or os.cpu_count() or 1))) as pool:
        jobs = [(file, pool.submit(write_image, folder / file, pixels, bits, *space)) for file, pixels, bits, *space in files]
        for file, job in jobs:
            codes = job.result()
            if file in (textures.get("normal_map"), textures.get("object_normal_map")):
                written[file] = codes
    if baked.normal_tangent is not None and baked.normal_object is not None:
        # from the codes just written, decoded as read_image decodes the files: the same figures as
        # reading the two files back, without decoding them
        tangent_codes, object_codes = written[textures["normal_map"]], written[textures["object_normal_map"]]
        metrics["tangent_vs_object"] = tangent_object_consistency(tangent_codes, object_codes, surface, s.map_resolution,
                                                                  scale=png_code_scale(tangent_codes.dtype))
    return textures, metrics
