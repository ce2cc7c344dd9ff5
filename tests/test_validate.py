"""`lopoly validate` end to end: a small good build passes, every corruption of it is caught by name.

The library (built once per test session with the real pipeline, cached under pytest's basetemp
so tests/test_detectors.py reuses it):

- blob: a bumpy sphere (5k triangles -> 500), reflective (a cube map is baked), shadows;
- box: a cube with rippled faces and hard edges (-> 400), normal map only (shadows supported by
  the scene's key light but not asked for: the effect selection skips them);
- tile: a slab with a bumpy, rippled top (-> 100), height map + parallax + shadows.

Maps at 256² (tile 512²). The broken builds come from scripts/make_broken_builds.py; each
corruption is judged on one asset it applies to (the one listed in CASES), sharing one renderer.
"""
from __future__ import annotations

import importlib.util
import os
import json
import time
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import ConfigError
from pipeline.mesh import Mesh
from tests.shapes import icosphere, write_obj
from validator.thresholds import ValidateConfig, ViewSpec, as_config, parse_validate_table

ROOT = Path(__file__).resolve().parents[1]

LIBRARY_TOML = """
[defaults]
map_resolution = 256
uv_padding = 4
maps = ["normal_tangent", "normal_object"]
effects = ["normal_map"]

[assets.blob]
target_triangles = 500
effects = ["normal_map", "shadows", "reflection"]
[assets.blob.material]
diffuse = [0.55, 0.35, 0.25]
specular = [0.3, 0.3, 0.3]
shininess = 60.0
reflectivity = 0.4

[assets.box]
target_triangles = 400
crease_angle = 40.0
[assets.box.material]
diffuse = [0.35, 0.45, 0.6]

[assets.tile]
# Few triangles: parallax and the height-map detectors need the relief in the maps on a nearly flat
# lo-poly (README: parallax needs a flat carrier), which the collapse at a fixed diagonal no longer
# gives at 600 triangles (it follows the bumps).
target_triangles = 100
map_resolution = 512
maps = ["normal_tangent", "normal_object", "height"]
effects = ["normal_map", "parallax", "shadows"]
[assets.tile.material]
diffuse = [0.6, 0.5, 0.35]
"""


def blob_mesh() -> Mesh:
    s = icosphere(4)
    d = s.positions / np.linalg.norm(s.positions, axis=1, keepdims=True)
    r = (1 + 0.06 * np.sin(7 * d[:, 0] + 1) * np.sin(6 * d[:, 1]) * np.cos(5 * d[:, 2])
         + 0.04 * np.sin(13 * d[:, 1] + 2 * d[:, 0]))
    return Mesh(d * r[:, None] + np.array([0.0, 1.0, 0.0]), s.faces)


