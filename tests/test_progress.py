"""The build's progress display (pipeline/run/progress.py): the running stage and the time in it,
a stage's own bar when it reports a fraction, and log lines on non-terminal output."""
import io
import re
import time

from rich.console import Console

from pipeline import constants as C
from pipeline.config import discover_jobs, load_config
from pipeline.run import batch
from pipeline.compute import stage_progress
from pipeline.run.batch import BatchOptions, run_batch
from pipeline.run.progress import BuildProgress
from tests.shapes import icosphere, write_obj

_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def _frames(buf: io.StringIO) -> list[str]:
    return [_ANSI.sub("", line) for line in re.split(r"[\r\n]", buf.getvalue())]


def _library(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    write_obj(src / "ball.obj", icosphere(3))
    write_obj(src / "pebble.obj", icosphere(2))
    (src / "assets.toml").write_text("[defaults]\ntarget_triangles = 200\nmap_resolution = 64\n")
    return discover_jobs(src, load_config(src / "assets.toml"), None)


def test_terminal_shows_the_running_stage_with_its_elapsed_time_updated_live():
    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=120, color_system=None)
    with BuildProgress(["rock"], console=console) as p:
        p.on_event("start", "rock", None)
        p.on_event("stage", "rock", "decimate")
        time.sleep(1.3)
        p.on_event("progress", "rock", 0.4)
        time.sleep(0.4)
        p.on_event("done", "rock", {"status": "ok"})
    rows = [f for f in _frames(buf) if "rock" in f and "decimate" in f]
    seconds = [float(m.group(1)) for f in rows for m in [re.search(r"decimate .*?(\d+\.\d) s", f)] if m]
    assert len(set(seconds)) >= 3 and max(seconds) >= 1.0  # redrawn as the stage runs, the time grows
    assert seconds == sorted(seconds)
    assert any(re.search(r"decimate ━{5}─{7}\s+40% \d+\.\d s", f) for f in rows)  # the stage's own bar
    assert "ok" in _frames(buf)[-2]


def test_non_terminal_output_prints_a_line_per_stage_of_a_long_asset_in_a_real_build(tmp_path, monkeypatch):
    jobs = _library(tmp_path)
    monkeypatch.setattr(C, "STAGE_LOG_AFTER_S", 0.0)  # every asset counts as long
    buf = io.StringIO()
    with BuildProgress(jobs, console=Console(file=buf, force_terminal=False)) as p:
        manifest = run_batch(jobs, tmp_path / "out", BatchOptions(jobs=2), p.on_event)
    lines = [l for l in buf.getvalue().splitlines() if l.startswith("lopoly: ")]
    for job in jobs:
        entry = manifest["assets"][job.name]
        assert entry["status"] == "ok"
        stages = [m.group(1) for l in lines
                  for m in [re.fullmatch(rf"lopoly: {job.name}: (\w+)(, \d+\.\d s in this stage)? \(asset \d+\.\d s\)", l)] if m]
        assert stages[-1] == "ok"
        assert [s for s in stages if s not in ("start", "ok")] == list(entry["timings"])  # each stage, in order


def test_non_terminal_output_prints_nothing_for_a_short_asset_and_a_heartbeat_for_a_long_stage(monkeypatch):
    monkeypatch.setattr(C, "STAGE_LOG_AFTER_S", 0.6)
    monkeypatch.setattr(C, "STAGE_HEARTBEAT_S", 0.6)
    buf = io.StringIO()
    with BuildProgress(["a", "b"], console=Console(file=buf, force_terminal=False)) as p:
        p.on_event("start", "quick", None)
        p.on_event("stage", "quick", "load")
        p.on_event("done", "quick", {"status": "ok"})
        p.on_event("start", "slow", None)
        p.on_event("stage", "slow", "load")
        time.sleep(0.3)
        p.on_event("stage", "slow", "decimate")
        time.sleep(2.2)
        p.on_event("done", "slow", {"status": "failed", "error": {"stage": "decimate"}})
    lines = [l for l in buf.getvalue().splitlines() if l.startswith("lopoly: ")]
    assert not any("quick" in l for l in lines)
    assert re.match(r"lopoly: slow: decimate, \d\.\d s in this stage \(asset \d\.\d s\)", lines[0])  # past 0.6 s
    assert any(re.match(r"lopoly: slow: decimate, \d\.\d s in this stage", l) for l in lines[1:-1])
    assert lines[-1].startswith("lopoly: slow: FAILED [decimate] (asset 2.")


def _reporting_run_asset(job, out_root, on_stage=None, cores=None):
    on_stage("load")
    for i in range(5):
        stage_progress.report(i + 1, 5)
        time.sleep(C.STAGE_PROGRESS_INTERVAL_S * 1.2)
    return {"status": "ok", "input": str(job.input_path), "timings": {"load": 0.0}}


def test_a_stage_reporting_its_fraction_reaches_the_parent_as_progress_events(tmp_path, monkeypatch):
    jobs = _library(tmp_path)[:1]
    monkeypatch.setattr(batch, "run_asset", _reporting_run_asset)  # inherited by the forked worker
    events = []
    run_batch(jobs, tmp_path / "out", BatchOptions(jobs=1), lambda *e: events.append(e))
    fractions = [p for k, _, p in events if k == "progress"]
    assert fractions == [0.2, 0.4, 0.6, 0.8, 1.0]
    kinds = [k for k, _, _ in events]
    assert kinds.index("stage") < kinds.index("progress") and kinds[-1] == "done"
