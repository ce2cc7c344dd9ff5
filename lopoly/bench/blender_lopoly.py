"""The Blender script a user would write for lopoly's job, run by a Blender 5.x Python (``bpy``).

Run it with the Python that has ``bpy`` (Blender as a module), never the project's venv::

    /tmp/bpyvenv/bin/python lopoly/bench/blender_lopoly.py JOB.json RESULT.json

One process loops over every input of JOB.json, so it pays Blender's start-up once.  Modes:

- ``"full"`` (bench_pipeline.py): per input, PLY import; smooth by angle; Decimate modifier
  (collapse, ratio = target / input triangles, triangulated) applied to a copy of the hi-poly;
  Smart UV Project; Cycles selected-to-active normal bake (tangent space, OpenGL +Y, CPU, given
  samples, no denoising, cage extrusion and max ray distance as fractions of the hi-poly's bbox
  diagonal) into a float image; save it as a 16-bit PNG; USD export of the lo-poly with its
  material (the lo-poly's error is measured on that file).
- ``"decimate"`` (bench_decimate.py): per input, PLY import, the same Decimate modifier (only
  its apply is the ``decimate`` figure), PLY export of the result.

JOB.json: {"mode": "full" | "decimate", "target_triangles": int, "resolution": int,
"cage_rel": float, "max_ray_factor": float, "island_margin": float (UV units), "margin": int
(texels), "crease_angle_deg": float, "samples": int, "jobs": [{"name": str, "input": abs path, "out_dir": abs path}]}.

RESULT.json: {"version", "bpy_import_s" (importing bpy), "loop_s" (every job, from the first
import to the last export), "jobs": [{"name", "triangles_in", "triangles_out", "diagonal",
"stages": {stage: seconds}, "png", "usd"} (full) or "lo_ply" (decimate)]}.  Stage names:
reset (empty scene and render settings), import (with smoothing), decimate (copy and modifier),
uv (smoothing and unwrap), bake, save, usd; decimate mode: reset, import, decimate_copy, decimate, export.  Every input is read
and written with the PLY operators' default axes, so a written PLY is in the input's frame.
"""
from __future__ import annotations

import json
import math
import sys
import time

T_START = time.perf_counter()
import bpy  # noqa: E402

T_BPY = time.perf_counter() - T_START


class Clock:
    """Named stage timings, in seconds, in the order they ran."""

    def __init__(self):
        self.stages: dict[str, float] = {}

    def stage(self, name: str):
        clock = self

        class _Stage:
            def __enter__(self):
                self.t = time.perf_counter()

            def __exit__(self, *exc):
                clock.stages[name] = clock.stages.get(name, 0.0) + time.perf_counter() - self.t

        return _Stage()


