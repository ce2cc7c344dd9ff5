"""The fast binary PLY / STL readers (pipeline/mesh/readers.py) give exactly trimesh's arrays, and
refuse truncated files and lying headers with one line, before allocating what they declare."""
from __future__ import annotations

import resource
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.errors import InputError
from pipeline.mesh.load import read_mesh_file
from pipeline.mesh.readers import read_ascii_off, read_binary_ply, read_binary_stl, read_fast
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
    try:
        expected = _trimesh(path)
    except Exception:
        with pytest.raises(InputError) as err:
            read_mesh_file(path)
        assert "\n" not in str(err.value) and "b.off" in str(err.value)
    else:
        got = read_mesh_file(path)
        assert np.array_equal(got[0], expected[0]) and np.array_equal(got[1], expected[1])


def test_truncated_off_is_one_line(tmp_path):
    s = icosphere(2)
    path = _off(tmp_path / "t.off", s.positions, s.faces)
    path.write_bytes(path.read_bytes()[:len(path.read_bytes()) // 2])
    assert read_ascii_off(path) is None
    with pytest.raises(InputError, match=r"^cannot read t\.off") as err:
        read_mesh_file(path)
    assert "\n" not in str(err.value)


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
