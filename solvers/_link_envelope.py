"""∂γ/∂p_i of the H∞ norm of independent Bernoulli links, by the envelope theorem.

The i.i.d. bounded real lemma (thesis Theorem 5.3, one G because the modes
are i.i.d.) in moment form (:mod:`.mjls_links`) is

    t* = min t   s.t.   Λ(G, t, p) = E[M(θ)ᵀ W M(θ)] − diag(G, t I) ≼ 0,
    W = diag(G, I),   E[MᵀWM] = M̄ᵀWM̄ + Σ_i v_i M_iᵀWM_i,

with t = γ², M̄ = M₀ + Σ q_i M_i, q_i = 1 − p_i (θ_i = 1 means received) and
v_i = p_i(1 − p_i).  With the Lagrangian t + tr(ZΛ), Z ⪰ 0, the envelope
theorem gives dt*/dp_i = tr(Z ∂Λ/∂p_i) / tr(Z_ww) (stationarity in t fixes
tr Z_ww = 1; dividing by it makes any scaling of Z right), where

    ∂Λ/∂p_i = −(M_iᵀ W M̄ + M̄ᵀ W M_i) + (1 − 2p_i) M_iᵀ W M_i,

and dγ/dp_i = (dt*/dp_i) / (2γ).  Z is the second moment E[[x; w][x; w]ᵀ]
of the worst stationary disturbance.  Two independent routes to (G, Z):

* :func:`riccati_dual` — the Riccati game of Appendix C
  (:class:`._mjls_riccati.Game`) at γ within ~1e-9 of the norm (a bisection
  of Newton tests): its stabilizing G and worst-case gain K (w = K x, one K
  because w(k) cannot depend on θ(k)), and X the dominant eigenvector of
  the closed loop's second-moment operator X ↦ E[(A + BK) X (A + BK)ᵀ],
  whose spectral radius tends to 1 at the norm: Z = [I; K] X [I; K]ᵀ.
  Scales like the Riccati search (ARPACK, matrix-free, above 30 states).
  :func:`riccati_derivative` evaluates it at two γ just above the fold and
  extrapolates in √(γ − γ*) (the dual moves like that near the fold).
* :func:`lmi_dual` — the LMI above solved with cvxpy + Clarabel and its dual
  variable (``constraint.dual_value``): small systems only, the cross-check.

The γ values the ranking reports are certified by :func:`hinf_norm`; the
derivative is a first-order estimate from the near-fold dual, not certified.
Nothing here is public API.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import scipy.sparse.linalg as spla

from meshflight.components.errors import AnalysisError

from . import _mjls_riccati as _ric

#: relative gap hi/lo − 1 the Riccati bisection closes to before Z is formed
FOLD_GAP = 1e-9
#: states up to which the second-moment operator is formed as a dense n² × n² matrix
DENSE_STATES = 30


def _mean_block(m):
    A, B, C, D = m.mean()
    return np.block([[A, B], [C, D]])


def trace_derivatives(m, G, Z) -> np.ndarray:
    """tr(Z ∂Λ/∂p_i) for every link i of the moment form ``m``, with W = diag(G, I).

    Parameters
    ----------
    m : IndependentLinksMJLS
    G : (n, n) array
        The value matrix of the bounded real lemma.
    Z : (n + m, n + m) array
        The dual variable (any positive scaling).

    Returns
    -------
    ndarray
        One entry per link: −2 tr(L_iᵀ W M̄ Z R_iᵀ) + (1 − 2p_i) tr(L_iᵀ W L_i · R_i Z R_iᵀ).
    """
    n, q = m.n_states, m.n_outputs
    W = np.zeros((n + q, n + q))
    W[:n, :n] = G
    W[n:, n:] = np.eye(q)
    WMZ = W @ _mean_block(m) @ Z
    out = np.empty(m.n_links)
    for i, t in enumerate(m.links):
        cross = float(np.sum((t.L.T @ WMZ) * t.R))
        quad = float(np.sum((t.L.T @ W @ t.L) * (t.R @ Z @ t.R.T)))
        out[i] = -2.0 * cross + (1.0 - 2.0 * t.p) * quad
    return out


def envelope_derivative(m, G, Z, gamma) -> np.ndarray:
    """dγ/dp_i = tr(Z ∂Λ/∂p_i) / (2γ tr Z_ww) for every link (see the module docstring)."""
    n = m.n_states
    zww = float(np.trace(Z[n:, n:]))
    if not (zww > 0 and math.isfinite(zww)):
        raise AnalysisError(f"envelope derivative: the dual has tr Z_ww = {zww:g}; no worst-case disturbance")
    return trace_derivatives(m, G, Z) / (zww * 2.0 * gamma)


# ---------------------------------------------------------------------------
def _game(m):
    eq = m.equivalent()
    p = np.asarray(eq.P[0], dtype=float)
    P = np.tile(p, (len(p), 1))
    return _ric.Game(list(eq.A), list(eq.B), list(eq.C), list(eq.D), P, p, True)


def _fold(game, lo, hi, gap):
    """Bisect Newton tests down to the fold: (γ_hi, G, K, achieved gap). lo: not shown feasible."""
    r = _ric.newton_test(game, hi)
    for _ in range(40):                          # the given hi may sit a rounding below the fold
        if r["feasible"]:
            break
        lo, hi = hi, hi * 1.0001
        r = _ric.newton_test(game, hi)
    if not r["feasible"]:
        raise AnalysisError(f"envelope derivative: no stabilizing Riccati solution found up to γ = {hi:.6g}")
    G, K = r["G"], r["K"]
    lo = min(lo, hi * (1 - 1e-3)) if lo > 0 else hi * 0.5
    while hi / lo - 1 > gap:
        g = math.sqrt(lo * hi)
        t = _ric.newton_test(game, g, G0=G, K0=K)
        if t["feasible"]:
            hi, G, K = g, t["G"], t["K"]
        elif t["feasible"] is False:
            lo = g
        else:                                    # undecided: stop where the verdicts are sure
            break
    return hi, G[0], K[0], hi / lo - 1


def _closed_loop_terms(m, K):
    """Ā + B̄K and the link factors (L_i^x, R_i [I; K]) of the closed loop, with their variances."""
    n = m.n_states
    A, B, _, _ = m.mean()
    J = np.vstack([np.eye(n), K])
    terms = [(math.sqrt(t.variance) * t.L[:n], t.R @ J) for t in m.links if t.variance > 0]
    return A + B @ K, terms


def dominant_moment(m, K) -> tuple[np.ndarray, float]:
    """(X, ρ): the dominant eigenvector (trace 1, PSD) and eigenvalue of X ↦ E[(A + BK) X (A + BK)ᵀ]."""
    n = m.n_states
    Acl, terms = _closed_loop_terms(m, K)
    if n <= DENSE_STATES:
        T = np.kron(Acl, Acl) + sum(np.kron(Lx @ U, Lx @ U) for Lx, U in terms)
        lam, vec = np.linalg.eig(T)
        k = int(np.argmax(lam.real))
        rho, v = float(lam[k].real), vec[:, k].real
    else:
        def matvec(v):
            X = v.reshape(n, n)
            Y = Acl @ X @ Acl.T
            for Lx, U in terms:
                Y += Lx @ (U @ X @ U.T) @ Lx.T
            return Y.reshape(-1)
        op = spla.LinearOperator((n * n, n * n), matvec=matvec, dtype=float)
        v0 = np.eye(n).reshape(-1)
        lam, vec = spla.eigs(op, k=1, which="LR", v0=v0, tol=1e-12, maxiter=20000)
        rho, v = float(lam[0].real), vec[:, 0].real
    X = v.reshape(n, n)
    X = 0.5 * (X + X.T)
    X /= np.trace(X)
    return X, rho


def riccati_dual(m, gamma, lower=0.0, gap=FOLD_GAP) -> dict:
    """(G, Z) at the fold of the Riccati game, within ``gap`` (relative) of the norm.

    Parameters
    ----------
    m : IndependentLinksMJLS
    gamma : float
        A γ at or just above the norm (``hinf_norm``'s value: its search's feasible end).
    lower : float
        A γ below the norm (a certified lower bound), or 0.
    gap : float
        Relative width the Newton-test bisection is closed to.

    Returns
    -------
    dict
        ``gamma`` (the feasible end of the bisection), ``gap`` (reached), ``G``, ``K``, ``X``,
        ``Z`` = [I; K] X [I; K]ᵀ, ``rho`` (radius of the closed-loop second-moment operator,
        → 1 at a fold), ``psd_error`` (most negative eigenvalue of X over its largest).
    """
    with _ric.blas_threads(_ric.threads_for(m.n_states)):
        game = _game(m)
        g, G, K, reached = _fold(game, float(lower), float(gamma), gap)
        X, rho = dominant_moment(m, K)
    J = np.vstack([np.eye(m.n_states), K])
    ev = np.linalg.eigvalsh(X)
    return dict(gamma=g, gap=reached, G=G, K=K, X=X, Z=J @ X @ J.T, rho=rho,
                psd_error=float(max(0.0, -ev[0]) / max(ev[-1], 1e-300)))


#: relative offsets above the bisection's fold at which the derivative is evaluated and extrapolated
OFFSETS = (1e-6, 2.5e-5)


def _point_above(m, game, g, start):
    """Newton test at g (warm from a point above, else cold) → (result, X, ρ, D) or None when not feasible."""
    G0, K0 = start if start is not None else (None, None)
    t = _ric.newton_test(game, g, G0=G0, K0=K0, want_slope=True)
    if not t["feasible"] or t.get("slope") is None or not t["slope"] < 0:
        return None
    K = t["K"][0]
    X, rho = dominant_moment(m, K)
    J = np.vstack([np.eye(m.n_states), K])
    return t, X, rho, envelope_derivative(m, t["G"][0], J @ X @ J.T, g)


def riccati_derivative(m, gamma, lower=0.0) -> dict:
    """dγ/dp_i from the Riccati dual, extrapolated to the fold.

    Near the fold G, K and hence Z move like √(γ − γ*) (the fold model of
    :mod:`._hinf_search`), so a dual taken a little above the norm errs by
    c·√(γ − γ*) — measured 1 % on the 3×3 helicopter mesh at 2e-5 above it,
    where the Newton verdicts of the bisection stop being reliable (its last
    iterates are not converged fixed points).  So the derivative is
    evaluated at two γ above the bisection's fold (:data:`OFFSETS`, each a
    Newton test started above it), γ* is located where 1/(d tr G/dγ)² —
    linear in γ near the fold — vanishes, and D = D* + c√(γ − γ*) is solved
    for D*.

    Returns
    -------
    dict
        ``dgamma_dp`` (D*), ``near`` (D at the lower point), ``gamma`` (γ*
        extrapolated), ``fold`` (the bisection's feasible end), ``gap``, ``rho``
        and ``psd_error`` at the lower point, ``offsets`` used.
    """
    with _ric.blas_threads(_ric.threads_for(m.n_states)):
        game = _game(m)
        g1, _, _, reached = _fold(game, float(lower), float(gamma), FOLD_GAP)
        for scale in (1.0, 4.0, 16.0):            # the fold's verdicts may be noisy: move up if need be
            da, db = (scale * d for d in OFFSETS)
            top = _point_above(m, game, g1 * (1 + db), None)
            low = None if top is None else _point_above(m, game, g1 * (1 + da), (top[0]["G"], top[0]["K"]))
            if low is not None:
                break
        else:
            raise AnalysisError(f"envelope derivative: no stabilizing Riccati solution just above γ = {g1:.8g}")
    ga, gb = g1 * (1 + da), g1 * (1 + db)
    ua, ub = 1.0 / low[0]["slope"] ** 2, 1.0 / top[0]["slope"] ** 2
    gstar = ga - ua * (gb - ga) / (ub - ua) if ub > ua else ga
    ea, eb = max(ga - gstar, 0.0), gb - gstar
    Da, Db = low[3], top[3]
    Dstar = (Da * math.sqrt(eb) - Db * math.sqrt(ea)) / (math.sqrt(eb) - math.sqrt(ea))
    ev = np.linalg.eigvalsh(low[1])
    return dict(dgamma_dp=Dstar, near=Da, gamma=gstar, fold=g1, gap=reached, rho=low[2],
                psd_error=float(max(0.0, -ev[0]) / max(ev[-1], 1e-300)), offsets=(da, db),
                extrapolation=float(np.max(np.abs(Dstar - Da)) / max(np.max(np.abs(Dstar)), 1e-300)))


def lmi_dual(m) -> dict:
    """(γ, G, Z) from the moment-form LMI min t s.t. Λ(G, t, p) ≼ 0 (cvxpy + Clarabel; n ≲ 40).

    Built from M̄ and the link terms directly (not from the 2k-mode equivalent the Riccati
    route uses), so that the two routes share no code beyond the model.
    """
    import cvxpy as cp
    n, nw, q = m.n_states, m.n_inputs, m.n_outputs
    Mbar = _mean_block(m)
    G = cp.Variable((n, n), symmetric=True)
    t = cp.Variable(nonneg=True)
    W = cp.bmat([[G, np.zeros((n, q))], [np.zeros((q, n)), np.eye(q)]])
    E = Mbar.T @ W @ Mbar
    for lt in m.links:
        if lt.variance > 0:
            Mi = lt.L @ lt.R
            E = E + lt.variance * (Mi.T @ W @ Mi)
    R = cp.bmat([[G, np.zeros((n, nw))], [np.zeros((nw, n)), t * np.eye(nw)]]) - E
    lmi = 0.5 * (R + R.T) >> 0
    prob = cp.Problem(cp.Minimize(t), [lmi, G >> 0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        prob.solve(solver=cp.CLARABEL)
    if prob.status not in ("optimal", "optimal_inaccurate") or t.value is None:
        raise AnalysisError(f"lmi_dual: Clarabel status {prob.status!r}")
    Z = 0.5 * (lmi.dual_value + lmi.dual_value.T)
    return dict(gamma=math.sqrt(max(float(t.value), 0.0)), G=np.asarray(G.value), Z=Z, status=prob.status)
