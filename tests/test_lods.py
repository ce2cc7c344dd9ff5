"""The LOD chain (setting ``lods``, pipeline/simplify/lods.py, the ``lods`` stage): real builds of a
small library, read back from the files.

- crate: a rippled box with hard edges (crease splits and uv seams), lods [1.0, 0.5, 0.25, 0.1];
- ball: a sphere in centimetres with the same chain;
- plain: the box with the default lods = [1.0] (LOD0 only: the USD and files as without LODs);
- packed: the box with the chain and usd_payload = true (the geometry in packed_geometry.usd);
- armadillo (its own build, ``own_layout``): the demo scan at 1500 triangles, lods [1.0, 0.5, 0.2],
  whose LOD2 cannot reach its target over LOD0's charts and is built with its own UVs and maps;
  flat: the same with usd_payload = false (one layer).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.errors import ConfigError
from pipeline import constants as C
from tests.conftest import ROOT, build_library
from tests.shapes import icosphere, write_obj
from tests.test_validate import box_mesh

LIBRARY_TOML = """
[defaults]
map_resolution = 64
uv_padding = 2
target_triangles = 800
lods = [1.0, 0.5, 0.25, 0.1]

[assets.crate]
usd_payload = false

[assets.ball]
meters_per_unit = 0.01

[assets.plain]
lods = [1.0]
usd_payload = false

[assets.packed]
usd_payload = true
"""
CHAINS = ("crate", "ball", "packed")
FRACTIONS = (1.0, 0.5, 0.25, 0.1)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("lod-library")
    src = root / "in"
    src.mkdir()
    write_obj(src / "crate.obj", box_mesh(24))
    write_obj(src / "plain.obj", box_mesh(24))
    write_obj(src / "packed.obj", box_mesh(24))
    write_obj(src / "ball.obj", icosphere(4))
    return build_library(src, LIBRARY_TOML, root / "out")


def raw_variant(path, variant: str | None):
    """(float32 points[faces] (t, 3, 3), st (t, 3, 2), normals, tangents, translate) of the Mesh with
    ``variant`` of the LOD set selected (None: as authored), read with pxr, uncomposed by us."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    root = stage.GetDefaultPrim()
    if variant is not None:
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            root.GetVariantSets().GetVariantSet("LOD").SetVariantSelection(variant)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(root.GetPath().AppendChild("Mesh")))
    pts = np.asarray(mesh.GetPointsAttr().Get(), np.float32)
    fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
    pv = UsdGeom.PrimvarsAPI(mesh)
    st = np.asarray(pv.GetPrimvar("st").Get(), np.float32).reshape(-1, 3, 2)
    tan = np.asarray(pv.GetPrimvar("tangents").Get(), np.float32).reshape(-1, 3, 4)
    nrm = np.asarray(mesh.GetNormalsAttr().Get(), np.float32).reshape(-1, 3, 3)
    translate = tuple(np.asarray(mesh.GetLocalTransformation(Usd.TimeCode.Default()))[3, :3])
    return pts[fvi], st, nrm, tan, translate


def rows(*corner_arrays) -> set[bytes]:
    """Every corner's attributes joined, as bytes (bit-for-bit comparison)."""
    flat = np.concatenate([a.reshape(-1, a.shape[-1]) for a in corner_arrays], axis=1)
    return {r.tobytes() for r in np.ascontiguousarray(flat, np.float32)}


# --------------------------------------------------------------------------- the setting


@pytest.mark.parametrize("value, words", [
    ([0.5, 0.25], "lods[0] must be 1.0"),
    ([1.0, 0.5, 0.5], "strictly decreasing"),
    ([1.0, 0.6, 0.7], "strictly decreasing"),
    ([1.0, 0.0], "lods[1] must be > 0.0"),
    ([1.0, -0.5], "lods[1] must be > 0.0"),
    ([], "non-empty list"),
    ("1.0", "non-empty list"),
    ([1.0, "half"], "lods[1] must be a number"),
])
def test_bad_lods_are_one_line_config_errors_naming_the_key(value, words):
    from pipeline.config import parse_config

    text = f"[assets.a]\nlods = {json.dumps(value)}\n"
    with pytest.raises(ConfigError) as err:
        parse_config(text)
    message = str(err.value)
    assert "lods" in message and words in message and "\n" not in message, message


