"""End to end: the CLI over a folder with good and bad inputs, worker isolation, atomic outputs."""
import faulthandler
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import pipeline.run.batch as batch
from lopoly.cli import main
from pipeline.config import AssetJob, AssetSettings, merge
from pipeline.export.usd import read_asset_usd, validate_usd
from tests.conftest import staging_leftovers
from tests.shapes import cube, icosphere, write_obj

CONFIG = """
[defaults]
target_triangles = 300
map_resolution = 256
[assets.ball]
crease_angle = 30
"""


@pytest.fixture()
def library(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "ball.obj", icosphere(4))
    write_obj(src / "box.obj", cube())
    nan_cube = cube()
    p = nan_cube.positions.copy()
    p[2, 0] = np.nan
    write_obj(src / "nan.obj", type(nan_cube)(p, nan_cube.faces))
    (src / "truncated.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\n")
    (src / "empty.stl").write_bytes(b"")
    (src / "assets.toml").write_text(CONFIG)
    return src


def run_cli(args, capsys):
    code = main(args)
    return code, capsys.readouterr().err


def test_folder_build_with_bad_inputs(library, tmp_path, capsys):
    out = tmp_path / "out"
    start = time.perf_counter()
    code, err = run_cli(["build", str(library), "-o", str(out), "--jobs", "2", "--quiet"], capsys)
    wall = time.perf_counter() - start
    assert code == 1
    manifest = json.loads((out / "manifest.json").read_text())["assets"]
    assert {n: e["status"] for n, e in manifest.items()} == {
        "ball": "ok", "box": "ok", "nan": "failed", "truncated": "failed", "empty": "failed"}
    lines = [l for l in err.splitlines() if l.startswith("error:")]
    assert len(lines) == 3
    assert any("asset 'nan' [load]" in l and "NaN/Inf" in l for l in lines)
    assert any("asset 'truncated' [load]" in l and "cannot read truncated.ply" in l for l in lines)
    assert any("asset 'empty' [load]" in l and "empty" in l for l in lines)
    # good assets are complete, valid USD; failed ones leave nothing behind
    for name in ("ball", "box"):
        usd = out / name / f"{name}.usd"
        assert validate_usd(usd) == []
        assert manifest[name]["timings"].keys() >= {"load", "decimate", "normals", "uv", "tangents", "usd"}
        assert all(isinstance(v, float) for v in manifest[name]["timings"].values())
        # seconds of stages run one after another inside the build
        assert sum(manifest[name]["timings"].values()) <= wall
    assert not (out / "nan").exists() and not (out / "truncated").exists()
    assert staging_leftovers(out) == []
    ball = read_asset_usd(out / "ball" / "ball.usd")
    assert abs(ball["face_indices"].shape[0] - 300) <= 4
    assert manifest["ball"]["settings"]["crease_angle"] == 30
    box = read_asset_usd(out / "box" / "box.usd")
    # the cube keeps its 24 split corner normals (8 positions x 3 faces)
    n = box["corner_normals"].reshape(-1, 3)
    pts = box["points"][box["face_indices"].reshape(-1)]
    assert np.unique(np.round(np.hstack([pts, n]), 5), axis=0).shape[0] == 24


def test_only_and_unknown_config_key(library, tmp_path, capsys):
    out = tmp_path / "out"
    code, _ = run_cli(["build", str(library), "-o", str(out), "--only", "box", "--quiet"], capsys)
    assert code == 0 and list(json.loads((out / "manifest.json").read_text())["assets"]) == ["box"]
    (library / "assets.toml").write_text("[defaults]\ntarget_tris = 3\n")
    code, err = run_cli(["build", str(library), "-o", str(out), "--quiet"], capsys)
    assert code == 2 and "unknown key 'defaults.target_tris'" in err


