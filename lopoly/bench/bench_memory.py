"""What writing memory costs a process on this machine: pages freed long ago against pages freed
a moment ago.

Run: .venv/bin/lopoly bench memory [--mb 256] [--gaps 0,1,2,3,5] [--repeat 3] [--out FILE]
(the table also goes to benchmarks/results/bench_memory.md, latest run first)

A virtual machine whose guest reports free memory to its host (virtio free page reporting: the
kernel hands blocks of 2^page_reporting_order pages back some time after they were freed) makes
the first write to such a page a host fault: the page is backed again and zeroed by the host.
Every stage, build worker and validation process writes hundreds of MB of fresh arrays, so their
wall time depends on how long ago the machine's free memory was freed: on such a machine, a large
part of the run-to-run spread of this project's benchmarks.

Each probe sleeps for the gap, maps ``--mb`` MiB of anonymous memory (asking for transparent huge
pages, as numpy does for large arrays), writes every byte, unmaps it, then at once maps, writes
and unmaps the same size again: the first write meets memory idle for at least the gap, the
second the pages the first just freed. On bare metal both rates are the memory's write rate at
every gap.
"""
from __future__ import annotations

import argparse
import mmap
import statistics
import time
from pathlib import Path

import numpy as np

from lopoly.bench import RESULTS

REPORTING_ORDER = Path("/sys/module/page_reporting/parameters/page_reporting_order")


def write_rate(mb: int) -> float:
    """GB/s of writing every byte of a fresh ``mb`` MiB anonymous mapping (unmapped after)."""
    size = int(mb) << 20
    m = mmap.mmap(-1, size, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    try:
        if hasattr(mmap, "MADV_HUGEPAGE"):
            m.madvise(mmap.MADV_HUGEPAGE)
        view = np.frombuffer(m, dtype=np.uint8)
        t0 = time.perf_counter()
        view.fill(1)
        dt = time.perf_counter() - t0
        del view
    finally:
        m.close()
    return size / 1e9 / dt


def probe(gap: float, mb: int) -> tuple[float, float]:
    """(rate after ``gap`` seconds idle, rate right after that write's pages were freed), GB/s."""
    time.sleep(gap)
    idle = write_rate(mb)
    return idle, write_rate(mb)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=int, default=256, help="MiB written by each probe")
    ap.add_argument("--gaps", default="0,1,2,3,5", help="idle seconds before each probe, comma-separated")
    ap.add_argument("--repeat", type=int, default=3, help="probes per gap (the gaps are interleaved)")
    ap.add_argument("--out", type=Path, default=RESULTS / "bench_memory.md", help="report (latest run first)")
    args = ap.parse_args(argv)
    gaps = [float(g) for g in args.gaps.split(",")]
    order = REPORTING_ORDER.read_text().strip() if REPORTING_ORDER.is_file() else None
    lines = ["free page reporting: " + (f"on, blocks of 2^{order} pages" if order is not None else
                                       "no page_reporting module (rates should not depend on the gap)")]
    results: dict[float, list[tuple[float, float]]] = {g: [] for g in gaps}
    write_rate(args.mb)  # the first mapping of the process: not counted
    for _ in range(args.repeat):
        for g in gaps:
            results[g].append(probe(g, args.mb))
    lines.append(f"{'idle gap':>9}  {'write after the gap, GB/s':>27}  {'write of just-freed pages, GB/s':>33}")
    for g in gaps:
        idle, fresh = [r[0] for r in results[g]], [r[1] for r in results[g]]
        lines.append(f"{g:8.1f}s  {min(idle):8.2f} {statistics.median(idle):8.2f} {max(idle):8.2f}  "
                     f"{min(fresh):10.2f} {statistics.median(fresh):10.2f} {max(fresh):10.2f}")
    lines.append(f"(min / median / max of {args.repeat} probes of {args.mb} MiB each)")
    print("\n".join(lines))
    previous = args.out.read_text(encoding="utf-8") if args.out.is_file() else ""
    title = "# `lopoly bench memory`: writing fresh memory after an idle gap (latest run first)\n\n"
    run = (f"## {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC: `lopoly bench memory --mb {args.mb} "
           f"--gaps {args.gaps} --repeat {args.repeat}`\n\n```\n" + "\n".join(lines) + "\n```\n\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(title + run + previous.removeprefix(title), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
