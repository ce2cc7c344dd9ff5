"""Loading with appearance (pipeline/mesh/appearance.py, load.load_mesh(appearance=True)): vertex
colours of binary and ASCII PLY, OBJ ``v x y z r g b`` and glTF COLOR_0, UVs and base-colour
textures of OBJ+MTL and multi-part glTF with their sampler wrap modes, carried through the
hygiene's welding, face dropping and reordering corner by corner."""
from __future__ import annotations

import json

import numpy as np
import PIL.Image
import pytest
import trimesh
from trimesh.visual import TextureVisuals
from trimesh.visual.material import PBRMaterial, SimpleMaterial

from pipeline.mesh.appearance import (SRGB_TO_LINEAR, WRAP_CLAMP, WRAP_MIRROR, WRAP_REPEAT, linear_to_srgb,
                                      srgb_to_linear)
from pipeline.mesh.hygiene import clean_mesh
from pipeline.mesh.load import load_mesh, read_mesh_appearance, read_mesh_file
from pipeline.mesh.readers import read_fast_colored


def colored_soup(seed: int = 0):
    """A box as a triangle soup (every face its own 3 vertices), each face one random 8-bit colour:
    welding merges coincident vertices of different colours."""
    box = trimesh.creation.box()
    v = box.vertices[box.faces].reshape(-1, 3)
    f = np.arange(v.shape[0]).reshape(-1, 3)
    rgb = np.random.default_rng(seed).integers(0, 256, (f.shape[0], 3)).astype(np.uint8)
    colors = np.repeat(rgb, 3, axis=0)
    m = trimesh.Trimesh(v, f, process=False)
    m.visual.vertex_colors = np.concatenate([colors, np.full((colors.shape[0], 1), 255, np.uint8)], 1)
    return m, rgb


def corner_rgb(mesh) -> np.ndarray:
    """(m, 3, 3) linear RGB of each corner of a loaded mesh."""
    a = mesh.appearance
    return a.colors[a.corners][..., :3]


def test_srgb_round_trip_and_table():
    x = np.linspace(0, 1, 101)
    assert np.allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-12)
    assert SRGB_TO_LINEAR[0] == 0.0 and SRGB_TO_LINEAR[255] == pytest.approx(1.0)
    assert SRGB_TO_LINEAR[128] == pytest.approx(0.2158605, abs=1e-6)  # the sRGB curve, not a gamma 2.2


@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_ply_vertex_colours_survive_welding(tmp_path, encoding):
    m, rgb = colored_soup()
    path = tmp_path / f"soup_{encoding}.ply"
    m.export(path, encoding=encoding)
    if encoding == "binary":
        assert read_fast_colored(path)[2] is not None  # the fast reader reads the colour properties
    mesh, report = load_mesh(path, appearance=True)
    assert report.welded_vertices > 0 and mesh.n_vertices == 8  # the soup's corners were welded
    # every corner keeps its own face's colour although its position is shared with other colours
    want = srgb_to_linear(rgb / 255.0)
    got = corner_rgb(mesh)
    source_face = np.array([np.flatnonzero((m.vertices[m.faces].reshape(-1, 9) == mesh.positions[f].reshape(-1)).all(1))[0]
                            for f in mesh.faces])
    assert np.allclose(got, want[source_face][:, None, :], atol=1e-6)
    # the geometry is what the plain loader gives
    plain, _ = load_mesh(path)
    assert plain.appearance is None
    assert np.array_equal(plain.positions, mesh.positions) and np.array_equal(plain.faces, mesh.faces)


