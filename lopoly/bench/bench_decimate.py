"""Decimation quality and time against Blender's Decimate modifier, and its invariance to the mesh's scale.

    lopoly bench decimate [--bpy-python PATH] [--meshes NAME,...] [--scales 0.01,1,100]
                          [--target N] [--samples N]

Meshes (lopoly/bench/inputs.py, binary PLY made on demand): the shared armadillo, fandisk, blade and
anchor_dense (``shared_mesh_ply(name, scale)``), the 832k Loop armadillo (``loop_armadillo(2)``,
scaled copies by ``scaled_ply``), each at every --scales factor, and the 5.24M bumpy sphere
(``bumpy_sphere(9)``) at scale 1 only.

- ours: ``pipeline.mesh.load.load_mesh(path)`` then ``pipeline.simplify.decimate.simplify(hi,
  DecimateOptions(target_triangles=N)).mesh`` in this process; only the simplify call is timed
  (pymeshlab imported beforehand).
- Blender: lopoly/bench/blender_lopoly.py ("decimate" mode) in one process for every input: PLY
  import, Decimate modifier (collapse, ratio = N / input triangles, triangulated) on a copy; only
  the modifier apply is timed; the result is exported as PLY and read back here.
- Both measured with one metric (lopoly/bench/quality.py): pymeshlab symmetric Hausdorff, face
  samples both ways (--samples each), max of the two maxima and mean of the two means, as
  fractions of the input's bbox diagonal, against the input file as written.
- Scale invariance: per mesh, the spread of the max over the scales, max / min - 1 (goal <= 5 %
  for ours; Blender's printed beside it).  Two scatters are printed beside it (--no-noise skips
  both): the metric's own, our lo-poly at scale 1 measured a second time (new samples), the
  spread of the two maxima; and the input's rounding, our simplify of the scale-1 input with every
  coordinate moved by -1, 0 or +1 float32 ulp (fixed seed; a scaled float32 file differs from the
  unit one by such roundings), the spread of its max and the scale-1 max.  A spread across scales
  within those is not a scale effect.  Also printed: whether our lo-poly at each other scale is
  the scale-1 one (the same faces, and the largest distance between its vertices scaled back to
  unit size and the scale-1 ones, % of the diagonal).

Without a Python that imports bpy at --bpy-python the Blender side is skipped (said in the output).
Results: printed table and benchmarks/results/bench_decimate.md.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from lopoly.bench import RESULTS as RESULTS_DIR
from lopoly.bench import inputs, quality, runner

RESULTS = RESULTS_DIR / "bench_decimate.md"
SHARED_MESHES = ("armadillo", "fandisk", "blade", "anchor_dense")
ALL_MESHES = SHARED_MESHES + ("loop_armadillo", "bumpy_sphere")
GOAL_SPREAD = 0.05


@dataclass
class Run:
    """One mesh at one scale and both sides' results on it."""

    mesh: str
    scale: float
    path: Path
    triangles_in: int = 0
    ours: dict = field(default_factory=dict)  # triangles, max, mean, seconds (max_again, max_nudged)
    lo: tuple | None = None  # our lo-poly (positions, faces), for the comparison across scales
    blender: dict = field(default_factory=dict)

    @property
    def key(self) -> str:
        return f"{self.mesh}_x{self.scale:g}"


def input_path(mesh: str, scale: float) -> Path:
    """The PLY of ``mesh`` at ``scale`` (made on demand)."""
    if mesh in SHARED_MESHES:
        return inputs.shared_mesh_ply(mesh, scale)
    if mesh == "loop_armadillo":
        return inputs.scaled_ply(inputs.loop_armadillo(2), scale)
    if mesh == "bumpy_sphere":
        return inputs.scaled_ply(inputs.bumpy_sphere(9), scale)
    raise SystemExit(f"unknown mesh {mesh!r} (known: {', '.join(ALL_MESHES)})")


def make_runs(meshes: list[str], scales: list[float]) -> list[Run]:
    """Every mesh at every scale, except the bumpy sphere: scale 1 only."""
    runs = []
    for mesh in meshes:
        for scale in ([1.0] if mesh == "bumpy_sphere" else scales):
            runs.append(Run(mesh, scale, input_path(mesh, scale)))
    return runs


