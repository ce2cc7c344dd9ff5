"""What accuracy costs in time: sweeps of every accuracy knob, error against time, Pareto fronts.

Run: .venv/bin/lopoly bench accuracy [--quick] [--only SECTION ...] [--out DIR] [--report-only]
(full: ~10 minutes on 2 cores; --quick: ~2 minutes; --report-only re-draws the plots and the
report from the CSV, e.g. after editing pipeline/presets.py).

Sections (each measures its knob in this run, on this machine). Times are medians: of >= 3 runs
for every setting whose single run is under SLOW_S seconds (one run above that), and of
RENDER_ROUNDS interleaved rounds for renders (so a burst of other load hits every setting
alike). The CSV says how many runs.

- ``decimation``: triangle budget (and max_error search) -> simplify() time, symmetric Hausdorff
  max / mean (% of the bbox diagonal), on armadillo and brick_wall.
- ``bake``: map resolution x bake mode (ray | closest), samples per texel and cage distance ->
  bake_maps() time and angular normal error (mean, p99) and height error against closed-form
  truth, on two analytic meshes: the sine relief plane of tests/test_bake.py and a bumpy sphere
  (two octaves of radial displacement) whose truth is the analytic surface hit along the lo-poly
  normal (a 1-D Newton solve on the implicit function, then its gradient).
- ``armadillo``: the resolution / mode / supersampling knobs on the real scan, error against a
  2048² bake of the same lo-poly (self-convergence), and the cage sweep: % of texels without a
  clean ray hit (misses falling back to the closest point, plus hits far beyond the nearest
  surface — another limb, the failure of a too-long cage on a concave shape).
- ``ao``: ambient-occlusion rays per texel -> bake_maps() time (the ao map alone) and the mean
  absolute AO error against an AO_REFERENCE_RAYS-ray bake of the same texels, on the armadillo's
  lo-poly (its own concave hi-poly occludes it) at AO_RES².
- ``colour``: map resolution x samples per texel -> bake_maps() time (the base_color map alone) and
  the baked colour's error against the analytic source: a gently curved sheet whose vertex colours
  are an analytic field of the surface position, baked onto the flat square under it; error of the
  bilinearly sampled map at random points, of each texel at its centre and against the texel average
  (colour_errors), in linear RGB.
- ``parallax``: mode (offset / steep / POM) x layer count -> render time and FLIP against real
  geometry: an analytic height field displaced into a 384² grid, and the brick_wall hi-poly
  mesh against its lo-poly + baked normal and height maps.
- ``shadows``: shadow-map resolution x PCF kernel -> render time and FLIP against the exact
  image: Embree shadow rays from every pixel's world position (validator.render.world_positions)
  against the same lo-poly caster, composed as ambient + visibility x direct.
- ``cubemap`` (only if pipeline/environment/cubemap.py exists): cube resolution -> bake + glossy prefilter
  time and the relative RMS error of the lookups the validator's shader makes (vase shininess,
  and the mirror lookup), against exactly traced (and Phong-lobe integrated) radiance.
- ``presets`` (full run only, needs pipeline/presets.py): each preset through run_asset on
  armadillo, end to end.

Outputs (in --out, default benchmarks/results; --quick writes accuracy_quick*):
``accuracy.csv`` (one row per setting), ``accuracy_<knob>.png`` (error against time, Pareto front
marked, points labelled by value), ``accuracy.md`` (tables, plots, presets, a README section)
and ``accuracy_run.json`` (the run's header and notes, for --report-only). With --only and an
existing CSV, the other sections' rows and notes are kept (merge_run): the re-measured sections
replace their own rows, and the report's header names the run that measured them.
"""
from __future__ import annotations

import argparse
import csv
import importlib.util
import math
import os
import platform
import statistics
import tempfile
import time
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from lopoly.bench import ASSETS_IN, RESULTS

SLOW_S = 5.0  # a setting whose first run takes longer than this is measured once
RENDER_SIZE = 512  # validator views are 512² (validator/thresholds.py)
RENDER_ROUNDS = 7  # interleaved timing rounds per render setting (renders take 10-400 ms)
SECTIONS = ("decimation", "bake", "armadillo", "ao", "colour", "parallax", "shadows", "cubemap", "presets")


# =============================================================================== plans
@dataclass(frozen=True)
class Plan:
    """Which values each sweep visits (full run or --quick)."""

    name: str
    dec_armadillo: tuple = (500, 1000, 2000, 3000, 5000, 10000, 20000)
    dec_brick: tuple = (1000, 2000, 8000)
    dec_max_error: tuple = (0.01, 0.005, 0.0025)
    dec_repeats: int = 3
    bake_res: tuple = (64, 128, 256, 512, 1024, 2048)
    bake_spp_res: tuple = (64, 128, 256)
    bake_spp: tuple = (1, 4, 16)
    bake_cage_res: int = 256
    bake_cage: tuple = (0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
    arm_res: tuple = (256, 512, 1024)
    arm_cage: tuple = (0.002, 0.005, 0.01, 0.02, 0.05, 0.1)
    ao_rays: tuple = (4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048)
    colour_res: tuple = (256, 512, 1024, 2048)
    colour_spp: tuple = (1, 4, 16)
    par_subjects: tuple = ("heightfield", "brick_wall")
    par_steep: tuple = (4, 8, 16, 32, 64, 128)
    par_pom: tuple = (4, 8, 16, 32, 64, 128, 256)
    shadow_res: tuple = (256, 512, 1024, 2048, 4096, 8192)
    shadow_pcf: tuple = (1, 3, 5)
    cube_res: tuple = (16, 32, 64, 128, 256)
    sections: tuple = SECTIONS


FULL = Plan("full")
QUICK = Plan(
    "quick",
    dec_armadillo=(1000, 3000, 10000), dec_brick=(), dec_max_error=(), dec_repeats=1,
    bake_res=(64, 256, 1024), bake_spp_res=(64,), bake_cage=(0.002, 0.01, 0.02, 0.1), ao_rays=(4, 16, 64, 256),
    colour_res=(256, 1024), colour_spp=(1, 4),
    par_subjects=("heightfield",), par_steep=(8, 32), par_pom=(8, 32, 128),
    shadow_res=(512, 2048, 8192), cube_res=(16, 64, 128),
    sections=tuple(s for s in SECTIONS if s not in ("armadillo", "presets")),
)


# =============================================================================== rows
@dataclass
class Row:
    knob: str  # the knob swept (AssetSettings / Effects field, or a composite name)
    subject: str  # the mesh / scene it was measured on
    series: str  # a second knob held fixed per curve (bake mode, PCF kernel, parallax mode, ...)
    value: object  # the knob's value
    time_s: float  # median wall time of the measured call
    repeats: int
    metric: str  # name of the primary error metric (plotted, Pareto front)
    error: float
    extra: dict = field(default_factory=dict)  # further metrics, by name


class Recorder:
    def __init__(self):
        self.rows: list[Row] = []
        self.notes: list[str] = []  # skipped sections and other remarks, for the report
        self.t0 = time.perf_counter()

    def add(self, knob, subject, series, value, time_s, repeats, metric, error, **extra) -> Row:
        row = Row(knob, subject, series, value, float(time_s), int(repeats), metric, float(error), extra)
        self.rows.append(row)
        ex = " ".join(f"{k}={_fmt(v)}" for k, v in extra.items())
        print(f"  [{time.perf_counter() - self.t0:6.1f}s] {knob:<18} {subject:<12} {series:<8} {str(value):>8}  "
              f"{time_s:8.3f} s x{repeats}  {metric}={_fmt(error)}  {ex}", flush=True)
        return row

    def note(self, text: str) -> None:
        self.notes.append(text)
        print(f"  note: {text}", flush=True)


def _fmt(v) -> str:
    if isinstance(v, float):
        if v != v:
            return "nan"
        if v == 0 or 1e-3 <= abs(v) < 1e5:
            return f"{v:.4g}"
        return f"{v:.3e}"
    return str(v)


def timed(fn, repeats: int, slow_s: float = SLOW_S):
    """(median seconds, runs, last result): ``repeats`` runs, or one when the first is slower than slow_s."""
    times, result = [], None
    for i in range(max(1, repeats)):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
        if i == 0 and times[0] > slow_s:
            break
    return statistics.median(times), len(times), result


# =============================================================================== shared helpers
def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-300)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-300)
    return np.degrees(np.arccos(np.clip(np.einsum("...i,...i->...", a, b), -1.0, 1.0)))


def bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample an image (row 0 = top, DESIGN.md) at uv like a GPU: bilinear, clamp-to-edge, no mips."""
    res_y, res_x = img.shape[:2]
    x = uv[:, 0] * res_x - 0.5
    y = (1 - uv[:, 1]) * res_y - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    if img.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]

    def c(r, q):
        return img[np.clip(r, 0, res_y - 1), np.clip(q, 0, res_x - 1)]

    return (c(y0, x0) * (1 - fx) * (1 - fy) + c(y0, x0 + 1) * fx * (1 - fy)
            + c(y0 + 1, x0) * (1 - fx) * fy + c(y0 + 1, x0 + 1) * fx * fy)


def random_surface_points(corner_positions: np.ndarray, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(triangle (n,), bary (n,3)) uniformly by area on a triangle soup (m,3,3)."""
    rng = np.random.default_rng(seed)
    e1 = corner_positions[:, 1] - corner_positions[:, 0]
    e2 = corner_positions[:, 2] - corner_positions[:, 0]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    tri = rng.choice(area.size, size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return tri, bary


def corner_interp(corner_values: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    v = corner_values[tri]
    return np.einsum("kc,kc...->k...", bary, v)


def to_srgb(linear: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055).astype(np.float32)


def flip_mean(reference_linear: np.ndarray, test_linear: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean LDR-FLIP (67 ppd) of two linear renders shown as sRGB, over ``mask`` (all pixels if None)."""
    import flip_evaluator

    err, mean, _ = flip_evaluator.evaluate(to_srgb(reference_linear), to_srgb(test_linear), "LDR", applyMagma=False)
    if mask is None:
        return float(mean)
    return float(np.asarray(err)[..., 0][mask].mean())


# =============================================================================== subject cache
class Cache:
    """Hi-poly inputs and decimated lo-poly meshes shared between sections."""

    def __init__(self):
        self._hi: dict = {}
        self._lo: dict = {}
        self._jobs = None

    def jobs(self):
        if self._jobs is None:
            from pipeline.config import discover_jobs, load_config

            config = load_config(ASSETS_IN / "assets.toml")
            self._jobs = {j.name: j for j in discover_jobs(ASSETS_IN, config)}
        return self._jobs

    def hi(self, name: str):
        if name not in self._hi:
            from pipeline.mesh.load import load_mesh

            job = self.jobs()[name]
            self._hi[name] = load_mesh(job.input_path, job.settings.up_axis)[0]
        return self._hi[name]

    def lo(self, name: str, budget: int):
        key = (name, budget)
        if key not in self._lo:
            from pipeline.simplify.decimate import DecimateOptions, simplify

            self._lo[key] = simplify(self.hi(name), DecimateOptions(target_triangles=budget)).mesh
        return self._lo[key]

    def put_lo(self, name: str, budget: int, mesh) -> None:
        self._lo[(name, budget)] = mesh


def lo_surface(lo, crease: float, resolution: int, padding: int = 4):
    """Normals, UVs and MikkTSpace tangents of a lo-poly mesh, as run_asset makes them."""
    from pipeline.bake.maps import LoPolySurface
    from pipeline.surface.normals import NormalsOptions, corner_normals
    from pipeline.surface.tangents import mikktspace_tangents
    from pipeline.surface.uv import UVOptions, unwrap

    normals = corner_normals(lo, NormalsOptions(crease))
    layout = unwrap(lo.positions, lo.faces, normals.normals, UVOptions(resolution, padding), normals.face_region)
    corners = lo.positions[lo.faces]
    tangents = mikktspace_tangents(corners, normals.normals, layout.corner_uvs)
    return LoPolySurface(corners, normals.normals, layout.corner_uvs, tangents)


# =============================================================================== 1. decimation
def bench_decimation(rec: Recorder, plan: Plan, cache: Cache) -> None:
    from pipeline.simplify.decimate import DecimateOptions, hausdorff, simplify

    print("== decimation: budget -> simplify() time, Hausdorff", flush=True)
    for name, budgets, repeats in (("armadillo", plan.dec_armadillo, plan.dec_repeats), ("brick_wall", plan.dec_brick, 1)):
        if not budgets:
            continue
        hi = cache.hi(name)
        for n in budgets:
            t, k, res = timed(lambda: simplify(hi, DecimateOptions(target_triangles=n)), repeats)
            cache.put_lo(name, n, res.mesh)
            th = time.perf_counter()
            h_max, h_mean = hausdorff(hi, res.mesh)
            th = time.perf_counter() - th
            rec.add("target_triangles", name, "budget", n, t, k, "hausdorff_max_pct", 100 * h_max,
                    hausdorff_mean_pct=100 * h_mean, triangles=res.mesh.n_triangles, input_triangles=hi.n_triangles,
                    hausdorff_s=th)
    if plan.dec_max_error:
        hi = cache.hi("armadillo")
        for e in plan.dec_max_error:
            t, k, res = timed(lambda: simplify(hi, DecimateOptions(max_error=e)), 1)
            rec.add("max_error", "armadillo", "search", e, t, k, "hausdorff_max_pct", 100 * res.hausdorff[0],
                    hausdorff_mean_pct=100 * res.hausdorff[1], triangles=res.mesh.n_triangles, trials=res.trials,
                    input_triangles=hi.n_triangles)


# =============================================================================== 2. analytic bakes
PLANE_AMP, PLANE_FREQ = 0.02, 3.0  # tests/test_bake.py: h = AMP sin(2 pi FREQ x) sin(2 pi FREQ z) on [0,1]^2
PLANE_GRID = 300  # hi-poly grid cells per side (180k triangles, deviates from the sine by < 2e-5)
# Bumpy sphere: r(w) = 1 + sum a sin(k wx + p0) sin(k wy + p1) sin(k wz + p2), w = unit direction.
# The coarse octave is relief a lo-poly misses; the fine one is detail that only a fine map resolves
# (its period is ~R / 18 texels of an R² atlas: it aliases at 64², is resolved from 256²).
# The fine octave's period (0.26 units) is ~28 hi-poly edges. The hi-poly's own normals (vertex
# normals averaging a 1-ring, ~0.01 units, then interpolated) differ from the analytic ones by 0.09 deg
# mean, 0.18 deg p99 per point: mostly a smoothing, so a texel-average truth sits closer to them.
# Differences below ~0.1 deg are that floor, not the knob.
SPHERE_OCTAVES = ((0.06, 5.0, (0.3, 1.1, 2.0)), (0.006, 24.0, (0.7, 0.2, 1.3)))
SPHERE_HI_SUBDIV = 7  # icosphere(7): 327,680 triangles
SPHERE_LO_SUBDIV = 3  # icosphere(3): 1,280 triangles
EVAL_POINTS = 40000  # random surface points per error evaluation
TEXEL_TRUTH_FACTOR = 8  # sub-samples per texel side for the texel-average truth of the spp knob


def plane_relief(x, z):
    return PLANE_AMP * np.sin(2 * np.pi * PLANE_FREQ * x) * np.sin(2 * np.pi * PLANE_FREQ * z)


def plane_normal(x, z):
    k = 2 * np.pi * PLANE_FREQ
    dhdx = PLANE_AMP * k * np.cos(k * x) * np.sin(k * z)
    dhdz = PLANE_AMP * k * np.sin(k * x) * np.cos(k * z)
    n = np.stack([-dhdx, np.ones_like(x), -dhdz], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def grid_mesh(n, height, span=(0.0, 1.0)):
    """An n x n-cell height-field grid y = height(x, z) over span² (two triangles per cell)."""
    from pipeline.mesh import Mesh

    xs = np.linspace(span[0], span[1], n + 1)
    X, Z = np.meshgrid(xs, xs, indexing="ij")
    p = np.stack([X.ravel(), height(X.ravel(), Z.ravel()), Z.ravel()], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return Mesh(p, np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)]))


def sphere_h(w):
    """Displacement h(w) and its gradient (w taken as a point of R^3) for unit directions (k,3)."""
    h = np.zeros(w.shape[0])
    g = np.zeros_like(w)
    for a, k, ph in SPHERE_OCTAVES:
        s = [np.sin(k * w[:, i] + ph[i]) for i in range(3)]
        c = [np.cos(k * w[:, i] + ph[i]) for i in range(3)]
        h += a * s[0] * s[1] * s[2]
        g[:, 0] += a * k * c[0] * s[1] * s[2]
        g[:, 1] += a * k * s[0] * c[1] * s[2]
        g[:, 2] += a * k * s[0] * s[1] * c[2]
    return h, g


def sphere_implicit(q):
    """F(q) = |q| - (1 + h(q/|q|)) and its gradient."""
    r = np.linalg.norm(q, axis=1)
    w = q / r[:, None]
    h, g = sphere_h(w)
    g_tan = g - np.einsum("ij,ij->i", g, w)[:, None] * w
    return r - 1 - h, w - g_tan / r[:, None]


def sphere_truth(p, n):
    """Hit of the analytic surface along p + s n (unit n): (height s, unit normal there, converged)."""
    w = p / np.linalg.norm(p, axis=1, keepdims=True)
    h, _ = sphere_h(w)
    s = 1 + h - np.linalg.norm(p, axis=1)
    for _ in range(30):
        f, grad = sphere_implicit(p + s[:, None] * n)
        ds = f / np.einsum("ij,ij->i", grad, n)
        s -= ds
        if np.abs(ds).max() < 1e-13:
            break
    f, grad = sphere_implicit(p + s[:, None] * n)
    return s, grad / np.linalg.norm(grad, axis=1, keepdims=True), np.abs(f) < 1e-9


def icosphere(subdivisions: int):
    import trimesh

    from pipeline.mesh import Mesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return Mesh(np.asarray(s.vertices, np.float64), np.asarray(s.faces, np.int64))


class BakeSubject:
    """A hi-poly scene with a closed-form truth and the lo-poly surfaces baked onto it."""

    def __init__(self, name: str, hi, lo_surface_fn, truth_fn, uv_of_fn=None):
        from pipeline.compute.queries import HiPolyScene
        from pipeline.surface.normals import NormalsOptions, corner_normals

        self.name = name
        self.hi = hi
        self.diag = hi.bbox_diagonal()
        self.hi_normals = corner_normals(hi, NormalsOptions(90.0)).normals
        self.scene = HiPolyScene(hi.positions, hi.faces)
        self._surface_fn = lo_surface_fn
        self._surfaces: dict = {}
        self.truth_fn = truth_fn  # (p, n) -> (height, normal, ok)
        # start the closest-point worker pool (it starts on the first large call) outside the timings;
        # query points near the surface (points deep inside a sphere are the BVH's worst case)
        self.scene.closest(hi.positions[np.random.default_rng(0).integers(0, hi.n_vertices, 60000)] * 1.001)
        self._points = None

    def surface(self, resolution: int):
        if resolution not in self._surfaces:
            self._surfaces[resolution] = self._surface_fn(resolution)
        return self._surfaces[resolution]

    def eval_points(self, surface):
        """Fixed random lo-poly surface points: (triangle, bary, truth height, truth normal, ok)."""
        if self._points is None:
            tri, bary = random_surface_points(surface.corner_positions, EVAL_POINTS, seed=7)
            p = corner_interp(surface.corner_positions, tri, bary)
            n = corner_interp(surface.corner_normals, tri, bary)
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            h, nt, ok = self.truth_fn(p, n)
            self._points = (tri, bary, h, nt, ok)
        return self._points

    def close(self):
        self.scene.close()


def flat_square():
    """The unit square at y = 0 facing +Y as a lo-poly surface (two triangles), uv = (x, 1 - z)."""
    from pipeline.bake.maps import LoPolySurface
    from pipeline.surface.tangents import mikktspace_tangents

    m = grid_mesh(1, lambda x, z: 0 * x)
    pos = m.positions[m.faces]
    uv = np.stack([pos[..., 0], 1 - pos[..., 2]], -1)
    nrm = np.broadcast_to([0.0, 1.0, 0.0], pos.shape).copy()
    return LoPolySurface(pos, nrm, uv, mikktspace_tangents(pos, nrm, uv))


def make_plane_subject():
    hi = grid_mesh(PLANE_GRID, plane_relief)
    surface = flat_square()

    def truth(p, n):  # the lo-poly is the plane y = 0 with normal +Y: the hit is straight above
        return plane_relief(p[:, 0], p[:, 2]), plane_normal(p[:, 0], p[:, 2]), np.ones(p.shape[0], bool)

    return BakeSubject("plane", hi, lambda res: surface, truth)


def make_sphere_subject():
    from pipeline.mesh import Mesh

    base = icosphere(SPHERE_HI_SUBDIV)
    h, _ = sphere_h(base.positions)
    hi = Mesh(base.positions * (1 + h)[:, None], base.faces)
    lo = icosphere(SPHERE_LO_SUBDIV)
    return BakeSubject("sphere", hi, lambda res: lo_surface(lo, 60.0, res), sphere_truth)


def bake_errors(subject: BakeSubject, surface, maps) -> dict:
    """Angular error of the bilinearly sampled object-space map and height error, at the fixed points."""
    tri, bary, h_true, n_true, ok = subject.eval_points(surface)
    uv = corner_interp(surface.corner_uvs, tri, bary)
    n_baked = bilinear(maps.normal_object, uv) * 2 - 1
    ang = angle_deg(n_baked, n_true)[ok]
    dh = np.abs(bilinear(maps.height, uv) - h_true)[ok]
    span = float(h_true[ok].max() - h_true[ok].min())
    return dict(normal_mean_deg=float(ang.mean()), normal_p99_deg=float(np.percentile(ang, 99)),
                height_mean_pct=100 * float(dh.mean()) / span, height_p99_pct=100 * float(np.percentile(dh, 99)) / span,
                miss_pct=100 * maps.stats["miss_fraction"])


def texel_average_error(subject: BakeSubject, surface, maps, resolution: int) -> dict:
    """Baked texels against the truth normal averaged over each texel (F x F sub-samples, interior texels only)."""
    from pipeline.bake.texels import interpolate, rasterize_uv

    f = TEXEL_TRUTH_FACTOR
    s = rasterize_uv(surface.corner_uvs, resolution * f, 1)
    p = interpolate(surface.corner_positions, s)
    n = interpolate(surface.corner_normals, s)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    _, nt, ok = subject.truth_fn(p, n)
    parent = (s.pixel[:, 0] // f).astype(np.int64) * resolution + s.pixel[:, 1] // f
    counts = np.bincount(parent, minlength=resolution * resolution)
    sums = np.stack([np.bincount(parent, weights=nt[:, c] * ok, minlength=resolution * resolution) for c in range(3)], 1)
    full = np.flatnonzero(counts == f * f)
    baked = maps.normal_object.reshape(-1, 3)[full] * 2 - 1
    ang = angle_deg(baked, sums[full])
    return dict(texel_mean_deg=float(ang.mean()), texel_p99_deg=float(np.percentile(ang, 99)))


def bench_bake(rec: Recorder, plan: Plan) -> None:
    from pipeline.bake.maps import BakeOptions, bake_maps

    print("== bake: resolution x mode, samples per texel, cage distance (analytic truth)", flush=True)
    maps = ("normal_tangent", "normal_object", "height")
    for make in (make_plane_subject, make_sphere_subject):
        subject = make()
        try:
            def run(res, spp=1, mode="ray", cage=0.02):
                surface = subject.surface(res)
                opts = BakeOptions(res, spp, mode, cage * subject.diag, 4, maps)
                t, k, out = timed(lambda: bake_maps(surface, subject.scene, subject.hi_normals, opts), 3)
                return surface, t, k, out

            for mode in ("ray", "closest"):
                for res in plan.bake_res:
                    surface, t, k, out = run(res, mode=mode)
                    e = bake_errors(subject, surface, out)
                    rec.add("map_resolution", subject.name, mode, res, t, k, "normal_mean_deg", e.pop("normal_mean_deg"), **e)
            for res in plan.bake_spp_res:
                for spp in plan.bake_spp:
                    surface, t, k, out = run(res, spp=spp)
                    e = texel_average_error(subject, surface, out, res)
                    e.update(bake_errors(subject, surface, out))
                    rec.add("samples_per_texel", subject.name, f"{res}²", spp, t, k, "texel_mean_deg",
                            e.pop("texel_mean_deg"), **e)
            for cage in plan.bake_cage:
                surface, t, k, out = run(plan.bake_cage_res, cage=cage)
                e = bake_errors(subject, surface, out)
                rec.add("cage_distance", subject.name, "ray", cage, t, k, "normal_p99_deg", e.pop("normal_p99_deg"), **e)
        finally:
            subject.close()


# =============================================================================== 3. armadillo bakes
ARMADILLO_BUDGET = 3000  # assets.toml
ARMADILLO_REF_RES = 2048


def bench_armadillo(rec: Recorder, plan: Plan, cache: Cache) -> None:
    """Bake knobs on the real scan: time, error against a 2048² bake, and the cage's wrong-surface hits."""
    from pipeline.bake.maps import BakeOptions, bake_maps, find_hi_points, normalize_rows
    from pipeline.bake.texels import interpolate, rasterize_uv
    from pipeline.compute.queries import HiPolyScene
    from pipeline.surface.normals import NormalsOptions, corner_normals

    print("== armadillo: bake time, error against a 2048² bake, cage wrong-surface fraction", flush=True)
    job = cache.jobs()["armadillo"]
    s = job.settings
    hi = cache.hi("armadillo")
    lo = cache.lo("armadillo", ARMADILLO_BUDGET)
    diag = hi.bbox_diagonal()
    hi_n = corner_normals(hi, NormalsOptions(s.crease_angle)).normals
    maps = ("normal_tangent", "normal_object")
    surfaces = {}

    def surface(res):
        if res not in surfaces:
            surfaces[res] = lo_surface(lo, s.crease_angle, res, s.uv_padding)
        return surfaces[res]

    with HiPolyScene(hi.positions, hi.faces) as scene:
        scene.closest(hi.positions[:60000])  # start the worker pool outside the timings

        def bake(res, spp=1, mode="ray", cage=s.cage_distance):
            opts = BakeOptions(res, spp, mode, cage * diag, s.uv_padding, maps)
            return timed(lambda: bake_maps(surface(res), scene, hi_n, opts), 3)

        t_ref, _, ref = bake(ARMADILLO_REF_RES)
        rec.note(f"armadillo: the {ARMADILLO_REF_RES}² reference bake (ray, 1 spp) took {t_ref:.2f} s")
        ref_surface = surface(ARMADILLO_REF_RES)
        tri, bary = random_surface_points(ref_surface.corner_positions, EVAL_POINTS, seed=11)
        ref_n = bilinear(ref.normal_object, corner_interp(ref_surface.corner_uvs, tri, bary)) * 2 - 1

        def err(res, out):
            n = bilinear(out.normal_object, corner_interp(surface(res).corner_uvs, tri, bary)) * 2 - 1
            a = angle_deg(n, ref_n)
            return float(a.mean()), dict(normal_p99_deg=float(np.percentile(a, 99)), miss_pct=100 * out.stats["miss_fraction"])

        for mode, spp, values in (("ray", 1, plan.arm_res), ("ray", 4, (512,)), ("closest", 1, (512,))):
            for res in values:
                t, k, out = bake(res, spp, mode)
                e, ex = err(res, out)
                rec.add("map_resolution", "armadillo", mode if spp == 1 else f"{mode} spp{spp}", res, t, k,
                        "vs2048_mean_deg", e, **ex)

        # cage: fraction of texels whose ray hit lies far beyond the nearest hi-poly surface
        res = 512
        smp = rasterize_uv(surface(res).corner_uvs, res, 1, conservative=True)
        p = interpolate(surface(res).corner_positions, smp)
        n_unit, _ = normalize_rows(interpolate(surface(res).corner_normals, smp))
        d_close = scene.closest(p).distance
        for cage in plan.arm_cage:
            t, k, out = bake(res, cage=cage)
            _, _, height, missed = find_hi_points(scene, p, n_unit, BakeOptions(res, 1, "ray", cage * diag))
            far = ~missed & (np.abs(height) > 3 * d_close + 0.002 * diag)
            # a miss falls back to the closest point (closest mode's answer); a far hit is a wrong surface
            rec.add("cage_distance", "armadillo", "ray", cage, t, k, "not_clean_hit_pct", 100 * (far.mean() + missed.mean()),
                    far_hit_pct=100 * far.mean(), miss_pct=100 * missed.mean())


# =============================================================================== 3b. ambient occlusion
AO_RES = 128  # texels per side of the AO sweep (its 4096-ray reference costs ~40M rays at this size)
AO_REFERENCE_RAYS = 4096  # the reference's rays per texel (the ao_rays setting's upper limit)


def bench_ao(rec: Recorder, plan: Plan, cache: Cache) -> None:
    """AO rays per texel on the armadillo: time of an ao-only bake and its error against a
    AO_REFERENCE_RAYS-ray bake of the same lo-poly, texel by texel (self-convergence: both read
    the same hits, so only the ray count differs)."""
    from pipeline.bake.maps import BakeOptions, bake_maps, prepare_hi_poly

    print(f"== ao: rays per texel on armadillo, error against a {AO_REFERENCE_RAYS}-ray bake ({AO_RES}²)", flush=True)
    job = cache.jobs()["armadillo"]
    s = job.settings
    hi = cache.hi("armadillo")
    surface = lo_surface(cache.lo("armadillo", ARMADILLO_BUDGET), s.crease_angle, AO_RES, s.uv_padding)

    with prepare_hi_poly(hi.positions, hi.faces, s.crease_angle) as h:
        def bake(rays: int, repeats: int):
            opts = BakeOptions(AO_RES, 1, s.bake_mode, s.cage_distance * h.bbox_diagonal, s.uv_padding, ("ao",),
                               ao_rays=rays, ao_distance=s.ao_distance * h.bbox_diagonal)
            return timed(lambda: bake_maps(surface, h.scene, h.normals, opts, hi_positions=h.positions,
                                           hi_faces=h.faces), repeats)

        t_ref, _, ref = bake(AO_REFERENCE_RAYS, 1)
        rec.note(f"ao: the {AO_REFERENCE_RAYS}-ray reference bake ({AO_RES}², armadillo) took {t_ref:.2f} s")
        inside = ref.coverage
        for rays in plan.ao_rays:
            t, k, out = bake(rays, 3)
            diff = np.abs(out.ao[inside] - ref.ao[inside])
            written = np.round(np.clip(out.ao[inside], 0, 1) * 255) / 255  # the 8-bit PNG the images stage writes
            rec.add("ao_rays", "armadillo", f"{AO_RES}²", rays, t, k, "ao_mean_abs", float(diff.mean()),
                    ao_p99_abs=float(np.percentile(diff, 99)), ao_mean=float(out.ao[inside].mean()),
                    png8_mean_abs=float(np.abs(written - ref.ao[inside]).mean()))


# =============================================================================== 3c. colour transfer
# A gently curved sheet y = SHEET_AMP sin(2 pi 1.5 x) sin(2 pi 1.2 z) over [-0.1, 1.1]², its vertex
# colours the analytic field colour_field(x, z), baked onto the flat unit square y = 0 (uv = (x, 1 - z)).
# The square's rays run along y, so each sample's hit keeps its (x, z): the truth at a lo-poly point
# is colour_field of its own x, z. The sheet reaches past the square so no ray misses.
SHEET_AMP = 0.02
SHEET_SPAN = (-0.1, 1.1)
COLOUR_GRID = 1440  # sheet cells per side (4.1M triangles): vertex spacing 1/1200 of the square
COLOUR_CAGE = 0.05  # fraction of the sheet's bbox diagonal: reaches the relief from every texel
COLOUR_SAMPLE_CAP = 2048 * 2048 * 4  # settings with more samples (resolution² x spp) are skipped
TEXEL_AVERAGE_MAX = 4096  # the texel-average truth only where resolution x sub-samples per side stays below this


def sheet_height(x, z):
    return SHEET_AMP * np.sin(2 * np.pi * 1.5 * x) * np.sin(2 * np.pi * 1.2 * z)


def colour_field(x, z):
    """The sheet's linear RGB at (x, z): (k,) arrays -> (k, 3), values in (0, 1). Red and green
    vary over a quarter to a third of the square, plus a fine octave (period 1/24 of the square,
    ~50 sheet vertices: detail a coarse map blurs); blue is a gentle bilinear ramp."""
    fine = 0.08 * np.sin(2 * np.pi * 24 * x + 0.4) * np.sin(2 * np.pi * 24 * z + 1.1)
    r = 0.45 + 0.3 * np.sin(2 * np.pi * 4 * x) * np.sin(2 * np.pi * 4 * z) + fine
    g = 0.45 + 0.3 * np.cos(2 * np.pi * (3 * x + 2 * z)) - fine
    b = 0.2 + 0.6 * x * z
    return np.stack([r, g, b], -1)


def colour_sheet(n: int, field=colour_field):
    """(hi-poly Mesh, Appearance): the curved sheet with n x n cells and vertex colours field(x, z)."""
    from pipeline.mesh.appearance import Appearance

    hi = grid_mesh(n, sheet_height, SHEET_SPAN)
    rgb = field(hi.positions[:, 0], hi.positions[:, 2])
    rgba = np.concatenate([rgb, np.ones((hi.n_vertices, 1))], 1).astype(np.float32)
    return hi, Appearance(hi.faces.copy(), rgba)


def sheet_colour(x, z, n: int, field=colour_field):
    """The sheet's own colour at (x, z): its n x n grid's vertex colours field(vertex) interpolated
    linearly over grid_mesh's two triangles per cell (what a bake that hits (x, z) reads), (k, 3)."""
    start, step = SHEET_SPAN[0], (SHEET_SPAN[1] - SHEET_SPAN[0]) / n
    gx, gz = (np.asarray(x) - start) / step, (np.asarray(z) - start) / step
    i, j = np.clip(np.floor(gx), 0, n - 1), np.clip(np.floor(gz), 0, n - 1)
    s, t = (gx - i)[:, None], (gz - j)[:, None]

    def vertex(di, dj):
        return field(start + (i + di) * step, start + (j + dj) * step)

    a, b, c, d = vertex(0, 0), vertex(1, 0), vertex(1, 1), vertex(0, 1)
    upper = t >= s  # triangle (a, d, c); else (a, c, b)
    return np.where(upper, a + s * (c - d) + t * (d - a), a + s * (b - a) + t * (c - b))


def colour_errors(surface, image: np.ndarray, coverage: np.ndarray, truth, points: int = EVAL_POINTS,
                  seed: int = 7, texel_factor: int = TEXEL_TRUTH_FACTOR) -> dict:
    """Errors of a baked linear base-colour map against the analytic colour, mean |difference|
    over R, G, B (linear values, no sRGB encoding).

    truth(p) -> (k,3): the true linear colour the bake should find for lo-poly points p (k,3).
    - ``colour_mean_abs`` / ``colour_p99_abs``: the map sampled bilinearly (as a GPU does, no
      mips) at ``points`` random surface points against truth there, over the points whose four
      bilinear taps are covered texels inside the map (what a renderer shows; where the map
      resolution acts).
    - ``texel_centre_mean_abs``: each texel whose centre lies in the layout against truth at that
      centre (the transfer's own error; supersampling moves the value away from the centre's).
    - ``texel_average_mean_abs``: the texels fully inside the layout against truth averaged over
      texel_factor² sub-samples of the texel (what supersampling converges to); left out when
      resolution x texel_factor exceeds TEXEL_AVERAGE_MAX (or texel_factor is 0).
    """
    from pipeline.bake.texels import interpolate, rasterize_uv

    res = image.shape[0]
    img = np.asarray(image, np.float64)
    tri, bary = random_surface_points(surface.corner_positions, points, seed)
    uv = corner_interp(surface.corner_uvs, tri, bary)
    x, y = uv[:, 0] * res - 0.5, (1 - uv[:, 1]) * res - 0.5
    c0, r0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    ok = (c0 >= 0) & (r0 >= 0) & (c0 + 1 < res) & (r0 + 1 < res)
    for dr in (0, 1):
        for dc in (0, 1):
            ok[ok] &= coverage[r0[ok] + dr, c0[ok] + dc]
    p = corner_interp(surface.corner_positions, tri, bary)
    point_err = np.abs(bilinear(img, uv[ok]) - truth(p[ok])).mean(axis=1)

    centres = rasterize_uv(surface.corner_uvs, res, 1)
    got = img[centres.pixel[:, 0], centres.pixel[:, 1]]
    centre_err = np.abs(got - truth(interpolate(surface.corner_positions, centres))).mean(axis=1)

    out = dict(colour_mean_abs=float(point_err.mean()), colour_p99_abs=float(np.percentile(point_err, 99)),
               texel_centre_mean_abs=float(centre_err.mean()), points_judged=int(ok.sum()))
    f = texel_factor
    if 0 < res * f <= TEXEL_AVERAGE_MAX:
        sub = rasterize_uv(surface.corner_uvs, res * f, 1)
        parent = (sub.pixel[:, 0] // f).astype(np.int64) * res + sub.pixel[:, 1] // f
        counts = np.bincount(parent, minlength=res * res)
        t = truth(interpolate(surface.corner_positions, sub))
        sums = np.stack([np.bincount(parent, weights=t[:, c], minlength=res * res) for c in range(3)], 1)
        full = np.flatnonzero(counts == f * f)
        out["texel_average_mean_abs"] = float(np.abs(img.reshape(-1, 3)[full] - sums[full] / (f * f)).mean())
    return out


def bench_colour(rec: Recorder, plan: Plan) -> None:
    """Colour transfer: map resolution x samples per texel -> base_color-only bake_maps() time and
    the baked map's error against the analytic colour (colour_errors) on the curved sheet."""
    from pipeline.bake.maps import BakeOptions, bake_maps, prepare_hi_poly
    from pipeline.mesh.appearance import linear_to_srgb, srgb_to_linear

    print("== colour: map resolution x samples per texel -> base_color bake time, error against the analytic colour",
          flush=True)
    hi, look = colour_sheet(COLOUR_GRID)
    surface = flat_square()

    def truth(p):
        return colour_field(p[:, 0], p[:, 2])

    def source(p):
        return sheet_colour(p[:, 0], p[:, 2], COLOUR_GRID)

    with prepare_hi_poly(hi.positions, hi.faces, 60.0, appearance=look) as h:
        rec.note(f"colour: sheet of {hi.n_triangles} triangles ({COLOUR_GRID}² cells) with vertex colours, lo-poly "
                 f"the flat unit square (2 triangles); cage {COLOUR_CAGE} of the diagonal")
        for spp in plan.colour_spp:
            for res in plan.colour_res:
                if res * res * spp > COLOUR_SAMPLE_CAP:
                    rec.note(f"colour: {res}² at {spp} spp skipped ({res * res * spp / 1e6:.0f}M samples)")
                    continue
                opts = BakeOptions(res, spp, "ray", COLOUR_CAGE * h.bbox_diagonal, 4, ("base_color",))
                t, k, out = timed(lambda: bake_maps(surface, h.scene, h.normals, opts, appearance=h.appearance), 3)
                e = colour_errors(surface, out.base_color, out.coverage, truth)
                e.pop("points_judged")
                vs_source = colour_errors(surface, out.base_color, out.coverage, source, texel_factor=0)
                written = srgb_to_linear(np.round(linear_to_srgb(out.base_color) * 255) / 255)  # the 8-bit sRGB PNG
                png8 = colour_errors(surface, written, out.coverage, truth, texel_factor=0)
                rec.add("colour_transfer", "sheet", f"{spp} spp", res, t, k, "colour_mean_abs", e.pop("colour_mean_abs"),
                        miss_pct=100 * out.stats["miss_fraction"], **e,
                        source_mean_abs=vs_source["colour_mean_abs"],
                        source_centre_mean_abs=vs_source["texel_centre_mean_abs"], png8_mean_abs=png8["colour_mean_abs"])


# =============================================================================== 4. parallax
HF_SCALE, HF_BIAS = 0.15, -0.05  # tests/test_render.py: heights in [-0.05, 0.10] on a 2 x 2 plane
HF_MAP_RES = 512
HF_REF_GRID = 384  # cells per side of the displaced reference grid


def hf_field(u, v):
    return 0.5 + 0.5 * np.sin(2 * np.pi * 3 * u) * np.cos(2 * np.pi * 2 * v)


def hf_normal(u, v):
    """Object-space normal of y = (field * scale + bias), x = 2u - 1, z = 1 - 2v."""
    fu = 0.5 * 2 * np.pi * 3 * np.cos(2 * np.pi * 3 * u) * np.cos(2 * np.pi * 2 * v)
    fv = -0.5 * 2 * np.pi * 2 * np.sin(2 * np.pi * 3 * u) * np.sin(2 * np.pi * 2 * v)
    dydx = fu * HF_SCALE / 2
    dydz = -fv * HF_SCALE / 2
    n = np.stack([-dydx, np.ones_like(u), -dydz], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def hf_grid(n: int, displaced: bool):
    from validator.scene import RenderMesh

    s = np.linspace(0, 1, n + 1)
    U, V = np.meshgrid(s, s, indexing="xy")
    y = hf_field(U, V) * HF_SCALE + HF_BIAS if displaced else np.zeros_like(U)
    P = np.stack([U * 2 - 1, y, 1 - 2 * V], -1).reshape(-1, 3)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    N = hf_normal(U, V).reshape(-1, 3) if displaced else np.tile([0.0, 1.0, 0.0], (len(P), 1))
    T = np.tile([1.0, 0.0, 0.0, 1.0], (len(P), 1))
    return RenderMesh(P, N, np.stack([U, V], -1).reshape(-1, 2), T, F)


def parallax_settings(plan: Plan):
    yield "none", None, 1
    yield "offset", "offset", 1
    for n in plan.par_steep:
        yield "steep", "steep", n
    for n in plan.par_pom:
        yield "pom", "pom", n


def render_round_robin(renderer, jobs: list, rounds: int = RENDER_ROUNDS) -> list:
    """Median ``timings['total']`` (s) of each render job, measured in interleaved rounds.

    jobs: [(args, kwargs)] of Renderer.render. Every job is drawn once first (compile, JIT,
    uploads), then ``rounds`` times, one job after the other per round, so a burst of other
    load on the machine hits every setting alike. Returns [(median s, rounds, last result)].
    """
    for args, kw in jobs:
        renderer.render(*args, **kw)
    times = [[] for _ in jobs]
    last = [None] * len(jobs)
    for _ in range(rounds):
        for i, (args, kw) in enumerate(jobs):
            last[i] = renderer.render(*args, **kw)
            times[i].append(last[i].timings["total"] / 1e3)
    return [(statistics.median(ts), rounds, res) for ts, res in zip(times, last)]


def bench_parallax(rec: Recorder, plan: Plan, renderer, cache: Cache) -> None:
    from scipy import ndimage

    from validator.scene import Camera, Effects, Light, Material

    print("== parallax: mode x layers -> render time, FLIP against real geometry", flush=True)
    size = (RENDER_SIZE, RENDER_SIZE)
    light = [Light.from_angles(-40.0, 35.0)]
    for subject in plan.par_subjects:
        if subject == "heightfield":
            rows, cols = np.mgrid[0:HF_MAP_RES, 0:HF_MAP_RES]
            u, v = (cols + 0.5) / HF_MAP_RES, 1 - (rows + 0.5) / HF_MAP_RES
            nmap = (hf_normal(u, v) * 0.5 + 0.5).astype(np.float32)
            mat = Material(diffuse=(0.7, 0.7, 0.7), specular=(0.3, 0.3, 0.3), shininess=40, normal_map=nmap,
                           normal_map_space="object", height_map=hf_field(u, v), height_scale=HF_SCALE, height_bias=HF_BIAS)
            flat, real = hf_grid(4, False), hf_grid(HF_REF_GRID, True)
            cam = Camera.frame_bbox(np.array([-0.45, -0.1, -0.45]), np.array([0.45, 0.1, 0.45]), 20, 30, ground=False)
            ref = renderer.render(real, mat, cam, light, Effects(normal_map="object"), size=size, ground=False)
            space = "object"
            ref_mesh, ref_mat = real, mat
        else:
            flat, mat, ref_mesh, ref_mat, cam = brick_wall_scene(cache)
            ref = renderer.render(ref_mesh, ref_mat, cam, light, Effects(), size=size, ground=False)
            space = "tangent"
        settings = list(parallax_settings(plan))
        jobs = [((flat, mat, cam, light, Effects(normal_map=space, parallax=mode, parallax_layers=layers)),
                 dict(size=size, ground=False)) for _, mode, layers in settings]
        measured = render_round_robin(renderer, jobs)
        pom_ref = None
        results = []
        for (series, mode, layers), (t, k, out) in zip(settings, measured):
            results.append((series, layers if mode in ("steep", "pom") else series, t, k, out))
            if mode == "pom" and layers == max(plan.par_pom):
                pom_ref = out
        for series, value, t, k, out in results:
            mask = ndimage.binary_erosion((ref.coverage > 0.5) & (out.coverage > 0.5), iterations=2)
            extra = dict(main_ms=out.timings["main"])
            if pom_ref is not None:
                extra[f"flip_vs_pom{max(plan.par_pom)}"] = flip_mean(pom_ref.color, out.color, mask)
            rec.add("parallax_layers", subject, series, value, t, k, "flip_vs_geometry", flip_mean(ref.color, out.color, mask),
                    **extra)


def brick_wall_scene(cache: Cache):
    """brick_wall lo-poly + baked 1024² tangent normal and height maps, and its hi-poly reference."""
    from pipeline.bake.maps import BakeOptions, bake_maps
    from pipeline.compute.queries import HiPolyScene
    from pipeline.surface.normals import NormalsOptions, corner_normals
    from validator.scene import Camera, Material, RenderMesh

    job = cache.jobs()["brick_wall"]
    s = job.settings
    hi = cache.hi("brick_wall")
    lo = cache.lo("brick_wall", s.target_triangles or 2000)
    res = 1024
    surf = lo_surface(lo, s.crease_angle, res, s.uv_padding)
    hi_n = corner_normals(hi, NormalsOptions(s.crease_angle)).normals
    with HiPolyScene(hi.positions, hi.faces) as scene:
        baked = bake_maps(surf, scene, hi_n, BakeOptions(res, 1, "ray", s.cage_distance * hi.bbox_diagonal(), s.uv_padding,
                                                         ("normal_tangent", "height")))
    h_min, h_max = baked.stats["height_min"], baked.stats["height_max"]
    centre = 0.5 * (lo.positions.min(0) + lo.positions.max(0))
    flat = RenderMesh.from_corners(lo.positions - centre, lo.faces, surf.corner_normals, surf.corner_uvs,
                                   surf.corner_tangents, translate=tuple(centre))
    m = s.material
    mat = Material(diffuse=m.diffuse, specular=m.specular, shininess=m.shininess, normal_map=baked.normal_tangent,
                   height_map=np.clip((baked.height - h_min) / (h_max - h_min), 0, 1), height_scale=h_max - h_min,
                   height_bias=h_min)
    ref_mesh = RenderMesh.from_mesh(hi.positions, hi.faces, hi_n)
    ref_mat = Material(diffuse=m.diffuse, specular=m.specular, shininess=m.shininess)
    top = hi.positions[:, 1].max()
    cam = Camera.frame_bbox(np.array([-0.45, top - 0.05, -0.45]), np.array([0.45, top, 0.45]), 25, 30, ground=False)
    return flat, mat, ref_mesh, ref_mat, cam


# =============================================================================== 5. shadows
SHADOW_BAND_PX = 4  # the validator's shadow_edge_band_px (validator/detectors/renders.py)
def bench_shadows(rec: Recorder, plan: Plan, renderer, cache: Cache) -> None:
    from pipeline.compute.queries import HiPolyScene
    from pipeline.surface.normals import NormalsOptions, corner_normals
    from validator.render import world_positions
    from validator.scene import Camera, Effects, Light, Material, RenderMesh

    print("== shadows: shadow-map resolution x PCF -> render time, FLIP against Embree shadow rays", flush=True)
    job = cache.jobs()["armadillo"]
    s = job.settings
    lo = cache.lo("armadillo", ARMADILLO_BUDGET)
    cn = corner_normals(lo, NormalsOptions(s.crease_angle)).normals
    centre = 0.5 * (lo.positions.min(0) + lo.positions.max(0))
    mesh = RenderMesh.from_corners(lo.positions - centre, lo.faces, cn, translate=tuple(centre))
    mat = Material(diffuse=s.material.diffuse, specular=s.material.specular, shininess=s.material.shininess)
    key = s.scene.lights[0] if getattr(s, "scene", None) and s.scene.lights else None
    direction = tuple(key.direction) if key is not None and key.direction is not None else (0.3214, 0.766, 0.5567)
    light = Light(direction=direction, casts_shadows=True)
    lo_b, hi_b = mesh.bounds()
    cam = Camera.frame_bbox(lo_b, hi_b, 30.0, 25.0)
    size = (RENDER_SIZE, RENDER_SIZE)
    lit = renderer.render(mesh, mat, cam, [light], Effects(), size=size)  # no shadows
    amb = renderer.render(mesh, mat, cam, [], Effects(), size=size)  # ambient only
    direct = lit.color - amb.color
    # exact visibility: a ray towards the light from every visible pixel, against the same caster
    p = world_positions(lit.depth, cam)
    finite = np.isfinite(lit.depth)
    diag = float(np.linalg.norm(hi_b - lo_b))
    L = np.asarray(light.direction)
    with HiPolyScene(lo.positions, lo.faces) as caster:
        o = p[finite] + L * (5e-4 * diag)
        hits = caster.cast(o, np.broadcast_to(L, o.shape), np.inf)
    vis_ref = np.ones(lit.depth.shape)
    vis_ref[finite] = ~hits.hit
    ref = amb.color + vis_ref[..., None] * direct
    judged = finite & (direct.sum(-1) > 0.02)
    # the shadow-edge band: pixels within SHADOW_BAND_PX of a visibility change of the exact image
    from scipy import ndimage

    edge = judged & (ndimage.maximum_filter(vis_ref, 3) != ndimage.minimum_filter(vis_ref, 3))
    band = ndimage.binary_dilation(edge, iterations=SHADOW_BAND_PX) & finite
    settings = [(pcf, res) for pcf in plan.shadow_pcf for res in plan.shadow_res]
    jobs = [((mesh, mat, cam, [light], Effects(shadows=True, shadow_resolution=res, pcf_kernel=pcf)), dict(size=size))
            for pcf, res in settings]
    for (pcf, res), (args, kw), (t, k, out) in zip(settings, jobs, render_round_robin(renderer, jobs)):
        vis = renderer.render(*args[:4], replace(args[4], debug_view="shadow"), **kw).color[..., 0]
        wrong = np.abs(vis - vis_ref)[judged] > 0.5
        rec.add("shadow_resolution", "armadillo", f"pcf{pcf}", res, t, k, "flip_edge_band", flip_mean(ref, out.color, band),
                flip_image=flip_mean(ref, out.color), wrong_visibility_pct=100 * float(wrong.mean()),
                shadow_ms=out.timings["shadow"])
    rec.note(f"shadows: edge band = {int(band.sum())} px ({100 * band.mean():.1f} % of the image) within "
             f"{SHADOW_BAND_PX} px of an exact shadow edge")


# =============================================================================== 6. cube maps
VASE_SHININESS_FALLBACK = 200.0
CUBE_DIRECTIONS = 4096


def fibonacci_directions(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    y = 1 - 2 * i / n
    r = np.sqrt(1 - y * y)
    phi = i * math.pi * (3 - math.sqrt(5))
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], 1)


def vase_environment(cache: Cache):
    """(around scene geometry, probe, environment, lights, shininess, own hi mesh): the vase's build setup."""
    from pipeline.environment import cubemap as cm
    from pipeline.environment.placement import ground_height, ground_quad, layout_library, probe_point
    from pipeline.mesh.load import read_mesh_file, to_y_up

    job = cache.jobs()["vase"]
    s = job.settings
    hi = cache.hi("vase")
    sc, env = s.scene, s.scene.environment
    lo, up = hi.positions.min(axis=0), hi.positions.max(axis=0)
    meshes = []
    if sc.ground.enabled:
        meshes.append((*ground_quad(lo, up, sc.ground), sc.ground.albedo))
    what = "ground + sky"
    if env.type == "scene" and sc.library:
        loaded = []
        for other in sc.library:
            p, f = read_mesh_file(Path(other.path))
            p = to_y_up(p, other.up_axis)
            used = p[np.unique(f)]
            loaded.append((other, p, f, used.min(axis=0), used.max(axis=0)))
        placed = layout_library(lo, up, ground_height(lo, up, sc.ground),
                                [(o.name, olo, ohi, o.meters_per_unit / s.meters_per_unit) for o, _, _, olo, ohi in loaded],
                                env.layout_gap)
        meshes += [(p * at["scale"] + np.asarray(at["translate"]), f, o.albedo) for (o, p, f, _, _), at in zip(loaded, placed)]
        what = f"ground + {len(loaded)} library assets + sky"
    background = cm.SkyGradient(env.zenith, env.horizon, env.ground, env.intensity)
    geometry = cm.SceneGeometry.from_meshes(meshes)
    return geometry, probe_point(lo, up, sc), background, sc.lights, s.material.shininess or VASE_SHININESS_FALLBACK, hi, what


def exact_radiance(cm, around, geometry, occluders, background, lights, probe, dirs) -> np.ndarray:
    """What bake_cubemap computes for one texel ray, for arbitrary directions (k,3)."""
    from pipeline import constants as C

    k = dirs.shape[0]
    out = np.empty((k, 3))
    hits = around.cast(np.broadcast_to(probe, (k, 3)), dirs)
    miss = ~hits.hit
    out[miss] = background(dirs[miss])
    idx = np.flatnonzero(hits.hit)
    if idx.size:
        tri = hits.triangle[idx]
        pts = probe + hits.t[idx, None] * dirs[idx]
        nrm = np.einsum("kc,kcj->kj", hits.bary[idx], geometry.corner_normals[tri])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
        offset = C.SHADOW_RAY_OFFSET_REL * float(np.linalg.norm(np.ptp(geometry.positions, axis=0)))
        out[idx], _ = cm.shade_hits(pts, nrm, dirs[idx], geometry.albedo[tri], lights, cm.hemisphere_ambient(background),
                                    occluders, offset)
    return out


def lobe_frame(c: np.ndarray):
    a = np.where(np.abs(c[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t = np.cross(c, a)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return t, np.cross(c, t)


def bench_cubemap(rec: Recorder, plan: Plan, cache: Cache) -> None:
    if importlib.util.find_spec("pipeline.environment.cubemap") is None:
        rec.note("cubemap: skipped, pipeline/environment/cubemap.py does not exist")
        return
    from pipeline.compute.queries import HiPolyScene
    from pipeline.environment import cubemap as cm
    from validator.scene import environment_lod

    print("== cubemap: resolution -> bake + prefilter time, lookup error against traced radiance", flush=True)
    geometry, probe, background, lights, shininess, hi, what = vase_environment(cache)
    probe = np.asarray(probe, np.float64)
    dirs = fibonacci_directions(CUBE_DIRECTIONS)
    lobe = cm.phong_lobe_samples(shininess)  # (s, 3) around +Z, equal weights
    with HiPolyScene(geometry.positions, geometry.faces) as around, HiPolyScene(hi.positions, hi.faces) as own:
        occ = (around, own)
        mirror_ref = exact_radiance(cm, around, geometry, occ, background, lights, probe, dirs)
        t, b = lobe_frame(dirs)
        lobe_dirs = (lobe[None, :, 0:1] * t[:, None] + lobe[None, :, 1:2] * b[:, None] + lobe[None, :, 2:3] * dirs[:, None])
        glossy_ref = exact_radiance(cm, around, geometry, occ, background, lights, probe,
                                    lobe_dirs.reshape(-1, 3)).reshape(CUBE_DIRECTIONS, -1, 3).mean(axis=1)

        def rel_rms(a, ref):
            return float(np.sqrt(np.mean((a - ref) ** 2)) / np.sqrt(np.mean(ref ** 2)))

        for n in plan.cube_res:
            def run():
                cube = cm.bake_cubemap(around, probe, n, background, geometry=geometry, lights=lights, occluders=occ)
                return cm.prefilter_glossy(cube.faces)

            tt, k, levels = timed(run, 3)
            lod = environment_lod(shininess, n, len(levels))
            l0 = int(math.floor(lod))
            l1 = min(l0 + 1, len(levels) - 1)
            a, _ = cm.sample_cube(levels[l0], dirs)
            b_, _ = cm.sample_cube(levels[l1], dirs)
            glossy = a + (b_ - a) * (lod - l0)
            mirror, _ = cm.sample_cube(levels[0], dirs)
            rec.add("cubemap_resolution", "vase", f"glossy s={shininess:g}", n, tt, k, "glossy_rel_rms", rel_rms(glossy, glossy_ref),
                    mirror_rel_rms=rel_rms(mirror, mirror_ref), lod=lod, levels=len(levels))
    rec.note(f"cubemap: vase probe, {what}, {len(lights)} light(s); time = bake_cubemap + prefilter_glossy "
             f"(no EXR writing); glossy lookup = trilinear between the levels environment_lod picks")


# =============================================================================== 7. presets end to end
def bench_presets(rec: Recorder, plan: Plan, cache: Cache) -> None:
    try:
        from pipeline import presets as P
    except ImportError:
        rec.note("presets: skipped, pipeline/presets.py does not exist")
        return
    from pipeline.config import merge
    from pipeline.run.build import run_asset

    print("== presets: run_asset(armadillo) per preset", flush=True)
    job = cache.jobs()["armadillo"]
    for name in P.PRESETS:
        settings = merge(job.settings, dict(P.PRESETS[name]), {})
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            entry = run_asset(replace(job, settings=settings), Path(tmp))
            t = time.perf_counter() - t
        if entry["status"] != "ok":
            rec.note(f"presets: {name} failed: {entry['error']['message']}")
            continue
        d = entry["metrics"]["decimation"]
        tm = entry["timings"]
        rec.add("preset", "armadillo", "run_asset", name, t, 1, "hausdorff_max_pct", 100 * d["hausdorff_max"],
                hausdorff_mean_pct=100 * d["hausdorff_mean"], triangles=d["output_triangles"],
                decimate_s=tm.get("decimate", 0.0) + tm.get("decimate_metrics", 0.0), bake_s=tm.get("bake", 0.0),
                images_s=tm.get("images", 0.0), miss_pct=100 * entry.get("bake", {}).get("miss_fraction", 0.0))


# =============================================================================== outputs
def pareto_mask(times, errors) -> np.ndarray:
    """Non-dominated points (smaller time and smaller error are better); ties keep the first."""
    order = np.lexsort((errors, times))
    keep = np.zeros(len(times), bool)
    best = np.inf
    for i in order:
        if errors[i] < best:
            keep[i] = True
            best = errors[i]
    return keep


PLOTS = {  # knob -> (file stem, title, y label, log y)
    "target_triangles": ("decimation", "Decimation budget (and max_error search)", "Hausdorff max (% of bbox diagonal)", True),
    "map_resolution": ("map_resolution", "Map resolution x bake mode", "angular normal error, mean (deg)", True),
    "samples_per_texel": ("samples_per_texel", "Samples per texel", "error vs texel-average normal, mean (deg)", True),
    "cage_distance": ("cage_distance", "Cage distance (fraction of bbox diagonal)", "see panel", True),
    "ao_rays": ("ao_rays", "Ambient-occlusion rays per texel", "mean |AO - 4096-ray AO|", True),
    "colour_transfer": ("colour_transfer", "Colour transfer: map resolution x samples per texel (curved sheet)",
                        "mean |baked - analytic| (linear RGB)", True),
    "parallax_layers": ("parallax_layers", "Parallax mode x layers (512² render)", "FLIP vs real geometry (mean)", True),
    "shadow_resolution": ("shadow_resolution", "Shadow-map resolution x PCF (512² render)", "FLIP vs Embree shadow rays, shadow-edge band", True),
    "cubemap_resolution": ("cubemap_resolution", "Cube-map resolution (vase)", "relative RMS error", True),
}
MERGE = {"max_error": "target_triangles"}  # rows plotted with another knob
ALSO_PLOT = {"cubemap_resolution": (("mirror_rel_rms", "mirror lookup (level 0)"),),  # extra metrics drawn as a series
             "ao_rays": (("png8_mean_abs", "as written (8-bit PNG)"),)}


METRIC_LABELS = {
    "hausdorff_max_pct": "Hausdorff max (% of bbox diagonal)",
    "normal_mean_deg": "normal error vs analytic, mean (deg)",
    "vs2048_mean_deg": "normal error vs 2048² bake, mean (deg)",
    "texel_mean_deg": "error vs texel-average normal, mean (deg)",
    "normal_p99_deg": "normal error vs analytic, p99 (deg)",
    "not_clean_hit_pct": "texels without a clean ray hit (%)",
    "ao_mean_abs": "AO error vs a 4096-ray bake, mean",
    "colour_mean_abs": "colour error vs analytic, mean abs (linear RGB)",
    "flip_vs_geometry": "FLIP vs real geometry (mean)",
    "flip_edge_band": "FLIP vs Embree shadow rays, edge band (mean)",
    "glossy_rel_rms": "lookup error vs traced radiance (relative RMS)",
}
LABEL_OFFSETS = [(5, 4), (5, -11), (-8, 9), (-8, -16), (12, 14), (12, -22), (-30, 4), (-30, -11), (20, 24), (20, -32)]


def plot_all(rows: list[Row], out: Path, prefix: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    written = []
    markers = "osD^v<>P*X"
    for knob, (stem, title, ylabel, logy) in PLOTS.items():
        sel = [r for r in rows if MERGE.get(r.knob, r.knob) == knob and np.isfinite(r.error)]
        if not sel:
            continue
        subjects = list(dict.fromkeys(r.subject for r in sel))
        # decimation: the budget's real trade is triangles (an engine cost), so each subject gets a
        # second panel of error against output triangles
        panels = [(sub, "time") for sub in subjects]
        if knob == "target_triangles":
            panels += [(sub, "triangles") for sub in subjects]
        nrows = 2 if len(panels) > len(subjects) else 1
        fig, axes = plt.subplots(nrows, len(subjects), figsize=(max(7.5, 5.8 * len(subjects)), 4.6 * nrows + 0.3),
                                 squeeze=False)
        for ax, (subject, xkind) in zip(axes.ravel(), panels):
            pts = [r for r in sel if r.subject == subject]
            t = np.array([r.time_s if xkind == "time" else float(r.extra["triangles"]) for r in pts])
            e = np.array([r.error for r in pts])
            keep = pareto_mask(t, e)
            e_primary = e
            series = list(dict.fromkeys(r.series for r in pts))
            colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
            for si, sname in enumerate(series):
                idx = [i for i, r in enumerate(pts) if r.series == sname]
                ax.plot(t[idx], e[idx], marker=markers[si % len(markers)], ls="-" if len(idx) > 1 else "none", lw=0.9,
                        alpha=0.9, color=colors[si % len(colors)], label=sname, ms=6, zorder=3)
            for mi, (metric, mlabel) in enumerate(ALSO_PLOT.get(knob, ())):
                idx = [i for i, r in enumerate(pts) if metric in r.extra]
                if not idx:
                    continue
                e2 = np.array([float(pts[i].extra[metric]) for i in idx])
                k2 = pareto_mask(t[idx], e2)
                ax.plot(t[idx], e2, marker="o", mfc="white", ls="--", lw=0.9, color="0.45", label=mlabel, ms=6, zorder=3)
                ax.scatter(t[idx][k2], e2[k2], s=150, facecolors="none", edgecolors="0.45", lw=1.2, ls="--", zorder=5)
                for i, y in zip(idx, e2):
                    ax.annotate(_label(pts[i]), (t[i], y), textcoords="offset points", xytext=(5, -11), fontsize=7.5,
                                color="0.45")
                e = np.concatenate([e, e2])  # for the axis limits below
            order = np.flatnonzero(keep)[np.argsort(t[keep])]
            ax.plot(t[order], e_primary[order], ls="-", lw=6, color="0.75", alpha=0.6, zorder=1, label="Pareto front",
                    solid_capstyle="round")
            ax.scatter(t[keep], e_primary[keep], s=150, facecolors="none", edgecolors="k", lw=1.4, zorder=5)
            ax.set_xscale("log")
            if logy and e.min() > 0 and e.max() / e.min() > 8:
                ax.set_yscale("log")
            span = e.max() - e.min()
            if not (logy and e.min() > 0 and e.max() / e.min() > 8):
                ax.set_ylim(min(0.0, e.min()) if e.min() >= 0 else e.min() - 0.05 * span, e.max() + 0.12 * max(span, 1e-12))
            ax.set_xlim(t.min() / 1.35, t.max() * 1.5)
            plain = FuncFormatter(lambda v, _: f"{v:g}")
            for axis, vals in ((ax.xaxis, t), (ax.yaxis, e)):
                axis.set_major_formatter(plain)
                narrow = vals.min() > 0 and vals.max() / vals.min() < 4
                axis.set_minor_formatter(FuncFormatter(
                    lambda v, _, narrow=narrow: f"{v:.2g}" if narrow or f"{v:.1e}"[0] in "25" else ""))
                if narrow:
                    axis.set_tick_params(which="minor", labelsize=7.5)
            ax.set_xlabel("time (s), median of n runs (log)" if xkind == "time" else "output triangles (log)")
            ax.set_ylabel(METRIC_LABELS.get(pts[0].metric, pts[0].metric if ylabel == "see panel" else ylabel))
            ax.set_title(subject if xkind == "time" else f"{subject}: error against triangles (no time axis)", fontsize=10)
            ax.grid(True, which="both", alpha=0.25)
            ax.legend(fontsize=7.5, loc="best", framealpha=0.85)
            # labels: the first offset that keeps clear of the labels already placed (display coordinates)
            fig.canvas.draw()
            placed = []
            for i in np.argsort(~keep, kind="stable"):
                x, y = ax.transData.transform((t[i], e_primary[i]))
                for dx, dy in LABEL_OFFSETS:
                    if all(abs(x + dx - px) > 26 or abs(y + dy - py) > 9 for px, py in placed):
                        break
                placed.append((x + dx, y + dy))
                ax.annotate(_label(pts[i]), (t[i], e_primary[i]), textcoords="offset points", xytext=(dx * 0.75, dy * 0.75),
                            fontsize=8, color="k" if keep[i] else "0.4", fontweight="bold" if keep[i] else "normal",
                            zorder=6)
        fig.suptitle(f"{title}\nerror against time; circled: Pareto front; labels: value", fontsize=10.5)
        fig.tight_layout()
        path = out / f"{prefix}_{stem}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def _label(r: Row) -> str:
    if r.knob == "max_error":
        return f"≤{r.value * 100:g}% ({r.extra.get('triangles')})"
    if r.knob == "target_triangles":
        return f"{r.value}"
    if r.knob == "parallax_layers" and r.series in ("none", "offset"):
        return r.series
    if r.knob == "shadow_resolution":
        return f"{r.value}"
    return f"{r.value}"


def write_csv(rows: list[Row], path: Path) -> None:
    extra = list(dict.fromkeys(k for r in rows for k in r.extra))
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["knob", "subject", "series", "value", "time_s", "repeats", "metric", "error", *extra])
        for r in rows:
            w.writerow([r.knob, r.subject, r.series, r.value, f"{r.time_s:.6g}", r.repeats, r.metric, f"{r.error:.6g}",
                        *[("" if r.extra.get(k) is None else _csv(r.extra[k])) for k in extra]])


def _csv(v):
    return f"{v:.6g}" if isinstance(v, float) else v


def read_csv(path: Path) -> list[Row]:
    rows = []
    with open(path) as f:
        for d in csv.DictReader(f):
            extra = {k: _num(v) for k, v in d.items()
                     if k not in ("knob", "subject", "series", "value", "time_s", "repeats", "metric", "error") and v != ""}
            rows.append(Row(d["knob"], d["subject"], d["series"], _num(d["value"]), float(d["time_s"]), int(d["repeats"]),
                            d["metric"], float(d["error"]), extra))
    return rows


def _num(v):
    for kind in (int, float):
        try:
            return kind(v)
        except ValueError:
            pass
    return v


DESCRIPTIONS = {
    "target_triangles": "`pipeline.simplify.decimate.simplify` at a fixed budget (one quadric collapse; `max_error` rows: the "
                        "budget search, one run). Hausdorff: `decimate.hausdorff` (pymeshlab, 200k samples each way), "
                        "symmetric max and mean in % of the bbox diagonal; its own time is in `hausdorff_s`.",
    "map_resolution": "`pipeline.bake.maps.bake_maps` (normal_tangent + normal_object + height; the Embree scene is built "
                      "once, outside the timing). Analytic subjects: error of the bilinearly sampled object-space map "
                      "at 40k random lo-poly surface points against the closed-form normal of the surface hit along the "
                      "lo-poly normal (mean, p99 in degrees); height error in % of the height range. Armadillo: error "
                      "against a 2048² ray bake of the same lo-poly at the same surface points. Floor: the hi-poly meshes' "
                      "own normals (vertex normals smooth over a 1-ring) differ from the analytic ones by 0.09° mean "
                      "per point on the sphere, 0.03° on the plane; differences below that are not the knob's.",
    "samples_per_texel": "Error of each baked texel against the truth normal averaged over the texel (8 x 8 sub-samples "
                         "per texel, interior texels only): what supersampling is meant to converge to. `normal_*` "
                         "columns: the point-truth error as for map_resolution (supersampling averages, so it rises there). Below "
                         "~0.1° (sphere) the ranking is the hi-poly's own normal smoothing, not the knob: the bake "
                         "at texel centres sits closer to a texel average than its 0.09° per-point floor suggests.",
    "cage_distance": "Ray mode at 256² (analytic) / 512² (armadillo); cage in fractions of the bbox diagonal (the "
                     "AssetSettings unit). Analytic: p99 angular error (a short cage misses the relief and falls back "
                     "to the closest point). Armadillo: % of texels without a clean ray hit = misses (closest-point "
                     "fallback) + far hits, whose ray hit lies more than 3x (+0.2 % of the diagonal) farther than "
                     "the nearest hi-poly surface — a wrong surface (another limb).",
    "ao_rays": "`bake_maps` with the ao map alone (the settings' ray mode, cage and ao_distance; the hi-poly's scene "
               "built once, outside the timing) on the armadillo lo-poly at 128², against a 4096-ray bake of the "
               "same texels: mean (★) and p99 absolute difference of the unoccluded fraction over the covered "
               "texels. Both read the same hits, so the difference is the rays' noise alone. `png8_mean_abs`: the "
               "same for the map rounded to the 8-bit PNG the images stage writes (its rounding alone is a "
               "quarter of a code step, 1/1020, on average).",
    "colour_transfer": "`bake_maps` with the base_color map alone (ray mode; the sheet's scene built once, outside "
                       "the timing): a gently curved sheet of 4.1M triangles (1200 vertices per unit) whose vertex "
                       "colours are an analytic field of (x, z) with a fine octave of period 1/24, baked onto the flat "
                       "unit square under it (value = map resolution, series = samples per texel). Errors are mean "
                       "|baked - analytic| over linear R, G, B. ★ `colour_mean_abs`: the map sampled bilinearly at 40k "
                       "random points of the square (where the resolution acts; `colour_p99_abs` its p99); "
                       "`texel_centre_mean_abs`: each texel against the field at its centre (at 1 spp: the sheet's own "
                       "floor, its linearly interpolated vertex colours against the field); `texel_average_mean_abs` "
                       "(up to 512²): against the field averaged over the texel (8 x 8 sub-samples), what supersampling "
                       "converges to; `source_*`: the same against the sheet's own interpolated colour instead of the "
                       "field (the bake's error alone, without the sheet's floor); `png8_mean_abs`: ★ for the map "
                       "after the 8-bit sRGB round trip of the written PNG.",
    "parallax_layers": "512² `Renderer.render` of the lo-poly with the height map (offset: one lookup; steep / POM: "
                       "the layer count), median of 7 interleaved rounds after a warm-up. FLIP (LDR, sRGB, 67 ppd) over pixels covered by "
                       "both images (eroded 2 px) against real geometry: the height field displaced into a 384² grid "
                       "with the same object-space normal map (so only the parallax uv error shows), or the brick_wall "
                       "hi-poly with its own normals (so bake and normal-map differences set a floor). `none` = normal "
                       "map only.",
    "shadow_resolution": "512² render of the armadillo lo-poly (3000 triangles) on the ground, one shadow-casting key "
                         "light, median of 7 interleaved rounds after a warm-up. Reference: ambient + visibility x direct, visibility from "
                         "one Embree ray per pixel (world position from the depth buffer) towards the light against the "
                         "same caster. ★ = mean FLIP over the pixels within 4 px of an exact shadow edge (where the knob acts); "
                         "`flip_image`: over the whole image (what the validator's flip_mean_max sees). "
                         "`wrong_visibility_pct`: lit pixels whose shadow-map visibility is off by > 0.5.",
    "cubemap_resolution": "`cubemap.bake_cubemap` + `prefilter_glossy` for the vase (its configured surroundings), "
                          "median of 3. Error: relative RMS over 4096 directions of the lookup the shader makes at the "
                          "vase's shininess (trilinear between the levels `environment_lod` picks) against traced "
                          "radiance integrated over the Phong lobe; `mirror_rel_rms`: level 0 against traced radiance.",
    "preset": "`pipeline.run.build.run_asset` on armadillo with the preset merged over its settings (one run, in-process).",
}


def on_front(rows: list[Row], row: Row) -> bool:
    """Whether ``row`` is Pareto-optimal among the rows of its knob and subject (its table's **P**)."""
    group = [r for r in rows if r.knob == row.knob and r.subject == row.subject]
    keep = pareto_mask(np.array([r.time_s for r in group]), np.array([r.error for r in group]))
    return bool(next(k for r, k in zip(group, keep) if r is row))


def md_table(rows: list[Row]) -> list[str]:
    extra = list(dict.fromkeys(k for r in rows for k in r.extra))
    head = ["subject", "series", "value", "time (s)", "n", rows[0].metric + " ★", *extra]
    out = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 3 + ["---:"] * (len(head) - 3)) + "|"]
    groups = {}
    for r in rows:
        groups.setdefault(r.subject, []).append(r)
    for subject, rs in groups.items():
        keep = pareto_mask(np.array([r.time_s for r in rs]), np.array([r.error for r in rs]))
        for r, k in zip(rs, keep):
            err = _fmt(r.error) + (" **P**" if k else "")
            out.append("| " + " | ".join([r.subject, r.series, str(r.value), f"{r.time_s:.3f}", str(r.repeats), err,
                                          *[_fmt(r.extra.get(x, "")) if x in r.extra else "" for x in extra]]) + " |")
    return out


def preset_lines(rows: list[Row]) -> list[str]:
    """The presets of pipeline/presets.py with the measured rows of each value."""
    try:
        import importlib

        import pipeline.presets as P

        importlib.reload(P)
    except ImportError:
        return ["(pipeline/presets.py does not exist yet)"]
    front = {id(r) for r in rows if on_front(rows, r)}
    out = ["| preset | setting | value | measured: time, ★ error (**P**: on its table's Pareto front) |",
           "|---|---|---|---|"]
    for name in P.PRESETS:
        bake = P.PRESETS[name]
        val = getattr(P, "VALIDATOR_PRESETS", {}).get(name, {})
        items = [(k, v) for k, v in bake.items()]
        items += [(f"scene.{k}", v) for k, v in getattr(P, "SCENE_PRESETS", {}).get(name, {}).items()]
        items += [(f"validate.{k}", v) for k, v in val.items()]
        for key, value in items:
            k = key.split(".")[-1]
            colour = [r for r in rows if r.knob == "colour_transfer" and r.value == bake.get("map_resolution")
                      and r.series == f"{bake.get('samples_per_texel', 1)} spp"]
            if k == "map_resolution":
                hits = [r for r in rows if r.knob == k and r.value == value and r.series == bake.get("bake_mode", "ray")]
                hits += colour
            elif k == "samples_per_texel":
                res = bake.get("map_resolution")
                hits = [r for r in rows if r.knob == k and r.value == value]
                near = [r for r in hits if r.series == f"{res}²"]
                hits = near or [r for r in hits if r.series == max((x.series for x in hits), key=lambda x: int(x[:-1]))] if hits else []
                hits += colour
            elif k == "ao_rays":
                hits = [r for r in rows if r.knob == k and r.value == value]
            elif k == "bake_mode":  # both modes at the preset's resolution: what the choice saves
                hits = [r for r in rows if r.knob == "map_resolution" and r.series in ("ray", "closest")
                        and r.value == bake.get("map_resolution")]
            elif k == "cage_distance":
                hits = [r for r in rows if r.knob == k and r.value == value]
            elif k == "shadow_resolution":
                hits = [r for r in rows if r.knob == "shadow_resolution" and r.value == value
                        and r.series == f"pcf{val.get('pcf_kernel', 3)}"]
            elif k == "pcf_kernel":  # every kernel at the preset's resolution
                hits = [r for r in rows if r.knob == "shadow_resolution" and r.value == val.get("shadow_resolution")]
            elif k == "parallax_layers":
                hits = [r for r in rows if r.knob == "parallax_layers" and r.value == value
                        and r.series == val.get("parallax_mode", "pom")]
            elif k == "parallax_mode":  # every mode at the preset's layer count (offset / none: one lookup)
                hits = [r for r in rows if r.knob == "parallax_layers" and r.subject == "brick_wall"
                        and (r.value == val.get("parallax_layers") or r.series in ("offset", "none"))]
            elif k == "cubemap_resolution":
                hits = [r for r in rows if r.knob == k and r.value == value]
            else:
                hits = []
            desc = "; ".join(f"{r.subject}{'' if r.series in ('budget', 'ray', 'search') else ' ' + r.series}: "
                             f"{r.time_s:.3g} s, {r.metric} {_fmt(r.error)}{' **P**' if id(r) in front else ''}"
                             for r in hits) or "—"
            out.append(f"| {name} | `{key}` | {value} | {desc} |")
    ends = [r for r in rows if r.knob == "preset"]
    if ends:
        out += ["", "End to end (`run_asset` on armadillo with the preset over its settings, one run each):", "",
                "| preset | total (s) | decimate (s) | bake (s) | images (s) | triangles | Hausdorff max (%) |",
                "|---|---:|---:|---:|---:|---:|---:|"]
        for r in ends:
            out.append(f"| {r.value} | {r.time_s:.2f} | {r.extra.get('decimate_s', 0):.2f} | {r.extra.get('bake_s', 0):.2f} | "
                       f"{r.extra.get('images_s', 0):.2f} | {r.extra.get('triangles')} | {r.error:.3f} |")
    return out


def write_md(rows: list[Row], notes: list[str], plots: list[Path], path: Path, header: dict, prefix: str) -> None:
    lines = [f"# Accuracy against time ({header['plan']} run)", "",
             f"`{header['command']}` — {header['machine']}; total {header['elapsed']:.0f} s; {header['date']}; "
             f"{header.get('load', '')} (other work on the machine makes times noisy).", "",
             *[f"Sections {', '.join(f'`{x}`' for x in u['sections'])} measured later in a run of their own (their rows "
               f"replace any of the run above): "
               f"`{u['command']}` — {u['machine']}; {u['elapsed']:.0f} s; {u['date']}; {u.get('load', '')}." + "\n"
               for u in header.get("updates", [])],
             "Every figure below was measured in one run (the rows of a re-measured section in its own). ★ = the error metric plotted and used for the Pareto "
             "front; **P** marks the Pareto-optimal settings of a subject (no other setting is both faster and more "
             "accurate). Times are medians of `n` runs.", ""]
    for knob in ["target_triangles", "max_error", "map_resolution", "samples_per_texel", "cage_distance", "ao_rays",
                 "colour_transfer", "parallax_layers",
                 "shadow_resolution", "cubemap_resolution", "preset"]:
        sel = [r for r in rows if r.knob == knob]
        if not sel:
            continue
        lines += [f"## `{knob}`", "", DESCRIPTIONS.get(knob, DESCRIPTIONS.get(MERGE.get(knob, ""), "")), ""]
        lines += md_table(sel) + [""]
        stem = PLOTS.get(MERGE.get(knob, knob), (None,))[0]
        if stem and knob not in MERGE:
            lines += [f"![{knob}]({prefix}_{stem}.png)", ""]
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    lines += ["## Presets (pipeline/presets.py)", ""] + preset_lines(rows) + [""]
    lines += readme_section(rows, prefix)
    path.write_text("\n".join(lines) + "\n")


def readme_section(rows: list[Row], prefix: str) -> list[str]:
    """A block to paste into README.md: one line per knob, plot links, presets."""
    def best(knob, subject, series=None):
        rs = [r for r in rows if r.knob == knob and r.subject == subject and (series is None or r.series == series)]
        keep = pareto_mask(np.array([r.time_s for r in rs]), np.array([r.error for r in rs])) if rs else []
        return [r for r, k in zip(rs, keep) if k]

    out = ["## README section (ready to paste)", "", "````markdown", "### Accuracy and its cost", "",
           "`lopoly bench accuracy` (about 10 minutes on 2 cores; `--quick`: about 2) sweeps every knob that trades "
           "accuracy for time — decimation budget, map resolution, bake mode, samples per texel, cage distance, "
           "ambient-occlusion rays, colour transfer (resolution x samples per texel), parallax mode and layers, shadow-map resolution and PCF, cube-map resolution — on demo assets and on "
           "analytic meshes with closed-form truth, and writes `benchmarks/results/accuracy.md` / `.csv` and one "
           "plot per knob (error against time, Pareto front circled).", "",
           "| knob | measured on | Pareto-optimal values (time → error) | plot |", "|---|---|---|---|"]
    spec = [("target_triangles", "armadillo", None, "decimation"), ("target_triangles", "brick_wall", None, "decimation"),
            ("map_resolution", "sphere", None, "map_resolution"), ("map_resolution", "armadillo", None, "map_resolution"),
            ("samples_per_texel", "sphere", None, "samples_per_texel"), ("cage_distance", "sphere", None, "cage_distance"),
            ("cage_distance", "armadillo", None, "cage_distance"), ("ao_rays", "armadillo", None, "ao_rays"),
            ("colour_transfer", "sheet", None, "colour_transfer"),
            ("parallax_layers", "heightfield", None, "parallax_layers"),
            ("parallax_layers", "brick_wall", None, "parallax_layers"), ("shadow_resolution", "armadillo", None, "shadow_resolution"),
            ("cubemap_resolution", "vase", None, "cubemap_resolution")]
    for knob, subject, series, stem in spec:
        front = best(knob, subject, series)
        if not front:
            continue
        txt = ", ".join(f"{r.value}{'' if r.series in ('budget', 'ray', 'search') or knob == 'parallax_layers' and r.series in ('none', 'offset') else ' ' + r.series}"
                        f" ({r.time_s:.2g} s → {_fmt(r.error)})" for r in sorted(front, key=lambda r: r.time_s))
        label = METRIC_LABELS.get(front[0].metric, front[0].metric)
        out.append(f"| `{knob}` | {subject}: {label} | {txt} | [plot](benchmarks/results/{prefix}_{stem}.png) |")
    out += ["", "Presets (`pipeline/presets.py`; each value picked from a measured front, the comments there cite the "
            "figures and the trade-offs; per-value table in `benchmarks/results/accuracy.md`):", ""]
    out += preset_summary(rows)
    out += ["````", ""]
    return out


def preset_summary(rows: list[Row]) -> list[str]:
    """One line per preset: its values and what they measured (a README-sized table)."""
    try:
        import importlib

        import pipeline.presets as P

        importlib.reload(P)
    except ImportError:
        return ["(pipeline/presets.py does not exist yet)"]

    def one(knob, subject, series, value):
        hit = [r for r in rows if r.knob == knob and r.subject == subject and r.series == series and r.value == value]
        return hit[0] if hit else None

    out = ["| preset | bake | armadillo `run_asset` | bake error (sphere / armadillo vs 2048²) | cube map (vase) | "
           "validator shadows (512² view) | validator parallax (brick_wall view) |",
           "|---|---|---|---|---|---|---|"]
    for name in P.PRESETS:
        b, sc, v = P.PRESETS[name], P.SCENE_PRESETS.get(name, {}), P.VALIDATOR_PRESETS.get(name, {})
        res, mode = b.get("map_resolution"), b.get("bake_mode", "ray")
        sph, arm = one("map_resolution", "sphere", mode, res), one("map_resolution", "armadillo", mode, res)
        end = [r for r in rows if r.knob == "preset" and r.value == name]
        cube = [r for r in rows if r.knob == "cubemap_resolution" and r.value == sc.get("cubemap_resolution")]
        sh = one("shadow_resolution", "armadillo", f"pcf{v.get('pcf_kernel', 3)}", v.get("shadow_resolution"))
        par = one("parallax_layers", "brick_wall", v.get("parallax_mode", "pom"), v.get("parallax_layers"))
        cells = [
            f"**{name}**",
            f"{res}², {b.get('samples_per_texel', 1)} spp, {mode}, cage {b.get('cage_distance')}",
            f"{end[0].time_s:.1f} s (bake {end[0].extra.get('bake_s', 0):.1f} s)" if end else "—",
            (f"{sph.error:.3g}° ({sph.time_s:.2g} s)" if sph else "—") + " / " +
            (f"{arm.error:.3g}° ({arm.time_s:.2g} s)" if arm else ("0 (the reference)" if res == ARMADILLO_REF_RES else "—")),
            f"{sc.get('cubemap_resolution')}²: glossy {cube[0].error:.3g}, mirror {cube[0].extra.get('mirror_rel_rms', float('nan')):.3g} "
            f"({cube[0].time_s:.2g} s)" if cube else "—",
            f"{v.get('shadow_resolution')}², PCF {v.get('pcf_kernel')}: FLIP {sh.error:.3g} ({1e3 * sh.time_s:.0f} ms)" if sh else "—",
            f"{v.get('parallax_mode')} {v.get('parallax_layers')}: FLIP {par.error:.3g} ({1e3 * par.time_s:.0f} ms)" if par else "—",
        ]
        out.append("| " + " | ".join(cells) + " |")
    out += ["", "FLIP: mean LDR-FLIP; shadows within 4 px of the exact (Embree) shadow edges, parallax against the "
            "hi-poly geometry (bake differences floor it at ~0.11). Bake error: mean angle of the sampled object-space "
            "map. Decimation is not in the presets: a larger budget is both more accurate and faster to collapse, so the "
            "budget stays a per-asset engine decision in assets.toml."]
    return out


# =============================================================================== main
def machine() -> str:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    return f"{platform.machine()}, {cores} cores, Python {platform.python_version()}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a ~2-minute subset (writes accuracy_quick*)")
    ap.add_argument("--only", nargs="+", choices=SECTIONS, metavar="SECTION", help=f"run only these ({', '.join(SECTIONS)})")
    ap.add_argument("--out", type=Path, default=RESULTS, help="output folder")
    ap.add_argument("--report-only", action="store_true", help="re-draw plots and the report from the existing CSV")
    args = ap.parse_args(argv)
    plan = QUICK if args.quick else FULL
    prefix = "accuracy_quick" if args.quick else "accuracy"
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = args.out / f"{prefix}.csv", args.out / f"{prefix}.md"
    command = "lopoly bench accuracy" + (" --quick" if args.quick else "") + (f" --only {' '.join(args.only)}" if args.only else "")
    meta_path = args.out / f"{prefix}_run.json"
    if args.report_only:
        import json

        rows = read_csv(csv_path)
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else dict(
            header=dict(plan=plan.name, command=command, machine=machine(), elapsed=float("nan"),
                        date=time.strftime("%Y-%m-%d")), notes=[])
        plots = plot_all(rows, args.out, prefix)
        write_md(rows, meta["notes"], plots, md_path, meta["header"], prefix)
        print(f"wrote {md_path} and {len(plots)} plots from {csv_path}")
        return
    sections = [s for s in plan.sections if not args.only or s in args.only]
    rec, cache = Recorder(), Cache()
    load_start = os.getloadavg()[0]
    renderer = None
    print(f"lopoly bench accuracy ({plan.name}): {', '.join(sections)}", flush=True)
    try:
        for section in sections:
            try:
                if section in ("parallax", "shadows") and renderer is None:
                    from validator.render import Renderer

                    renderer = Renderer()
                    rec.note(f"renderer: {renderer.info.get('GL_RENDERER')}")
                fn = {"decimation": lambda: bench_decimation(rec, plan, cache),
                      "bake": lambda: bench_bake(rec, plan),
                      "armadillo": lambda: bench_armadillo(rec, plan, cache),
                      "ao": lambda: bench_ao(rec, plan, cache),
                      "colour": lambda: bench_colour(rec, plan),
                      "parallax": lambda: bench_parallax(rec, plan, renderer, cache),
                      "shadows": lambda: bench_shadows(rec, plan, renderer, cache),
                      "cubemap": lambda: bench_cubemap(rec, plan, cache),
                      "presets": lambda: bench_presets(rec, plan, cache)}[section]
                t = time.perf_counter()
                fn()
                print(f"  ({section}: {time.perf_counter() - t:.1f} s)", flush=True)
            except Exception as exc:  # one broken section must not lose the others' measurements
                rec.note(f"{section}: failed with {type(exc).__name__}: {exc}")
                traceback.print_exc()
    finally:
        if renderer is not None:
            renderer.release()
    if plan.name == "quick":
        rec.note("quick run: brick_wall decimation, max_error search, the armadillo bake sweeps, the brick_wall parallax "
                 "scene and the preset builds are left out; run without --quick for them")
    elapsed = time.perf_counter() - rec.t0
    load_end = os.getloadavg()[0]
    gl = [n[len("renderer: "):] for n in rec.notes if n.startswith("renderer")]
    header = dict(plan=plan.name, command=command, machine=machine() + (f", GL {gl[0]}" if gl else ""),
                  elapsed=elapsed, date=time.strftime("%Y-%m-%d %H:%M"),
                  load=f"1-min load average {load_start:.1f} at the start, {load_end:.1f} at the end")
    notes = [n for n in rec.notes if not n.startswith("renderer")]
    import json

    rows = rec.rows
    if args.only and csv_path.exists():  # keep the other sections' results of the earlier run
        old_meta = json.loads(meta_path.read_text()) if meta_path.exists() else dict(header={}, notes=[])
        rows, notes, header = merge_run(read_csv(csv_path), old_meta, rec.rows, notes, header, sections)
    write_csv(rows, csv_path)
    plots = plot_all(rows, args.out, prefix)
    write_md(rows, notes, plots, md_path, header, prefix)
    meta_path.write_text(json.dumps(dict(header=header, notes=notes), indent=1) + "\n")
    print(f"\n{len(rec.rows)} settings in {elapsed:.0f} s -> {csv_path}, {md_path}, {len(plots)} plots")


KNOB_SECTION = {"target_triangles": "decimation", "max_error": "decimation", "ao_rays": "ao",
                "colour_transfer": "colour", "parallax_layers": "parallax", "shadow_resolution": "shadows",
                "cubemap_resolution": "cubemap", "preset": "presets"}


def section_of(row: Row) -> str | None:
    """The section that measures ``row`` (None for a knob no section names)."""
    if row.knob in ("map_resolution", "samples_per_texel", "cage_distance"):
        return "armadillo" if row.subject == "armadillo" else "bake"
    return KNOB_SECTION.get(row.knob)


def merge_run(old_rows: list[Row], old_meta: dict, new_rows: list[Row], new_notes: list[str], new_header: dict,
              sections: list[str]) -> tuple[list[Row], list[str], dict]:
    """(rows, notes, header) of an earlier run with ``sections`` re-measured: the earlier rows and
    notes of the other sections kept (in their order, the new sections' rows where theirs were, else
    at the end), the earlier header kept with this run appended to its ``updates``."""
    rows, placed = [], False
    for r in old_rows:
        if section_of(r) in sections:
            if not placed:
                rows += new_rows
                placed = True
        else:
            rows.append(r)
    if not placed:
        rows += new_rows
    notes = [n for n in old_meta.get("notes", []) if n.split(":")[0] not in sections and n not in new_notes]
    notes += new_notes
    header = dict(old_meta.get("header") or new_header)
    updates = [u for u in header.get("updates", []) if not set(u["sections"]) <= set(sections)]
    header["updates"] = updates + [dict(sections=list(sections), command=new_header["command"],
                                        machine=new_header["machine"], elapsed=new_header["elapsed"],
                                        date=new_header["date"], load=new_header.get("load", ""))]
    return rows, notes, header


if __name__ == "__main__":
    main()