def box_mesh(n: int = 40) -> Mesh:
    """Cube [-0.5, 0.5]^3 (raised to stand on y = 0), each face an n x n grid rippled along its normal."""
    pts, faces = [], []
    u = np.linspace(-0.5, 0.5, n + 1)
    U, V = np.meshgrid(u, u, indexing="ij")
    for axis in range(3):
        for s in (-1.0, 1.0):
            P = np.zeros(U.shape + (3,))
            a1, a2 = (axis + 1) % 3, (axis + 2) % 3
            P[..., a1], P[..., a2] = U, V
            ripple = (0.02 * np.sin(9 * U) * np.cos(7 * V) + 0.012 * np.sin(31 * U + 3 * V) * np.sin(27 * V))
            P[..., axis] = s * (0.5 + ripple * (0.25 - U ** 2) * (0.25 - V ** 2) * 16)
            idx = len(pts) + np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
            pts.extend(P.reshape(-1, 3))
            a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
            f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
            faces.extend(f if s > 0 else f[:, ::-1])
    P, F = np.array(pts), np.array(faces)
    key, inv = np.unique(np.round(P, 9), axis=0, return_inverse=True)
    m = Mesh(key + np.array([0.0, 0.5, 0.0]), inv.reshape(-1)[F])
    tri = m.positions[m.faces]
    out = np.einsum("ij,ij->i", tri.mean(1) - (0, 0.5, 0), np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    return m if (out > 0).mean() > 0.5 else Mesh(m.positions, m.faces[:, ::-1])


def tile_mesh(n: int = 128) -> Mesh:
    """Slab [-1, 1] x [0, ~0.2] x [-1, 1] whose top is a smooth bump field with ripples, fading at the rim."""
    x = np.linspace(-1, 1, n + 1)
    X, Z = np.meshgrid(x, x, indexing="ij")

    def window(t):
        w = np.clip((0.9 - np.abs(t)) / 0.25, 0, 1)
        return w * w * (3 - 2 * w)

    Y = 0.15 + (0.05 * np.sin(5 * X) * np.sin(4 * Z) + 0.012 * np.sin(23 * X + 4 * Z) * np.cos(19 * Z)) * window(X) * window(Z)
    N = (n + 1) ** 2
    top = np.stack([X, Y, Z], -1).reshape(-1, 3)
    bottom = np.stack([X, np.zeros_like(X), Z], -1).reshape(-1, 3)
    idx = np.arange(N).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    ft = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])  # facing +Y
    ring = list(idx[0, :]) + list(idx[1:, -1]) + list(idx[-1, -2::-1]) + list(idx[-2:0:-1, 0])
    sides = []
    for i in range(len(ring)):
        p, q = ring[i], ring[(i + 1) % len(ring)]
        sides += [(p, q + N, q), (p, p + N, q + N)]
    return Mesh(np.concatenate([top, bottom]), np.concatenate([ft, ft[:, ::-1] + N, np.array(sides)]))


def build_library(root: Path) -> Path:
    """Build the test library into root/out (once: an existing complete build is reused)."""
    from pipeline.config import discover_jobs, load_config
    from pipeline.run.batch import BatchOptions, run_batch

    out = root / "out"
    marker = root / "built.ok"
    if marker.is_file():
        return out
    src = root / "in"
    if root.exists():
        shutil.rmtree(root)
    src.mkdir(parents=True)
    for name, make in (("blob", blob_mesh), ("box", box_mesh), ("tile", tile_mesh)):
        write_obj(src / f"{name}.obj", make())
    (src / "assets.toml").write_text(LIBRARY_TOML)
    jobs = discover_jobs(src, load_config(src / "assets.toml"))
    manifest = run_batch(jobs, out, BatchOptions(jobs=2))
    bad = {n: e.get("error") for n, e in manifest["assets"].items() if e["status"] != "ok"}
    assert not bad, bad
    marker.write_text("ok\n")
    return out


