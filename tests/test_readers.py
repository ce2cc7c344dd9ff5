"""The fast binary PLY / STL readers (pipeline/mesh/readers.py) give exactly trimesh's arrays, and
refuse truncated files and lying headers with one line, before allocating what they declare."""
from __future__ import annotations

import resource
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from pipeline.errors import InputError
from pipeline.mesh.load import read_mesh_file
from pipeline.mesh.readers import read_ascii_off, read_binary_ply, read_binary_stl, read_fast, read_plain_obj
from tests.shapes import icosphere

ROOT = Path(__file__).resolve().parents[1]
REAL_PLY = sorted((ROOT / "assets_in").glob("*.ply"))
REAL_OFF = sorted((ROOT / "assets_in").glob("*.off"))


def _trimesh(path):
    m = trimesh.load(str(path), force="mesh", process=False, skip_materials=True)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def _same_as_trimesh(path):
    fast = read_fast(Path(path))
    assert fast is not None, "the fast reader declined"
    v, f = fast
    tv, tf = _trimesh(path)
    assert v.dtype == np.float64 and f.dtype == np.int64
    assert np.array_equal(v, tv) and np.array_equal(f, tf)
    return v, f


def _file_vertices_of(path, want=None):
    """read_obj_geometry's arrays, asserted to be trimesh's (skip_materials) mesh over the file's own
    vertices: every corner at trimesh's corner position, faces in trimesh's order, each vertex used
    and its row a distinct ``v`` line of the file (none of trimesh's split copies)."""
    from pipeline.mesh.readers import read_obj_geometry

    got = read_obj_geometry(Path(path))
    assert got is not None, "the fast reader declined"
    v, f = got
    tv, tf = _trimesh(path) if want is None else want
    assert v.dtype == np.float64 and f.dtype == np.int64 and f.shape == tf.shape
    assert np.array_equal(v[f], tv[tf], equal_nan=True)  # the same corner positions, face for face
    assert np.bincount(f.ravel(), minlength=v.shape[0]).min() > 0
    lines = [line.split()[1:4] for line in Path(path).read_text().splitlines() if line.startswith("v ")]
    file_v = np.array(lines, dtype=np.float64).reshape(-1, 3)
    row = 0  # the vertices are the file's used v lines, in file order: a subsequence of them
    for line in file_v:
        if row < v.shape[0] and np.array_equal(line, v[row]):
            row += 1
    assert row == v.shape[0]
    return v, f


def write_ply(path, vertices, polygons, order="<", vprops=(("x", "f4"), ("y", "f4"), ("z", "f4")),
              extra_v=(), count="u1", index="i4", face_before=(), face_after=(), declared=None):
    """Binary PLY with any layout: extra vertex properties, face scalars around the index list."""
    ply = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint", "f4": "float", "f8": "double"}
    nv, nf = declared or (len(vertices), len(polygons))
    fmt = {"<": "binary_little_endian", ">": "binary_big_endian"}[order]
    head = [f"ply\nformat {fmt} 1.0\ncomment made by test_readers\nelement vertex {nv}\n"]
    vdt = list(vprops) + list(extra_v)
    head += [f"property {ply[t]} {n}\n" for n, t in vdt]
    head.append(f"element face {nf}\n")
    head += [f"property {ply[t]} {n}\n" for n, t in face_before]
    head.append(f"property list {ply[count]} {ply[index]} vertex_indices\n")
    head += [f"property {ply[t]} {n}\n" for n, t in face_after]
    head.append("end_header\n")
    rec = np.zeros(len(vertices), dtype=[(n, order + t) for n, t in vdt])
    for c, n in enumerate("xyz"):
        rec[n] = vertices[:, c]
    for n, _ in extra_v:
        rec[n] = np.arange(len(vertices)) % 200
    body = [rec.tobytes()]
    for k, poly in enumerate(polygons):
        for n, t in face_before:
            body.append(np.array([k % 100], order + t).tobytes())
        body.append(np.array([len(poly)], order + count).tobytes() + np.asarray(poly, order + index).tobytes())
        for n, t in face_after:
            body.append(np.array([k % 100], order + t).tobytes())
    Path(path).write_bytes("".join(head).encode() + b"".join(body))
    return path


def _polygons(rng, n_vertices, n):
    """A mix of triangles, quads and n-gons (5-9 corners), in random order."""
    sizes = rng.choice([3, 3, 4, 4, 5, 6, 9], size=n)
    return [rng.choice(n_vertices, k, replace=False) for k in sizes]


@pytest.mark.parametrize("path", REAL_PLY, ids=[p.name for p in REAL_PLY])
def test_real_files_read_as_trimesh_reads_them(path):
    _same_as_trimesh(path)


@pytest.mark.parametrize("path", REAL_OFF, ids=[p.name for p in REAL_OFF])
def test_real_off_files_read_as_trimesh_reads_them(path):
    assert REAL_OFF, "the demo set has OFF files"
    _same_as_trimesh(path)


def _loads_as_trimesh_loads(path):
    """read_mesh_file gives trimesh's arrays, or, where trimesh cannot read the file, a one-line
    InputError naming it."""
    try:
        expected = _trimesh(path)
    except Exception:
        with pytest.raises(InputError) as err:
            read_mesh_file(path)
        assert "\n" not in str(err.value) and path.name in str(err.value)
    else:
        got = read_mesh_file(path)
        assert np.array_equal(got[0], expected[0]) and np.array_equal(got[1], expected[1])


