"""Bake benchmark: our bake_maps against raw Embree and Blender Cycles; accuracy; peak memory.

    .venv/bin/python -m lopoly.bench.bench_bake [--skip-blender] [--skip-big] [--skip-accuracy] [--skip-rss]
                                              [--repeat N] [--bpy-python PATH] [--profile]
    (or: .venv/bin/lopoly bench bake ...)

One run, the same inputs for every figure:

- hi-poly: /work/shared/meshes/armadillo.off (52k triangles, our load hygiene) and an 832k version
  (pymeshlab ``meshing_surface_subdivision_loop``, 2 iterations, threshold 0 so every edge splits);
  lo-poly: our pipeline on the 52k mesh (quadric decimation to --target triangles, crease normals,
  xatlas unwrap per map resolution, MikkTSpace tangents), shared by both hi-polys.  Cage: the
  pipeline default (``AssetSettings.cage_distance`` x the hi-poly's bbox diagonal).
1. ours: ``bake_maps`` (tangent-space map only, 1 sample/texel) in ray and closest mode at each
   resolution; best of --repeat consecutive runs (as the raw figures are measured), its ``stats['timings']`` phases, texels/s = covered texels / wall
   time of the whole call (scene built beforehand, closest-point workers already started, one
   untimed warm-up bake per mode; the scene build and the workers' start are printed apart).
2. raw: on exactly the rays our ray mode casts (origins p + cage n, directions -n), a bare embreex
   ``scene.run(o, d, query='INTERSECT', output=1)`` (same re-centred float32 geometry, robust as
   ours) on 2 threads over halves; and bare pyembree2 ``unsigned_distance`` on the texel points in
   2 processes over halves (it holds the GIL), timed from a common start.  Ratios ours / raw.
   ``HiPolyScene.cast`` / ``.closest`` on the same queries are printed too (the query wrappers'
   share of the gap).
3. Blender 5.0.1 Cycles (``lopoly/bench/blender_bake.py`` under --bpy-python): same lo-poly with our
   uvs and our corner normals as custom split normals, hi-poly with our corner normals, CPU,
   1 sample, tangent space, selected to active, cage extrusion = our cage, max ray distance =
   2 x cage (our ray length), margin = our padding; only ``bpy.ops.object.bake`` is timed.
   Blender / ours against bake_maps alone and against HiPolyScene build + bake_maps; Blender's
   bake call carries its scene sync and BVH build, timed apart as a 16^2 bake call (next to no
   rays), so a third ratio takes that off Blender's side as bake_maps has none. The bake stage
   as a build runs it (``bake.maps.bake_asset_maps`` on the hi-poly as loaded: spatial ordering, hi
   corner normals, HiPolyScene build, bake_maps; tangent map only, as Blender's) alternates with
   Blender's bake call too, and Blender / stage is the goal's ratio counting both sides' scenes.
4. accuracy: a sphere with an analytic relief r(u) = 1 + A sin(K u_x) sin(K u_y) sin(K u_z)
   (u the unit direction: smooth everywhere, unlike a sin(k theta) sin(k phi) field, whose normal
   is discontinuous at the poles), icosphere level 7 (328k triangles) carrying its exact vertex
   normals; lo-poly from our pipeline.  Every texel centre inside a chart is decoded with OUR
   MikkTSpace frames (what an engine does with our USD) and compared with the analytic normal at
   the hi point that baker's query corresponds to: for a ray baker the analytic surface point on
   its own ray (Newton on the implicit surface from the Embree hit; Blender's rays start along its
   own vertex normals), for closest mode the closest surface point.  Blender's map convention is
   checked (decoding with +Y and with -Y).
5. memory: peak RSS (``resource.getrusage``) of a child process that computes the hi-poly normals,
   builds the HiPolyScene and bakes 2048^2 (pipeline default maps: tangent + object space) from a
   ~1M-triangle hi-poly (the armadillo decimated to 16,250 triangles then Loop-subdivided 3 times:
   1,040,000), in ray and in closest mode; the closest-point workers' peak is reported apart.

Every process of the benchmark (ours, the bare Embree ones, the memory child) runs with the
pipeline's worker malloc settings (pipeline/compute/allocator.py), as the asset workers do.

The machine is shared and noisy: every timed figure is the best of --repeat *clean* runs, a run
being clean when other processes used less than --max-foreign cores meanwhile (machine busy ticks
from /proc/stat minus this process tree's; up to 3 x --repeat attempts, each started when no other
process is runnable or after --quiet-wait s); figures with no clean run are flagged CONTENDED.
Results: printed table and benchmarks/results/bench_bake.md.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lopoly.bench import HERE, RESULTS, ROOT

SELF = "lopoly.bench.bench_bake"  # the module its worker processes run (python -m, from ROOT)
DEFAULT_MESH = Path("/work/shared/meshes/armadillo.off")
DEFAULT_BPY_PYTHON = os.environ.get("LOPOLY_BPY_PYTHON", "/tmp/bpyvenv/bin/python")
REPORT = RESULTS / "bench_bake.md"
BLENDER_SIDE = HERE / "blender_bake.py"
# Blender's normal_compress writes n * 0.5 + 0.5 + 1e-5 (bake.cc: "we choose 128 for neutral").
BLENDER_BIAS = 1e-5
# Analytic relief of the accuracy sphere (see the module docstring): 0.02 x 12 gives slopes up to
# ~14 deg at a wavelength of 0.52 (55 hi-poly edges, ~5 lo-poly edges).
RELIEF_AMP, RELIEF_FREQ, SPHERE_LEVEL = 0.02, 12.0, 7
GOAL_RAY_FRACTION = 0.5
GOAL_CLOSEST_FRACTION = 0.5
GOAL_BLENDER_SPEEDUP = 5.0
# Blender's bake call also syncs the scene and builds its BVH: a bake this small casts next to no
# rays, so its time is that per-call cost, which the third Blender ratio takes off.
BLENDER_PROBE_RES = 16
GOAL_RSS_GB = 3.0


# ====================================================================== helpers
def now() -> float:
    return time.perf_counter()


CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _machine_busy_ticks() -> int:
    """CPU ticks the whole machine spent busy (user, nice, system, irq, softirq, steal)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:9]]
    return v[0] + v[1] + v[2] + v[5] + v[6] + v[7]