def load_broken_module():
    spec = importlib.util.spec_from_file_location("make_broken_builds", ROOT / "scripts" / "make_broken_builds.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("make_broken_builds", mod)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def good_build(tmp_path_factory) -> Path:
    return build_library(tmp_path_factory.getbasetemp() / "validate-library")


@pytest.fixture(scope="session")
def broken_builds(good_build, tmp_path_factory) -> tuple[Path, dict]:
    dest = tmp_path_factory.getbasetemp() / "validate-broken"
    index_file = dest / "index.json"
    if index_file.is_file():
        return dest, json.loads(index_file.read_text())
    mod = load_broken_module()
    return dest, mod.make_broken_builds(good_build, dest, corruptions=sorted(CASES), assets=None)


# --------------------------------------------------------------------------- the good build


@pytest.fixture(scope="module")
def clean_report(good_build, renderer, tmp_path_factory):
    from validator.validate import validate_build

    report_dir = tmp_path_factory.mktemp("report")
    return validate_build(good_build, report_dir, renderer=renderer), report_dir


def test_every_clean_asset_passes(clean_report):
    report, _ = clean_report
    failures = [f.line() for f in report.failures()]
    assert report.passed, "\n".join(failures)
    assert set(report.assets) == {"blob", "box", "tile"}
    for a in report.assets.values():
        assert a.skipped.get("image_metrics") is None  # the reference was found and rendered
        assert len(a.views) >= 3 and any(v["elevation"] <= 12 for v in a.views.values())


def test_workers_give_the_same_findings(good_build, clean_report, tmp_path):
    """Two spawned worker processes, each with its own Renderer, judge every asset exactly as one
    process does (the same findings and values), and write the same report files."""
    from validator.validate import validate_build

    report, report_dir = clean_report
    parallel = validate_build(good_build, tmp_path / "report", jobs=2)
    assert list(parallel.assets) == sorted(report.assets)
    for name, rep in report.assets.items():
        got = parallel.assets[name]
        assert got.verdict == rep.verdict and got.error is None
        assert [(f.detector, f.artifact, f.view, f.measure, f.value) for f in got.findings] == \
               [(f.detector, f.artifact, f.view, f.measure, f.value) for f in rep.findings]
        assert got.images == rep.images
    assert parallel.renderer_info == report.renderer_info
    assert sorted(p.name for p in (tmp_path / "report").rglob("*.png")) == sorted(p.name for p in report_dir.rglob("*.png"))


def test_report_files(clean_report):
    report, report_dir = clean_report
    html = (report_dir / "index.html").read_text()
    data = json.loads((report_dir / "report.json").read_text())
    assert data["passed"] is True and set(data["assets"]) == {"blob", "box", "tile"}
    for name, a in data["assets"].items():
        assert a["verdict"] == "pass" and name in html
        assert a["effects"]["used"]
        assert len(a["images"]) == 3
        for view, files in a["images"].items():
            assert set(files) == {"reference", "candidate", "flip"}
            for rel in files.values():
                assert (report_dir / rel).is_file() and rel in html
            v = a["views"][view]
            assert 0.0 <= v["flip_mean"] <= 1.0 and 0.9 < v["silhouette_iou"] <= 1.0 and v["nan_pixels"] == 0
        measures = {(f["detector"], f["artifact"]) for f in a["findings"]}
        assert ("image_metrics", "flip_error") in measures and ("silhouette", "silhouette_mismatch") in measures


def test_effects_follow_settings_material_and_scene(clean_report):
    report, _ = clean_report
    blob, box, tile = (report.assets[n].effects for n in ("blob", "box", "tile"))
    assert blob["used"] == ["normal_map", "shadows", "reflection"]  # reflective + a baked cube map
    assert tile["used"] == ["normal_map", "parallax", "shadows"]  # height map + settings ask for parallax
    assert box["used"] == ["normal_map"]  # no height map, not reflective, shadows not asked for
    assert box["skipped_supported"] == ["shadows"] and "settings.effects" in box["reasons"]["shadows"]
    cost = box["cost_ms"]
    assert cost["all_ms"] > cost["chosen_ms"] > 0 and cost["saved_ms"] == pytest.approx(cost["all_ms"] - cost["chosen_ms"])
    assert blob["cost_ms"]["saved_ms"] == 0.0  # everything supported is used
    assert "no height map" in box["reasons"]["parallax"]
    assert tile["chosen_defines"]["PARALLAX_MODE"] == "3" and box["chosen_defines"]["HAS_SHADOWS"] == "0"


# --------------------------------------------------------------------------- the broken builds

# corruption -> the asset it is judged on (each applies to it)
CASES = {
    "green_flipped": "blob",
    "tangent_sign_charts": "box",
    "crease_removed": "box",
    "faceted": "blob",
    "padding_removed": "tile",
    "nan_texels": "box",
    "faces_flipped": "blob",
    "faces_deleted": "box",
    "height_scaled": "tile",
    "uv_flipped_v": "blob",
    "texture_missing": "tile",
    "normal_srgb": "box",
    "cubemap_face_rotated": "blob",
    # USD-level (issue #16): what an engine composes, the arrays untouched
    "holes_hidden": "box",
    "mesh_scaled": "box",
    "extent_stale": "box",
    "orientation_left": "blob",
    "catmull_clark": "tile",
    "mesh_proxy": "tile",
    "mesh_invisible": "tile",
    "meters_per_unit_changed": "box",
    "up_axis_z": "tile",
    "stage_metrics_removed": "blob",
    "default_prim_cleared": "blob",
    "kind_invalid": "box",
    "texture_path_absolute": "tile",
    "time_sampled": "box",
    "parent_scaled": "tile",
    "mesh_deactivated": "blob",
    "geometry_missing": "blob",
    "material_rebound": "box",
    "normals_dropped": "tile",  # height map, parallax and displacement judged with the normals drawn
    "st_reader_renamed": "box",
    "normal_unwired": "blob",
    "normal_st_disconnected": "tile",
    "gltf_scaled": "box",  # the .glb beside the USD (issue #18)
}


@pytest.mark.parametrize("corruption", sorted(CASES))
def test_corruption_is_caught_with_the_right_artifact(broken_builds, renderer, corruption):
    from validator.validate import validate_build

    dest, index = broken_builds
    asset = CASES[corruption]
    assert corruption in index and asset in index[corruption]["assets"], index.get(corruption)
    report = validate_build(dest / corruption, only=[asset], renderer=renderer)
    a = report.assets[asset]
    got = {f.artifact for f in a.failed_findings}
    assert a.verdict == "fail"
    for artifact in index[corruption]["expected"]:
        assert artifact in got, f"{corruption} on {asset}: expected {artifact}, got {sorted(got)}"
    assert "detector_error" not in got


def test_cli_validate_prints_one_line_per_failure(broken_builds, good_build, capsys, tmp_path):
    from lopoly.cli import main

    dest, _ = broken_builds
    code = main(["validate", str(dest / "green_flipped"), "--only", "blob", "--report", str(tmp_path / "r"), "-q"])
    lines = capsys.readouterr().out.splitlines()
    assert code == 1 and lines
    assert all(l.startswith("FAIL blob view=") and "artifact=" in l for l in lines)
    assert any("artifact=inverted_green_channel" in l for l in lines)
    # a render failure names its view (which view crosses the FLIP bound depends on the lo-poly)
    assert any(l.startswith("FAIL blob view=") and "view=-" not in l and "artifact=flip_error" in l for l in lines)
    assert (tmp_path / "r" / "index.html").is_file()
    assert main(["validate", str(good_build), "--only", "box", "-q"]) == 0
    assert capsys.readouterr().out == ""


def test_unreadable_map_files_are_findings_not_crashes(good_build, renderer, tmp_path):
    from validator.validate import validate_build

    out = tmp_path / "out"
    shutil.copytree(good_build, out)
    png = out / "tile" / "tile_normal.png"
    png.write_bytes(png.read_bytes()[:2000])  # truncated
    report = validate_build(out, only=["tile"], renderer=renderer)
    arts = {f.artifact for f in report.assets["tile"].failed_findings}
    assert arts and not report.passed
    assert report.assets["tile"].error is None or "Traceback" not in report.assets["tile"].error


def test_unbuilt_and_unreadable_assets_fail(good_build, renderer, tmp_path):
    from validator.validate import validate_build

    out = tmp_path / "out"
    shutil.copytree(good_build, out)
    m = json.loads((out / "manifest.json").read_text())
    m["assets"]["ghost"] = {"status": "failed", "error": {"message": "asset 'ghost' [load]: boom"}}
    for key in ("input", "input_absolute", "input_from_manifest"):  # the hi-poly is gone, however named
        m["assets"]["box"][key] = str(tmp_path / "nowhere.obj")
    (out / "manifest.json").write_text(json.dumps(m))
    (out / "blob" / "blob.usd").write_bytes(b"not a usd file")
    report = validate_build(out, only=["ghost", "box", "blob"], renderer=renderer)
    arts = {n: {f.artifact for f in a.failed_findings} for n, a in report.assets.items()}
    assert arts["ghost"] == {"not_built"}
    assert "reference_missing" in arts["box"]
    assert arts["blob"] == {"unreadable_usd"}
    assert not report.passed


# --------------------------------------------------------------------------- config


def test_validate_table_is_checked_strictly(tmp_path):
    cfg = parse_validate_table({"size": 256, "flip_mean_max": 0.2, "disabled_detectors": ["parallax"],
                                "views": [{"name": "a", "azimuth": 0, "elevation": 30},
                                          {"name": "b", "azimuth": 120, "elevation": 60},
                                          {"name": "c", "azimuth": 240, "elevation": 4}]})
    assert cfg.size == 256 and cfg.image_metrics.flip_mean_max == 0.2 and cfg.views[2] == ViewSpec("c", 240.0, 4.0)
    for bad in ({"sise": 512}, {"size": "512"}, {"size": 10}, {"flip_mean_max": True}, {"pcf_kernel": 4},
                {"disabled_detectors": ["nope"]}, {"views": [{"name": "a", "azimuth": 0, "elevation": 30}]},
                {"views": [{"name": n, "azimuth": 0, "elevation": 30} for n in "abc"]},  # none grazing
                {"parallax_mode": "relief"}, {"height_rel_median_max": 0.5, "height_rel_p90_max": 0.1}):
        with pytest.raises(ConfigError):
            parse_validate_table(bad)
    toml = tmp_path / "v.toml"
    toml.write_text("[defaults]\nx = 1\n[validate]\nnormal_bad_deg = 30.0\n")
    assert as_config(toml).shading_normals.normal_bad_deg == 30.0  # other tables belong to other tools
    toml.write_text("[validate]\nnormal_bad_dg = 30.0\n")
    with pytest.raises(ConfigError, match="normal_bad_dg"):
        as_config(toml)
    assert as_config(None) == ValidateConfig()
    # the table is flat: every key a config writes (as_dict) reads back to the same config
    assert parse_validate_table(ValidateConfig().as_dict()) == ValidateConfig()


def test_magma_palette_is_matplotlibs_and_kept_for_fresh_processes(tmp_path, monkeypatch):
    """The report's FLIP images: magma() colours exactly as matplotlib's colormap does; the palette
    is kept in the cache folder, and a fresh process colours from it without importing matplotlib."""
    import subprocess

    from matplotlib import colormaps

    from validator import metrics

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    metrics.magma_lut.cache_clear()
    try:
        v = np.random.default_rng(0).random((32, 48)).astype(np.float32)
        v[0, :3] = (0.0, 1.0, np.nan)
        want = colormaps["magma"](np.clip(np.nan_to_num(v), 0.0, 1.0))[..., :3].astype(np.float32)
        assert np.array_equal(metrics.magma(v), want)
        assert (tmp_path / "lopoly" / "validate" / metrics.MAGMA_LUT_FILE).is_file()
    finally:
        metrics.magma_lut.cache_clear()
    code = ("import sys, numpy as np; from validator.metrics import magma; c = magma(np.linspace(0, 1, 9)[None]); "
            "assert 'matplotlib' not in sys.modules; print(repr(c.tobytes()))")
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "XDG_CACHE_HOME": str(tmp_path)},
                         capture_output=True, text=True, check=True).stdout
    assert eval(out) == metrics.magma(np.linspace(0, 1, 9)[None]).tobytes()


