"""Does Blender 5 open what lopoly delivers? Every asset of a build, its USD and each of its .glb files
imported into Blender, and what Blender made of them compared with what the build says.

A verification script, not a CI test: it needs PyPI ``bpy`` (Blender 5.x as a module) in a SEPARATE
virtualenv (bpy pins its own Python and numpy)::

    python3 -m venv /tmp/bpyvenv && /tmp/bpyvenv/bin/pip install bpy
    lopoly build assets_in -o OUT
    .venv/bin/python -m lopoly.bench.check_blender_import OUT --bpy-python /tmp/bpyvenv/bin/python

Blender's side (this file run by the bpy Python with ``--blender-side JOB.json RESULT.json``) imports
each file into an empty scene (``wm.usd_import``, ``import_scene.gltf``) and reports, per file: the
mesh objects, their triangles, UV layers, whether a material's node tree reaches an image through a
Normal Map node, the images it loaded, and the world bounding box in meters. Ours checks, per file:
- the triangles are the LOD's (the USD: its selected variant, LOD0; a .glb: its LOD);
- the bounding box matches the build's within 1e-4 of the diagonal (lopoly writes Y up; Blender is Z
  up, so ours is turned (x, y, z) -> (x, -z, y) before the comparison);
- a UV layer, and the normal map reached through a Normal Map node, every image loaded.

Prints a table per file and writes benchmarks/results/blender_import.md.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEFAULT_BPY_PYTHON = os.environ.get("LOPOLY_BPY_PYTHON", "/tmp/bpyvenv/bin/python")
BBOX_TOLERANCE = 1e-4  # of the bbox diagonal


# ---------------------------------------------------------------- Blender side (runs under bpy's Python)
def blender_side(job_path: str, result_path: str) -> None:
    import bpy  # first: it puts Blender's own modules (addon_utils, mathutils) on the path
    import addon_utils
    from mathutils import Vector

    addon_utils.enable("io_scene_gltf2")
    out = []
    for item in json.loads(Path(job_path).read_text()):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        t0 = time.perf_counter()
        if item["kind"] == "usd":
            status = bpy.ops.wm.usd_import(filepath=item["path"])
        else:
            status = bpy.ops.import_scene.gltf(filepath=item["path"])
        seconds = time.perf_counter() - t0
        meshes = [ob for ob in bpy.context.scene.objects if ob.type == "MESH"]
        lo, hi = [float("inf")] * 3, [float("-inf")] * 3
        triangles, uv_layers, normal_mapped, images = 0, 0, False, set()
        for ob in meshes:
            mesh = ob.data
            mesh.calc_loop_triangles()
            triangles += len(mesh.loop_triangles)
            uv_layers = max(uv_layers, len(mesh.uv_layers))
            for corner in ob.bound_box:
                w = ob.matrix_world @ Vector(corner)
                lo, hi = [min(a, b) for a, b in zip(lo, w)], [max(a, b) for a, b in zip(hi, w)]
            for slot in ob.material_slots:
                tree = slot.material.node_tree if slot.material and slot.material.use_nodes else None
                for node in tree.nodes if tree else ():
                    if node.type == "TEX_IMAGE" and node.image is not None:
                        images.add((node.image.name, bool(node.image.has_data or node.image.size[0] > 0)))
                    if node.type == "NORMAL_MAP" and node.inputs["Color"].is_linked:
                        normal_mapped = True
        out.append(dict(item, status=sorted(status), seconds=seconds, objects=len(meshes), triangles=triangles,
                        uv_layers=uv_layers, normal_mapped=normal_mapped,
                        images=[{"name": n, "loaded": ok} for n, ok in sorted(images)], bbox=[lo, hi]))
    Path(result_path).write_text(json.dumps(out))


# ---------------------------------------------------------------- our side
def files_of(out: Path) -> list[dict]:
    """One job item per file to import: the USD and every .glb of each built asset, with what the build
    says of it (triangles, bbox in meters, Y up)."""
    from pipeline.export.usd import read_asset_usd

    manifest = json.loads((out / "manifest.json").read_text())
    items = []
    for name, entry in sorted(manifest["assets"].items()):
        if entry.get("status") not in ("ok", "warning"):
            continue
        usd = read_asset_usd(out / entry["output"])
        points = (usd["points"].astype(float) + usd["translate"]) * usd["meters_per_unit"]
        bbox = [points.min(axis=0).tolist(), points.max(axis=0).tolist()]
        lods = entry.get("lods") or [{"triangles": entry["triangles"]["output"], "files": {}}]
        items.append(dict(asset=name, kind="usd", path=str((out / entry["output"]).resolve()),
                          triangles=lods[0]["triangles"], bbox_ours=bbox, lod=0))
        for i, lod in enumerate(lods):  # the manifest's per-LOD files are relative to OUT
            glb = (lod.get("files") or {}).get("gltf")
            if glb:
                items.append(dict(asset=name, kind="glb", path=str((out / glb).resolve()),
                                  triangles=lod["triangles"], bbox_ours=bbox if i == 0 else None, lod=i))
    return items


def judge(item: dict) -> list[str]:
    """What is wrong with one imported file (empty: Blender shows what the build says)."""
    wrong = []
    if item["status"] != ["FINISHED"]:
        wrong.append(f"import {item['status']}")
    if item["triangles"] != item["triangles_expected"]:
        wrong.append(f"{item['triangles']} triangles, expected {item['triangles_expected']}")
    if item["uv_layers"] < 1:
        wrong.append("no UV layer")
    if not item["normal_mapped"]:
        wrong.append("no Normal Map node fed by an image")
    if any(not im["loaded"] for im in item["images"]):
        wrong.append("an image did not load: " + ", ".join(im["name"] for im in item["images"] if not im["loaded"]))
    if item.get("bbox_ours"):
        (lo, hi), (blo, bhi) = item["bbox_ours"], item["bbox"]
        turn = lambda p: (p[0], -p[2], p[1])  # noqa: E731  Y up -> Z up
        a, b = turn(lo), turn(hi)
        want_lo, want_hi = [min(x, y) for x, y in zip(a, b)], [max(x, y) for x, y in zip(a, b)]
        diag = sum((y - x) ** 2 for x, y in zip(want_lo, want_hi)) ** 0.5
        off = max(max(abs(x - y) for x, y in zip(want_lo, blo)), max(abs(x - y) for x, y in zip(want_hi, bhi)))
        item["bbox_error"] = off / diag
        if off > BBOX_TOLERANCE * diag:
            wrong.append(f"bounds off by {off / diag:.2e} of the diagonal")
    return wrong


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path, help="a lopoly build's output folder (with manifest.json)")
    ap.add_argument("--bpy-python", default=DEFAULT_BPY_PYTHON)
    ap.add_argument("--results", type=Path, default=None, help="markdown report (default benchmarks/results/blender_import.md)")
    ap.add_argument("--blender-side", nargs=2, metavar=("JOB", "RESULT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.blender_side:
        blender_side(*args.blender_side)
        return 0
    if not Path(args.bpy_python).exists():
        print(f"skipped: no Python with bpy at {args.bpy_python} (--bpy-python)")
        return 0
    items = files_of(args.out)
    with tempfile.TemporaryDirectory() as tmp:
        job, result = Path(tmp) / "job.json", Path(tmp) / "result.json"
        job.write_text(json.dumps(items))
        run = subprocess.run([args.bpy_python, __file__, str(args.out), "--blender-side", str(job), str(result)],
                             capture_output=True, text=True)
        if run.returncode != 0 or not result.exists():
            print(run.stdout[-2000:], run.stderr[-4000:], sep="\n")
            return 1
        imported = json.loads(result.read_text())
    bl_version = subprocess.run([args.bpy_python, "-c", "import bpy; print(bpy.app.version_string)"],
                                capture_output=True, text=True).stdout.strip().splitlines()[-1:]
    rows, failures = [], 0
    for want, got in zip(items, imported):
        got["triangles_expected"] = want["triangles"]
        wrong = judge(got)
        failures += bool(wrong)
        rows.append(f"| {want['asset']} | {want['kind']} LOD{want['lod']} | {got['objects']} | {got['triangles']} / "
                    f"{want['triangles']} | {got['uv_layers']} | {'yes' if got['normal_mapped'] else 'no'} | "
                    f"{len(got['images'])} | {got.get('bbox_error', float('nan')):.1e} | {got['seconds']:.2f} | "
                    f"{'; '.join(wrong) or 'ok'} |")
    lines = [f"# Blender {bl_version[0] if bl_version else '?'} imports of `{args.out}`", "",
             f"Generated by `python -m lopoly.bench.check_blender_import {args.out} --bpy-python {args.bpy_python}`, "
             f"{time.strftime('%Y-%m-%d %H:%M')}. See the script's docstring for each check.", "",
             "| asset | file | mesh objects | triangles Blender / build | UV layers | normal map wired | images "
             "| bbox error (of diagonal) | import s | verdict |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |", *rows, "",
             f"{len(items) - failures} of {len(items)} files imported as the build says."]
    report = "\n".join(lines) + "\n"
    print(report)
    from lopoly.bench import RESULTS

    path = args.results or RESULTS / "blender_import.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(report)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