def ours(run: Run, target: int, samples: int, noise: bool, log) -> None:
    """Our simplify on the loaded mesh (timed), and its error against the input file (measured twice
    when ``noise``: the metric's own scatter)."""
    from pipeline import constants as C
    from pipeline.mesh.load import load_mesh, peek_triangle_count
    from pipeline.simplify.decimate import DecimateOptions, simplify

    limit = max(C.MAX_INPUT_TRIANGLES, peek_triangle_count(run.path) or 0)
    hi, _ = load_mesh(run.path, max_triangles=limit)
    run.triangles_in = hi.n_triangles
    t = time.perf_counter()
    lo = simplify(hi, DecimateOptions(target_triangles=target)).mesh
    seconds = time.perf_counter() - t
    ref = quality.read_mesh(run.path)
    err = quality.symmetric_hausdorff(ref, (lo.positions, lo.faces), samples)
    run.ours = dict(triangles=lo.n_triangles, seconds=seconds, **err)
    run.lo = (lo.positions, lo.faces)
    if noise:
        from pipeline.mesh import Mesh

        run.ours["max_again"] = quality.symmetric_hausdorff(ref, (lo.positions, lo.faces), samples)["max"]
        nudged = simplify(Mesh(nudged_float32(hi.positions), hi.faces), DecimateOptions(target_triangles=target)).mesh
        run.ours["max_nudged"] = quality.symmetric_hausdorff(ref, (nudged.positions, nudged.faces), samples)["max"]
    log(f"{run.key}: ours {hi.n_triangles} -> {lo.n_triangles} in {seconds:.2f} s, max {100 * err['max']:.3f} %")


def blender(runs: list[Run], bpy_python: str, target: int, samples: int, tmp: Path, log) -> str:
    """Blender's Decimate on every run in one process; errors of its exported results. Its version."""
    out = tmp / "blender"
    out.mkdir(parents=True, exist_ok=True)
    cfg = dict(mode="decimate", target_triangles=target, samples=1,
               jobs=[dict(name=r.key, input=str(r.path.resolve()), out_dir=str(out)) for r in runs])
    log(f"Blender: {len(runs)} inputs in one process")
    m, result = runner.run_blender(bpy_python, cfg, tmp, "decimate")
    log(f"Blender process: {m.wall:.1f} s for {len(runs)} inputs")
    for r, job in zip(runs, result["jobs"]):
        lo = quality.read_mesh(Path(job["lo_ply"]))
        err = quality.symmetric_hausdorff(quality.read_mesh(r.path), lo, samples)
        r.blender = dict(triangles=len(lo[1]), seconds=job["stages"]["decimate"], triangles_in=job["triangles_in"], **err)
        log(f"{r.key}: Blender {job['triangles_in']} -> {len(lo[1])} in {r.blender['seconds']:.2f} s, "
            f"max {100 * err['max']:.3f} %")
    return result["version"]


def nudged_float32(positions, seed: int = 0):
    """``positions`` as float32 with every coordinate moved by -1, 0 or +1 ulp (fixed seed), as float64."""
    import numpy as np

    x = np.asarray(positions, dtype=np.float32)
    step = np.random.default_rng(seed).integers(-1, 2, size=x.shape)
    out = np.where(step > 0, np.nextafter(x, np.float32(np.inf)), x)
    return np.where(step < 0, np.nextafter(x, np.float32(-np.inf)), out).astype(np.float64)


def same_mesh(lo, scale: float, unit_lo) -> str:
    """Whether lo (positions, faces) at ``scale`` is ``unit_lo`` scaled: "yes, <offset>" with the
    largest vertex distance after scaling back, % of unit_lo's bbox diagonal, else "no"."""
    import numpy as np

    (p, f), (p1, f1) = lo, unit_lo
    if f.shape != f1.shape or not np.array_equal(f, f1) or p.shape != p1.shape:
        return "no"
    diagonal = float(np.linalg.norm(p1.max(axis=0) - p1.min(axis=0))) or 1.0
    return f"yes, {100 * float(np.linalg.norm(p / scale - p1, axis=1).max()) / diagonal:.1g}"


# ====================================================================== report
def pct(x) -> str:
    return "-" if x is None else f"{100 * x:.4g}"


def div(a, b) -> str:
    return "-" if a is None or b is None or b == 0 else f"{a / b:.2f}"


def spread(values: list[float]) -> float | None:
    """max / min - 1 of ``values`` (None for fewer than two)."""
    return max(values) / min(values) - 1.0 if len(values) > 1 and min(values) > 0 else None


