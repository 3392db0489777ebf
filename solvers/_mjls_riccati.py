"""Numerical kernels behind :mod:`meshflight.solvers.mjls`.

Generalized (coupled) Stein equations, the Newton iteration on the H∞
Riccati equation of an MJLS (thesis eq. C.16 and its mode-dependent form)
and the safeguarded search on γ that replaces the plain bisection of
Appendix C.  Nothing here is public API; the functions take plain arrays.

Two structures are handled throughout:

* ``iid``: p_ij = p_j.  One value matrix G, averaged operator
  L(X) = Σ_j p_j Ā_jᵀ X Ā_j (thesis Theorem 5.2, eq. C.16).
* coupled: general P.  One matrix per mode, L(X)_i = Ā_iᵀ (Σ_j p_ij X_j) Ā_i
  (Costa & Fragoso 1993; Seiler & Sengupta 2003).
"""
from __future__ import annotations

import contextlib
import ctypes
import glob
import math
import os
import warnings

import numpy as np
import scipy.linalg as sla
import scipy.sparse.linalg as spla

from . import _mjls_lowrank as _lr

# ---------------------------------------------------------------------------
# BLAS threads.  OpenBLAS with two threads on a loaded two-core machine made a
# 150×150 product 6× and a Cholesky 20× slower than one thread (measured), so
# the small dense kernels here run single-threaded.
_BLAS = None


def _blas_handles():
    global _BLAS
    if _BLAS is None:
        _BLAS = []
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
                        _BLAS.append((getattr(lib, s), getattr(lib, g)))
                        break
    return _BLAS


@contextlib.contextmanager
def blas_threads(n_threads: int | None):
    """Limit OpenBLAS to ``n_threads`` inside the block (no-op if unknown)."""
    if not n_threads:
        yield
        return
    handles = _blas_handles()
    saved = [get() for _, get in handles]
    try:
        for set_, _ in handles:
            set_(int(n_threads))
        yield
    finally:
        for (set_, _), k in zip(handles, saved):
            set_(int(k))


def threads_for(n: int) -> int | None:
    """Single-threaded BLAS below 500 states, library default above."""
    return 1 if n < 500 else None


def sym(X):
    return 0.5 * (X + X.T)


def is_pd(X) -> bool:
    try:
        np.linalg.cholesky(X)
        return True
    except np.linalg.LinAlgError:
        return False


# ---------------------------------------------------------------------------
# Generalized Stein equations  X − L(X) = R
USE_LOWRANK = True             # i.i.d. modes with low-rank deviations: SMW Stein solves (_mjls_lowrank)
DENSE_UNKNOWNS = 256           # n² (or N·n²) up to which the Kronecker matrix is formed; above, GMRES (measured faster from n ≈ 20)


