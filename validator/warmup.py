"""`python -m validator.warmup`: the set-up's warm-up: pipeline.run.warmup's generated assets built
(the bake's numba kernels compiled and cached), then validated with one renderer, so that the GL
driver compiles the validator's shader variants for their effects and keeps them in its on-disk
shader cache (Mesa's, under ``XDG_CACHE_HOME`` or ``~/.cache``). llvmpipe compiles a fragment
shader variant at its first draw; without the cache the first validation after set-up paid for
every one of them. scripts/setup.sh runs this after installing, and again when the kernels, the
shaders or the renderer change.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def validate_build_once(out: Path) -> dict:
    """Validate a build with one renderer: {"validated": {asset: verdict}, "shader_programs": count}.
    The verdicts are whatever the validator finds in the warm-up's small assets; a detector that
    raised is an error (a warm-up that did not draw has not compiled its shaders)."""
    from .render import Renderer
    from .validate import validate_build

    renderer = Renderer()
    try:
        report = validate_build(out, renderer=renderer)
        programs = renderer.compile_count
    finally:
        renderer.release()
    broken = [f"{n}: {f.message}" for n, a in report.assets.items() for f in a.findings if f.artifact == "detector_error"]
    if broken:
        raise RuntimeError("warm-up validation failed: " + "; ".join(broken))
    return {"validated": {n: a.verdict for n, a in report.assets.items()}, "shader_programs": programs}


def main(argv: list[str] | None = None) -> int:
    from pipeline.run.warmup import warm_up

    p = argparse.ArgumentParser(prog="python -m validator.warmup", description=__doc__.splitlines()[0])
    p.add_argument("--jobs", type=int, default=1, help="assets built at once (default 1: each kernel compiled once)")
    p.add_argument("--keep", type=Path, metavar="DIR", help="build in DIR and keep it (default: a temporary folder)")
    args = p.parse_args(argv)
    result = warm_up(args.keep, args.jobs, after=validate_build_once)
    print(f"lopoly warm-up: {len(result['assets'])} assets built and validated in {result['seconds']:.1f} s; numba "
          f"kernels and {result['shader_programs']} validator shader programs cached", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
