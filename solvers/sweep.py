"""The sweep engine, and packet-loss sweeps of an MJLS (SMS radius and H∞ norm against p).

:func:`run` (from :mod:`meshflight.solvers.executors`, re-exported here) is
the one engine every sweep goes through (``analyze --loss``, ``synthesize``,
the UAV study, :func:`parameter_sweep` over block parameters): the points
are cut into contiguous pieces that depend on the points only (:func:`_pieces`, :data:`PIECE`), each piece is swept serially with
warm starts by a *chunk* function, and the pieces run serially, in local
processes or on a Dask cluster through :func:`map_jobs`, with one progress
callback ``progress(done, total, row)``.  The warm-start policies
(:func:`_guess`, :func:`_bracket_hint`) live here; :func:`crossover` reads the
resulting curves.

:func:`parameter_sweep` varies block parameters (τ, λ, a channel's p) in a
:class:`~meshflight.components.context.ParameterContext`; the linearizer and
the simulator evaluate with it (``params=``), so no block is built again.

:func:`loss_sweep` is the sweep of ``analyze``: a diagram is linearized once;
only the transition matrix depends on the loss probability p
(:func:`~meshflight.solvers.linearize.with_loss_probability`).  Points run
serially with warm starts (each H∞ search starts from its neighbours' γ), in
local processes, or on a Dask cluster:

>>> from dask.distributed import Client                       # doctest: +SKIP
>>> rows = loss_sweep(m, ps, executor=Client("tcp://scheduler:8786"))  # doctest: +SKIP
"""
from __future__ import annotations

import math
import warnings
from typing import Any, Callable, Sequence

import numpy as np

from .hinf import HinfWarning
from .executors import PIECE, _pieces, map_jobs, run  # noqa: F401  (the engine, re-exported)
from .linearize import with_loss_probability
from .mjls_model import MJLS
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
        self.m, self.channel = m, channel
        # an enumerated MJLS: its channels say which are Bernoulli; the moment form (IndependentLinksMJLS)
        # keeps p in its link terms and has its own with_loss_probability, with no reduction to reuse
        chans = m.channel_info if isinstance(m, MJLS) else ()
        self.reduced: dict = {}
        self.reuse = any(c.bernoulli and channel in (None, c.name) for c in chans)

    def at(self, p):
        if not (self.reuse and 0.0 <= p <= 1.0):
            return with_loss_probability(self.m, p, self.channel)
        P, chans = self.m.unreduced.loss_transition(p, self.channel)
        key = (P.ndim, tuple(np.flatnonzero(np.asarray(P).reshape(-1) > 0)))
        if key not in self.reduced:
            r = with_loss_probability(self.m, p, self.channel)
            if np.shape(r.P if P.ndim == 2 else r.P[0]) != P.shape or \
                    not np.allclose(r.P if P.ndim == 2 else r.P[0], P, rtol=0, atol=1e-15):
                self.reuse = False
            self.reduced[key] = r
            return r
        r0 = self.reduced[key]      # the same reduction; this point's transition matrix (and the structured
        s0 = r0.sms_model           # copy for the SMS radius, and the unreduced model, with it)
        unreduced = r0.unreduced.replace(P=P, channels=chans) if r0.unreduced is not r0 else None
        return r0.replace(P=P, channels=chans, unreduced=unreduced,
                          sms_model=None if s0 is None else s0.replace(P=P))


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


def _bracket_hint(rows: list[dict], p: float, tol: float) -> dict:
    """``hinf_norm`` keywords for γ(p) from the last (up to) three finite points, log-quadratic in p.

    The warm start of the UAV curve (:func:`~meshflight.solvers.uav_analysis.loss_curve`):
    ``gamma0`` and a ``bracket`` around the extrapolated γ, as wide as the last
    step in log γ (at least 4·tol).  Like :func:`_guess`, a hint the search
    tests, never trusts.
    """
    good = [r for r in rows if math.isfinite(r["gamma"])]
    if len(good) >= 2:
        xs = np.array([r["p"] for r in good[-3:]])
        ys = np.log([r["gamma"] for r in good[-3:]])
        g = float(np.exp(np.polyval(np.polyfit(xs, ys, min(len(xs) - 1, 2)), p)))
        spread = max(4 * tol, 0.5 * abs(np.log(good[-1]["gamma"] / good[-2]["gamma"])))
        return {"bracket": (g * math.exp(-spread), g * math.exp(spread)), "gamma0": g}
    if good:
        return {"gamma0": good[-1]["gamma"]}
    return {}


def _point(m, p: float, channel: str | None, method: str, tol: float, gamma0: float | None,
           models: _Models | None = None, hints: dict | None = None) -> dict:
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
        info = hinf_norm(mp, method=method, tol=tol, gamma0=g0, hints=hints)
    if hints is not None:        # the certificate's hints for the next point of this piece
        hints.clear()
        hints.update(info.detail.get("hints", {}))
    row.update(gamma=float(info), method=info.method, status=info.status, bracket=list(info.bracket))
    if info.status != "success":
        row["reason"] = info.detail.get("reason", "")
    return row


def _chunk(ps, context, on_row) -> list[dict]:
    """One piece of :func:`loss_sweep`: serial points warm-started from :func:`_guess` of their neighbours."""
    m, channel, method, tol = context
    models = _Models(m, channel)
    rows: list[dict] = []
    hints: dict = {}
    for p in ps:
        rows.append(_point(m, p, channel, method, tol, _guess(rows, p), models, hints))
        on_row(rows[-1])
    return rows


