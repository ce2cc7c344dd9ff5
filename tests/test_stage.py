"""The validator reads each asset through the composed USD stage, as engines draw it (validator/composed.py),
compares it with the hi-poly in the hi-poly's frame (placement) and judges the stage contract.

Real pxr stages throughout: small hand-authored meshes for the composition rules, copies of the test
library's good build (tests/test_validate.py) edited the way real files go wrong for the detectors,
each rule with a clean and a bad case.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

from pipeline.export import usd as U
from tests.test_detectors import check_pair, context, run
from tests.test_usd import cube_mesh
from tests.test_validate import broken_builds, good_build  # noqa: F401  (session fixtures)
from validator import composed as CM
from validator import detectors as D
from validator.inputs import double_sided_corners, load_asset, render_mesh

# --------------------------------------------------------------------------- pure helpers


def test_fan_triangles_per_polygon():
    tri, face = CM.fan_triangles(np.array([3, 4, 5, 2]))
    assert tri.tolist() == [[0, 1, 2], [3, 4, 5], [3, 5, 6], [7, 8, 9], [7, 9, 10], [7, 10, 11]]
    assert face.tolist() == [0, 1, 1, 2, 2, 2]  # the 2-gon gives nothing


def test_corner_values_every_interpolation():
    fvi = np.array([0, 1, 2, 2, 1, 3])
    corner_face = np.array([0, 0, 0, 1, 1, 1])
    pts = 4
    vertex = np.arange(8.0).reshape(4, 2)
    assert CM.corner_values(vertex, "vertex", 2, 1, fvi, corner_face, pts).tolist() == vertex[fvi].tolist()
    fv = np.arange(12.0).reshape(6, 2)
    assert CM.corner_values(fv, "faceVarying", 2, 1, fvi, corner_face, pts).tolist() == fv.tolist()
    uni = np.array([[1.0, 2.0], [3.0, 4.0]])
    assert CM.corner_values(uni, "uniform", 2, 1, fvi, corner_face, pts).tolist() == uni[corner_face].tolist()
    const = CM.corner_values([[5.0, 6.0]], "constant", 2, 1, fvi, corner_face, pts)
    assert const.shape == (6, 2) and (const == (5.0, 6.0)).all()
    # elementSize 2: two values per vertex, the first one is used
    two = np.arange(16.0).reshape(8, 2)
    assert CM.corner_values(two, "vertex", 2, 2, fvi, corner_face, pts).tolist() == two[::2][fvi].tolist()
    # a length that does not fit is dropped (None), as an engine drops it
    assert CM.corner_values(np.zeros((5, 2)), "vertex", 2, 1, fvi, corner_face, pts) is None
    assert CM.corner_values(np.zeros((5, 2)), "faceVarying", 2, 1, fvi, corner_face, pts) is None


def test_frame_matrix_undoes_the_builds_conversion():
    """A Z-up stage comes back as pipeline.mesh.to_y_up rotates the hi-poly; metersPerUnit rescales."""
    from pipeline.mesh.load import to_y_up

    p = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 7.0]])
    M = CM.frame_matrix(np.eye(4), "Z", 0.01, 0.01)
    assert np.allclose(np.c_[p, np.ones(2)] @ M, np.c_[to_y_up(p, "Z"), np.ones(2)])
    M = CM.frame_matrix(np.eye(4), "Y", 1.0, 0.01)  # authored in metres, built in centimetres
    assert np.allclose((np.c_[p, np.ones(2)] @ M)[:, :3], p * 100.0)


def test_transform_corners_mirror_and_normals():
    M = np.diag([-2.0, 1.0, 1.0, 1.0])
    n = np.array([[[1.0, 1.0, 0.0]] * 3]) / np.sqrt(2)
    t = np.array([[[1.0, 0.0, 0.0, 1.0]] * 3])
    p, n2, t2, mirrored = CM.transform_corners(np.eye(3), M, n, t)
    assert mirrored and np.allclose(p[0], (-2, 0, 0))
    assert np.allclose(n2[0, 0], np.array([-0.5, 1.0, 0.0]) / np.linalg.norm([-0.5, 1.0, 0.0]))  # inverse transpose
    assert np.allclose(t2[0, 0], (-1, 0, 0, -1))


def test_extent_error():
    pts = np.array([[0.0, 0, 0], [2, 2, 2]])
    assert CM.extent_error([[0, 0, 0], [2, 2, 2]], pts) == 0.0
    assert CM.extent_error([[0.5, 0.5, 0.5], [1.5, 1.5, 1.5]], pts) == pytest.approx(0.5 / np.sqrt(12))
    assert CM.extent_error(None, pts) == float("inf")


def test_double_sided_corners():
    faces = np.array([[0, 1, 2]])
    n = np.array([[[0.0, 0, 1]] * 3])
    uv = np.array([[[0.0, 0], [1, 0], [0, 1]]])
    t = np.array([[[1.0, 0, 0, 1]] * 3])
    f2, n2, uv2, t2 = double_sided_corners(faces, n, uv, t)
    assert f2.tolist() == [[0, 1, 2], [0, 2, 1]]
    assert (n2[1] == -n[0]).all() and uv2[1].tolist() == uv[0][[0, 2, 1]].tolist() and (t2[1, :, 3] == -1).all()


# --------------------------------------------------------------------------- real stages


def write_cube(path: Path, translate=(0.0, 0.0, 0.0)) -> Path:
    data = cube_mesh()
    U.write_asset_usd(path, "crate", U.UsdMeshData(data.points, data.face_indices, data.corner_normals,
                                                   data.corner_uvs, data.corner_tangents, translate),
                      U.MaterialSpec(), meters_per_unit=0.01)
    return path


def edit(path: Path, fn) -> None:
    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        layer.Reload(force=True)
    stage = Usd.Stage.Open(str(path))
    fn(stage, UsdGeom.Mesh(stage.GetPrimAtPath("/crate/Mesh")))
    stage.GetRootLayer().Save()


def winding_agrees(g: dict) -> np.ndarray:
    """Per face: its CCW winding faces the way its corner normals point."""
    p = g["points"][g["face_indices"]]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return np.einsum("mk,mk->m", fn, g["corner_normals"].mean(axis=1)) > 0


def test_clean_file_reads_as_authored(tmp_path):
    path = write_cube(tmp_path / "crate.usd", translate=(10.0, 0.0, -3.0))
    g, facts = CM.read_composed(path, 0.01)
    data = cube_mesh()
    world = np.asarray(g["points"]) + g["translate"]
    assert np.allclose(world[g["face_indices"]], data.points[data.face_indices] + (10.0, 0.0, -3.0), atol=1e-6)
    assert np.allclose(g["corner_normals"], data.corner_normals, atol=1e-6)
    assert np.allclose(g["corner_uvs"], data.corner_uvs, atol=1e-6)
    assert np.allclose(g["corner_tangents"], data.corner_tangents, atol=1e-6)
    assert winding_agrees(g).all() and not g["double_sided"]
    assert facts["default_prim"] == "/crate" and facts["kind"] == "component"
    assert facts["drawn"] == ["/crate/Mesh"] and facts["meshes"][0]["extent_error"] == 0.0
    assert facts["time_sampled"] == [] and facts["metrics_authored"] == {"metersPerUnit": True, "upAxis": True}


def test_holes_quads_and_transforms(tmp_path):
    """holeIndices drop faces; quads are fanned; parents, every xformOp and resetXformStack apply."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "m.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/A")
    stage.SetDefaultPrim(root.GetPrim())
    root.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    m = UsdGeom.Mesh.Define(stage, "/A/M")
    m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0)])
    m.CreateFaceVertexCountsAttr([4, 3])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 1, 4, 2])
    m.CreateHoleIndicesAttr([1])
    m.AddTranslateOp().Set(Gf.Vec3d(1, 0, 0))
    m.AddRotateZOp().Set(90.0)
    stage.GetRootLayer().Save()
    g, facts = CM.read_composed(tmp_path / "m.usda", 1.0)
    assert g["face_indices"].shape == (2, 3)  # the quad, fanned; the triangle is a hole
    assert facts["meshes"][0]["holes"] == 1 and facts["meshes"][0]["faces"] == 2
    world = g["points"] + g["translate"]
    used = world[np.unique(g["face_indices"])]
    # rotate 90 about Z, then translate x by 1, then the parent's scale 2: x in [0, 2], y in [0, 2]
    assert np.allclose(used.min(0), (0, 0, 0)) and np.allclose(used.max(0), (2, 2, 0))
    m.GetPrim().GetAttribute("xformOpOrder").Set(["!resetXformStack!", "xformOp:translate", "xformOp:rotateZ"])
    stage.GetRootLayer().Save()
    g, _ = CM.read_composed(tmp_path / "m.usda", 1.0)
    used = (g["points"] + g["translate"])[np.unique(g["face_indices"])]
    assert np.allclose(used.min(0), (0, 0, 0)) and np.allclose(used.max(0), (1, 1, 0))  # the parent no longer scales