class Stein:
    """Solver for X − L(X) = R with L given by per-mode matrices ``F``.

    Parameters
    ----------
    F : list of (n, n) arrays
        Closed-loop matrices Ā_j.
    P : (N, N) array
        Transition matrix; used when ``iid`` is False.
    p : (N,) array
        Mode probabilities; used when ``iid`` is True.
    iid : bool
        Averaged (one unknown) or coupled (N unknowns) form.
    """

    def __init__(self, F, P, p, iid: bool):
        self.F, self.P, self.p, self.iid = F, P, p, iid
        self.n = F[0].shape[0]
        self.N = len(F)
        self.nu = 1 if iid else self.N
        self.dense = self.nu * self.n * self.n <= DENSE_UNKNOWNS
        self.iterations = 0
        if self.dense:
            n2 = self.n * self.n
            if iid:
                M = np.eye(n2) - sum(pj * np.kron(Fj.T, Fj.T) for pj, Fj in zip(p, F))
            else:
                M = np.eye(self.N * n2)
                for i, Fi in enumerate(F):
                    KK = np.kron(Fi.T, Fi.T)
                    for j in range(self.N):
                        if P[i, j]:
                            M[i * n2:(i + 1) * n2, j * n2:(j + 1) * n2] -= P[i, j] * KK
            self.lu = sla.lu_factor(M)
        else:
            # Preconditioner: one ordinary Stein equation per unknown, with the
            # mean closed loop (iid; the neglected part Σ p_j (Ā_j−Ā)ᵀX(Ā_j−Ā)
            # is what GMRES has to recover) or with √p_ii Ā_i (coupled).
            mats = [sum(pj * Fj for pj, Fj in zip(p, F))] if iid else \
                   [math.sqrt(P[i, i]) * F[i] for i in range(self.N)]
            self.schur = [_lr.SchurStein(M_) for M_ in mats]

    def apply(self, X):
        """L(X) for a list of unknowns."""
        if self.iid:
            return [sum(pj * (Fj.T @ X[0] @ Fj) for pj, Fj in zip(self.p, self.F))]
        E = [sum(self.P[i, j] * X[j] for j in range(self.N) if self.P[i, j]) for i in range(self.N)]
        return [Fi.T @ Ei @ Fi for Fi, Ei in zip(self.F, E)]

    def _stein1(self, k, R):
        return self.schur[k].solve(R)

    def solve(self, R, x0=None, rtol=1e-11, maxiter=400):
        """Solve X − L(X) = R (R: list of symmetric matrices)."""
        n, nu = self.n, self.nu
        if self.dense:
            b = np.concatenate([Ri.reshape(-1) for Ri in R])
            x = sla.lu_solve(self.lu, b)
            return [sym(x[k * n * n:(k + 1) * n * n].reshape(n, n)) for k in range(nu)]

        def split(v):
            return [v[k * n * n:(k + 1) * n * n].reshape(n, n) for k in range(nu)]

        def matvec(v):
            X = split(v)
            LX = self.apply(X)
            return np.concatenate([(Xi - Li).reshape(-1) for Xi, Li in zip(X, LX)])

        def prec(v):
            X = split(v)
            return np.concatenate([self._stein1(k, sym(X[k])).reshape(-1) for k in range(nu)])

        N2 = nu * n * n
        op = spla.LinearOperator((N2, N2), matvec=matvec, dtype=float)
        M = spla.LinearOperator((N2, N2), matvec=prec, dtype=float)
        b = np.concatenate([Ri.reshape(-1) for Ri in R])
        x0v = None if x0 is None else np.concatenate([Xi.reshape(-1) for Xi in x0])
        count = [0]

        def cb(_):
            count[0] += 1
        x, info = spla.gmres(op, b, x0=x0v, rtol=rtol, atol=0.0, restart=60, maxiter=maxiter,
                             M=M, callback=cb, callback_type="pr_norm")
        self.iterations += count[0]
        if info != 0:
            res = np.linalg.norm(matvec(x) - b) / max(np.linalg.norm(b), 1e-300)
            if not np.isfinite(res) or res > 1e-6:
                raise StopIteration(f"GMRES did not converge (info={info}, residual {res:.2e})")
        return [sym(X) for X in split(x)]


def sms_by_lyapunov(A, P, p, iid) -> bool:
    """SMS test by one generalized Lyapunov solve (Theorem 5.1/5.2 as equations).

    X − L(X) = I has a positive definite solution iff ρ(L) < 1 (L is a
    positive operator; X = Σ_k Lᵏ(I)).  One Stein solve costs far less than
    the ARPACK eigenvalue at n = 150 (measured 50 ms against 1 s).
    """
    X = lyapunov_solution(A, P, p, iid)
    return X is not None and all(np.all(np.isfinite(x)) and is_pd(x) for x in X)


def lyapunov_solution(A, P, p, iid):
    """X − L(X) = I for the open loop (list of solutions), or None if the solve failed."""
    n = A[0].shape[0]
    try:
        if iid and n * n > DENSE_UNKNOWNS and USE_LOWRANK:
            factors = _lr.deviation_factors(list(A), p)
            if factors is not None:
                solver = _lr.ClosedLoopSolver(list(A), [np.zeros((n, 0))] * len(A), p, factors)
                return [solver.solve(None, np.eye(n), rtol=1e-10)[0]]
        st = Stein(list(A), P, p, iid)
        return st.solve([np.eye(n)] * st.nu, rtol=1e-9)
    except (StopIteration, np.linalg.LinAlgError, ValueError):
        return None


