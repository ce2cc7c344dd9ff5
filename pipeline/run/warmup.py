"""`python -m pipeline.run.warmup`: compile and cache the bake's numba kernels before the first build.

numba compiles a kernel for each argument signature on its first call and caches it on disk
(pipeline/compute/kernels.py); without this the first build on a machine pays for every compile. The
warm-up builds a few generated assets for real, into a temporary folder, with settings chosen
so that every kernel signature a build reaches is compiled: hi-polys above and below
``constants.CLOSEST_NEAR_MIN_TRIANGLES``, closed and open (ray misses, their closest-point
fallback), ray and closest modes with point counts on both sides of
``constants.CLOSEST_NEAR_MAX_POINTS``, 1, 4 and 16 samples per texel, every map (the maps read at
the hits on a vertex-coloured hi-poly, ambient occlusion from either origin), a reflective material
(the cube-map bake's rays), and a hand-made lo-poly. The signatures are the ones real builds use because these are real builds;
the one path no generated asset is sure to take (a few texels where triangles overlap in UV) is run
on its own, on samples as the rasteriser makes them.

Where the caches go is numba's choice: ``__pycache__`` beside pipeline/compute/kernels.py when that is
writable (an editable install, a root install), else numba's per-user cache directory
(``~/.cache/numba``), or ``NUMBA_CACHE_DIR`` when set. scripts/setup.sh runs this after installing,
through ``python -m validator.warmup``, which then validates the build; after a plain ``pip
install``, run that once as the user who builds.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .. import constants as C

# every map read at the hi-poly hit besides the normal and height maps
SURFACE_MAPS = ("normal_tangent", "base_color", "ao", "bent_normal", "thickness", "curvature")
SURFACE_MAPS_TABLE = ('bake_mode = "ray"\nsamples_per_texel = 1\nmap_resolution = 64\nao_rays = 16\n'
                      "maps = [" + ", ".join(f'"{m}"' for m in SURFACE_MAPS) + "]\n")
# (asset name, mesh, settings table lines); the meshes are made by _meshes()
WARMUP_ASSETS = {
    # closed hi-poly above CLOSEST_NEAR_MIN_TRIANGLES: rays, block boxes, every map; reflective, so
    # the cubemap stage traces its scene (HiPolyScene.rays)
    "sphere_ray": ("bumpy_sphere", 'bake_mode = "ray"\nsamples_per_texel = 1\nmap_resolution = 128\n'
                   'effects = ["normal_map", "reflection"]\n'
                   '[assets.sphere_ray.material]\nreflectivity = 0.6\n'),
    # closest mode with at most CLOSEST_NEAR_MAX_POINTS points (the near-triangle subset) at 4 spp
    "sphere_closest_near": ("bumpy_sphere", 'bake_mode = "closest"\nsamples_per_texel = 4\nmap_resolution = 64\n'
                            'effects = ["normal_map", "shadows"]\n'),
    # closest mode with more points than CLOSEST_NEAR_MAX_POINTS (the whole mesh)
    "sphere_closest_all": ("bumpy_sphere", 'bake_mode = "closest"\nsamples_per_texel = 1\nmap_resolution = 256\n'),
    # open surface: the rays past its border miss and fall back to closest points
    "open_ray": ("bumpy_grid", 'bake_mode = "ray"\nsamples_per_texel = 1\nmap_resolution = 128\n'
                 'effects = ["normal_map", "parallax", "shadows"]\n'),
    # a hi-poly of over 100,000 triangles (validator.render.DEFERRED_MIN_TRIANGLES: the validator's
    # reference of such a mesh is shaded deferred, its own shader variants) with shadows
    "dense_shadows": ("dense_grid", 'bake_mode = "ray"\nsamples_per_texel = 1\nmap_resolution = 64\n'
                      'effects = ["normal_map", "shadows"]\n'),
    # small hi-poly, 16 spp, baked onto a hand-made lo-poly
    "small_low_poly": ("small_sphere", 'bake_mode = "ray"\nsamples_per_texel = 16\nmap_resolution = 64\n'
                       'low_poly = "low/coarse_sphere.obj"\n'),
    # a vertex-coloured hi-poly and the maps read at the hits: base colour, ambient occlusion and bent
    # normals from the hit and (the second) from the lo-poly texel, thickness, curvature
    "surface_maps": ("colour_sphere", SURFACE_MAPS_TABLE),
    "surface_maps_lo": ("colour_sphere", SURFACE_MAPS_TABLE + 'ao_origin = "lo"\n'),
}


def _write_obj(path: Path, positions: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None) -> None:
    """OBJ of the mesh; with colors (n, 3) in [0, 1], as ``v x y z r g b`` vertex colours."""
    if colors is None:
        lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in positions]
    else:
        lines = [f"v {x:.9g} {y:.9g} {z:.9g} {r:.4f} {g:.4f} {b:.4f}" for (x, y, z), (r, g, b) in zip(positions, colors)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def _bumpy_sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(s.vertices, np.float64)
    bumps = 1.0 + 0.04 * np.sin(7 * v[:, 0]) * np.sin(5 * v[:, 1]) * np.sin(6 * v[:, 2])
    return v * bumps[:, None], np.asarray(s.faces, np.int64)


def _bumpy_grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, z = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    y = 0.05 * np.sin(6 * x) * np.cos(5 * z)
    positions = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    faces = np.concatenate([np.stack([a, a + n, a + 1], 1), np.stack([a + 1, a + n, a + n + 1], 1)])
    return positions, faces.astype(np.int64)


def _meshes(folder: Path) -> dict[str, Path]:
    near = C.CLOSEST_NEAR_MIN_TRIANGLES
    made = {
        "bumpy_sphere": _bumpy_sphere(5),  # 20,480 triangles
        "bumpy_grid": _bumpy_grid(int(np.ceil(np.sqrt(near / 2))) + 4),
        "dense_grid": _bumpy_grid(226),  # 100,352 triangles
        "small_sphere": _bumpy_sphere(3),  # 1,280 triangles
        "coarse_sphere": _bumpy_sphere(2),
        "colour_sphere": _bumpy_sphere(3),
    }
    assert made["bumpy_sphere"][1].shape[0] >= near and made["bumpy_grid"][1].shape[0] >= near
    (folder / "low").mkdir(exist_ok=True)
    paths = {}
    for name, (p, f) in made.items():  # the lo-poly apart, so it is not an asset of its own
        paths[name] = folder / ("low" if name == "coarse_sphere" else ".") / f"{name}.obj"
        _write_obj(paths[name], p, f, 0.5 + 0.5 * np.sin(3 * p) if name == "colour_sphere" else None)
    return paths


def warm_up(work_dir: Path | None = None, jobs: int = 1, after=None) -> dict:
    """Build the warm-up assets (in ``work_dir``, default a temporary folder that is removed);
    return {"seconds": wall time, "assets": {name: status}}. Raises RuntimeError naming the
    assets that failed: a warm-up that did not build has not compiled what it should.

    after: None, or a function of the build's output folder (OUT, with its manifest), called before
    the folder is removed, whose dict is merged into the result (validator.warmup validates the
    build there). The effects WARMUP_ASSETS ask for (a normal map alone, with shadows, with parallax
    and shadows, with reflection) are for it: they change nothing in the build's kernels."""
    from ..config import discover_jobs, load_config
    from .batch import BatchOptions, run_batch

    with tempfile.TemporaryDirectory(prefix="lopoly-warmup-") as tmp:
        root = Path(work_dir) if work_dir is not None else Path(tmp)
        src = root / "in"
        src.mkdir(parents=True, exist_ok=True)
        paths = _meshes(src)
        config = ['[defaults]', 'target_triangles = 400',
                  'maps = ["normal_tangent", "normal_object", "height"]']
        for name, (mesh, table) in WARMUP_ASSETS.items():
            config += [f"[assets.{name}]", f'file = "{paths[mesh].name}"', table]
        (src / "assets.toml").write_text("\n".join(config) + "\n")
        t0 = time.perf_counter()
        jobs_list = [j for j in discover_jobs(src, load_config(src / "assets.toml"), None) if j.name in WARMUP_ASSETS]
        manifest = run_batch(jobs_list, root / "out", BatchOptions(jobs=jobs, force=True))
        status = {name: manifest["assets"][name]["status"] for name in WARMUP_ASSETS}
        failed = [f"{n}: {manifest['assets'][n].get('error', {}).get('message')}" for n, s in status.items() if s != "ok"]
        if failed:
            raise RuntimeError("warm-up build failed: " + "; ".join(failed))
        result = {"assets": status, "stray_overlap_dropped": _stray_overlap()}
        if after is not None:
            result.update(after(root / "out"))
        result["seconds"] = time.perf_counter() - t0
    return result


def _stray_overlap() -> int:
    """The bake's path for a layout whose triangles overlap in UV at a few texels
    (bake.texels.first_per_texel), which no generated asset is sure to take: run on two stacked
    triangles as the rasteriser gives them, so its kernel is compiled for the samples a bake
    hands it. Returns the samples it dropped."""
    from ..bake.texels import first_per_texel, rasterize_uv

    samples = rasterize_uv(np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]] * 2), 8, 1, conservative=True)
    return samples.count - first_per_texel(samples).count


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pipeline.run.warmup", description=__doc__.splitlines()[0])
    p.add_argument("--jobs", type=int, default=1, help="assets built at once (default 1: each kernel compiled once)")
    p.add_argument("--keep", type=Path, metavar="DIR", help="build in DIR and keep it (default: a temporary folder)")
    args = p.parse_args(argv)
    result = warm_up(args.keep, args.jobs)
    print(f"lopoly warm-up: {len(result['assets'])} assets built in {result['seconds']:.1f} s; numba kernels cached",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