def test_float_ply_colours_and_alpha(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    col = np.array([[1.0, 0.0, 0.5, 0.25], [0.0, 1.0, 0.5, 1.0], [0.2, 0.2, 0.2, 0.5]], np.float32)
    rec = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "<f4"), ("green", "<f4"),
                             ("blue", "<f4"), ("alpha", "<f4")])
    for i, c in enumerate("xyz"):
        rec[c] = v[:, i]
    for i, c in enumerate(("red", "green", "blue", "alpha")):
        rec[c] = col[:, i]
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\n" + "".join(
        f"property float {n}\n" for n in rec.dtype.names) + "element face 1\nproperty list uchar int vertex_indices\nend_header\n")
    face = np.array([3], np.uint8).tobytes() + np.array([0, 1, 2], "<i4").tobytes()
    path = tmp_path / "float.ply"
    path.write_bytes(head.encode() + rec.tobytes() + face)
    mesh, _ = load_mesh(path, appearance=True)
    a = mesh.appearance
    assert np.allclose(a.colors[:, :3], srgb_to_linear(col[:, :3]), atol=1e-6)
    assert np.allclose(a.colors[:, 3], col[:, 3])  # alpha is not decoded


def test_obj_vertex_colours(tmp_path):
    m, rgb = colored_soup(1)
    path = tmp_path / "soup.obj"
    m.export(path)
    assert " 0." in path.read_text().splitlines()[1] or len(path.read_text().splitlines()[1].split()) == 7
    mesh, _ = load_mesh(path, appearance=True)
    assert mesh.appearance is not None and mesh.appearance.colors is not None
    assert mesh.appearance.uvs is None
    # OBJ colours are written as floats of 8-bit values: decoded within rounding
    per_face = corner_rgb(mesh).mean(axis=1)
    assert np.isin(np.round(linear_to_srgb(per_face) * 255).astype(int).view([("", int)] * 3).ravel(),
                   rgb.astype(int).view([("", int)] * 3).ravel()).all()


def test_gltf_colour_is_linear(tmp_path):
    m, rgb = colored_soup(2)
    path = tmp_path / "soup.glb"
    m.export(path)
    mesh, _ = load_mesh(path, appearance=True)
    per_face = corner_rgb(mesh)
    got = set(map(tuple, np.round(per_face.reshape(-1, 3) * 255).astype(int)))
    assert got <= set(map(tuple, rgb.astype(int)))  # COLOR_0 taken as linear: not sRGB-decoded
    assert len(got) > 1


def _textured_box(offset, texels: np.ndarray, name: str, simple: bool = False):
    box = trimesh.creation.box()
    box.apply_translation(offset)
    uv = np.random.default_rng(len(name)).random((len(box.vertices), 2))
    img = PIL.Image.fromarray(texels)
    material = SimpleMaterial(image=img, name=name) if simple else PBRMaterial(baseColorTexture=img, name=name)
    box.visual = TextureVisuals(uv=uv, material=material)
    return box


def test_obj_mtl_texture(tmp_path):
    texels = np.random.default_rng(3).integers(0, 256, (5, 7, 3)).astype(np.uint8)
    box = _textured_box((0, 0, 0), texels, "wood", simple=True)
    box.export(tmp_path / "box.obj")
    assert "map_Kd" in next(tmp_path.glob("*.mtl")).read_text()
    mesh, _ = load_mesh(tmp_path / "box.obj", appearance=True)
    a = mesh.appearance
    assert a.textured and len(a.textures) == 1
    t = a.textures[0]
    assert t.texels.shape == (5, 7, 4) and np.array_equal(t.texels[..., :3], texels)
    assert (t.wrap_s, t.wrap_t) == (WRAP_REPEAT, WRAP_REPEAT)
    # each corner's UV is its vertex's UV of the file (positions matched back to the box)
    uv_of = {tuple(np.round(p, 6)): uv for p, uv in zip(box.vertices, box.visual.uv)}
    for f, corners in zip(mesh.faces[:5], a.corners[:5]):
        for vi, ci in zip(f, corners):
            assert np.allclose(a.uvs[ci], uv_of[tuple(np.round(mesh.positions[vi], 6))], atol=1e-6)


def _with_samplers(doc: dict, wraps) -> dict:
    doc["samplers"] = [{"wrapS": s, "wrapT": t} for s, t in wraps]
    for i, tex in enumerate(doc["textures"]):
        tex["sampler"] = i
    return doc