# ---------------------------------------------------------------------------
# H∞ Riccati equation (C.16) and its coupled form
class Game:
    """The disturbance game behind the MJLS bounded real lemma.

    For the i.i.d. case (thesis C.16) with M_j = [[A_j, B_j], [C_j, D_j]]::

        H(G)  = Σ_j p_j M_jᵀ diag(G, I) M_j = [[Hxx, Hxw], [Hwx, Hww]]
        F(G)  = Hxx + Hwxᵀ (γ²I − Hww)⁻¹ Hwx,   K = (γ²I − Hww)⁻¹ Hwx

    and for general P the same per mode with G replaced by
    E_i(G) = Σ_j p_ij G_j and only M_i (mode-dependent bounded real lemma).
    """

    def __init__(self, A, B, C, D, P, p, iid):
        self.A, self.B, self.C, self.D = A, B, C, D
        self.P, self.p, self.iid = P, p, iid
        self.N = len(A)
        self.n, self.m = B[0].shape
        self.AB = [np.hstack([a, b]) for a, b in zip(A, B)]
        CD = [np.hstack([c, d]) for c, d in zip(C, D)]
        H0 = [cd.T @ cd for cd in CD]
        if iid:
            self.H0 = [sum(pj * h for pj, h in zip(p, H0))]
            self.ABcat = np.hstack(self.AB)
        else:
            self.H0 = H0
        self.nu = 1 if iid else self.N
        self.lowrank = None
        if iid and self.n * self.n > DENSE_UNKNOWNS and USE_LOWRANK:
            factors = _lr.deviation_factors(self.AB, p)
            if factors is not None:
                self.lowrank = _lr.ClosedLoopSolver(A, B, p, factors)

    def expect(self, G):
        if self.iid:
            return G
        return [sum(self.P[i, j] * G[j] for j in range(self.N) if self.P[i, j]) for i in range(self.N)]

    def hamiltonian(self, G):
        """H(G) blocks, one per unknown."""
        n, k = self.n, self.n + self.m
        if self.iid:
            W = G[0] @ self.ABcat
            H = self.H0[0].copy()
            for j, pj in enumerate(self.p):
                if pj:
                    H += pj * (self.AB[j].T @ W[:, j * k:(j + 1) * k])
            return [sym(H)]
        E = self.expect(G)
        return [sym(h0 + ab.T @ e @ ab) for h0, ab, e in zip(self.H0, self.AB, E)]

    def step(self, G, gamma):
        """F(G), K and whether every V = γ²I − Hww is positive definite."""
        n = self.n
        out_F, out_K = [], []
        for H in self.hamiltonian(G):
            V = gamma * gamma * np.eye(self.m) - H[n:, n:]
            try:
                cV = sla.cho_factor(V)
            except np.linalg.LinAlgError:
                return None, None, False
            K = sla.cho_solve(cV, H[n:, :n])
            out_F.append(sym(H[:n, :n] + H[n:, :n].T @ K))
            out_K.append(K)
        return out_F, out_K, True

    def closed_loop(self, K):
        if self.iid:
            return [a + b @ K[0] for a, b in zip(self.A, self.B)]
        return [a + b @ k for a, b, k in zip(self.A, self.B, K)]

    def stein(self, K):
        if self.lowrank is not None:
            return _LowRankStein(self.lowrank, K[0])
        return Stein(self.closed_loop(K), self.P, self.p, self.iid)


class _LowRankStein:
    """The :class:`Stein` interface on a shared :class:`_mjls_lowrank.ClosedLoopSolver`."""

    def __init__(self, solver, K):
        self.solver, self.K, self.iterations = solver, K, 0

    def solve(self, R, x0=None, rtol=1e-11, maxiter=None):
        X, its = self.solver.solve(self.K, R[0], rtol=min(rtol, 1e-9))
        self.iterations += its
        return [X]


