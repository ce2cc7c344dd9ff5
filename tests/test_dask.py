"""Serial, parallel and Dask LocalCluster builds of the same inputs give byte-identical outputs."""
import json

from pipeline.config import discover_jobs, parse_config
from pipeline.run.batch import BatchOptions, run_batch
from tests.shapes import cube, icosphere, write_obj

CONFIG = """
[defaults]
target_triangles = 200
map_resolution = 128
maps = ["normal_tangent", "normal_object", "height"]
effects = ["normal_map"]
"""


def files_of(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "manifest.json"}


def test_parallel_and_serial_builds_are_byte_identical(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "ball.obj", icosphere(4))
    write_obj(src / "box.obj", cube())
    jobs = discover_jobs(src, parse_config(CONFIG))
    run_batch(jobs, tmp_path / "serial", BatchOptions(jobs=1))
    run_batch(jobs, tmp_path / "parallel", BatchOptions(jobs=2))
    a, b = files_of(tmp_path / "serial"), files_of(tmp_path / "parallel")
    assert a.keys() == b.keys() and len(a) >= 8
    assert [k for k in a if a[k] != b[k]] == []


def test_local_cluster_matches_local_build(tmp_path):
    import distributed  # a declared dependency (dask[distributed]): missing means a broken install, not a skip

    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "ball.obj", icosphere(4))
    write_obj(src / "box.obj", cube())
    (src / "broken.obj").write_text("v 0 0 0\n")
    jobs = discover_jobs(src, parse_config(CONFIG))

    local = run_batch(jobs, tmp_path / "local", BatchOptions(jobs=1))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            remote = run_batch(jobs, tmp_path / "dask", BatchOptions(jobs=2), scheduler=client)

    assert {n: e["status"] for n, e in remote["assets"].items()} == {"ball": "ok", "box": "ok", "broken": "failed"}
    assert remote["assets"]["broken"]["error"]["message"] == local["assets"]["broken"]["error"]["message"]
    for name in ("ball", "box"):
        assert remote["assets"][name]["metrics"] == local["assets"][name]["metrics"]
    # byte-identical USD and textures
    a, b = files_of(tmp_path / "local"), files_of(tmp_path / "dask")
    assert a.keys() == b.keys() and len(a) >= 8
    assert [k for k in a if a[k] != b[k]] == []


def test_real_scheduler_and_worker_in_another_folder_build_relative_paths(tmp_path, monkeypatch):
    """`dask scheduler` and `dask worker` as separate processes started in their own folder; the
    build is given relative input and output paths from the project folder."""
    import os
    import subprocess
    import sys
    import time

    from lopoly.cli import main

    project, farm = tmp_path / "project", tmp_path / "farm"
    (project / "in").mkdir(parents=True)
    farm.mkdir()
    write_obj(project / "in" / "ball.obj", icosphere(4))
    (project / "in" / "assets.toml").write_text(CONFIG)
    address_file = farm / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(address_file)],
                              cwd=farm, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not address_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(address_file.read_text())["address"]
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
                                       "--nthreads", "1", "--no-dashboard"],
                                      cwd=farm, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        monkeypatch.chdir(project)
        assert main(["build", "in", "-o", "out", "--scheduler", address, "-q"]) == 0
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
    entry = json.loads((project / "out" / "manifest.json").read_text())["assets"]["ball"]
    assert entry["status"] == "ok" and entry["input"] == os.path.join("in", "ball.obj")
    assert (project / "out" / "ball" / "ball.usd").is_file() and not (farm / "out").exists()