def _proc_ticks(pid) -> int:
    """utime + stime (+ reaped children's) of one process, all threads."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0
    return sum(int(x) for x in fields[11:15])


def _tree_ticks(pid="self") -> int:
    return _proc_ticks(pid) + sum(_tree_ticks(c) for c in _children(pid))


class Timer:
    """Best-of-N wall times on a shared machine.

    Each run is bracketed by the machine's busy CPU ticks and those of this process tree;
    the difference is what other processes (or the hypervisor: steal) used meanwhile, in
    cores.  A run is clean when that stays below ``max_foreign`` cores (plus two ticks of
    /proc resolution); up to 3 x repeat runs are made to collect ``repeat`` clean ones, and
    the best clean run is reported (the best of all, flagged, if none was clean).  Before
    each run it waits (up to ``max_wait`` s) until no other process is runnable.
    """

    def __init__(self, repeat: int, max_wait: float, max_foreign: float = 0.1):
        self.repeat = max(1, repeat)
        self.max_wait = max_wait
        self.max_foreign = max_foreign
        self.figures = 0
        self.contended = []  # figures whose best run was not clean

    def _wait(self):
        if self.max_wait <= 0 or not os.path.exists("/proc/loadavg"):
            return
        t0, calm = now(), 0
        while now() - t0 < self.max_wait and calm < 3:
            with open("/proc/loadavg") as f:
                calm = calm + 1 if int(f.read().split()[3].split("/")[0]) <= 1 else 0
            time.sleep(0.1)

    def clean(self, wall: float, foreign_cores: float) -> bool:
        return foreign_cores * wall * CLK_TCK <= self.max_foreign * wall * CLK_TCK + 2

    def run_once(self, fn):
        """(wall seconds, result, cores other processes used meanwhile, clean)."""
        self._wait()
        m0, o0 = _machine_busy_ticks(), _tree_ticks()
        t = now()
        out = fn()
        wall = now() - t
        m1, o1 = _machine_busy_ticks(), _tree_ticks()
        foreign = max(0, (m1 - m0) - (o1 - o0)) / CLK_TCK / max(wall, 1e-9)
        return wall, out, foreign, self.clean(wall, foreign)

    def pick(self, runs, name: str):
        """Best clean run of [(wall, result, foreign, clean)] -> (best, median, result, note)."""
        pool = [r for r in runs if r[3]] or runs
        best = min(pool, key=lambda r: r[0])
        self.figures += 1
        note = f"{sum(r[3] for r in runs)}/{len(runs)} clean"
        if not best[3]:
            self.contended.append(name)
            note += f", CONTENDED: {best[2]:.2f} cores busy elsewhere"
        return best[0], float(np.median([r[0] for r in pool])), best[1], note

    def measure(self, fn, name: str = ""):
        """(best seconds, median seconds, result of the best run, 'note')."""
        runs = []
        for _ in range(3 * self.repeat):
            runs.append(self.run_once(fn))
            if sum(r[3] for r in runs) >= self.repeat:
                break
        return self.pick(runs, name)


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", unit(a), unit(b)), -1.0, 1.0)))


def stats_deg(a: np.ndarray) -> dict:
    return {"mean": float(a.mean()), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


# ====================================================================== inputs
@dataclass
class Case:
    """One hi-poly / lo-poly pair and the lo-poly's layouts per map resolution."""

    name: str
    hi: object  # pipeline.mesh.Mesh
    hi_normals: np.ndarray  # (M,3,3)
    lo: object
    lo_normals: np.ndarray  # (m,3,3)
    layouts: dict  # res -> (corner_uvs (m,3,2), corner_tangents (m,3,4))
    cage: float
    extra: dict = field(default_factory=dict)

    def surface(self, res):
        from pipeline.bake.maps import LoPolySurface

        uv, tan = self.layouts[res]
        return LoPolySurface(self.lo.positions[self.lo.faces], self.lo_normals, uv, tan)


def loop_subdivide(mesh, iterations: int):
    import pymeshlab

    from pipeline.mesh.hygiene import clean_mesh

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(mesh.positions), face_matrix=mesh.faces.astype(np.int32)))
    ms.meshing_surface_subdivision_loop(iterations=iterations, threshold=pymeshlab.PercentageValue(0.0))
    m = ms.current_mesh()
    out, _ = clean_mesh(np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64))
    return out


def lo_layouts(lo, lo_cn, resolutions, padding):
    from pipeline.surface.tangents import mikktspace_tangents
    from pipeline.surface.uv import UVOptions, unwrap

    out = {}
    for res in resolutions:
        layout = unwrap(lo.positions, lo.faces, lo_cn.normals, UVOptions(res, padding), lo_cn.face_region)
        out[res] = (layout.corner_uvs, mikktspace_tangents(lo.positions[lo.faces], lo_cn.normals, layout.corner_uvs))
    return out


def prepare_armadillo(args, log):
    """Cases of the hi-poly as bake.maps.bake_asset_maps bakes it (mesh.ordering.spatially_ordered)."""
    from pipeline.config import AssetSettings
    from pipeline.mesh.load import load_mesh
    from pipeline.mesh.ordering import spatially_ordered
    from pipeline.simplify.decimate import DecimateOptions, simplify
    from pipeline.surface.normals import NormalsOptions, corner_normals

    s = AssetSettings()
    t = now()
    hi, _ = load_mesh(args.mesh)
    lo = simplify(hi, DecimateOptions(target_triangles=args.target)).mesh
    lo_cn = corner_normals(lo, NormalsOptions(s.crease_angle))
    layouts = lo_layouts(lo, lo_cn, args.resolutions, s.uv_padding)
    hi_bake = spatially_ordered(hi)
    cases = [Case(f"{hi.n_triangles // 1000}k", hi_bake, corner_normals(hi_bake, NormalsOptions(s.crease_angle)).normals,
                  lo, lo_cn.normals, layouts, s.cage_distance * hi.bbox_diagonal(), {"raw_hi": hi})]
    log(f"armadillo {hi.n_triangles} -> lo {lo.n_triangles} triangles ({lo_cn.hard_edges.shape[0]} hard edges), "
        f"layouts {list(layouts)}: {now() - t:.1f} s")
    if not args.skip_big:
        t = now()
        big_raw = loop_subdivide(hi, 2)
        big = spatially_ordered(big_raw)
        cases.append(Case(f"{big.n_triangles // 1000}k", big, corner_normals(big, NormalsOptions(s.crease_angle)).normals,
                          lo, lo_cn.normals, layouts, s.cage_distance * big.bbox_diagonal(), {"raw_hi": big_raw}))
        log(f"Loop x2: {big.n_triangles} triangles: {now() - t:.1f} s")
    return cases, s


# ====================================================================== 1. ours
def bake_options(res, mode, cage, padding, maps=("normal_tangent",)):
    from pipeline.bake.maps import BakeOptions

    return BakeOptions(resolution=res, samples_per_texel=1, mode=mode, cage_distance=cage, padding=padding, maps=maps)


def bake_queries(surface, res, cage):
    """The texel points, lo normals and rays our ray mode uses (texels.rasterize_uv + interpolate)."""
    from pipeline.bake.maps import normalize_rows
    from pipeline.bake.texels import interpolate, rasterize_uv

    samples = rasterize_uv(surface.corner_uvs, res, 1, conservative=True)
    p = interpolate(surface.corner_positions, samples)
    n, _ = normalize_rows(interpolate(surface.corner_normals, samples))
    return p, n, p + n * cage, -n


# ====================================================================== 2. raw
def embree_frame(scene, x: np.ndarray) -> np.ndarray:
    """Object-space points in the frame HiPolyScene hands to Embree (re-centred, and scaled if it scales)."""
    return (x - scene.origin) * getattr(scene, "scale", 1.0)


