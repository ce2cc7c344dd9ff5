"""The batch runner's start-up: what an asset
worker imports before its first stage, the event log's timestamps, stage progress messages
(pipeline/run/batch.py, pipeline/run/events.py, pipeline/compute/stage_progress.py)."""
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

from pipeline.run import batch
from pipeline.run.events import EventLog, chain, process_launched_ago
from tests.shapes import icosphere, write_obj

ROOT = Path(__file__).resolve().parents[1]


def _write_library(folder: Path) -> Path:
    folder.mkdir()
    write_obj(folder / "ball.obj", icosphere(3))
    (folder / "assets.toml").write_text("[defaults]\ntarget_triangles = 200\nmap_resolution = 64\n")
    return folder


def test_first_stage_starts_without_numba_or_pxr(tmp_path):
    """In a fresh interpreter, an asset's first stage starts before numba and pxr are imported:
    the bake and usd stages import them when they run (and still build the asset)."""
    src = _write_library(tmp_path / "in")
    script = textwrap.dedent(f"""
        import json, sys
        from pathlib import Path
        from pipeline.config import discover_jobs, load_config
        from pipeline.run.build import run_asset
        seen = {{}}
        def on_stage(name):
            seen.setdefault(name, sorted(m for m in ("numba", "pxr", "trimesh", "pymeshlab") if m in sys.modules))
        job, = discover_jobs(Path({str(src)!r}), load_config(Path({str(src / "assets.toml")!r})), None)
        entry = run_asset(job, Path({str(tmp_path / "out")!r}), on_stage=on_stage)
        print(json.dumps({{"seen": seen, "status": entry["status"], "error": entry.get("error")}}))
    """)
    r = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout.splitlines()[-1])
    assert result["status"] == "ok", result["error"]
    first = next(iter(result["seen"]))
    assert first == "load"
    assert "numba" not in result["seen"]["load"] and "pxr" not in result["seen"]["load"]
    assert "pxr" in result["seen"]["publish"]  # imported by the usd stage, which ran


def test_event_log_of_a_real_build_orders_and_times_its_events(tmp_path):
    """`lopoly build` with LOPOLY_EVENT_LOG set writes one JSON line per event; since_launch
    grows from start to every stage to done, and the stages are the manifest's timings keys."""
    src = _write_library(tmp_path / "in")
    log = tmp_path / "events.jsonl"
    command = [sys.executable, "-m", "lopoly.cli", "build", str(src), "-o", str(tmp_path / "out"), "-q"]
    r = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600,
                       env={**os.environ, "LOPOLY_EVENT_LOG": str(log)})
    assert r.returncode == 0, r.stderr
    events = [json.loads(line) for line in log.read_text().splitlines()]
    kinds = [e["event"] for e in events]
    assert kinds[0] == "start" and kinds[-1] == "done" and events[-1]["status"] == "ok"
    times = [e["since_launch"] for e in events]
    assert times == sorted(times) and 0 < times[0]
    stages = [e["stage"] for e in events if e["event"] == "stage"]
    timings = json.loads((tmp_path / "out" / "manifest.json").read_text())["assets"]["ball"]["timings"]
    assert stages[0] == "load" and set(stages) == set(timings)
    assert all(0.0 <= e["fraction"] <= 1.0 for e in events if e["event"] == "progress")


def test_process_launched_ago_counts_the_time_before_this_module(tmp_path):
    r = subprocess.run([sys.executable, "-c", "import time; time.sleep(0.5)\n"
                        "from pipeline.run.events import process_launched_ago; print(process_launched_ago())"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert 0.5 <= float(r.stdout) < 30
    assert process_launched_ago() > 0


def test_chain_calls_every_consumer_and_skips_none(tmp_path):
    got = []
    log = EventLog(tmp_path / "e.jsonl")
    chain(lambda *a: got.append(a), None, log.on_event)("stage", "x", "load")
    assert got == [("stage", "x", "load")]
    (line,) = (tmp_path / "e.jsonl").read_text().splitlines()
    assert json.loads(line)["stage"] == "load"


def test_stage_progress_is_rate_limited_and_always_sends_the_end():
    from pipeline.compute import stage_progress

    sent = []
    stage_progress.connect(sent.append)
    try:
        for i in range(1001):
            stage_progress.report(i, 1000)
        stage_progress.report(5, 0)  # nothing to do: ignored
        stage_progress.stage_started()
        stage_progress.report(1, 4)  # a new stage's first report goes out at once
    finally:
        stage_progress.connect(None)
    stage_progress.report(1, 2)  # no sink: dropped
    assert sent[0] == 0.0 and sent[-2] == 1.0 and sent[-1] == 0.25
    assert len(sent) < 20  # 1001 reports within far less than 20 intervals
    assert sent[:-1] == sorted(sent[:-1])


def test_a_batch_after_the_callers_own_exr_writes_does_not_hang(tmp_path):
    """A script that wrote an EXR through OpenImageIO itself (OpenEXR's worker threads running)
    and then runs a batch: the forked workers write their EXR height maps and finish (before
    batch.quiesce_exr_threads, the first worker's EXR waited forever on the inherited pool)."""
    src = _write_library(tmp_path / "in")
    write_obj(src / "ball two.obj", icosphere(3))
    (src / "assets.toml").write_text('[defaults]\ntarget_triangles = 200\nmap_resolution = 64\n'
                                     'maps = ["normal_tangent", "height"]\n')
    script = textwrap.dedent(f"""
        import json, numpy as np, OpenImageIO as oiio
        from pathlib import Path
        from pipeline.config import discover_jobs, load_config
        from pipeline.run.batch import BatchOptions, run_batch
        path = {str(tmp_path / "mine.exr")!r}
        out = oiio.ImageOutput.create(path)  # ZIP scanlines over 64 rows: compressed on the pool's threads
        assert out.open(path, oiio.ImageSpec(256, 256, 3, oiio.HALF))
        assert out.write_image(np.random.default_rng(0).random((256, 256, 3), dtype=np.float32))
        out.close()
        src = Path({str(src)!r})
        jobs = discover_jobs(src, load_config(src / "assets.toml"), None)
        m = run_batch(jobs, Path({str(tmp_path / "out")!r}), BatchOptions(jobs=2))
        print(json.dumps({{n: e["status"] for n, e in m["assets"].items()}}))
    """)
    r = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)  # the hang: never ends
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[-1]) == {"ball": "ok", "ball_two": "ok"}
    assert all((tmp_path / "out" / n / f"{n}_height.exr").is_file() for n in ("ball", "ball_two"))


def test_largest_input_first_with_its_hand_made_lo_poly_and_ties_in_order(tmp_path):
    """batch.largest_first: the workers take the largest input first, counting a hand-made
    lo-poly with its hi-poly; equal sizes, missing files and refused jobs keep their order."""
    from dataclasses import replace

    from pipeline.config import AssetJob, AssetSettings

    def job(name: str, size: int | None, **kw) -> AssetJob:
        path = tmp_path / f"{name}.ply"
        if size is not None:
            path.write_bytes(b"x" * size)
        return AssetJob(name, path, AssetSettings(), **kw)

    (tmp_path / "lo.ply").write_bytes(b"x" * 250)
    with_lo = replace(job("small_hi", 100), settings=replace(AssetSettings(), low_poly="lo.ply"))
    jobs = [job("a", 200), job("gone", None), job("b", 300),
            job("refused", 10_000, error="outside the folder"), job("c", 200), with_lo]
    assert [j.name for j in batch.largest_first(jobs)] == ["small_hi", "b", "a", "c", "gone", "refused"]