def _off(path, vertices, faces, head="OFF\n", counts=None, after=""):
    nv, nf = counts or (len(vertices), len(faces))
    rows = [" ".join(repr(float(x)) for x in v) for v in vertices] + [f"{len(f)} " + " ".join(map(str, f)) for f in faces]
    Path(path).write_text(f"{head}{nv} {nf} 0\n\n" + "\n".join(rows) + "\n" + after)
    return path


def test_plain_off_with_crlf_and_blank_lines_matches_trimesh(tmp_path):
    s = icosphere(2)
    path = _off(tmp_path / "a.off", s.positions, s.faces)
    path.write_bytes(path.read_bytes().replace(b"\n", b"\r\n").replace(b"\r\n\r\n", b"\r\n  \r\n\t\r\n"))
    v, f = _same_as_trimesh(path)
    assert np.array_equal(v, s.positions) and np.array_equal(f, s.faces)


@pytest.mark.parametrize("variant", ["comment", "coff_colours", "quads", "extra_line", "counts_on_header_line",
                                     "fewer_vertices_declared", "ngon", "lone_cr"])
def test_other_off_files_go_to_trimesh_and_read_as_before(tmp_path, variant):
    """The fast reader declines every OFF it does not read exactly as trimesh; trimesh reads
    those (or refuses them) as it did."""
    s = icosphere(1)
    v, f = s.positions, [list(x) for x in s.faces]
    path = tmp_path / "b.off"
    if variant == "comment":
        _off(path, v, f, head="OFF\n# made by hand\n")
    elif variant == "coff_colours":
        _off(path, v, f, head="COFF\n")
        text = path.read_text().splitlines()
        text[3:3 + len(v)] = [line + " 255 0 0 255" for line in text[3:3 + len(v)]]
        path.write_text("\n".join(text) + "\n")
    elif variant == "quads":
        _off(path, v, f[:-2] + [[f[-2][0], f[-2][1], f[-2][2], f[-1][0]]])
    elif variant == "extra_line":
        _off(path, v, f, after="3 0 1 2\n")
    elif variant == "counts_on_header_line":
        _off(path, v, f)
        path.write_text(path.read_text().replace("OFF\n", "OFF ", 1))
    elif variant == "fewer_vertices_declared":
        _off(path, v, f, counts=(len(v) - 1, len(f)))
    elif variant == "ngon":
        _off(path, v, f + [[0, 1, 2, 3, 4]])
    elif variant == "lone_cr":
        _off(path, v, f)
        path.write_bytes(path.read_bytes().replace(b"\n", b"\r", 3))
    assert read_ascii_off(path) is None
    _loads_as_trimesh_loads(path)


