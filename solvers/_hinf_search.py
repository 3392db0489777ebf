"""The search on γ behind the Riccati H∞ norm of an MJLS.

A safeguarded bracketing search over the Newton test of
:func:`._mjls_riccati.newton_test` (the plain bisection of thesis
Appendix C, accelerated by a model of the fold of the Riccati solution).
The search only steers; the bracket it returns is certified afterwards by
:mod:`._hinf_certificate`, so a wrong verdict here can cost a refusal but
never a wrong number.  Nothing here is public API.
"""
from __future__ import annotations

import math

import numpy as np

from ._mjls_riccati import Game, newton_test

# Growth of the relative step while walking away from a guess or up from the
# lower bound: doubling while the step is a few tol (a neighbour's guess is
# usually that close), then WALK_GROWTH-fold.  Doubling throughout took 15–25
# infeasible tests to climb from γ(0) = 6.6 to γ(0.02) = 27 on the 9-UAV mesh;
# overshooting costs less, since the fold model comes back down in a few tests.
WALK_GROWTH = 4.0
# The search closes the bracket to CLOSE·tol, leaving room for the certificate
# of the upper end, which is built a little above the smallest feasible γ.
CLOSE = 0.5


def _grow(step, tol):
    return step * (2.0 if step < 4 * tol else WALK_GROWTH)


class GammaSearch:
    """Smallest γ with a stabilizing Riccati solution, to a relative ``tol``.

    Parameters
    ----------
    game : Game
    lo : float
        A proven lower bound on the norm.
    tol : float
        Relative width the bracket is closed to (times :data:`CLOSE`).
    max_tests : int
        Newton tests before the search gives up (RuntimeError).
    progress : callable, optional
        ``progress("H∞ norm", test, 0, "γ … → feasible, bracket [lo, hi]")`` after
        each Newton test (:mod:`.progress` protocol); it only watches.
    """

    def __init__(self, game: Game, lo: float, tol: float, max_tests: int = 80, progress=None):
        self.game, self.tol, self.max_tests = game, tol, max_tests
        self.progress = progress
        self.lo, self.hi = max(lo, 0.0), None
        self.stats = dict(tests=0, newton=0, inner=0, undecided=0, conflicts=0)
        self.feas = []          # (gamma, trace, slope) of feasible points
        self.best = None        # (gamma, G, K) of the smallest feasible γ
        self.step = None        # relative step of a walk, continued by the expansion

    # -- one test ---------------------------------------------------------
    def test(self, g: float):
        """Newton test at γ = g; updates the bracket; returns True/False/None."""
        st = self.stats
        warm = self.best if self.best is not None and self.best[0] > g else None
        r = newton_test(self.game, g, G0=None if warm is None else warm[1],
                        K0=None if warm is None else warm[2], want_slope=True)
        if r["feasible"] is None and warm is not None:
            r2 = newton_test(self.game, g, want_slope=True)     # cold start before giving up
            r2["newton"] += r["newton"]
            r2["inner"] += r["inner"]
            r = r2
        st["tests"] += 1
        st["newton"] += r["newton"]
        st["inner"] += r["inner"]
        if r["feasible"]:
            if self.hi is None or g < self.hi:
                self.hi, self.best = g, (g, r["G"], r["K"])
            if r.get("slope") is not None and r["slope"] < 0:
                self.feas.append((g, r["trace"], r["slope"]))
        else:
            # Undecided counts as "not shown feasible": the search moves up,
            # and the lower end is proven later by a witness, not by this test.
            st["undecided"] += r["feasible"] is None
            st["conflicts"] += self.hi is not None and g >= self.hi    # non-monotone verdicts
            self.lo = max(self.lo, g)
        if self.progress is not None:
            verdict = {True: "feasible", False: "infeasible", None: "undecided"}[r["feasible"]]
            hi = "?" if self.hi is None else f"{self.hi:.6g}"
            self.progress("H∞ norm", st["tests"], 0, f"test γ = {g:.6g} {verdict}, bracket [{self.lo:.6g}, {hi}]")
        return r["feasible"]

    def closed(self) -> bool:
        return self.hi is not None and self.hi - self.lo <= CLOSE * self.tol * self.hi

    # -- phases -------------------------------------------------------------
    def _walk_from_guess(self, guess):
        # Straddle the guess, then walk away from it with steps growing until
        # the bracket closes or the walk turns (then the model phase).
        tol, st = self.tol, self.stats
        d = 0.45 * CLOSE * tol
        self.step = step = 2 * d
        if guess * (1 + d) > self.lo and self.test(guess * (1 + d)):
            g = guess * (1 - d)
            while not self.closed() and g > self.lo and st["tests"] < 6 and self.test(g):
                g = self.hi * (1 - step)
                step = min(_grow(step, tol), 0.5)
        else:
            g = max(guess * (1 + d), self.lo) * (1 + step)
            while not self.closed() and st["tests"] < 6 and not self.test(g):
                step = _grow(step, tol)
                g = self.lo * (1 + step)
        self.step = step

    def _expand(self):
        # Upwards from the lower bound until a feasible γ; after hints the
        # norm is usually within a few per cent, so start small.
        tol, st = self.tol, self.stats
        step = (_grow(self.step, tol) if self.step else max(2 * tol, 1e-3)) if st["tests"] else 1.0
        g = self.lo * (1.0 + step) if self.lo > 0 else 1.0
        while self.best is None:
            if st["tests"] > self.max_tests:
                raise RuntimeError("no feasible γ found while expanding the bracket")
            if not self.test(g):
                step = _grow(step, tol)
                g = max(g, self.lo) * (1.0 + step)

    def _close(self):
        tol = CLOSE * self.tol
        while not self.closed() and self.stats["tests"] <= self.max_tests:
            lo, hi = self.lo, self.hi
            cand = _fold_estimate(self.feas, lo, hi, tol)
            width = hi - lo
            if cand is None or not (lo < cand < hi):
                self.test(math.sqrt(lo * hi) if lo > 0 else 0.5 * hi)
            elif hi - cand <= 0.5 * tol * hi:
                self.test(max(hi * (1.0 - 0.9 * tol), lo))       # expected infeasible: closes the bracket
            else:
                # The prediction errs high, so a test there is usually feasible
                # and gives the next, closer point; keep clear of the bracket ends.
                self.test(min(max(cand, lo + 0.05 * width), hi - 0.05 * width))

    def run(self, hints=(), guess=None) -> dict:
        """Run the search; returns ``gamma`` (= ``hi``), ``lo``, ``hi``, the counts,
        and ``G``/``K`` at ``hi``."""
        if guess is not None and np.isfinite(guess) and guess > 0:
            self._walk_from_guess(float(guess))
        for g in hints:
            if self.closed():
                break
            if g and np.isfinite(g) and g > self.lo and (self.hi is None or g < self.hi):
                self.test(g)
        self._expand()
        self._close()
        out = dict(self.stats)
        out.update(gamma=self.hi, lo=self.lo, hi=self.hi, G=self.best[1], K=self.best[2])
        return out


