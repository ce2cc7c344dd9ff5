"""Blender side of lopoly/bench/bench_bake.py: a Cycles selected-to-active tangent-space normal bake.

Runs under the Python of the virtualenv holding PyPI ``bpy`` (Blender 5.x as a module), never
under the project's venv (bpy pins its own Python and numpy)::

    /tmp/bpyvenv/bin/python lopoly/bench/blender_bake.py IN.npz OUT.npz [--serve]

Batch mode bakes every job ``repeat`` times (until that many clean bakes, at most 3 x repeat).
``--serve`` sets the scene up once, prints ``BLENDER ready`` and then bakes on request, one
stdin line ``bake J`` each, answering ``BLENDER baked SECONDS FOREIGN``, until ``quit``; OUT is
written on quit.  bench_bake.py uses it to alternate Blender's bakes with ours, so that both
see the same machine.

IN.npz (written by bench_bake.py):
  hi_verts (n,3) f32, hi_faces (m,3) i32, hi_corner_normals (3m,3) f32 (custom split normals),
  lo_verts, lo_faces, lo_corner_normals (as for hi), lo_uvs_<j> (3m',2) f32 for job j,
  resolutions (J,) int, cage (object units), max_ray (object units), margin (texels),
  repeat (bakes per job; each is timed), threads (0 = Blender's automatic count).

OUT.npz:
  image_<j> (res,res,3) f32 row 0 = top (Blender stores row 0 = bottom; flipped here), the raw
  float pixels Blender wrote (n * 0.5 + 0.5 + 1e-5, see ``normal_compress`` in Blender's bake.cc),
  seconds_<j> wall time of each ``bpy.ops.object.bake`` call alone, foreign_<j> the CPU (in cores)
  other processes used meanwhile (machine busy ticks minus this process's; bakes are repeated,
  up to 3 x repeat, until ``repeat`` of them saw less than 0.1 core elsewhere),
  lo_vert_normals (n',3) f32 (Blender's own vertex normals: its cage rays start along their
  interpolation, ``calc_point_from_barycentric_extrusion``), lo_corner_normals_blender (3m',3) f32
  (the custom normals as Blender stores them), setup_seconds, version, threads.

Settings (Render > Bake): Cycles on the CPU, 1 sample, no denoising; type NORMAL, space TANGENT,
swizzle +X +Y +Z (OpenGL, Blender's default), selected to active with no cage object,
``cage_extrusion`` = our cage distance (the ray starts that far out along the lo normal and points
back inward) and ``max_ray_distance`` = twice it (our rays reach 2 x cage), margin = our padding
with the EXTEND margin type, into a float (32-bit, Non-Color) image of an Image Texture node.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

CLK_TCK = os.sysconf("SC_CLK_TCK")
MAX_FOREIGN_CORES = 0.1


def _machine_busy_ticks() -> int:
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:9]]
    return v[0] + v[1] + v[2] + v[5] + v[6] + v[7]


def _own_ticks() -> int:
    with open("/proc/self/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return sum(int(x) for x in fields[11:15])


def make_mesh(bpy, name: str, verts: np.ndarray, faces: np.ndarray, corner_normals: np.ndarray | None):
    """A smooth-shaded triangle mesh built through foreach_set (from_pydata is too slow at 1M faces)."""
    me = bpy.data.meshes.new(name)
    nv, nf = int(verts.shape[0]), int(faces.shape[0])
    me.vertices.add(nv)
    me.vertices.foreach_set("co", np.ascontiguousarray(verts, dtype=np.float32).ravel())
    me.loops.add(3 * nf)
    me.loops.foreach_set("vertex_index", np.ascontiguousarray(faces, dtype=np.int32).ravel())
    me.polygons.add(nf)
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * nf, 3, dtype=np.int32))
    me.update(calc_edges=True)
    if len(me.polygons) != nf or len(me.loops) != 3 * nf:
        raise RuntimeError(f"{name}: Blender kept {len(me.polygons)} of {nf} faces")
    me.shade_smooth()
    if corner_normals is not None:
        me.normals_split_custom_set(np.ascontiguousarray(corner_normals, dtype=np.float32).reshape(-1, 3))
    me.update()
    return me


def main(inp: str, outp: str, serve: bool = False) -> None:
    import bpy

    d = np.load(inp)
    t_setup = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 1
    scene.cycles.use_denoising = False
    threads = int(d["threads"])
    if threads > 0:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = threads

    hi_me = make_mesh(bpy, "hi", d["hi_verts"], d["hi_faces"], d["hi_corner_normals"])
    lo_me = make_mesh(bpy, "lo", d["lo_verts"], d["lo_faces"], d["lo_corner_normals"])
    hi = bpy.data.objects.new("hi", hi_me)
    lo = bpy.data.objects.new("lo", lo_me)
    scene.collection.objects.link(hi)
    scene.collection.objects.link(lo)

    resolutions = [int(r) for r in d["resolutions"]]
    layers = []
    for j in range(len(resolutions)):
        layer = lo_me.uv_layers.new(name=f"UV{j}")
        layers.append(layer.name)
    for j, name in enumerate(layers):  # uv_layers.new reallocates the layers: fill them after
        lo_me.uv_layers[name].data.foreach_set("uv", np.ascontiguousarray(d[f"lo_uvs_{j}"], dtype=np.float32).ravel())

    mat = bpy.data.materials.new("bake")
    if mat.node_tree is None:  # Blender < 5: node trees are opt-in (5.0 deprecates use_nodes)
        mat.use_nodes = True
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    lo_me.materials.append(mat)

    view_layer = bpy.context.view_layer
    for ob in scene.objects:
        ob.select_set(False)
    hi.select_set(True)
    lo.select_set(True)
    view_layer.objects.active = lo

    bake = scene.render.bake
    bake.use_selected_to_active = True
    bake.use_cage = False
    bake.cage_extrusion = float(d["cage"])
    bake.max_ray_distance = float(d["max_ray"])
    bake.margin = int(d["margin"])
    bake.margin_type = "EXTEND"
    bake.normal_space = "TANGENT"
    bake.normal_r, bake.normal_g, bake.normal_b = "POS_X", "POS_Y", "POS_Z"
    bake.target = "IMAGE_TEXTURES"
    bake.use_clear = True
    t_setup = time.perf_counter() - t_setup

    images = []
    for j, res in enumerate(resolutions):
        img = bpy.data.images.new(f"bake{j}", res, res, alpha=False, float_buffer=True)
        img.colorspace_settings.name = "Non-Color"
        images.append(img)

    def bake_once(j: int) -> tuple[float, float]:
        """One bake of job j: (seconds of the bpy.ops.object.bake call, cores used elsewhere meanwhile)."""
        lo_me.uv_layers.active = lo_me.uv_layers[layers[j]]
        lo_me.uv_layers[layers[j]].active_render = True
        tex.image = images[j]
        mat.node_tree.nodes.active = tex
        tex.select = True
        m0, o0 = _machine_busy_ticks(), _own_ticks()
        t0 = time.perf_counter()
        result = bpy.ops.object.bake(
            type="NORMAL",
            normal_space="TANGENT",
            normal_r="POS_X",
            normal_g="POS_Y",
            normal_b="POS_Z",
            use_selected_to_active=True,
            use_cage=False,
            cage_extrusion=float(d["cage"]),
            max_ray_distance=float(d["max_ray"]),
            margin=int(d["margin"]),
            margin_type="EXTEND",
            target="IMAGE_TEXTURES",
            use_clear=True,
        )
        seconds = time.perf_counter() - t0
        if "FINISHED" not in result:
            raise RuntimeError(f"bake returned {result}")
        other = max(0, (_machine_busy_ticks() - m0) - (_own_ticks() - o0))
        return seconds, other / CLK_TCK / seconds

    out = {}
    for j in range(len(resolutions)):
        out[f"seconds_{j}"], out[f"foreign_{j}"] = [], []
    if serve:
        # One command a line on stdin: "bake J" -> "BLENDER baked SECONDS FOREIGN"; "quit" ends.
        print("BLENDER ready", flush=True)
        for line in sys.stdin:
            cmd = line.split()
            if not cmd or cmd[0] == "quit":
                break
            j = int(cmd[1])
            sec, foreign = bake_once(j)
            out[f"seconds_{j}"].append(sec)
            out[f"foreign_{j}"].append(foreign)
            print("BLENDER baked", sec, foreign, flush=True)
    else:
        repeat = int(d["repeat"])
        for j in range(len(resolutions)):
            for _ in range(3 * repeat):
                sec, foreign = bake_once(j)
                out[f"seconds_{j}"].append(sec)
                out[f"foreign_{j}"].append(foreign)
                clean = [f_ <= MAX_FOREIGN_CORES + 2 / CLK_TCK / s_ for f_, s_ in zip(out[f"foreign_{j}"], out[f"seconds_{j}"])]
                if sum(clean) >= repeat:
                    break
    for j, res in enumerate(resolutions):
        px = np.empty(res * res * 4, dtype=np.float32)
        images[j].pixels.foreach_get(px)
        out[f"image_{j}"] = px.reshape(res, res, 4)[::-1, :, :3].copy()
        out[f"seconds_{j}"] = np.array(out[f"seconds_{j}"])
        out[f"foreign_{j}"] = np.array(out[f"foreign_{j}"])

    vn = np.empty(3 * len(lo_me.vertices), dtype=np.float32)
    lo_me.vertices.foreach_get("normal", vn)
    cn = np.empty(3 * len(lo_me.loops), dtype=np.float32)
    lo_me.corner_normals.foreach_get("vector", cn)
    np.savez(
        outp,
        lo_vert_normals=vn.reshape(-1, 3),
        lo_corner_normals_blender=cn.reshape(-1, 3),
        setup_seconds=t_setup,
        version=bpy.app.version_string,
        threads=scene.render.threads,
        **out,
    )


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--serve"]
    if len(args) != 2:
        raise SystemExit(__doc__)
    main(args[0], args[1], serve="--serve" in sys.argv[1:])
