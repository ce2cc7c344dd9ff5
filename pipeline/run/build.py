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
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from .. import __version__
from ..config import AssetJob
from ..errors import ConfigError, LopolyError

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


def input_record(input_path, out_root: Path) -> dict:
    """The manifest's record of an asset's input: ``input`` as given (relative to the build's
    working folder, or absolute), ``input_absolute``, and ``input_from_manifest``: relative to the
    manifest's folder (OUT), so that OUT moved together with its inputs, or read from another
    folder, still finds them."""
    absolute = Path(os.path.abspath(input_path))
    return {"input": str(input_path), "input_absolute": str(absolute),
            "input_from_manifest": os.path.relpath(absolute, os.path.abspath(out_root))}


def replace_dir_atomically(staging: Path, final: Path) -> None:
    """Move a complete staging folder to ``final``; the old one is removed only after the move."""
    trash = None
    if final.exists():
        trash = final.parent / STAGING_DIR / f"old-{final.name}-{uuid.uuid4().hex[:8]}"
        os.replace(final, trash)
    os.replace(staging, final)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)


def bake_asset_maps(hi, surface, s, cores: int | None = None, hi_bake=None):
    """Bake the maps the asset's settings ask for from the hi-poly mesh.

    hi_bake: a bake.BakeHiPoly of ``hi`` (bake.prepare_hi_poly with s.crease_angle) to bake from,
    shared with other consumers and left open; without it one is made here and closed: the
    hi-poly's triangles put in spatial order (the same result as mesh.spatially_ordered: hits and
    their normals close in memory for neighbouring texels), its Embree scene, its corner normals.
    """
    from ..bake.maps import BakeOptions, bake_maps, prepare_hi_poly

    own = hi_bake is None
    if own:
        hi_bake = prepare_hi_poly(hi.positions, hi.faces, s.crease_angle, cores, cores)
    try:
        options = BakeOptions(
            resolution=s.map_resolution,
            samples_per_texel=s.samples_per_texel,
            mode=s.bake_mode,
            cage_distance=s.cage_distance * hi_bake.bbox_diagonal,
            padding=s.uv_padding,
            maps=s.maps,
        )
        return bake_maps(surface, hi_bake.scene, hi_bake.normals, options)
    finally:
        if own:
            hi_bake.close()


def write_maps(folder: Path, name: str, baked, surface, s, threads: int | None = None) -> tuple[dict, dict]:
    """Write the baked maps beside the USD; return (MaterialSpec texture fields, bake metrics).

    The files are encoded on ``threads`` threads at once (OpenImageIO releases the GIL while
    it compresses, so the encodes overlap). The
    tangent/object consistency figure is computed from the files as written (16-bit
    quantised), which is what an engine will decode.
    """
    import concurrent.futures as cf

    from ..bake.maps import tangent_object_consistency
    from ..export.images import read_image, write_image

    textures: dict = {}
    metrics = dict(baked.stats)
    files: list[tuple[str, np.ndarray, int]] = []  # (file name, pixels, bits)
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
    if s.bake_mode == "ray":
        files.append((f"{name}_bake_miss.png", baked.miss.astype(np.float64), 8))
    with cf.ThreadPoolExecutor(max_workers=max(1, int(threads or os.cpu_count() or 1))) as pool:
        for f in [pool.submit(write_image, folder / file, pixels, bits=bits) for file, pixels, bits in files]:
            f.result()
    if baked.normal_tangent is not None and baked.normal_object is not None:
        metrics["tangent_vs_object"] = tangent_object_consistency(
            read_image(folder / textures["normal_map"]),
            read_image(folder / textures["object_normal_map"]),
            surface,
            s.map_resolution,
        )
    return textures, metrics