def test_truncated_off_is_one_line(tmp_path):
    s = icosphere(2)
    path = _off(tmp_path / "t.off", s.positions, s.faces)
    path.write_bytes(path.read_bytes()[:len(path.read_bytes()) // 2])
    assert read_ascii_off(path) is None
    with pytest.raises(InputError, match=r"^cannot read t\.off") as err:
        read_mesh_file(path)
    assert "\n" not in str(err.value)


def _obj(path, vertices, faces, head="# made by test_readers\n", between="", inside_faces=""):
    v = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in vertices.tolist())
    rows = [f"f {' '.join(str(int(i) + 1) for i in f)}\n" for f in faces]
    half = len(rows) // 2
    Path(path).write_text(head + v + between + "".join(rows[:half]) + inside_faces + "".join(rows[half:]))
    return path


def _grid_quads(n=6):
    x, z = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    v = np.stack([x.ravel(), np.sin(x.ravel() + z.ravel()), z.ravel()], axis=1)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    return v, np.stack([a, a + 1, a + n + 1, a + n], axis=1)


@pytest.mark.parametrize("case", ["triangles", "quads", "groups_and_comments", "unused_vertex", "crlf_blank_lines"])
def test_plain_obj_matches_trimesh(tmp_path, case):
    """A geometry-only OBJ gives trimesh's arrays exactly: the same vertices (parsed the same
    way), quads split as trimesh splits them, unused vertices dropped and the rest renumbered."""
    s = icosphere(2)
    v, f = (s.positions, s.faces) if case != "quads" else _grid_quads()
    path = tmp_path / "a.obj"
    if case == "groups_and_comments":
        _obj(path, v, f, head="# ZBrush-like\no sculpt\n", between="# faces\ns 1\ng part_a\n",
             inside_faces="g part_b\ns off\n# half way\n")
    elif case == "unused_vertex":
        _obj(path, np.concatenate([v[:5], [[9.0, 9.0, 9.0]], v[5:]]), np.where(f >= 5, f + 1, f))
    else:
        _obj(path, v, f)
    if case == "crlf_blank_lines":
        path.write_bytes(path.read_bytes().replace(b"\n", b"\r\n").replace(b"\r\nv 0", b"\r\n\r\nv 0"))
    got, want = read_plain_obj(path), _trimesh(path)
    assert got is not None, "the fast reader declined"
    assert got[0].dtype == np.float64 and got[1].dtype == np.int64
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    if case in ("triangles", "crlf_blank_lines"):
        assert np.array_equal(got[0], s.positions) and np.array_equal(got[1], s.faces)
    if case == "unused_vertex":
        assert got[0].shape[0] == s.positions.shape[0]


@pytest.mark.parametrize("variant", ["uvs", "normals", "slashes", "usemtl", "mtllib_in_comment", "negative_index",
                                     "zero_index", "mixed_sizes", "colours", "two_vertex_blocks", "past_the_end",
                                     "continuation", "tab", "lone_cr", "comment_in_vertices", "pentagons", "leading_space",
                                     "no_faces"])
def test_other_obj_files_go_to_trimesh_and_read_as_before(tmp_path, variant):
    """Every OBJ the fast reader does not read exactly as trimesh goes to trimesh, which reads (or
    refuses, in one line naming the file) what it did before."""
    s = icosphere(1)
    v, f = s.positions, s.faces
    path = tmp_path / "b.obj"
    _obj(path, v, f)
    text = path.read_text()
    lines = text.splitlines()
    first_f = next(i for i, line in enumerate(lines) if line.startswith("f "))
    if variant == "uvs":
        text = text.replace("f ", "vt 0.5 0.5\nf ", 1)
    elif variant == "normals":
        text = text.replace("f ", "vn 0 0 1\nf ", 1)
    elif variant == "slashes":
        lines[first_f:] = ["f " + " ".join(t + "//1" for t in line.split()[1:]) for line in lines[first_f:]]
        lines.insert(first_f, "vn 0 0 1")
        text = "\n".join(lines) + "\n"
    elif variant == "usemtl":
        text = text.replace("f ", "usemtl red\nf ", 1)
    elif variant == "mtllib_in_comment":
        text = "# mtllib none.mtl\n" + text
    elif variant == "negative_index":
        lines.append("f -1 -2 -3")
        text = "\n".join(lines) + "\n"
    elif variant == "zero_index":
        lines.append("f 0 1 2")
        text = "\n".join(lines) + "\n"
    elif variant == "mixed_sizes":
        lines.append("f 1 2 3 4")
        text = "\n".join(lines) + "\n"
    elif variant == "colours":
        text = "\n".join(line + " 1 0 0" if line.startswith("v ") else line for line in lines) + "\n"
    elif variant == "two_vertex_blocks":
        text = text + f"v 5 5 5\nv 6 5 5\nv 5 6 5\nf {len(v) + 1} {len(v) + 2} {len(v) + 3}\n"
    elif variant == "past_the_end":
        lines.append(f"f 1 2 {len(v) + 7}")
        text = "\n".join(lines) + "\n"
    elif variant == "continuation":
        lines[first_f] = lines[first_f].rsplit(" ", 1)[0] + " \\\n" + lines[first_f].rsplit(" ", 1)[1]
        text = "\n".join(lines) + "\n"
    elif variant == "tab":
        text = text.replace("v ", "v\t", 1)
    elif variant == "lone_cr":
        text = text.replace("\n", "\r", 2)
    elif variant == "comment_in_vertices":
        lines.insert(3, "# a note")
        text = "\n".join(lines) + "\n"
    elif variant == "pentagons":
        text = "\n".join(line for line in lines if not line.startswith("f ")) + "\nf 1 2 3 4 5\nf 2 3 4 5 6\n"
    elif variant == "leading_space":
        text = text.replace("\nv ", "\n v ", 1)
    elif variant == "no_faces":
        text = "\n".join(line for line in lines if not line.startswith("f ")) + "\n"
    path.write_text(text)
    assert read_plain_obj(path) is None
    _loads_as_trimesh_loads(path)


def _obj_with_attributes(path, vertices, faces, form, head="mtllib skin.mtl\n", before_faces="usemtl skin\ns 1\n"):
    """An OBJ whose corners carry UV and / or normal indices: one UV per vertex, with seams (the
    first faces use UVs of their own, so trimesh splits their vertices), one normal per face."""
    nv, nf = len(vertices), len(faces)
    out = [head] + [f"v {x!r} {y!r} {z!r}\n" for x, y, z in vertices.tolist()]
    out += [f"vt {u:.4f} {w:.4f}\n" for u, w in (vertices[:, :2] * 0.25 + 0.5).tolist()]
    out += [f"vt 0.{k} 0.5\n" for k in range(1, 10)]
    out += ["vn 0 0 1\n"] * nf
    out.append(before_faces)
    for t, face in enumerate(faces):
        uv = [nv + 1 + (t % 9) if t < 20 else int(i) + 1 for i in face]
        corner = {"tex": "{v}/{t}", "norm": "{v}//{n}", "tex_norm": "{v}/{t}/{n}"}[form]
        out.append("f " + " ".join(corner.format(v=int(i) + 1, t=u, n=t + 1) for i, u in zip(face, uv)) + "\n")
    Path(path).write_text("".join(out))
    return path


@pytest.mark.parametrize("form", ["tex", "norm", "tex_norm"])
@pytest.mark.parametrize("shape", ["triangles", "quads"])
def test_obj_with_uvs_and_normals_reads_as_trimesh_skipping_materials(tmp_path, form, shape):
    """For a caller that needs no appearance, an OBJ with UVs, normals and one material gives the
    arrays trimesh gives with skip_materials: its corners' indices split vertices the same way."""
    s = icosphere(2)
    v, f = (s.positions, s.faces) if shape == "triangles" else _grid_quads()
    path = _obj_with_attributes(tmp_path / "t.obj", v, f, form)
    assert read_plain_obj(path) is None  # not without ``attributes``
    got, want = read_plain_obj(path, attributes=True), _trimesh(path)
    assert got is not None, "the fast reader declined"
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    assert got[0].shape[0] > v.shape[0]  # the seams split vertices, as trimesh splits them
    own, _ = _file_vertices_of(path, want)  # a geometry-only load's read: the file's vertices, not split
    assert np.array_equal(own, v)


@pytest.mark.parametrize("variant", ["uv_after_faces", "mixed_forms", "usemtl_in_comment"])
def test_obj_attributes_the_reader_does_not_take_go_to_trimesh(tmp_path, variant):
    s = icosphere(1)
    before = {"two_materials": "usemtl a\nusemtl b\n", "usemtl_in_comment": "# usemtl b\nusemtl a\n"}
    path = _obj_with_attributes(tmp_path / "c.obj", s.positions, s.faces, "tex",
                                before_faces=before.get(variant, "usemtl skin\n"))
    text = path.read_text()
    if variant == "usemtl_after_faces":
        text += "usemtl other\nf 1/1 2/2 3/3\n"
    elif variant == "uv_after_faces":
        text += "vt 0.5 0.5\n"
    elif variant == "mixed_forms":
        text += "f 1//1 2//1 3//1\n"
    path.write_text(text)
    assert read_plain_obj(path, attributes=True) is None
    _loads_as_trimesh_loads(path)


def test_fast_obj_and_off_load_as_through_trimesh(tmp_path, monkeypatch):
    """load_mesh gives the same mesh, hygiene report and (no) appearance whether the fast reader or
    trimesh reads the file: a geometry-only OBJ or OFF loaded with appearance, an OBJ with UVs and
    normals without."""
    import pipeline.mesh.readers as readers
    from pipeline.mesh.load import load_mesh

    s = icosphere(2)
    paths = [_obj(tmp_path / "a.obj", s.positions, s.faces), _off(tmp_path / "a.off", s.positions, s.faces)]
    uvs = _obj_with_attributes(tmp_path / "uv.obj", s.positions, s.faces, "tex_norm")
    fast = [load_mesh(p, appearance=True) for p in paths] + [load_mesh(uvs)]
    monkeypatch.setattr(readers, "read_plain_obj", lambda path, attributes=False: None)
    monkeypatch.setattr(readers, "read_obj_geometry", lambda path: None)
    monkeypatch.setattr(readers, "read_ascii_off", lambda path: None)
    slow = [load_mesh(p, appearance=True) for p in paths] + [load_mesh(uvs)]
    for k, ((a, report_a), (b, report_b)) in enumerate(zip(fast, slow)):
        assert a.appearance is None and b.appearance is None
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces)
        if k < 2:
            assert report_a == report_b
        else:  # the same hygiene, but the file's vertices counted, not trimesh's copies split at seams
            assert replace(report_a, input_vertices=0, welded_vertices=0) == replace(report_b, input_vertices=0,
                                                                                    welded_vertices=0)
            assert report_a.input_vertices == s.n_vertices and report_a.welded_vertices == 0
            assert report_b.input_vertices > s.n_vertices and report_b.welded_vertices > 0
    # what the validator relies on: the hi-poly read with its appearance (by trimesh) has the positions
    # and faces the build read without it (by the fast reader)
    monkeypatch.undo()
    with_look = load_mesh(uvs, appearance=True)[0]
    assert np.array_equal(with_look.positions, fast[2][0].positions) and np.array_equal(with_look.faces, fast[2][0].faces)


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("layout", ["triangles", "polygons", "quads_only", "hexagons_only", "extra_props", "double_ushort"])
def test_every_layout_and_byte_order_matches_trimesh(tmp_path, order, layout):
    rng = np.random.default_rng(7)
    s = icosphere(2)
    v = s.positions
    kw = {}
    polys = list(s.faces)
    if layout == "polygons":
        polys = _polygons(rng, len(v), 300)
    elif layout == "quads_only":
        polys = [rng.choice(len(v), 4, replace=False) for _ in range(50)]
    elif layout == "hexagons_only":
        polys = [rng.choice(len(v), 6, replace=False) for _ in range(50)]
    elif layout == "extra_props":
        kw = dict(extra_v=(("nx", "f4"), ("red", "u1"), ("quality", "f8")), face_before=(("flags", "i2"),),
                  face_after=(("red", "u1"), ("w", "f4")), count="u1", index="u4")
        polys = _polygons(rng, len(v), 200)
    elif layout == "double_ushort":
        kw = dict(vprops=(("x", "f8"), ("y", "f8"), ("z", "f8")), count="u2", index="i2")
    path = write_ply(tmp_path / f"{layout}.ply", v, polys, order=order, **kw)
    if layout in ("polygons", "extra_props"):
        # trimesh reads a binary PLY's lists at the first face's length only (mixed sizes: "PLY is
        # unexpected length"), so its own triangulation of the polygons is the reference
        fv, ff = read_fast(path)
        assert np.array_equal(fv, v.astype(np.float32).astype(np.float64))
        assert np.array_equal(ff, trimesh.geometry.triangulate_quads([list(p) for p in polys]))
        assert ff.shape[0] == sum(len(p) - 2 for p in polys)
    else:
        _same_as_trimesh(path)


