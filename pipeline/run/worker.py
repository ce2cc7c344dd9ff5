"""`python -m pipeline.run.worker`: build one asset in a fresh interpreter.

Reads a pickled (AssetJob, out_root) from stdin; writes "stage NAME" lines while
it works and a final "done <manifest entry as JSON>" line to stdout.
"""
from __future__ import annotations

import json
import os
import pickle
import sys
from pathlib import Path

from .. import one_blas_thread

one_blas_thread()  # before the job's unpickling imports numpy (and OpenBLAS with it)


def main() -> None:
    job, out_root = pickle.loads(sys.stdin.buffer.read())
    out = os.fdopen(os.dup(sys.stdout.fileno()), "w", buffering=1)  # line-buffered: a crash keeps the last stage
    sys.stdout = sys.stderr  # library chatter must not corrupt the protocol

    from ..compute.allocator import keep_freed_memory
    from .build import run_asset

    keep_freed_memory()

    entry = run_asset(job, Path(out_root), on_stage=lambda name: print(f"stage {name}", file=out, flush=True))
    print("done " + json.dumps(entry), file=out, flush=True)


if __name__ == "__main__":
    main()
