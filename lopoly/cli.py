"""The `lopoly` command: argument parsing only; the work is in library functions."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pipeline import __version__, one_blas_thread

one_blas_thread()  # before anything loads numpy (and OpenBLAS with it)

from pipeline.errors import LopolyError  # noqa: E402

EXIT_OK, EXIT_ASSET_FAILED, EXIT_USAGE = 0, 1, 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report a command stopped by Ctrl-C


def _build(args) -> int:
    from pipeline.config import discover_jobs, load_config
    from pipeline.run.batch import BatchOptions, run_batch
    from pipeline.run.events import EventLog, chain
    from pipeline.run.progress import BuildProgress, print_summary

    config_path = args.config
    if config_path is None and Path(args.input).is_dir() and (Path(args.input) / "assets.toml").is_file():
        config_path = Path(args.input) / "assets.toml"
    config = load_config(config_path)
    jobs = discover_jobs(Path(args.input), config, args.only)
    if not jobs:
        raise LopolyError(f"no assets found in {args.input}")
    out_root = Path(args.output)
    event_log = EventLog.from_env()  # LOPOLY_EVENT_LOG: one JSON line per event, for measuring
    with BuildProgress(jobs, enabled=not args.quiet) as progress:
        manifest = run_batch(
            jobs, out_root, BatchOptions(jobs=args.jobs, timeout_s=args.timeout, force=args.force),
            chain(progress.on_event, event_log and event_log.on_event), scheduler=args.scheduler,
        )
    entries = {j.name: manifest["assets"][j.name] for j in jobs}
    failed = [name for name, e in entries.items() if e["status"] == "failed"]
    for name in failed:
        print(f"error: {entries[name]['error']['message']}", file=sys.stderr)
    warned = [name for name, e in entries.items() if e["status"] == "warning"]
    for name in warned:
        level = "error" if args.strict else "warning"
        print(f"{level}: asset '{name}' [decimate_metrics]: {'; '.join(entries[name].get('warnings', []))}",
              file=sys.stderr)
    if not args.quiet:
        print_summary(entries, out_root)
    return EXIT_ASSET_FAILED if failed or (args.strict and warned) else EXIT_OK


def _bench(args) -> int:
    """Run module lopoly.bench.bench_NAME as __main__ (benchmarks are installed with the package)."""
    import runpy

    from .bench import bench_names

    known = bench_names()
    if args.name not in known:
        raise LopolyError(f"unknown benchmark '{args.name}' (known: {', '.join(known)})")
    module = f"lopoly.bench.bench_{args.name}"
    sys.argv = [module, *args.args]  # argv[0] becomes the module's file, as for python -m
    runpy.run_module(module, run_name="__main__", alter_sys=True)
    return EXIT_OK


def _validate(args) -> int:
    """Render and judge every built asset (validator/validate.py); one stdout line per failure."""
    from validator.validate import validate_build

    report = validate_build(Path(args.output), report_dir=args.report, config=args.config, only=args.only,
                            jobs=args.jobs, spare_core=True)
    for failure in report.failures():
        print(failure.line())
    if not args.quiet:
        n_fail = sum(a.verdict != "pass" for a in report.assets.values())
        print(f"{len(report.assets) - n_fail} of {len(report.assets)} assets pass"
              + (f"; report: {Path(args.report) / 'index.html'}" if args.report else ""), file=sys.stderr)
    return EXIT_OK if report.passed else EXIT_ASSET_FAILED


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lopoly",
        description="Turn hi-poly meshes into render-ready lo-poly USD assets, and validate them by rendering.",
    )
    p.add_argument("--version", action="version", version=f"lopoly {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    b = sub.add_parser(
        "build",
        help="build lo-poly USD assets from a folder (or one file) of hi-poly meshes",
        description="Load, clean, decimate, split normals, unwrap UVs, compute MikkTSpace tangents and write "
        "OUT/<asset>/<asset>.usd plus OUT/manifest.json. Exit code 1 if any asset fails.",
    )
    b.add_argument("input", metavar="INPUT", help="folder of meshes (.obj .ply .off .stl .gltf .glb) or one mesh file")
    b.add_argument("-o", "--output", metavar="OUT", required=True, help="output folder")
    b.add_argument("--config", metavar="TOML", type=Path, help="assets.toml (default: INPUT/assets.toml if present)")
    b.add_argument("--jobs", "-j", type=int, default=max(1, os.cpu_count() or 1), metavar="N",
                   help="assets built in parallel, one worker process each (default: all cores)")
    b.add_argument("--only", nargs="+", metavar="NAME", help="build only these assets")
    b.add_argument("--timeout", type=float, default=3600.0, metavar="S", help="per-asset time limit in seconds")
    b.add_argument("--scheduler", metavar="ADDRESS",
                   help="run assets as tasks on a Dask distributed cluster (e.g. tcp://host:8786); OUT must be "
                   "a shared path every worker sees")
    b.add_argument("--force", action="store_true", help="rebuild assets whose inputs and settings are unchanged")
    b.add_argument("--strict", action="store_true",
                   help="exit 1 also when an asset was built with status 'warning' (its own metrics show a defect)")
    b.add_argument("--quiet", "-q", action="store_true", help="no progress display or summary table")
    b.set_defaults(func=_build)

    v = sub.add_parser(
        "validate",
        help="render every built asset against its hi-poly and judge it (FLIP, silhouettes, artifact detectors)",
        description="Reads OUT/manifest.json and every OUT/<asset>/<asset>.usd with its textures, renders reference "
        "(hi-poly) and candidate (lo-poly + maps) headlessly from several views, runs the artifact detectors and "
        "prints one line per failure (asset, view, artifact). Exit code 1 if any asset fails.",
    )
    v.add_argument("output", metavar="OUT", help="a build output folder (with manifest.json)")
    v.add_argument("--report", metavar="DIR", help="write DIR/index.html, DIR/report.json and the images")
    v.add_argument("--config", metavar="TOML", type=Path, help="thresholds: the [validate] table of this TOML file")
    v.add_argument("--only", nargs="+", metavar="NAME", help="validate only these assets")
    v.add_argument("--jobs", "-j", type=int, default=max(1, os.cpu_count() or 1), metavar="N",
                   help="assets validated at once, each in its own worker process with its own renderer "
                        "(default: the machine's cores)")
    v.add_argument("--quiet", "-q", action="store_true", help="no summary line")
    v.set_defaults(func=_validate)

    bench = sub.add_parser(
        "bench",
        help="run a benchmark script (build, embree, ...) and print its table",
        description="Runs lopoly/bench/bench_NAME.py; each prints measured times and ratios against a baseline "
        "measured in the same run.",
    )
    bench.add_argument("name", metavar="NAME", help="benchmark name, e.g. build, embree")
    bench.add_argument("args", nargs=argparse.REMAINDER, help="arguments passed to the benchmark")
    bench.set_defaults(func=_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    if getattr(args, "jobs", 1) is not None and getattr(args, "jobs", 1) < 1:
        parser.error("--jobs must be >= 1")
    try:
        return args.func(args)
    except LopolyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted: the manifest lists the assets finished so far; the next build resumes the rest",
              file=sys.stderr)
        return EXIT_INTERRUPTED


def run() -> None:
    """The console entry point (``lopoly``, ``python -m lopoly.cli``): main() in a process of its own.

    When main() returns, every file it wrote is closed and every process it started has been
    joined, so the process ends at once with main()'s exit code (``os._exit`` after flushing
    stdout and stderr) instead of tearing down the interpreter: unloading pxr, numba's LLVM and
    the GL driver costs a validation run a few tenths of a second and does nothing a user sees.
    In-process callers (the tests) call main() and keep their interpreter."""
    code = main()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)


if __name__ == "__main__":
    run()
