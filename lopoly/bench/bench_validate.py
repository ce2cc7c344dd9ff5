"""Per-asset validation time on llvmpipe at 512² with each asset's effects, and what effect selection saves.

Run: .venv/bin/lopoly bench validate OUT [--size 512] [--only NAME ...] [--no-cold]
     .venv/bin/lopoly bench validate OUT --fresh N [--idle S] [--only NAME ...]
     (or .venv/bin/python -m lopoly.bench.bench_validate OUT ...)

``--fresh N``: instead, each asset's wall time as a user meets it, ``lopoly validate OUT --only
NAME -q`` in a fresh process (imports, GL context, compiled-kernel and shader-cache loads, the
spare-core helper; the disk caches as they are), N rounds over the assets in turn so that a
slower phase of the machine hits every asset alike; per asset min / median / max and how many
runs took at most 3 s (the goal of a cold validation). ``--idle S``: each run starts after S
seconds with nothing running. On a VM that hands freed memory back to its host (README, "This
machine's memory"; ``lopoly bench memory``) runs back to back (the default, 0) reuse the memory the
run before freed, while S >= 3 gives every run the memory an otherwise idle machine has: the time
of a validation started on its own.

For every asset of the build OUT, in one process with one Renderer:

- cold: the first validation, with an empty reference cache (the hi-poly is loaded and its
  crease-split normals computed) and shaders compiled on first use;
- warm: validated again (reference from the cache, every shader variant compiled) — the
  steady-state cost per asset, which is what the 3 s goal is about;
- all-on: validated again (warm) with ``effect_selection = "all"``: every effect the data
  supports, in every render — the cost of not choosing effects.

warm and all-on runs alternate ``--repeat`` times (default 2) and the best of each is reported:
other processes on a shared machine slow both alike.

Per asset the table gives those three wall times, the effects used / supported, the per-frame
cost measured by the validator itself (chosen vs all on one view) and the whole-validation time
the selection saved (all-on minus warm). Breakdown columns: reference, render, FLIP, the rest.
No report images are written (report writing is separate: ~0.05 s per image).
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from validator.render import Renderer
from validator.thresholds import ValidateConfig
from validator.validate import validate_asset


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="a build output folder")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--only", nargs="+", metavar="NAME")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold run (use the existing reference cache)")
    ap.add_argument("--repeat", type=int, default=2, help="warm and all-on runs, alternated; the best of each")
    ap.add_argument("--fresh", type=int, default=0, metavar="N",
                    help="time N rounds of `lopoly validate OUT --only NAME -q`, each in a fresh process, instead")
    ap.add_argument("--idle", type=float, default=0.0, metavar="S",
                    help="with --fresh: seconds of idle before each run (default 0: back to back)")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    a = ap.parse_args(argv)

    manifest = json.loads((a.out / "manifest.json").read_text())["assets"]
    names = sorted(n for n, e in manifest.items() if e.get("status") == "ok" and (not a.only or n in a.only))
    if a.fresh > 0:
        rows = fresh_process_times(a.out, names, a.fresh, a.idle)
        if a.json:
            a.json.write_text(json.dumps(rows, indent=1))
        return
    rows = []
    with tempfile.TemporaryDirectory() as cache, Renderer() as r:
        r.ctx.__enter__()
        base = ValidateConfig(size=a.size, cache_dir="" if a.no_cold else cache)
        info = r.info
        print(f"renderer: {info.get('GL_RENDERER')} | size {a.size}² | views "
              f"{', '.join(f'{v.name} ({v.elevation:g} deg)' for v in base.views)}")
        for name in names:
            entry = manifest[name]
            runs = {}
            if not a.no_cold:
                runs["cold"] = validate_asset(a.out, name, entry, r, base)
            for _ in range(max(1, a.repeat)):  # alternated, so load from other processes hits both alike
                for key, cfg in (("warm", base), ("all", replace(base, effect_selection="all"))):
                    rep = validate_asset(a.out, name, entry, r, cfg)
                    if key not in runs or rep.timings["total"] < runs[key].timings["total"]:
                        runs[key] = rep
            w = runs["warm"]
            t = w.timings
            row = {
                "asset": name,
                "triangles": entry.get("triangles", {}),
                "verdict": w.verdict,
                "cold_s": runs["cold"].timings["total"] if "cold" in runs else None,
                "warm_s": t["total"],
                "all_on_s": runs["all"].timings["total"],
                "saved_s": round(runs["all"].timings["total"] - t["total"], 3),
                "used": w.effects.get("used", []),
                "supported": w.effects.get("supported", []),
                "frame_ms": w.effects.get("cost_ms", {}),
                "reference_s": t.get("reference", 0.0),
                "cold_reference_s": runs["cold"].timings.get("reference", 0.0) if "cold" in runs else None,
                "render_s": t.get("render", 0.0),
                "flip_s": t.get("flip", 0.0),
            }
            row["other_s"] = round(row["warm_s"] - row["reference_s"] - row["render_s"] - row["flip_s"], 3)
            rows.append(row)
        r.ctx.__exit__(None, None, None)

    hdr = (f"{'asset':11s} {'tris in/out':>15s} {'cold s':>7s} {'warm s':>7s} {'all-on s':>8s} {'saved s':>7s} "
           f"{'frame ms chosen/all':>20s}  {'ref':>5s} {'render':>6s} {'flip':>5s} {'other':>5s}  effects used (supported)")
    print(hdr)
    print("-" * len(hdr))
    for row in rows:
        tri = row["triangles"]
        fm = row["frame_ms"]
        frame = (f"{fm.get('chosen_ms'):.0f}/{fm.get('all_ms'):.0f}" if fm.get("all_ms") is not None else "= (all used)")
        cold = f"{row['cold_s']:.2f}" if row["cold_s"] is not None else "-"
        print(f"{row['asset']:11s} {str(tri.get('input', '?')) + '/' + str(tri.get('output', '?')):>15s} {cold:>7s} "
              f"{row['warm_s']:7.2f} {row['all_on_s']:8.2f} {row['saved_s']:7.2f} {frame:>20s}  "
              f"{row['reference_s']:5.2f} {row['render_s']:6.2f} {row['flip_s']:5.2f} {row['other_s']:5.2f}  "
              f"{', '.join(row['used'])} ({', '.join(row['supported'])})")
    warm = [row["warm_s"] for row in rows]
    print(f"\nwarm per asset: max {max(warm):.2f} s, mean {sum(warm) / len(warm):.2f} s (goal <= 3 s); "
          f"effect selection saved {sum(r_['saved_s'] for r_ in rows):.2f} s over {len(rows)} assets")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))


COLD_GOAL_S = 3.0  # issue 16: a cold validation of one asset


def fresh_process_times(out: Path, names: list[str], rounds: int, idle: float = 0.0) -> list[dict]:
    """Wall seconds of ``lopoly validate OUT --only NAME -q`` per asset, each run a fresh process
    started after ``idle`` seconds of sleep (not timed), ``rounds`` rounds over ``names`` in turn;
    prints the table and returns its rows."""
    walls: dict[str, list[float]] = {n: [] for n in names}
    verdicts: dict[str, set[int]] = {n: set() for n in names}
    for _ in range(rounds):
        for name in names:
            time.sleep(idle)
            t0 = time.perf_counter()
            done = subprocess.run([sys.executable, "-m", "lopoly.cli", "validate", str(out), "--only", name, "-q"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            walls[name].append(time.perf_counter() - t0)
            verdicts[name].add(done.returncode)
    print(f"{'asset':11s} {'min s':>6s} {'median s':>8s} {'max s':>6s}  runs <= {COLD_GOAL_S:g} s  exit codes")
    rows = []
    for name in names:
        w = walls[name]
        rows.append({"asset": name, "walls_s": [round(x, 3) for x in w], "exit_codes": sorted(verdicts[name])})
        print(f"{name:11s} {min(w):6.2f} {statistics.median(w):8.2f} {max(w):6.2f}  "
              f"{sum(x <= COLD_GOAL_S for x in w):>3d} of {len(w):<3d}  {sorted(verdicts[name])}")
    every = [x for n in names for x in walls[n]]
    print(f"\nfresh-process validation, {len(every)} runs{f' each after {idle:g} s idle' if idle else ''}: "
          f"median {statistics.median(every):.2f} s, {sum(x <= COLD_GOAL_S for x in every)} of {len(every)} "
          f"at most {COLD_GOAL_S:g} s")
    return rows


if __name__ == "__main__":
    main()
