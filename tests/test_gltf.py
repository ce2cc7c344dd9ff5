"""pipeline/export/gltf.py and the ``gltf`` stage: real builds checked by the Khronos glTF-Validator
(zero errors, zero warnings) and decoded back against the USD beside them.

The library (built once for this module with the real pipeline):

- ball: a sphere in centimetres (meters_per_unit 0.01), normal maps;
- crate: a rippled box with hard edges (split normals, uv seams), normal maps, a specular colour
  other than glTF's 0.04 (KHR_materials_specular);
- bare: the sphere without maps (no texture in the glTF);
- skipped: ``gltf = false`` (no .glb, no ``gltf`` stage);
- painted: the sphere with vertex colours, baked to base colour and ambient occlusion maps too
  (``baseColorTexture``, ``occlusionTexture``);

and two demo assets of assets_in/ with their own settings (fandisk, brick_wall: the quick ones).
"""
from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from pipeline.export import gltf as G
from pipeline.export.usd import MaterialSpec, read_asset_usd
from tests.conftest import build_library
from tests.shapes import icosphere, write_obj
from tests.test_validate import ROOT, box_mesh

LIBRARY_TOML = """
[defaults]
map_resolution = 64
uv_padding = 2
target_triangles = 300

[assets.ball]
meters_per_unit = 0.01

[assets.crate]
target_triangles = 400
map_resolution = 128
[assets.crate.material]
specular = [0.3, 0.25, 0.2]

[assets.bare]
maps = []
effects = []

[assets.skipped]
gltf = false

[assets.painted]
maps = ["normal_tangent", "base_color", "ao"]
ao_rays = 8
"""

WITH_GLB = ("ball", "crate", "bare", "painted")


def write_coloured_ply(path, mesh) -> None:
    """ASCII PLY with an 8-bit sRGB colour per vertex (a gradient over the height)."""
    p = mesh.positions
    t = (p[:, 1] - p[:, 1].min()) / np.ptp(p[:, 1])
    rgb = np.stack([255 * t, 64 + 128 * (1 - t), 32 + 0 * t], axis=1).round().astype(int)
    lines = ["ply", "format ascii 1.0", f"element vertex {len(p)}", "property float x", "property float y",
             "property float z", "property uchar red", "property uchar green", "property uchar blue",
             f"element face {len(mesh.faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [f"{x:.7g} {y:.7g} {z:.7g} {r} {g} {b}" for (x, y, z), (r, g, b) in zip(p, rgb)]
    lines += [f"3 {a} {b} {c}" for a, b, c in mesh.faces]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("gltf-library")
    src = root / "in"
    src.mkdir()
    for name in ("ball", "bare", "skipped"):
        write_obj(src / f"{name}.obj", icosphere(3))
    write_obj(src / "crate.obj", box_mesh(16))
    write_coloured_ply(src / "painted.ply", icosphere(3))
    return build_library(src, LIBRARY_TOML, root / "out")


def issue_summary(report: dict) -> list[str]:
    return [f"{m['severity']} {m['code']} {m.get('pointer', '')}: {m['message']}" for m in report["issues"]["messages"]]


# --------------------------------------------------------------------------- the Khronos validator


def test_khronos_validator_finds_no_errors_or_warnings(library, gltf_validator):
    """No errors and no warnings. Infos: none for an asset with maps; an asset without maps keeps
    the USD's uvs and tangents (a layout an engine can texture later), which the validator notes as
    unused (UNUSED_MESH_TANGENT, UNUSED_OBJECT on TEXCOORD_0). No hints."""
    out, assets = library
    files = [out / n / f"{n}.glb" for n in WITH_GLB]
    for name, report in zip(WITH_GLB, gltf_validator(files)):
        issues = report["issues"]
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, (name, issue_summary(report))
        infos = sorted((m["code"], m["pointer"]) for m in issues["messages"])
        expected = [("UNUSED_MESH_TANGENT", "/meshes/0/primitives/0/attributes/TANGENT"),
                    ("UNUSED_OBJECT", "/meshes/0/primitives/0/attributes/TEXCOORD_0")] if name == "bare" else []
        assert infos == expected and issues["numHints"] == 0, (name, issue_summary(report))
        info = report["info"]
        assert info["totalTriangleCount"] == assets[name]["triangles"]["output"]
        assert info["totalVertexCount"] == assets[name]["gltf"]["vertices"]
        assert info["hasDefaultScene"] and info["drawCallCount"] == 1 and info["maxUVs"] == 1
        assert info["hasTextures"] == (name != "bare")
        assert info["generator"].startswith("lopoly ")
    doc, _ = G.parse_glb((out / "painted" / "painted.glb").read_bytes())
    material = doc["materials"][0]
    assert {"normalTexture", "occlusionTexture"} <= set(material) and "baseColorTexture" in material["pbrMetallicRoughness"]
    assert material["pbrMetallicRoughness"]["baseColorFactor"] == [1.0, 1.0, 1.0, 1.0]  # the texture is the colour


def test_khronos_validator_reports_a_broken_file(library, gltf_validator, tmp_path):
    """The harness can fail: a POSITION max that does not match the data is an error."""
    out, _ = library
    doc, payload = G.parse_glb((out / "ball" / "ball.glb").read_bytes())
    pos = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    pos["max"] = [x * 2 + 1 for x in pos["max"]]
    bad = tmp_path / "bad.glb"
    bad.write_bytes(G.glb_bytes(doc, payload))
    (report,) = gltf_validator([bad])
    assert report["issues"]["numErrors"] >= 1
    assert any(m["code"] == "ACCESSOR_MAX_MISMATCH" for m in report["issues"]["messages"])


def test_large_meshes_use_32_bit_indices_and_validate(gltf_validator, tmp_path):
    """Over 65535 vertices the indices are UNSIGNED_INT; at most 65535 (65535 is the restart
    value, never an index) UNSIGNED_SHORT; both validate clean."""
    for n_vertices, component in ((G.SHORT_INDEX_LIMIT, G.UNSIGNED_SHORT), (G.SHORT_INDEX_LIMIT + 1, G.UNSIGNED_INT)):
        attributes, indices = strip_attributes(n_vertices)
        doc, payload = G.gltf_document("strip", attributes, indices, G.GltfMaterial())
        acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["indices"]]
        assert acc["componentType"] == component and acc["count"] == indices.size
        path = tmp_path / f"strip{n_vertices}.glb"
        path.write_bytes(G.glb_bytes(doc, payload))
        (report,) = gltf_validator([path])
        assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0, issue_summary(report)
        back = G.read_asset_glb(path)
        assert back["indices"].max() == n_vertices - 1 and np.array_equal(back["indices"], indices)


