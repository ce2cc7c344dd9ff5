"""The shared thread pool of pipeline/compute/parallel.py: every range once, errors after all ranges have
ended, nested sections without deadlock, a usable pool in a forked child."""
import multiprocessing
import os
import threading
import time

import numpy as np
import pytest

from pipeline.compute import parallel
from pipeline.compute.parallel import even_bounds, in_pool_thread, run_queue, run_ranges, start_beside, threads_on_this_cpu


def test_run_ranges_covers_each_index_once_on_several_threads():
    hits = np.zeros(1000, np.int64)
    threads = set()
    lock = threading.Lock()

    def fn(a, b):
        time.sleep(0.01)  # long enough that the ranges overlap in time
        with lock:
            hits[a:b] += 1
            threads.add(threading.get_ident())

    run_ranges(fn, even_bounds(1000, 4))
    assert (hits == 1).all()
    assert len(threads) == 4 and threading.get_ident() in threads  # the caller takes the first range


def test_an_error_propagates_only_after_every_range_has_ended():
    ended = []

    def fn(a, b):
        if a == 0:
            raise ValueError("first range")
        time.sleep(0.05)
        ended.append(a)

    with pytest.raises(ValueError, match="first range"):
        run_ranges(fn, even_bounds(40, 4))
    assert sorted(ended) == [10, 20, 30]


def test_run_queue_takes_every_item_once_on_the_given_threads():
    taken, running, peak = [], [0], [0]
    lock = threading.Lock()

    def fn(i):
        with lock:
            taken.append(i)
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        time.sleep(0.005)
        with lock:
            running[0] -= 1

    run_queue(fn, [(i,) for i in range(30)], workers=3)
    assert sorted(taken) == list(range(30)) and peak[0] == 3


def test_sections_nested_in_pool_threads_run_there_and_never_deadlock():
    """More background tasks than pool threads, each starting its own parallel section: the
    nested sections run sequentially on their pool thread, and all finish."""
    def task(i):
        assert in_pool_thread()
        out = np.zeros(100)
        run_ranges(lambda a, b: out.__setitem__(slice(a, b), i), even_bounds(100, 4))
        return float(out.sum())

    futures = [start_beside(lambda i=i: task(i)) for i in range(parallel.POOL_THREADS + 4)]
    assert [f.result(timeout=30) for f in futures] == [100.0 * i for i in range(parallel.POOL_THREADS + 4)]
    assert not in_pool_thread()


def _child_sums(queue):
    out = np.zeros(64)
    run_ranges(lambda a, b: out.__setitem__(slice(a, b), 1.0), even_bounds(64, 4))
    queue.put(float(out.sum()))


def test_a_forked_child_starts_its_own_pool():
    run_ranges(lambda a, b: None, even_bounds(8, 2))  # the parent's pool exists
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_child_sums, args=(queue,))
    child.start()
    child.join(timeout=60)
    assert child.exitcode == 0 and queue.get(timeout=5) == 64.0


def test_guided_chunks_cover_the_range_and_shrink_to_the_smallest():
    from pipeline.compute.parallel import guided_chunks

    for k, workers in ((612_152, 2), (100, 2), (65_536 * 3, 4), (1, 1)):
        chunks = guided_chunks(k, workers, 65_536, 8_192)
        assert chunks[0][0] == 0 and chunks[-1][1] == k
        assert all(b0 == a1 for (_, a1), (b0, _) in zip(chunks[:-1], chunks[1:]))  # contiguous
        sizes = [b - a for a, b in chunks]
        assert all(s <= 65_536 for s in sizes) and all(s >= 8_192 for s in sizes[:-1])
        assert sizes == sorted(sizes, reverse=True)  # never growing: the last ones are the small ones
    assert guided_chunks(0, 2, 65_536, 8_192) == []
    # a 1 / (2 workers) share of what remains: 612k rays on 2 threads end in chunks of at most 8k
    assert [b - a for a, b in guided_chunks(612_152, 2, 65_536, 8_192)][-4:] == [8_192, 8_192, 8_192, 4_647]


def test_threads_on_this_cpu_confines_the_caller_and_its_new_threads_then_restores():
    before = os.sched_getaffinity(0)
    seen = {}

    def record():
        seen["thread"] = os.sched_getaffinity(0)

    with threads_on_this_cpu(1):
        inside = os.sched_getaffinity(0)
        t = threading.Thread(target=record)
        t.start()
        t.join()
    assert os.sched_getaffinity(0) == before
    if len(before) > 1:
        assert len(inside) == 1 and inside <= before and seen["thread"] == inside
    else:  # nothing to confine
        assert inside == before == seen["thread"]
    for cores in (None, 2):  # only a one-core budget confines
        with threads_on_this_cpu(cores):
            assert os.sched_getaffinity(0) == before