def reset_scene(job: dict) -> None:
    """An empty scene set up for a Cycles CPU bake at ``job['samples']`` samples."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = int(job["samples"])
    scene.cycles.use_denoising = False


def select_only(*objects, active=None) -> None:
    """Select exactly ``objects``; ``active`` (default: the last) becomes the active object."""
    for ob in bpy.context.scene.objects:
        ob.select_set(False)
    for ob in objects:
        ob.select_set(True)
    bpy.context.view_layer.objects.active = active or objects[-1]


def import_ply(path: str):
    """The PLY's object (the operator's default axes), its triangle count."""
    bpy.ops.wm.ply_import(filepath=path)
    ob = bpy.context.selected_objects[0]
    return ob, len(ob.data.polygons)


def smooth_by_angle(ob, angle_deg: float) -> None:
    """Smooth shading with edges sharper than ``angle_deg`` kept hard."""
    select_only(ob)
    bpy.ops.object.shade_smooth_by_angle(angle=math.radians(angle_deg))


def decimated_copy(hi, ratio: float, clock: Clock, copy_stage: str = "decimate"):
    """A new object: ``hi`` copied, Decimate (collapse, triangulated) at ``ratio`` applied."""
    with clock.stage(copy_stage):
        lo = hi.copy()
        lo.data = hi.data.copy()
        lo.name = lo.data.name = "lo"
        bpy.context.scene.collection.objects.link(lo)
        mod = lo.modifiers.new("Decimate", "DECIMATE")
        mod.decimate_type = "COLLAPSE"
        mod.ratio = ratio
        mod.use_collapse_triangulate = True
        select_only(lo)
    with clock.stage("decimate"):
        bpy.ops.object.modifier_apply(modifier=mod.name)
    return lo


def smart_uv(lo, island_margin: float) -> None:
    """Smart UV Project over all faces of ``lo`` (edit mode in and out)."""
    select_only(lo)
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.uv.smart_project(island_margin=island_margin)
    bpy.ops.object.mode_set(mode="OBJECT")


def bake_normal(hi, lo, res: int, cage: float, max_ray: float, margin: int):
    """Tangent-space normal map of ``hi`` onto ``lo`` (selected to active) in a new float image."""
    img = bpy.data.images.new(f"{lo.name}_normal", res, res, alpha=False, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    mat = bpy.data.materials.new("lo_material")
    if mat.node_tree is None:  # Blender < 5: node trees are opt-in
        mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = img
    nmap = nodes.new("ShaderNodeNormalMap")
    links.new(tex.outputs["Color"], nmap.inputs["Color"])
    bsdf = next((n for n in nodes if n.type == "BSDF_PRINCIPLED"), None) or nodes.new("ShaderNodeBsdfPrincipled")
    links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    lo.data.materials.append(mat)
    nodes.active = tex
    select_only(hi, lo, active=lo)
    result = bpy.ops.object.bake(type="NORMAL", normal_space="TANGENT", normal_r="POS_X", normal_g="POS_Y",
                                 normal_b="POS_Z", use_selected_to_active=True, use_cage=False,
                                 cage_extrusion=cage, max_ray_distance=max_ray, margin=margin,
                                 margin_type="EXTEND", target="IMAGE_TEXTURES", use_clear=True)
    if "FINISHED" not in result:
        raise RuntimeError(f"bake returned {result}")
    return img


def save_png16(img, path: str) -> None:
    """``img`` as a 16-bit RGB PNG at ``path`` (raw values, as baked)."""
    scene = bpy.context.scene
    settings = scene.render.image_settings
    settings.file_format = "PNG"
    settings.color_depth = "16"
    settings.color_mode = "RGB"
    settings.compression = 15
    img.save_render(path, scene=scene)


def export_usd(lo, path: str) -> None:
    """``lo`` alone, with UVs, normals and its material (preview surface), as USD."""
    select_only(lo)
    bpy.ops.wm.usd_export(filepath=path, selected_objects_only=True, export_materials=True, export_uvmaps=True,
                          export_normals=True, generate_preview_surface=True, export_textures_mode="KEEP")


def export_ply(ob, path: str) -> None:
    """``ob`` alone as binary PLY, positions and faces (the operator's default axes)."""
    select_only(ob)
    bpy.ops.wm.ply_export(filepath=path, export_selected_objects=True, apply_modifiers=True, export_uv=False,
                          export_normals=False, export_colors="NONE", export_triangulated_mesh=True, ascii_format=False)


def run_full(cfg: dict, item: dict) -> dict:
    """One input through the whole job; its figures."""
    clock, out = Clock(), item["out_dir"].rstrip("/")
    name = item["name"]
    with clock.stage("reset"):
        reset_scene(cfg)
    with clock.stage("import"):
        hi, n_in = import_ply(item["input"])
        smooth_by_angle(hi, cfg["crease_angle_deg"])
    lo = decimated_copy(hi, min(1.0, cfg["target_triangles"] / n_in), clock)
    with clock.stage("uv"):
        smooth_by_angle(lo, cfg["crease_angle_deg"])
        smart_uv(lo, cfg["island_margin"])
    diagonal = float(sum(d * d for d in hi.dimensions) ** 0.5)
    cage = cfg["cage_rel"] * diagonal
    with clock.stage("bake"):
        img = bake_normal(hi, lo, int(cfg["resolution"]), cage, cfg["max_ray_factor"] * cage, int(cfg["margin"]))
    png, usd = f"{out}/{name}_normal.png", f"{out}/{name}.usd"
    with clock.stage("save"):
        save_png16(img, png)
        img.filepath = png
    with clock.stage("usd"):
        export_usd(lo, usd)
    return dict(name=name, triangles_in=n_in, triangles_out=len(lo.data.polygons), diagonal=diagonal,
                stages=clock.stages, png=png, usd=usd)


def run_decimate(cfg: dict, item: dict) -> dict:
    """One input imported, decimated and exported; its figures."""
    clock = Clock()
    with clock.stage("reset"):
        reset_scene(cfg)
    with clock.stage("import"):
        hi, n_in = import_ply(item["input"])
    lo = decimated_copy(hi, min(1.0, cfg["target_triangles"] / n_in), clock, copy_stage="decimate_copy")
    ply = f"{item['out_dir'].rstrip('/')}/{item['name']}_lo.ply"
    with clock.stage("export"):
        export_ply(lo, ply)
    return dict(name=item["name"], triangles_in=n_in, triangles_out=len(lo.data.polygons),
                diagonal=float(sum(d * d for d in hi.dimensions) ** 0.5), stages=clock.stages, lo_ply=ply)


def main(job_path: str, result_path: str) -> None:
    with open(job_path) as f:
        cfg = json.load(f)
    run = {"full": run_full, "decimate": run_decimate}[cfg["mode"]]
    t = time.perf_counter()
    jobs = [run(cfg, item) for item in cfg["jobs"]]
    result = dict(version=bpy.app.version_string, bpy_import_s=T_BPY, loop_s=time.perf_counter() - t, jobs=jobs)
    with open(result_path, "w") as f:
        json.dump(result, f, indent=1)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    main(sys.argv[1], sys.argv[2])