def test_binary_stl_matches_trimesh(tmp_path):
    s = icosphere(3)
    path = tmp_path / "s.stl"
    trimesh.Trimesh(s.positions, s.faces, process=False).export(path)
    _same_as_trimesh(path)
    (tmp_path / "a.stl").write_text(trimesh.exchange.stl.export_stl_ascii(trimesh.Trimesh(s.positions, s.faces)))
    assert read_binary_stl(tmp_path / "a.stl") is None  # ASCII STL: trimesh's


def test_ascii_and_list_elsewhere_fall_back_to_trimesh(tmp_path):
    s = icosphere(1)
    path = tmp_path / "a.ply"
    trimesh.Trimesh(s.positions, s.faces, process=False).export(path, encoding="ascii")
    assert read_binary_ply(path) is None
    v, f = read_mesh_file(path)
    assert np.array_equal(f, s.faces) and np.allclose(v, s.positions)


def _peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@pytest.mark.parametrize("declared", [(4_000_000_000, 80), (42, 10**12), (10**12, 10**12)])
def test_lying_header_is_one_line_and_allocates_nothing(tmp_path, declared):
    s = icosphere(1)
    path = write_ply(tmp_path / "lie.ply", s.positions, list(s.faces), declared=declared)
    before = _peak_mb()
    with pytest.raises(InputError) as err:
        read_mesh_file(path)
    message = str(err.value)
    assert message.startswith("cannot read lie.ply: truncated: its header declares") and "\n" not in message
    assert _peak_mb() - before < 50  # nothing of the declared size was allocated


