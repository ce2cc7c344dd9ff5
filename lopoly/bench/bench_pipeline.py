"""Whole job against the Blender script a user would write: wall time of the commands, per stage, memory, error.

    lopoly bench pipeline [--bpy-python PATH] [--library-only | --big-only] [--repeat N]
                          [--blender-repeat N] [--library-size N] [--samples N] [--jobs N] [--output MD]

The job: a hi-poly PLY in -> a 5,000-triangle lo-poly with UVs, a 1024^2 tangent-space normal map
and a USD file out.  Inputs (lopoly/bench/inputs.py, made on demand): (a) a library of distinct
~52k-triangle scans (the armadillo turned 7 degrees per copy), (b) one 5.24M-triangle scan
(bumpy icosphere, level 9).

- ours: ``lopoly build INPUT -o OUT --config assets.toml -q`` as a subprocess, the config setting
  only what differs from the built-in defaults or what the job fixes: target_triangles, map_resolution,
  maps = ["normal_tangent"] (the default also bakes an object-space map), and max_input_triangles
  when an input is above the default limit.  "cold": the first build of this run into a fresh OUT;
  "warm": --repeat builds with --force into the same OUT (min and median).  Per-stage times are
  the manifest's, summed over the assets (assets run --jobs at a time, so the sum can exceed the wall).
- Blender: lopoly/bench/blender_lopoly.py ("full" mode) in one process for the whole library and one
  for the big scan (each pays its start-up once), same target, resolution and map, cage extrusion =
  the pipeline's cage_distance x bbox diagonal, max ray distance twice it, margin = our uv_padding,
  crease angle = ours.  Its wall is the whole process's; its stages are timed inside the script;
  --blender-repeat runs of it, the fastest kept (min and median printed).
- Order: our cold build, then each Blender run followed by one of our warm builds (then the warm
  builds left), so that the machine's speed, which drifts by tens of percent over minutes on a
  shared VM, moves both sides of a pair alike. "paired": the median over those pairs of Blender's
  wall / our warm build's right after it; the goal's verdict is on it (min / min is printed too).
- Both: wall of the command alone (runner.measured_run), CPU of all its processes, peak RSS of its
  largest process (getrusage) and of all its processes together (sampled every 0.2 s).
- Error: both sides' shipped lo-polys (read back from their USD files) against the input, with one
  metric (lopoly/bench/quality.py: pymeshlab symmetric Hausdorff, --samples per direction).

Without a Python that imports bpy at --bpy-python, the Blender side is skipped (said in the output)
and only our side is measured.  Results: printed tables and benchmarks/results/bench_pipeline.md,
the runs' history (each run is put in front of the earlier ones, so a --library-only run keeps the
last --big-only one), or --output (written anew).
"""
from __future__ import annotations

import argparse
import os
import json
import platform
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from lopoly.bench import RESULTS as RESULTS_DIR
from lopoly.bench import inputs, quality, runner

RESULTS = RESULTS_DIR / "bench_pipeline.md"
TARGET_TRIANGLES = 5000
MAP_RESOLUTION = 1024
MAPS = ("normal_tangent",)
GOAL_SPEEDUP = 3.0
# Comparable stages: (row label, Blender script stages, our manifest stages).
STAGE_ROWS = (
    ("import / load", ("import",), ("load",)),
    ("decimate", ("decimate",), ("decimate",)),
    ("decimation error (ours only)", (), ("decimate_metrics",)),
    ("uv (Blender: smooth + Smart UV; ours: normals + uv + tangents)", ("uv",), ("normals", "uv", "tangents")),
    ("bake (ours: with the hi-poly's scene, hi_scene)", ("bake",), ("hi_scene", "bake")),
    ("save map (PNG)", ("save",), ("images",)),
    ("usd", ("usd",), ("usd",)),
    ("other (Blender: scene reset; ours: cubemap, publish)", ("reset",), ("cubemap", "publish", "config")),
)


