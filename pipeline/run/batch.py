"""Run many assets: N long-lived worker processes, each building one asset at a time, and the manifest.

A worker process isolates native crashes (xatlas and pymeshlab can segfault on
degenerate input): a worker that dies becomes the error of the asset it was
building, a fresh worker takes its place, and the batch goes on. Workers live for
the whole batch, so each imports its libraries and loads its compiled kernels once,
not once per asset. The manifest is rewritten atomically after every finished asset, so a
killed build leaves a manifest that describes exactly what is on disk.
"""
from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import pickle
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .. import __version__
from ..compute.allocator import keep_freed_memory
from ..config import AssetJob
from ..export.fileutil import current_umask
from .build import STAGING_DIR, run_asset

MANIFEST = "manifest.json"
# Manifest statuses of an asset whose output folder is complete ("warning": built, but its own
# metrics show a defect; see build.run_asset). Anything else is "failed".
BUILT_STATUSES = ("ok", "warning")
DEFAULT_ASSET_TIMEOUT_S = 3600.0


@dataclass
class _Slot:
    """A worker process of _run_local and the asset it is building (None while idle)."""

    proc: mp.Process
    conn: object  # the parent's end of the duplex pipe
    job: AssetJob | None = None
    started: float = 0.0
    stage: str = "start"


@dataclass(frozen=True)
class BatchOptions:
    jobs: int = max(1, os.cpu_count() or 1)  # assets built at once, one worker process each
    timeout_s: float = DEFAULT_ASSET_TIMEOUT_S  # a worker running longer is killed and fails its asset
    force: bool = False  # rebuild even when the asset's build key is unchanged


def build_key(job: AssetJob) -> str | None:
    """Content hash of what decides an asset's output: input bytes, effective settings, tool version.

    None when the input cannot be read (the build then reports the error), and for a job
    discover_jobs refused (its input may lie outside the input folder: never read it).
    """
    if job.error is not None or not Path(job.input_path).is_file():
        return None  # not a regular file: hashing a FIFO or a link to /dev/zero would never return
    h = hashlib.sha256()
    low_poly = job.low_poly_path()
    if low_poly is not None and not low_poly.is_file():
        return None
    try:
        for path in (job.input_path,) if low_poly is None else (job.input_path, low_poly):
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            h.update(b"\0end-of-file\0")
    except OSError:
        return None
    settings = job.settings.as_dict()
    settings.pop("file", None)  # the name of a file is not its content
    settings.pop("low_poly", None)
    h.update(json.dumps(settings, sort_keys=True).encode())
    h.update(__version__.encode())
    return h.hexdigest()


def is_up_to_date(entry: dict | None, key: str | None, out_root: Path, name: str) -> bool:
    """The manifest's build of ``name`` has this build key and its USD (and its .glb files and
    geometry layer, when the entry names them: LOD0's ``gltf``, each LOD's ``files``) are still there."""
    glb = entry.get("gltf") if isinstance(entry, dict) else None
    lods = entry.get("lods") if isinstance(entry, dict) else None
    lod_files = [f for lod in lods if isinstance(lod, dict) and isinstance(lod.get("files"), dict)
                 for f in lod["files"].values()] if isinstance(lods, list) else []
    return (
        key is not None
        and entry is not None
        and entry.get("status") in BUILT_STATUSES
        and entry.get("build_key") == key
        and (out_root / entry.get("output", f"{name}/{name}.usd")).is_file()
        and (not isinstance(glb, dict) or (out_root / str(glb.get("file", ""))).is_file())
        and all((out_root / str(f)).is_file() for f in lod_files)
    )


def write_json_atomically(path: Path, data: dict) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2, sort_keys=True)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes 0600; published files are world-readable
    os.replace(tmp, path)


def largest_first(jobs: list[AssetJob]) -> list[AssetJob]:
    """``jobs`` in the order the workers take them: the largest input first, by the size on disk
    of the hi-poly file and a hand-made lo-poly (ties, and files that cannot be read, keep their
    order). Each worker takes the next job when it frees up, so a large asset taken last would
    run alone at the end while the other workers idle (longest-processing-time-first
    scheduling; the input's size is the estimate of its build time that needs no reading)."""

    def size(job: AssetJob) -> int:
        total = 0
        for path in (job.input_path, job.low_poly_path()) if job.error is None else ():
            try:
                total += path.stat().st_size if path is not None else 0
            except OSError:
                pass
        return total

    return sorted(jobs, key=size, reverse=True)


def read_manifest(out_root: Path) -> dict:
    path = out_root / MANIFEST
    if path.is_file():
        try:
            return json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            pass
    return {"tool": "lopoly", "version": __version__, "assets": {}}


def remove_stale_staging(out_root: Path) -> None:
    """Staging folders left by a killed build are never finished assets: delete them."""
    staging = out_root / STAGING_DIR
    if staging.is_dir():
        for child in staging.iterdir():
            shutil.rmtree(child, ignore_errors=True)


