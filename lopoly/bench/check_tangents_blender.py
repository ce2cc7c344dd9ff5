"""Cross-check pipeline.surface.tangents against Blender's MikkTSpace (``Mesh.calc_tangents``).

A verification script, not a CI test: it needs PyPI ``bpy`` (Blender 5.x as a module) in a
SEPARATE virtualenv, because bpy pins its own Python and numpy::

    python3 -m venv /tmp/bpyvenv && /tmp/bpyvenv/bin/pip install bpy==5.0.1
    .venv/bin/python -m lopoly.bench.check_tangents_blender --bpy-python /tmp/bpyvenv/bin/python

For each mesh (default: /work/shared/meshes/fandisk.off and armadillo.off) and each normal mode
(``smooth``: area-weighted vertex normals; ``crease``: normals split at a 40 degree crease, with
those edges marked sharp in Blender; ``stress``: smooth, plus 2 % of triangles given zero uv area
and 2 % of edges collapsed to zero length, for GROUP_WITH_ANY and degenerate triangles) it builds per-corner normals and a box-projection uv (one
projection per dominant axis, shared by the + and - side, so there are mirrored regions and
seams), and hands positions, faces, normals and uvs to Blender in a child process running this
same file with ``--blender-side IN.npz OUT.npz``. Blender stores custom normals in its own
encoding, so the child reads back the corner normals and uvs Blender actually used; our side is
then computed on exactly those float32 values. It prints the percentage of corners whose tangent
direction is within 0.1 deg of Blender's, the max angle, and the percentage of identical signs.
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

DEFAULT_MESHES = ("/work/shared/meshes/fandisk.off", "/work/shared/meshes/armadillo.off")
DEFAULT_BPY_PYTHON = os.environ.get("LOPOLY_BPY_PYTHON", "/tmp/bpyvenv/bin/python")
CREASE_ANGLE_DEG = 40.0
# "stress" mode: this fraction of triangles gets zero uv area, and as many edges are collapsed
# in position (zero-area triangles), to exercise GROUP_WITH_ANY and the degenerate epilogue.
STRESS_FRACTION = 0.02


# ---------------------------------------------------------------- Blender side (runs under bpy's Python)
def blender_side(inp: str, outp: str) -> None:
    """Build the mesh in Blender, run calc_tangents, dump what Blender used and produced."""
    import bpy  # noqa: F401  (only present in the bpy virtualenv)

    d = np.load(inp)
    verts, faces = d["verts"], d["faces"]
    me = bpy.data.meshes.new("check")
    me.from_pydata(verts.tolist(), [], faces.tolist())
    me.update()
    me.shade_smooth()
    uv_layer = me.uv_layers.new(name="UVMap")
    uv_layer.data.foreach_set("uv", d["corner_uvs"].astype(np.float32).ravel())
    if d["sharp_edges"].size:
        ev = np.empty(2 * len(me.edges), dtype=np.int32)
        me.edges.foreach_get("vertices", ev)
        ev = np.sort(ev.reshape(-1, 2), axis=1)
        want = {tuple(e) for e in np.sort(d["sharp_edges"], axis=1).tolist()}
        flags = np.array([tuple(e) in want for e in ev.tolist()], dtype=bool)
        attr = me.attributes.get("sharp_edge") or me.attributes.new("sharp_edge", "BOOLEAN", "EDGE")
        attr.data.foreach_set("value", flags)
    me.normals_split_custom_set(d["corner_normals"].reshape(-1, 3).astype(np.float32))
    me.update()
    n_loops = len(me.loops)
    t0 = time.perf_counter()
    me.calc_tangents(uvmap="UVMap")
    t_blender = time.perf_counter() - t0
    tangent = np.empty(3 * n_loops, dtype=np.float32)
    sign = np.empty(n_loops, dtype=np.float32)
    normal = np.empty(3 * n_loops, dtype=np.float32)
    uv = np.empty(2 * n_loops, dtype=np.float32)
    co = np.empty(3 * len(me.vertices), dtype=np.float32)
    loop_vert = np.empty(n_loops, dtype=np.int32)
    me.loops.foreach_get("tangent", tangent)
    me.loops.foreach_get("bitangent_sign", sign)
    me.loops.foreach_get("vertex_index", loop_vert)
    me.corner_normals.foreach_get("vector", normal)
    me.uv_layers["UVMap"].data.foreach_get("uv", uv)  # re-fetched: update() reallocates layers
    me.vertices.foreach_get("co", co)
    np.savez(
        outp,
        tangent=tangent.reshape(-1, 3),
        sign=sign,
        corner_normals=normal.reshape(-1, 3),
        corner_uvs=uv.reshape(-1, 2),
        verts=co.reshape(-1, 3),
        loop_vert=loop_vert,
        seconds=t_blender,
        version=bpy.app.version_string,
    )


# ---------------------------------------------------------------- test data (our side)
def face_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,3) area-weighted (un-normalised) face normals."""
    p = verts[faces]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def _unit(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(length > 0, length, 1.0)


def smooth_corner_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,3,3) area-weighted vertex normals, the same at every corner of a vertex."""
    fn = face_normals(verts, faces)
    vn = np.zeros_like(verts)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    return _unit(vn)[faces]


def crease_corner_normals(verts: np.ndarray, faces: np.ndarray, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(m,3,3) corner normals averaging the faces at the vertex within ``angle_deg`` of this face,
    and (e,2) vertex pairs of the edges whose dihedral angle exceeds it (marked sharp in Blender)."""
    fn = face_normals(verts, faces)
    fu = _unit(fn)
    m = faces.shape[0]
    corner_v = faces.reshape(-1)
    corner_f = np.repeat(np.arange(m), 3)
    order = np.argsort(corner_v, kind="stable")
    sv, sf = corner_v[order], corner_f[order]
    start = np.flatnonzero(np.r_[True, sv[1:] != sv[:-1]])
    count = np.diff(np.r_[start, sv.size])
    # all (corner, other face at same vertex) pairs
    rep = np.repeat(count, count)  # per sorted corner: corners at its vertex
    group_start = np.repeat(start, count)  # per sorted corner: first corner at its vertex
    a_idx = np.repeat(np.arange(sv.size), rep)
    offs = np.arange(a_idx.size) - np.repeat(np.cumsum(rep) - rep, rep)
    b_idx = group_start[a_idx] + offs
    fa, fb = sf[a_idx], sf[b_idx]
    close = np.einsum("ij,ij->i", fu[fa], fu[fb]) >= np.cos(np.radians(angle_deg))
    acc = np.zeros((sv.size, 3))
    np.add.at(acc, a_idx[close], fn[fb[close]])
    out = np.empty((sv.size, 3))
    out[order] = _unit(acc)
    # sharp edges
    e = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    ef = np.repeat(np.arange(m), 3)
    key = np.sort(e, axis=1)
    srt = np.lexsort((key[:, 1], key[:, 0]))
    ks, fs = key[srt], ef[srt]
    same = np.all(ks[1:] == ks[:-1], axis=1)
    i = np.flatnonzero(same)
    sharp = np.einsum("ij,ij->i", fu[fs[i]], fu[fs[i + 1]]) < np.cos(np.radians(angle_deg))
    return out.reshape(m, 3, 3), ks[i[sharp]]


