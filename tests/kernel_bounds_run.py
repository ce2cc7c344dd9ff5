"""Every compiled kernel of a bake, run once under numba's bounds checking (see test_kernel_bounds.py).

Run as a script in a child process whose environment sets NUMBA_BOUNDSCHECK=1 and a private
NUMBA_CACHE_DIR (the kernels compile afresh, with checks; the closest-point workers inherit it).
An out-of-range index raises IndexError, which fails the process.
"""
import sys

import numpy as np

import pipeline.constants as C
from pipeline.bake.maps import BakeOptions, LoPolySurface, bake_maps, tangent_object_consistency
from pipeline.compute.queries import HiPolyScene
from pipeline.export.images import dilate
from pipeline.mesh.appearance import Appearance, SurfaceTexture
from pipeline.surface.normals import NormalsOptions, corner_normals
from pipeline.surface.tangents import mikktspace_tangents
from pipeline.surface.uv import UVOptions, unwrap
from tests.shapes import icosphere


def main() -> int:
    hi = icosphere(6, radius=1.0)  # 81,920 triangles: the misses' fallback takes the near-triangle path
    hi_n = corner_normals(hi, NormalsOptions(90)).normals
    lo = icosphere(1, radius=1.02)
    lo_n = corner_normals(lo, NormalsOptions(90)).normals
    res = 64
    corner_uv = unwrap(lo.positions, lo.faces, lo_n, UVOptions(resolution=res, padding=2)).corner_uvs
    pos = lo.positions[lo.faces]
    surface = LoPolySurface(pos, lo_n, corner_uv, mikktspace_tangents(pos, lo_n, corner_uv))
    every_map = ("normal_tangent", "normal_object", "height")
    C.CLOSEST_PARALLEL_MIN_POINTS = 100  # the worker processes' path too
    with HiPolyScene(hi.positions, hi.faces, processes=2) as scene:
        scene.cast(np.zeros((3, 3)), np.array([[0, 0, 1.0], [0, 0, 0], [1, 0, 0]]), 5.0)
        for mode, spp, cage in (("ray", 1, 0.03), ("ray", 1, 0.01), ("ray", 4, 0.03), ("closest", 1, 0.03), ("closest", 4, 0.03)):
            maps = bake_maps(surface, scene, hi_n, BakeOptions(resolution=res, samples_per_texel=spp, mode=mode,
                                                               cage_distance=cage, padding=2, maps=every_map))
            print(mode, spp, cage, "misses", maps.stats["ray_misses"])
        tangent_object_consistency(maps.normal_tangent, maps.normal_object, surface, res)
        dilate(maps.normal_object, maps.coverage, 2)
    with HiPolyScene(hi.positions, hi.faces, processes=1) as scene:
        bake_maps(surface, scene, hi_n, BakeOptions(resolution=res, mode="closest", padding=2, maps=every_map))
        # the maps read at the hits: base colour (vertex colours x a mirrored / clamped texture at
        # UVs far outside [0, 1]), ambient occlusion, bent normals, thickness and curvature
        rng = np.random.default_rng(0)
        look = Appearance(hi.faces.copy(), rng.random((hi.n_vertices, 4)).astype(np.float32),
                          rng.uniform(-3, 3, (hi.n_vertices, 2)), np.zeros(hi.n_vertices, np.int32),
                          (SurfaceTexture(rng.integers(0, 256, (3, 5, 4)).astype(np.uint8), wrap_s=2, wrap_t=1),))
        for spp, origin in ((1, "hi"), (4, "hi"), (1, "lo")):  # lo: the AO rays from the lo-poly's texel points
            bake_maps(surface, scene, hi_n, BakeOptions(resolution=res, samples_per_texel=spp, cage_distance=0.03,
                                                        padding=2, maps=("base_color", "ao", "bent_normal", "thickness",
                                                                         "curvature"), ao_rays=8,
                                                        ao_distance=0.5, ao_origin=origin),
                      hi_positions=hi.positions, hi_faces=hi.faces, appearance=look)
    print("ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
