"""The executor path of every sweep: contiguous pieces, serial / processes / Dask, one progress callback.

:func:`run` is the sweep engine (``analyze --loss`` through
:func:`meshflight.solvers.sweep.loss_sweep`, ``synthesize``, the UAV study);
:func:`map_jobs` is its one way of running jobs elsewhere (a local process pool,
any ``concurrent.futures.Executor``, a ``dask.distributed.Client``), also used by
the co-simulation ensembles.  This module imports no analysis, so any solver
may use it without an import cycle.

>>> run(lambda piece, ctx, on_row: [ctx * q for q in piece], [1, 2, 3], 10)
[10, 20, 30]
"""
from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Sequence

import numpy as np

from meshflight.components.errors import AnalysisError

__all__ = ["PIECE", "run", "map_jobs"]

PIECE = 13     # points per warm-started piece


def _pieces(pts: list, piece: int = PIECE) -> list[list]:
    """Contiguous pieces of the sweep, each swept serially with warm starts.

    The split depends on the points only, never on the executor, so that
    serial runs, process pools and Dask compute exactly the same searches and
    give the same rows bit for bit (issue 11: warm starts that depended on the
    worker count gave different rows).  Single points cost ~4× more tests from
    a cold start, so pieces are long; 13 points make 4 pieces of a 51-point sweep.
    """
    k = max(1, math.ceil(len(pts) / piece))
    return [[pts[i] for i in c] for c in np.array_split(np.arange(len(pts)), k) if len(c)]


def _ignore(row) -> None:
    return None


def _run_piece(job) -> list:
    # In a worker: one BLAS thread for everything (AB13DD, the reduction, the
    # radius, the SDPs), as OMP_NUM_THREADS=1 would; the Riccati kernels already are.
    chunk, piece, context = job
    from ._blas import blas_threads
    with blas_threads(1):
        return chunk(piece, context, _ignore)


def run(chunk: Callable[[list, Any, Callable[[Any], None]], list], points: Sequence, context: Any = None, *,
        executor: Any = None, progress: Callable[[int, int, Any], None] | None = None,
        piece: int | None = PIECE) -> list:
    """The sweep engine: ``chunk`` over contiguous pieces of ``points``, on one executor path.

    Every sweep of meshflight (``analyze --loss``: :func:`loss_sweep`; the UAV
    study: :func:`~meshflight.solvers.uav_analysis.loss_curve`; synthesis:
    :func:`~meshflight.solvers.synthesis.loss_sweep`) is a ``chunk`` run here.
    A chunk sweeps one piece serially, warm-starting each point from the
    rows before it, and returns one row per point.

    Parameters
    ----------
    chunk : callable
        ``chunk(piece, context, on_row) -> rows``; calls ``on_row(row)`` after each
        point.  A module-level function (picklable) for process pools and Dask.
    points : sequence
        The sweep's points (any picklable values, e.g. loss probabilities).
    context : object
        What every point needs (the MJLS, tolerances); picklable.
    executor : None, "processes", int, concurrent.futures.Executor or dask.distributed.Client
        None runs the pieces one after the other in this process; anything
        else goes to :func:`map_jobs`.
    progress : callable, optional
        ``progress(done, total, row)``: after each point when serial, after
        each finished piece (with its last row) on an executor.
    piece : int or None
        Points per piece (:data:`PIECE`): the split depends on the points only,
        so every executor computes the same searches and gives the same rows.
        None: serially one piece of all points, on an executor one point per job
        (no warm starts; the rows then depend on the executor within the
        chunk's tolerance) — for points so costly that warm starts cannot pay
        for the lost parallelism (the synthesis SDPs).

    Returns
    -------
    list
        The rows, in the order of ``points``.
    """
    points = list(points)
    total = len(points)
    if piece is None:
        pieces = [points] if executor is None else [[q] for q in points]
    else:
        pieces = _pieces(points, piece)
    done = [0]
    if executor is None:
        def on_row(row):
            done[0] += 1
            if progress is not None:
                progress(done[0], total, row)
        return [r for q in pieces for r in chunk(q, context, on_row)]

    def piece_done(_, part):
        done[0] += len(part)
        if progress is not None and part:
            progress(done[0], total, part[-1])
    parts = map_jobs(_run_piece, [(chunk, q, context) for q in pieces], executor, on_done=piece_done)
    return [r for part in parts for r in part]


def map_jobs(fn, jobs: list, executor: Any, on_done=None) -> list:
    """``[fn(job) for job in jobs]`` on an executor, in order.

    Parameters
    ----------
    fn : callable
        Picklable (a module-level function), as are the jobs.
    jobs : list
    executor : "processes", int, concurrent.futures.Executor or dask.distributed.Client
        ``"processes"`` or an int: a local process pool of that many workers
        (``"processes"``: one per core, never more than the jobs).
    on_done : callable, optional
        ``on_done(k, result)`` as each job k finishes (on a Dask client: after
        the gather), e.g. to drive a progress bar.

    Returns
    -------
    list
        The results, in the order of ``jobs``.

    Raises
    ------
    AnalysisError
        ``executor`` is none of these.
    """
    if hasattr(executor, "gather") and hasattr(executor, "map"):  # dask.distributed.Client
        out = list(executor.gather(executor.map(fn, jobs, pure=False)))
        for k, r in enumerate(out):
            if on_done is not None:
                on_done(k, r)
        return out
    if hasattr(executor, "submit"):
        return _submit_all(executor, fn, jobs, on_done)
    if executor == "processes" or (isinstance(executor, int) and not isinstance(executor, bool)):
        n = executor if isinstance(executor, int) else (os.cpu_count() or 1)
        with ProcessPoolExecutor(max_workers=max(1, min(n, len(jobs)))) as pool:
            return _submit_all(pool, fn, jobs, on_done)
    raise AnalysisError(f"executor must be 'processes', an int, an Executor or a dask Client, got {executor!r}")


def _submit_all(pool, fn, jobs, on_done) -> list:
    from concurrent.futures import as_completed
    futs = {pool.submit(fn, job): k for k, job in enumerate(jobs)}
    out = [None] * len(jobs)
    for f in as_completed(futs):
        k = futs[f]
        out[k] = f.result()
        if on_done is not None:
            on_done(k, out[k])
    return out