def _gltf_with_samplers(tmp_path, scene, wraps, binary: bool = False):
    """Export ``scene`` as .gltf (or .glb) and give material i the sampler wraps[i] ((wrapS, wrapT) codes)."""
    import struct

    if binary:  # rewrite the JSON chunk of trimesh's .glb (padded to 4 bytes with spaces), then the lengths
        raw = trimesh.exchange.gltf.export_glb(scene)
        length = struct.unpack_from("<I", raw, 12)[0]
        text = json.dumps(_with_samplers(json.loads(raw[20:20 + length]), wraps)).encode()
        text += b" " * (-len(text) % 4)
        rest = raw[20 + length:]
        body = struct.pack("<II", len(text), 0x4E4F534A) + text + rest
        (tmp_path / "model.glb").write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
        return tmp_path / "model.glb"
    files = trimesh.exchange.gltf.export_gltf(scene)
    files["model.gltf"] = json.dumps(_with_samplers(json.loads(files["model.gltf"]), wraps)).encode()
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    return tmp_path / "model.gltf"


@pytest.mark.parametrize("binary", [False, True], ids=["gltf", "glb"])
def test_gltf_parts_keep_their_textures_and_samplers(tmp_path, binary):
    red = np.zeros((4, 4, 3), np.uint8)
    red[..., 0] = 255
    green = np.zeros((2, 8, 3), np.uint8)
    green[..., 1] = 200
    scene = trimesh.Scene([_textured_box((0, 0, 0), red, "red"), _textured_box((3, 0, 0), green, "green")])
    path = _gltf_with_samplers(tmp_path, scene, [(33071, 33648), (10497, 33071)], binary)
    positions, faces, a = read_mesh_appearance(path)
    assert np.array_equal(positions, read_mesh_file(path)[0]) and np.array_equal(faces, read_mesh_file(path)[1])
    assert len(a.textures) == 2
    by_size = {t.texels.shape[:2]: t for t in a.textures}
    assert (by_size[(4, 4)].wrap_s, by_size[(4, 4)].wrap_t) == (WRAP_CLAMP, WRAP_MIRROR)
    assert (by_size[(2, 8)].wrap_s, by_size[(2, 8)].wrap_t) == (WRAP_REPEAT, WRAP_CLAMP)
    # the faces of the part at x = 3 read the green texture, the others the red one
    mesh, _ = load_mesh(path, appearance=True)
    a = mesh.appearance
    right = mesh.positions[mesh.faces].mean(axis=1)[:, 0] > 1.5
    tex_of_face = a.material[a.corners[:, 0]]
    shapes = np.array([a.textures[i].texels.shape[0] for i in tex_of_face])
    assert (shapes[right] == 2).all() and (shapes[~right] == 4).all()
    assert a.describe()["textures"][0]["wrap"] in (["clamp", "mirror"], ["repeat", "clamp"])


def test_hygiene_carries_appearance_through_dropped_faces():
    """A degenerate and a duplicated face are dropped: the corners follow the faces kept."""
    from pipeline.mesh.appearance import Appearance

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 2, 0], [0, 0, 1]], float)
    faces = np.array([[0, 1, 2], [0, 0, 1], [1, 3, 2], [2, 1, 0], [1, 3, 2], [0, 1, 5]])
    colors = np.eye(6, 4, dtype=np.float32)
    look = Appearance(faces.copy(), colors)
    mesh, report = clean_mesh(v, faces, appearance=look)
    assert report.dropped_degenerate_faces == 1 and report.dropped_duplicate_faces >= 1
    assert report.dropped_degenerate_faces == 1 and report.dropped_duplicate_faces == 2
    # the first occurrences stay, in order: input faces 0, 2 and 5, their corners as they were
    assert np.array_equal(mesh.appearance.corners, faces[[0, 2, 5]])
    # every kept face's corners name the input vertices at its own positions
    assert np.allclose(v[mesh.appearance.corners], mesh.positions[mesh.faces])


