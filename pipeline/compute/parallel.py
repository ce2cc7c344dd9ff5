"""Run GIL-releasing kernels on threads: over consecutive index ranges, over a queue of items,
or as one task beside the caller; and code that holds the GIL in child processes (map_in_processes).

The compiled kernels (pipeline/compute/kernels.py, nogil) and Embree release the GIL, so plain threads
scale on them; every caller splits its work into ranges or items and hands them here.

The threads are one process-wide pool, started on first use and kept: a bake makes about a
dozen parallel sections, and starting threads anew for each would add a thread start to each
section (more when the cores are busy). The caller always works on the first range itself.
A section started from a pool thread runs sequentially on that thread (a pool thread that
waited for others could deadlock a full pool), and a forked child starts its own pool.
"""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import os
import threading

import numpy as np

POOL_THREADS = 8  # at most this many sections' threads run at once (idle ones cost nothing)

_pool: cf.ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_local = threading.local()


def _mark_pool_thread() -> None:
    _local.in_pool = True


def _shared_pool() -> cf.ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            pool = cf.ThreadPoolExecutor(max_workers=POOL_THREADS, thread_name_prefix="lopoly",
                                         initializer=_mark_pool_thread)
            # start every thread now: the executor starts them lazily, and can count an idle
            # thread twice (one that ran two items in turn), then leave a task queued behind busy
            # threads instead of starting one
            started = threading.Barrier(POOL_THREADS + 1)
            for _ in range(POOL_THREADS):
                pool.submit(started.wait)
            started.wait()
            _pool = pool
        return _pool


def _forget_pool_in_child() -> None:  # the parent's threads do not exist in a forked child
    global _pool, _pool_lock
    _pool, _pool_lock = None, threading.Lock()


os.register_at_fork(after_in_child=_forget_pool_in_child)


def in_pool_thread() -> bool:
    """Whether the calling thread is one of the pool's (its sections run sequentially)."""
    return bool(getattr(_local, "in_pool", False))


def _run_all(tasks) -> None:
    """Run the callables: all but the first on pool threads, the first on this one; wait for
    every one (so none still writes when this returns), then raise the first error."""
    if len(tasks) == 1 or in_pool_thread():
        for task in tasks:
            task()
        return
    pool = _shared_pool()
    futures = [pool.submit(task) for task in tasks[1:]]
    error = None
    try:
        tasks[0]()
    except BaseException as exc:  # the others still run into shared arrays: wait first
        error = exc
    for f in futures:
        try:
            f.result()
        except BaseException as exc:
            error = error or exc
    if error is not None:
        raise error


def run_ranges(fn, bounds) -> None:
    """fn(a, b) for the consecutive non-empty ranges [bounds[i], bounds[i+1]), concurrently when
    there is more than one (exceptions propagate once all have ended)."""
    b = np.asarray(bounds, dtype=np.int64)
    ranges = [(int(x), int(y)) for x, y in zip(b[:-1], b[1:]) if y > x]
    if ranges:
        _run_all([lambda x=x, y=y: fn(x, y) for x, y in ranges])


def run_queue(fn, items, workers: int) -> None:
    """fn(*item) for every item, on ``workers`` threads that take the next item as they finish
    one (in order; exceptions propagate once all have ended, after the queue is drained)."""
    items = list(items)
    if not items:
        return
    lock = threading.Lock()
    position = [0]

    def worker() -> None:
        while True:
            with lock:
                i = position[0]
                position[0] += 1
            if i >= len(items):
                return
            fn(*items[i])

    _run_all([worker] * max(1, min(int(workers), len(items))))


def start_beside(fn) -> cf.Future:
    """fn() on a pool thread while the caller goes on (from a pool thread: run now); the
    caller must take ``.result()`` before it returns."""
    if in_pool_thread():
        done = cf.Future()
        try:
            done.set_result(fn())
        except BaseException as exc:
            done.set_exception(exc)
        return done
    return _shared_pool().submit(fn)


@contextlib.contextmanager
def threads_on_this_cpu(cores: int | None):
    """With ``cores == 1`` (Linux): the calling thread, and every thread it starts meanwhile, is
    kept on the CPU it runs on, and its former CPU set is restored after. For a library that
    starts threads of its own (one per core, no setting to say how many) inside a process the
    batch gave one core: its threads then share that core instead of spinning on another one
    that a second asset is using. Other values of ``cores``, one-CPU processes and platforms
    without sched_setaffinity: nothing changes. Threads started inside keep the one CPU."""
    allowed = os.sched_getaffinity(0) if cores == 1 and hasattr(os, "sched_setaffinity") else set()
    cpu = _current_cpu() if len(allowed) > 1 else None
    if cpu not in allowed:
        yield
        return
    os.sched_setaffinity(0, {cpu})
    try:
        yield
    finally:
        os.sched_setaffinity(0, allowed)


def _current_cpu() -> int | None:
    """The CPU the calling thread runs on (glibc's sched_getcpu), None where unknown."""
    try:
        import ctypes

        cpu = int(ctypes.CDLL(None, use_errno=True).sched_getcpu())
    except (OSError, AttributeError):
        return None
    return cpu if cpu >= 0 else None


def guided_chunks(k: int, workers: int, largest: int, smallest: int) -> list[tuple[int, int]]:
    """Consecutive ranges covering [0, k) for ``run_queue``: each a 1 / (2 workers) share of
    what remains, within [smallest, largest] (OpenMP's "guided" schedule), so the last ones are
    small and the workers end close together."""
    ranges, a = [], 0
    while a < k:
        size = max(int(smallest), min(int(largest), -(-(k - a) // (2 * max(1, int(workers))))))
        ranges.append((a, min(a + size, k)))
        a += size
    return ranges


def even_bounds(k: int, parts: int) -> np.ndarray:
    """Boundaries of ``parts`` ranges of [0, k) of (nearly) equal length."""
    return np.linspace(0, k, max(1, int(parts)) + 1).astype(np.int64)


def map_in_processes(fn, items: list, workers: int, on_done=None) -> list:
    """[fn(item) for item in items], on up to ``workers`` fresh child processes at once (for
    native code that holds the GIL); in this process when ``workers`` <= 1 or there is one item.
    on_done(count): called in this process each time another item is done.

    The children are spawned, not forked: each holds only its items and its own imports, so the
    memory of a parent holding a 20M-triangle hi-poly is not mapped into them too, and none of the
    parent's threads or native pools is half-copied. ``fn`` must be importable (a module-level
    function); each item and result is pickled across. A child that dies raises
    concurrent.futures.process.BrokenProcessPool here.
    """
    workers = min(int(workers), len(items))
    results: list = [None] * len(items)
    if workers <= 1:
        for i, item in enumerate(items):
            results[i] = fn(item)
            if on_done:
                on_done(i + 1)
        return results
    import multiprocessing as mp

    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
        for count, future in enumerate(cf.as_completed(futures), 1):
            results[futures[future]] = future.result()
            if on_done:
                on_done(count)
    return results