def box_uvs(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,3,2) box projection: each face projected along its dominant normal axis; the + and -
    side share the projection, so the - side is uv-mirrored (orientation non-preserving)."""
    axis = np.argmax(np.abs(face_normals(verts, faces)), axis=1)
    lo, hi = verts.min(0), verts.max(0)
    q = (verts - lo) / np.max(hi - lo)
    dims = np.array([[1, 2], [2, 0], [0, 1]])[axis]  # (m,2)
    p = q[faces]  # (m,3,3)
    return np.take_along_axis(p, dims[:, None, :].repeat(3, axis=1), axis=2)


def snap_vertices(verts: np.ndarray, faces: np.ndarray, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Move the second vertex of a random ``fraction`` of edges onto the first, making zero-area
    (degenerate) triangles that MikkTSpace must fill from matching corners. Returns the new
    vertices and the (m,) mask of degenerate triangles."""
    rng = np.random.default_rng(seed)
    out = verts.copy()
    pick = rng.choice(faces.shape[0], size=max(1, int(fraction * faces.shape[0])), replace=False)
    moved = np.zeros(verts.shape[0], dtype=bool)
    for f in pick.tolist():
        a, b = faces[f, 0], faces[f, 1]
        if not moved[a] and not moved[b]:
            out[b] = out[a]
            moved[a] = moved[b] = True
    p = out[faces]
    degenerate = (p[:, 0] == p[:, 1]).all(1) | (p[:, 0] == p[:, 2]).all(1) | (p[:, 1] == p[:, 2]).all(1)
    return out, degenerate