def newton_test(game: Game, gamma: float, G0=None, rtol=1e-10, maxit=60, want_slope=False):
    """Decide ‖S‖∞ < γ by Newton's method on the Riccati equation.

    Starting below the minimal solution (G0 = 0, or the solution for a larger
    γ), the Newton iterates increase monotonically towards it because F is
    convex and monotone in G (the Kleinman argument run from below).  The
    test fails (γ ≤ ‖S‖∞) when a V = γ²I − Hww loses positive definiteness
    (thesis Lemmas C.3/C.4), when an increment is not positive semidefinite
    (the linearized closed loop is not SMS), or when G grows without bound
    (Lemma C.5).  A converged solution is accepted only after the closed
    loop under the worst-case disturbance is shown SMS: X − L(X) = I must
    have a positive definite solution.

    Returns
    -------
    dict with keys ``feasible`` (True/False/None for undecided), ``G``,
    ``reason``, ``newton``, ``inner`` and, if feasible and ``want_slope``,
    ``slope`` = tr dG/dγ.
    """
    n, nu = game.n, game.nu
    G = [np.zeros((n, n)) for _ in range(nu)] if G0 is None else [g.copy() for g in G0]
    inner = 0
    scale = 1.0
    for it in range(1, maxit + 1):
        F, K, ok = game.step(G, gamma)
        if not ok:
            return dict(feasible=False, G=None, reason="V not positive definite (Lemma C.3/C.4)",
                        newton=it, inner=inner)
        R = [sym(f - g) for f, g in zip(F, G)]
        rn = max(np.abs(r).max() for r in R)
        scale = max(1.0, max(np.abs(f).max() for f in F))
        if not np.isfinite(rn) or scale > 1e14:
            return dict(feasible=False, G=None, reason="Riccati iterates unbounded (Lemma C.5)",
                        newton=it, inner=inner)
        if rn <= rtol * scale:
            try:
                st = game.stein(K)
                Y = st.solve([np.eye(n)] * nu, rtol=1e-8)
                inner += st.iterations
            except (StopIteration, np.linalg.LinAlgError, ValueError):
                return dict(feasible=False, G=None, reason="closed loop not SMS", newton=it, inner=inner)
            if not all(is_pd(y) for y in Y):
                return dict(feasible=False, G=None, reason="closed loop not SMS", newton=it, inner=inner)
            res = dict(feasible=True, G=F, K=K, reason="stabilizing solution", newton=it, inner=inner,
                       trace=float(sum(np.trace(f) for f in F)))
            if want_slope:
                try:
                    dG = st.solve([2.0 * gamma * (k.T @ k) for k in K], rtol=1e-5)
                    inner += st.iterations
                    res["slope"] = -float(sum(np.trace(d) for d in dG))
                except (StopIteration, np.linalg.LinAlgError, ValueError):
                    pass
            res["inner"] = inner
            return res
        try:
            st = game.stein(K)
            dG = st.solve(R, rtol=1e-7)     # inexact Newton: the next residual absorbs the error
            inner += st.iterations
        except (StopIteration, np.linalg.LinAlgError, ValueError):
            return dict(feasible=False, G=None, reason="linearized closed loop not SMS", newton=it, inner=inner)
        # Monotonicity: the increment must be ⪰ 0 (up to rounding).
        for d in dG:
            shift = 1e-6 * max(1.0, np.abs(d).max()) + 1e-12 * scale   # 10× the GMRES rtol
            if not is_pd(d + shift * np.eye(n)):
                return dict(feasible=False, G=None, reason="Newton increment indefinite: closed loop not SMS",
                            newton=it, inner=inner)
        G = [g + d for g, d in zip(G, dG)]
    return dict(feasible=None, G=None, reason=f"no decision after {maxit} Newton steps",
                newton=maxit, inner=inner)


# Growth of the relative step while walking away from a guess or up from the
# lower bound: doubling while the step is a few tol (a neighbour's guess is
# usually that close), then WALK_GROWTH-fold.  Doubling throughout took 15–25
# infeasible tests to climb from γ(0) = 6.6 to γ(0.02) = 27 on the 9-UAV mesh;
# overshooting costs less, since the fold model comes back down in a few tests.
WALK_GROWTH = 4.0


def _grow(step, tol):
    return step * (2.0 if step < 4 * tol else WALK_GROWTH)