def test_default_is_lod0_only():
    from pipeline.config import parse_config

    cfg = parse_config("[assets.a]\n")
    assert cfg.defaults.lods == (1.0,) and cfg.defaults.as_dict()["lods"] == [1.0]
    assert parse_config("[assets.a]\nlods = [1, 0.5]\n").assets["a"].lods == (1.0, 0.5)


# --------------------------------------------------------------------------- the chain


@pytest.mark.parametrize("name", CHAINS)
def test_triangle_counts_follow_the_fractions(library, name):
    _, assets = library
    lods = assets[name]["lods"]
    n0 = assets[name]["triangles"]["output"]
    assert [lod["lod"] for lod in lods] == [0, 1, 2, 3] and tuple(lod["fraction"] for lod in lods) == FRACTIONS
    assert lods[0]["triangles"] == n0
    for lod in lods[1:]:
        target = round(lod["fraction"] * n0)
        assert lod["target_triangles"] == target
        # the box's charts let it share LOD0's layout, unless meshoptimizer's LOD came out open
        # (an edge of four faces: it tests no link condition) and the LOD was built on its own
        if lod["uv_layout"] == "own":
            assert lod["own_reason"] == "opened" and lod["files"]["textures"], lod
        else:
            assert lod["uv_layout"] == "lod0" and "textures" not in lod["files"]
        assert abs(lod["triangles"] - target) <= max(2, 0.05 * target), lod


@pytest.mark.parametrize("name", CHAINS)
def test_hausdorff_grows_as_triangles_fall(library, name):
    _, assets = library
    lods = assets[name]["lods"]
    entry = assets[name]
    assert lods[0]["hausdorff_max"] == entry["metrics"]["decimation"]["hausdorff_max"]
    for a, b in zip(lods, lods[1:]):
        assert b["hausdorff_mean"] >= 0.9 * a["hausdorff_mean"], (a, b)
        assert b["hausdorff_max"] >= 0.8 * a["hausdorff_max"], (a, b)
    assert lods[-1]["hausdorff_mean"] > 1.5 * lods[0]["hausdorff_mean"]  # 10 % of the triangles is coarser
    assert lods[-1]["hausdorff_max"] < 0.1  # still the same shape (a 80-triangle sphere: 5.3 %)


@pytest.mark.parametrize("name", CHAINS)
def test_lod_corners_are_lod0_corners(library, name):
    """Every corner of every LOD has a corner of LOD0 with the same position, uv, normal and tangent,
    bit for bit (float32 as written): the LODs share LOD0's vertices, UV layout and maps."""
    out, _ = library
    usd = out / name / f"{name}.usd"
    p0, st0, n0, t0, tr0 = raw_variant(usd, "LOD0")
    lod0 = rows(p0, st0, n0, t0)
    for k in (1, 2, 3):
        p, st, n, t, tr = raw_variant(usd, f"LOD{k}")
        assert tr == tr0  # one re-centring for the chain
        assert rows(p, st, n, t) <= lod0, f"LOD{k}"


@pytest.mark.parametrize("name", CHAINS)
def test_seams_stay_closed(library, name):
    """LOD0 is watertight (the box and the sphere are), and so is every LOD as positions: the
    simplifier moved both sides of every uv seam and crease split together."""
    from pipeline.mesh.topology import is_watertight

    out, _ = library
    for k in (0, 1, 2, 3):
        p, *_ = raw_variant(out / name / f"{name}.usd", f"LOD{k}")
        positions, faces = np.unique(p.reshape(-1, 3), axis=0, return_inverse=True)
        assert is_watertight(positions.astype(np.float64), faces.reshape(-1, 3)), f"LOD{k}"


# --------------------------------------------------------------------------- USD