@pytest.mark.parametrize("cut", [1, 37, 500])
@pytest.mark.parametrize("layout", ["triangles", "polygons"])
def test_truncated_ply_is_refused(tmp_path, cut, layout):
    rng = np.random.default_rng(1)
    s = icosphere(2)
    polys = list(s.faces) if layout == "triangles" else _polygons(rng, len(s.positions), 300)
    path = write_ply(tmp_path / "t.ply", s.positions, polys)
    data = path.read_bytes()
    path.write_bytes(data[:-cut])
    with pytest.raises(InputError, match=r"^cannot read t\.ply: truncated") as err:
        read_mesh_file(path)
    assert "\n" not in str(err.value)


_MUTATIONS = [b" ", b"\n", b"\r\n", b"/", b"//", b"#", b"-", b"+", b"0", b"9", b".", b"e", b"v ", b"f ", b"vt 0 0\n",
              b"vn 0 0 1\n", b"g a\n", b"s 1\n", b"usemtl m\n", b"mtllib m.mtl\n", b"\t", b"\\\n", b"1e-3", b"nan",
              b"3", b"\r", b"o x\n", b" v", b"f 1 2 3\n", b"f 1/1 2/2 3/3\n", b"f 1 2 3 4\n", b"\n\n", b"1_0", b"OFF\n",
              b"3 0 1 2\n", b"4 0 1 2 3\n", b"0x1", b"+e", b"inf", b"\xc3\xa9", b"t", b"n"]


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(suffix=st.sampled_from([".obj", ".off"]), attributes=st.booleans(), pages=st.booleans(), split=st.booleans(),
       edits=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 3), st.sampled_from(_MUTATIONS)), min_size=1, max_size=4))
def test_mutated_obj_and_off_files_read_as_trimesh_or_are_declined(tmp_path, suffix, attributes, pages, split, edits):
    """Any edit of a good file (bytes inserted, replaced or cut at random places): the fast reader
    either declines it or gives exactly trimesh's arrays (skip_materials, as the loader asks);
    ``split``: an OBJ's faces parsed in two halves whatever the file's size."""
    import pipeline.mesh.readers as readers

    with pytest.MonkeyPatch.context() as patch:
        if split:
            patch.setattr(readers, "_FACE_SPLIT_MIN_BYTES", 1)
        _mutated_read_as_trimesh_or_declined(tmp_path, suffix, attributes, pages, edits)


def _mutated_read_as_trimesh_or_declined(tmp_path, suffix, attributes, pages, edits):
    s = icosphere(1)
    path = tmp_path / f"m{suffix}"
    if suffix == ".obj" and attributes and pages:  # several materials among the faces
        path = _multi_material(tmp_path, "pages", "tex_norm")
    elif suffix == ".obj":
        _obj_with_attributes(path, s.positions, s.faces, "tex_norm") if attributes else _obj(path, s.positions, s.faces)
    else:
        _off(path, s.positions, s.faces)
    data = path.read_bytes()
    for where, cut, insert in edits:
        i = int(where * len(data))
        data = data[:i] + insert + data[i + cut:]
    path.write_bytes(data)
    got = read_ascii_off(path) if suffix == ".off" else read_plain_obj(path, attributes=attributes)
    event(f"{suffix} {'declined' if got is None else 'read'}")
    if got is None:
        return
    want = _trimesh(path)
    assert np.array_equal(got[0], want[0], equal_nan=True) and np.array_equal(got[1], want[1])
    if suffix == ".obj" and attributes:  # a geometry-only load reads it too: the file's vertices under trimesh's faces
        from pipeline.mesh.readers import read_obj_geometry

        own = read_obj_geometry(path)
        assert own is not None
        assert np.array_equal(own[0][own[1]], want[0][want[1]], equal_nan=True)
        assert np.bincount(own[1].ravel(), minlength=own[0].shape[0]).min() > 0
    if suffix == ".obj" and attributes:  # the UVs a load with appearance takes: trimesh's too
        from pipeline.mesh.readers import read_obj_with_material

        with_uv = read_obj_with_material(path)
        if with_uv is not None:
            parts = [g for g in trimesh.load_scene(str(path), process=False).dump() if isinstance(g, trimesh.Trimesh)]
            assert len(parts) == len(with_uv[0].parts)
            for ours, theirs in zip(with_uv[0].parts, parts):
                uv = getattr(theirs.visual, "uv", None)
                assert (ours.uv is None) == (uv is None)
                assert uv is None or np.array_equal(ours.uv, uv, equal_nan=True)