def test_gltf_instances_share_one_texture(tmp_path):
    """One textured mesh placed by two nodes: both copies (transformed) read one texture."""
    box = _textured_box((0, 0, 0), np.zeros((4, 4, 3), np.uint8), "shared")
    scene = trimesh.Scene()
    scene.add_geometry(box, geom_name="g", node_name="a")
    scene.add_geometry(box, geom_name="g", node_name="b", transform=trimesh.transformations.translation_matrix([3, 0, 0]))
    scene.export(tmp_path / "inst.glb")
    positions, faces, a = read_mesh_appearance(tmp_path / "inst.glb")
    assert faces.shape[0] == 2 * len(box.faces) and positions[:, 0].max() == pytest.approx(3.5)
    assert len(a.textures) == 1 and (a.material == 0).all()
    assert np.array_equal(a.uvs[:len(box.vertices)], a.uvs[len(box.vertices):])


# ------------------------------------------------------------ real files: pymeshlab's sample meshes
def _pymeshlab_sample(name: str):
    import pymeshlab  # a project dependency: its test meshes are installed with it

    from pathlib import Path

    path = Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / name
    assert path.is_file(), path
    return path


def test_real_colored_ply_reads_its_colours_in_the_fast_reader():
    from pipeline.mesh.appearance import rgba_float

    path = _pymeshlab_sample("colored_airplane.ply")  # binary PLY: double xyz, uchar RGBA, a quality scalar
    assert read_fast_colored(path)[2] is not None
    mesh, _ = load_mesh(path, appearance=True)
    ref = trimesh.load(str(path), process=False)
    assert np.array_equal(mesh.appearance.colors, rgba_float(ref.visual.vertex_colors, srgb=True))
    assert np.allclose(np.asarray(ref.vertices)[mesh.appearance.corners], mesh.positions[mesh.faces])


