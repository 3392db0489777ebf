"""The lower end of a certified H∞ bracket: disturbances whose gain is proven (see :mod:`._hinf_certificate`).

A frequency witness for one mode; for MJLS a disturbance w(0) = w₀, a
schedule of gains, then a policy w = Kx forever, whose energies are
propagated with residual error bounds (:func:`check_lower`); value iteration
from a policy's value finds one above a target (:func:`lower_witness`).
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from . import _mjls_riccati as _ric
from ._hinf_base import EPS, LowerCertificate, _Modes

__all__ = ["mean_lower_bound", "frequency_witness", "check_lower", "policy_value", "witness_steps", "lower_witness", "WITNESS_FLOPS"]


def frequency_witness(m, n_grid=256) -> LowerCertificate | None:
    """Single mode: ‖G‖∞ ≥ σ̄(G(e^{iω})) at the peak of a frequency grid, refined locally.

    A sinusoid at ω with the top right singular vector is a disturbance whose
    gain tends to σ̄(G(e^{iω})) (the definition of the H∞ norm as a peak over
    frequency); the check is one complex solve at the stored ω.
    """
    md = _Modes(m)
    if md.N != 1 or md.n == 0:
        return None
    A, B, C, D = md.A[0], md.B[0], md.C[0], md.D[0]
    H, Q = sla.hessenberg(A, calc_q=True)
    Bh, Ch = Q.T @ B, C @ Q

    def sig(w):
        X = sla.solve(np.exp(1j * w) * np.eye(md.n) - H, Bh)
        return float(np.linalg.norm(Ch @ X + D, 2))
    lam = np.linalg.eigvals(A)
    ws = np.unique(np.concatenate([np.linspace(0.0, np.pi, n_grid), np.abs(np.angle(lam))]))
    vals = [sig(w) for w in ws]
    k = int(np.argmax(vals))
    a, b = ws[max(k - 1, 0)], ws[min(k + 1, len(ws) - 1)]
    from scipy.optimize import minimize_scalar
    if b > a:
        r = minimize_scalar(lambda w: -sig(w), bounds=(a, b), method="bounded", options={"xatol": 1e-12})
        w_best = r.x if -r.fun > vals[k] else ws[k]
    else:
        w_best = ws[k]
    s_check = sig(w_best)
    # Two solvers of the same complex system differed by 5e-13 relative on the
    # lossy platoon (ω near an eigenvalue of A); 1e-9 leaves room for any check.
    g = s_check * (1 - 1e-9)
    return LowerCertificate(g, (), np.array([w_best]), None, s_check ** 2, 1.0, 1e-9, g > 0, (), math.nan)


# ---------------------------------------------------------------------------
# Lower bound
class _Policy:
    """Closed-loop maps of a disturbance policy w(k) = K_θ x(k) (one K for i.i.d. modes)."""

    def __init__(self, md: _Modes, K):
        self.md = md
        Kc = [K[0]] * md.N if md.iid else list(K)
        self.F = [a + b @ k for a, b, k in zip(md.A, md.B, Kc)]
        CK = [c + d @ k for c, d, k in zip(md.C, md.D, Kc)]
        if md.iid:
            self.Qz = [_ric.sym(sum(pj * ck.T @ ck for pj, ck in zip(md.p, CK)))]
            self.Qw = [K[0].T @ K[0]]
        else:
            self.Qz = [ck.T @ ck for ck in CK]
            self.Qw = [k.T @ k for k in Kc]

    def L(self, X):
        """X ↦ E[F_θᵀ X_θ' F_θ] (the value recursion's linear part)."""
        md = self.md
        if md.iid:
            return [_ric.sym(sum(pj * f.T @ X[0] @ f for pj, f in zip(md.p, self.F)))]
        E = md.expect(X)
        return [_ric.sym(f.T @ e @ f) for f, e in zip(self.F, E)]


def _tail(md: _Modes, K, game):
    """P_z, P_w, X_I of following K forever, and the residual norms of their Stein equations."""
    pol = _Policy(md, K)
    nu = 1 if md.iid else md.N
    st = game.stein(list(K))
    rhs = (pol.Qz, pol.Qw, [np.eye(md.n)] * nu)
    sols = [st.solve(list(Q), rtol=1e-11) for Q in rhs]
    res = []
    for X, Q in zip(sols, rhs):
        LX = pol.L(X)
        res.append(max(np.linalg.norm(_ric.sym(x - lx - q), 2) for x, lx, q in zip(X, LX, Q)))
    return sols, res


def check_lower(m, K, schedule=(), game=None) -> LowerCertificate:
    """The certified gain of the best disturbance of this shape (module docstring).

    w(0) = w₀; then the gains of ``schedule`` (last entry first: w(1) uses
    schedule[-1], …, w(len) uses schedule[0]); then ``K`` forever.  The
    energies are propagated backward from the exact tail values with the
    stored gains, together with the chain of (I − L_K)⁻¹(I) that bounds the
    effect of the tail's residual.
    """
    md = _Modes(m)
    K = [np.asarray(k, dtype=float) for k in K]
    if game is None:
        game = _ric.Game(md.A, md.B, md.C, md.D, md.P, md.p, md.iid)
    fail = LowerCertificate(0.0, tuple(K), np.zeros(md.m), None, math.nan, math.nan, math.inf, False)
    try:
        (Z, W, X), (rz, rw, rI) = _tail(md, K, game)
    except (np.linalg.LinAlgError, ValueError):
        return fail
    if not all(np.all(np.isfinite(x)) and _ric.is_pd(x) for x in X) or rI >= 0.5:
        return fail                      # the tail is not shown SMS: its energies are unknown
    X = [x / (1.0 - rI) for x in X]      # ⪰ (I − L_K)⁻¹(I), rounding included
    amp = max(float(np.linalg.eigvalsh(x)[-1]) for x in X)
    for Kj in schedule:
        pol = _Policy(md, [np.asarray(k, dtype=float) for k in Kj])
        Z = [lz + q for lz, q in zip(pol.L(Z), pol.Qz)]
        W = [lw + q for lw, q in zip(pol.L(W), pol.Qw)]
        X = pol.L(X)
    EZ, EW, EX = md.expect(Z), md.expect(W), md.expect(X)
    # Rounding of the backward products: ~ε·size per step, relative to the values.
    steps = len(schedule) + 1
    starts = [None] if md.iid else list(range(md.N))
    best = fail
    for i0 in starts:
        js, wt = (range(md.N), md.p) if i0 is None else ([i0], {i0: 1.0})
        Az = _ric.sym(sum(wt[j] * (md.D[j].T @ md.D[j] + md.B[j].T @ EZ[j] @ md.B[j]) for j in js))
        Bw = _ric.sym(np.eye(md.m) + sum(wt[j] * md.B[j].T @ EW[j] @ md.B[j] for j in js))
        Bx = sum(wt[j] * md.B[j].T @ EX[j] @ md.B[j] for j in js)
        lam, vec = sla.eigh(Az, Bw)
        w0 = vec[:, -1] / np.linalg.norm(vec[:, -1])
        ez, ew = float(w0 @ Az @ w0), float(w0 @ Bw @ w0)
        err = float(max(rz, rw) * (w0 @ Bx @ w0)) + 64 * steps * md.n * EPS * (abs(ez) + abs(ew))
        g2 = (ez - err) / (ew + err)
        if g2 > 0 and math.sqrt(g2) > best.gamma:
            best = LowerCertificate(math.sqrt(g2), tuple(K), w0, i0, ez, ew, err, True,
                                    tuple(tuple(k) for k in schedule), amp)
    return best


def policy_value(game, K, gamma):
    """Value matrix of following K forever at γ (E Σ ‖z‖² − γ²‖w‖² as a form in x)."""
    md_p, md_i = game.p, game.iid
    A, C, D = game.A, game.C, game.D
    N = len(A)
    Kc = [K[0]] * N if md_i else list(K)
    if md_i:
        Q = sum(pj * (c + d @ k).T @ (c + d @ k) for pj, c, d, k in zip(md_p, C, D, Kc)) - gamma ** 2 * K[0].T @ K[0]
        Qs = [_ric.sym(Q)]
    else:
        Qs = [_ric.sym((c + d @ k).T @ (c + d @ k) - gamma ** 2 * k.T @ k) for c, d, k in zip(C, D, Kc)]
    return game.stein(list(K)).solve(Qs, rtol=1e-11)


WITNESS_FLOPS = 6e9       # work budget of one value iteration (≈ 2 s on the two-core machine)


def witness_steps(game) -> int:
    """Value-iteration steps within WITNESS_FLOPS (≈ 4 N (n+m)³ flops a step), at most 20 000."""
    k = game.n + game.m
    return int(max(200, min(20000, WITNESS_FLOPS / (4.0 * game.N * k ** 3))))


def lower_witness(game, m, gamma, K_start, max_steps=20000) -> LowerCertificate | None:
    """A disturbance with gain above γ, by value iteration from a policy's value.

    From G = value of ``K_start`` (an SMS policy, e.g. the last one of a
    Newton test that broke down at γ), G ← F(G) is the value of one more
    greedy stage in front; it increases (F(G) ⪰ G for a policy's value) and,
    γ being below the norm, eventually V = γ²I − Hww(G) loses positive
    definiteness (the finite-horizon game is unbounded).  The recorded
    greedy gains and the tail K_start are then checked by
    :func:`check_lower`.  None when no breakdown within ``max_steps``.
    """
    try:
        G = policy_value(game, K_start, gamma)
    except (np.linalg.LinAlgError, ValueError):
        return None
    schedule = []
    for _ in range(max_steps + 1):
        F, K, ok = game.step(G, gamma)
        if not ok:
            return check_lower(m, K_start, schedule, game)
        if not all(np.all(np.isfinite(f)) for f in F):
            return None
        schedule.append(K)
        G = F
    return None


def mean_lower_bound(m) -> float:
    """A lower bound on the i.i.d. H∞ norm from the mean dynamics.

    θ(k) is independent of x(k), so E x obeys the LTI system
    (Ā, B̄, C̄, D̄) = Σ_j p_j (A_j, B_j, C_j, D_j), and E‖z‖² ≥ ‖E z‖²: any
    gain of the mean system at any frequency bounds ‖S‖∞ from below.
    """
    p = m.P[0]
    Ab, Bb, Cb, Db = (sum(pj * M for pj, M in zip(p, Ms)) for Ms in (m.A, m.B, m.C, m.D))
    n = m.n_states
    lam = np.linalg.eigvals(Ab)
    ws = np.concatenate([np.linspace(0.0, np.pi, 17), np.abs(np.angle(lam[np.abs(lam) > 0.5]))[:64]])
    best = 0.0
    H, Q = sla.hessenberg(Ab, calc_q=True)
    Bh, Ch = Q.T @ Bb, Cb @ Q
    for w in ws:
        X = sla.solve(np.exp(1j * w) * np.eye(n) - H, Bh)
        best = max(best, np.linalg.norm(Ch @ X + Db, 2))
    return float(best)
