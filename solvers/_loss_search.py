"""The search on p of :mod:`meshflight.solvers.requirements`: an upward scan, then bisection.

γ(p) need not be monotone, so the first certified failure of an upward scan
bounds the answer; undecided points keep the bracket honest.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Sequence

import numpy as np

from meshflight.components.errors import AnalysisError

from ._budget_test import FAILS, MEETS, UNDECIDED, budget_test

__all__ = ["max_loss"]


class _Search:
    """The state of :func:`max_loss`: last p that meets, first p that fails, undecided points between."""

    def __init__(self, test, p_tol, max_tests):
        self.test, self.p_tol, self.max_tests = test, p_tol, max_tests
        self.lo, self.hi, self.und = None, None, []
        self.log: list[dict] = []

    def at(self, p: float) -> str:
        t0 = time.perf_counter()
        r = self.test(p)
        self.log.append(dict(p=float(p), **r, seconds=time.perf_counter() - t0))
        return r["verdict"]

    def scan(self, grid) -> None:
        for p in grid:
            v = self.at(p)
            if v == MEETS and not self.und:
                self.lo = p
            elif v == FAILS:
                self.hi = p
                return
            elif v == UNDECIDED or (v == MEETS and self.und):
                # an undecided point with a pass above it: the crossing is not below it
                if v == MEETS:
                    self.lo, self.und = p, []
                else:
                    self.und.append(p)

    def _next(self) -> float | None:
        gaps = []
        lo, hi = self.lo, self.hi
        if hi is None:          # no failure found: only the undecided points above p_max bound the search
            if not self.und:
                return None
            pts = [lo, min(self.und), math.inf]
        else:
            pts = [lo] + sorted(u for u in self.und if lo < u < hi) + [hi]
        lower, upper = (pts[0], pts[1]), (pts[-2], pts[-1])
        # with undecided points between, each end gap gets half the tolerance: the bracket stays within p_tol
        # when the undecided region is narrower than that
        room = self.p_tol if len(pts) == 2 else 0.5 * self.p_tol
        for a, b in (lower, upper) if len(pts) > 2 else (lower,):
            if b - a > room and math.isfinite(b):
                gaps.append((b - a, a, b))
        if not gaps or len(self.log) >= self.max_tests:
            return None
        _, a, b = gaps[0]          # the gap above p_max first: it is the answer's side
        return 0.5 * (a + b)

    def bisect(self) -> None:
        while (p := self._next()) is not None:
            v = self.at(p)
            if v == MEETS:
                self.lo = p
                self.und = [u for u in self.und if u > p]
            elif v == FAILS:
                self.hi = p
                self.und = [u for u in self.und if u < p]
            else:
                self.und.append(p)
        self.und = sorted(u for u in self.und if u > self.lo)


def _scan_points(grid, p_range, hint) -> list[float]:
    """The increasing points of the upward scan: the grid, with a hint's two ends in their place."""
    a, b = (float(v) for v in p_range)
    if not (0.0 <= a < b <= 1.0):
        raise AnalysisError(f"max_loss: p_range must satisfy 0 <= a < b <= 1, got {p_range}")
    pts = [float(p) for p in (np.linspace(a, b, int(grid)) if np.ndim(grid) == 0 else grid)]
    if len(pts) < 2 or any(not (a <= p <= b) for p in pts) or pts != sorted(pts):
        raise AnalysisError("max_loss: grid must hold at least 2 increasing points inside p_range")
    if hint is not None:
        lo_h, hi_h = max(float(hint[0]), a), min(float(hint[1]), b)
        if pts[0] < lo_h < hi_h:
            pts = [p for p in pts if p < lo_h] + [lo_h, hi_h] + [p for p in pts if p > hi_h]
    return pts


def max_loss(model_at: Callable[[float], Any], level: float, *, fail_level: float | None = None,
             p_tol: float = 5e-4, grid: int | Sequence[float] = 6, p_range: tuple[float, float] = (0.0, 1.0),
             tol: float = 1e-4, max_tests: int = 60, witness_steps: int | None = None,
             full: bool | None = None, test: Callable[[float], dict] | None = None,
             hint: tuple[float, float] | None = None) -> dict:
    """The largest loss probability whose H∞ norm is certified below ``level``.

    Parameters
    ----------
    model_at : callable
        ``model_at(p)`` returns the MJLS (or moment form) at loss probability p.
    level : float
        The γ budget (e.g. K · γ(ideal)).
    fail_level : float, optional
        Level a failure must exceed (default ``level``; see :func:`budget_test`).
    p_tol : float
        Width of the final bracket on p.
    grid : int or sequence of float
        The upward scan: that many equally spaced points of ``p_range`` (ends
        included), or the points themselves.
    p_range : (float, float)
        The loss probabilities searched (e.g. (0, 1 − 1e-3) to leave out p = 1).
    tol : float
        Relative tolerance of the fallback norm computations.
    max_tests : int
        Most budget tests (the bracket is reported as it stands when reached).
    witness_steps, full : optional
        Passed to :func:`budget_test`.
    hint : (float, float), optional
        An expected bracket (e.g. a neighbouring sample time's, widened): the
        scan tests the grid points below it, then its two ends, then the grid
        above — still an increasing sequence stopped at its first certified
        failure, so the answer means the same; a good hint only saves tests.
    test : callable, optional
        ``test(p) -> {"verdict", "how", "gamma_bracket"}`` instead of
        :func:`budget_test` of ``model_at(p)`` (e.g. a baseline that decides
        by the full certified norm; benchmarks/bench_requirements.py).

    Returns
    -------
    dict
        ``p_max`` (the last p certified to meet the budget, None when even the
        first grid point does not), ``bracket`` ([p_max, first failure], the
        failure None when no grid point failed), ``status`` — ``"certified"``
        (bracket narrower than p_tol), ``"all_p"`` (every grid point, the end
        of ``p_range`` included, meets: then ``p_max`` is that end),
        ``"none"`` (the first grid point fails), ``"undecided"`` (undecided
        points keep the bracket wider than p_tol) — ``undecided`` (those
        points), ``tests`` (the log of every budget test).
    """
    pts = _scan_points(grid, p_range, hint)
    if test is None:
        def test(p):
            return budget_test(model_at(p), level, fail_level=fail_level, tol=tol, full=full,
                               witness_steps=witness_steps)
    s = _Search(test, float(p_tol), int(max_tests))
    s.scan(pts)
    out = dict(level=float(level), fail_level=float(fail_level if fail_level is not None else level))
    if s.hi is None:
        if s.lo is not None and s.und:
            s.bisect()          # narrow the certified end below the first undecided point
        status = "all_p" if s.lo == pts[-1] else "undecided"
        return dict(out, p_max=s.lo, bracket=[s.lo, None], status=status, undecided=s.und, tests=s.log)
    if s.lo is None:
        if not s.und:
            return dict(out, p_max=None, bracket=[None, s.hi], status="none", undecided=[], tests=s.log)
        s.lo = pts[0]        # an undecided first point: search below the failure from there
        s.und = [u for u in s.und if u > pts[0]]
        lo_certified = False
    else:
        lo_certified = True
    s.bisect()
    width_ok = s.hi - s.lo <= p_tol * (1 + 1e-9)
    certified = lo_certified or any(t["verdict"] == MEETS for t in s.log)
    status = "certified" if (width_ok and certified) else "undecided"
    p_max = s.lo if certified else None
    return dict(out, p_max=p_max, bracket=[s.lo if certified else None, s.hi], status=status,
                undecided=sorted(s.und), tests=s.log)
