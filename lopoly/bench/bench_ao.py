"""Ambient occlusion against Blender 5 Cycles' AO bake, at equal noise (#17).

    lopoly bench ao [--bpy-python PATH] [--levels 2] [--resolution 1024] [--rays 64]
                    [--cycles-samples 16,32,64,128,256] [--probes 20000] [--reference-rays 4096]

The job: the armadillo Loop-subdivided ``--levels`` times (2: 832k triangles, inputs.loop_armadillo)
baked onto its 5000-triangle lo-poly (our decimation, crease-split normals, xatlas layout at
``--resolution``): an ambient-occlusion map with rays reaching ``ao_distance`` x the hi-poly's
diagonal (the setting's default), selected-to-active from the lo-poly's cage as the normal bake does.

- ours: the bake stage as a build runs it (bake.prepare_hi_poly: the hi-poly's scene; bake_maps with
  maps = ("ao",), 1 sample per texel at its centre, ``--rays`` rays), timed end to end.
- Blender (this file under the bpy Python, ``--blender-side``): the same hi and lo meshes (the lo
  with our corner normals and uvs), Cycles on the CPU, bake type AO, selected to active with our
  cage, the world's AO distance = ours, adaptive sampling and denoising off, a 0.01-texel box
  pixel filter (its samples at the texel centre, as ours); the lo-poly is hidden from shadow and
  diffuse rays (it lies inside the hi-poly's surface and would occlude everything). Each
  ``--cycles-samples`` count is baked once, only the ``bpy.ops.object.bake`` call timed.
- reference: at ``--probes`` random covered texel centres, the hi-poly point our cage ray finds and
  ``--reference-rays`` rays of our sampler there (surface_maps.ao_values).
- error: mean |map - reference| over the probes (texels Blender's cage ray missed are left out of
  both sides' means). Equal noise: the fewest Cycles samples whose error is at most ours; the speed
  ratio is Blender's bake call at that count over our whole stage (goal >= 5x).

Without a Python that imports bpy at --bpy-python the Blender side is skipped (said in the output).
Results: printed table and benchmarks/results/bench_ao.md.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DEFAULT_BPY_PYTHON = os.environ.get("LOPOLY_BPY_PYTHON", "/tmp/bpyvenv/bin/python")
GOAL = 5.0


# ---------------------------------------------------------------- Blender side (runs under bpy's Python)
def blender_side(inp: str, outp: str) -> None:
    import bpy

    d = np.load(inp)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.pixel_filter_type = "BOX"
    scene.cycles.filter_width = 0.01
    world = bpy.data.worlds.new("world")
    scene.world = world
    world.light_settings.distance = float(d["reach"])

    sys.path.insert(0, str(Path(__file__).resolve().parent))  # run by path: the sibling Blender-side module
    from blender_bake import make_mesh

    def mesh(name, verts, faces, corner_normals=None, uvs=None):
        """blender_bake.make_mesh's mesh, with a uv layer when given, as an object of the scene."""
        me = make_mesh(bpy, name, verts, faces, corner_normals)
        if uvs is not None:
            layer = me.uv_layers.new(name="UV")
            me.uv_layers[layer.name].data.foreach_set("uv", np.ascontiguousarray(uvs, dtype=np.float32).ravel())
        ob = bpy.data.objects.new(name, me)
        scene.collection.objects.link(ob)
        return ob

    hi = mesh("hi", d["hi_verts"], d["hi_faces"])
    lo = mesh("lo", d["lo_verts"], d["lo_faces"], d["lo_corner_normals"], d["lo_uvs"])
    lo.visible_shadow = False
    lo.visible_diffuse = False
    res = int(d["resolution"])
    mat = bpy.data.materials.new("bake")
    if mat.node_tree is None:
        mat.use_nodes = True
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    img = bpy.data.images.new("ao", res, res, alpha=False, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    tex.image = img
    mat.node_tree.nodes.active = tex
    lo.data.materials.append(mat)
    for ob in scene.objects:
        ob.select_set(False)
    hi.select_set(True)
    lo.select_set(True)
    bpy.context.view_layer.objects.active = lo
    out = {"version": bpy.app.version_string}
    for samples in [int(s) for s in d["samples"]]:
        scene.cycles.samples = samples
        t0 = time.perf_counter()
        result = bpy.ops.object.bake(type="AO", use_selected_to_active=True, use_cage=False,
                                     cage_extrusion=float(d["cage"]), max_ray_distance=float(d["max_ray"]),
                                     margin=0, target="IMAGE_TEXTURES", use_clear=True)
        seconds = time.perf_counter() - t0
        if "FINISHED" not in result:
            raise RuntimeError(f"bake returned {result}")
        px = np.empty(res * res * 4, dtype=np.float32)
        img.pixels.foreach_get(px)
        out[f"image_{samples}"] = px.reshape(res, res, 4)[::-1, :, 0].copy()  # row 0 = top, as ours
        out[f"seconds_{samples}"] = seconds
    np.savez(outp, **{k: np.asarray(v) for k, v in out.items()})


# ---------------------------------------------------------------- our side
def prepare(levels: int, resolution: int, target: int = 5000):
    """(hi, lo, lo corner normals, lo corner uvs, tangents, settings) of the job."""
    from lopoly.bench import inputs
    from pipeline.config import AssetSettings
    from pipeline.mesh.load import load_mesh
    from pipeline.simplify.decimate import DecimateOptions, simplify
    from pipeline.surface.normals import NormalsOptions, corner_normals
    from pipeline.surface.tangents import mikktspace_tangents
    from pipeline.surface.uv import UVOptions, unwrap

    s = AssetSettings()
    hi = load_mesh(inputs.loop_armadillo(levels), max_triangles=10 ** 9)[0]
    lo = simplify(hi, DecimateOptions(target_triangles=target)).mesh
    cn = corner_normals(lo, NormalsOptions(s.crease_angle))
    layout = unwrap(lo.positions, lo.faces, cn.normals, UVOptions(resolution, s.uv_padding), cn.face_region)
    tangents = mikktspace_tangents(lo.positions[lo.faces], cn.normals, layout.corner_uvs)
    return hi, lo, cn.normals, layout.corner_uvs, tangents, s


def ours(hi, lo, normals, uvs, tangents, s, resolution: int, rays: int):
    """(seconds of the bake stage, the AO map (res, res), the hi-poly bake object, cage, reach)."""
    from pipeline.bake.maps import BakeOptions, LoPolySurface, bake_maps, prepare_hi_poly

    surface = LoPolySurface(lo.positions[lo.faces], normals, uvs, tangents)
    t0 = time.perf_counter()
    hb = prepare_hi_poly(hi.positions, hi.faces, s.crease_angle, None, None)
    cage, reach = s.cage_distance * hb.bbox_diagonal, s.ao_distance * hb.bbox_diagonal
    options = BakeOptions(resolution=resolution, samples_per_texel=1, mode="ray", cage_distance=cage,
                          padding=s.uv_padding, maps=("ao",), ao_rays=rays, ao_distance=reach)
    baked = bake_maps(surface, hb.scene, hb.normals, options, hi_positions=hb.positions, hi_faces=hb.faces)
    return time.perf_counter() - t0, np.asarray(baked.ao), hb, cage, reach


def reference(hb, lo, normals, uvs, resolution: int, cage: float, reach: float, probes: int, rays: int):
    """(rows, cols, AO) at ``probes`` random covered texel centres: our cage ray's hit, ``rays`` rays."""
    from pipeline import constants as C
    from pipeline.bake.surface_maps import ao_values
    from pipeline.bake.texels import rasterize_uv

    samples = rasterize_uv(uvs, resolution, 1)
    keep = np.flatnonzero(~np.asarray(samples.snapped))
    pick = np.random.default_rng(7).choice(keep, size=min(probes, keep.size), replace=False)
    tri, bary = np.asarray(samples.triangle)[pick], np.asarray(samples.bary)[pick]
    corners = lo.positions[lo.faces]
    p = np.einsum("kj,kjc->kc", bary, corners[tri])
    n = np.einsum("kj,kjc->kc", bary, normals[tri])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    hits = hb.scene.cast(p + cage * n, -n, 2.0 * cage)
    ok = np.asarray(hits.hit)
    diagonal = float(np.linalg.norm(np.ptp(hb.positions, axis=0)))
    ao, _ = ao_values(hb.scene, hb.positions, hb.faces, np.asarray(hits.triangle)[ok].astype(np.int64),
                      np.asarray(hits.bary)[ok], rays, reach, C.AO_RAY_OFFSET_REL * diagonal)
    pixel = np.asarray(samples.pixel)[pick][ok]
    return pixel[:, 0], pixel[:, 1], ao


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bpy-python", default=DEFAULT_BPY_PYTHON)
    ap.add_argument("--levels", type=int, default=2)
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--rays", type=int, default=64)
    ap.add_argument("--cycles-samples", default="16,32,64,128,256")
    ap.add_argument("--probes", type=int, default=20000)
    ap.add_argument("--reference-rays", type=int, default=4096)
    ap.add_argument("--results", type=Path, default=None)
    ap.add_argument("--blender-side", nargs=2, metavar=("IN", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.blender_side:
        blender_side(*args.blender_side)
        return 0
    t_all = time.perf_counter()
    hi, lo, normals, uvs, tangents, s = prepare(args.levels, args.resolution)
    print(f"hi {hi.n_triangles} triangles, lo {lo.n_triangles}, {args.resolution}^2", flush=True)
    ours(hi, lo, normals, uvs, tangents, s, 64, args.rays)  # compiles / loads the kernels, as a warm build has
    sec, ao_map, hb, cage, reach = ours(hi, lo, normals, uvs, tangents, s, args.resolution, args.rays)
    print(f"ours: {sec:.2f} s (scene + bake, {args.rays} rays)", flush=True)
    t = time.perf_counter()
    rows, cols, ref = reference(hb, lo, normals, uvs, args.resolution, cage, reach, args.probes, args.reference_rays)
    print(f"reference: {rows.size} texels x {args.reference_rays} rays in {time.perf_counter() - t:.1f} s", flush=True)
    err_ours = np.abs(ao_map[rows, cols] - ref)
    lines = []
    blender = {}
    samples = [int(x) for x in args.cycles_samples.split(",")]
    if not Path(args.bpy_python).exists():
        print(f"Blender skipped: no Python with bpy at {args.bpy_python}")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            inp, outp = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
            np.savez(inp, hi_verts=hb.positions, hi_faces=hb.faces, lo_verts=lo.positions, lo_faces=lo.faces,
                     lo_corner_normals=normals.reshape(-1, 3), lo_uvs=uvs.reshape(-1, 2), resolution=args.resolution,
                     reach=reach, cage=cage, max_ray=2.0 * cage, samples=np.array(samples))
            run = subprocess.run([args.bpy_python, __file__, "--blender-side", str(inp), str(outp)],
                                 capture_output=True, text=True)
            if run.returncode != 0 or not outp.exists():
                print(run.stdout[-2000:], run.stderr[-4000:], sep="\n")
                return 1
            d = np.load(outp)
            version = str(d["version"])
            for n in samples:
                img = d[f"image_{n}"]
                blender[n] = (float(d[f"seconds_{n}"]), img[rows, cols])
    mask = np.ones(rows.size, bool)
    for n, (_, values) in blender.items():
        mask &= values > 0  # 0: Blender's cage ray missed (no hit to shade)
    e_ours = float(err_ours[mask].mean())
    lines += [f"# bench_ao: ambient occlusion, ours against Blender {version if blender else '(skipped)'} Cycles",
              "", f"Generated by `lopoly bench ao` ({' '.join(sys.argv[1:]) or 'defaults'}), "
              f"{time.strftime('%Y-%m-%d %H:%M')}, {time.perf_counter() - t_all:.0f} s. See the script's docstring.", "",
              f"- hi-poly {hi.n_triangles:,} triangles (armadillo, Loop x{args.levels}), lo-poly {lo.n_triangles}, "
              f"{args.resolution}^2, AO reach {s.ao_distance} x diagonal",
              f"- reference: {mask.sum()} texel centres x {args.reference_rays} rays; load average "
              f"{os.getloadavg()[0]:.1f} at the end", "",
              "| side | rays / samples per texel | seconds | mean error vs reference | p99 error |",
              "| --- | --- | --- | --- | --- |",
              f"| ours (scene + bake) | {args.rays} | {sec:.2f} | {e_ours:.4f} | {np.percentile(err_ours[mask], 99):.4f} |"]
    matched = None
    for n in samples:
        if n not in blender:
            continue
        bsec, values = blender[n]
        err = np.abs(values - ref)[mask]
        lines.append(f"| Blender Cycles bake call | {n} | {bsec:.2f} | {err.mean():.4f} | {np.percentile(err, 99):.4f} |")
        if matched is None and err.mean() <= e_ours:
            matched = (n, bsec)
    lines.append("")
    if blender:
        if matched:
            ratio = matched[1] / sec
            lines.append(f"Equal noise: Cycles needs {matched[0]} samples to reach our error; its bake call takes "
                         f"{matched[1]:.2f} s against our {sec:.2f} s: {ratio:.1f}x (goal >= {GOAL:.0f}x: "
                         f"{'met' if ratio >= GOAL else 'MISSED'}).")
        else:
            lines.append(f"Equal noise: no Cycles sample count tried reaches our error ({e_ours:.4f}); "
                         f"the highest tried, {samples[-1]}, took {blender[samples[-1]][0]:.2f} s against our {sec:.2f} s.")
    report = "\n".join(lines) + "\n"
    print(report)
    from lopoly.bench import RESULTS

    path = args.results or RESULTS / "bench_ao.md"
    path.write_text(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
