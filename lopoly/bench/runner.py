"""Run a command as a user would and measure it: wall time and peak memory of all its processes.

Used by bench_pipeline.py and bench_decimate.py for both sides (``lopoly build`` and the Blender
script, lopoly/bench/blender_lopoly.py, under a separate Blender Python).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from lopoly.bench import HERE, ROOT

BLENDER_SCRIPT = HERE / "blender_lopoly.py"
DEFAULT_BPY_PYTHON = os.environ.get("LOPOLY_BPY_PYTHON", "/tmp/bpyvenv/bin/python")
SAMPLE_INTERVAL_S = 0.2

# The wrapper child: runs the command, times it, and reports the largest resident set any of its
# (reaped) descendants reached (ru_maxrss of RUSAGE_CHILDREN, in KiB on Linux).
_WRAPPER = (
    "import json, resource, subprocess, sys, time\n"
    "cmd = json.loads(sys.argv[1])\n"
    "t = time.perf_counter()\n"
    "r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)\n"
    "dt = time.perf_counter() - t\n"
    "sys.stderr.buffer.write(r.stderr[-4000:])\n"
    "ru = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
    "print('RESULT', dt, ru.ru_maxrss, r.returncode, ru.ru_utime + ru.ru_stime, flush=True)\n"
)


@dataclass(frozen=True)
class Measured:
    """One command's run: wall seconds of the command alone, CPU seconds of all its processes,
    peak RSS in GB of its largest process (getrusage) and of all its processes together (sampled),
    exit code, the tail of its stderr."""

    wall: float
    cpu: float
    rss_max_gb: float
    rss_sum_gb: float
    returncode: int
    stderr: str


def _children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return out


def _rss_kb(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def tree_rss_kb(pid: int) -> int:
    """Resident set of the descendants of ``pid`` (not ``pid`` itself), summed, in KiB."""
    total, todo = 0, _children(pid)
    while todo:
        p = todo.pop()
        total += _rss_kb(p)
        todo += _children(p)
    return total


def measured_run(cmd: list[str], cwd: Path = ROOT, env: dict | None = None) -> Measured:
    """Run ``cmd`` in a wrapper child (see _WRAPPER) while sampling its process tree's memory."""
    proc = subprocess.Popen([sys.executable, "-c", _WRAPPER, json.dumps([str(c) for c in cmd])], cwd=cwd,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = 0
    while proc.poll() is None:
        peak = max(peak, tree_rss_kb(proc.pid))
        time.sleep(SAMPLE_INTERVAL_S)
    out, err = proc.communicate()
    line = [l for l in out.splitlines() if l.startswith("RESULT")]
    if not line:
        raise RuntimeError(f"wrapper failed: {err[-2000:]}")
    _, wall, maxrss, rc, cpu = line[0].split()
    return Measured(float(wall), float(cpu), int(maxrss) / 1e6 * 1.024, peak / 1e6 * 1.024, int(rc), err)


def find_bpy_python(path: str | None) -> str | None:
    """``path`` if it is a Python that imports bpy, else None (the caller skips the Blender side)."""
    if not path or not Path(path).exists():
        return None
    r = subprocess.run([path, "-c", "import bpy"], capture_output=True)
    return path if r.returncode == 0 else None


def run_blender(bpy_python: str, cfg: dict, tmp: Path, tag: str) -> tuple[Measured, dict]:
    """Run lopoly/bench/blender_lopoly.py on job ``cfg`` in one Blender process: (its run, its RESULT.json)."""
    job, result = tmp / f"blender_{tag}_job.json", tmp / f"blender_{tag}_result.json"
    job.write_text(json.dumps(cfg, indent=1))
    m = measured_run([bpy_python, BLENDER_SCRIPT, job, result])
    if m.returncode != 0 or not result.exists():
        raise RuntimeError(f"Blender script failed ({m.returncode}): {m.stderr[-3000:]}")
    return m, json.loads(result.read_text())