def cores_per_asset(jobs: int) -> int:
    """Cores each of ``jobs`` concurrent assets may use, so the machine is not oversubscribed."""
    return max(1, (os.cpu_count() or 1) // max(1, jobs))


def _worker(conn, parent_ends: list, out_root: Path, cores: int) -> None:
    """Child process: build the jobs the parent sends (None: stop), one at a time, reporting
    each one's stages, stage progress and final entry through the pipe.

    parent_ends: the parent's ends of every worker's pipe, inherited through fork; closed here
    at once, so that only the parent holds them and a parent that is gone reads as EOF. The
    worker is also killed when the parent dies (Linux), so it never outlives its build.

    Pipe sends are synchronous, so the last stage reported before a native crash
    has reached the parent and the crash is blamed on the right asset and stage.
    """
    import threading

    from ..compute import stage_progress

    parent = os.getppid()
    for end in parent_ends:
        end.close()
    os.setpgrp()  # own process group: a timeout kills the worker and any query processes it started
    _die_with_parent(parent)
    keep_freed_memory()
    lock = threading.Lock()  # a stage may report progress from its own threads

    def send(message) -> None:
        with lock:
            conn.send(message)

    def on_stage(name: str) -> None:
        stage_progress.stage_started()
        send(("stage", name))

    stage_progress.connect(lambda fraction: send(("progress", fraction)))
    while True:
        try:
            job = conn.recv()
        except EOFError:  # the parent is gone
            break
        if job is None:
            break
        send(("done", run_asset(job, out_root, on_stage=on_stage, cores=cores)))
    stage_progress.connect(None)
    conn.close()


def _die_with_parent(parent: int) -> None:
    """Ask Linux to SIGKILL this process when its parent dies (prctl PR_SET_PDEATHSIG); exit now
    if the parent is already gone. Nothing happens where prctl is missing."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:
        os._exit(1)


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _kill_group(pid: int) -> None:
    """SIGKILL a worker's process group (the worker and the query processes it started)."""
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _crash_entry(job: AssetJob, exitcode: int | None, stage: str, why: str | None = None) -> dict:
    if why is None:
        if exitcode is not None and exitcode < 0:
            try:
                why = f"worker process killed by {signal.Signals(-exitcode).name}"
            except ValueError:
                why = f"worker process killed by signal {-exitcode}"
        else:
            why = f"worker process exited with code {exitcode} before reporting"
    return {
        "status": "failed",
        "input": str(job.input_path),
        "input_absolute": os.path.abspath(job.input_path),
        "tool_version": __version__,
        "settings": job.settings.as_dict(),
        "error": {"kind": "crash", "stage": stage, "message": f"asset '{job.name}' [{stage}]: {why}"},
    }


def run_isolated_subprocess(job: AssetJob, out_root: Path, timeout_s: float) -> dict:
    """Build one asset in a fresh interpreter (``python -m pipeline.run.worker``) and return its entry.

    Used for Dask tasks: dask worker processes are daemonic and may not fork
    multiprocessing children, and a segfault must kill this child, not the worker.
    """
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.run.worker"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        start_new_session=True,  # its own process group, killed whole on timeout
    )
    try:
        out, _ = proc.communicate(pickle.dumps((job, str(out_root))), timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        return _crash_entry(job, None, _last_stage(out), f"timed out after {timeout_s:.0f} s")
    for line in reversed(out.decode(errors="replace").splitlines()):
        if line.startswith("done "):
            return json.loads(line[5:])
    return _crash_entry(job, proc.returncode, _last_stage(out))


def _last_stage(out: bytes) -> str:
    stages = [l[6:] for l in out.decode(errors="replace").splitlines() if l.startswith("stage ")]
    return stages[-1] if stages else "start"


def run_batch(
    jobs: list[AssetJob],
    out_root: Path,
    options: BatchOptions = BatchOptions(),
    on_event: Callable[[str, str, object], None] | None = None,
    scheduler=None,
) -> dict:
    """Build every job; return the manifest (also written to out_root/manifest.json).

    on_event(kind, asset, payload) is called in this process for "start", "stage"
    (payload: stage name), "progress" (payload: the running stage's fraction done, 0..1, from
    a stage that reports it; local workers only), "skipped" and "done" (payload: the asset's
    manifest entry).
    scheduler: None for local worker processes, or a Dask scheduler address
    ("tcp://host:8786") / ``distributed.Client``; out_root must then be on a file
    system every Dask worker sees at the same path.
    """
    out_root = Path(out_root).resolve()
    out_root.mkdir(parents=True, exist_ok=True)
    manifest = read_manifest(out_root)
    manifest.update(tool="lopoly", version=__version__)
    notify = on_event or (lambda *a: None)
    remove_stale_staging(out_root)
    keys = {job.name: build_key(job) for job in jobs}
    pending = []
    for job in jobs:
        if not options.force and is_up_to_date(manifest["assets"].get(job.name), keys[job.name], out_root, job.name):
            notify("skipped", job.name, manifest["assets"][job.name])
        else:
            pending.append(job)
    pending = largest_first(pending)

    def finish(name: str, entry: dict) -> None:
        entry["build_key"] = keys[name]
        manifest["assets"][name] = entry
        manifest["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        write_json_atomically(out_root / MANIFEST, manifest)
        notify("done", name, entry)

    if scheduler is not None:
        _run_on_dask(pending, out_root, options, scheduler, notify, finish)
    else:
        _run_local(pending, out_root, options, notify, finish)
    write_json_atomically(out_root / MANIFEST, manifest)
    return manifest


def _run_on_dask(pending, out_root, options, scheduler, notify, finish) -> None:
    """One Dask task per asset; each task isolates its asset in a child interpreter."""
    from distributed import Client, as_completed

    from dataclasses import replace

    from .build import input_record

    own_client = not isinstance(scheduler, Client)
    client = Client(scheduler) if own_client else scheduler
    try:
        submitted = []
        for job in pending:
            # a worker runs in its own folder: it gets absolute paths (out_root is resolved already),
            # and the manifest still records the input as given
            remote = replace(job, input_path=Path(os.path.abspath(job.input_path)))
            future = client.submit(run_isolated_subprocess, remote, out_root, options.timeout_s, pure=False,
                                   key=f"lopoly-{job.name}-{uuid.uuid4().hex[:8]}")
            submitted.append((future, job))
            notify("start", job.name, None)
        job_of = {future.key: job for future, job in submitted}
        for future in as_completed([future for future, _ in submitted]):
            job = job_of[future.key]
            try:
                entry = future.result()
            except Exception as exc:  # the task itself failed (worker lost, serialisation...)
                entry = _crash_entry(job, None, "start", f"dask task failed: {type(exc).__name__}: {exc}")
            entry.update(input_record(job.input_path, out_root))
            finish(job.name, entry)
    finally:
        if own_client:
            client.close()


def _run_local(pending, out_root, options, notify, finish) -> None:
    """min(jobs, assets) long-lived forked worker processes, each sent one asset at a time and
    watched through its pipe; a worker that dies or times out fails its asset and is replaced."""
    # fork starts fast; the parent starts no Embree device and none of our thread pools before it
    # forks, and imports no stage library: the workers import theirs in parallel, once each
    ctx = mp.get_context("fork")
    from ..export.images import quiesce_exr_threads

    quiesce_exr_threads()  # a caller's own EXR I/O may have started OpenEXR's threads: never fork those
    n_workers = max(1, min(options.jobs, len(pending)))
    cores = cores_per_asset(n_workers)
    slots: list[_Slot] = []

    def start_worker() -> _Slot:
        parent_end, child_end = ctx.Pipe(duplex=True)
        inherited = [slot.conn for slot in slots] + [parent_end]
        proc = ctx.Process(target=_worker, args=(child_end, inherited, out_root, cores), name="lopoly-worker")
        proc.start()
        child_end.close()  # the child holds the only other end: EOF on ours means it is gone
        return _Slot(proc, parent_end)

    def drop(slot: _Slot, why: str | None) -> None:
        """Fail the asset of a worker that died (why None: its exit code says) or was killed, and
        forget the worker; the loop starts a fresh one while assets are pending."""
        slot.proc.join()
        finish(slot.job.name, _crash_entry(slot.job, slot.proc.exitcode if why is None else None, slot.stage, why))
        slot.conn.close()
        slots.remove(slot)

    try:
        while pending or any(s.job is not None for s in slots):
            while len(slots) < n_workers and pending:
                slots.append(start_worker())
            for slot in list(slots):
                if slot.job is None and pending:
                    job = pending.pop(0)
                    slot.job, slot.started, slot.stage = job, time.monotonic(), "start"
                    notify("start", job.name, None)
                    try:
                        slot.conn.send(job)
                    except (BrokenPipeError, OSError):  # the worker died while idle
                        drop(slot, None)
            busy = [s for s in slots if s.job is not None]
            ready = mp_connection.wait([s.conn for s in busy], timeout=0.5)
            for slot in busy:
                if slot.conn in ready:
                    try:
                        kind, payload = slot.conn.recv()
                    except EOFError:  # died without a result: a native crash or os._exit
                        drop(slot, None)
                        continue
                    if kind == "stage":
                        slot.stage = payload
                        notify("stage", slot.job.name, payload)
                    elif kind == "progress":
                        notify("progress", slot.job.name, payload)
                    else:
                        finish(slot.job.name, payload)
                        slot.job = None
                elif time.monotonic() - slot.started > options.timeout_s:
                    _kill_group(slot.proc.pid)
                    drop(slot, f"timed out after {options.timeout_s:.0f} s")
    finally:
        for slot in slots:
            if slot.job is not None:  # leaving early (an interrupt): its asset is never finished
                _kill_group(slot.proc.pid)
                continue
            try:
                slot.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        for slot in slots:
            slot.proc.join(timeout=10)
            if slot.proc.is_alive():
                _kill_group(slot.proc.pid)
                slot.proc.join()
            slot.conn.close()