@dataclass
class Case:
    """One input of the benchmark and everything measured on it."""

    name: str
    input: Path  # a folder (library) or one file
    files: list[Path]
    triangles: int = 0
    ours_cold: runner.Measured | None = None
    ours_warm: list[runner.Measured] = field(default_factory=list)
    ours_stages: dict = field(default_factory=dict)  # best warm run's manifest stages, summed
    ours_cold_stages: dict = field(default_factory=dict)
    blender: runner.Measured | None = None  # the fastest Blender run
    blender_walls: list = field(default_factory=list)
    pairs: list = field(default_factory=list)  # (Blender wall, our next warm build's wall)
    blender_result: dict | None = None
    blender_stages: dict = field(default_factory=dict)
    ours_out: Path | None = None  # the OUT folder of our builds
    error: dict = field(default_factory=dict)  # side -> {"max": worst, "mean": average, "per_asset": [...]}


def job_settings():
    """The pipeline's built-in settings the Blender script copies (cage, padding, crease angle)."""
    from pipeline.config import AssetSettings

    return AssetSettings()


def write_config(path: Path, max_triangles: int) -> Path:
    """assets.toml for the job: the keys the job fixes, and the input limit when an input exceeds it."""
    from pipeline import constants as C

    lines = ["[defaults]", f"target_triangles = {TARGET_TRIANGLES}", f"map_resolution = {MAP_RESOLUTION}",
             "maps = [" + ", ".join(f'"{m}"' for m in MAPS) + "]",
             "gltf = false"]  # the Blender script writes USD only: the same job on both sides
    if max_triangles > C.MAX_INPUT_TRIANGLES:
        lines.append(f"max_input_triangles = {max_triangles}")
    path.write_text("\n".join(lines) + "\n")
    return path


def ply_triangles(path: Path) -> int:
    """Face count from a PLY header."""
    with open(path, "rb") as f:
        for raw in f:
            line = raw.decode("ascii", "replace").split()
            if line[:2] == ["element", "face"]:
                return int(line[2])
            if line[:1] == ["end_header"]:
                break
    raise ValueError(f"{path}: no face element")


def sum_stages(timings: list[dict]) -> dict:
    """Stage -> seconds summed over assets (or Blender jobs)."""
    out: dict[str, float] = {}
    for t in timings:
        for k, v in t.items():
            out[k] = out.get(k, 0.0) + float(v)
    return out


def manifest_stages(out: Path, names: list[str]) -> dict:
    """Summed per-stage timings of ``names`` from OUT/manifest.json; raises if any asset failed."""
    assets = json.loads((out / "manifest.json").read_text())["assets"]
    bad = [n for n in names if assets.get(n, {}).get("status") != "ok"]
    if bad:
        raise RuntimeError(f"assets not built: {bad}: {[assets.get(n, {}).get('error') for n in bad]}")
    return sum_stages([assets[n]["timings"] for n in names])


def ours_build(case: Case, config: Path, out: Path, jobs: int | None, force: bool) -> runner.Measured:
    """One ``lopoly build`` of the case; raises when it fails."""
    cmd = [sys.executable, "-m", "lopoly.cli", "build", case.input, "-o", out, "--config", config, "-q"]
    cmd += ["--jobs", str(jobs)] if jobs else []
    cmd += ["--force"] if force else []
    m = runner.measured_run(cmd)
    if m.returncode != 0:
        raise RuntimeError(f"lopoly build failed ({m.returncode}): {m.stderr[-3000:]}")
    return m


def asset_names(out: Path, files: list[Path]) -> dict:
    """Input file -> asset name, from the manifest's input records."""
    assets = json.loads((out / "manifest.json").read_text())["assets"]
    by_input = {}
    for name, entry in assets.items():
        rec = entry.get("input")
        path = rec.get("absolute") if isinstance(rec, dict) else rec
        by_input[Path(path).resolve() if path else None] = name
    missing = [f for f in files if f.resolve() not in by_input]
    if missing:  # fall back to the stem when the manifest's input record has another shape
        return {f: f.stem for f in files}
    return {f: by_input[f.resolve()] for f in files}