def test_variant_set_names_selection_and_switching(library):
    from pxr import Kind, Usd, UsdShade

    from validator.composed import read_composed

    out, assets = library
    usd = out / "crate" / "crate.usd"
    stage = Usd.Stage.Open(str(usd))
    root = stage.GetDefaultPrim()
    assert Usd.ModelAPI(root).GetKind() == Kind.Tokens.component and Usd.ModelAPI(root).GetAssetName() == "crate"
    vset = root.GetVariantSets().GetVariantSet("LOD")
    assert root.GetVariantSets().GetNames() == ["LOD"]
    assert sorted(vset.GetVariantNames()) == ["LOD0", "LOD1", "LOD2", "LOD3"] and vset.GetVariantSelection() == "LOD0"
    materials = stage.GetPrimAtPath(root.GetPath().AppendChild("Materials"))
    assert materials.GetTypeName() == "Scope"
    counts, bound, screen = [], set(), []
    for k in range(4):
        geometry, facts = read_composed(usd, 1.0, lod_variant=f"LOD{k}")
        counts.append(geometry["face_indices"].shape[0])
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            vset.SetVariantSelection(f"LOD{k}")
        mesh = stage.GetPrimAtPath(root.GetPath().AppendChild("Mesh"))
        bound.add(str(UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()[0].GetPath()))
        screen.append(mesh.GetAttribute("lopoly:lodScreenSize").Get())
        assert facts["lod_variants"]["selection"] == "LOD0"  # the file's own selection, untouched
    assert counts == [lod["triangles"] for lod in assets["crate"]["lods"]]
    assert len(set(counts)) == 4  # switching the variant changes the composed mesh
    assert bound == {"/crate/Materials/Material"}
    assert np.allclose(screen, [lod["screen_size"] for lod in assets["crate"]["lods"]])
    assert screen[0] == 1.0 and all(a > b for a, b in zip(screen, screen[1:]))


@pytest.mark.parametrize("name", CHAINS + ("plain",))
def test_every_lod_passes_usd_validation(library, name):
    from pipeline.export.usd import validate_usd

    out, _ = library
    assert validate_usd(out / name / f"{name}.usd") == []


@pytest.mark.parametrize("name, mpu", [("ball", 0.01), ("packed", 1.0)])
def test_variant_copies_select_their_lod(library, name, mpu):
    """validate_usd validates each LOD through a copy selecting it: that copy composes that LOD
    (also when the variant set lives in the payload)."""
    from pipeline.export.usd import variant_selected_copy

    from validator.composed import read_composed

    out, assets = library
    usd = out / name / f"{name}.usd"
    for k in (1, 3):
        with variant_selected_copy(usd, f"LOD{k}") as copy:
            geometry, _ = read_composed(copy, mpu)
            assert geometry["face_indices"].shape[0] == assets[name]["lods"][k]["triangles"]
        assert not copy.exists()


def test_geometry_behind_a_payload(library):
    """usd_payload: the root layer holds the root prim (kind, assetInfo), the Materials scope and the
    LOD variant set, each variant a payload arc to its LOD's prim of packed_geometry.usd, no Mesh;
    unloaded, the stage lists the LODs and selects LOD0 but has no mesh; loaded, every LOD composes
    as the one-layer crate's does (same triangles, bound to the root layer's one Material)."""
    from pxr import Sdf, Usd, UsdGeom, UsdShade

    from pipeline.export.usd import variant_selected_copy

    out, assets = library
    usd = out / "packed" / "packed.usd"
    layer = Sdf.Layer.FindOrOpen(str(usd))
    root = layer.GetPrimAtPath("/packed")
    assert sorted(root.nameChildren.keys()) == ["Materials"] and list(root.variantSets.keys()) == ["LOD"]
    variants = root.variantSets["LOD"].variants
    assert sorted(variants.keys()) == [f"LOD{k}" for k in range(len(assets["packed"]["lods"]))]
    for name, variant in variants.items():
        items = variant.primSpec.payloadList.prependedItems
        assert [(p.assetPath, str(p.primPath)) for p in items] == [("./packed_geometry.usd", f"/{name}")]
    unloaded = Usd.Stage.Open(str(usd), Usd.Stage.LoadNone)
    assert unloaded.GetDefaultPrim().GetVariantSets().GetVariantSet("LOD").GetVariantSelection() == "LOD0"
    assert not unloaded.GetPrimAtPath("/packed/Mesh")
    loaded = Usd.Stage.Open(str(usd))
    assert Usd.ModelAPI(loaded.GetDefaultPrim()).GetKind() == "component"
    for k, lod in enumerate(assets["packed"]["lods"]):
        with variant_selected_copy(usd, f"LOD{k}") as copy:
            stage = Usd.Stage.Open(str(copy))
            mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/packed/Mesh"))
            assert len(mesh.GetFaceVertexCountsAttr().Get()) == lod["triangles"] == assets["crate"]["lods"][k]["triangles"]
            bound, _ = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
            assert bound and bound.GetPath() == Sdf.Path("/packed/Materials/Material")
    files = assets["packed"]["lods"][0]["files"]
    assert files["usd_geometry"] == "packed/packed_geometry.usd" and (out / files["usd_geometry"]).is_file()