def test_workers_take_the_largest_hi_poly_first_ties_by_name():
    """validate.most_triangles_first: the workers' order, most hi-poly triangles first, ties (and entries
    without a count, e.g. a failed build) by name."""
    from validator.validate import most_triangles_first

    entries = {"b": {"triangles": {"input": 10}}, "a": {"triangles": {"input": 10}}, "z": {"triangles": {"input": 500}},
               "failed": {"status": "failed"}, "c": {"triangles": {"input": None}}, "m": {"triangles": {"input": 60}}}
    assert most_triangles_first(entries) == ["z", "m", "a", "b", "c", "failed"]


def test_spare_core_gives_the_same_findings(good_build, clean_report, tmp_path, monkeypatch):
    """FLIP on the spare core's helper process (validate_build(spare_core=True), the command
    line's way) judges every asset exactly as FLIP in this process does: the same findings,
    values and report images."""
    from validator import spare_core
    from validator.validate import validate_build

    monkeypatch.setattr(spare_core, "spare_core_free", lambda workers: True)  # whatever this machine has
    submitted = []
    real_submit = spare_core.SpareCore.submit
    monkeypatch.setattr(spare_core.SpareCore, "submit",
                        lambda self, fn, *args: submitted.append(fn.__name__) or real_submit(self, fn, *args))
    report, report_dir = clean_report
    helped = validate_build(good_build, tmp_path / "report", spare_core=True)
    assert submitted and set(submitted) == {"flip_map"}
    for name, rep in report.assets.items():
        got = helped.assets[name]
        assert got.verdict == rep.verdict and got.error is None
        assert [(f.detector, f.artifact, f.view, f.measure, f.value) for f in got.findings] == \
               [(f.detector, f.artifact, f.view, f.measure, f.value) for f in rep.findings]
        for png in (report_dir / name).glob("*_flip.png"):
            assert (tmp_path / "report" / name / png.name).read_bytes() == png.read_bytes()