def measure_case(case: Case, args, bpy_python: str | None, tmp: Path, log) -> None:
    """Our cold build, then the Blender runs each followed by one of our --repeat warm builds (the
    warm builds left after the last one); see the module docstring."""
    config = write_config(tmp / f"{case.name}_assets.toml", case.triangles)
    out = tmp / f"ours_{case.name}"
    case.ours_cold = ours_build(case, config, out, args.jobs, force=False)
    names = list(asset_names(out, case.files).values())
    case.ours_cold_stages = manifest_stages(out, names)
    case.ours_out = out
    log(f"{case.name}: lopoly cold {case.ours_cold.wall:.2f} s")
    blender = blender_runs(case, bpy_python, args.blender_repeat, tmp, log) if bpy_python else iter(())
    best = None
    for i in range(max(args.repeat, args.blender_repeat if bpy_python else 0)):
        b = next(blender, None)
        if i >= args.repeat:
            continue
        m = ours_build(case, config, out, args.jobs, force=True)
        case.ours_warm.append(m)
        if b is not None:
            case.pairs.append((b, m.wall))
        if best is None or m.wall < best:
            best, case.ours_stages = m.wall, manifest_stages(out, names)
        log(f"{case.name}: lopoly warm {i + 1}/{args.repeat} {m.wall:.2f} s")


def blender_runs(case: Case, bpy_python: str, repeat: int, tmp: Path, log):
    """The Blender script over all of the case's files in one process, ``repeat`` times, one run
    per step of the iterator (which yields its wall); the fastest run kept."""
    s = job_settings()
    out = tmp / f"blender_{case.name}"
    out.mkdir(parents=True, exist_ok=True)
    cfg = dict(mode="full", target_triangles=TARGET_TRIANGLES, resolution=MAP_RESOLUTION, cage_rel=s.cage_distance,
               max_ray_factor=2.0, island_margin=s.uv_padding / MAP_RESOLUTION, margin=s.uv_padding,
               crease_angle_deg=s.crease_angle, samples=1,
               jobs=[dict(name=f.stem, input=str(f.resolve()), out_dir=str(out)) for f in case.files])
    log(f"{case.name}: Blender script over {len(case.files)} file(s)")
    for i in range(repeat):
        m, result = runner.run_blender(bpy_python, cfg, tmp, case.name)
        case.blender_walls.append(m.wall)
        if case.blender is None or m.wall < case.blender.wall:
            case.blender, case.blender_result = m, result
            case.blender_stages = sum_stages([j["stages"] for j in result["jobs"]])
        log(f"{case.name}: Blender {i + 1}/{repeat} {m.wall:.2f} s")
        yield m.wall


def measure_error(case: Case, samples: int, log) -> None:
    """Hausdorff of each side's shipped lo-poly (its USD) against each input."""
    ours = asset_names(case.ours_out, case.files)
    per = {"ours": [], "Blender": []}
    for f in case.files:
        hi = quality.read_mesh(f)
        per["ours"].append(quality.symmetric_hausdorff(hi, quality.usd_lo_poly(case.ours_out / ours[f] / f"{ours[f]}.usd"), samples))
        if case.blender_result:
            job = next(j for j in case.blender_result["jobs"] if j["name"] == f.stem)
            lo = quality.usd_lo_poly(Path(job["usd"]))
            per["Blender"].append(dict(quality.symmetric_hausdorff(hi, lo, samples), triangles=len(lo[1])))
    for side, rows in per.items():
        if rows:
            case.error[side] = dict(max=max(r["max"] for r in rows), mean=statistics.fmean(r["mean"] for r in rows),
                                    per_asset=rows)
    log(f"{case.name}: error measured")


# ====================================================================== report
def fmt_s(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f} s"


def warm_stats(case: Case) -> tuple[float | None, float | None]:
    walls = [m.wall for m in case.ours_warm]
    return (min(walls), statistics.median(walls)) if walls else (None, None)


def paired_ratio(case: Case) -> float | None:
    """Median over the alternated pairs of Blender's wall / our warm build's wall; None without pairs."""
    return statistics.median(b / o for b, o in case.pairs) if case.pairs else None


def ratio(a: float | None, b: float | None) -> str:
    return "-" if a is None or b is None else f"{a / b:.2f}x"


def fmt_err(e: dict | None) -> str:
    return "-" if not e else f"{100 * e['max']:.3f} / {100 * e['mean']:.4f}"