def test_lod0_only_build_is_as_before(library):
    """lods = [1.0]: no variant set, the Mesh authored directly under the root, no screen size, one
    .glb, no ``lods`` stage; the manifest's lods entry holds LOD0 alone."""
    from pxr import Usd

    out, assets = library
    stage = Usd.Stage.Open(str(out / "plain" / "plain.usd"))
    root = stage.GetDefaultPrim()
    assert not root.GetVariantSets().GetNames()
    mesh = root.GetPrimAtPath("Mesh")
    assert mesh and mesh.GetPrimStack()[0].layer == stage.GetRootLayer()
    assert not mesh.GetAttribute("lopoly:lodScreenSize")
    assert sorted(p.name for p in (out / "plain").glob("*.glb")) == ["plain.glb"]
    entry = assets["plain"]
    assert "lods" not in entry["timings"]
    assert entry["lods"] == [{"lod": 0, "fraction": 1.0, "target_triangles": entry["triangles"]["output"],
                              "triangles": entry["triangles"]["output"],
                              "hausdorff_max": entry["metrics"]["decimation"]["hausdorff_max"],
                              "hausdorff_mean": entry["metrics"]["decimation"]["hausdorff_mean"],
                              "screen_size": 1.0, "variant": None,
                              "files": {"usd": "plain/plain.usd", "gltf": "plain/plain.glb"}}]


# --------------------------------------------------------------------------- glTF


def test_every_lod_glb_passes_the_khronos_validator(library, gltf_validator):
    out, assets = library
    files, triangles = [], []
    for name in ("crate", "ball"):
        for lod in assets[name]["lods"]:
            files.append(out / lod["files"]["gltf"])
            triangles.append(lod["triangles"])
    assert [f.name for f in files[:4]] == ["crate.glb", "crate_lod1.glb", "crate_lod2.glb", "crate_lod3.glb"]
    for path, n, report in zip(files, triangles, gltf_validator(files)):
        issues = report["issues"]
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0 and issues["numInfos"] == 0, \
            (path.name, issues["messages"])
        assert report["info"]["totalTriangleCount"] == n and report["info"]["hasTextures"]


# --------------------------------------------------------------------------- the validator


def test_validator_judges_every_lod_and_catches_a_moved_one(library, tmp_path, renderer):
    """The clean chain passes lod_chain (every LOD within its own bound); LOD2's points scaled by
    1.1 inside its variant fail lod_error (and its extent goes stale), LOD0 still passes."""
    import shutil

    from pxr import Sdf, Vt

    from validator.validate import validate_build

    out, _ = library
    report = validate_build(out, only=["crate", "packed"], renderer=renderer)
    for name in ("crate", "packed"):
        rep = report.assets[name]
        lod_findings = [f for f in rep.findings if f.detector == "lod_chain"]
        assert rep.verdict == "pass", (name, [f.as_dict() for f in rep.failed_findings])
        assert {f.view for f in lod_findings if f.artifact == "lod_error"} == {"LOD1", "LOD2", "LOD3"}

    bad = tmp_path / "out"
    shutil.copytree(out, bad)
    layer = Sdf.Layer.FindOrOpen(str(bad / "crate" / "crate.usd"))
    spec = layer.GetPrimAtPath("/crate{LOD=LOD2}Mesh")
    points = spec.attributes["points"]
    points.default = Vt.Vec3fArray.FromNumpy(np.asarray(points.default, np.float32) * 1.1)
    assert layer.Save()
    rep = validate_build(bad, only=["crate"], renderer=renderer).assets["crate"]
    failed = {(f.artifact, f.view) for f in rep.failed_findings}
    assert ("lod_error", "LOD2") in failed and ("lod_extent", "LOD2") in failed, failed
    assert all(view == "LOD2" for _, view in failed), failed