def gamma_search(game: Game, lo: float, tol: float, hints=(), hi=None, max_tests=80, guess=None):
    """Safeguarded search for the smallest γ with a stabilizing solution.

    ``lo`` is a proven lower bound.  The Riccati solution has a fold at γ*
    (tr G(γ) ≈ t* − α√(γ − γ*) + β(γ − γ*)), so two certified points, each
    with tr G and tr dG/dγ (one extra Stein solve), predict γ*
    (:func:`_fold_estimate`).  A prediction is tested (the model errs high,
    so the test is usually feasible and the next prediction closer), and
    once it is within ``tol``/2 of the smallest certified γ the bracket is
    closed by a test at hi·(1 − 0.9 tol).
    Whenever the prediction is unusable the step is a plain (geometric)
    bisection, as in Appendix C.

    ``guess`` (e.g. the norm at a neighbouring sweep point) is straddled
    first by tests at guess·(1 ± 0.45 tol): if it is within tol/2 of the norm
    two tests decide.  ``hints`` are further points worth testing (a
    bracket); every hint is tested, never trusted.

    Returns
    -------
    dict with ``gamma`` (the smallest certified γ, an upper bound within
    ``tol`` relative of the infimum), ``lo``, ``hi``, ``tests``, ``newton``,
    ``inner``, ``undecided``.
    """
    stats = dict(tests=0, newton=0, inner=0, undecided=0)
    step = None          # relative step of the walk from the guess, continued by the expansion
    lo = max(lo, 0.0)
    feas = []            # (gamma, trace, slope) of certified points
    best = None          # (gamma, G)

    def test(g):
        nonlocal lo, hi, best
        G0 = best[1] if best is not None and best[0] > g else None
        r = newton_test(game, g, G0=G0, want_slope=True)
        stats["tests"] += 1
        stats["newton"] += r["newton"]
        stats["inner"] += r["inner"]
        if r["feasible"] is None:
            stats["undecided"] += 1
        if r["feasible"]:
            if hi is None or g < hi:
                hi, best = g, (g, r["G"])
            if r.get("slope") is not None and r["slope"] < 0:
                feas.append((g, r["trace"], r["slope"]))
        else:
            lo = max(lo, g)
        return r["feasible"]

    def closed():
        return hi is not None and hi - lo <= tol * hi

    if guess is not None and np.isfinite(guess) and guess > 0:
        # Straddle the guess, then walk away from it with steps growing
        # WALK_GROWTH-fold until the bracket closes or the walk turns (then
        # the model phase, which closes a wide bracket in a few tests).
        d = 0.45 * tol
        step = 2 * d
        if guess * (1 + d) > lo and test(guess * (1 + d)):
            g = guess * (1 - d)
            while not closed() and g > lo and stats["tests"] < 6 and test(g):
                g = hi * (1 - step)             # the first step (2d) closes the bracket if infeasible
                step = min(_grow(step, tol), 0.5)
        else:
            g = max(guess * (1 + d), lo) * (1 + step)
            while not closed() and stats["tests"] < 6 and not test(g):
                step = _grow(step, tol)
                g = lo * (1 + step)
    for g in hints:
        if closed():
            break
        if g and np.isfinite(g) and g > lo and (hi is None or g < hi):
            test(g)
    # Expand upwards from the lower bound; after hints (a neighbouring sweep
    # point) the norm is usually within a few per cent, so start small.
    step = (_grow(step, tol) if step else max(2 * tol, 1e-3)) if stats["tests"] else 1.0
    g = lo * (1.0 + step) if lo > 0 else 1.0
    while best is None:
        if stats["tests"] > max_tests:
            raise RuntimeError("no feasible γ found while expanding the bracket")
        if not test(g):
            step = _grow(step, tol)
            g = max(g, lo) * (1.0 + step)
    while not closed() and stats["tests"] <= max_tests:
        cand = _fold_estimate(feas, lo, hi, tol)
        width = hi - lo
        if cand is None or not (lo < cand < hi):
            test(math.sqrt(lo * hi) if lo > 0 else 0.5 * hi)
        elif hi - cand <= 0.5 * tol * hi:
            test(max(hi * (1.0 - 0.9 * tol), lo))       # expected infeasible: closes the bracket
        else:
            # The prediction errs high, so a test there is usually feasible
            # and gives the next, closer point; keep clear of the bracket ends.
            test(min(max(cand, lo + 0.05 * width), hi - 0.05 * width))
    stats.update(gamma=hi, lo=lo, hi=hi, G=best[1])
    return stats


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
        def resid(gs):
            e1, e2 = g1 - gs, g2 - gs
            M = np.array([[-0.5 / math.sqrt(e1), 1.0], [-0.5 / math.sqrt(e2), 1.0]])
            al, be = np.linalg.solve(M, [s1, s2])
            return (t1 - t2) + al * (math.sqrt(e1) - math.sqrt(e2)) - be * (e1 - e2)
        a = max(lo, 0.0)
        xs = np.linspace(a, g1, 65)[:-1]
        xs = np.append(xs, g1 - 1e-9 * g1)
        try:
            fs = [resid(x) for x in xs]
            for k in range(len(xs) - 1, 0, -1):       # the root nearest g1
                if np.sign(fs[k]) != np.sign(fs[k - 1]):
                    from scipy.optimize import brentq
                    cand = brentq(resid, xs[k - 1], xs[k], xtol=1e-3 * tol * g1)
                    break
        except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
            cand = None
    if cand is None:
        u1, u2 = 1.0 / s1 ** 2, 1.0 / s2 ** 2
        if u2 > u1:
            cand = g1 - u1 * (g2 - g1) / (u2 - u1)
    return cand