def test_stage_metrics_bring_the_candidate_back(tmp_path):
    path = write_cube(tmp_path / "crate.usd")
    clean, _ = CM.read_composed(path, 0.01)
    edit(path, lambda s, m: (UsdGeom.SetStageUpAxis(s, UsdGeom.Tokens.z), UsdGeom.SetStageMetersPerUnit(s, 0.02)))
    g, facts = CM.read_composed(path, 0.01)
    from pipeline.mesh.load import to_y_up

    expect = to_y_up(np.asarray(clean["points"]) + clean["translate"], "Z") * 2.0
    assert np.allclose(np.asarray(g["points"]) + g["translate"], expect, atol=1e-6)
    assert facts["up_axis"] == "Z" and facts["meters_per_unit"] == 0.02


@pytest.mark.parametrize("how", ["leftHanded", "mirror", "both"])
def test_winding_follows_orientation_and_mirroring(tmp_path, how):
    path = write_cube(tmp_path / "crate.usd")

    def change(stage, mesh):
        if how in ("leftHanded", "both"):
            mesh.GetOrientationAttr().Set(UsdGeom.Tokens.leftHanded)
        if how in ("mirror", "both"):
            mesh.AddScaleOp().Set(Gf.Vec3f(-1, 1, 1))
    edit(path, change)
    g, _ = CM.read_composed(path, 0.01)
    agrees = winding_agrees(g)
    # leftHanded makes clockwise the front: this CCW-outward cube is drawn inside out, mirrored or
    # not; a mirroring transform alone changes no front (engines flip the winding with it)
    if how == "mirror":
        assert agrees.all()
    else:
        assert not agrees.any()
    if how != "leftHanded":
        assert (g["corner_tangents"][..., 3] == -cube_mesh().corner_tangents[..., 3]).all()