def raw_rays(hi, scene, origins, dirs, timer, threads, name=""):
    """Bare embreex on the same float32 geometry as HiPolyScene (same frame, robust as ours)."""
    import embreex.mesh_construction as emc
    import embreex.rtcore_scene as ers

    bare = ers.EmbreeScene(robust=True)
    emc.TriangleMesh(bare, embree_frame(scene, hi.positions).astype(np.float32), hi.faces.astype(np.int32))
    o32 = np.ascontiguousarray(embree_frame(scene, origins), dtype=np.float32)
    d32 = np.ascontiguousarray(dirs, dtype=np.float32)
    bare.run(o32[:1], d32[:1], query="INTERSECT", output=1)  # commit: BVH build, not timed
    cuts = np.linspace(0, o32.shape[0], threads + 1).astype(int)

    def run():
        with ThreadPoolExecutor(threads) as ex:
            return list(ex.map(lambda ab: bare.run(o32[ab[0]:ab[1]], d32[ab[0]:ab[1]], query="INTERSECT", output=1)["primID"],
                               zip(cuts[:-1], cuts[1:])))

    best, med, prim, note = timer.measure(run, name)
    return best, med, float((np.concatenate(prim) >= 0).mean()), note


_RAW_READY = "RAW-CLOSEST"


def raw_closest_worker(mesh_path: str) -> None:
    """Child: bare pyembree2 on its slice of the points, timed around the one call."""
    import pyembree2

    d = np.load(mesh_path)
    mesh = pyembree2.triangle_mesh(np.ascontiguousarray(d["pos32"]), np.ascontiguousarray(d["faces"]))
    print(_RAW_READY, "ready", flush=True)
    pts = None
    for line in sys.stdin:
        cmd = line.split()
        if cmd[0] == "load":
            pts = np.ascontiguousarray(np.load(cmd[1], mmap_mode="r")[int(cmd[2]):int(cmd[3])])
            print(_RAW_READY, "loaded", flush=True)
        elif cmd[0] == "go":
            t = now()
            pyembree2.unsigned_distance([mesh], pts)
            print(_RAW_READY, "done", now() - t, flush=True)
        else:
            break


class RawClosest:
    """Two (or n) bare pyembree2 processes, mesh loaded once; points handed over before the clock starts."""

    def __init__(self, hi, scene, processes: int, tmp: Path):
        self.tmp = tmp
        self.scene = scene
        mesh_path = tmp / "raw_mesh.npz"
        np.savez(mesh_path, pos32=embree_frame(scene, hi.positions).astype(np.float32), faces=hi.faces.astype(np.uint32))
        self.procs = [subprocess.Popen([sys.executable, "-m", SELF, "--raw-closest-worker", str(mesh_path)],
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1, cwd=ROOT)
                      for _ in range(processes)]
        for p in self.procs:
            self._reply(p)

    @staticmethod
    def _reply(p):
        while True:
            line = p.stdout.readline()
            if not line:
                raise RuntimeError("raw closest-point worker died")
            if line.startswith(_RAW_READY):
                return line.split()[1:]

    def load(self, points: np.ndarray) -> None:
        """Hand each worker its share (in Embree's frame); not timed."""
        path = self.tmp / "raw_points.npy"
        np.save(path, np.ascontiguousarray(embree_frame(self.scene, points), dtype=np.float64))
        cuts = np.linspace(0, points.shape[0], len(self.procs) + 1).astype(int)
        for p, a, b in zip(self.procs, cuts[:-1], cuts[1:]):
            p.stdin.write(f"load {path} {a} {b}\n")
            p.stdin.flush()
        for p in self.procs:
            self._reply(p)
        path.unlink()

    def go(self) -> float:
        """One query round on every worker at once; returns the slowest worker's own time."""
        for p in self.procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        return max(float(self._reply(p)[1]) for p in self.procs)

    def close(self):
        for p in self.procs:
            try:
                p.stdin.write("quit\n")
                p.stdin.close()
            except OSError:
                pass
            p.wait(timeout=30)


# ====================================================================== 3. Blender
def blender_inputs(case, resolutions, padding, repeat, path: Path) -> None:
    arrays = dict(
        hi_verts=case.hi.positions.astype(np.float32),
        hi_faces=case.hi.faces.astype(np.int32),
        hi_corner_normals=case.hi_normals.reshape(-1, 3).astype(np.float32),
        lo_verts=case.lo.positions.astype(np.float32),
        lo_faces=case.lo.faces.astype(np.int32),
        lo_corner_normals=case.lo_normals.reshape(-1, 3).astype(np.float32),
        resolutions=np.asarray(resolutions),
        cage=case.cage,
        max_ray=2.0 * case.cage,
        margin=padding,
        repeat=repeat,
        threads=0,
    )
    for j, res in enumerate(resolutions):
        # a resolution without its own layout (the fixed-cost probe) takes the finest one's
        uv = case.layouts[res][0] if res in case.layouts else case.layouts[max(case.layouts)][0]
        arrays[f"lo_uvs_{j}"] = uv.reshape(-1, 2).astype(np.float32)
    np.savez(path, **arrays)


