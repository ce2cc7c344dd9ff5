"""Pure work run on a spare core while the validator's process draws.

FLIP's evaluator and the GL driver's draw calls both hold the GIL, so a thread cannot run one
beside the other; a second process can. ``SpareCore`` is one spawned helper process (a fresh
interpreter: the validator's process holds an EGL context and driver threads that a forked child
must not inherit) that computes module-level functions of plain arrays; ``Inline`` computes them
in this process when they are asked for. Both hand out ``Pending`` results whose ``value()`` is
the function's return value either way: a helper that cannot start, dies or cannot take the
arguments only means the call is made here instead, so what is computed never depends on
whether a helper ran.
"""
from __future__ import annotations

import os
from concurrent.futures import Future


class Pending:
    """A call's result, from the helper's future when there is one, else computed here on demand."""

    def __init__(self, fn, args: tuple, future: Future | None = None):
        self._fn, self._args, self._future = fn, args, future
        self._done = False
        self._value = None

    def value(self):
        if not self._done:
            value, computed = None, False
            if self._future is not None:
                try:
                    value, computed = self._future.result(), True
                except Exception:  # the helper broke, or could not pickle: the same call here
                    pass
            self._value = value if computed else self._fn(*self._args)
            self._done, self._future, self._args = True, None, ()
        return self._value


class Inline:
    """Calls made in this process, when their value is asked for."""

    concurrent = False

    def submit(self, fn, *args) -> Pending:
        return Pending(fn, args)

    def close(self) -> None:
        pass


class SpareCore:
    """One helper process computing ``submit(fn, *args)`` beside this one (fn: a module-level
    function, picklable arguments). The process starts at construction, so its interpreter's
    start-up runs while this process works (where none can start, ``concurrent`` is False and
    every call is made here); ``close()`` (or the context manager) ends it."""

    def __init__(self):
        import concurrent.futures as cf
        import multiprocessing as mp

        self._pool = cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=_one_thread)
        try:
            self._pool.submit(os.getpid)  # a pool starts its process at the first task
        except Exception:  # no process can start here: every call is made in this process
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    @property
    def concurrent(self) -> bool:
        """Whether calls run beside this process (False when the helper could not start)."""
        return self._pool is not None

    def submit(self, fn, *args) -> Pending:
        if self._pool is None:
            return Pending(fn, args)
        try:
            return Pending(fn, args, self._pool.submit(fn, *args))
        except Exception:  # a broken or shut-down pool: computed here
            return Pending(fn, args)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "SpareCore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _one_thread() -> None:
    """The helper's start: its libraries' thread pools (OpenMP's, in FLIP's evaluator) one thread
    wide, set before any of them loads: the helper has the one spare core, the rest is this
    process's."""
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"


def spare_core_free(workers: int) -> bool:
    """True when this machine has a core beyond ``workers`` validation processes."""
    return (os.cpu_count() or 1) > workers