def test_visibility_and_purpose_hide_meshes(tmp_path):
    path = write_cube(tmp_path / "crate.usd")

    def add(stage, mesh):
        for name, how in (("Guide", "guide"), ("Proxy", "proxy"), ("Hidden", "invisible"), ("Child", "parent")):
            if how == "parent":
                x = UsdGeom.Xform.Define(stage, "/crate/Off")
                x.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
                p = UsdGeom.Mesh.Define(stage, "/crate/Off/Child")
            else:
                p = UsdGeom.Mesh.Define(stage, f"/crate/{name}")
            p.CreatePointsAttr([(0, 0, 0), (5, 0, 0), (0, 5, 0)])
            p.CreateFaceVertexCountsAttr([3])
            p.CreateFaceVertexIndicesAttr([0, 1, 2])
            if how in ("guide", "proxy"):
                p.CreatePurposeAttr(how)
            elif how == "invisible":
                p.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    edit(path, add)
    g, facts = CM.read_composed(path, 0.01)
    assert facts["drawn"] == ["/crate/Mesh"] and g["face_indices"].shape == (12, 3)
    reasons = {m["path"]: m["not_drawn"] for m in facts["meshes"]}
    assert reasons == {"/crate/Mesh": None, "/crate/Guide": "purpose guide", "/crate/Proxy": "purpose proxy",
                       "/crate/Hidden": "invisible", "/crate/Off/Child": "invisible"}
    edit(path, lambda s, m: m.CreatePurposeAttr("proxy"))
    g, facts = CM.read_composed(path, 0.01)
    assert g is None and "no mesh is drawn" in facts["error"]


