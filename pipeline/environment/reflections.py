"""The ``cubemap`` stage: whether an asset gets a reflection cube map (``scene.reflection_decision``),
what its probe sees (the ground, the sky or a latlong image, the library's other assets placed by
``placement``), the Embree-traced bake (``cubemap``) and its files."""
from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..compute.arrays import bounds, used_rows
from ..compute.queries import HiPolyScene
from ..errors import LopolyError
from ..export.images import read_image, write_image
from ..mesh.load import read_mesh_file, to_y_up
from ..scene import reflection_decision
from .cubemap import FACE_NAMES, LatlongEnvironment, SceneGeometry, SkyGradient, bake_cubemap, cube_to_latlong, level_table, prefilter_glossy
from .placement import ground_height, ground_quad, layout_library, probe_point, scene_record


@dataclass(frozen=True)
class EnvironmentOptions:
    """What the cubemap stage reads of an asset's settings (defaults: pipeline/schema.py, through
    config.AssetSettings)."""

    scene: object  # scene.SceneSettings: lights, ground, environment, library, reflections, cubemap_resolution
    reflectivity: float  # the material's; a cube map is baked for reflectivity > 0 when reflections = "auto"
    meters_per_unit: float  # the asset's units, against which the library's assets are scaled

    @classmethod
    def from_settings(cls, s) -> "EnvironmentOptions":
        """From a config.AssetSettings."""
        return cls(s.scene, s.material.reflectivity, s.meters_per_unit)


def environment_inputs(hi, s: EnvironmentOptions) -> dict:
    """What the cube-map bake of an asset traces: {geometry, background, probe, placed, warnings}.

    geometry: cubemap.SceneGeometry of the ground quad (if enabled) and, for a "scene"
    environment, the other library assets' input meshes placed by scene.layout_library
    (a library asset that cannot be read is left out with a warning: its own build reports
    it); background: the sky gradient or the latlong image (cubemap.LatlongEnvironment);
    probe: (3,) object units; placed: the library placements (or None).
    """
    sc, env = s.scene, s.scene.environment
    lo, up = bounds(hi.positions)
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
                loaded.append((other, p, f, *bounds(p[used_rows(p.shape[0], f)])))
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


def bake_asset_environment(folder: Path, name: str, hi, s: EnvironmentOptions, hi_scene=None) -> tuple[str | None, dict, dict]:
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
    sc = s.scene
    lo, up = bounds(hi.positions)
    baked, reason = reflection_decision(s.reflectivity, sc.reflections)
    if not baked:
        return None, {"baked": False, "reason": reason}, scene_record(sc, lo, up)
    inputs = environment_inputs(hi, s)
    geometry, background, probe = inputs["geometry"], inputs["background"], inputs["probe"]
    n = sc.cubemap_resolution
    t0 = time.perf_counter()
    if geometry.n_triangles:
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