def test_a_lod_whose_arrays_do_not_fit_is_a_finding_not_a_detector_error(library, tmp_path, renderer):
    """Face indices written over the variants (as an editing tool writes LOD0's new faces into the
    mesh prim itself): every other LOD composes those indices with its own, fewer points. Each such
    LOD fails lod_unreadable, saying why; no detector raises."""
    import shutil

    from pxr import Usd, UsdGeom, Vt

    from validator.validate import validate_build

    out, _ = library
    bad = tmp_path / "out"
    shutil.copytree(out, bad)
    stage = Usd.Stage.Open(str(bad / "crate" / "crate.usd"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/crate/Mesh"))
    primvars = UsdGeom.PrimvarsAPI(mesh)
    # LOD0's first face deleted, with its corners' faceVarying normals, uvs and tangents (a valid LOD0)
    corner_attrs = [mesh.GetFaceVertexIndicesAttr(), mesh.GetNormalsAttr(), primvars.GetPrimvar("st").GetAttr(),
                    primvars.GetPrimvar("tangents").GetAttr()]
    values = [np.asarray(a.Get())[3:] for a in corner_attrs]
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())[1:]
    with Usd.EditContext(stage, stage.GetRootLayer()):  # outside the variant: stronger than every LOD's own
        for attr, value, array in zip(corner_attrs, values, (Vt.IntArray, Vt.Vec3fArray, Vt.Vec2fArray,
                                                             Vt.Vec4fArray)):
            attr.Set(array.FromNumpy(value))
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts))
    stage.GetRootLayer().Save()
    rep = validate_build(bad, only=["crate"], renderer=renderer).assets["crate"]
    got = {(f.artifact, f.view) for f in rep.failed_findings if f.detector == "lod_chain"}
    assert {("lod_unreadable", v) for v in ("LOD1", "LOD2", "LOD3")} <= got, got
    assert "detector_error" not in {f.artifact for f in rep.findings} and rep.verdict == "fail"


# --------------------------------------------------------------------------- a LOD with its own layout

OWN_LAYOUT_TOML = """
[defaults]
map_resolution = 512
uv_padding = 2
target_triangles = 1500
lods = [1.0, 0.5, 0.2]
maps = ["normal_tangent", "normal_object"]

[assets.armadillo]
meters_per_unit = 0.01

[assets.flat]
meters_per_unit = 0.01
usd_payload = false
"""


@pytest.fixture(scope="module")
def own_layout(tmp_path_factory):
    """The armadillo scan built with a chain whose LOD2 (300 triangles) misses its target over
    LOD0's charts: (out, manifest assets)."""
    root = tmp_path_factory.mktemp("lod-own")
    src = root / "in"
    src.mkdir()
    for name in ("armadillo", "flat"):
        (src / f"{name}.off").symlink_to(ROOT / "assets_in" / "armadillo.off")
    return build_library(src, OWN_LAYOUT_TOML, root / "out", jobs=1)


def test_misses_target_is_the_tolerance():
    from pipeline.simplify.lods import Lod, misses_target

    faces = lambda n: np.zeros((n, 3), np.int64)  # noqa: E731
    assert not misses_target(Lod(1, 0.5, 100, faces(int(C.LOD_OWN_LAYOUT_TOLERANCE * 100))))
    assert misses_target(Lod(1, 0.5, 100, faces(int(C.LOD_OWN_LAYOUT_TOLERANCE * 100) + 1)))


