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
import warnings
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Sequence

import numpy as np

from .hinf import HinfWarning
from .linearize import with_loss_probability
from .progress import Progress


class _Models:
    """The MJLS at each loss probability, the unobservable-subspace reduction done once.

    :func:`~meshflight.solvers.linearize.with_loss_probability` reduces the
    model again at every p (SVDs of the 139-state UAV mesh: ~1 s a point on
    the loaded two-core machine), but the reduction only depends on which
    modes can occur.  So each zero pattern of the transition matrix is
    reduced once and later points only get their transition matrix.  The
    reuse checks itself: the first point of each pattern compares the
    transition matrix computed here with the linearizer's, and any mismatch
    turns the reuse off.
    """

    def __init__(self, m, channel):
        from meshflight.components.channels import BernoulliChannel
        self.m, self.channel = m, channel
        base = getattr(m, "unreduced", None) or m
        chans = getattr(base, "channel_blocks", None) or []
        self.chans = chans
        self.bern = [c for c in chans if isinstance(c, BernoulliChannel) and (channel is None or c.name == channel)]
        self.reduced: dict = {}
        self.reuse = bool(self.bern)

    def _transition(self, p):
        P = np.ones((1, 1))
        for c in self.chans:
            P = np.kron(P, np.array([[p, 1 - p], [p, 1 - p]]) if c in self.bern else c.mode_transition())
        return P[0].copy() if np.allclose(P, P[0:1, :]) else P

    def at(self, p):
        from .mjls import MJLS
        if not (self.reuse and 0.0 <= p <= 1.0):
            return with_loss_probability(self.m, p, self.channel)
        P = self._transition(p)
        key = (P.ndim, tuple(np.flatnonzero(np.asarray(P).reshape(-1) > 0)))
        if key not in self.reduced:
            r = with_loss_probability(self.m, p, self.channel)
            if np.shape(r.P if P.ndim == 2 else r.P[0]) != P.shape or \
                    not np.allclose(r.P if P.ndim == 2 else r.P[0], P, rtol=0, atol=1e-15):
                self.reuse = False
            self.reduced[key] = r
            return r
        r0 = self.reduced[key]
        r = MJLS(A=list(r0.A), B=list(r0.B), C=list(r0.C), D=list(r0.D), P=P, dt=r0.dt)
        for attr in ("input_names", "output_names", "state_names", "channels", "mode_labels", "jacobian_method",
                     "source", "full_state_names", "channel_blocks", "mode_tuples", "basis", "unreduced"):
            setattr(r, attr, getattr(r0, attr, None))
        return r


def _guess(rows: list[dict], p: float) -> float | None:
    """γ(p) extrapolated from the last (up to) three finite points, quadratic in γ².

    On the 9-UAV mesh γ² is nearly linear in p near p = 0 (γ rises from 6.6
    to 27 by p = 0.02); from p = 0, 0.02, 0.04 the log-quadratic
    extrapolation missed p = 0.06 by 60 %, the γ² one by 1 %.  Each γ is
    only an upper bound within tol, so the guess is a hint that the search
    tests, never trusts.
    """
    good = [(r["p"], r["gamma"]) for r in rows if math.isfinite(r["gamma"]) and r["gamma"] > 0]
    if not good:
        return None
    xs = np.array([q for q, _ in good[-3:]])
    ys = np.array([g for _, g in good[-3:]]) ** 2
    if len(xs) == 1 or np.ptp(xs) == 0:
        return float(good[-1][1])
    g2 = float(np.polyval(np.polyfit(xs, ys, len(xs) - 1), p))
    return math.sqrt(g2) if g2 > 0 and math.isfinite(g2) else float(good[-1][1])


def _point(m, p: float, channel: str | None, method: str, tol: float, gamma0: float | None,
           models: _Models | None = None) -> dict:
    from .mjls import hinf_norm, sms
    mp = (models or _Models(m, channel)).at(p)
    stable, radius = sms(mp)
    row: dict[str, Any] = {"p": float(p), "stable": bool(stable), "radius": float(radius), "states": mp.n_states}
    if not stable:
        row.update(gamma=math.inf, method=method, status="not_sms", bracket=[math.inf, math.inf])
        return row
    g0 = float(gamma0) if (gamma0 is not None and math.isfinite(gamma0)) else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HinfWarning)        # the row's status carries it
        info = hinf_norm(mp, method=method, tol=tol, gamma0=g0)
    row.update(gamma=float(info), method=info.method, status=info.status, bracket=list(info.bracket))
    if info.status != "success":
        row["reason"] = info.detail.get("reason", "")
    return row


def _chunk(m, ps, channel, method, tol, progress=None) -> list[dict]:
    """Serial points with warm starts: each search starts from the γ extrapolated from its neighbours."""
    models = _Models(m, channel)
    rows: list[dict] = []
    for p in ps:
        rows.append(_point(m, p, channel, method, tol, _guess(rows, p), models))
        if progress is not None:
            progress(rows[-1])
    return rows


def _point_star(args):
    return _point(*args)


def _chunk_star(args):
    # In a worker: one BLAS thread for everything (AB13DD, the reduction, the
    # radius), as OMP_NUM_THREADS=1 would; the Riccati kernels already are.
    from ._mjls_riccati import blas_threads
    with blas_threads(1):
        return _chunk(*args)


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
        bar = Progress("loss sweep", len(pts), enabled=progress)
        done = [0]

        def tick(r):
            done[0] += 1
            bar.update(done[0], f"p={r['p']:.3g} gamma={r['gamma']:.4g}")
        rows = [r for q in _pieces(pts) for r in _chunk(m, q, channel, method, tol, tick)]
        bar.close()
    else:
        pieces = _pieces(pts)
        bar = Progress("loss sweep", len(pts), enabled=progress)
        done = [0]

        def piece_done(_, part):
            done[0] += len(part)
            bar.update(done[0], f"{done[0]} of {len(pts)} points")
        rows = [r for part in map_jobs(_chunk_star, [(m, q, channel, method, tol) for q in pieces], executor,
                                       on_done=piece_done)
                for r in part]
        bar.close()
    g0 = rows[0]["gamma"]
    for r in rows:
        r["normalized"] = (r["gamma"] / g0) if (math.isfinite(r["gamma"]) and g0 and math.isfinite(g0)) else math.inf
    return rows[1:] if need0 else rows


PIECE = 13     # points per warm-started piece


def _pieces(pts: list) -> list[list]:
    """Contiguous pieces of the sweep, each swept serially with warm starts.

    The split depends on the points only, never on the executor, so that
    serial runs, process pools and Dask compute exactly the same searches and
    give the same rows bit for bit (issue 11: warm starts that depended on the
    worker count gave different rows).  Single points cost ~4× more tests from
    a cold start, so pieces are long; 13 points make 4 pieces of a 51-point sweep.
    """
    k = max(1, math.ceil(len(pts) / PIECE))
    return [[pts[i] for i in c] for c in np.array_split(np.arange(len(pts)), k) if len(c)]


def map_jobs(fn, jobs: list, executor: Any, on_done=None) -> list:
    """``[fn(job) for job in jobs]`` on an executor, in order.

    ``executor``: ``"processes"`` or an int (a local process pool of that many
    workers; ``"processes"`` uses one per core), a
    ``concurrent.futures.Executor``, or a ``dask.distributed.Client``.
    ``fn`` and the jobs must be picklable.  ``on_done(k, result)``, if given,
    is called as each job k finishes (on a Dask client: after the gather), e.g.
    to drive a progress bar.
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
    raise ValueError(f"executor must be 'processes', an int, an Executor or a dask Client, got {executor!r}")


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