def run_blender(case, resolutions, padding, repeat, bpy_python, tmp: Path, log):
    """Batch mode: every job baked ``repeat`` times in one Blender process."""
    inp, outp = tmp / f"blender_in_{case.name}.npz", tmp / f"blender_out_{case.name}.npz"
    blender_inputs(case, resolutions, padding, repeat, inp)
    t = now()
    proc = subprocess.run([bpy_python, str(BLENDER_SIDE), str(inp), str(outp)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"Blender side failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    d = dict(np.load(outp))
    log(f"Blender {d['version']} ({int(d['threads'])} threads) on {case.name}: "
        + ", ".join(f"{r}^2 {np.round(d[f'seconds_{j}'], 2).tolist()} s" for j, r in enumerate(resolutions))
        + f" (process {now() - t:.1f} s)")
    inp.unlink()
    outp.unlink()
    return d


class BlenderServer:
    """A Blender process holding the scene, baking job j on request (blender_bake.py --serve)."""

    def __init__(self, case, resolutions, padding, bpy_python, tmp: Path):
        self.inp, self.outp = tmp / f"blender_in_{case.name}.npz", tmp / f"blender_out_{case.name}.npz"
        self.err = tmp / f"blender_err_{case.name}.txt"
        blender_inputs(case, resolutions, padding, 0, self.inp)
        self._errf = open(self.err, "w")
        self.proc = subprocess.Popen([bpy_python, str(BLENDER_SIDE), str(self.inp), str(self.outp), "--serve"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._errf, text=True, bufsize=1)
        self._reply()

    def _reply(self) -> list[str]:
        while True:
            line = self.proc.stdout.readline()
            if not line:
                self._errf.flush()
                raise RuntimeError(f"Blender side exited ({self.proc.poll()}):\n{self.err.read_text()[-4000:]}")
            if line.startswith("BLENDER "):
                return line.split()[1:]

    def bake(self, j: int) -> tuple[float, float]:
        """(seconds of bpy.ops.object.bake, cores other processes used meanwhile)."""
        self.proc.stdin.write(f"bake {j}\n")
        self.proc.stdin.flush()
        reply = self._reply()
        return float(reply[1]), float(reply[2])

    def close(self) -> dict:
        self.proc.stdin.write("quit\n")
        self.proc.stdin.close()
        code = self.proc.wait(timeout=300)
        self._errf.close()
        if code != 0:
            raise RuntimeError(f"Blender side failed ({code}):\n{self.err.read_text()[-4000:]}")
        d = dict(np.load(self.outp))
        for f in (self.inp, self.outp, self.err):
            f.unlink()
        return d


def decode_maps(surface, res, images: dict) -> tuple[dict, object]:
    """Decode tangent maps (encoded [0,1], row 0 top) with our frames at texel centres inside charts."""
    from pipeline.bake.maps import decode_tangent_space, tangent_basis
    from pipeline.bake.texels import interpolate, rasterize_uv

    s = rasterize_uv(surface.corner_uvs, res, 1, conservative=False)
    r, c = s.pixel[:, 0], s.pixel[:, 1]
    T = interpolate(surface.corner_tangents[..., :3], s)
    N = interpolate(surface.corner_normals, s)
    sign = np.where(interpolate(surface.corner_tangents[..., 3], s) >= 0, 1.0, -1.0)
    basis = tangent_basis(T, N, sign)
    return {name: decode_tangent_space(t[r, c], *basis) for name, t in images.items()}, s


def blender_tangent(img: np.ndarray, flip_y: bool = False) -> np.ndarray:
    t = (img.astype(np.float64) - 0.5 - BLENDER_BIAS) * 2.0
    if flip_y:
        t[..., 1] *= -1.0
    return t


# ====================================================================== 4. accuracy
def relief(u):
    k = RELIEF_FREQ
    return RELIEF_AMP * np.sin(k * u[:, 0]) * np.sin(k * u[:, 1]) * np.sin(k * u[:, 2])


def relief_grad(u):
    k = RELIEF_FREQ
    s, c = np.sin(k * u), np.cos(k * u)
    return RELIEF_AMP * k * np.stack([c[:, 0] * s[:, 1] * s[:, 2], s[:, 0] * c[:, 1] * s[:, 2], s[:, 0] * s[:, 1] * c[:, 2]], 1)


def implicit(x):
    """F(x) = |x| - 1 - A f(x/|x|) (< 0 inside) and its gradient (unnormalised outward normal)."""
    rho = np.linalg.norm(x, axis=1)
    u = x / rho[:, None]
    g = relief_grad(u)
    g_t = g - u * np.einsum("ij,ij->i", u, g)[:, None]  # tangential part of grad f at u
    return rho - 1.0 - relief(u), u - g_t / rho[:, None]


def bump_sphere():
    import trimesh

    from pipeline.mesh import Mesh

    s = trimesh.creation.icosphere(subdivisions=SPHERE_LEVEL)
    u = unit(np.asarray(s.vertices, dtype=np.float64))
    pos = u * (1.0 + relief(u))[:, None]
    _, grad = implicit(pos)
    return Mesh(pos, np.asarray(s.faces, dtype=np.int64)), unit(grad)


def ray_truth(scene, origins, dirs, tmax):
    """Analytic surface point on each ray: Newton on F(o + t d) from the Embree hit on the mesh."""
    hits = scene.cast(origins, dirs, tmax)
    t = np.where(hits.hit, hits.t, 0.0)
    for _ in range(6):
        x = origins + t[:, None] * dirs
        f, g = implicit(x)
        t = t - f / np.einsum("ij,ij->i", g, dirs)
    x = origins + t[:, None] * dirs
    f, g = implicit(x)
    return unit(g), hits.hit & (np.abs(f) < 1e-10)


def closest_truth(scene, points):
    """Analytic normal at the closest mesh point, moved radially onto the analytic surface (<= 1e-5 away)."""
    q = scene.closest(points).point
    u = unit(q)
    _, g = implicit(u * (1.0 + relief(u))[:, None])
    return unit(g)


def accuracy(args, settings, log, tmp):
    from pipeline.bake.maps import bake_maps
    from pipeline.bake.texels import interpolate
    from pipeline.compute.queries import HiPolyScene
    from pipeline.simplify.decimate import DecimateOptions, simplify
    from pipeline.surface.normals import NormalsOptions, corner_normals

    t = now()
    hi, hi_n = bump_sphere()
    lo = simplify(hi, DecimateOptions(target_triangles=args.target)).mesh
    lo_cn = corner_normals(lo, NormalsOptions(settings.crease_angle))
    layouts = lo_layouts(lo, lo_cn, args.resolutions, settings.uv_padding)
    case = Case("sphere", hi, hi_n[hi.faces], lo, lo_cn.normals, layouts, settings.cage_distance * hi.bbox_diagonal())
    log(f"relief sphere {hi.n_triangles} -> lo {lo.n_triangles} triangles: {now() - t:.1f} s")
    blender = None
    if not args.skip_blender:
        blender = run_blender(case, args.resolutions, settings.uv_padding, 1, args.bpy_python, tmp, log)
    out = {"hi_triangles": hi.n_triangles, "lo_triangles": lo.n_triangles, "cage": case.cage, "res": {}}
    with HiPolyScene(hi.positions, hi.faces) as scene:
        for j, res in enumerate(args.resolutions):
            surface = case.surface(res)
            images = {}
            for mode in ("ray", "closest"):
                images[mode] = bake_maps(surface, scene, case.hi_normals, bake_options(res, mode, case.cage, settings.uv_padding)).normal_tangent * 2 - 1
            if blender is not None:
                images["blender"] = blender_tangent(blender[f"image_{j}"])
                images["blender_minus_y"] = blender_tangent(blender[f"image_{j}"], flip_y=True)
            decoded, s = decode_maps(surface, res, images)
            p = interpolate(surface.corner_positions, s)
            n_lo = unit(interpolate(surface.corner_normals, s))
            truth_ray, ok_ray = ray_truth(scene, p + case.cage * n_lo, -n_lo, 2 * case.cage)
            truth_closest = closest_truth(scene, p)
            row = {"texels": int(s.count), "truth_misses": int((~ok_ray).sum())}
            row["ours_ray"] = stats_deg(angle_deg(decoded["ray"][ok_ray], truth_ray[ok_ray]))
            row["ours_closest"] = stats_deg(angle_deg(decoded["closest"], truth_closest))
            row["ours_closest_vs_ray_truth"] = stats_deg(angle_deg(decoded["closest"][ok_ray], truth_ray[ok_ray]))
            if blender is not None:
                vn = blender["lo_vert_normals"].astype(np.float64)[lo.faces]
                n_b = unit(interpolate(vn, s))
                truth_b, ok_b = ray_truth(scene, p + case.cage * n_b, -n_b, 2 * case.cage)
                both = ok_b & ok_ray
                row["blender"] = stats_deg(angle_deg(decoded["blender"][both], truth_b[both]))
                row["blender_vs_our_ray_truth"] = stats_deg(angle_deg(decoded["blender"][ok_ray], truth_ray[ok_ray]))
                row["blender_minus_y"] = stats_deg(angle_deg(decoded["blender_minus_y"][both], truth_b[both]))
                row["ours_ray_same_texels"] = stats_deg(angle_deg(decoded["ray"][both], truth_ray[both]))
                row["blender_flat_texels"] = int(np.all(np.abs(images["blender"][s.pixel[:, 0], s.pixel[:, 1]] - [0, 0, 1]) < 1e-4, axis=1).sum())
                row["blender_ray_dir_vs_ours"] = stats_deg(angle_deg(n_b, n_lo))
                cn_b = blender["lo_corner_normals_blender"].astype(np.float64).reshape(-1, 3)
                row["blender_custom_normals_vs_ours"] = stats_deg(angle_deg(cn_b, case.lo_normals.reshape(-1, 3)))
            out["res"][res] = row
            log(f"accuracy {res}^2: " + json.dumps({k: v for k, v in row.items()}, default=lambda x: round(x, 4)))
    return out


# ====================================================================== 5. memory
def _status_kb(pid, key: str) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _is_closest_worker(pid) -> bool:
    """Whether child pid runs the closest-point worker already: between fork and exec a child
    still shows its parent's memory (a sample there had put the bake's 0.84 GB on a worker)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return b"_worker_main" in f.read()
    except OSError:
        return False


def _children(pid="self") -> list[int]:
    out = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return out


def rss_child(npz: str, res: int, mode: str) -> None:
    """Child: what bake_asset_maps does (hi normals, HiPolyScene, bake_maps) and its peak RSS.

    ru_maxrss is only this process's own peak when the process that started it was small:
    Linux carries the parent's resident size over fork + exec into ru_maxrss, hence the
    small spawner process in main().  The closest-point workers are sampled every 20 ms
    (their VmHWM, and the sum of every process's VmRSS), once they run the worker's code.
    """
    import threading

    from pipeline.bake.maps import BakeOptions, LoPolySurface, bake_maps
    from pipeline.compute.queries import HiPolyScene
    from pipeline.mesh import Mesh
    from pipeline.mesh.ordering import spatially_ordered
    from pipeline.surface.normals import NormalsOptions, corner_normals

    d = np.load(npz)
    hi = Mesh(d["hi_pos"], d["hi_faces"])
    surface = LoPolySurface(d["lo_corner_positions"], d["lo_corner_normals"], d["lo_corner_uvs"], d["lo_corner_tangents"])
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    workers: dict[int, int] = {}
    total = [0]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            kids = [pid for pid in _children() if _is_closest_worker(pid)]
            for pid in kids:
                workers[pid] = max(workers.get(pid, 0), _status_kb(pid, "VmHWM"))
            total[0] = max(total[0], _status_kb("self", "VmRSS") + sum(_status_kb(pid, "VmRSS") for pid in kids))
            stop.wait(0.02)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t = now()
    hi = spatially_ordered(hi)
    hi_n = corner_normals(hi, NormalsOptions(float(d["crease"]))).normals
    opts = BakeOptions(resolution=res, samples_per_texel=1, mode=mode, cage_distance=float(d["cage"]), padding=int(d["padding"]))
    with HiPolyScene(hi.positions, hi.faces) as scene:
        baked = bake_maps(surface, scene, hi_n, opts)
    seconds = now() - t
    stop.set()
    sampler.join()
    print(json.dumps({
        "base_mb": base / 1024, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "vmhwm_mb": _status_kb("self", "VmHWM") / 1024, "workers_mb": [v / 1024 for v in workers.values()],
        "sum_sampled_mb": total[0] / 1024, "seconds": seconds, "texels": baked.stats["texels"],
        "maps": list(opts.maps), "hi_triangles": hi.n_triangles,
    }))


SPAWNER = """
import json, subprocess, sys
for line in sys.stdin:
    p = subprocess.run(json.loads(line), capture_output=True, text=True)
    print(json.dumps([p.returncode, p.stdout, p.stderr[-4000:]]), flush=True)
"""


class Spawner:
    """A small process that starts the memory children, so that their ru_maxrss starts small."""

    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", SPAWNER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, bufsize=1, cwd=ROOT)

    def run(self, cmd: list[str]):
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


def memory(case_lo, settings, big: bool, tmp: Path, log, spawner):
    from pipeline.simplify.decimate import DecimateOptions, simplify

    if big:
        source = simplify(case_lo.hi, DecimateOptions(target_triangles=16_250)).mesh
        hi = loop_subdivide(source, 3)
    else:
        hi = case_lo.hi
    res = 2048 if 2048 in case_lo.layouts else max(case_lo.layouts)
    surface = case_lo.surface(res)
    npz = tmp / "rss_in.npz"
    np.savez(npz, hi_pos=hi.positions, hi_faces=hi.faces, lo_corner_positions=surface.corner_positions,
             lo_corner_normals=surface.corner_normals, lo_corner_uvs=surface.corner_uvs, lo_corner_tangents=surface.corner_tangents,
             crease=settings.crease_angle, cage=settings.cage_distance * hi.bbox_diagonal(), padding=settings.uv_padding)
    out = {"hi_triangles": hi.n_triangles, "res": res}
    for mode in ("ray", "closest"):
        code, stdout, stderr = spawner.run([sys.executable, "-m", SELF, "--rss-child", str(npz), str(res), mode])
        if code != 0:
            raise RuntimeError(f"RSS child failed: {stderr}")
        out[mode] = json.loads(stdout.strip().splitlines()[-1])
        log(f"memory {mode} {hi.n_triangles} tris {res}^2: {out[mode]}")
    npz.unlink()
    return out


# ====================================================================== report
class Table:
    def __init__(self):
        self.rows = []

    def add(self, section, figure, inp, value, goal="", status=""):
        self.rows.append((section, figure, inp, value, goal, status))

    def render(self, markdown: bool) -> str:
        head = ("section", "figure", "input", "value", "goal", "met")
        rows = [head] + [tuple(str(x) for x in r) for r in self.rows]
        if markdown:
            out = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
            out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
            return "\n".join(out)
        w = [max(len(r[i]) for r in rows) for i in range(len(head))]
        lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)).rstrip() for r in rows]
        lines.insert(1, "  ".join("-" * x for x in w))
        return "\n".join(lines)


def ok(flag: bool) -> str:
    return "yes" if flag else "NO"


def fmt_rate(r: float) -> str:
    return f"{r / 1e6:.2f} M/s"


def fmt_phases(t: dict) -> str:
    return " / ".join(f"{t[k]:.2f}" for k in ("rasterize", "queries", "shade", "images"))


# ====================================================================== main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", type=Path, default=DEFAULT_MESH)
    ap.add_argument("--target", type=int, default=3000, help="lo-poly triangles (our decimation)")
    ap.add_argument("--resolutions", type=lambda s: [int(x) for x in s.split(",")], default=[1024, 2048])
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per figure (best is reported)")
    ap.add_argument("--quiet-wait", type=float, default=5.0, help="max seconds to wait for an idle machine before each run")
    ap.add_argument("--max-foreign", type=float, default=0.1,
                    help="a run is clean when other processes used less than this many cores meanwhile")
    ap.add_argument("--bpy-python", default=DEFAULT_BPY_PYTHON)
    ap.add_argument("--skip-blender", action="store_true")
    ap.add_argument("--skip-big", action="store_true", help="no 832k case; memory measured on the 52k mesh instead of ~1M")
    ap.add_argument("--skip-accuracy", action="store_true")
    ap.add_argument("--skip-rss", action="store_true")
    ap.add_argument("--profile", action="store_true", help="pyinstrument profile of one 2048^2 bake per mode (52k)")
    ap.add_argument("--out", type=Path, default=REPORT)
    ap.add_argument("--raw-closest-worker", help=argparse.SUPPRESS)
    ap.add_argument("--rss-child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    from pipeline.compute.allocator import keep_freed_memory

    keep_freed_memory()  # every process here, ours and the bare Embree ones, as the asset workers run
    if args.raw_closest_worker:
        raw_closest_worker(args.raw_closest_worker)
        return 0
    if args.rss_child:
        rss_child(args.rss_child[0], int(args.rss_child[1]), args.rss_child[2])
        return 0
    if not args.skip_blender and not Path(args.bpy_python).exists():
        raise SystemExit(f"no bpy python at {args.bpy_python}: python3 -m venv /tmp/bpyvenv && "
                         "/tmp/bpyvenv/bin/pip install bpy==5.0.1, or pass --skip-blender")

    spawner = Spawner()  # before this process grows (see rss_child)
    import dataclasses

    from pipeline.bake.maps import bake_maps
    from pipeline.bake.maps import bake_asset_maps
    from pipeline.compute.queries import HiPolyScene, default_workers

    t_start = now()
    load_before = os.getloadavg()
    timer = Timer(args.repeat, args.quiet_wait, args.max_foreign)
    log_lines = []

    def log(msg):
        log_lines.append(msg)
        print(f"[{now() - t_start:6.1f} s] {msg}", flush=True)

    cores = default_workers()
    log(f"{cores} cores, load {' '.join(f'{x:.2f}' for x in load_before)}; repeat {args.repeat}")
    cases, settings = prepare_armadillo(args, log)
    padding = settings.uv_padding
    table = Table()
    results = {"cases": {}}
    tmp = Path(tempfile.mkdtemp(prefix="bench_bake-", dir="/dev/shm" if os.access("/dev/shm", os.W_OK) else None))
    try:
        for case in cases:
            t = now()
            scene = HiPolyScene(case.hi.positions, case.hi.faces)
            t_scene = now() - t
            t = now()
            scene.closest(case.lo.positions[case.lo.faces].reshape(-1, 3).repeat(12, axis=0)[:120_000])  # starts the workers
            t_pool = now() - t
            raw_cl = RawClosest(case.hi, scene, cores, tmp)
            t = now()
            for mode in ("ray", "closest"):  # warm-up (imports, first-call costs): not timed
                bake_maps(case.surface(min(args.resolutions)), scene, case.hi_normals,
                          bake_options(min(args.resolutions), mode, case.cage, padding))
            blender = None
            if not args.skip_blender:
                t_bl0 = now()
                blender = BlenderServer(case, list(args.resolutions) + [BLENDER_PROBE_RES], padding, args.bpy_python, tmp)
                for j in range(len(args.resolutions) + 1):
                    blender.bake(j)  # warm-up, as ours
                probe = [blender.bake(len(args.resolutions))[0] for _ in range(args.repeat)]
                log(f"{case.name}: Blender scene + warm-up bakes {now() - t_bl0:.1f} s; "
                    f"{BLENDER_PROBE_RES}^2 bake calls {np.round(probe, 3).tolist()} s")
            log(f"{case.name}: scene {t_scene:.2f} s, closest workers {t_pool:.2f} s, warm-up bakes {now() - t:.1f} s")

            def build_again():
                with HiPolyScene(case.hi.positions, case.hi.faces):
                    pass

            # a second scene, in a process that has built one before (numba started, kernels loaded):
            # the scene's own cost, without the process's one-off start-up
            t_scene_warm, _, _, note_scene = timer.measure(build_again, f"scene build {case.name}")
            crow = results["cases"][case.name] = {"scene_build_s": t_scene, "scene_build_warm_s": t_scene_warm,
                                                  "pool_start_s": t_pool, "cage": case.cage, "res": {}}
            label_case = f"{case.name}->{case.lo.n_triangles // 1000}k"
            table.add("setup", "HiPolyScene build, first in the process (with numba's start-up)", label_case, f"{t_scene:.3f} s")
            table.add("setup", "HiPolyScene build again (embreex BVH + pyembree2 mesh)", label_case,
                      f"{t_scene_warm:.3f} s ({note_scene})")
            table.add("setup", "closest-point workers start (first large call)", label_case, f"{t_pool:.2f} s")
            if blender is not None:
                crow["blender_probe_s"] = probe
                table.add("setup", f"Blender bake call at {BLENDER_PROBE_RES}^2 (its scene sync + BVH build)", label_case,
                          f"{min(probe):.3f} s (median {np.median(probe):.3f} of {len(probe)})")
            for j, res in enumerate(args.resolutions):
                surface = case.surface(res)
                label = f"{label_case} {res}^2"
                r = crow["res"][res] = {}
                for mode in ("ray", "closest"):
                    opts = bake_options(res, mode, case.cage, padding)
                    ours_fn = lambda: bake_maps(surface, scene, case.hi_normals, opts)  # noqa: E731
                    if mode == "ray" and blender is not None:
                        # Ours, Blender's bake and our whole bake stage alternate, so that all see the
                        # same machine. The stage is what a build runs (bake.maps.bake_asset_maps): the
                        # loaded hi-poly put in spatial order, its corner normals, the HiPolyScene
                        # built, bake_maps, the scene closed; same map, resolution, samples and cage.
                        stage_settings = dataclasses.replace(settings, map_resolution=res, maps=("normal_tangent",),
                                                             samples_per_texel=1, bake_mode="ray")
                        stage_fn = lambda: bake_asset_maps(case.extra["raw_hi"], surface, stage_settings)  # noqa: E731
                        stage_fn()  # warm-up (its kernels' first calls)
                        ours_runs, bl_runs, stage_runs = [], [], []
                        for _ in range(3 * args.repeat):
                            ours_runs.append(timer.run_once(ours_fn))
                            timer._wait()
                            sec, foreign = blender.bake(j)
                            bl_runs.append((sec, None, foreign, timer.clean(sec, foreign)))
                            stage_runs.append(timer.run_once(stage_fn))
                            if sum(o[3] and b_[3] and g[3] for o, b_, g in zip(ours_runs, bl_runs, stage_runs)) >= args.repeat:
                                break
                        # Section 1 (and the ratio to raw rays, whose bare runs follow one another) takes
                        # its own consecutive runs, as the raw figures do; each alternated run of ours
                        # starts right after a Blender bake (52k 1024^2, one run: 0.19-0.28 s against
                        # 0.12-0.14 s for consecutive runs), which only the Blender ratio's pairs carry.
                        best, med, baked, note = timer.measure(ours_fn, f"ours ray {label}")
                        pairs = [(o[0], b_[0]) for o, b_ in zip(ours_runs, bl_runs) if o[3] and b_[3]] or \
                                [(o[0], b_[0]) for o, b_ in zip(ours_runs, bl_runs)]
                        t_bl, t_bl_med, _, bl_note = timer.pick(bl_runs, f"Blender {label}")
                        stage_pairs = [(g[0], b_[0]) for g, b_ in zip(stage_runs, bl_runs) if g[3] and b_[3]] or \
                                      [(g[0], b_[0]) for g, b_ in zip(stage_runs, bl_runs)]
                        t_stage, t_stage_med, stage_baked, stage_note = timer.pick(stage_runs, f"bake stage {label}")
                        r["stage"] = {"s": t_stage, "median_s": t_stage_med, "runs": stage_note, "pairs": stage_pairs,
                                      "all_s": [g[0] for g in stage_runs], "timings": stage_baked.stats["timings"]}
                        r["blender"] = {"s": t_bl, "median_s": t_bl_med, "runs": bl_note, "pairs": pairs,
                                        "all_s": [b_[0] for b_ in bl_runs], "foreign_cores": [b_[2] for b_ in bl_runs]}
                    else:
                        best, med, baked, note = timer.measure(ours_fn, f"ours {mode} {label}")
                    st = baked.stats
                    r[mode] = {"s": best, "median_s": med, "runs": note, "timings": st["timings"], "texels": st["texels"],
                               "samples": st["samples"], "misses": st["ray_misses"], "rate": st["texels"] / best}
                    if mode == "ray":
                        r["ray_map"] = baked.normal_tangent
                    table.add("1 ours", f"bake_maps {mode}: wall (raster / queries / shade / images)", label,
                              f"{best:.2f} s ({fmt_phases(st['timings'])}); median {med:.2f} s; {note}")
                    table.add("1 ours", f"bake_maps {mode}: texels/s end to end", label,
                              f"{fmt_rate(r[mode]['rate'])} ({st['texels']} texels, {st['ray_misses']} ray misses)")
                p, n, origins, dirs = bake_queries(surface, res, case.cage)
                t_raw, t_raw_med, hit, note_raw = raw_rays(case.hi, scene, origins, dirs, timer, cores, f"raw rays {label}")
                k = origins.shape[0]
                t_cast, _, _, note_cast = timer.measure(lambda: scene.cast(origins, dirs, 2 * case.cage), f"cast {label}")
                raw_cl.load(p)
                t_rawc, t_rawc_med, t_single, note_rawc = timer.measure(raw_cl.go, f"raw closest {label}")
                t_close, _, _, note_close = timer.measure(lambda: scene.closest(p), f"closest {label}")
                r["raw"] = {"queries": k, "rays_s": t_raw, "rays_rate": k / t_raw, "ray_hit": hit, "cast_s": t_cast,
                            "runs": {"rays": note_raw, "cast": note_cast, "closest": note_rawc, "ours_closest": note_close},
                            "closest_s": t_rawc, "closest_rate": k / t_rawc, "closest_1proc_rate": (k / cores) / t_single,
                            "ours_closest_s": t_close}
                table.add("2 raw", f"bare embreex run() rays/s, {cores} threads on halves", label,
                          f"{fmt_rate(k / t_raw)} ({k} rays, {100 * hit:.2f} % hit; median {t_raw_med:.3f} s; {note_raw})")
                table.add("2 raw", "  HiPolyScene.cast on the same rays", label,
                          f"{fmt_rate(k / t_cast)} ({t_raw / t_cast:.2f} of bare; {note_cast})")
                table.add("2 raw", f"bare pyembree2 closest points/s, {cores} processes on halves", label,
                          f"{fmt_rate(k / t_rawc)} (one process alone {fmt_rate((k / cores) / t_single)}; {note_rawc})")
                table.add("2 raw", "  HiPolyScene.closest on the same points", label,
                          f"{fmt_rate(k / t_close)} ({t_rawc / t_close:.2f} of bare; {note_close})")
                fr = r["ray"]["rate"] / (k / t_raw)
                fc = r["closest"]["rate"] / (k / t_rawc)
                r["ray_fraction"], r["closest_fraction"] = fr, fc
                table.add("2 ratio", "ours ray (end to end) / raw rays", label, f"{fr:.2f}", f">= {GOAL_RAY_FRACTION}", ok(fr >= GOAL_RAY_FRACTION))
                table.add("2 ratio", "ours closest (end to end) / raw closest", label, f"{fc:.2f}", f">= {GOAL_CLOSEST_FRACTION}", ok(fc >= GOAL_CLOSEST_FRACTION))
                if blender is not None:
                    rb = r["blender"]
                    pr = np.array(rb["pairs"])
                    sp1 = float(np.median(pr[:, 1] / pr[:, 0]))
                    sp2 = float(np.median(pr[:, 1] / (pr[:, 0] + t_scene_warm)))
                    rb["speedup"], rb["speedup_with_scene"], rb["speedup_best"] = sp1, sp2, rb["s"] / r["ray"]["s"]
                    table.add("3 Blender", "Cycles bake, bpy.ops.object.bake only (alternating with ours ray)", label,
                              f"{rb['s']:.2f} s (median {rb['median_s']:.2f}; {rb['runs']}); ours in those pairs: "
                              f"best {pr[:, 0].min():.2f} s, median {np.median(pr[:, 0]):.2f} s")
                    table.add("3 ratio", f"Blender / ours ray (bake_maps), median of {len(pr)} alternated pairs", label,
                              f"{sp1:.2f} (best / best {rb['speedup_best']:.2f})", f">= {GOAL_BLENDER_SPEEDUP}", ok(sp1 >= GOAL_BLENDER_SPEEDUP))
                    table.add("3 ratio", "Blender / ours ray (HiPolyScene build again + bake_maps)", label, f"{sp2:.2f}",
                              f">= {GOAL_BLENDER_SPEEDUP}", ok(sp2 >= GOAL_BLENDER_SPEEDUP))
                    rs = r["stage"]
                    sg = np.array(rs["pairs"])
                    sp4 = float(np.median(sg[:, 1] / sg[:, 0]))
                    rs["speedup"], rs["speedup_best"] = sp4, rb["s"] / rs["s"]
                    table.add("3 ours", "bake stage as a build runs it (bake.maps.bake_asset_maps: ordering + hi normals + "
                              "scene build + bake_maps), alternating with Blender", label,
                              f"{rs['s']:.3f} s (median {rs['median_s']:.3f}; {rs['runs']}; in the pairs best "
                              f"{sg[:, 0].min():.3f}, median {np.median(sg[:, 0]):.3f})")
                    table.add("3 ratio", f"Blender / ours bake stage, median of {len(sg)} alternated pairs", label,
                              f"{sp4:.2f} (best / best {rs['speedup_best']:.2f})", f">= {GOAL_BLENDER_SPEEDUP}",
                              ok(sp4 >= GOAL_BLENDER_SPEEDUP))
                    sp3 = float(np.median((pr[:, 1] - np.median(probe)) / pr[:, 0]))
                    rb["speedup_without_scene"] = sp3
                    table.add("3 ratio", f"(Blender - its {BLENDER_PROBE_RES}^2 call) / ours ray (bake_maps): neither side's scene",
                              label, f"{sp3:.2f}")
            if args.profile and case is cases[0]:
                profile_bakes(case, scene, max(args.resolutions), padding, log)
            raw_cl.close()
            scene.close()

            if blender is not None:
                bl = blender.close()
                crow["blender_version"] = f"{bl['version']} ({int(bl['threads'])} threads)"
                log(f"{case.name}: Blender {crow['blender_version']} bakes: "
                    + ", ".join(f"{r}^2 {np.round(bl[f'seconds_{j}'], 2).tolist()} s" for j, r in enumerate(args.resolutions)))
                for j, res in enumerate(args.resolutions):
                    label = f"{label_case} {res}^2"
                    r = crow["res"][res]
                    decoded, _ = decode_maps(case.surface(res), res, {"ours": r.pop("ray_map") * 2 - 1,
                                                                     "blender": blender_tangent(bl[f"image_{j}"])})
                    ang = angle_deg(decoded["ours"], decoded["blender"])
                    diff = stats_deg(ang)
                    diff["over_1deg"] = float((ang > 1.0).mean())
                    r["blender"]["vs_ours_deg"] = diff
                    table.add("3 Blender", f"Blender {bl['version']} map vs ours (decoded, texel centres)", label,
                              f"mean {diff['mean']:.3f} deg, p99 {diff['p99']:.3f}, max {diff['max']:.1f}; "
                              f"{100 * diff['over_1deg']:.3f} % of texels > 1 deg")
            for res in args.resolutions:
                crow["res"][res].pop("ray_map", None)

        if not args.skip_accuracy:
            acc = results["accuracy"] = accuracy(args, settings, log, tmp)
            label0 = f"relief sphere {acc['hi_triangles'] // 1000}k->{acc['lo_triangles'] // 1000}k"
            for res, row in acc["res"].items():
                label = f"{label0} {res}^2"
                fmt = lambda d: f"mean {d['mean']:.3f} deg, p99 {d['p99']:.3f}, max {d['max']:.2f}"  # noqa: E731
                table.add("4 accuracy", "ours ray vs analytic (its ray's hit)", label, fmt(row["ours_ray"]))
                table.add("4 accuracy", "ours closest vs analytic (closest point)", label, fmt(row["ours_closest"]))
                if "blender" in row:
                    table.add("4 accuracy", "Blender vs analytic (its ray's hit), +Y decode", label, fmt(row["blender"]))
                    table.add("4 accuracy", "  Blender decoded as -Y (convention check)", label, fmt(row["blender_minus_y"]))
                    better = row["ours_ray_same_texels"]["mean"] <= row["blender"]["mean"] and row["ours_ray_same_texels"]["p99"] <= row["blender"]["p99"]
                    table.add("4 ratio", "ours ray error <= Blender error (mean and p99)", label,
                              f"{row['ours_ray_same_texels']['mean']:.3f}/{row['blender']['mean']:.3f} mean, "
                              f"{row['ours_ray_same_texels']['p99']:.3f}/{row['blender']['p99']:.3f} p99",
                              "<= Blender", ok(better))
                    table.add("4 accuracy", "  Blender ray directions vs ours (its vertex normals)", label, fmt(row["blender_ray_dir_vs_ours"]))
        if not args.skip_rss:
            mem = results["memory"] = memory(cases[0], settings, not args.skip_big, tmp, log, spawner)
            for mode in ("ray", "closest"):
                m = mem[mode]
                gb = m["peak_mb"] / 1024
                wk = sum(m["workers_mb"]) / 1024
                label = f"{mem['hi_triangles'] / 1e6:.2f}M->{cases[0].lo.n_triangles // 1000}k {mem['res']}^2"
                table.add("5 memory", f"peak RSS (getrusage) of the bake process, {mode} mode", label,
                          f"{gb:.2f} GB (VmHWM {m['vmhwm_mb'] / 1024:.2f}; {m['base_mb'] / 1024:.2f} before the bake; {m['seconds']:.1f} s)",
                          f"<= {GOAL_RSS_GB} GB", ok(gb + wk <= GOAL_RSS_GB))
                table.add("5 memory", f"  + closest-point workers ({len(m['workers_mb'])}), each / sum of all processes", label,
                          f"{', '.join(f'{w / 1024:.2f}' for w in m['workers_mb']) or '-'} GB / {m['sum_sampled_mb'] / 1024:.2f} GB sampled")
    finally:
        spawner.close()
        for f in tmp.glob("*"):
            f.unlink()
        tmp.rmdir()

    load_after = os.getloadavg()
    notes = [
        f"load average before {' '.join(f'{x:.2f}' for x in load_before)}, after {' '.join(f'{x:.2f}' for x in load_after)}; "
        f"{len(timer.contended)} of {timer.figures} timed figures had no clean run (other processes used >= {args.max_foreign} "
        f"cores during every attempt): {', '.join(timer.contended) or 'none'}",
        "memory 'met' counts the bake process plus every closest-point worker, each at its own peak",
        "phases (bake_maps stats['timings']): rasterize = the UV scan with its conservative border pass; ray mode: "
        "queries = the cage rays cast and each chunk shaded on its casting thread (hi-poly normal, tangent-space "
        "encode), while a second thread makes the dilation's nearest-texel map and fills the maps' background; "
        "shade = the closest-point fallback of the ray misses and their shading; closest mode: queries = "
        "HiPolyScene.closest_samples (worker processes); shade = hi-poly normals and the encode; both: images = "
        "dilation, miss mask, statistics",
        "bare rays are cast without tfar (the issue's call); HiPolyScene.cast and our bake pass tfar = 2 x cage",
    ]
    text = table.render(markdown=False)
    print()
    print(text)
    for n_ in notes:
        print("note:", n_)
    write_report(args, table, notes, log_lines, results, now() - t_start)
    print(f"\nwritten: {args.out} ({now() - t_start:.0f} s)")
    return 0


def profile_bakes(case, scene, res, padding, log):
    try:
        from pyinstrument import Profiler
    except ImportError:
        log("--profile: pyinstrument is not installed (.venv/bin/pip install pyinstrument)")
        return
    from pipeline.bake.maps import bake_maps

    for mode in ("ray", "closest"):
        prof = Profiler(interval=0.002)
        prof.start()
        bake_maps(case.surface(res), scene, case.hi_normals, bake_options(res, mode, case.cage, padding))
        prof.stop()
        print(prof.output_text(unicode=False, color=False))


def write_report(args, table, notes, log_lines, results, seconds):
    import embreex

    args.out.parent.mkdir(parents=True, exist_ok=True)
    cpu = "?"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    cmd = " ".join([".venv/bin/lopoly", "bench", "bake"] + (sys.argv[1:] if args is not None else []))
    md = [
        "# Bake benchmark (lopoly/bench/bench_bake.py)",
        "",
        f"`{cmd}` — {time.strftime('%Y-%m-%d %H:%M')} — {os.cpu_count()} x {cpu}, Python {platform.python_version()}, "
        f"numpy {np.__version__}, embreex {getattr(embreex, '__version__', '?')}; {seconds:.0f} s in all.",
        "",
        table.render(markdown=True),
        "",
        "Notes:",
        "",
    ]
    md += [f"- {n}" for n in notes]
    md += ["", "Log:", "", "```"] + log_lines + ["```", "", "Raw figures (JSON):", "", "```json",
                                                  json.dumps(results, indent=1, default=lambda x: round(float(x), 6)), "```", ""]
    args.out.write_text("\n".join(md))


if __name__ == "__main__":
    raise SystemExit(main())