def collapse_uvs(uv: np.ndarray, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Give a random ``fraction`` of triangles zero uv area (corner 2 takes corner 0's uv), so they
    are GROUP_WITH_ANY and take the orientation of the group that reaches them first."""
    rng = np.random.default_rng(seed)
    out = uv.copy()
    pick = rng.choice(uv.shape[0], size=max(1, int(fraction * uv.shape[0])), replace=False)
    out[pick, 2] = out[pick, 0]
    mask = np.zeros(uv.shape[0], dtype=bool)
    mask[pick] = True
    return out, mask


def load_off(path: str) -> tuple[np.ndarray, np.ndarray]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run as a file: the folder holding pipeline/
    from pipeline.mesh.load import read_mesh_file

    verts, faces = read_mesh_file(Path(path))
    return np.asarray(verts, dtype=np.float32), np.asarray(faces, dtype=np.int64)


# ---------------------------------------------------------------- comparison
def compare(path: str, mode: str, bpy_python: str) -> dict:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run as a file: the folder holding pipeline/
    from pipeline import constants as C
    from pipeline.surface.tangents import mikktspace_tangents_and_mask

    verts, faces = load_off(path)
    v64 = verts.astype(np.float64)
    if mode == "stress":
        verts, degenerate = snap_vertices(verts, faces, STRESS_FRACTION, seed=1)
        v64 = verts.astype(np.float64)
    if mode == "crease":
        cn, sharp = crease_corner_normals(v64, faces, CREASE_ANGLE_DEG)
    else:
        cn, sharp = smooth_corner_normals(v64, faces), np.zeros((0, 2), dtype=np.int64)
    uv = box_uvs(v64, faces).astype(np.float32)
    if mode == "stress":
        uv, _ = collapse_uvs(uv, STRESS_FRACTION, seed=2)
    with tempfile.TemporaryDirectory() as tmp:
        inp, outp = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(inp, verts=verts, faces=faces, corner_normals=cn.astype(np.float32), corner_uvs=uv, sharp_edges=sharp)
        subprocess.run([bpy_python, __file__, "--blender-side", inp, outp], check=True, stdout=subprocess.DEVNULL)
        bl = dict(np.load(outp))
    m = faces.shape[0]
    assert np.array_equal(bl["loop_vert"], faces.reshape(-1).astype(np.int32)), "Blender reordered the corners"
    P = bl["verts"].astype(np.float64)[faces]
    N = bl["corner_normals"].astype(np.float64).reshape(m, 3, 3)
    UV = bl["corner_uvs"].astype(np.float64).reshape(m, 3, 2)
    normal_dev = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", _unit(cn.reshape(-1, 3)), N.reshape(-1, 3)), -1, 1)))

    t0 = time.perf_counter()
    ours, defined = mikktspace_tangents_and_mask(P, N, UV)
    t_ours = time.perf_counter() - t0
    defined = defined.reshape(-1)

    T = ours[..., :3].reshape(-1, 3)
    S = ours[..., 3].reshape(-1)
    TB = bl["tangent"].astype(np.float64)
    SB = bl["sign"].astype(np.float64)
    cos = np.einsum("ij,ij->i", T, _unit(TB))
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    within = angle <= C.TANGENT_BLENDER_MAX_ANGLE_DEG
    same_sign = S == SB
    # where MikkTSpace defines no frame we return a perpendicular with sign +1 on purpose; check
    # that Blender left its default there ((1,0,0) and -1, or a zero vector) and score the rest
    bl_default = (np.all(TB == (1.0, 0.0, 0.0), axis=1) & (SB == -1.0)) | np.all(TB == 0.0, axis=1)
    res = dict(
        mesh=Path(path).name,
        mode=mode,
        triangles=m,
        corners=3 * m,
        within=float(within.mean()),
        max_angle=float(angle.max()),
        same_sign=float(same_sign.mean()),
        n_off=int((~within).sum()),
        n_sign_off=int((~same_sign).sum()),
        undefined=int((~defined).sum()),
        undefined_is_blender_default=int(bl_default[~defined].sum()),
        within_defined=float(within[defined].mean()),
        same_sign_defined=float(same_sign[defined].mean()),
        max_angle_defined=float(angle[defined].max()),
        n_off_defined=int((~within[defined]).sum()),
        n_sign_off_defined=int((~same_sign[defined]).sum()),
        mirrored=float((SB < 0).mean()),
        normal_dev_max=float(normal_dev.max()),
        seconds_ours=t_ours,
        seconds_blender=float(bl["seconds"]),
        blender=str(bl["version"]),
    )
    res["passed"] = bool(
        res["within_defined"] >= C.TANGENT_BLENDER_MIN_FRACTION
        and res["same_sign_defined"] >= C.TANGENT_BLENDER_MIN_FRACTION
        and res["undefined_is_blender_default"] == res["undefined"]
    )
    worst = np.argsort(-np.where(defined, angle, -1.0))[:5]
    res["worst"] = [(int(c // 3), int(c % 3), round(float(angle[c]), 4), float(S[c]), float(SB[c])) for c in worst]
    return res


def time_100k(path: str = DEFAULT_MESHES[1], repeats: int = 3) -> None:
    """Time our side alone on >= 100k triangles: the mesh tiled until it has that many."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run as a file: the folder holding pipeline/
    from pipeline.surface.tangents import mikktspace_tangents

    verts, faces = load_off(path)
    v64 = verts.astype(np.float64)
    copies = -(-100_000 // faces.shape[0])
    span = float(np.ptp(v64, axis=0).max()) * 1.5
    V = np.concatenate([v64 + (i * span, 0.0, 0.0) for i in range(copies)])
    F = np.concatenate([faces + i * len(v64) for i in range(copies)])
    P, N, UV = V[F], smooth_corner_normals(V, F), box_uvs(V, F)
    for label, uv in (("box uv", UV), ("box uv, 2 % zero-uv-area", collapse_uvs(UV, STRESS_FRACTION, seed=2)[0])):
        best = min(_timed(mikktspace_tangents, P, N, uv) for _ in range(repeats))
        print(f"timing: {F.shape[0]} triangles ({label}): {best:.2f} s (best of {repeats})")


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*", default=list(DEFAULT_MESHES))
    ap.add_argument("--bpy-python", default=DEFAULT_BPY_PYTHON, help="python of the virtualenv holding bpy")
    ap.add_argument("--modes", default="smooth,crease,stress", help="comma-separated: smooth, crease, stress")
    ap.add_argument("--time-100k", action="store_true", help="only time our side on >= 100k triangles")
    ap.add_argument("--blender-side", nargs=2, metavar=("IN", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.blender_side:
        blender_side(*args.blender_side)
        return 0
    if args.time_100k:
        time_100k()
        return 0
    ok = True
    for path in args.meshes:
        for mode in args.modes.split(","):
            r = compare(path, mode, args.bpy_python)
            ok &= r["passed"]
            print(
                f"{r['mesh']:<16} {r['mode']:<7} {r['triangles']:>7} tris  "
                f"within 0.1 deg: {100 * r['within']:.4f} %  max angle: {r['max_angle']:.4g} deg  "
                f"same sign: {100 * r['same_sign']:.4f} %  ({r['n_off']} off, {r['n_sign_off']} sign off; "
                f"{100 * r['mirrored']:.1f} % mirrored; normals re-encoded by <= {r['normal_dev_max']:.3g} deg)  "
                f"ours {r['seconds_ours']:.2f} s, Blender {r['blender']} {r['seconds_blender']:.2f} s  "
                f"{'PASS' if r['passed'] else 'FAIL'}"
            )
            if r["undefined"]:
                print(
                    f"   {r['undefined']} corners where MikkTSpace defines no frame (ours: perpendicular, +1; "
                    f"Blender's default there: {r['undefined_is_blender_default']}); on the other corners: "
                    f"within 0.1 deg: {100 * r['within_defined']:.4f} %  max angle: {r['max_angle_defined']:.4g} deg  "
                    f"same sign: {100 * r['same_sign_defined']:.4f} %  "
                    f"({r['n_off_defined']} off, {r['n_sign_off_defined']} sign off)"
                )
            if not r["passed"] or r["n_off_defined"] or r["n_sign_off_defined"]:
                print("   worst defined (tri, corner, angle deg, our sign, Blender sign):", r["worst"])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
