"""BLAS thread control in one thread-safe place (the small dense kernels run single-threaded).

Used by every MJLS kernel through :func:`blas_threads` (re-exported by
:mod:`._mjls_riccati`) and by the sweep engine's workers.
"""
from __future__ import annotations

import contextlib
import ctypes
import glob
import os
import threading

__all__ = ["blas_threads", "threads_for"]

# BLAS threads.  OpenBLAS with two threads on a loaded two-core machine made a
# 150×150 product 6× and a Cholesky 20× slower than one thread (measured), so
# the small dense kernels here run single-threaded.
#
# The OpenBLAS thread count is one number for the whole process (threadpoolctl,
# which would do this, is not a dependency).  So every change goes through
# :func:`blas_threads`, which keeps the requests of all threads inside a block
# under one lock: while any block is active the count is the smallest active
# request, and the count found before the first block is restored when the last
# one ends — whichever thread ends last.  Nested blocks (hinf_norm inside a
# sweep worker) and concurrent blocks in a thread pool therefore never restore
# a count another thread still relies on.  Only the count changes; results do
# not depend on it (test_hinf_certified: identical rows with 1 and 2 threads).
_BLAS = None
_BLAS_LOCK = threading.Lock()
_BLAS_ACTIVE: list[int] = []          # requests of the blocks now active, any thread
_BLAS_SAVED: list[int] = []           # the counts before the first active block


def _blas_handles():
    global _BLAS
    with _BLAS_LOCK:
        if _BLAS is None:
            _BLAS = _find_blas()
        return _BLAS


def _find_blas() -> list:
    found = []
    roots = set()
    for modname in ("numpy", "scipy"):
        mod = __import__(modname)
        roots.add(os.path.join(os.path.dirname(mod.__file__), os.pardir, modname + ".libs"))
    for root in roots:
        for f in glob.glob(os.path.join(root, "*openblas*.so*")):
            try:
                lib = ctypes.CDLL(f)
            except OSError:
                continue
            for s, g in (("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
                         ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
                         ("openblas_set_num_threads", "openblas_get_num_threads")):
                if hasattr(lib, s) and hasattr(lib, g):
                    found.append((getattr(lib, s), getattr(lib, g)))
                    break
    return found


@contextlib.contextmanager
def blas_threads(n_threads: int | None):
    """Limit OpenBLAS to ``n_threads`` inside the block (no-op if None/0 or no OpenBLAS is found).

    Thread-safe and re-entrant (see the comment above): the process-wide
    count is the smallest request of the blocks active in any thread, and
    the original count comes back when the last block ends.

    Parameters
    ----------
    n_threads : int or None
        Threads for BLAS calls inside the block.
    """
    if not n_threads:
        yield
        return
    handles = _blas_handles()
    if not handles:
        yield
        return
    with _BLAS_LOCK:
        if not _BLAS_ACTIVE:
            _BLAS_SAVED[:] = [get() for _, get in handles]
        _BLAS_ACTIVE.append(int(n_threads))
        for set_, _ in handles:
            set_(min(_BLAS_ACTIVE))
    try:
        yield
    finally:
        with _BLAS_LOCK:
            _BLAS_ACTIVE.remove(int(n_threads))
            for (set_, _), k in zip(handles, _BLAS_SAVED):
                set_(min(_BLAS_ACTIVE) if _BLAS_ACTIVE else int(k))


def threads_for(n: int) -> int | None:
    """Single-threaded BLAS below 500 states, library default above."""
    return 1 if n < 500 else None