def run_table(runs: list[Run]) -> list[str]:
    rows = ["| mesh | scale | triangles in | ours out | ours max % | ours mean % | ours s | Blender out | "
            "Blender max % | Blender mean % | Blender s | max ours/Bl | mean ours/Bl | time ours/Bl |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in runs:
        o, b = r.ours, r.blender
        rows.append(f"| {r.mesh} | {r.scale:g} | {r.triangles_in:,} | {o['triangles']} | {pct(o['max'])} | {pct(o['mean'])} | "
                    f"{o['seconds']:.2f} | {b.get('triangles', '-')} | {pct(b.get('max'))} | {pct(b.get('mean'))} | "
                    f"{('%.2f' % b['seconds']) if b else '-'} | {div(o['max'], b.get('max'))} | "
                    f"{div(o['mean'], b.get('mean'))} | {div(o['seconds'], b.get('seconds'))} |")
    return rows


def spread_table(runs: list[Run]) -> list[str]:
    rows = [f"| mesh | scales | spread of ours max (goal <= {GOAL_SPREAD:.0%}) | spread of Blender max | "
            "metric scatter: ours max measured twice at scale 1, spread | input rounding: ours max with the "
            "scale-1 input nudged by 1 float32 ulp, spread | ours at the other scales the scale-1 lo-poly? "
            "(max vertex offset, % of diagonal) |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for mesh in dict.fromkeys(r.mesh for r in runs):
        mine = [r for r in runs if r.mesh == mesh]
        s_o = spread([r.ours["max"] for r in mine])
        s_b = spread([r.blender["max"] for r in mine if r.blender])
        verdict = "-" if s_o is None else f"{s_o:.2%} {'met' if s_o <= GOAL_SPREAD else 'MISSED'}"
        again = [spread([r.ours["max"], r.ours["max_again"]]) for r in mine if "max_again" in r.ours]
        nudged = [spread([r.ours["max"], r.ours["max_nudged"]]) for r in mine if "max_nudged" in r.ours]
        unit = next((r for r in mine if r.scale == 1.0 and r.lo is not None), None)
        same = "-" if unit is None else "; ".join(f"x{r.scale:g}: {same_mesh(r.lo, r.scale, unit.lo)}"
                                                   for r in mine if r is not unit and r.lo is not None) or "-"
        rows.append(f"| {mesh} | {', '.join(f'{r.scale:g}' for r in mine)} | {verdict} | {'-' if s_b is None else f'{s_b:.2%}'} | "
                    f"{f'{again[0]:.2%}' if again and again[0] is not None else '-'} | "
                    f"{f'{nudged[0]:.2%}' if nudged and nudged[0] is not None else '-'} | {same} |")
    return rows


def write_report(runs, notes, seconds) -> str:
    lines = ["# bench_decimate: our simplify against Blender's Decimate (collapse), same budget, one metric", "",
             "Generated by `lopoly bench decimate` (" + " ".join(sys.argv[1:]) + f"), {time.strftime('%Y-%m-%d %H:%M')}, "
             f"{platform.node()}, {seconds:.0f} s. Errors: symmetric Hausdorff, % of the input's bbox diagonal "
             "(pymeshlab, face samples both ways). See the script's docstring.", ""]
    lines += [f"- {n}" for n in notes] + ["", "## Per mesh and scale", ""] + run_table(runs)
    lines += ["", "## Scale invariance", ""] + spread_table(runs)
    text = "\n".join(lines) + "\n"
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bpy-python", default=runner.DEFAULT_BPY_PYTHON, help="a Python that imports bpy (Blender 5.x)")
    ap.add_argument("--meshes", default=",".join(ALL_MESHES), help=f"comma-separated, of {', '.join(ALL_MESHES)}")
    ap.add_argument("--scales", default="0.01,1,100")
    ap.add_argument("--target", type=int, default=5000, help="triangle budget")
    ap.add_argument("--samples", type=int, default=quality.SAMPLES, help="Hausdorff samples per direction")
    ap.add_argument("--no-noise", action="store_true", help="skip the second measurement of our error at scale 1")
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]

    def log(msg):
        print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", flush=True)

    import pymeshlab  # noqa: F401  (its import stays out of the first timed simplify)

    meshes = [m.strip() for m in args.meshes.split(",") if m.strip()]
    runs = make_runs(meshes, [float(s) for s in args.scales.split(",")])
    bpy_python = runner.find_bpy_python(args.bpy_python)
    notes = [f"budget {args.target} triangles; Hausdorff samples {args.samples} per direction"]
    with tempfile.TemporaryDirectory(prefix="bench_decimate_") as tmp:
        if bpy_python:
            notes.append(f"Blender {blender(runs, bpy_python, args.target, args.samples, Path(tmp), log)} via {bpy_python}")
        else:
            notes.append(f"Blender side SKIPPED: no Python importing bpy at {args.bpy_python} (pass --bpy-python)")
            log(notes[-1])
        for r in runs:
            ours(r, args.target, args.samples, not args.no_noise and r.scale == 1.0, log)
    notes.append(f"load average (1 min) at start / end: {load0:.1f} / {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
                 "(other processes' load slows both sides)")
    text = write_report(runs, notes, time.perf_counter() - t0)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
