"""Bad input through the CLI (``lopoly.cli.main``, in-process): every bad asset fails alone.

One library holds two good assets and every kind of bad one; one ``lopoly build`` over it must
exit 1 and print, for each bad asset, exactly one line ``error: asset 'NAME' [stage]: cause``;
the manifest records the same; no folder is published for a failed asset and nothing is left
in OUT/.staging; the good assets still build into valid USD. What belongs to one asset's input
fails that asset alone: unreadable, truncated, empty, non-finite or absurdly large files, a
folder / FIFO / device named like a mesh, a file name that is no safe asset name, two files for
one name, and a `file =` that leaves the input folder (never read). A bad value anywhere in
assets.toml, or an unsafe asset name declared there, is a config error that refuses the run
before anything is written (exit 2, one line naming the key). Cases already covered by
tests/test_build.py (NaN OBJ, truncated ASCII-header PLY, empty STL, unknown [defaults] key)
are not repeated.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import struct

import numpy as np
import pytest

from lopoly.cli import main
from pipeline.export.usd import validate_usd
from tests.shapes import cube, icosphere, write_obj

GOOD = ("good", "good_ply", "nested", "my_model", "asset", "dash")  # the last three from unsafe file names

CONFIG = """
[defaults]
target_triangles = 40
map_resolution = 64
maps = ["normal_tangent", "normal_object", "height"]

[assets.nested]
file = "sub/nested.obj"          # inside the input folder: fine

[assets.capped]
max_input_triangles = 10         # capped.obj has 80

[assets.capped_ply]
max_input_triangles = 10         # refused from the PLY header, before loading

[assets.passwd]
file = "../../../../../../etc/passwd"

[assets.outside]
file = "../outside.obj"          # a perfectly good mesh, but outside the input folder

[assets.absolute]
file = "ABSOLUTE"

[assets.dotdot_inside]
file = "sub/../../outside.obj"