def _fold_estimate(feas, lo, hi, tol):
    """γ* predicted from the two certified points nearest the fold.

    Far from γ* (points more than 2 % apart) the four data tr G and
    tr dG/dγ at both points fix t*, α, β and γ* of
    tr G = t* − α√(γ−γ*) + β(γ−γ*); near it the slopes alone, with
    1/(tr dG/dγ)² linear in γ, are the better model (measured on the
    9-UAV MJLS: errors 4 % and 12 % of the distance to γ* respectively).
    """
    pts = sorted(p for p in feas if p[0] >= hi)
    if len(pts) < 2:
        return None
    g1, t1, s1 = pts[0]
    q = next((q for q in pts[1:] if q[0] - g1 > 0.25 * tol * g1), None)
    if q is None:
        return None
    g2, t2, s2 = q
    cand = None
    if (g2 - g1) > 0.02 * g1:
        cand = _fold_root(g1, t1, s1, g2, t2, s2, lo, tol)
    if cand is None:
        u1, u2 = 1.0 / s1 ** 2, 1.0 / s2 ** 2
        if u2 > u1:
            cand = g1 - u1 * (g2 - g1) / (u2 - u1)
    return cand


def _fold_root(g1, t1, s1, g2, t2, s2, lo, tol):
    from scipy.optimize import brentq

    def resid(gs):
        e1, e2 = g1 - gs, g2 - gs
        M = np.array([[-0.5 / math.sqrt(e1), 1.0], [-0.5 / math.sqrt(e2), 1.0]])
        al, be = np.linalg.solve(M, [s1, s2])
        return (t1 - t2) + al * (math.sqrt(e1) - math.sqrt(e2)) - be * (e1 - e2)
    xs = np.linspace(max(lo, 0.0), g1, 65)[:-1]
    xs = np.append(xs, g1 - 1e-9 * g1)
    try:
        fs = [resid(x) for x in xs]
        for k in range(len(xs) - 1, 0, -1):       # the root nearest g1
            if np.sign(fs[k]) != np.sign(fs[k - 1]):
                return brentq(resid, xs[k - 1], xs[k], xtol=1e-3 * tol * g1)
    except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
        return None
    return None