def _exit_in_helper(parent_pid: int) -> int:
    """os._exit in any process but ``parent_pid`` (a helper that dies); the pid where it returns."""
    if os.getpid() != parent_pid:
        os._exit(3)
    return os.getpid()


def test_spare_core_computes_in_another_process_and_here_when_it_dies():
    """SpareCore: a call's value comes from the helper process (another pid, the same array); a
    helper that dies only moves the call, and every later one, into this process."""
    from validator.metrics import flip_map
    from validator.spare_core import Inline, SpareCore

    rng = np.random.default_rng(3)
    ref = rng.random((40, 56, 3), dtype=np.float32)
    cand = np.clip(ref + rng.normal(0.0, 0.05, ref.shape).astype(np.float32), 0.0, 1.0)
    with SpareCore() as helper:
        assert helper.submit(os.getpid).value() != os.getpid()
        assert np.array_equal(helper.submit(flip_map, ref, cand).value(), flip_map(ref, cand))
        assert helper.submit(_exit_in_helper, os.getpid()).value() == os.getpid()  # died there: made here
        assert helper.submit(os.getpid).value() == os.getpid()  # the pool is broken: here from now on
    assert Inline().submit(flip_map, ref, cand).value().shape == (40, 56)


def test_reference_cache_round_trip_and_unfinished_folder(tmp_path):
    """load_reference's cache: the second load is the cached one, every array equal to the built
    one's and read-only; a folder without its meta file (a writer stopped midway) is rebuilt; the
    single-file entries of earlier cache versions go."""
    from validator.inputs import REFERENCE_META, load_reference

    mesh = icosphere(2)
    write_obj(tmp_path / "ball.obj", mesh)
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "0123456789abcdef0123456789abcdef.npz").write_bytes(b"an entry of cache version 5")
    built = load_reference(tmp_path / "ball.obj", "Y", 30.0, cache_dir=str(cache))
    assert not list(cache.glob("*.npz"))
    again = load_reference(tmp_path / "ball.obj", "Y", 30.0, cache_dir=str(cache))
    assert not built.cached and again.cached
    for name in ("positions", "faces", "corner_normals"):
        assert np.array_equal(getattr(again, name), getattr(built, name))
        assert not getattr(again, name).flags.writeable
    for name in ("positions", "normals", "indices"):
        assert np.array_equal(getattr(again.render, name), getattr(built.render, name))
    assert again.render.translate == built.render.translate
    assert (again.boundary_length, again.non_manifold, again.textured) == \
           (built.boundary_length, built.non_manifold, built.textured)
    (folder,) = [p for p in cache.iterdir() if p.is_dir()]
    (folder / REFERENCE_META).unlink()
    rebuilt = load_reference(tmp_path / "ball.obj", "Y", 30.0, cache_dir=str(cache))
    assert not rebuilt.cached and np.array_equal(rebuilt.corner_normals, built.corner_normals)
    assert (folder / REFERENCE_META).is_file() and not [p for p in cache.iterdir() if p.name.startswith(".")]


