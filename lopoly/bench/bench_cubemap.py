"""Cube-map bake throughput against bare embreex, on the same scene and the same rays.

The scene is the one the ``cubemap`` stage traces for the demo vase (``assets_in``): the
ground quad plus the five other library assets placed around it (~0.96 M triangles), seen
from the vase's probe. The ray set is the bake's primary rays: one per sub-texel centre
of every face (N^2 * 6 * supersample^2, from the probe).

Rows (each the best of ``--repeat`` runs; the machine may be shared):
- bare: one direct embreex ``run`` call over all primary rays (single thread by
  construction), and ``run`` on plain threads over equal shares;
- HiPolyScene.cast alone on those rays (the wrapper the bake calls: float32 copies,
  threads, barycentrics), to tell the wrapper's share from the bake's own numpy work;
- ours, primary only: ``bake_cubemap`` with no lights (rays + hit normals + shading);
- ours, with shadows: ``bake_cubemap`` with the scene's lights (primary + shadow rays
  against the surroundings and the vase itself), rays/s counting both.
The ratio column is ours / bare (single call). Prefiltering and latlong conversion are
timed separately: they do not cast rays.

    .venv/bin/python -m lopoly.bench.bench_cubemap [--resolution N] [--repeat R]
    .venv/bin/lopoly bench cubemap
"""
from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from lopoly.bench import ASSETS_IN
from lopoly.bench.bench_embree import best_of
from pipeline import constants as C
from pipeline.compute.queries import HiPolyScene
from pipeline.config import discover_jobs, load_config
from pipeline.environment.cubemap import bake_cubemap, cube_to_latlong, prefilter_glossy, texel_directions
from pipeline.environment.reflections import EnvironmentOptions, environment_inputs
from pipeline.mesh.load import load_mesh


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--input", type=Path, default=ASSETS_IN)
    ap.add_argument("--asset", default="vase")
    ap.add_argument("--resolution", type=int, default=None, help="cube face size (default: the asset's)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    import embreex.mesh_construction as emc
    import embreex.rtcore_scene as ers

    config = load_config(args.input / "assets.toml")
    (job,) = discover_jobs(args.input, config, only=[args.asset])
    s = job.settings
    if args.resolution:
        s = replace(s, scene=replace(s.scene, cubemap_resolution=args.resolution))
    n, ss = s.scene.cubemap_resolution, C.CUBEMAP_SUPERSAMPLE
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} cores; other work on the machine lowers every figure)")
    hi, _ = load_mesh(job.input_path, s.up_axis)
    t = time.perf_counter()
    inputs = environment_inputs(hi, EnvironmentOptions.from_settings(s))
    t_inputs = time.perf_counter() - t
    geometry, background, probe = inputs["geometry"], inputs["background"], np.asarray(inputs["probe"])
    print(f"asset {job.name}: environment '{s.scene.environment.type}', {geometry.n_triangles} triangles around it "
          f"(loaded and placed in {t_inputs:.2f} s); face {n}, supersample {ss} -> {6 * (n * ss) ** 2} primary rays")

    t = time.perf_counter()
    around = HiPolyScene(geometry.positions, geometry.faces)
    own = HiPolyScene(hi.positions, hi.faces)
    t_build = time.perf_counter() - t

    # Bare embreex on the same re-centred float32 geometry and the same primary rays.
    dirs = np.ascontiguousarray(texel_directions(n * ss).reshape(-1, 3))
    k = dirs.shape[0]
    c = around.origin
    bare = ers.EmbreeScene(robust=True)
    emc.TriangleMesh(bare, (geometry.positions - c).astype(np.float32), geometry.faces.astype(np.int32))
    o32 = np.ascontiguousarray(np.broadcast_to((probe - c).astype(np.float32), (k, 3)))
    d32 = dirs.astype(np.float32)
    bare.run(o32[:1], d32[:1], query="INTERSECT", output=1)  # commit (BVH build)
    t_bare, rb = best_of(lambda: bare.run(o32, d32, query="INTERSECT", output=1), args.repeat)

    def bare_threads():
        cuts = np.linspace(0, k, around.threads + 1).astype(int)
        with ThreadPoolExecutor(around.threads) as ex:
            list(ex.map(lambda ab: bare.run(o32[ab[0]:ab[1]], d32[ab[0]:ab[1]], query="INTERSECT", output=1),
                        zip(cuts[:-1], cuts[1:])))

    t_bare2, _ = best_of(bare_threads, args.repeat)
    origins = np.broadcast_to(probe, (k, 3))
    t_cast, _ = best_of(lambda: around.cast(origins, dirs), args.repeat)
    t_prim, cube0 = best_of(lambda: bake_cubemap(around, probe, n, background, geometry=geometry, lights=(),
                                                  supersample=ss), args.repeat)
    t_full, cube = best_of(lambda: bake_cubemap(around, probe, n, background, geometry=geometry,
                                                 lights=s.scene.lights, occluders=(around, own), supersample=ss),
                           args.repeat)
    hits_ours = around.cast(np.broadcast_to(probe, (k, 3)), dirs)
    agree = float(np.mean(hits_ours.triangle == rb["primID"]))
    t_pre, levels = best_of(lambda: prefilter_glossy(cube.faces), 1)
    t_ll, _ = best_of(lambda: cube_to_latlong(levels[0]), 1)
    around.close()
    own.close()

    rows = [
        ("bare: one run() call", k / t_bare, k, t_bare),
        (f"bare: run() on {around.threads} threads", k / t_bare2, k, t_bare2),
        ("HiPolyScene.cast (no shading)", k / t_cast, k, t_cast),
        ("bake_cubemap, primary only", k / t_prim, k, t_prim),
        ("bake_cubemap, with shadows", (k + cube.shadow_rays) / t_full, k + cube.shadow_rays, t_full),
    ]
    base = k / t_bare
    print(f"BVH builds (surroundings + asset): {t_build:.3f} s; threads={around.threads}")
    print(f"{'what':<34} {'rays':>10} {'seconds':>9} {'rays/s':>12} {'vs bare':>8}")
    for name, rate, rays, secs in rows:
        print(f"{name:<34} {rays:>10} {secs:>9.4f} {rate / 1e6:>10.2f} M {rate / base:>8.2f}")
    print(f"ratio bake_cubemap (primary only) / bare embreex: {(k / t_prim) / base:.2f}; "
          f"with shadows: {((k + cube.shadow_rays) / t_full) / base:.2f}")
    print(f"primary hits: {cube0.hit_fraction:.3f}; same triangle as bare: {agree:.4f}; "
          f"shadow rays: {cube.shadow_rays}")
    print(f"glossy prefilter ({len(levels)} levels): {t_pre:.2f} s; cube -> latlong: {t_ll:.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
