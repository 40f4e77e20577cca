"""Thread control around a fit: single-threaded OpenBLAS, one numba thread for small batches.

Two sets of threads share the cores during identification: the engine's (its kernels
run on ``numba.get_num_threads()`` threads) and OpenBLAS's (least_squares' linear
algebra). On a
2-core machine they fight for the cores; these helpers keep each out of the
other's way (docs/sysid.md, Performance).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools

import numba
import numpy as np

#: Engine calls with fewer simulated steps than this run on one thread (:func:`engine_threads`).
PARALLEL_MIN_STEPS = 400_000

_BLAS_SET = (
    "scipy_openblas_set_num_threads64_",
    "scipy_openblas_set_num_threads",
    "openblas_set_num_threads64_",
    "openblas_set_num_threads",
)
_BLAS_GET = (
    "scipy_openblas_get_num_threads64_",
    "scipy_openblas_get_num_threads",
    "openblas_get_num_threads64_",
    "openblas_get_num_threads",
)


@functools.lru_cache(maxsize=1)
def openblas_handles() -> tuple:
    """(set, get) function pairs of every OpenBLAS loaded in this process (numpy's and scipy's)."""
    paths = set()
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                part = line.split()
                if len(part) >= 6 and "openblas" in part[-1].lower():
                    paths.add(part[-1])
    except OSError:  # not Linux: nothing to limit
        return ()
    out = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sname, gname in zip(_BLAS_SET, _BLAS_GET):
            if hasattr(lib, sname) and hasattr(lib, gname):
                out.append((getattr(lib, sname), getattr(lib, gname)))
                break
    return tuple(out)


class one_blas_thread:
    """Run a fit with single-threaded BLAS.

    Why: the engine's numba kernels run on an OpenMP pool; between two engine
    calls least_squares does its linear algebra in OpenBLAS, whose own threads
    keep spinning afterwards. On a 2-core machine the two pools then fight for
    the cores and a fit runs 3-5 times slower. The linear algebra here is on
    a tall, thin Jacobian, where more BLAS threads gain little.
    """

    def __enter__(self):
        np.dot(np.ones((2, 2)), np.ones((2, 2)))  # make sure numpy's BLAS is loaded
        self._saved = []
        for setf, getf in openblas_handles():
            try:
                n = int(getf())
                setf(1)
                self._saved.append((setf, n))
            except Exception:  # noqa: BLE001 - an unexpected BLAS build: leave it alone
                continue
        return self

    def __exit__(self, *exc):
        for setf, n in self._saved:
            setf(n)
        return False


@contextlib.contextmanager
def engine_threads(work: int):
    """Run an engine call of ``work`` simulated steps on one numba thread if it is small.

    A fit makes hundreds of small engine calls. A kernel dealt to threads needs
    every thread scheduled; on a busy 2-core machine that costs a
    scheduler time slice (10-20 ms) per call, far more than a small batch's
    work (~1 ms), so small batches run on one thread.
    """
    threads = numba.get_num_threads()
    if work < PARALLEL_MIN_STEPS and threads > 1:
        numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(threads)