def test_drawing_order_keeps_every_triangle_in_its_part_and_the_image(renderer):
    """inputs.in_drawing_order: the same triangles (each part's own, corners in their order), now in
    Morton order of their centroids, drawn into the same image as the shuffled order they came in."""
    from tests.conftest import draw
    from validator.inputs import in_drawing_order
    from validator.scene import Camera, Effects, Light, Material, RenderMesh

    mesh = icosphere(5)
    rng = np.random.default_rng(7)
    faces = mesh.faces[rng.permutation(mesh.n_triangles)]
    n = mesh.positions / np.linalg.norm(mesh.positions, axis=1, keepdims=True)
    parts = np.array([0, 7000, faces.shape[0]])
    given = RenderMesh(positions=mesh.positions, normals=n, uvs=None, tangents=None, indices=faces, parts=parts)
    ordered = in_drawing_order(given)
    for a, b in zip(parts[:-1], parts[1:]):
        assert sorted(map(tuple, ordered.indices[a:b])) == sorted(map(tuple, given.indices[a:b]))
    p = mesh.positions[ordered.indices].mean(axis=1)
    from pipeline.compute.morton import morton_codes

    codes = morton_codes(p)
    assert all((np.diff(codes[a:b]) >= 0).all() for a, b in zip(parts[:-1], parts[1:]))
    assert not np.array_equal(ordered.indices, given.indices)
    cam = Camera(eye=(1.2, 1.6, 3.1), target=(0.0, 0.0, 0.0), fov_y_deg=40.0, near=0.5, far=10.0)
    lights = (Light(direction=(0.3, 1.0, 0.5), casts_shadows=True),)
    with renderer.ctx:  # this module's other tests made and released renderers of their own
        images = [draw(renderer, m, Material(), cam, lights, Effects(shadows=True), size=(96, 96))
                  for m in (given, ordered)]
    assert np.array_equal(images[0].color, images[1].color) and np.array_equal(images[0].depth, images[1].depth)
    assert images[0].coverage.sum() > 1000