def test_indexed_vertex_uvs_and_primvar_normals(tmp_path):
    """An indexed vertex-interpolated st and primvars:normals (which win over normals) are expanded."""
    path = write_cube(tmp_path / "crate.usd")

    def change(stage, mesh):
        pv = UsdGeom.PrimvarsAPI(mesh)
        st = pv.GetPrimvar("st")
        st.SetInterpolation(UsdGeom.Tokens.vertex)
        st.Set(Vt.Vec2fArray([(0.25, 0.75), (0.5, 0.5)]))
        st.SetIndices(Vt.IntArray([i % 2 for i in range(8)]))
        nv = pv.CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.constant)
        nv.Set(Vt.Vec3fArray([(0, 1, 0)]))
    edit(path, change)
    g, _ = CM.read_composed(path, 0.01)
    faces = cube_mesh().face_indices
    want = np.array([(0.25, 0.75), (0.5, 0.5)])[faces % 2]
    assert np.allclose(g["corner_uvs"], want)
    assert np.allclose(g["corner_normals"], (0, 1, 0))


def test_double_sided_is_drawn_both_ways(good_build, tmp_path):  # noqa: F811
    out = copy_asset(good_build, tmp_path, "box")
    inputs = load_asset(out, "box", manifest_entry(out, "box"))
    single, _ = render_mesh(inputs)
    edit_asset(out, "box", lambda s, m: m.GetDoubleSidedAttr().Set(True))
    inputs = load_asset(out, "box", manifest_entry(out, "box"))
    double, notes = render_mesh(inputs)
    assert double.n_triangles == 2 * single.n_triangles and any("doubleSided" in n for n in notes)


# A fresh interpreter loads one asset with every ThreadPoolExecutor recording, when it is made,
# whether pxr's libraries are loaded yet: load_asset's texture decodes must start after them (see
# the comment there: pxr's load-time initialisers and a decode thread's first OpenImageIO image
# can deadlock on the GIL and the dynamic loader's lock).
_DECODE_ORDER_PROBE = """
import concurrent.futures as cf, json, sys
from pathlib import Path
seen = []
class Recording(cf.ThreadPoolExecutor):
    def __init__(self, *a, **k):
        seen.append("pxr.Tf" in sys.modules)
        super().__init__(*a, **k)
cf.ThreadPoolExecutor = Recording
from validator.inputs import load_asset
out = Path(sys.argv[1])
entry = json.loads((out / "manifest.json").read_text())["assets"]["box"]
inputs = load_asset(out, "box", entry)
print(json.dumps({"pools": seen, "decoded": sorted(k for k, t in inputs.textures.items() if t.ok)}))
"""


def test_textures_decode_after_pxr_is_loaded(good_build):  # noqa: F811
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-c", _DECODE_ORDER_PROBE, str(good_build)], capture_output=True, text=True,
                       timeout=300, cwd=root, env={**os.environ, "PYTHONPATH": str(root)})
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert "normal" in got["decoded"], got  # the decodes ran, on the pools recorded
    assert got["pools"] and all(got["pools"]), got


# --------------------------------------------------------------------------- detectors on the test library


def manifest_entry(out: Path, asset: str) -> dict:
    return json.loads((out / "manifest.json").read_text())["assets"][asset]


def copy_asset(good: Path, tmp_path: Path, asset: str) -> Path:
    """OUT with the manifest and one asset folder of the good build (its hi-poly found through input_absolute)."""
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(good / "manifest.json", out / "manifest.json")
    shutil.copytree(good / asset, out / asset)
    return out


def edit_asset(out: Path, asset: str, fn) -> None:
    """fn(stage, mesh) on OUT/asset/asset.usd, saved in place."""
    path = out / asset / f"{asset}.usd"
    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        layer.Reload(force=True)
    stage = Usd.Stage.Open(str(path))
    mesh = next(UsdGeom.Mesh(p) for p in Usd.PrimRange(stage.GetDefaultPrim()) if p.IsA(UsdGeom.Mesh))
    fn(stage, mesh)
    stage.GetRootLayer().Save()


def _stale_extent(stage, mesh):
    e = np.asarray(mesh.GetExtentAttr().Get())
    c, h = e.mean(axis=0), (e[1] - e[0]) / 4
    mesh.GetExtentAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, c - h)), Gf.Vec3f(*map(float, c + h))]))


def _no_default_prim(stage, mesh):
    stage.GetRootLayer().ClearDefaultPrim()


def _bad_kind(stage, mesh):
    Usd.ModelAPI(stage.GetDefaultPrim()).SetKind("bogus")