def test_shared_layout_misses_the_target_that_the_own_layout_meets(own_layout):
    """LOD0's render mesh simplified to LOD2's target stops above the tolerance (so LOD2 is built on
    its own); the own-layout LOD2 meets its target within it, with a sound error, while LOD1 shares."""
    from pipeline.simplify.lods import render_vertices, simplify_render_mesh

    out, assets = own_layout
    lods = assets["armadillo"]["lods"]
    assert [lod.get("uv_layout") for lod in lods] == [None, "lod0", "own"]
    assert lods[2]["own_reason"] == "target"
    p, st, n, t, _ = raw_variant(out / "armadillo" / "armadillo.usd", "LOD0")
    positions, faces = np.unique(p.reshape(-1, 3), axis=0, return_inverse=True)
    rv = render_vertices(positions, faces.reshape(-1, 3), n, st, t)
    shared = simplify_render_mesh(rv, rv.faces, lods[2]["target_triangles"])
    assert shared.shape[0] > C.LOD_OWN_LAYOUT_TOLERANCE * lods[2]["target_triangles"]
    own = lods[2]
    assert own["target_triangles"] == round(0.2 * lods[0]["triangles"])
    assert own["triangles"] <= C.LOD_OWN_LAYOUT_TOLERANCE * own["target_triangles"]
    assert abs(own["triangles"] - own["target_triangles"]) <= max(2, 0.05 * own["target_triangles"]), own
    assert lods[1]["hausdorff_max"] <= own["hausdorff_max"] < C.WARN_HAUSDORFF_MAX
    assert own["material"] == "Material_LOD2" and own["uv_charts"] > 0 and 0 < own["uv_utilization"] <= 1


def test_own_layout_lod_has_its_own_files(own_layout):
    out, assets = own_layout
    own = assets["armadillo"]["lods"][2]
    assert own["files"]["textures"] == {"normal_map": "armadillo/armadillo_lod2_normal.png",
                                        "object_normal_map": "armadillo/armadillo_lod2_normal_object.png"}
    for file in (*own["files"]["textures"].values(), own["files"]["gltf"], own["files"]["usd_geometry"]):
        assert (out / file).is_file(), file
    assert "textures" not in assets["armadillo"]["lods"][1]["files"]
    assert not list((out / "armadillo").glob("armadillo_lod1_*"))  # LOD1 shares LOD0's maps


@pytest.mark.parametrize("name", ["armadillo", "flat"])
def test_own_layout_lod_is_bound_to_its_own_material(own_layout, name):
    """With LOD2 selected the Mesh is bound to Materials/Material_LOD2, whose textures resolve to
    LOD2's own files; LOD0 and LOD1 to the one Material; its corners are not LOD0's; every LOD
    passes validate_usd (behind payloads and in one layer)."""
    from pxr import Usd, UsdShade

    from pipeline.export.usd import validate_usd

    out, _ = own_layout
    usd = out / name / f"{name}.usd"
    stage = Usd.Stage.Open(str(usd))
    vset = stage.GetDefaultPrim().GetVariantSets().GetVariantSet("LOD")
    bound = []
    for k in range(3):
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            vset.SetVariantSelection(f"LOD{k}")
        material = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(f"/{name}/Mesh")).ComputeBoundMaterial()[0]
        bound.append(str(material.GetPath()))
        normal = UsdShade.Shader(stage.GetPrimAtPath(material.GetPath().AppendChild("NormalTexture")))
        resolved = normal.GetInput("file").Get().resolvedPath
        assert resolved and resolved.endswith(f"{name}_lod2_normal.png" if k == 2 else f"{name}_normal.png")
    assert bound == [f"/{name}/Materials/Material"] * 2 + [f"/{name}/Materials/Material_LOD2"]
    lod0 = rows(*raw_variant(usd, "LOD0")[:2])
    assert rows(*raw_variant(usd, "LOD1")[:2]) <= lod0
    assert not rows(*raw_variant(usd, "LOD2")[:2]) <= lod0
    assert validate_usd(usd) == []