def environment_inputs(hi, s) -> dict:
    """What the cube-map bake of an asset traces: {geometry, background, probe, placed, warnings}.

    geometry: cubemap.SceneGeometry of the ground quad (if enabled) and, for a "scene"
    environment, the other library assets' input meshes placed by scene.layout_library
    (a library asset that cannot be read is left out with a warning: its own build reports
    it); background: the sky gradient or the latlong image (cubemap.LatlongEnvironment);
    probe: (3,) object units; placed: the library placements (or None).
    """
    from ..environment.cubemap import LatlongEnvironment, SceneGeometry, SkyGradient
    from ..export.images import read_image
    from ..mesh.load import read_mesh_file, to_y_up
    from ..environment.placement import ground_height, ground_quad, layout_library, probe_point

    sc, env = s.scene, s.scene.environment
    lo, up = hi.positions.min(axis=0), hi.positions.max(axis=0)
    warnings: list[str] = []
    meshes = []
    if sc.ground.enabled:
        meshes.append((*ground_quad(lo, up, sc.ground), sc.ground.albedo))
    placed = None
    if env.type == "scene":
        loaded = []
        for other in sc.library:
            try:
                p, f = read_mesh_file(Path(other.path))
                p = to_y_up(p, other.up_axis)
            except LopolyError as exc:
                warnings.append(f"library asset '{other.name}' left out: {exc}")
                continue
            if f.size and (f.min() < 0 or f.max() >= p.shape[0]):
                warnings.append(f"library asset '{other.name}' left out: face indices out of range")
                continue
            f = f[np.isfinite(p).all(axis=1)[f].all(axis=1)] if f.size else f  # drop faces on NaN vertices
            if f.size:
                used = p[np.unique(f)]
                loaded.append((other, p, f, used.min(axis=0), used.max(axis=0)))
        placed = layout_library(lo, up, ground_height(lo, up, sc.ground),
                                [(o.name, olo, ohi, o.meters_per_unit / s.meters_per_unit) for o, _, _, olo, ohi in loaded],
                                env.layout_gap)
        meshes += [(np.nan_to_num(p) * at["scale"] + np.asarray(at["translate"]), f, o.albedo)
                   for (o, p, f, _, _), at in zip(loaded, placed)]
    if env.type == "latlong":
        background = LatlongEnvironment(read_image(env.path)[..., :3].astype(np.float64), env.intensity)
    else:
        background = SkyGradient(env.zenith, env.horizon, env.ground, env.intensity)
    return {"geometry": SceneGeometry.from_meshes(meshes), "background": background,
            "probe": probe_point(lo, up, sc), "placed": placed, "warnings": warnings}