def _no_metrics(stage, mesh):
    stage.GetRootLayer().pseudoRoot.ClearInfo("metersPerUnit")
    stage.GetRootLayer().pseudoRoot.ClearInfo("upAxis")


def _absolute_texture(stage, mesh):
    tex = UsdShade.Shader(stage.GetPrimAtPath(f"{stage.GetDefaultPrim().GetPath()}/Materials/Material/NormalTexture"))
    resolved = tex.GetInput("file").Get().resolvedPath
    tex.GetInput("file").Set(Sdf.AssetPath(resolved))  # resolves, but absolute


def _missing_texture(stage, mesh):
    tex = UsdShade.Shader(stage.GetPrimAtPath(f"{stage.GetDefaultPrim().GetPath()}/Materials/Material/NormalTexture"))
    tex.GetInput("file").Set(Sdf.AssetPath("./nowhere_normal.png"))


def _time_samples(stage, mesh):
    pts = mesh.GetPointsAttr().Get()
    mesh.GetPointsAttr().Set(pts, Usd.TimeCode(1.0))


def _holes(stage, mesh):
    n = len(mesh.GetFaceVertexCountsAttr().Get())
    mesh.CreateHoleIndicesAttr().Set(Vt.IntArray(list(range(0, n, 10))))


def _catmull_clark(stage, mesh):
    mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.catmullClark)


def _unbound_second_mesh(stage, mesh):
    extra = UsdGeom.Mesh.Define(stage, stage.GetDefaultPrim().GetPath().AppendChild("Extra"))
    extra.CreatePointsAttr([(0, 0, 0), (0.01, 0, 0), (0, 0.01, 0)])
    extra.CreateFaceVertexCountsAttr([3])
    extra.CreateFaceVertexIndicesAttr([0, 1, 2])
    extra.CreateExtentAttr([(0, 0, 0), (0.01, 0.01, 0)])
    extra.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # the schema's fallback is catmullClark


def _st_reader_renamed(stage, mesh):
    mat = stage.GetPrimAtPath(f"{stage.GetDefaultPrim().GetPath()}/Materials/Material")
    mat.GetAttribute("inputs:frame:stPrimvarName").Set("st_missing")


STAGE_CASES = {
    "stale_extent": _stale_extent,
    "no_default_prim": _no_default_prim,
    "invalid_kind": _bad_kind,
    "stage_metrics_missing": _no_metrics,
    "texture_path": _absolute_texture,
    "time_samples": _time_samples,
    "hidden_faces": _holes,
    "subdivided_mesh": _catmull_clark,
    "material_binding": _unbound_second_mesh,
    "missing_primvar": _st_reader_renamed,
}


@pytest.mark.parametrize("artifact", sorted(STAGE_CASES))
def test_stage_contract_rule(good_build, renderer, tmp_path, artifact):  # noqa: F811
    out = copy_asset(good_build, tmp_path, "box")
    edit_asset(out, "box", STAGE_CASES[artifact])
    failed, findings = run(D.StageContract(), context(out, "box", renderer))
    assert failed == {artifact}, [(f.artifact, f.value, f.message) for f in findings if f.failed]
    assert artifact in D.StageContract.artifacts


def test_stage_contract_clean_and_unresolved_texture(good_build, renderer, tmp_path):  # noqa: F811
    out = copy_asset(good_build, tmp_path, "box")
    edit_asset(out, "box", _missing_texture)
    check_pair(D.StageContract(), context(good_build, "box", renderer), context(out, "box", renderer), "texture_path")
    _, findings = run(D.StageContract(), context(out, "box", renderer))
    assert "does not resolve" in next(f.message for f in findings if f.artifact == "texture_path")


def test_stage_contract_names_the_stale_extent(good_build, renderer, tmp_path):  # noqa: F811
    out = copy_asset(good_build, tmp_path, "box")
    edit_asset(out, "box", _stale_extent)
    _, findings = run(D.StageContract(), context(out, "box", renderer))
    f = next(f for f in findings if f.artifact == "stale_extent")
    assert f.failed and "stale extent, 50 % of the points' bounds" in f.message


def _scaled(stage, mesh):
    UsdGeom.Xformable(mesh).AddScaleOp(UsdGeom.XformOp.PrecisionFloat, "extra").Set(Gf.Vec3f(1.06, 1.06, 1.06))