def test_own_layout_glb_embeds_its_own_maps_and_passes_the_khronos_validator(own_layout, gltf_validator):
    from pipeline.export.gltf import parse_glb, view_bytes

    out, assets = own_layout
    lods = assets["armadillo"]["lods"]
    files = [out / lod["files"]["gltf"] for lod in lods]
    for path, lod, report in zip(files, lods, gltf_validator(files)):
        issues = report["issues"]
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0 and issues["numInfos"] == 0, \
            (path.name, issues["messages"])
        assert report["info"]["totalTriangleCount"] == lod["triangles"] and report["info"]["hasTextures"]
    doc, payload = parse_glb(files[2].read_bytes())
    normal = doc["textures"][doc["materials"][0]["normalTexture"]["index"]]["source"]
    embedded = view_bytes(doc, payload, doc["images"][normal]["bufferView"])
    assert embedded == (out / lods[2]["files"]["textures"]["normal_map"]).read_bytes()


def test_validator_passes_the_own_layout_build_and_catches_a_shared_material(own_layout, tmp_path, renderer):
    """The build passes (lod_chain judges LOD2 against its own material, uvs and .glb maps); the same
    build whose manifest records LOD2 as sharing LOD0's layout fails lod_material and lod_uvs at
    LOD2, and one that records LOD0's normal map as LOD2's fails lod_material and lod_gltf."""
    import shutil

    from validator.validate import validate_build

    out, _ = own_layout
    for name, rep in validate_build(out, renderer=renderer).assets.items():
        assert rep.verdict == "pass", (name, [f.as_dict() for f in rep.failed_findings])
        checked = {(f.artifact, f.view) for f in rep.findings if f.detector == "lod_chain"}
        assert {(a, "LOD2") for a in ("lod_material", "lod_uvs", "lod_error", "lod_gltf")} <= checked, name

    bad = tmp_path / "out"
    shutil.copytree(out, bad)
    manifest = json.loads((bad / "manifest.json").read_text())
    manifest["assets"]["armadillo"]["lods"][2]["uv_layout"] = "lod0"
    (bad / "manifest.json").write_text(json.dumps(manifest))
    rep = validate_build(bad, only=["armadillo"], renderer=renderer).assets["armadillo"]
    failed = {(f.artifact, f.view) for f in rep.failed_findings}
    assert failed == {("lod_material", "LOD2"), ("lod_uvs", "LOD2")}, failed

    manifest["assets"]["armadillo"]["lods"][2]["uv_layout"] = "own"
    manifest["assets"]["armadillo"]["lods"][2]["files"]["textures"]["normal_map"] = "armadillo/armadillo_normal.png"
    (bad / "manifest.json").write_text(json.dumps(manifest))
    rep = validate_build(bad, only=["armadillo"], renderer=renderer).assets["armadillo"]
    failed = {(f.artifact, f.view) for f in rep.failed_findings}
    assert failed == {("lod_material", "LOD2"), ("lod_gltf", "LOD2")}, failed


def test_an_open_coarse_lod_is_made_again_closed():
    """meshoptimizer tests no link condition: a coarse LOD of a closed mesh can come out with an edge of
    four faces. closed_lod then simplifies again (from the previous LOD, then stopped a little earlier),
    and says when nothing closed came out."""
    from pipeline.mesh.topology import is_watertight
    from pipeline.simplify.lods import closed_lod, lod_mesh, render_vertices, simplify_render_mesh

    lo = icosphere(3)
    corners = lo.positions[lo.faces]
    normals = corners / np.linalg.norm(corners, axis=2, keepdims=True)
    uvs = np.zeros((lo.n_triangles, 3, 2))
    tangents = np.broadcast_to(np.array([1.0, 0.0, 0.0, 1.0]), (lo.n_triangles, 3, 4))
    rv = render_vertices(lo.positions, lo.faces, normals, uvs, tangents)
    good = simplify_render_mesh(rv, rv.faces, 200, 0.0)
    assert is_watertight(*(lambda m: (m.positions, m.faces))(lod_mesh(rv, good, lo.positions)))
    # a closed result is returned as it is
    faces, opened = closed_lod(rv, (rv.faces, rv.faces), 200, good, lo.positions, 0.0)
    assert faces is good and not opened
    # an open one (a face removed) is replaced by a closed one
    faces, opened = closed_lod(rv, (rv.faces, good), 100, good[1:], lo.positions, 0.0)
    mesh = lod_mesh(rv, faces, lo.positions)
    assert not opened and is_watertight(mesh.positions, mesh.faces) and abs(faces.shape[0] - 100) <= 14