def bake_asset_environment(folder: Path, name: str, hi, s, hi_scene=None) -> tuple[str | None, dict, dict]:
    """The ``cubemap`` stage: decide whether the asset needs a cube map, and bake and write it if so.

    Returns (latlong file name for MaterialSpec.environment_map or None, the manifest's
    "environment" entry, its "scene" entry). A cube map is baked only for a reflective
    material (reflectivity > 0) or scene.reflections = "always", never for "never"; the
    entry says which, either way. The surroundings (environment_inputs) are traced with
    Embree from the probe; the asset itself only casts shadows. Files (float EXR, linear,
    face rows = GL t): ``<name>_env_<face>.exr`` (level 0), ``<name>_env_mip<L>_<face>.exr``
    (glossy levels, pipeline/environment/cubemap.py) and ``<name>_env_latlong.exr``. hi_scene: a HiPolyScene
    of ``hi``'s surface (e.g. a bake.BakeHiPoly's, shared) to shadow with, left open; without it
    one is built here.
    """
    from ..environment.cubemap import FACE_NAMES, bake_cubemap, cube_to_latlong, level_table, prefilter_glossy
    from ..export.images import write_image
    from ..compute.queries import HiPolyScene
    from ..environment.placement import scene_record
    from ..scene import reflection_decision

    sc = s.scene
    lo, up = hi.positions.min(axis=0), hi.positions.max(axis=0)
    baked, reason = reflection_decision(s.material.reflectivity, sc.reflections)
    if not baked:
        return None, {"baked": False, "reason": reason}, scene_record(sc, lo, up)
    inputs = environment_inputs(hi, s)
    geometry, background, probe = inputs["geometry"], inputs["background"], inputs["probe"]
    n = sc.cubemap_resolution
    t0 = time.perf_counter()
    if geometry.n_triangles:
        import contextlib

        with contextlib.ExitStack() as stack:
            around = stack.enter_context(HiPolyScene(geometry.positions, geometry.faces))
            own = hi_scene if hi_scene is not None else stack.enter_context(HiPolyScene(hi.positions, hi.faces))
            t1 = time.perf_counter()
            cube = bake_cubemap(around, probe, n, background, geometry=geometry, lights=sc.lights,
                                occluders=(around, own))
    else:
        t1 = time.perf_counter()
        cube = bake_cubemap(None, probe, n, background)
    t2 = time.perf_counter()
    levels = prefilter_glossy(cube.faces)
    latlong = cube_to_latlong(levels[0])
    t3 = time.perf_counter()
    files: list[dict] = []
    for level, faces in enumerate(levels):
        stem = f"{name}_env" if level == 0 else f"{name}_env_mip{level}"
        names = {face: f"{stem}_{face}.exr" for face in FACE_NAMES}
        for i, face in enumerate(FACE_NAMES):
            write_image(folder / names[face], faces[i].astype(np.float32), bits=32, colorspace="linear")
        files.append(names)
    latlong_name = f"{name}_env_latlong.exr"
    write_image(folder / latlong_name, latlong.astype(np.float32), bits=32, colorspace="linear")
    table = level_table(n, len(levels))
    for row, names in zip(table, files):
        row["files"] = names
    entry = {
        "baked": True,
        "reason": reason,
        "type": sc.environment.type,
        "resolution": n,
        "probe": [float(x) for x in probe],
        "face_order": list(FACE_NAMES),
        "face_layout": "OpenGL cube map: row = t (row 0 = t 0), column = s, texel centres",
        "faces": files[0],
        "levels": table,
        "shininess_to_level": "validator.scene.environment_lod: level = log2(sqrt(2 / (s + 2)) / ((pi / 2) / N))",
        "latlong": latlong_name,
        "latlong_size": [int(latlong.shape[1]), int(latlong.shape[0])],
        "triangles": geometry.n_triangles,
        "rays": cube.rays,
        "shadow_rays": cube.shadow_rays,
        "hit_fraction": cube.hit_fraction,
        "seconds": {"bvh": round(t1 - t0, 4), "trace": round(t2 - t1, 4), "prefilter": round(t3 - t2, 4)},
        "rays_per_s": (cube.rays + cube.shadow_rays) / max(t2 - t1, 1e-9),
        "warnings": inputs["warnings"],
    }
    return latlong_name, entry, scene_record(sc, lo, up, inputs["placed"])

