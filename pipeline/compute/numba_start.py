"""numba's start-up in a fresh process without scipy.linalg's package import.

On a process's first compile or cache load, numba imports its numpy support
(``numba.np.arraymath``), which checks that BLAS is there by importing
``scipy.linalg.cython_blas``; that import first runs the whole ``scipy.linalg``
package (its array-API layer included), the largest part of a build worker's
numba start-up, and no lopoly kernel uses BLAS. ``prepare()`` loads that one
extension module by itself while it imports ``numba.np.arraymath``, so the check
finds it (numba still has BLAS: ``np.dot`` in a kernel compiles as before), then
takes it out of ``sys.modules`` again: a later ``import scipy.linalg`` runs in full
and gets the same module object (an extension module is initialised once per
process). Nothing is done when ``scipy.linalg``, that module or
``numba.np.arraymath`` is already imported, or when the module is not where scipy
keeps it; a failure to load it leaves the normal import to numba. The
measurements are in this module's commit. During that import ``yaml`` is kept out
unless numba has a config file to read with it (``.numba_config.yaml`` in the working
folder), and can be imported normally after.

``lean_cache(dispatcher)`` makes a cached kernel's cache loads skip numba's target
refresh. Before every cache load numba refreshes its typing and target contexts,
which the first time in a process imports and installs every implementation
registry numba has (its whole compiler's library of typed functions), although
loading compiled code needs none of them: only the native runtime's symbols
(``rtsys.initialize``, which the refresh would have done) and the code generator
made with the context. A cache miss still compiles as before (numba's compiler
refreshes the contexts itself), so only the loads change.
"""
from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import os
import sys

BLAS_MODULE = "scipy.linalg.cython_blas"
NUMBA_CONFIG_FILE = ".numba_config.yaml"  # numba.core.config reads it from the working folder


def prepare() -> bool:
    """Import numba's numpy support with the BLAS module loaded on its own (see the module
    docstring); True when it was done that way."""
    if any(name in sys.modules for name in ("scipy.linalg", BLAS_MODULE, "numba.np.arraymath")):
        return False
    module = _load_alone(BLAS_MODULE)
    if module is None:
        return False
    # numba's config imports yaml only to read a NUMBA_CONFIG_FILE in the working folder: with
    # none there, the import is kept out (it then looks as if yaml were not installed)
    hide_yaml = "yaml" not in sys.modules and not os.path.isfile(NUMBA_CONFIG_FILE)
    if hide_yaml:
        sys.modules["yaml"] = None
    try:
        import numba.np.arraymath  # noqa: F401  (its BLAS check finds the module loaded above)
    finally:
        if sys.modules.get(BLAS_MODULE) is module and "scipy.linalg" not in sys.modules:
            del sys.modules[BLAS_MODULE]
        if hide_yaml and "yaml" in sys.modules and sys.modules["yaml"] is None:
            del sys.modules["yaml"]
    return True


def _load_alone(name: str):
    """The extension module ``name`` loaded from its package's folder without importing the
    package (it stays in sys.modules for the caller to take out), or None."""
    package, _, leaf = name.rpartition(".")
    try:
        top = importlib.util.find_spec(package.split(".")[0])
        if top is None or not top.submodule_search_locations:
            return None
        folder = os.path.join(next(iter(top.submodule_search_locations)), *package.split(".")[1:])
        paths = [os.path.join(folder, leaf + suffix) for suffix in importlib.machinery.EXTENSION_SUFFIXES]
        path = next((p for p in paths if os.path.isfile(p)), None)
        if path is None:
            return None
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module
    except Exception:  # anything unexpected: numba imports it the normal way
        sys.modules.pop(name, None)
        return None


def lean_cache(dispatcher):
    """``dispatcher`` (a numba ``njit(cache=True)`` dispatcher) with its cache loads not
    refreshing numba's contexts (see the module docstring); returned as it is when its cache
    is not numba's plain FunctionCache."""
    from numba.core.caching import FunctionCache

    cache = getattr(dispatcher, "_cache", None)
    lean = _lean_cache_class()
    if type(cache) is FunctionCache and lean is not None:
        cache.__class__ = lean
    return dispatcher


def cached_cfunc(signature):
    """numba's ``cfunc(signature, cache=True)`` decorator with lean_cache's loads: the callback
    is loaded from the cache (or compiled and cached) at once, as that decorator does."""

    def wrap(function):
        from numba.core import sigutils
        from numba.core.ccallback import CFunc

        callback = CFunc(function, sigutils.normalize_signature(signature), locals={}, options={})
        callback.enable_caching()
        lean_cache(callback)
        callback.compile()
        return callback

    return wrap


@functools.lru_cache(maxsize=1)
def _lean_cache_class():
    """The FunctionCache subclass lean_cache gives a kernel's cache (made once, on first use), or
    None when this numba lacks the internals it relies on (its loads are then left as they are)."""
    from numba.core.caching import FunctionCache
    from numba.core.runtime import nrt

    if not all(hasattr(FunctionCache, name) for name in ("_load_overload", "_guard_against_spurious_io_errors")) \
            or not callable(getattr(getattr(nrt, "rtsys", None), "initialize", None)):
        return None

    class LeanFunctionCache(FunctionCache):
        """FunctionCache whose loads initialise the native runtime instead of refreshing the contexts."""

        def load_overload(self, sig, target_context):
            nrt.rtsys.initialize(target_context)
            with self._guard_against_spurious_io_errors():
                return self._load_overload(sig, target_context)

    return LeanFunctionCache
