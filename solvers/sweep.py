"""Packet-loss sweeps of an MJLS: SMS radius and H∞ norm against the loss probability.

A diagram is linearized once; only the transition matrix depends on the loss
probability p (:func:`~meshflight.solvers.linearize.with_loss_probability`).
Points run serially with warm starts (each H∞ search starts from its
neighbour's γ), in local processes, or on a Dask cluster:

>>> from dask.distributed import Client                       # doctest: +SKIP
>>> rows = loss_sweep(m, ps, executor=Client("tcp://scheduler:8786"))  # doctest: +SKIP
"""
from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Sequence

import numpy as np

from .linearize import with_loss_probability
from .progress import Progress


def _point(m, p: float, channel: str | None, method: str, tol: float, gamma0: float | None) -> dict:
    from .mjls import hinf_norm, sms
    mp = with_loss_probability(m, p, channel)
    stable, radius = sms(mp)
    row: dict[str, Any] = {"p": float(p), "stable": bool(stable), "radius": float(radius), "states": mp.n_states}
    if not stable:
        row.update(gamma=math.inf, method=method, status="not_sms")
        return row
    kw = {"gamma0": gamma0} if (gamma0 is not None and math.isfinite(gamma0)) else {}
    info = hinf_norm(mp, method=method, tol=tol, return_info=True, **kw)
    row.update(gamma=float(info.gamma), method=str(getattr(info, "method", method)),
               status=str(getattr(info, "status", "success")))
    return row


def _point_star(args):
    return _point(*args)


def loss_sweep(m, ps: Sequence[float], *, channel: str | None = None, method: str = "auto", tol: float = 1e-4,
               executor: Any = None, progress: bool | None = None) -> list[dict]:
    """SMS and H∞ of an MJLS at each loss probability in ``ps``.

    Parameters
    ----------
    m : MJLS
        From :func:`meshflight.linearize` of a diagram with Bernoulli channels.
    ps : sequence of float
        Loss probabilities in [0, 1].
    channel : str, optional
        Sweep only this channel (default: every Bernoulli channel together).
    method : {"auto", "riccati", "lmi"}
        H∞ method of :func:`~meshflight.solvers.mjls.hinf_norm`.
    executor : None, "processes", int, concurrent.futures.Executor or dask.distributed.Client
        None runs serially with warm starts; ``"processes"`` or an int uses a
        local process pool; a Dask client maps the points over its cluster.
    progress : bool, optional

    Returns
    -------
    list of dict
        ``{"p", "stable", "radius", "gamma", "normalized", "method", "status", "states"}`` per point,
        ``normalized`` = γ(p) / γ(0) (the thesis' Figs 5.3, 5.5, 6.9).
    """
    ps = [float(p) for p in ps]
    need0 = 0.0 not in ps
    pts = ([0.0] if need0 else []) + ps
    rows: list[dict]
    if executor is None:
        rows = []
        bar = Progress("loss sweep", len(pts), enabled=progress)
        g = None
        for k, p in enumerate(pts):
            r = _point(m, p, channel, method, tol, g)
            g = r["gamma"] if math.isfinite(r["gamma"]) else g
            rows.append(r)
            bar.update(k + 1, f"p={p:.3g} gamma={r['gamma']:.4g}")
        bar.close()
    else:
        rows = map_jobs(_point_star, [(m, p, channel, method, tol, None) for p in pts], executor)
    g0 = rows[0]["gamma"]
    for r in rows:
        r["normalized"] = (r["gamma"] / g0) if (math.isfinite(r["gamma"]) and g0 and math.isfinite(g0)) else math.inf
    return rows[1:] if need0 else rows


def map_jobs(fn, jobs: list, executor: Any) -> list:
    """``[fn(job) for job in jobs]`` on an executor, in order.

    ``executor``: ``"processes"`` or an int (a local process pool of that many
    workers; ``"processes"`` uses one per core), a
    ``concurrent.futures.Executor``, or a ``dask.distributed.Client``.
    ``fn`` and the jobs must be picklable.
    """
    if hasattr(executor, "gather") and hasattr(executor, "map"):  # dask.distributed.Client
        return list(executor.gather(executor.map(fn, jobs, pure=False)))
    if hasattr(executor, "map"):
        return list(executor.map(fn, jobs))
    if executor == "processes" or (isinstance(executor, int) and not isinstance(executor, bool)):
        n = executor if isinstance(executor, int) else (os.cpu_count() or 1)
        with ProcessPoolExecutor(max_workers=max(1, min(n, len(jobs)))) as pool:
            return list(pool.map(fn, jobs))
    raise ValueError(f"executor must be 'processes', an int, an Executor or a dask Client, got {executor!r}")


def crossover(rows: list[dict], level: float) -> float | None:
    """Smallest p at which the normalized curve crosses ``level`` (linear interpolation), or None."""
    prev = None
    for r in rows:
        v = r["normalized"]
        if prev is not None and prev[1] < level <= v:
            p0, v0 = prev
            if math.isinf(v):
                return r["p"]
            return p0 + (level - v0) * (r["p"] - p0) / (v - v0)
        prev = (r["p"], v)
    return None