def run_asset(job: AssetJob, out_root: Path, on_stage: Callable[[str], None] | None = None, cores: int | None = None) -> dict:
    """Build one asset into out_root/<name>/ and return its manifest entry (never raises).

    status: "ok"; "warning" when the asset was built but its own metrics show it broken
    (``warnings`` lists why: decimate.DecimationReport.warnings); "failed" with ``error``.

    cores: how many cores this asset may use inside its stages (Embree threads and
    query processes); the batch divides the machine between concurrent assets. Each stage
    imports the modules only it needs (numba for the bake, pxr for usd) when it runs, so they
    are timed as part of that stage and an asset's first stage starts without them.
    """
    from ..simplify.decimate import DecimateOptions, Reference, Simplified, measure, simplify
    from ..mesh import Mesh
    from ..mesh.load import load_mesh
    from ..surface.normals import NormalsOptions, corner_normals
    from ..surface.tangents import mikktspace_tangents
    from ..surface.uv import UVOptions, unwrap

    s = job.settings
    clock = StageClock(on_stage=on_stage)
    entry: dict = {
        "status": "failed",
        **input_record(job.input_path, out_root),
        "source_name": Path(job.input_path).stem,  # the input's own name; the asset's may be derived from it
        "tool_version": __version__,
        "settings": s.as_dict(),
        "timings": clock.timings,
    }
    staging = out_root / STAGING_DIR / f"{job.name}-{uuid.uuid4().hex[:8]}"
    stack = ExitStack()  # what the asset's stages share and closes at the end (the hi-poly's bake scene)
    hi_bake = None
    try:
        if job.error is not None:  # refused by discover_jobs (pipeline/config.py): nothing is read or written
            with clock.stage("config"):
                raise ConfigError(job.error)
        with clock.stage("load"):
            hi, hygiene = load_mesh(job.input_path, s.up_axis, s.max_input_triangles)
        entry["hygiene"] = hygiene.as_dict()
        dec_options = DecimateOptions(s.target_triangles, s.target_ratio, s.max_error)
        reference = None
        if s.maps:  # the bake's hi-poly scene, built once: the decimation measures on it, the cube map shadows with it
            with clock.stage("hi_scene"):
                from ..bake.maps import prepare_hi_poly  # numba: imported by the stage that needs it

                hi_bake = stack.enter_context(prepare_hi_poly(hi.positions, hi.faces, s.crease_angle, cores, cores))
                # its triangles are in the scene's order: the same surface, the scene's triangle ids
                reference = Reference(Mesh(hi_bake.positions, hi_bake.faces), hi_bake.scene)
        low_poly = job.low_poly_path()
        if low_poly is None:
            with clock.stage("decimate"):
                simplified = simplify(hi, dec_options, hygiene.watertight, reference)
        else:  # a hand-made lo-poly: read and cleaned like the input, measured like a decimation
            with clock.stage("load_low_poly"):
                simplified = Simplified(load_mesh(low_poly, s.up_axis, s.max_input_triangles)[0], 0, None, method="hand_made")
            dec_options = replace(dec_options, keep_watertight=False)  # its topology is the artist's choice
        with clock.stage("decimate_metrics"):
            if reference is None:
                dec = measure(hi, simplified, hygiene.watertight, dec_options)
            else:
                dec = measure(reference.mesh, simplified, hygiene.watertight, dec_options, reference.scene)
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
                from ..bake.maps import LoPolySurface  # numba: imported by the stage that needs it

                surface = LoPolySurface(lo.positions[lo.faces], normals.normals, layout.corner_uvs, tangents)
                baked = bake_asset_maps(hi, surface, s, cores, hi_bake)
            with clock.stage("images"):
                textures, bake_metrics = write_maps(staging, job.name, baked, surface, s, cores)
            material.update(textures)
            entry["bake"] = bake_metrics
        with clock.stage("cubemap"):
            env_map, entry["environment"], entry["scene"] = bake_asset_environment(
                staging, job.name, hi, s, None if hi_bake is None else hi_bake.scene)
        if env_map is not None:
            material["environment_map"] = env_map
        with clock.stage("usd"):
            from ..export.usd import MaterialSpec, UsdMeshData, write_asset_usd  # pxr: imported by the stage that needs it

            centre, points = recentre(lo.positions)
            usd_path = staging / f"{job.name}.usd"
            write_asset_usd(
                usd_path,
                job.name,
                UsdMeshData(points, lo.faces, normals.normals, layout.corner_uvs, tangents, translate=tuple(centre)),
                MaterialSpec(**material),
                meters_per_unit=s.meters_per_unit,
                source_name=Path(job.input_path).stem,
            )
        with clock.stage("publish"):
            final = out_root / job.name
            replace_dir_atomically(staging, final)
        warnings = dec.warnings()
        entry.update(
            status="warning" if warnings else "ok",
            warnings=warnings,
            output=f"{job.name}/{job.name}.usd",
            triangles={"input": hi.n_triangles, "output": lo.n_triangles},
            metrics={
                "decimation": {**dec.as_dict(), "cascade_triangles": simplified.cascade, "decimator": simplified.method},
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
        stack.close()
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return entry