def test_failed_rebuild_keeps_previous_output(library, tmp_path, capsys):
    out = tmp_path / "out"
    assert run_cli(["build", str(library), "-o", str(out), "--only", "box", "-q"], capsys)[0] == 0
    before = (out / "box" / "box.usd").read_bytes()
    (library / "box.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    code, err = run_cli(["build", str(library), "-o", str(out), "--only", "box", "-q"], capsys)
    assert code == 1 and "asset 'box' [load]" in err
    assert (out / "box" / "box.usd").read_bytes() == before


def _job(name, tmp_path):
    path = tmp_path / f"{name}.obj"
    write_obj(path, cube())
    return AssetJob(name, path, merge(AssetSettings(), {"target_triangles": 12, "map_resolution": 64}, {}))


def test_segfault_in_worker_is_that_assets_error(tmp_path, monkeypatch):
    real = batch.run_asset

    def crashing(job, out_root, on_stage=None, cores=None):
        if job.name == "crashy":
            on_stage("decimate")
            faulthandler.disable()  # pytest's handler would print the child's stack
            os.kill(os.getpid(), signal.SIGSEGV)
        return real(job, out_root, on_stage, cores)

    monkeypatch.setattr(batch, "run_asset", crashing)
    manifest = batch.run_batch([_job("crashy", tmp_path), _job("fine", tmp_path)], tmp_path / "out", batch.BatchOptions(jobs=2))
    crash = manifest["assets"]["crashy"]
    assert crash["status"] == "failed" and crash["error"]["kind"] == "crash"
    assert crash["error"]["message"] == "asset 'crashy' [decimate]: worker process killed by SIGSEGV"
    assert manifest["assets"]["fine"]["status"] == "ok"


def test_one_worker_builds_asset_after_asset_and_a_crash_gets_a_fresh_one(tmp_path, monkeypatch):
    """jobs=1: the assets before a crash share one worker process, the crash fails only its own
    asset, and the assets after it are built by a new worker."""
    real = batch.run_asset
    pids = tmp_path / "pids"

    def recording(job, out_root, on_stage=None, cores=None):
        with open(pids, "a") as f:
            f.write(f"{job.name} {os.getpid()}\n")
        if job.name == "c_crashy":
            on_stage("uv")
            faulthandler.disable()
            os.kill(os.getpid(), signal.SIGSEGV)
        return real(job, out_root, on_stage, cores)

    monkeypatch.setattr(batch, "run_asset", recording)
    names = ["a_first", "b_second", "c_crashy", "d_after", "e_last"]
    manifest = batch.run_batch([_job(n, tmp_path) for n in names], tmp_path / "out", batch.BatchOptions(jobs=1))
    statuses = {n: manifest["assets"][n]["status"] for n in names}
    assert statuses == {"a_first": "ok", "b_second": "ok", "c_crashy": "failed", "d_after": "ok", "e_last": "ok"}
    assert manifest["assets"]["c_crashy"]["error"]["message"] == "asset 'c_crashy' [uv]: worker process killed by SIGSEGV"
    pid = dict(line.split() for line in pids.read_text().splitlines())
    assert pid["a_first"] == pid["b_second"] == pid["c_crashy"] != pid["d_after"] == pid["e_last"]
    assert os.getpid() not in {int(p) for p in pid.values()}


def test_worker_does_not_outlive_a_killed_build(tmp_path):
    """SIGKILL the process running a batch while its worker is busy: the worker (in its own
    process group, so the kill does not reach it) is gone within seconds, not left blocked."""
    import subprocess
    import sys
    import textwrap

    pid_file = tmp_path / "worker.pid"
    script = textwrap.dedent(f"""
        import os, time
        from pathlib import Path
        import pipeline.run.batch as batch
        from pipeline.config import AssetJob, AssetSettings

        def busy(job, out_root, on_stage=None, cores=None):
            Path({str(pid_file)!r}).write_text(str(os.getpid()))
            time.sleep(120)

        batch.run_asset = busy
        path = Path({str(tmp_path / "a.obj")!r})
        path.write_text("v 0 0 0\\nv 1 0 0\\nv 0 1 0\\nf 1 2 3\\n")
        batch.run_batch([AssetJob("a", path, AssetSettings())], Path({str(tmp_path / "out")!r}), batch.BatchOptions(jobs=1))
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=Path(__file__).resolve().parents[1])
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not pid_file.exists():
        time.sleep(0.05)
    time.sleep(0.2)
    worker = int(pid_file.read_text())
    proc.kill()
    proc.wait()
    def alive() -> bool:  # a zombie (state Z) waiting for init to reap it counts as gone
        try:
            return Path(f"/proc/{worker}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and alive():
        time.sleep(0.05)
    gone = not alive()
    if not gone:
        os.kill(worker, signal.SIGKILL)
    assert gone


def test_interrupted_build_stops_its_workers_and_says_so(library, tmp_path):
    """Ctrl-C (SIGINT) during a build: exit code 130 with a one-line message, no worker left,
    and the next build completes. The build runs as ``python -m lopoly.cli`` with Python's
    KeyboardInterrupt handler installed, as a terminal's foreground job has it: under a shell's
    background job (``cmd &``, nohup), which this test may run in, SIGINT starts ignored, a Python
    started so installs no handler, and the signal would be dropped (the build ending with 0)."""
    import subprocess
    import sys

    out = tmp_path / "out"
    as_foreground = ("import runpy, signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
                     "runpy.run_module('lopoly.cli', run_name='__main__', alter_sys=True)")
    cmd = [sys.executable, "-c", as_foreground, "build", str(library), "-o", str(out), "-q", "--only", "ball", "box",
           "--jobs", "1", "--force"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / ".staging").exists():
        time.sleep(0.02)
    workers = [int(p) for p in os.listdir("/proc") if p.isdigit() and _parent_of(int(p)) == proc.pid]
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1].startswith("interrupted: the manifest lists the assets finished so far")
    time.sleep(0.5)
    assert workers and all(_parent_of(w) != proc.pid for w in workers)  # killed and reaped, not orphaned
    assert subprocess.run(cmd[:-1]).returncode == 0


def _parent_of(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


def test_hung_worker_times_out(tmp_path, monkeypatch):
    monkeypatch.setattr(batch, "run_asset", lambda job, out_root, on_stage=None, cores=None: time.sleep(60))
    t = time.monotonic()
    manifest = batch.run_batch([_job("slow", tmp_path)], tmp_path / "out", batch.BatchOptions(jobs=1, timeout_s=1.0))
    assert time.monotonic() - t < 10
    assert "timed out after 1 s" in manifest["assets"]["slow"]["error"]["message"]


def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "build" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["build", "--help"])
    assert "--jobs" in capsys.readouterr().out


def test_second_run_is_a_no_op_and_touching_one_input_rebuilds_only_it(library, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["build", str(library), "-o", str(out), "--only", "box", "ball", "-q"]
    assert run_cli(args, capsys)[0] == 0
    stamp = {n: (out / n / f"{n}.usd").stat().st_mtime_ns for n in ("box", "ball")}
    assert run_cli(args, capsys)[0] == 0
    assert {n: (out / n / f"{n}.usd").stat().st_mtime_ns for n in ("box", "ball")} == stamp
    write_obj(library / "box.obj", cube(2.0))
    assert run_cli(args, capsys)[0] == 0
    assert (out / "ball" / "ball.usd").stat().st_mtime_ns == stamp["ball"]
    assert (out / "box" / "box.usd").stat().st_mtime_ns != stamp["box"]
    assert run_cli(args + ["--force"], capsys)[0] == 0
    assert (out / "ball" / "ball.usd").stat().st_mtime_ns != stamp["ball"]


def test_killed_build_leaves_no_finished_looking_asset(library, tmp_path):
    """SIGKILL the whole build mid-way, then run again: it completes and is consistent."""
    import subprocess
    import sys

    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "lopoly.cli", "build", str(library), "-o", str(out), "-q", "--only", "ball", "box", "--jobs", "1"]
    proc = subprocess.Popen(cmd, start_new_session=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / ".staging").exists():
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    # whatever is in OUT now: every asset folder holds a complete USD, or is absent
    for folder in out.iterdir():
        if folder.is_dir() and folder.name != ".staging":
            assert validate_usd(folder / f"{folder.name}.usd") == []
    assert subprocess.run(cmd).returncode == 0
    manifest = json.loads((out / "manifest.json").read_text())["assets"]
    assert manifest["ball"]["status"] == manifest["box"]["status"] == "ok"
    assert not any((out / ".staging").iterdir())


def test_hand_made_low_poly_is_baked_onto_unchanged_and_rebuilt_when_it_changes(tmp_path, capsys):
    src = tmp_path / "in"
    (src / "carriers").mkdir(parents=True)
    write_obj(src / "ball.obj", icosphere(4))
    carrier = icosphere(1, radius=1.02)  # 80 triangles: a decimation to 300 could never give this
    write_obj(src / "carriers" / "ball.obj", carrier)
    (src / "assets.toml").write_text(CONFIG + "low_poly = 'carriers/ball.obj'\n")
    out = tmp_path / "out"
    assert run_cli(["build", str(src), "-o", str(out), "-q"], capsys)[0] == 0
    entry = json.loads((out / "manifest.json").read_text())["assets"]["ball"]
    assert entry["status"] == "ok"
    assert entry["triangles"]["output"] == 80 and "decimate" not in entry["timings"]
    assert isinstance(entry["timings"].get("load_low_poly"), float)  # the carrier's load is a timed stage
    # measured like a decimation: the carrier is 2 % of the radius off the ball (diagonal 2 sqrt 3)
    h = entry["metrics"]["decimation"]["hausdorff_max"]
    assert 0.02 / (2 * 3 ** 0.5) * 0.5 < h < 0.2
    mesh = read_asset_usd(out / "ball" / "ball.usd")
    assert mesh["face_indices"].shape[0] == 80
    stamp = (out / "ball" / "ball.usd").stat().st_mtime_ns
    assert run_cli(["build", str(src), "-o", str(out), "-q"], capsys)[0] == 0
    assert (out / "ball" / "ball.usd").stat().st_mtime_ns == stamp  # unchanged: no-op
    write_obj(src / "carriers" / "ball.obj", icosphere(1, radius=1.05))
    assert run_cli(["build", str(src), "-o", str(out), "-q"], capsys)[0] == 0
    assert (out / "ball" / "ball.usd").stat().st_mtime_ns != stamp  # the lo-poly is part of the build key
    (src / "carriers" / "ball.obj").unlink()
    code, err = run_cli(["build", str(src), "-o", str(out), "-q"], capsys)
    assert code == 1 and "asset 'ball' [load_low_poly]" in err
    assert (out / "ball" / "ball.usd").is_file()  # the previous good build is kept


def test_broken_decimation_warns_and_fails_under_strict(tmp_path, capsys):
    """An asset whose own metrics show it broken is built with status 'warning', listed on stderr,
    and makes the build exit 1 only under --strict."""
    from tests.test_decimate import cube_grid

    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "cubes.obj", cube_grid())
    write_obj(src / "ball.obj", icosphere(3))
    (src / "assets.toml").write_text("[defaults]\ntarget_triangles = 100\nmap_resolution = 64\n")
    out = tmp_path / "out"
    code, err = run_cli(["build", str(src), "-o", str(out), "--quiet"], capsys)
    assert code == 0
    manifest = json.loads((out / "manifest.json").read_text())["assets"]
    assert manifest["ball"]["status"] == "ok" and manifest["ball"]["warnings"] == []
    assert manifest["cubes"]["status"] == "warning"
    assert any("Hausdorff max" in w for w in manifest["cubes"]["warnings"])
    assert (out / "cubes" / "cubes.usd").is_file()
    assert any(l.startswith("warning: asset 'cubes' [decimate_metrics]") for l in err.splitlines())
    code, err = run_cli(["build", str(src), "-o", str(out), "--quiet", "--strict"], capsys)
    assert code == 1  # up to date, not rebuilt, and still a warning
    assert any(l.startswith("error: asset 'cubes' [decimate_metrics]") for l in err.splitlines())


def test_validate_finds_the_hi_poly_from_any_folder_and_after_a_move(tmp_path, monkeypatch):
    """A build run with relative paths records its input so that the validator resolves it from
    another working folder, and from the manifest's folder after OUT and its inputs move together."""
    import shutil

    from tests.shapes import icosphere, write_obj
    from validator.inputs import load_asset

    work = tmp_path / "project"
    (work / "in").mkdir(parents=True)
    write_obj(work / "in" / "ball.obj", icosphere(3))
    monkeypatch.chdir(work)
    assert main(["build", "in", "-o", "out", "-q"]) == 0
    entry = json.loads((work / "out" / "manifest.json").read_text())["assets"]["ball"]
    assert entry["input"] == os.path.join("in", "ball.obj")
    assert entry["input_absolute"] == str(work / "in" / "ball.obj")
    assert entry["input_from_manifest"] == os.path.join("..", "in", "ball.obj")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    found = load_asset(work / "out", "ball", entry)
    assert found.hi_path == work / "in" / "ball.obj" and not found.hi_path_note
    moved = tmp_path / "moved"
    shutil.move(str(work), str(moved))  # the absolute path is gone; the manifest-relative one holds
    found = load_asset(moved / "out", "ball", entry)
    assert found.hi_path is not None and found.hi_path.resolve() == (moved / "in" / "ball.obj").resolve()
    entry_old = {k: v for k, v in entry.items() if k not in ("input_absolute", "input_from_manifest")}
    assert load_asset(moved / "out", "ball", entry_old).hi_path is not None  # old manifests: OUT/.. fallback


def test_any_file_name_builds_under_a_derived_safe_name(tmp_path):
    """Spaces, brackets, accents: each input builds under a deterministic ASCII identifier, distinct
    from every other asset's; the original name stays in the manifest and the USD assetInfo."""
    from pxr import Usd

    from pipeline.config import derive_asset_name, discover_jobs, parse_config
    from tests.shapes import cube, write_obj

    src = tmp_path / "in"
    src.mkdir()
    for stem in ("scan 02 (final)", "statue-ü", "scan_02_final", "7 seas"):
        write_obj(src / f"{stem}.obj", cube())
    jobs = discover_jobs(src, parse_config(""))
    names = {j.input_path.stem: j.name for j in jobs}
    assert names == {"scan 02 (final)": "scan_02_final_2", "statue-ü": "statue_u", "scan_02_final": "scan_02_final",
                     "7 seas": "_7_seas"}
    assert derive_asset_name("statue-ü", set()) == "statue_u" and derive_asset_name("()", set()) == "asset"
    out = tmp_path / "out"
    assert main(["build", str(src), "-o", str(out), "-q"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())["assets"]
    assert manifest["statue_u"]["source_name"] == "statue-ü" and manifest["statue_u"]["status"] == "ok"
    stage = Usd.Stage.Open(str(out / "statue_u" / "statue_u.usd"))
    model = Usd.ModelAPI(stage.GetDefaultPrim())
    assert model.GetAssetName() == "statue-ü" and model.GetAssetIdentifier().path == "./statue_u.usd"


def _write_obj_with_uvs(path, mesh, corner_uvs) -> None:
    """OBJ with one vt per face corner (so seams and overlaps are whatever corner_uvs says)."""
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.positions]
    lines += [f"vt {u:.9g} {v:.9g}" for u, v in corner_uvs.reshape(-1, 2)]
    lines += [f"f {a + 1}/{3 * i + 1} {b + 1}/{3 * i + 2} {c + 1}/{3 * i + 3}" for i, (a, b, c) in enumerate(mesh.faces)]
    path.write_text("\n".join(lines) + "\n")


def _sphere_uvs(mesh):
    """Each face's corners at their spherical angles, faces across the longitude seam moved whole
    so no triangle wraps."""
    p = mesh.positions[mesh.faces]
    u = (np.arctan2(p[..., 2], p[..., 0]) / (2 * np.pi)) % 1.0
    wrap = u.max(axis=1) - u.min(axis=1) > 0.5
    u[wrap] = np.where(u[wrap] < 0.5, u[wrap] + 1.0, u[wrap])
    # (the seam faces keep u past 1)
    v = 0.05 + 0.9 * (np.arcsin(np.clip(p[..., 1] / np.linalg.norm(p, axis=2), -1, 1)) / np.pi + 0.5)
    return np.stack([u, v], axis=2)


def test_hand_made_low_poly_keeps_its_own_uvs_and_says_what_is_odd(tmp_path, capsys):
    """A hand-made lo-poly with UVs of its own is baked onto those UVs (the USD holds them, not an
    xatlas layout), and the manifest's "uv" entry counts its overlapping texels and out-of-range
    corners; unwrap_low_poly = true unwraps it anew."""
    src = tmp_path / "in"
    (src / "carriers").mkdir(parents=True)
    write_obj(src / "ball.obj", icosphere(4))
    carrier = icosphere(2, radius=1.02)
    uvs = _sphere_uvs(carrier)
    _write_obj_with_uvs(src / "carriers" / "ball.obj", carrier, uvs)
    (src / "assets.toml").write_text(CONFIG + "low_poly = 'carriers/ball.obj'\n")
    out = tmp_path / "out"
    assert run_cli(["build", str(src), "-o", str(out), "-q"], capsys)[0] == 0
    entry = json.loads((out / "manifest.json").read_text())["assets"]["ball"]
    assert entry["status"] == "ok" and entry["uv"]["source"] == "own"
    assert entry["uv"]["out_of_range_corners"] > 0  # the seam faces moved past u = 1
    assert entry["uv"]["overlap_fraction"] < 0.01 and entry["uv"]["zero_area_faces"] == 0
    usd = read_asset_usd(out / "ball" / "ball.usd")
    # the same corners, as a set of uv triangles (the cleaning may reorder faces)
    got = np.sort(np.round(usd["corner_uvs"].reshape(-1, 6), 5), axis=0)
    assert np.allclose(got, np.sort(np.round(uvs.reshape(-1, 6), 5), axis=0), atol=2e-5)

    # mirrored: the lower half's uvs are the upper half's, so half the texels lie under two faces
    mirrored = uvs.copy()
    lower = carrier.positions[carrier.faces][..., 1].mean(axis=1) < 0
    mirrored[lower, :, 1] = 1.0 - mirrored[lower, :, 1]
    _write_obj_with_uvs(src / "carriers" / "ball.obj", carrier, mirrored)
    assert run_cli(["build", str(src), "-o", str(out), "-q"], capsys)[0] == 0
    report = json.loads((out / "manifest.json").read_text())["assets"]["ball"]["uv"]
    assert report["overlap_fraction"] > 0.5 and any("more than one face" in w for w in report["warnings"])

    (src / "assets.toml").write_text(CONFIG + "low_poly = 'carriers/ball.obj'\nunwrap_low_poly = true\n")
    assert run_cli(["build", str(src), "-o", str(out), "-q"], capsys)[0] == 0
    entry = json.loads((out / "manifest.json").read_text())["assets"]["ball"]
    assert "uv" not in entry  # xatlas's layout, as for a decimated lo-poly


def _write_obj_with_normals(path, mesh, corner_normals) -> None:
    """OBJ with one vn per face corner (so the file says which corners share a normal)."""
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.positions]
    lines += [f"vn {x:.7f} {y:.7f} {z:.7f}" for x, y, z in corner_normals.reshape(-1, 3)]
    lines += [f"f {a + 1}//{3 * i + 1} {b + 1}//{3 * i + 2} {c + 1}//{3 * i + 3}" for i, (a, b, c) in enumerate(mesh.faces)]
    path.write_text("\n".join(lines) + "\n")


def test_hand_made_low_poly_keeps_its_own_normals(tmp_path, capsys):
    """A hand-made lo-poly whose file gives normals is shaded with them (USD corner normals = the file's),
    hard only where the file splits them; keep_low_poly_normals = false splits at the crease angle instead.
    The carrier's normals are the sphere's (smooth everywhere) except on the faces above y = 0.6, which the
    file gives their flat face normal (a faceted cap, split from its neighbours)."""
    src = tmp_path / "in"
    (src / "carriers").mkdir(parents=True)
    write_obj(src / "ball.obj", icosphere(4))
    carrier = icosphere(2, radius=1.02)
    p = carrier.positions[carrier.faces]
    given = p / np.linalg.norm(p, axis=2, keepdims=True)
    cap = p[..., 1].mean(axis=1) > 0.6
    flat = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    given[cap] = (flat / np.linalg.norm(flat, axis=1, keepdims=True))[cap][:, None, :]
    _write_obj_with_normals(src / "carriers" / "ball.obj", carrier, given)
    config = CONFIG.replace("crease_angle = 30", "crease_angle = 5")  # below the carrier's dihedral angles
    (src / "assets.toml").write_text(config + "low_poly = 'carriers/ball.obj'\n")
    out = tmp_path / "out"
    assert run_cli(["build", str(src), "-o", str(out), "-q"], capsys)[0] == 0
    entry = json.loads((out / "manifest.json").read_text())["assets"]["ball"]
    assert entry["status"] == "ok" and entry["metrics"]["normals_source"] == "file"
    cap_faces = int(cap.sum())
    usd = read_asset_usd(out / "ball" / "ball.usd")
    got = np.sort(np.round(usd["corner_normals"].reshape(-1, 9), 4), axis=0)  # faces may be reordered
    assert np.allclose(got, np.sort(np.round(given.reshape(-1, 9), 4), axis=0), atol=2e-4)
    # the hard edges are the cap's rim: edges with exactly one cap face, and the cap's own (flat per face) edges
    from pipeline.mesh.topology import edge_topology

    topo = edge_topology(carrier.faces)
    per_edge = np.zeros(topo.edges.shape[0], int)
    np.add.at(per_edge, topo.face_edges[cap].reshape(-1), 1)
    assert entry["metrics"]["hard_edges"] == int((per_edge > 0).sum()) and cap_faces > 0

    (src / "assets.toml").write_text(config + "low_poly = 'carriers/ball.obj'\nkeep_low_poly_normals = false\n")
    assert run_cli(["build", str(src), "-o", str(out), "-q"], capsys)[0] == 0
    entry = json.loads((out / "manifest.json").read_text())["assets"]["ball"]
    assert entry["metrics"]["normals_source"] == "crease_angle"
    assert entry["metrics"]["hard_edges"] == topo.edges.shape[0]  # every edge bends by more than 5 degrees


def test_console_entry_ends_with_mains_code_and_every_line_written(library, tmp_path):
    """``python -m lopoly.cli`` (lopoly.cli.run: main(), then os._exit without the interpreter's
    teardown): the exit code is main()'s, what main() printed reaches the pipe whole, and the
    manifest is complete."""
    import json
    import subprocess
    import sys

    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "lopoly.cli", "build", str(library), "-o", str(out), "--only", "ball", "nan", "--jobs", "1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1  # the nan asset fails, the ball builds
    assert r.stderr.splitlines()[-1] == f"manifest: {out / 'manifest.json'}"  # the summary's last line
    assert [line for line in r.stderr.splitlines() if line.startswith("error:")] == [
        line for line in r.stderr.splitlines() if line.startswith("error: asset 'nan'")]
    assert {n: e["status"] for n, e in json.loads((out / "manifest.json").read_text())["assets"].items()} == {
        "ball": "ok", "nan": "failed"}
    missing = subprocess.run([sys.executable, "-m", "lopoly.cli", "validate", str(tmp_path / "nowhere")],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2
    assert missing.stderr.strip() == f"error: {tmp_path / 'nowhere'} has no manifest.json (not a lopoly build output)"