def loss_sweep(m, ps: Sequence[float], *, channel: str | None = None, method: str = "auto", tol: float = 1e-4,
               executor: Any = None, progress: bool | Callable[[int, int, dict], None] | None = None) -> list[dict]:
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
    tol : float
        Relative tolerance of each γ.
    executor : None, "processes", int, concurrent.futures.Executor or dask.distributed.Client
        Where the pieces of the sweep run (:func:`run`): None serially, ``"processes"``
        or an int in a local process pool, a Dask client over its cluster.  The rows
        are the same on every executor.
    progress : bool or callable, optional
        A bool shows (or not) a text progress bar on stderr; a callable is
        called as ``progress(done, total, row)`` (see :func:`run`).

    Returns
    -------
    list of dict
        ``{"p", "stable", "radius", "gamma", "normalized", "method", "status", "bracket", "states"}``
        per point, ``normalized`` = γ(p) / γ(0) (the thesis' Figs 5.3, 5.5, 6.9).
    """
    ps = [float(p) for p in ps]
    need0 = 0.0 not in ps
    pts = ([0.0] if need0 else []) + ps
    bar = None
    if not callable(progress):
        bar = Progress("loss sweep", len(pts), enabled=progress)
        progress = lambda done, total, r: bar.update(done, f"p={r['p']:.3g} gamma={r['gamma']:.4g}")  # noqa: E731
    try:
        rows = run(_chunk, pts, (m, channel, method, tol), executor=executor, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    g0 = rows[0]["gamma"]
    for r in rows:
        r["normalized"] = (r["gamma"] / g0) if (math.isfinite(r["gamma"]) and g0 and math.isfinite(g0)) else math.inf
    return rows[1:] if need0 else rows


def parameter_points(keys: Sequence[str], values: Sequence[Any]) -> list[dict]:
    """Points of a :func:`parameter_sweep` that give every ``"block.parameter"`` of ``keys`` one value.

    >>> parameter_points(["v1.tau", "v2.tau"], [0.1, 0.2])
    [{'v1.tau': 0.1, 'v2.tau': 0.1}, {'v1.tau': 0.2, 'v2.tau': 0.2}]
    """
    return [{k: v for k in keys} for v in values]


def _parameter_chunk(piece, context, on_row) -> list:
    """One piece of :func:`parameter_sweep`: each point's context from the base one, then ``evaluate``."""
    d, base, evaluate = context
    rows = []
    for changes in piece:
        rows.append(evaluate(d, base.with_changes(changes)))
        on_row(rows[-1])
    return rows


def parameter_sweep(diagram, points: Sequence[dict], evaluate: Callable[[Any, Any], Any], *,
                    executor: Any = None, progress: bool | Callable[[int, int, Any], None] | None = None) -> list:
    """``evaluate(diagram, context)`` at each point of a sweep over block parameters, no block rebuilt.

    The diagram's blocks stay as they are; each point is a
    :class:`~meshflight.components.context.ParameterContext` with the
    point's values (data parameters only: τ of a vehicle, λ of a controller,
    a channel's p, a source's times), which ``evaluate`` hands on as
    ``linearize(d, params=context)`` or ``simulate(d, params=context)``:
    nothing is built again and nothing compiles after the first point.

    Parameters
    ----------
    diagram : Diagram
    points : sequence of dict
        ``{"block.parameter": value, ...}`` per point (:func:`parameter_points`).
    evaluate : callable
        ``evaluate(diagram, context) -> row``; a module-level function for
        process pools and Dask.
    executor, progress
        As :func:`run` (a bool progress shows a text bar on stderr).

    Returns
    -------
    list
        The rows, in the order of ``points``.

    Raises
    ------
    ParameterError
        Before any point runs, for a change no context accepts (an unknown
        block or parameter, a structural parameter, a value its kind refuses).
    """
    from meshflight.components.context import ParameterContext
    d = diagram.build()
    base = ParameterContext.of(d)
    points = [dict(p) for p in points]
    for p in points:
        base.with_changes(p)
    bar = None
    if not callable(progress):
        bar = Progress("parameter sweep", len(points), enabled=progress)
        progress = lambda done, total, r: bar.update(done)  # noqa: E731
    try:
        return run(_parameter_chunk, points, (d, base, evaluate), executor=executor, progress=progress)
    finally:
        if bar is not None:
            bar.close()


def crossover(rows: list[dict], level: float, key: str = "normalized") -> float | None:
    """Smallest p at which ``row[key]`` rises through ``level`` (linear interpolation), or None.

    Parameters
    ----------
    rows : list of dict
        Sweep rows in increasing ``"p"``.
    level : float
        The level crossed from below (e.g. 1.5 for a 50 % loss of performance).
    key : str
        The row entry compared with ``level``: ``"normalized"`` (γ(p)/γ(0), default)
        or ``"gamma"``.

    Returns
    -------
    float or None
        p of the first crossing; the p of the row where the curve first becomes
        infinite if it jumps there; None if the curve never crosses.
    """
    prev = None
    for r in rows:
        v = r[key]
        if prev is not None and prev[1] < level <= v:
            p0, v0 = prev
            if math.isinf(v):
                return r["p"]
            return p0 + (level - v0) * (r["p"] - p0) / (v - v0)
        prev = (r["p"], v)
    return None
