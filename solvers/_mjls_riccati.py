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

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse.linalg as spla

from . import _mjls_lowrank as _lr

from ._blas import blas_threads, threads_for  # noqa: E402,F401  (the kernels' BLAS control, re-exported)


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
@dataclass(frozen=True)
class KernelOptions:
    """How the Stein equations are solved (configuration as an argument, not a module flag).

    Attributes
    ----------
    lowrank : bool
        i.i.d. modes with low-rank deviations use SMW Stein solves
        (:mod:`._mjls_lowrank`); False forces the generic path.
    dense_unknowns : int
        n² (or N·n²) up to which the Kronecker matrix is formed; above, GMRES
        (measured faster from n ≈ 20).  0 forces GMRES.
    """

    lowrank: bool = True
    dense_unknowns: int = 256


#: the defaults every caller gets unless it passes ``options=``
DEFAULT_OPTIONS = KernelOptions()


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
    options : KernelOptions, optional
        Dense Kronecker solve or GMRES (default :data:`DEFAULT_OPTIONS`).
    """

    def __init__(self, F, P, p, iid: bool, options: KernelOptions | None = None):
        opts = DEFAULT_OPTIONS if options is None else options
        self.F, self.P, self.p, self.iid = F, P, p, iid
        self.n = F[0].shape[0]
        self.N = len(F)
        self.nu = 1 if iid else self.N
        self.dense = self.nu * self.n * self.n <= opts.dense_unknowns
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
            # As in _mjls_lowrank._gmres: a residual relative to ‖R‖ alone is
            # unreachable when ‖X‖ ≫ ‖R‖ (ρ(L) near 1), so rounding is allowed for.
            res = np.linalg.norm(matvec(x) - b)
            if not np.isfinite(res) or res > max(1e3 * rtol, 1e-9) * np.linalg.norm(b) \
                    + _lr.ROUNDING_FLOOR * np.linalg.norm(x):
                raise _lr.IterativeSolveError(f"GMRES did not converge (info={info}, residual {res:.2e})")
        return [sym(X) for X in split(x)]


def sms_by_lyapunov(A, P, p, iid) -> bool:
    """SMS test by one generalized Lyapunov solve (Theorem 5.1/5.2 as equations).

    X − L(X) = I has a positive definite solution iff ρ(L) < 1 (L is a
    positive operator; X = Σ_k Lᵏ(I)).  One Stein solve costs far less than
    the ARPACK eigenvalue at n = 150 (measured 50 ms against 1 s).
    """
    X = lyapunov_solution(A, P, p, iid)
    return X is not None and all(np.all(np.isfinite(x)) and is_pd(x) for x in X)


def lyapunov_solution(A, P, p, iid, options: KernelOptions | None = None):
    """X − L(X) = I for the open loop (list of solutions), or None if the solve failed."""
    opts = DEFAULT_OPTIONS if options is None else options
    n = A[0].shape[0]
    try:
        solve = open_loop_solver(A, P, p, iid, opts, lowrank=opts.lowrank)
        return solve([np.eye(n)] * (1 if iid else len(A)), rtol=1e-9)
    except (np.linalg.LinAlgError, ValueError):
        return None


def open_loop_solver(A, P, p, iid, options: KernelOptions | None = None, lowrank: bool = True, maxiter=400):
    """``solve(R, rtol) -> X`` for X − L(X) = R of the open loop (lists, as :meth:`Stein.solve`).

    i.i.d. modes whose deviations are low rank get the low-rank solver
    (exact Woodbury reference, then preconditioned GMRES; its rtol is at
    most 1e-10), everything else :class:`Stein`.  A lost-packet mode with
    ρ = 1 makes plain GMRES crawl (~20 000 iterations on the lossy platoon),
    which is why callers that can do without a solve pass a small ``maxiter``.
    """
    opts = DEFAULT_OPTIONS if options is None else options
    n = A[0].shape[0]
    if iid and lowrank and n * n > opts.dense_unknowns:
        factors = _lr.deviation_factors(list(A), p)
        if factors is not None:
            solver = _lr.ClosedLoopSolver(list(A), [np.zeros((n, 0))] * len(A), p, factors)
            return lambda R, rtol=1e-10: [solver.solve(None, R[0], rtol=min(rtol, 1e-10))[0]]
    st = Stein(list(A), P, p, iid, opts)
    return lambda R, rtol=1e-9: st.solve(R, rtol=rtol, maxiter=maxiter)


# ---------------------------------------------------------------------------
# H∞ Riccati equation (C.16) and its coupled form
class Game:
    """The disturbance game behind the MJLS bounded real lemma.

    For the i.i.d. case (thesis C.16) with M_j = [[A_j, B_j], [C_j, D_j]]::

        H(G)  = Σ_j p_j M_jᵀ diag(G, I) M_j = [[Hxx, Hxw], [Hwx, Hww]]
        F(G)  = Hxx + Hwxᵀ (γ²I − Hww)⁻¹ Hwx,   K = (γ²I − Hww)⁻¹ Hwx

    and for general P the same per mode with G replaced by
    E_i(G) = Σ_j p_ij G_j and only M_i (mode-dependent bounded real lemma).
    ``options`` (:class:`KernelOptions`, default :data:`DEFAULT_OPTIONS`) chooses
    the Stein solver of every Newton step.
    """

    def __init__(self, A, B, C, D, P, p, iid, options: KernelOptions | None = None):
        self.options = opts = DEFAULT_OPTIONS if options is None else options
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
        if iid and self.n * self.n > opts.dense_unknowns and opts.lowrank:
            factors = _lr.deviation_factors(self.AB, p)
            if factors is not None:
                self.lowrank = _lr.ClosedLoopSolver(A, B, p, factors)

    def perturbed(self, E) -> "Game":
        """The same game with E ≻ 0 added to the state weight (CᵀC → CᵀC + E).

        A stabilizing solution G of the perturbed equation satisfies
        G − F(G) = E ≻ 0 for the original one: the strict Theorem 5.3
        inequality that certifies an upper bound (:mod:`._hinf_certificate`).
        """
        g = Game.__new__(Game)
        g.__dict__.update(self.__dict__)
        n = self.n
        g.H0 = [h.copy() for h in self.H0]
        for h in g.H0:
            h[:n, :n] += E
        return g

    def expect(self, G):
        if self.iid:
            return G
        return [sum(self.P[i, j] * G[j] for j in range(self.N) if self.P[i, j]) for i in range(self.N)]

    def hamiltonian(self, G):
        """H(G) blocks, one per unknown."""
        k = self.n + self.m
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
        return Stein(self.closed_loop(K), self.P, self.p, self.iid, self.options)


class _LowRankStein:
    """The :class:`Stein` interface on a shared :class:`_mjls_lowrank.ClosedLoopSolver`."""

    def __init__(self, solver, K):
        self.solver, self.K, self.iterations = solver, K, 0

    def solve(self, R, x0=None, rtol=1e-11, maxiter=None):
        X, its = self.solver.solve(self.K, R[0], rtol=min(rtol, 1e-9))
        self.iterations += its
        return [X]




def _undecided(reason, it, inner):
    return dict(feasible=None, G=None, reason=reason, newton=it, inner=inner, policy=None)


def _fixed_point(st, F, K, gamma, want_slope, it, inner, policy):
    """Verdict at a converged iterate: feasible iff X − L(X) = I has a positive definite solution."""
    n, nu = F[0].shape[0], len(F)
    try:
        Y = st.solve([np.eye(n)] * nu, rtol=1e-10)
        inner += st.iterations
    except (np.linalg.LinAlgError, ValueError) as e:
        return _undecided(f"closed-loop Lyapunov solve failed: {e}", it, inner)
    if not all(np.all(np.isfinite(y)) and is_pd(y) for y in Y):
        return dict(feasible=False, G=None, reason="fixed point not stabilizing: closed loop not SMS",
                    newton=it, inner=inner, policy=policy)
    res = dict(feasible=True, G=F, K=K, reason="stabilizing solution", newton=it, inner=inner,
               trace=float(sum(np.trace(f) for f in F)), policy=K)
    if want_slope:
        try:
            dG = st.solve([2.0 * gamma * (k.T @ k) for k in K], rtol=1e-6)
            res["inner"] = inner + st.iterations
            res["slope"] = -float(sum(np.trace(d) for d in dG))
        except (np.linalg.LinAlgError, ValueError):
            pass
    return res


def _increments_psd(dG, G, scale) -> bool:
    """R ⪰ 0 at every iterate (convexity), so dG = (I − L)⁻¹R ⪰ 0 when ρ(L) < 1; tested up to the solve's error.

    A step at the rounding level of G counts as converged: its sign means nothing.
    """
    n = G[0].shape[0]
    gscale = max(1.0, max(np.abs(g).max() for g in G))
    for d in dG:
        if not np.all(np.isfinite(d)):
            return False
        if np.abs(d).max() <= 1e-9 * gscale:
            continue
        shift = 1e-6 * max(1.0, np.abs(d).max()) + 1e-12 * scale
        if not is_pd(d + shift * np.eye(n)):
            return False
    return True


def newton_test(game: Game, gamma: float, G0=None, K0=None, rtol=1e-10, maxit=60, want_slope=False):
    """Decide ‖S‖∞ < γ by Newton's method on the Riccati equation.

    Newton's method here is policy iteration for the disturbance: with
    K_k the worst-case gain for G_k, G_{k+1} is the exact value (the cost
    E Σ ‖z‖² − γ²‖w‖² as a quadratic form in x) of the policy w = K_k x,
    found by one generalized Stein solve.  Started from G0 = 0 (K = 0, the
    SMS open loop) or from the value of a policy at a larger γ, the values
    increase (F is convex and monotone) and stay below the stabilizing
    solution when it exists (thesis Lemmas C.3–C.5; Dragan, Morozan &
    Stoica 2010).  So:

    * feasible (True): a fixed point whose closed loop is SMS (X − L(X) = I
      has a positive definite solution) — the stabilizing solution;
    * infeasible (False): V = γ²I − Hww loses positive definiteness at the
      value of a policy (that policy is a disturbance with gain above γ, the
      witness of :mod:`._hinf_certificate`), or an increment is indefinite /
      a Stein solve has a non-definite solution (ρ(L) ≥ 1), or the values
      grow without bound (Lemma C.5);
    * undecided (None): a linear solve failed numerically, or no decision
      within ``maxit`` steps.  Never read as infeasible: that conflation made
      the test flip between feasible and infeasible along γ (issue 11).

    Parameters
    ----------
    game : Game
    gamma : float
    G0, K0 : list of arrays, optional
        A starting value and the policy it is the value of (at a γ ≥ this one).
    want_slope : bool
        Also return ``slope`` = d tr G / dγ at a feasible point (one Stein solve).

    Returns
    -------
    dict with ``feasible`` (True/False/None), ``G``, ``K``, ``reason``,
    ``newton``, ``inner``, ``policy`` (the gain whose value is the last
    iterate: the lower-bound witness when infeasible) and, when feasible,
    ``trace`` and optionally ``slope``.
    """
    n, nu = game.n, game.nu
    if G0 is None:
        G = [np.zeros((n, n)) for _ in range(nu)]
        policy = [np.zeros((game.m, n)) for _ in range(nu)]
    else:
        G = [g.copy() for g in G0]
        policy = None if K0 is None else [k.copy() for k in K0]
    inner = 0
    prev = math.inf
    for it in range(1, maxit + 1):
        F, K, ok = game.step(G, gamma)
        if not ok:
            return dict(feasible=False, G=None, reason="V not positive definite (Lemma C.3/C.4)",
                        newton=it, inner=inner, policy=policy)
        R = [sym(f - g) for f, g in zip(F, G)]
        rn = max(np.abs(r).max() for r in R)
        scale = max(1.0, max(np.abs(f).max() for f in F))
        if not np.isfinite(rn) or scale > 1e14:
            return dict(feasible=False, G=None, reason="Riccati iterates unbounded (Lemma C.5)",
                        newton=it, inner=inner, policy=policy)
        try:
            st = game.stein(K)
        except (np.linalg.LinAlgError, ValueError) as e:
            return _undecided(f"Stein factorization failed: {e}", it, inner)
        # Converged: the residual is below rtol, or it has stopped falling at
        # the rounding floor (quadratic convergence ended above a tight rtol).
        if rn <= rtol * scale or (rn <= 1e-8 * scale and rn > 0.25 * prev):
            return _fixed_point(st, F, K, gamma, want_slope, it, inner, policy)
        try:
            dG = st.solve(R, rtol=1e-8)     # inexact Newton: the next residual absorbs the error
            inner += st.iterations
        except (np.linalg.LinAlgError, ValueError) as e:
            return _undecided(f"Newton step: Stein solve failed: {e}", it, inner)
        if not _increments_psd(dG, G, scale):
            return dict(feasible=False, G=None, reason="Newton increment indefinite: closed loop not SMS",
                        newton=it, inner=inner, policy=policy)
        G = [g + d for g, d in zip(G, dG)]
        policy = K
        prev = rn
    return _undecided(f"no decision after {maxit} Newton steps", maxit, inner)