def _moved(stage, mesh):
    UsdGeom.Xformable(stage.GetDefaultPrim()).AddTranslateOp().Set(Gf.Vec3d(0.1, 0.0, 0.0))


def _rotated(stage, mesh):
    UsdGeom.Xformable(stage.GetDefaultPrim()).AddRotateXOp().Set(90.0)


def test_placement_scaled(good_build, renderer, tmp_path):  # noqa: F811
    out = copy_asset(good_build, tmp_path, "box")
    edit_asset(out, "box", _scaled)
    check_pair(D.Placement(), context(good_build, "box", renderer), context(out, "box", renderer), "bounds_mismatch")
    failed, findings = run(D.Placement(), context(out, "box", renderer))
    assert failed == {"bounds_mismatch"}
    # 6 % on top of the decimated box being a little smaller than its rippled hi-poly (its faces
    # refitted through the middle of the ripples, inside their crests)
    pct = re.search(r"candidate bounds ([\d.]+) % larger than the reference", findings[0].message)
    assert pct and 4.0 <= float(pct.group(1)) <= 6.5, findings[0].message


def test_placement_moved(good_build, renderer, tmp_path):  # noqa: F811
    out = copy_asset(good_build, tmp_path, "box")
    edit_asset(out, "box", _moved)
    failed, _ = run(D.Placement(), context(out, "box", renderer))
    assert failed == {"bounds_offset"}


def test_placement_rotated(good_build, renderer, tmp_path):  # noqa: F811
    out = copy_asset(good_build, tmp_path, "tile")  # a slab: a quarter turn about x exchanges y and z
    edit_asset(out, "tile", _rotated)
    failed, findings = run(D.Placement(), context(out, "tile", renderer))
    assert "bounds_mismatch" in failed
    assert "rotated" in next(f.message for f in findings if f.artifact == "bounds_mismatch")



# --------------------------------------------------------------------------- views that resolve the asset


def cable_mesh(length: float = 100.0, diameter: float = 0.02, rings: int = 200, sides: int = 12):
    """A closed tube along x, ``length`` x ``diameter``, standing on y = 0, CCW outward."""
    from pipeline.mesh import Mesh

    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    x = np.linspace(-length / 2, length / 2, rings)
    r = diameter / 2
    ring = np.stack([np.zeros(sides), r * np.cos(a) + r, r * np.sin(a)], 1)
    pts = np.concatenate([ring + (xi, 0, 0) for xi in x] + [[(x[0], r, 0), (x[-1], r, 0)]])
    faces = []
    for i in range(rings - 1):
        for j in range(sides):
            p, q = i * sides + j, i * sides + (j + 1) % sides
            faces += [(p, q, q + sides), (p, q + sides, p + sides)]
    c0, c1 = len(pts) - 2, len(pts) - 1
    last = (rings - 1) * sides
    for j in range(sides):
        faces += [(c0, (j + 1) % sides, j), (c1, last + j, last + (j + 1) % sides)]
    return Mesh(pts, np.array(faces))


def test_narrowest_width_px_of_a_cable():
    from validator import geometry as G
    from validator.scene import Camera

    m = cable_mesh()
    box = G.oriented_box(m.positions)
    side = np.sort(np.linalg.norm(box[[1, 2, 4]] - box[0], axis=1))
    assert side[0] == pytest.approx(0.02, rel=0.05) and side[2] == pytest.approx(100.0, rel=1e-3)
    lo, hi = m.positions.min(0), m.positions.max(0)
    for az, el in ((20, 25), (120, 55), (-60, 5)):
        cam = Camera.frame_bbox(lo, hi, az, el)
        px = G.narrowest_width_px(box, cam.view_matrix(), cam.projection_matrix(1.0), 512)
        assert 0.05 < px < 0.5, (az, el, px)  # 0.02 across at ~4.7 px per unit (the diagonal of its square)
        # the same camera on a box 100 times thicker sees it 100 times wider
        thick = (box - box.mean(0)) * (1, 100, 100) + box.mean(0)
        assert G.narrowest_width_px(thick, cam.view_matrix(), cam.projection_matrix(1.0), 512) > 50 * px