[assets.windows]
file = "..\\\\outside.obj"
"""

# name -> (stage, fragment of the cause) for every bad asset of the library
EXPECTED = {
    "folder": ("load", "not a regular file"),
    "fifo": ("load", "not a regular file"),
    "zero": ("load", "not a regular file"),
    "trunc_stl": ("load", "is truncated: its binary STL header declares 12 triangles"),
    "trunc_obj": ("load", "cannot read trunc_obj.obj"),
    "trunc_bply": ("load", "cannot read trunc_bply.ply"),
    "empty_obj": ("load", "file is empty: empty_obj.obj"),
    "empty_glb": ("load", "file is empty: empty_glb.glb"),
    "blank_obj": ("load", "mesh is empty"),
    "nan_ply": ("load", "NaN/Inf coordinates"),
    "overflow_obj": ("load", "NaN/Inf coordinates"),
    "huge_ply": ("load", "declares 4000000000 faces, over the limit of 25000000 (max_input_triangles)"),
    "huge_stl": ("load", "declares 4000000000 faces, over the limit of 25000000 (max_input_triangles)"),
    "huge_off": ("load", "declares 4000000000 faces, over the limit of 25000000 (max_input_triangles)"),
    "huge_vertices_ply": ("load", "cannot read huge_vertices_ply.ply"),
    "huge_index_obj": ("load", "cannot read huge_index_obj.obj"),
    "capped": ("load", "80 triangles exceed the limit of 10 (max_input_triangles)"),
    "capped_ply": ("load", "declares 80 faces, over the limit of 10 (max_input_triangles)"),
    "passwd": ("config", "assets.passwd.file = '../../../../../../etc/passwd' leaves the input folder"),
    "outside": ("config", "assets.outside.file = '../outside.obj' leaves the input folder"),
    "absolute": ("config", "is an absolute path"),
    "dotdot_inside": ("config", "leaves the input folder"),
    "windows": ("config", "leaves the input folder"),
    "dup": ("config", "two input files for one asset: dup.obj, dup.ply"),
}


def _binary_ply(vertices, faces, declared_vertices=None, declared_faces=None) -> bytes:
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {declared_vertices or len(vertices)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            f"element face {declared_faces or len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    body = b"".join(struct.pack("<3f", *v) for v in vertices)
    body += b"".join(struct.pack("<B3i", 3, *f) for f in faces)
    return head.encode() + body


def _binary_stl(mesh, declared=None) -> bytes:
    tri = mesh.positions[mesh.faces].astype(np.float32)
    out = b"\0" * 80 + struct.pack("<I", declared if declared is not None else len(tri))
    for t in tri:
        out += struct.pack("<3f", 0, 0, 0) + t.tobytes() + b"\0\0"
    return out


def make_library(root):
    src = root / "in"
    (src / "sub").mkdir(parents=True)
    c, ball = cube(), icosphere(1)  # 12 and 80 triangles
    write_obj(src / "good.obj", c)
    (src / "good_ply.ply").write_bytes(_binary_ply(ball.positions, ball.faces))
    write_obj(src / "sub" / "nested.obj", c)
    write_obj(root / "outside.obj", c)  # next to the input folder, never to be read
    (src / "assets.toml").write_text(CONFIG.replace("ABSOLUTE", str(root / "outside.obj")))

    (src / "folder.obj").mkdir()  # a directory named like a mesh (also what 'unreadable' can be as root)
    os.mkfifo(src / "fifo.obj")  # opening it would block forever
    os.symlink("/dev/zero", src / "zero.obj")  # reading it would never end
    (src / "trunc_stl.stl").write_bytes(_binary_stl(c)[: 84 + 50 * 5 + 17])
    text = (src / "good.obj").read_text()
    (src / "trunc_obj.obj").write_text(text[: text.index("v 0 1 1") + 4])  # cut inside a vertex line
    (src / "trunc_bply.ply").write_bytes(_binary_ply(ball.positions, ball.faces)[:-37])
    (src / "empty_obj.obj").write_bytes(b"")
    (src / "empty_glb.glb").write_bytes(b"")
    (src / "blank_obj.obj").write_text("  \n\n# nothing\n")
    p = ball.positions.copy()
    p[7, 1] = np.nan
    (src / "nan_ply.ply").write_bytes(_binary_ply(p, ball.faces))
    (src / "overflow_obj.obj").write_text("v 0 0 0\nv 1e400 0 0\nv 0 1 0\nf 1 2 3\n")
    (src / "huge_ply.ply").write_bytes(_binary_ply(c.positions, c.faces, declared_faces=4_000_000_000))
    (src / "huge_stl.stl").write_bytes(_binary_stl(c, declared=4_000_000_000))
    (src / "huge_off.off").write_text("OFF\n3 4000000000 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    (src / "huge_vertices_ply.ply").write_bytes(_binary_ply(c.positions, c.faces, declared_vertices=4_000_000_000))
    (src / "huge_index_obj.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4000000000\n")
    write_obj(src / "capped.obj", ball)
    (src / "capped_ply.ply").write_bytes(_binary_ply(ball.positions, ball.faces))
    write_obj(src / "my model.obj", c)
    write_obj(src / "...obj", c)
    write_obj(src / "-dash.obj", c)
    write_obj(src / "dup.obj", c)
    (src / "dup.ply").write_bytes(_binary_ply(c.positions, c.faces))
    return src


@contextlib.contextmanager
def deadline(seconds: int):
    """Fail instead of hanging if a blocking read (FIFO, /dev/zero) slips back in."""
    def expire(*_):
        raise TimeoutError(f"build did not finish within {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def run_cli(args):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()), deadline(300):
        code = main(args)
    return code, err.getvalue()


@pytest.fixture(scope="module")
def library_build(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_input")
    src = make_library(root)
    out = root / "out"
    code, err = run_cli(["build", str(src), "-o", str(out), "--jobs", "2", "-q"])
    manifest = json.loads((out / "manifest.json").read_text())["assets"]
    return code, err, manifest, out, root


def test_the_run_fails_but_every_good_asset_builds(library_build):
    code, err, manifest, out, _ = library_build
    assert code == 1
    assert "Traceback" not in err
    assert set(manifest) == set(EXPECTED) | set(GOOD)
    for name in GOOD:
        assert manifest[name]["status"] == "ok", manifest[name].get("error")
        assert validate_usd(out / name / f"{name}.usd") == []
    published = {p.name for p in out.iterdir() if p.is_dir() and p.name != ".staging"}
    assert published == set(GOOD)
    assert not (out / ".staging").exists() or not any((out / ".staging").iterdir())
    lines = err.strip().splitlines()
    assert all(line.startswith("error: asset '") for line in lines), lines
    assert len(lines) == len(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_each_bad_asset_is_one_clear_line(name, library_build):
    code, err, manifest, out, _ = library_build
    stage, fragment = EXPECTED[name]
    entry = manifest[name]
    assert entry["status"] == "failed"
    e = entry["error"]
    assert e["stage"] == stage and e["kind"] in ("input", "config"), e
    prefix = f"asset '{name}' [{stage}]: "
    assert e["message"].startswith(prefix) and fragment in e["message"], e["message"]
    assert "\n" not in e["message"]
    assert [line for line in err.splitlines() if line.startswith(f"error: {prefix}")] == [f"error: {e['message']}"]
    assert name not in {p.name for p in out.iterdir()}  # (out / '..' exists whatever happens)


def test_files_outside_the_input_folder_are_never_read(library_build):
    """Refused before the build: no content hash (build_key) of /etc/passwd or ../outside.obj, no hygiene."""
    *_, manifest, out, root = library_build
    for name in ("passwd", "outside", "absolute", "dotdot_inside", "windows"):
        entry = manifest[name]
        assert entry["build_key"] is None and "hygiene" not in entry, name
        assert entry["input"] == str(root / "in" / f"{name}.*")  # a placeholder, not the requested path
    assert (root / "outside.obj").is_file() and not (out / "outside").exists()


def test_failed_assets_are_retried_and_still_fail_on_the_next_run(library_build):
    """Nothing of a failed asset is cached: a second run reports the same errors, the good ones are skipped."""
    code, err, manifest, out, root = library_build
    code2, err2 = run_cli(["build", str(root / "in"), "-o", str(out), "--jobs", "2", "-q"])
    again = json.loads((out / "manifest.json").read_text())["assets"]
    assert code2 == 1 and sorted(err2.splitlines()) == sorted(err.splitlines())
    for name in GOOD:
        assert again[name]["build_key"] == manifest[name]["build_key"]


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root can read a mode-000 file")
def test_unreadable_file(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "good.obj", cube())
    write_obj(src / "locked.obj", cube())
    os.chmod(src / "locked.obj", 0)
    try:
        code, err = run_cli(["build", str(src), "-o", str(tmp_path / "out"), "-q", "--jobs", "2"])
    finally:
        os.chmod(src / "locked.obj", 0o644)
    assert code == 1
    assert err.strip().splitlines() == [line for line in err.strip().splitlines() if "asset 'locked' [load]: " in line]
    assert "Permission" in err or "permission" in err
    assert (tmp_path / "out" / "good").is_dir() and not (tmp_path / "out" / "locked").exists()


@pytest.mark.parametrize(
    "config, fragment",
    [
        ("[defaults]\nmap_resolution = 100\n", "defaults.map_resolution must be a power of two"),
        ("[defaults]\ntarget_ratio = 1.5\n", "defaults.target_ratio must be <= 1.0"),
        ("[defaults]\nfile = 'x.obj'\n", "defaults.file is not allowed"),
        ("[assets.'../x']\ntarget_triangles = 10\n", "asset name '../x' is not a safe folder name"),
        ("[assets.'/abs']\ntarget_triangles = 10\n", "asset name '/abs' is not a safe folder name"),
        ("[assets.ok]\ntarget_triangles = -5\n", "assets.ok.target_triangles must be >= 4, got -5"),
        ("[assets.ok]\ntargte_triangles = 50\n", "unknown key 'assets.ok.targte_triangles'"),
        ("[assets.ok.material]\nshininess = -1\n", "assets.ok.material.shininess must be > 0"),
        ("[assets.ok]\nmaps = ['normal_tangent']\neffects = ['normal_map', 'parallax']\n",
         "assets.ok: effect 'parallax' needs the 'height' map"),
    ],
)
def test_config_errors_refuse_the_run_before_writing(tmp_path, config, fragment):
    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "ok.obj", cube())
    (src / "assets.toml").write_text(config)
    out = tmp_path / "out"
    code, err = run_cli(["build", str(src), "-o", str(out), "-q", "--jobs", "1"])
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], lines
    assert not out.exists()  # nothing written, not even a manifest
