"""lopoly pipeline: hi-poly meshes in, render-ready lo-poly USD assets out."""
import os

__version__ = "0.1.0"


def one_blas_thread() -> None:
    """Ask OpenBLAS (numpy's and scipy's copies) for one thread in this process and the processes
    it starts, unless the environment already says how many (OPENBLAS_NUM_THREADS). Its worker
    threads spin for a while after every call; the few small matrix products of a build or a
    validation gain nothing from them, and the spinning takes CPU from the threads and processes
    that do the work. OpenBLAS reads the variable when it loads, so this only takes effect before
    numpy is imported: the command-line entry points (lopoly.cli, pipeline.run.worker) call it first."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