def test_a_blender_export_reads_as_trimesh_reads_it():
    """tests/data/blender_suzanne.obj, as Blender 5's OBJ exporter writes a triangulated object
    with UVs, normals, smoothing and one material: read by the fast reader for a geometry-only
    load, to trimesh's arrays; with its appearance (trimesh) the same positions and faces."""
    from pipeline.mesh.load import load_mesh

    path = ROOT / "tests" / "data" / "blender_suzanne.obj"
    assert read_plain_obj(path) is None  # it has UVs: not without ``attributes``
    got, want = read_plain_obj(path, attributes=True), _trimesh(path)
    assert got is not None and np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    assert got[1].shape == (967, 3) and got[0].shape[0] > 507  # the UV seams split Suzanne's 507 vertices
    assert _file_vertices_of(path, want)[0].shape == (507, 3)  # a geometry-only load's read: not split
    plain, with_look = load_mesh(path)[0], load_mesh(path, appearance=True)[0]
    assert with_look.appearance is not None and with_look.appearance.uvs is not None
    assert np.array_equal(plain.positions, with_look.positions) and np.array_equal(plain.faces, with_look.faces)


def _appearance_equal(a, b):
    """Two Appearance values field for field (textures' texels, factors and wraps included)."""
    if a is None or b is None:
        return a is None and b is None
    for name in ("corners", "colors", "uvs", "material", "normals"):
        x, y = getattr(a, name, None), getattr(b, name, None)
        if (x is None) != (y is None) or (x is not None and not (x.dtype == y.dtype and np.array_equal(x, y))):
            return False
    return len(a.textures) == len(b.textures) and all(
        s.texels.shape == t.texels.shape and np.array_equal(s.texels, t.texels) and
        (s.factor, s.wrap_s, s.wrap_t) == (t.factor, t.wrap_s, t.wrap_t) for s, t in zip(a.textures, b.textures))


def _textured(tmp_path, variant):
    """An OBJ with UVs and one material as scans arrive (mtllib + usemtl + map_Kd), and variants
    of it: Kd only, a library that is missing, a material the library lacks, no usemtl, UVs of
    three columns, corners with normals too, quads."""
    from PIL import Image

    s = icosphere(2)
    v, f = (s.positions, s.faces) if variant != "quads" else _grid_quads()
    form = {"normals_too": "tex_norm", "no_uvs": "norm"}.get(variant, "tex")
    mtl = {"kd_only": "newmtl skin\nKd 0.8 0.5 0.2\n", "missing_library": None,
           "other_material": "newmtl other\nKd 1 0 0\nmap_Kd skin.png\n",
           "missing_texture": "newmtl skin\nKd 1 1 1\nmap_Kd gone.png\n",
           "corrupt_texture": "newmtl skin\nKd 1 1 1\nmap_Kd bad.png\n"}.get(variant, "newmtl skin\nKd 1 1 1\nmap_Kd skin.png\n")
    before = "s 1\n" if variant == "no_usemtl" else "usemtl skin\ns 1\n"
    path = _obj_with_attributes(tmp_path / f"{variant}.obj", v, f, form, before_faces=before)
    if variant == "uv3":
        lines = path.read_text().splitlines(keepends=True)
        path.write_text("".join(line[:-1] + " 0\n" if line.startswith("vt ") else line for line in lines))
    if mtl is not None:
        (tmp_path / "skin.mtl").write_text(mtl)
    rng = np.random.default_rng(3)
    Image.fromarray(rng.integers(0, 256, (16, 8, 3), dtype=np.uint8)).save(tmp_path / "skin.png")
    (tmp_path / "bad.png").write_bytes((tmp_path / "skin.png").read_bytes()[:40])  # cut inside its header
    return path


@pytest.mark.parametrize("variant", ["texture", "kd_only", "missing_library", "other_material", "no_usemtl", "uv3",
                                     "normals_too", "no_uvs", "quads", "missing_texture", "corrupt_texture"])
def test_textured_obj_loads_with_trimesh_appearance(tmp_path, monkeypatch, variant):
    """An OBJ with UVs and one material, loaded with its appearance: read by the fast reader (its
    material through trimesh's own MTL parser), it gives the positions, faces, hygiene report and
    Appearance (UVs, corners, texture texels, factor) that trimesh's load_scene gives."""
    import pipeline.mesh.readers as readers
    from pipeline.mesh.load import load_mesh, read_mesh_appearance

    path = _textured(tmp_path, variant)
    if variant == "uv3":
        assert "vt 0.1 0.5 0\n" in path.read_text()
    assert readers.read_obj_with_material(path) is not None, "the fast reader declined"
    fast = load_mesh(path, appearance=True)
    raw_fast = read_mesh_appearance(path)
    monkeypatch.setattr(readers, "read_obj_with_material", lambda p: None)
    slow = load_mesh(path, appearance=True)
    raw_slow = read_mesh_appearance(path)
    assert np.array_equal(raw_fast[0], raw_slow[0]) and np.array_equal(raw_fast[1], raw_slow[1])
    assert _appearance_equal(raw_fast[2], raw_slow[2])
    (a, report_a), (b, report_b) = fast, slow
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces) and report_a == report_b
    assert _appearance_equal(a.appearance, b.appearance)
    textured = variant in ("texture", "uv3", "normals_too", "quads")
    assert (a.appearance is not None and a.appearance.uvs is not None) == (variant != "no_uvs" or a.appearance is not None)
    if textured:  # the map's texels came through (not a 1x1 white or Kd stand-in)
        assert a.appearance.textures[0].texels.shape[:2] == (16, 8)


