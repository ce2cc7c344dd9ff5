"""Build one asset: the stage sequence, its timings, and the atomic write of its folder.

Stages run in order, each timed under its own key; the first failure stops the
asset with an error that names the stage. Outputs are written into a staging
folder beside the final one and moved into place only when every file is
complete, so OUT/<asset>/ is either the previous good build or the new one.
"""
from __future__ import annotations

import os
import shutil
import time
import traceback
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import __version__
from .config import AssetJob
from .errors import LopolyError

STAGING_DIR = ".staging"  # OUT/.staging/<asset>-<id>/: never read as a finished asset


@dataclass
class StageClock:
    """Per-stage wall times in seconds, and which stage is running (for error messages)."""

    timings: dict[str, float] = field(default_factory=dict)
    current: str = "setup"
    on_stage: Callable[[str], None] | None = None

    @contextmanager
    def stage(self, name: str):
        self.current = name
        if self.on_stage:
            self.on_stage(name)
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = round(self.timings.get(name, 0.0) + time.perf_counter() - start, 6)


def recentre(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split float64 points into (centre, points - centre): float32 export then keeps full precision."""
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    return centre, points - centre


def replace_dir_atomically(staging: Path, final: Path) -> None:
    """Move a complete staging folder to ``final``; the old one is removed only after the move."""
    trash = None
    if final.exists():
        trash = final.parent / STAGING_DIR / f"old-{final.name}-{uuid.uuid4().hex[:8]}"
        os.replace(final, trash)
    os.replace(staging, final)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)


def bake_asset_maps(hi, lo, corner_normals, corner_uvs, corner_tangents, s, cores: int | None = None):
    """Build the Embree scene of the hi-poly mesh and bake the maps the asset's settings ask for."""
    from .bake import BakeOptions, LoPolySurface, bake_maps
    from .normals import NormalsOptions, corner_normals as hi_corner_normals
    from .queries import HiPolyScene

    hi_normals = hi_corner_normals(hi, NormalsOptions(s.crease_angle)).normals
    options = BakeOptions(
        resolution=s.map_resolution,
        samples_per_texel=s.samples_per_texel,
        mode=s.bake_mode,
        cage_distance=s.cage_distance * hi.bbox_diagonal(),
        padding=s.uv_padding,
        maps=s.maps,
    )
    surface = LoPolySurface(lo.positions[lo.faces], corner_normals, corner_uvs, corner_tangents)
    with HiPolyScene(hi.positions, hi.faces, threads=cores, processes=cores) as scene:
        return bake_maps(surface, scene, hi_normals, options)


def write_maps(folder: Path, name: str, baked, lo, corner_normals, corner_uvs, corner_tangents, s) -> tuple[dict, dict]:
    """Write the baked maps beside the USD; return (MaterialSpec texture fields, bake metrics).

    The tangent/object consistency figure is computed from the files as written
    (16-bit quantised), which is what an engine will decode.
    """
    from .bake import LoPolySurface, tangent_object_consistency
    from .images import read_image, write_image

    textures: dict = {}
    metrics = dict(baked.stats)
    if baked.normal_tangent is not None:
        textures["normal_map"] = f"{name}_normal.png"
        textures["normal_map_bits"] = 16
        write_image(folder / textures["normal_map"], baked.normal_tangent, bits=16)
    if baked.normal_object is not None:
        textures["object_normal_map"] = f"{name}_normal_object.png"
        write_image(folder / textures["object_normal_map"], baked.normal_object, bits=16)
    if baked.height is not None:
        h_min, h_max = metrics["height_min"], metrics["height_max"]
        span = h_max - h_min
        normalised = np.clip((baked.height - h_min) / span, 0.0, 1.0) if span > 0 else np.zeros_like(baked.height)
        write_image(folder / f"{name}_height.exr", baked.height.astype(np.float32), bits=32)
        textures["height_map"] = f"{name}_height.png"
        textures["height_scale"] = float(span)
        textures["height_bias"] = float(h_min)
        write_image(folder / textures["height_map"], normalised, bits=16)
    if s.bake_mode == "ray":
        write_image(folder / f"{name}_bake_miss.png", baked.miss.astype(np.float64), bits=8)
    if baked.normal_tangent is not None and baked.normal_object is not None:
        surface = LoPolySurface(lo.positions[lo.faces], corner_normals, corner_uvs, corner_tangents)
        metrics["tangent_vs_object"] = tangent_object_consistency(
            read_image(folder / textures["normal_map"]),
            read_image(folder / textures["object_normal_map"]),
            surface,
            s.map_resolution,
        )
    return textures, metrics


def run_asset(job: AssetJob, out_root: Path, on_stage: Callable[[str], None] | None = None, cores: int | None = None) -> dict:
    """Build one asset into out_root/<name>/ and return its manifest entry (never raises).

    cores: how many cores this asset may use inside its stages (Embree threads and
    query processes); the batch divides the machine between concurrent assets.
    """
    from .decimate import DecimateOptions, measure, simplify
    from .mesh import load_mesh
    from .normals import NormalsOptions, corner_normals
    from .tangents import mikktspace_tangents
    from .usd import MaterialSpec, UsdMeshData, write_asset_usd
    from .uv import UVOptions, unwrap

    s = job.settings
    clock = StageClock(on_stage=on_stage)
    entry: dict = {
        "status": "failed",
        "input": str(job.input_path),
        "tool_version": __version__,
        "settings": s.as_dict(),
        "timings": clock.timings,
    }
    staging = out_root / STAGING_DIR / f"{job.name}-{uuid.uuid4().hex[:8]}"
    try:
        with clock.stage("load"):
            hi, hygiene = load_mesh(job.input_path, s.up_axis, s.max_input_triangles)
        entry["hygiene"] = hygiene.as_dict()
        dec_options = DecimateOptions(s.target_triangles, s.target_ratio, s.max_error)
        with clock.stage("decimate"):
            simplified = simplify(hi, dec_options)
        with clock.stage("decimate_metrics"):
            dec = measure(hi, simplified, hygiene.watertight, dec_options)
        lo = simplified.mesh
        with clock.stage("normals"):
            normals = corner_normals(lo, NormalsOptions(s.crease_angle))
        with clock.stage("uv"):
            layout = unwrap(lo.positions, lo.faces, normals.normals, UVOptions(s.map_resolution, s.uv_padding), normals.face_region)
        with clock.stage("tangents"):
            tangents = mikktspace_tangents(lo.positions[lo.faces], normals.normals, layout.corner_uvs)
        staging.mkdir(parents=True)
        material = dict(
            diffuse=s.material.diffuse,
            specular=s.material.specular,
            shininess=s.material.shininess,
            reflectivity=s.material.reflectivity,
        )
        if s.maps:
            with clock.stage("bake"):
                baked = bake_asset_maps(hi, lo, normals.normals, layout.corner_uvs, tangents, s, cores)
            with clock.stage("images"):
                textures, bake_metrics = write_maps(staging, job.name, baked, lo, normals.normals, layout.corner_uvs, tangents, s)
            material.update(textures)
            entry["bake"] = bake_metrics
        with clock.stage("usd"):
            centre, points = recentre(lo.positions)
            usd_path = staging / f"{job.name}.usd"
            write_asset_usd(
                usd_path,
                job.name,
                UsdMeshData(points, lo.faces, normals.normals, layout.corner_uvs, tangents, translate=tuple(centre)),
                MaterialSpec(**material),
                meters_per_unit=s.meters_per_unit,
            )
        with clock.stage("publish"):
            final = out_root / job.name
            replace_dir_atomically(staging, final)
        entry.update(
            status="ok",
            output=f"{job.name}/{job.name}.usd",
            triangles={"input": hi.n_triangles, "output": lo.n_triangles},
            metrics={
                "decimation": dec.as_dict(),
                "hard_edges": int(normals.hard_edges.shape[0]),
                "uv_charts": layout.n_charts,
                "uv_utilization": layout.utilization,
            },
        )
    except LopolyError as exc:
        exc.with_context(job.name, clock.current)
        entry["error"] = {"kind": exc.kind, "stage": clock.current, "message": str(exc)}
    except Exception as exc:  # a bug or a library failure: still one line, still per asset
        cause = f"{type(exc).__name__}: {exc}"
        entry["error"] = {
            "kind": "internal",
            "stage": clock.current,
            "message": f"asset '{job.name}' [{clock.current}]: {cause}",
            "traceback": traceback.format_exc(limit=6),
        }
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return entry