def test_spare_core_that_cannot_start_computes_here(monkeypatch):
    """A machine where no helper process can start (the first submit fails): the SpareCore says it
    is not concurrent (no prefetch) and makes every call in this process."""
    import concurrent.futures as cf

    from validator.spare_core import SpareCore

    def refuse(self, fn, *args, **kwargs):
        raise OSError("no processes here")

    monkeypatch.setattr(cf.ProcessPoolExecutor, "submit", refuse)
    with SpareCore() as helper:
        assert not helper.concurrent
        assert helper.submit(os.getpid).value() == os.getpid()


def test_fresh_process_bench_times_each_asset_in_its_own_lopoly_validate(good_build, broken_builds, capsys):
    """`lopoly bench validate OUT --fresh N`: N wall times per asset, each from a fresh `lopoly
    validate --only NAME` process, with that process's exit code (0 clean, 1 failed)."""
    from lopoly.bench.bench_validate import fresh_process_times

    dest, _ = broken_builds
    rows = fresh_process_times(good_build, ["box"], 2)
    assert [r["asset"] for r in rows] == ["box"] and len(rows[0]["walls_s"]) == 2
    assert all(w > 0 for w in rows[0]["walls_s"]) and rows[0]["exit_codes"] == [0]
    t0 = time.perf_counter()
    idle_row = fresh_process_times(dest / "green_flipped", ["blob"], 1, idle=0.5)[0]
    elapsed = time.perf_counter() - t0
    assert idle_row["exit_codes"] == [1]
    assert 0 < idle_row["walls_s"][0] <= elapsed - 0.5 + 0.01  # the idle is slept before the run, not timed
    out = capsys.readouterr().out
    assert "fresh-process validation, 2 runs:" in out and "fresh-process validation, 1 runs each after 0.5 s idle" in out