def test_a_thin_cable_is_too_coarse_to_judge_not_failed(tmp_path, renderer):
    from pipeline.run.batch import BatchOptions, run_batch
    from pipeline.config import discover_jobs, load_config
    from tests.shapes import write_obj
    from validator.validate import validate_build

    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "cable.obj", cable_mesh())
    (src / "assets.toml").write_text('[defaults]\nmap_resolution = 64\nuv_padding = 2\ntarget_triangles = 800\n'
                                     'maps = ["normal_tangent", "normal_object"]\neffects = ["normal_map"]\n')
    manifest = run_batch(discover_jobs(src, load_config(src / "assets.toml")), tmp_path / "out", BatchOptions(jobs=1))
    assert manifest["assets"]["cable"]["status"] == "ok", manifest["assets"]["cable"].get("error")
    a = validate_build(tmp_path / "out", renderer=renderer).assets["cable"]
    for name, row in a.views.items():
        assert row["narrowest_extent_px"] < 8.0 and row["judged"].startswith("too coarse to judge"), (name, row)
    judged = {(f.artifact, f.view) for f in a.findings if f.view is not None}
    assert not any(art in ("silhouette_mismatch", "silhouette_holes", "flip_error") for art, _ in judged), judged
    assert any("too coarse to judge" in n for n in a.notes)


def test_box_tiles_slice_the_longest_side():
    from validator import geometry as G

    box = G.oriented_box(cable_mesh(length=20.0, diameter=0.5).positions)
    tiles = G.box_tiles(box, 4)
    assert len(tiles) == 4
    for t in tiles:
        side = np.sort(np.linalg.norm(t[[1, 2, 4]] - t[0], axis=1))
        assert side[2] == pytest.approx(5.0, rel=1e-3) and side[0] == pytest.approx(0.5, rel=0.05)
    # consecutive tiles meet, and together they span the box exactly
    assert np.allclose(np.concatenate(tiles).min(0), box.min(0)) and np.allclose(np.concatenate(tiles).max(0), box.max(0))
    assert np.allclose(tiles[0].max(0)[0], tiles[1].min(0)[0], atol=1e-9) or np.allclose(tiles[0].min(0)[0], tiles[1].max(0)[0], atol=1e-9)


def test_a_moderately_thin_asset_is_judged_in_tiles(tmp_path, renderer):
    """A rod too thin for the whole-asset views (under min_resolved_px) but not for a few tiles
    along it is judged in those tiles: each tile view resolves it and gets its silhouette and FLIP
    findings, while the whole-asset view says it is too coarse."""
    from pipeline.config import discover_jobs, load_config
    from pipeline.run.batch import BatchOptions, run_batch
    from tests.shapes import write_obj
    from validator.validate import validate_build

    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "rod.obj", cable_mesh(length=20.0, diameter=0.12, rings=120, sides=16))
    (src / "assets.toml").write_text('[defaults]\nmap_resolution = 128\nuv_padding = 2\ntarget_triangles = 1200\n'
                                     'maps = ["normal_tangent"]\neffects = ["normal_map"]\n')
    manifest = run_batch(discover_jobs(src, load_config(src / "assets.toml")), tmp_path / "out", BatchOptions(jobs=1))
    assert manifest["assets"]["rod"]["status"] == "ok", manifest["assets"]["rod"].get("error")
    a = validate_build(tmp_path / "out", renderer=renderer).assets["rod"]
    base = [n for n in a.views if "_tile" not in n]
    tiles = [n for n in a.views if "_tile" in n]
    assert base and tiles, a.views.keys()
    assert all(a.views[n]["narrowest_extent_px"] < 8.0 and "judged" in a.views[n] for n in base)
    assert all(a.views[n]["narrowest_extent_px"] >= 8.0 and "judged" not in a.views[n] for n in tiles)
    judged = {f.view for f in a.findings if f.artifact in ("silhouette_mismatch", "flip_error")}
    assert set(tiles) <= judged and not (set(base) & judged)
    assert a.verdict == "pass", [f.message for f in a.findings if f.failed]


def test_views_that_resolve_the_asset_are_judged(good_build, renderer):  # noqa: F811
    from validator.validate import validate_build

    a = validate_build(good_build, only=["box"], renderer=renderer).assets["box"]
    for name, row in a.views.items():
        assert row["narrowest_extent_px"] > 100 and "judged" not in row, (name, row)
        assert {"silhouette_mismatch", "flip_error"} <= {f.artifact for f in a.findings if f.view == name}