def summary_table(cases: list[Case]) -> list[str]:
    """Markdown rows: walls, ratios, memory and error per case."""
    rows = ["| input | Blender wall min / median | lopoly cold | lopoly warm min / median | Blender / lopoly cold | "
            "Blender / lopoly warm min | Blender / lopoly warm, paired (goal >= 3x) | CPU Blender / ours warm | peak RSS largest process "
            "Blender / ours | peak RSS all processes (sampled) Blender / ours | Hausdorff max / mean % of diag, "
            "Blender | ours |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c in cases:
        wmin, wmed = warm_stats(c)
        b = c.blender.wall if c.blender else None
        best = min(c.ours_warm, key=lambda m: m.wall) if c.ours_warm else c.ours_cold
        paired = paired_ratio(c)
        ok = "" if paired is None else (" met" if paired >= GOAL_SPEEDUP else " MISSED")
        rows.append(
            f"| {c.name} ({len(c.files)} x {c.triangles // len(c.files):,} tri) | {fmt_s(b)} / "
            f"{fmt_s(statistics.median(c.blender_walls) if c.blender_walls else None)} | {fmt_s(c.ours_cold.wall)} | "
            f"{fmt_s(wmin)} / {fmt_s(wmed)} | {ratio(b, c.ours_cold.wall)} | {ratio(b, wmin)} | "
            f"{'-' if paired is None else f'{paired:.2f}x ({len(c.pairs)} pairs)'}{ok} | "
            f"{fmt_s(c.blender.cpu if c.blender else None)} / {fmt_s(best.cpu)} | "
            f"{(f'{c.blender.rss_max_gb:.2f}' if c.blender else '-')} / {best.rss_max_gb:.2f} GB | "
            f"{(f'{c.blender.rss_sum_gb:.2f}' if c.blender else '-')} / {best.rss_sum_gb:.2f} GB | "
            f"{fmt_err(c.error.get('Blender'))} | {fmt_err(c.error.get('ours'))} |")
    return rows


def stage_table(c: Case) -> list[str]:
    """Markdown rows: per-stage seconds, both sides, summed over the case's files."""
    rows = [f"| {c.name}: stage (summed over {len(c.files)} file(s)) | Blender | lopoly warm (best run) | lopoly cold | Blender / ours warm |",
            "| --- | --- | --- | --- | --- |"]
    for label, bl, ours in STAGE_ROWS:
        b = sum(c.blender_stages.get(k, 0.0) for k in bl) if (bl and c.blender_stages) else None
        o = sum(c.ours_stages.get(k, 0.0) for k in ours) if ours else None
        oc = sum(c.ours_cold_stages.get(k, 0.0) for k in ours) if ours else None
        rows.append(f"| {label} | {fmt_s(b)} | {fmt_s(o)} | {fmt_s(oc)} | {ratio(b, o) if b and o else '-'} |")
    if c.blender_result:
        bl_sum = sum(c.blender_stages.values())
        rows.append(f"| Blender: bpy import / process outside the loop / stages | {fmt_s(c.blender_result['bpy_import_s'])} / "
                    f"{fmt_s(c.blender.wall - c.blender_result['loop_s'])} / {fmt_s(bl_sum)} | | | |")
    wmin, _ = warm_stats(c)
    rows.append(f"| lopoly: sum of stage times / wall of the command (best warm) | | {fmt_s(sum(c.ours_stages.values()))} / "
                f"{fmt_s(wmin)} | {fmt_s(sum(c.ours_cold_stages.values()))} / {fmt_s(c.ours_cold.wall)} | |")
    return rows


def error_table(c: Case) -> list[str]:
    """Markdown rows: the error of every asset, both sides."""
    rows = [f"| {c.name}: file | Blender triangles | Blender max / mean % | ours max / mean % |", "| --- | --- | --- | --- |"]
    ours, bl = c.error.get("ours", {}).get("per_asset", []), c.error.get("Blender", {}).get("per_asset", [])
    for i, f in enumerate(c.files):
        b = bl[i] if i < len(bl) else None
        rows.append(f"| {f.name} | {b['triangles'] if b else '-'} | {fmt_err(b)} | {fmt_err(ours[i] if i < len(ours) else None)} |")
    return rows


def write_report(args, cases, notes, seconds) -> str:
    lines = ["# bench_pipeline: whole job, lopoly build against the Blender script", "",
             "Generated by `lopoly bench pipeline` (" + " ".join(sys.argv[1:]) + f"), {time.strftime('%Y-%m-%d %H:%M')}, "
             f"{platform.node()}, {seconds:.0f} s. See the script's docstring for what each figure is.", ""]
    lines += [f"- {n}" for n in notes] + ["", "## Summary", ""] + summary_table(cases)
    for c in cases:
        lines += ["", f"## Stages: {c.name}", ""] + stage_table(c) + ["", f"## Error per file: {c.name}", ""] + error_table(c)
    text = "\n".join(lines) + "\n"
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(with_history(text, out))
    return text


def with_history(text: str, out: Path) -> str:
    """What to write to ``out``: the default results file keeps the earlier runs after this one;
    any other file gets this run alone."""
    if out.resolve() != RESULTS.resolve() or not out.is_file():
        return text
    return text + "\n" + out.read_text()


# ====================================================================== main
def make_cases(args) -> list[Case]:
    cases = []
    if not args.big_only:
        lib = inputs.armadillo_library(args.library_size)
        files = sorted(lib.glob("*.ply"))[: args.library_size]
        cases.append(Case("library", lib, files, sum(ply_triangles(f) for f in files)))
    if not args.library_only:
        big = inputs.bumpy_sphere(9)
        cases.append(Case("big scan", big, [big], ply_triangles(big)))
    return cases


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bpy-python", default=runner.DEFAULT_BPY_PYTHON, help="a Python that imports bpy (Blender 5.x)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--library-only", action="store_true")
    g.add_argument("--big-only", action="store_true")
    ap.add_argument("--repeat", type=int, default=3, help="warm lopoly builds per case")
    ap.add_argument("--blender-repeat", type=int, default=1, help="Blender script runs per case (fastest kept)")
    ap.add_argument("--library-size", type=int, default=12)
    ap.add_argument("--samples", type=int, default=quality.SAMPLES, help="Hausdorff samples per direction")
    ap.add_argument("--output", default=str(RESULTS), help="markdown report (default: benchmarks/results/bench_pipeline.md)")
    ap.add_argument("--jobs", type=int, default=None, help="lopoly build --jobs (default: the CLI's)")
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    bpy_python = runner.find_bpy_python(args.bpy_python)
    notes = [f"job: {TARGET_TRIANGLES} triangles, {MAP_RESOLUTION}^2 tangent-space normal map ({', '.join(MAPS)}), USD",
             f"lopoly --jobs: {args.jobs or 'CLI default (cores)'}; warm builds: {args.repeat}; Blender runs: {args.blender_repeat}; "
             f"Hausdorff samples: {args.samples}",
             "ratios: Blender's fastest run over our cold build and over our fastest warm build, and paired: the "
             "median of Blender's wall over our warm build run right after it (runs alternate); per-stage figures "
             "from the fastest runs; CPU, RSS from the fastest runs",
             "Hausdorff of a library: the worst file's max and the files' average mean (every file in its own table)"]
    if bpy_python is None:
        notes.append(f"Blender side SKIPPED: no Python importing bpy at {args.bpy_python} (pass --bpy-python)")
    log_lines = []

    def log(msg):
        line = f"[{time.perf_counter() - t0:7.1f} s] {msg}"
        log_lines.append(line)
        print(line, flush=True)

    for n in notes:
        log(n)
    cases = make_cases(args)
    with tempfile.TemporaryDirectory(prefix="bench_pipeline_") as tmp:
        tmp = Path(tmp)
        for case in cases:
            measure_case(case, args, bpy_python, tmp, log)
            measure_error(case, args.samples, log)
        if bpy_python:
            r = cases[0].blender_result
            notes.append(f"Blender {r['version']} via {bpy_python}")
    notes.append(f"load average (1 min) at start / end: {load0:.1f} / {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
                 "(other processes' load slows both sides)")
    text = write_report(args, cases, notes, time.perf_counter() - t0)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
