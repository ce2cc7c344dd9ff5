"""Raw Embree throughput vs. our HiPolyScene wrappers, on one hi-poly scan.

Rays start 2 % of the bounding-box diagonal above random surface points and
point down the face normal (the shape of a bake's rays); closest-point queries
use the same points.  Bare = one direct embreex ``run`` call / one direct
pyembree2 ``unsigned_distance`` call (each single-threaded by construction);
a second bare ray row runs ``run`` on plain threads over
equal halves (what the machine gives with no numpy work around it); ours =
``HiPolyScene.cast`` (threads) and ``HiPolyScene.closest`` (worker
processes, pool already started: the first call's start-up is printed apart).
Each figure is the best of ``--repeat`` runs (the machine may be shared).

    .venv/bin/python -m lopoly.bench.bench_embree [--mesh PATH] [--rays N] [--queries N]
"""
from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from lopoly.bench.inputs import SHARED
from pipeline.compute.queries import HiPolyScene

DEFAULT_MESH = SHARED / "armadillo.off"
if not DEFAULT_MESH.exists():
    DEFAULT_MESH = Path("/work/shared/meshes/armadillo.off")


def surface_rays(positions, faces, n, rng, offset_frac=0.02):
    """n random surface points (area-weighted), lifted along the face normal; rays point back down."""
    tri = positions[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    keep = area > 0
    normal = np.zeros_like(cross)
    normal[keep] = cross[keep] / (2 * area[keep, None])
    f = rng.choice(faces.shape[0], size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    p = np.einsum("ij,ijk->ik", w, tri[f])
    diag = float(np.linalg.norm(positions.max(0) - positions.min(0)))
    origins = p + offset_frac * diag * normal[f]
    return origins, -normal[f]


def best_of(fn, repeat):
    best = np.inf
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", type=Path, default=DEFAULT_MESH)
    ap.add_argument("--rays", type=int, default=2_000_000)
    ap.add_argument("--queries", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    import embreex.mesh_construction as emc
    import embreex.rtcore_scene as ers
    import pyembree2
    import trimesh

    mesh = trimesh.load(str(args.mesh), process=False)
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64)
    rng = np.random.default_rng(args.seed)
    origins, dirs = surface_rays(V, F, args.rays, rng)
    qpts = origins[: args.queries]
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} cores; other work on the machine lowers every figure)")
    print(f"mesh {args.mesh.name}: {V.shape[0]} vertices, {F.shape[0]} triangles; {args.rays} rays, {qpts.shape[0]} closest-point queries")

    t = time.perf_counter()
    scene = HiPolyScene(V, F)
    t_build = time.perf_counter() - t

    # Bare embreex: same re-centred float32 geometry, one run() over all rays.
    c = scene.origin
    bare = ers.EmbreeScene(robust=True)
    emc.TriangleMesh(bare, (V - c).astype(np.float32), F.astype(np.int32))
    o32 = (origins - c).astype(np.float32)
    d32 = dirs.astype(np.float32)
    bare.run(o32[:1], d32[:1], query="INTERSECT", output=1)  # commit (BVH build)

    t_bare, rb = best_of(lambda: bare.run(o32, d32, query="INTERSECT", output=1), args.repeat)

    def bare_threads():
        n, k = o32.shape[0], scene.threads
        cuts = np.linspace(0, n, k + 1).astype(int)
        with ThreadPoolExecutor(k) as ex:
            list(ex.map(lambda ab: bare.run(o32[ab[0]:ab[1]], d32[ab[0]:ab[1]], query="INTERSECT", output=1), zip(cuts[:-1], cuts[1:])))

    t_bare2, _ = best_of(bare_threads, args.repeat)
    t_ours, ro = best_of(lambda: scene.cast(origins, dirs), args.repeat)
    agree = np.mean(ro.triangle == rb["primID"])

    # Bare pyembree2: one call (it builds its BVH inside the call, as ours does per worker).
    p2 = pyembree2.triangle_mesh((V - c).astype(np.float32), F.astype(np.uint32))
    qc = np.ascontiguousarray(qpts - c)
    t_p2, rp = best_of(lambda: pyembree2.unsigned_distance([p2], qc), args.repeat)
    t = time.perf_counter()
    scene.closest(qpts)  # first call: starts the worker processes
    t_cold = time.perf_counter() - t
    t_cl, rc = best_of(lambda: scene.closest(qpts), args.repeat)
    scene.close()
    # Accuracy against brute force (trimesh's closest point over all triangles) on
    # the 50 points where ours and bare disagree most plus 50 random ones.
    from trimesh.triangles import closest_point as brute_cp

    bare_d = np.asarray(rp[3])
    gap = np.abs(rc.distance - bare_d) / np.maximum(rc.distance, 1e-30)
    pick = np.concatenate([np.argsort(gap)[-50:], rng.choice(qpts.shape[0], 50, replace=False)])
    tri = V[F]
    truth = np.array([np.linalg.norm(brute_cp(tri, np.repeat(qpts[i : i + 1], len(F), 0)) - qpts[i], axis=1).min() for i in pick])
    err_ours = float(np.max(np.abs(rc.distance[pick] - truth) / truth))
    err_bare = float(np.max(np.abs(bare_d[pick] - truth) / truth))

    nr, nq = args.rays, qpts.shape[0]
    rows = [
        ("rays, embreex", "bare: one run() call", nr / t_bare, "HiPolyScene.cast", nr / t_ours),
        ("rays, embreex", f"bare: run() on {scene.threads} threads", nr / t_bare2, "HiPolyScene.cast", nr / t_ours),
        ("closest, pyembree2", "bare: one unsigned_distance()", nq / t_p2, "HiPolyScene.closest", nq / t_cl),
    ]
    print(f"HiPolyScene build (embreex BVH + pyembree2 mesh): {t_build:.3f} s; threads={scene.threads} processes={scene.processes}")
    print(f"{'query':<20} {'bare':<30} {'bare/s':>12} {'ours':<22} {'ours/s':>12} {'ours/bare':>10}")
    for name, bn, br, on, orate in rows:
        print(f"{name:<20} {bn:<30} {br / 1e6:>10.2f} M {on:<22} {orate / 1e6:>10.2f} M {orate / br:>10.2f}")
    print(f"rays hit: {ro.hit.mean():.3f}; same triangle as bare: {agree:.4f}")
    print(f"closest first call (starts the workers): {t_cold:.2f} s = {nq / t_cold / 1e6:.2f} M/s")
    print(f"closest distance vs brute force on 100 points: max rel. error ours {err_ours:.1e}, bare (float32) {err_bare:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