def strip_attributes(n_vertices: int) -> tuple[dict, np.ndarray]:
    """A zig-zag triangle strip in the XZ plane with ``n_vertices`` distinct vertices, facing +Y."""
    i = np.arange(n_vertices)
    pos = np.stack([i // 2, np.zeros(n_vertices), i % 2], 1).astype(np.float32)
    nrm = np.tile(np.float32([0, 1, 0]), (n_vertices, 1))
    tan = np.tile(np.float32([1, 0, 0, 1]), (n_vertices, 1))
    uv = np.stack([i // 2 / n_vertices, i % 2], 1).astype(np.float32)
    k = np.arange(n_vertices - 2)
    tri = np.where((k % 2 == 0)[:, None], np.stack([k, k + 1, k + 2], 1), np.stack([k + 1, k, k + 2], 1))
    return {"POSITION": pos, "NORMAL": nrm, "TANGENT": tan, "TEXCOORD_0": uv}, tri.astype(np.uint32)


def test_occlusion_and_base_colour_slots_validate(library, gltf_validator, tmp_path):
    """The hook for maps not baked today: the writer embeds occlusion and base colour images in
    their slots, the reader finds them, and the validator accepts the file."""
    from pipeline.export.images import write_image

    out, _ = library
    usd = read_asset_usd(out / "ball" / "ball.usd")
    write_image(tmp_path / "ao.png", np.full((16, 16, 3), 0.8), bits=8)
    write_image(tmp_path / "albedo.png", np.full((16, 16, 3), 0.5), bits=8, colorspace="srgb")
    images = {"occlusionTexture": (tmp_path / "ao.png").read_bytes(),
              "baseColorTexture": (tmp_path / "albedo.png").read_bytes()}
    attributes, indices = G.vertex_arrays(usd["points"], usd["face_indices"], usd["corner_normals"],
                                          usd["corner_uvs"], usd["corner_tangents"])
    doc, payload = G.gltf_document("ball", attributes, indices, G.GltfMaterial(textures=images))
    path = tmp_path / "slots.glb"
    path.write_bytes(G.glb_bytes(doc, payload))
    (report,) = gltf_validator([path])
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0, issue_summary(report)
    assert G.read_asset_glb(path)["textures"] == images


# --------------------------------------------------------------------------- decoded back against the USD


def assert_glb_matches_usd(folder, name) -> tuple[dict, dict]:
    """Every corner of folder/name.glb (after units and the v flip) is the USD's beside it, to
    float32 rounding; vertices are welded; the normal map is the USD's PNG, byte for byte.
    Returns (read_asset_usd, read_asset_glb)."""
    usd = read_asset_usd(folder / f"{name}.usd")
    glb = G.read_asset_glb(folder / f"{name}.glb")
    mpu = usd["meters_per_unit"]
    idx, faces = glb["indices"], usd["face_indices"]
    assert idx.shape == faces.shape

    usd_pos = (usd["points"].astype(np.float64)[faces] + usd["translate"]) * mpu
    glb_pos = glb["positions"].astype(np.float64)[idx] + glb["translation"]
    diag = float(np.linalg.norm(np.ptp(usd_pos.reshape(-1, 3), axis=0)))
    np.testing.assert_allclose(glb_pos, usd_pos, rtol=0, atol=4e-7 * diag)
    np.testing.assert_allclose(glb["normals"][idx], usd["corner_normals"], rtol=0, atol=1e-7)
    np.testing.assert_allclose(glb["tangents"][idx], usd["corner_tangents"], rtol=0, atol=1e-7)
    np.testing.assert_allclose(1.0 - glb["uvs"][idx][..., 1], usd["corner_uvs"][..., 1], rtol=0, atol=1e-7)
    np.testing.assert_allclose(glb["uvs"][idx][..., 0], usd["corner_uvs"][..., 0], rtol=0, atol=0)

    w = glb["tangents"][:, 3]
    assert np.isin(w, (-1.0, 1.0)).all()
    np.testing.assert_allclose(np.linalg.norm(glb["tangents"][:, :3], axis=1), 1.0, atol=1e-6)
    # welded: no two vertices equal in all attributes, and fewer vertices than corners
    rows = np.concatenate([glb[k].view(np.uint32) for k in ("positions", "normals", "tangents", "uvs")], axis=1)
    assert np.unique(rows, axis=0).shape[0] == rows.shape[0] < idx.size
    assert glb["name"] == name and glb["source_name"] == name

    # what a glTF reader sees: bitangent = cross(N, T.xyz) * w points to the image's up (+Y of
    # the normal map), i.e. against d(position)/d(v_gltf); T.xyz along d(position)/du
    p, uv = glb["positions"].astype(np.float64)[idx], glb["uvs"].astype(np.float64)[idx]
    e1, e2, d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    ok = np.abs(det) > 1e-12
    dp_du = (e1 * d2[:, 1:] - e2 * d1[:, 1:])[ok] / det[ok, None]
    dp_dv = (e2 * d1[:, :1] - e1 * d2[:, :1])[ok] / det[ok, None]
    t = glb["tangents"].astype(np.float64)[idx][ok].mean(axis=1)
    n = glb["normals"].astype(np.float64)[idx][ok].mean(axis=1)
    bitangent = np.cross(n, t[:, :3]) * np.sign(t[:, 3:])
    assert ok.mean() > 0.99
    assert (np.einsum("ij,ij->i", t[:, :3], dp_du) > 0).mean() > 0.99
    assert (np.einsum("ij,ij->i", bitangent, dp_dv) < 0).mean() > 0.99

    slots = {"normal": "normalTexture", "occlusion": "occlusionTexture", "base_color": "baseColorTexture"}
    assert glb["textures"] == {slot: (folder / usd["textures"][kind]["file"]).read_bytes()
                               for kind, slot in slots.items() if kind in usd["textures"]}
    return usd, glb


@pytest.mark.parametrize("name", WITH_GLB)
def test_glb_decodes_to_the_usd(library, name):
    out, assets = library
    usd, glb = assert_glb_matches_usd(out / name, name)
    assert usd["meters_per_unit"] == (0.01 if name == "ball" else 1.0)
    assert (usd["textures"] == {}) == (name == "bare")
    crate = name == "crate"
    assert ("KHR_materials_specular" in glb["extensions_used"]) == crate
    if crate:
        spec = glb["material"]["extensions"]["KHR_materials_specular"]["specularColorFactor"]
        np.testing.assert_allclose(np.multiply(spec, G.DIELECTRIC_F0), (0.3, 0.25, 0.2), rtol=1e-12)


DEMO = ("fandisk", "brick_wall")  # the quick ones: CAD creases; a hand-made carrier with a height map


def test_demo_assets(tmp_path, gltf_validator):
    """Two demo assets (assets_in/, their own settings) build a .glb the validator finds clean
    (no errors, warnings, infos or hints) and that decodes to their USD."""
    from pipeline.config import discover_jobs, load_config
    from pipeline.run.batch import BatchOptions, run_batch

    src = ROOT / "assets_in"
    jobs = discover_jobs(src, load_config(src / "assets.toml"), only=list(DEMO))
    manifest = run_batch(jobs, tmp_path, BatchOptions(jobs=2))
    assert {n: e["status"] for n, e in manifest["assets"].items()} == dict.fromkeys(DEMO, "ok")
    reports = gltf_validator([tmp_path / n / f"{n}.glb" for n in DEMO])
    for name, report in zip(DEMO, reports):
        assert report["issues"]["messages"] == [], (name, issue_summary(report))
        assert report["info"]["totalTriangleCount"] == manifest["assets"][name]["triangles"]["output"]
        assert_glb_matches_usd(tmp_path / name, name)


def test_glb_container_layout(library):
    """GLB header and chunks, 4-byte aligned views, POSITION bounds equal to the data, the scene."""
    out, assets = library
    data = (out / "crate" / "crate.glb").read_bytes()
    magic, version, length = struct.unpack_from("<III", data)
    assert (magic, version, length) == (G.GLB_MAGIC, 2, len(data)) and length % 4 == 0
    json_len, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == G.CHUNK_JSON and json_len % 4 == 0
    doc, payload = G.parse_glb(data)
    assert doc["buffers"] == [{"byteLength": len(payload)}]
    assert all(v["byteOffset"] % 4 == 0 for v in doc["bufferViews"])
    prim = doc["meshes"][0]["primitives"][0]
    pos = G.accessor_array(doc, payload, prim["attributes"]["POSITION"])
    acc = doc["accessors"][prim["attributes"]["POSITION"]]
    assert acc["min"] == pos.min(axis=0).tolist() and acc["max"] == pos.max(axis=0).tolist()
    assert doc["scene"] == 0 and doc["scenes"][0]["nodes"] == [0]
    assert doc["nodes"][0]["name"] == "crate" and doc["nodes"][0]["children"] == [1]
    assert doc["nodes"][1]["mesh"] == 0
    assert doc["images"][0]["mimeType"] == "image/png" and "target" not in doc["bufferViews"][doc["images"][0]["bufferView"]]
    assert doc["materials"][0]["normalTexture"] == {"index": 0}
    assert assets["crate"]["gltf"] == {"file": "crate/crate.glb", "vertices": pos.shape[0],
                                       "triangles": assets["crate"]["triangles"]["output"], "bytes": len(data)}
    assert isinstance(assets["crate"]["timings"]["gltf"], float)


def test_gltf_false_writes_no_glb(library):
    out, assets = library
    entry = assets["skipped"]
    assert entry["settings"]["gltf"] is False and assets["ball"]["settings"]["gltf"] is True
    assert not (out / "skipped" / "skipped.glb").exists() and (out / "skipped" / "skipped.usd").is_file()
    assert "gltf" not in entry["timings"] and "gltf" not in entry


def test_writer_refuses_bad_input(tmp_path):
    from pipeline.errors import ExportError

    p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 1]])
    f = np.array([[0, 2, 1]])
    n = np.tile([0.0, 1, 0], (1, 3, 1))
    uv = np.array([[[0.0, 0], [0, 1], [1, 0]]])
    t = np.tile([1.0, 0, 0, 1], (1, 3, 1))
    path = tmp_path / "tri.glb"
    G.write_asset_glb(path, "tri", p, f, n, uv, t, MaterialSpec())
    assert G.read_asset_glb(path)["indices"].tolist() == [[0, 1, 2]]
    with pytest.raises(ExportError, match="meters_per_unit"):
        G.write_asset_glb(path, "tri", p, f, n, uv, t, MaterialSpec(), meters_per_unit=0.0)
    with pytest.raises(ExportError, match="bitangent sign"):
        G.write_asset_glb(path, "tri", p, f, n, uv, t * np.array([1, 1, 1, 0.5]), MaterialSpec())
    with pytest.raises(ExportError, match="non-finite"):
        G.write_asset_glb(path, "tri", p * np.nan, f, n, uv, t, MaterialSpec())
    (tmp_path / "n.png").write_bytes(b"not an image")
    with pytest.raises(ExportError, match="neither PNG nor JPEG"):
        G.write_asset_glb(path, "tri", p, f, n, uv, t, MaterialSpec(normal_map="n.png"))
    assert sorted(q.name for q in tmp_path.iterdir()) == ["n.png", "tri.glb"]  # no temp file left
    with pytest.raises(ValueError, match="GLB"):
        G.parse_glb(b"glTF")
    json.dumps(G.read_asset_glb(path)["doc"])  # the document is plain JSON


def test_a_deleted_glb_is_rebuilt(tmp_path):
    """The incremental build skips an asset whose key and files are unchanged, and rebuilds it
    when its .glb is gone."""
    from pipeline.config import discover_jobs, load_config
    from pipeline.run.batch import BatchOptions, run_batch

    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "pebble.obj", icosphere(2))
    (src / "assets.toml").write_text("[defaults]\ntarget_triangles = 60\nmaps = []\neffects = []\n")

    def build():
        events = []
        jobs = discover_jobs(src, load_config(src / "assets.toml"))
        run_batch(jobs, tmp_path / "out", BatchOptions(jobs=1), on_event=lambda kind, *a: events.append(kind))
        return events

    assert "skipped" not in build()
    glb = tmp_path / "out" / "pebble" / "pebble.glb"
    assert glb.is_file() and "skipped" in build()
    glb.unlink()
    assert "skipped" not in build() and glb.is_file()