def test_textured_obj_with_normals_asked_goes_to_trimesh(tmp_path, monkeypatch):
    """A load that asks for the file's normals too is left to trimesh (the fast path reads none)."""
    import pipeline.mesh.readers as readers
    from pipeline.mesh.load import read_mesh_appearance

    path = _textured(tmp_path, "normals_too")
    calls = []
    real = readers.read_obj_with_material
    monkeypatch.setattr(readers, "read_obj_with_material", lambda p: calls.append(p) or real(p))
    v, f, look = read_mesh_appearance(path, normals=True)
    assert calls == [] and look is not None and look.normals is not None


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), corners=st.sampled_from([3, 4]), faces=st.integers(1, 150),
       n_vertices=st.integers(1, 40), n_attributes=st.integers(1, 60), shared=st.booleans(),
       normals=st.sampled_from([None, "small", "large"]))
def test_unmerge_faces_is_trimesh_s(seed, corners, faces, n_vertices, n_attributes, shared, normals):
    """readers.unmerge_faces gives trimesh's unmerge_faces arrays exactly (values, dtypes, the
    order of a vertex's several rows), also for long runs of corners sharing one UV, and with
    normal indices too: small (trimesh packs the rows into integers) or past 2**20 (it compares
    the rows' bytes)."""
    from trimesh.visual.texture import unmerge_faces as trimesh_unmerge

    from pipeline.mesh.readers import unmerge_faces

    rng = np.random.default_rng(seed)
    f = rng.integers(0, n_vertices, (faces, corners))
    t = np.full_like(f, int(rng.integers(0, n_attributes))) if shared else rng.integers(0, n_attributes, f.shape)
    extra = []
    if normals is not None:  # a few distinct indices, offset past 2**20 for "large"
        n = rng.integers(0, max(2, n_vertices // 2), f.shape) + (0 if normals == "small" else 1_048_570)
        extra = [n * int(rng.integers(1, 3)) if normals == "large" else n]
    ours, theirs = unmerge_faces(f, t, *extra), trimesh_unmerge(f, t, *extra)
    assert len(ours) == len(theirs) == 3 + len(extra)
    for a, b in zip(ours, theirs):
        assert a.dtype == b.dtype and np.array_equal(a, b)


def _multi_material(tmp_path, variant, form="tex", quads=False):
    """An OBJ whose faces switch material (photogrammetry's texture pages): ``usemtl`` lines
    among the faces, a name coming back, faces before the first name; its library with one
    map_Kd PNG per page."""
    from PIL import Image

    s = icosphere(2)
    v, f = _grid_quads(8) if quads else (s.positions, s.faces)
    path = _obj_with_attributes(tmp_path / f"{variant}.obj", v, f, form, before_faces="s 1\n")
    lines = path.read_text().splitlines(keepends=True)
    first = next(i for i, line in enumerate(lines) if line.startswith("f "))
    n = len(lines) - first
    cuts = {"pages": {0: "a", n // 4: "b", n // 2: "a", 3 * n // 4: "c"},
            "faces_before_first": {n // 3: "a", 2 * n // 3: "b"},
            "two_before": {0: "a\nusemtl b"},
            "after_faces": {0: "a", n: "b"},
            "unknown_page": {0: "a", n // 2: "zz"}}[variant]
    for at in sorted(cuts, reverse=True):
        lines.insert(first + at, f"usemtl {cuts[at]}\n")
    if variant == "after_faces":
        lines.append("f 1/1 2/2 3/3\n" if form == "tex" else "f 1/1/1 2/2/1 3/3/1\n" if form == "tex_norm" else "f 1//1 2//1 3//1\n")
    path.write_text("mtllib pages.mtl\n" + "".join(lines))
    rng = np.random.default_rng(7)
    for k, name in enumerate("abc"):
        Image.fromarray(rng.integers(0, 256, (4 + k, 8, 3), dtype=np.uint8)).save(tmp_path / f"{name}.png")
    (tmp_path / "pages.mtl").write_text("".join(f"newmtl {m}\nKd 1 1 1\nmap_Kd {m}.png\n" for m in "abc"))
    return path


@pytest.mark.parametrize("form", ["tex", "tex_norm", "norm"])
@pytest.mark.parametrize("variant", ["pages", "faces_before_first", "two_before", "after_faces", "unknown_page", "quads"])
def test_multi_material_obj_reads_as_trimesh(tmp_path, monkeypatch, variant, form):
    """An OBJ with several materials: read by the fast reader to trimesh's arrays (load(force=
    "mesh", skip_materials): its parts concatenated in trimesh's order) and, loaded with its
    appearance, to load_scene's parts: the same positions, faces, hygiene report and Appearance
    (each page's texels, the per-vertex material index)."""
    import pipeline.mesh.readers as readers
    from pipeline.mesh.load import load_mesh, read_mesh_appearance

    path = _multi_material(tmp_path, "pages" if variant == "quads" else variant, form, quads=variant == "quads")
    got, want = read_plain_obj(path, attributes=True), _trimesh(path)
    assert got is not None, "the fast reader declined"
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    _file_vertices_of(path, want)
    read = readers.read_obj_with_material(path)
    assert read is not None
    fast, raw_fast = load_mesh(path, appearance=True), read_mesh_appearance(path)
    monkeypatch.setattr(readers, "read_obj_with_material", lambda p: None)
    slow, raw_slow = load_mesh(path, appearance=True), read_mesh_appearance(path)
    assert np.array_equal(raw_fast[0], raw_slow[0]) and np.array_equal(raw_fast[1], raw_slow[1])
    assert _appearance_equal(raw_fast[2], raw_slow[2])
    (a, report_a), (b, report_b) = fast, slow
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces) and report_a == report_b
    assert _appearance_equal(a.appearance, b.appearance)
    if variant in ("pages", "quads") and form != "norm":  # three pages, each its own texture
        assert len(read[0].parts) == 3 and len(a.appearance.textures) == 3


@pytest.mark.parametrize("variant", ["plain", "tex_norm", "pages", "quads", "comments"])
def test_obj_faces_parsed_in_two_halves_read_as_in_one(tmp_path, monkeypatch, variant):
    """The face block is parsed in two halves on two threads (readers._face_halves) when it is
    large: forced here at every size, the arrays are trimesh's, and the geometry-only read's too."""
    import pipeline.mesh.readers as readers

    s = icosphere(2)
    if variant == "plain":
        path = _obj(tmp_path / "p.obj", s.positions, s.faces)
    elif variant == "tex_norm":
        path = _obj_with_attributes(tmp_path / "t.obj", s.positions, s.faces, "tex_norm")
    elif variant == "comments":  # comment, group and smoothing lines among the faces, the cut among them
        path = _obj_with_attributes(tmp_path / "c.obj", s.positions, s.faces, "tex")
        lines = path.read_text().splitlines(keepends=True)
        first = next(i for i, line in enumerate(lines) if line.startswith("f "))
        for at in range(len(lines) - 1, first, -7):
            lines.insert(at, "# f 1 2 3\ng part\ns off\n\n")
        path.write_text("".join(lines))
    else:
        path = _multi_material(tmp_path, "pages", "tex_norm", quads=variant == "quads")
    want = _trimesh(path)
    monkeypatch.setattr(readers, "_FACE_SPLIT_MIN_BYTES", 1)
    data = path.read_bytes()
    start = data.find(b"\nf ") + 1
    halves = readers._face_halves(data, start, len(data), want[1].shape[0])
    assert len(halves) == 2 and halves[0][1] == halves[1][0]  # really split, at a line start
    got = read_plain_obj(path, attributes=variant != "plain")
    assert got is not None and np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    _file_vertices_of(path, want)


_TOKENS = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.floats(-1e6, 1e6, allow_nan=False).map(lambda x: f"{x:.6f}"),
    st.floats(-10, 10, allow_nan=False).map(lambda x: f"{x:.9g}"),
    st.from_regex(r"[+-]?[0-9]{0,20}(\.[0-9]{0,20})?([eE][+-]?[0-9]{1,3})?", fullmatch=True),
    st.sampled_from(["-0", "+0.0", "0e400", "1e22", "1e23", "9007199254740993", ".5", "5.", "-.5e-3", "1e", "--1", "nan",
                     "inf", "1.5.3", "0x1"]))


@settings(max_examples=500, deadline=None)
@given(lines=st.lists(st.lists(_TOKENS, min_size=1, max_size=4), min_size=1, max_size=6), crlf=st.booleans(),
       blank=st.booleans())
def test_compiled_obj_numbers_are_numpy_s_or_declined(lines, crlf, blank):
    """The compiled parse of a ``v`` block either declines or gives exactly numpy's values (the
    parse trimesh makes), signed zeros included."""
    from pipeline.mesh.readers import _keyword_numbers, _numbers

    end = "\r\n" if crlf else "\n"
    text = "".join("v " + " ".join(tokens) + end + (end if blank and k == 0 else "") for k, tokens in enumerate(lines))
    data = text.encode()
    out = np.empty(sum(len(t) for t in lines) + 2)
    n = _keyword_numbers(np.frombuffer(data, np.uint8), 0, len(data), 2, out)
    if n < 0:
        return
    want = _numbers(data.replace(b"v", b" "), np.float64)
    assert want is not None and n == want.size
    assert np.array_equal(out[:n].view(np.int64), want.view(np.int64))  # bit for bit


def test_compiled_obj_numbers_take_the_usual_writers_numbers():
    """What OBJ writers print (%.6f, %.9g, repr of short decimals, exponents) is parsed by the
    compiled pass itself, to numpy's values; 17-digit reprs are left to numpy."""
    from pipeline.mesh.readers import _keyword_numbers, _numbers

    rng = np.random.default_rng(2)
    x = rng.normal(size=300) * 10.0 ** rng.integers(-8, 8, 300)
    data = "".join(f"v {a:.6f} {b:.9g} {float(c)!r}\r\n" for a, b, c in zip(x, x[::-1], np.round(x, 4))).encode()
    out = np.empty(900)
    assert _keyword_numbers(np.frombuffer(data, np.uint8), 0, len(data), 2, out) == 900
    assert np.array_equal(out.view(np.int64), _numbers(data.replace(b"v", b" "), np.float64).view(np.int64))
    data = b"v 0.12345678901234567 1 2\n"
    assert _keyword_numbers(np.frombuffer(data, np.uint8), 0, len(data), 2, np.empty(3)) == -1


@settings(max_examples=300, deadline=None)
@given(lines=st.lists(st.lists(_TOKENS, min_size=1, max_size=4), min_size=1, max_size=6), blank=st.booleans())
def test_compiled_off_numbers_are_numpy_s_or_declined(lines, blank):
    """The compiled parse without keywords (an OFF's vertex block) either declines or gives
    numpy's parse of the same text, bit for bit (an empty text aside: the reader never passes one)."""
    from pipeline.mesh.readers import _keyword_numbers, _numbers

    data = "".join(" ".join(tokens) + "\n" + ("\n" if blank and k == 0 else "") for k, tokens in enumerate(lines)).encode()
    out = np.empty(sum(len(t) for t in lines) + 2)
    n = _keyword_numbers(np.frombuffer(data, np.uint8), 0, len(data), 0, out)
    if n <= 0:
        return
    want = _numbers(data, np.float64)
    assert want is not None and n == want.size
    assert np.array_equal(out[:n].view(np.int64), want.view(np.int64))
