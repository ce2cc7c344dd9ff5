"""Loading: ``load_mesh`` with the fast readers against the same call with trimesh reading the file.

Run: .venv/bin/lopoly bench load [--skip-big] [--repeat N]

The same surface in every format a scan or sculpt arrives in: binary PLY, plain OFF, OBJ with
positions only, OBJ with a UV per corner (``f v/vt``, seams included) and one material. Sizes: the
52k armadillo, its Loop subdivision (832k) and the 5.24M bumpy sphere (unless ``--skip-big``); the
files are written once into the benchmark cache (lopoly.bench.inputs.CACHE). Each measurement is
one fresh process, timed from before it imports the loader to after ``load_mesh`` returned (the
way a build's worker pays it: imports, read, hygiene), with its peak RSS; the baseline process
turns the fast readers off (``pipeline.mesh.readers.read_fast_colored`` returns None, so trimesh
reads the file, as before the fast readers). The two alternate run by run; the ratio is the
median of the pairs' baseline / ours. Both sides' cleaned meshes are compared (a digest of the
positions and faces): a table row says "same" only when every run of both agrees.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lopoly.bench import RESULTS
from lopoly.bench.inputs import CACHE, SHARED, bumpy_sphere, loop_armadillo, read_off, write_ply

REPORT = RESULTS / "bench_load.md"

# The child: load one file (fast readers on or off), print seconds, peak RSS and a digest. The peak
# is the process's own VmHWM (getrusage's ru_maxrss would also count the parent's pages at fork).
_CHILD = (
    "import hashlib, json, sys, time\n"
    "t = time.perf_counter()\n"
    "import pipeline.mesh.readers as readers\n"
    "if sys.argv[2] == 'trimesh':\n"
    "    readers.read_fast_colored = lambda *a, **k: None\n"
    "from pipeline.mesh.load import load_mesh\n"
    "mesh, _ = load_mesh(sys.argv[1], max_triangles=10 ** 9)\n"
    "dt = time.perf_counter() - t\n"
    "h = hashlib.sha1(mesh.positions.tobytes()); h.update(mesh.faces.astype('<i8').tobytes())\n"
    "hwm = next(int(x.split()[1]) for x in open('/proc/self/status') if x.startswith('VmHWM:'))\n"
    "print('RESULT', json.dumps([dt, hwm / 2 ** 20, h.hexdigest(), int(mesh.n_triangles)]), flush=True)\n"
)


def write_obj(path: Path, positions: np.ndarray, faces: np.ndarray, uvs: bool) -> Path:
    """OBJ of the mesh (``%.9g`` coordinates), written atomically; with uvs, a UV per vertex plus
    a seam: the first 1 % of the faces use UVs of their own (``f v/vt``), under one material."""
    tmp = path.with_suffix(".part")
    f1 = faces + 1
    with open(tmp, "w") as out:
        out.write("# lopoly bench load\n" + ("mtllib skin.mtl\n" if uvs else ""))
        np.savetxt(out, positions, fmt="v %.9g %.9g %.9g")
        if not uvs:
            np.savetxt(out, f1, fmt="f %d %d %d")
        else:
            uv = positions[:, :2] - positions[:, :2].min(axis=0)
            uv = uv / max(float(uv.max()), 1e-30)
            np.savetxt(out, np.concatenate([uv, [[0.25, 0.75], [0.5, 0.75], [0.75, 0.75]]]), fmt="vt %.6f %.6f")
            t = f1.copy()
            seam = max(1, len(faces) // 100)
            t[:seam] = len(positions) + 1 + np.arange(3)
            out.write("usemtl skin\n")
            np.savetxt(out, np.stack([f1[:, 0], t[:, 0], f1[:, 1], t[:, 1], f1[:, 2], t[:, 2]], 1),
                       fmt="f %d/%d %d/%d %d/%d")
    tmp.replace(path)
    return path


def write_off(path: Path, positions: np.ndarray, faces: np.ndarray) -> Path:
    tmp = path.with_suffix(".part")
    with open(tmp, "w") as out:
        out.write(f"OFF\n{len(positions)} {len(faces)} 0\n")
        np.savetxt(out, positions, fmt="%.9g %.9g %.9g")
        np.savetxt(out, np.column_stack([np.full(len(faces), 3), faces]), fmt="%d %d %d %d")
    tmp.replace(path)
    return path


def inputs(skip_big: bool, log) -> list[tuple[str, str, Path]]:
    """[(size label, format, path)]: every format of each size, written into the cache once."""
    from pipeline.mesh.readers import read_binary_ply

    sources = [("52k", "armadillo", None), ("832k", "armadillo_loop2", loop_armadillo(2))]
    if not skip_big:
        sources.append(("5.24M", "bumpy_sphere_5242880", bumpy_sphere(9)))
    out = []
    for label, stem, ply in sources:
        if ply is None:  # the shared armadillo is an OFF file: its PLY copy is written here
            v, f = read_off(SHARED / "armadillo.off")
        else:
            v, f = read_binary_ply(ply)
        files = {"PLY (binary)": ply or CACHE / f"{stem}.ply", "OFF": CACHE / f"{stem}.off",
                 "OBJ (positions)": CACHE / f"{stem}.obj", "OBJ (UVs, one material)": CACHE / f"{stem}_uv.obj"}
        t = time.perf_counter()
        made = []
        for kind, path in files.items():
            if path.exists():
                continue
            made.append(kind)
            CACHE.mkdir(parents=True, exist_ok=True)
            if kind.startswith("PLY"):
                write_ply(path, v, f)
            elif kind == "OFF":
                write_off(path, v, f)
            else:
                write_obj(path, v, f, uvs="UV" in kind)
        if made:
            log(f"{label}: wrote {', '.join(made)} in {time.perf_counter() - t:.1f} s")
        out += [(label, kind, path) for kind, path in files.items()]
    return out


def run_child(path: Path, side: str) -> tuple[float, float, str, int]:
    r = subprocess.run([sys.executable, "-c", _CHILD, str(path), side], capture_output=True, text=True)
    line = next((x for x in r.stdout.splitlines() if x.startswith("RESULT ")), None)
    if r.returncode != 0 or line is None:
        raise RuntimeError(f"loading {path.name} ({side}) failed: {r.stderr.strip().splitlines()[-1:]}")
    return tuple(json.loads(line[len("RESULT "):]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-big", action="store_true", help="no 5.24M files")
    ap.add_argument("--repeat", type=int, default=3, help="alternated pairs per file")
    ap.add_argument("--out", type=Path, default=REPORT)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    cases = inputs(args.skip_big, lambda m: print(m, flush=True))
    rows = []
    for label, kind, path in cases:
        ours, base = [], []
        for _ in range(args.repeat):
            ours.append(run_child(path, "fast"))
            base.append(run_child(path, "trimesh"))
        same = len({r[2] for r in ours + base}) == 1
        ratio = statistics.median(b[0] / o[0] for o, b in zip(ours, base))
        row = (label, kind, f"{path.stat().st_size / 1e6:.0f} MB", ours[0][3],
               f"{min(r[0] for r in ours):.2f} / {statistics.median(r[0] for r in ours):.2f} s",
               f"{min(r[0] for r in base):.2f} / {statistics.median(r[0] for r in base):.2f} s",
               f"{ratio:.2f}x", f"{max(r[1] for r in ours):.2f} / {max(r[1] for r in base):.2f} GB",
               "same" if same else "DIFFERENT")
        rows.append(row)
        print(" | ".join(map(str, row)), flush=True)
    head = ["input", "format", "file", "triangles", "ours min / median", "trimesh min / median",
            "trimesh / ours (median of pairs)", "peak RSS ours / trimesh", "cleaned mesh"]
    lines = [
        "# bench_load: load_mesh with the fast readers against trimesh reading the same file",
        "",
        f"Generated by `lopoly bench load` ({' '.join(argv if argv is not None else sys.argv[1:]) or 'defaults'}), "
        f"{time.strftime('%Y-%m-%d %H:%M')}, {platform.node()}, {time.perf_counter() - t0:.0f} s; "
        f"{args.repeat} alternated pairs of fresh processes per file. See the script's docstring.",
        "",
        "| " + " | ".join(head) + " |",
        "| " + " | ".join("---" for _ in head) + " |",
        *("| " + " | ".join(map(str, r)) + " |" for r in rows),
        "",
    ]
    old = args.out.read_text() if args.out.exists() else ""
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + ("\n" + old if old else ""))
    print(f"report: {args.out}")
    return 0 if all(r[-1] == "same" for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