def test_real_textured_obj_transfers_its_mean_colour(tmp_path, capsys):
    from pipeline.export.images import read_image
    from lopoly.cli import main

    path = _pymeshlab_sample("bunny10k_textured.obj")  # OBJ + MTL map_Kd TextureDouble_A.png (512^2 RGB)
    mesh, _ = load_mesh(path, appearance=True)
    a = mesh.appearance
    assert a.textured and len(a.textures) == 1
    png = np.asarray(PIL.Image.open(path.parent / "TextureDouble_A.png").convert("RGB"))
    assert np.array_equal(a.textures[0].texels[..., :3], png)
    # the area-weighted mean linear colour of the hi-poly, sampled at its faces' UV centroids
    uv = a.uvs[a.corners].mean(axis=1)
    rows = np.clip(((1 - uv[:, 1]) * png.shape[0]).astype(int), 0, png.shape[0] - 1)
    cols = np.clip((uv[:, 0] * png.shape[1]).astype(int), 0, png.shape[1] - 1)
    tri = mesh.positions[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    want = (srgb_to_linear(png[rows, cols] / 255.0) * area[:, None]).sum(0) / area.sum()

    src = tmp_path / "in"
    src.mkdir()
    for name in ("bunny10k_textured.obj", "bunny10k_textured.mtl", "TextureDouble_A.png"):
        (src / name).write_bytes((path.parent / name).read_bytes())
    (src / "assets.toml").write_text('[defaults]\ntarget_triangles = 800\nmap_resolution = 128\n'
                                     'maps = ["normal_tangent", "base_color"]\n')
    assert main(["build", str(src), "-o", str(tmp_path / "out"), "--jobs", "1", "--quiet"]) == 0
    capsys.readouterr()
    img = read_image(tmp_path / "out" / "bunny10k_textured" / "bunny10k_textured_base_color.png")[..., :3]
    # the lo-poly's texels cover its surface about evenly: their mean is the surface's mean colour
    from pipeline.export.usd import read_asset_usd
    from pipeline.bake.texels import rasterize_uv

    usd = read_asset_usd(tmp_path / "out" / "bunny10k_textured" / "bunny10k_textured.usd")
    s = rasterize_uv(np.asarray(usd["corner_uvs"]), 128, 1, conservative=False)
    got = srgb_to_linear(img[s.pixel[:, 0], s.pixel[:, 1]]).mean(axis=0)
    assert np.abs(got - want).max() < 0.03, (got, want)


def test_colour_scales():
    from pipeline.mesh.appearance import rgba_float

    assert np.allclose(rgba_float(np.array([[65535, 0, 32768]], np.uint16), srgb=False)[0, :3], [1, 0, 32768 / 65535])
    assert np.allclose(rgba_float(np.array([[255, 0, 51, 128]], np.uint8), srgb=False)[0], [1, 0, 0.2, 128 / 255])
    assert np.allclose(rgba_float(np.array([[255, 0, 51]], np.int64), srgb=False)[0], [1, 0, 0.2, 1])
    assert np.allclose(rgba_float(np.array([[1.5, -1, 0.5]]), srgb=True)[0, :3], [1, 0, srgb_to_linear(0.5)])


def _soup_normals(box) -> np.ndarray:
    """(m, 3, 3): each corner of a triangle soup of ``box`` given its face's normal, except the +x side's
    corners, which are given the direction from the centre (a rounded side the file asks for)."""
    tri = box.vertices[box.faces]
    n = np.repeat(np.asarray(box.face_normals)[:, None, :], 3, axis=1)
    side = box.face_normals[:, 0] > 0.5
    n[side] = tri[side] / np.linalg.norm(tri[side], axis=2, keepdims=True)
    return n


@pytest.mark.parametrize("fmt", ["ply", "obj", "glb"])
def test_file_normals_are_read_turned_up_and_carried_through_the_welding(tmp_path, fmt):
    """The normals a file gives its vertices (binary PLY nx ny nz, OBJ vn, glTF NORMAL) come back per corner,
    rotated with the positions from Z up to Y up, after the hygiene welded the soup's coincident vertices."""
    box = trimesh.creation.box()
    v, f = box.vertices[box.faces].reshape(-1, 3), np.arange(36).reshape(-1, 3)
    given = _soup_normals(box).reshape(-1, 3)
    path = tmp_path / f"soup.{fmt}"
    if fmt == "ply":
        rec = np.zeros(36, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")])
        for i, c in enumerate(("x", "y", "z", "nx", "ny", "nz")):
            rec[c] = np.concatenate([v, given], axis=1)[:, i]
        faces = np.zeros(12, dtype=[("n", "u1"), ("i", "<i4", (3,))])
        faces["n"], faces["i"] = 3, f
        head = ("ply\nformat binary_little_endian 1.0\nelement vertex 36\nproperty float x\nproperty float y\n"
                "property float z\nproperty float nx\nproperty float ny\nproperty float nz\nelement face 12\n"
                "property list uchar int vertex_indices\nend_header\n")
        path.write_bytes(head.encode() + rec.tobytes() + faces.tobytes())
        assert read_fast_colored(path, normals=True)[3] is not None  # the fast reader reads them
    elif fmt == "obj":
        lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v] + [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in given]
        lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in f]
        path.write_text("\n".join(lines) + "\n")
    else:
        trimesh.Trimesh(v, f, vertex_normals=given, process=False).export(path)
    mesh, report = load_mesh(path, up_axis="Z", appearance=True, normals=True)
    assert mesh.n_vertices == 8 and mesh.n_triangles == 12  # welded
    corner = mesh.appearance.normals[mesh.appearance.corners]
    positions = mesh.positions[mesh.faces]
    # Z up -> Y up is (x, y, z) -> (x, z, -y), for the normals as for the positions
    turned = np.stack([given[:, 0], given[:, 2], -given[:, 1]], axis=1)
    want = {tuple(np.round(np.r_[np.array([p[0], p[2], -p[1]]), n], 5)) for p, n in zip(v, turned)}
    got = {tuple(np.round(np.r_[p, n], 5)) for p, n in zip(positions.reshape(-1, 3), corner.reshape(-1, 3))}
    assert got == want
    plain = load_mesh(path, up_axis="Z", appearance=True)[0].appearance
    assert plain is None or plain.normals is None  # read only when asked for

