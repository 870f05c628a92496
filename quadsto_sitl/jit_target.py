"""A numerics process's start-up: numpy without BLAS threads, the garbage collector held, and
numba's CPU target without SciPy.

`import_numpy()`: numpy's OpenBLAS starts one thread per core when numpy is imported (40-60 ms
here, more on a loaded machine). Our processes use BLAS only on tiny arrays, which OpenBLAS
runs on the calling thread anyway, so the CLIs import numpy with ``OPENBLAS_NUM_THREADS=1``
(unless the user set a BLAS thread count) and take the variable out again at once, so the
processes they start see the environment they were given.

`hold_gc()` ... `release_gc()`: during a process's start-up (imports, numba's target, kernel
loads) the cyclic garbage collector walks the growing heap of numba's objects a few hundred
times (40 ms of ``simulate``, 80-95 ms of the vehicle up to its ready line) and finds almost
nothing (~1,300 objects). The CLIs, run as programs, hold it over the start-up; the release
freezes what exists then (``gc.freeze``: kept for the process's life, skipped by later
collections, so the loop's collections stay small) and lets it run again.

numba initialises its CPU target on the first compile or cache load of a kernel. On the way it
imports ``numba.np.arraymath``, which imports ``scipy.linalg`` only to learn whether BLAS is
there (``_check_blas``): 0.15-0.3 s here, most of it SciPy's array-API layer walking NumPy's
lazy submodules (``numpy.f2py``, ``numpy.testing``), a third of a ``simulate`` process. No
kernel of this project uses BLAS.

`init()` does that first initialisation with ``scipy.linalg`` held back, then records the
answer numba would have found (whether ``scipy.linalg`` is installed), so a kernel compiled
later that uses ``np.dot``, ``@``, ``np.linalg``, ``np.correlate`` or ``np.convolve`` is typed
and compiled exactly as before: numba's typing of those calls runs ``ensure_blas()``, which
imports ``scipy.linalg`` at that moment. Only *when* SciPy is imported changes. The entry
points (``quadsto-sitl simulate``/``paper``, ``quadsto-vehicle``, the offboard daemon, a sweep
worker's first chunk) call it before their first kernel; a library user who does not is served
by numba as usual.
"""

from __future__ import annotations

import gc
import importlib.abc
import importlib.util
import os
import sys

HELD_BACK = "scipy.linalg"
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


_held = False


def hold_gc() -> None:
    """Pause the cyclic collector for the start-up (if it runs); `release_gc` ends that."""
    global _held
    if gc.isenabled():
        gc.disable()
        _held = True


def release_gc() -> None:
    """End of start-up: freeze what exists and let the collector run again (if held)."""
    global _held
    if _held:
        _held = False
        gc.freeze()
        gc.enable()


def import_numpy() -> bool:
    """Import numpy with one BLAS thread (see above); True if this call imported it so.

    Nothing is changed if numpy is already imported or a BLAS thread count is set.
    """
    if "numpy" in sys.modules or any(v in os.environ for v in BLAS_THREAD_VARS):
        return False
    os.environ["OPENBLAS_NUM_THREADS"] = "1"  # read once, when OpenBLAS loads
    try:
        import numpy  # noqa: F401
    finally:
        del os.environ["OPENBLAS_NUM_THREADS"]
    return True


class _HoldBack(importlib.abc.MetaPathFinder):
    """Refuses ``scipy.linalg`` (and its submodules) while numba's target initialises."""

    def find_spec(self, name, path=None, target=None):
        if name == HELD_BACK or name.startswith(HELD_BACK + "."):
            raise ImportError(f"{name}: imported later, when a kernel first needs BLAS")
        return None


def _blas_installed() -> bool:
    try:
        return importlib.util.find_spec(HELD_BACK) is not None  # finds, does not import
    except ImportError:  # no scipy at all
        return False


def init() -> bool:
    """Initialise numba's CPU target now, deferring ``scipy.linalg`` to the first BLAS kernel.

    Returns True if this call initialised the target, False if it was already (then nothing
    is changed: numba imported SciPy as it always does).
    """
    if "numba.np.arraymath" in sys.modules:
        return False
    from numba.core.compiler_lock import global_compiler_lock
    from numba.core.registry import cpu_target

    with global_compiler_lock:
        if "numba.np.arraymath" in sys.modules:
            return False
        hold = _HoldBack()
        sys.meta_path.insert(0, hold)
        try:
            cpu_target.target_context.refresh()
        finally:
            sys.meta_path.remove(hold)
        from numba.np import arraymath

        # What _check_blas would have found; the import itself waits for ensure_blas().
        arraymath._HAVE_BLAS = _blas_installed()
    return True
