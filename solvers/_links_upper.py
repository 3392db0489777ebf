"""Certified H∞ of a large moment form without a γ search: lower end first, then one Newton sequence above it.

For formations too large for the γ search of :func:`._links_hinf.hinf_norm`
(each Newton test is several Stein solves of order n = 1504 on the 10×10
UAV mesh), the bracket is built the other way round:

1. the open loop's two Stein solves, V − L₀(V) = E[CᵀC] (to 1e-11) and
   X₀ − L₀(X₀) = I (to 1e-6; it only bounds V's rounding), by
   :class:`~._links_game.MomentStein` at K = 0, preconditioned by the
   structured Schur form of :mod:`._stein_structured`;
2. the lower end γ_lo: the best deterministic sinusoid from those two solves
   (:mod:`._hinf_sinusoid`, with the low-rank expectations of
   :func:`moment_spread`), which is at the norm on the UAV meshes;
3. the upper end at γ_hi = γ_lo (1 + c·tol), c = 0.5 then 0.8 (then 4, 32:
   certified, but wider than tol): inexact Newton (policy iteration, thesis
   eq. C.16) from G₁ = V, the value of the policy w = 0 — the monotone
   sequence of :func:`._mjls_riccati.newton_test` — each Stein solve to a
   relative residual η_k = min(10⁻², r_k), r_k the scaled Riccati residual
   (Eisenstat & Walker 1996: the quadratic convergence is kept), to 10⁻¹⁰
   once r_k ≤ 10⁻⁷.  If V = γ²I − Hww breaks at a policy value, γ_hi is below
   the norm and the next c is tried;
4. at each value G of a policy K with r_k ≤ ATTEMPT, a strict certificate
   G + εX with X − L_K(X) ≈ I (one loose Stein solve).  The Schur
   complement of Λ(G + εX) is ≈ ε(X − L_K X) − R − ε² Hxw(X)V⁻¹Hwx(X)
   (R ⪰ 0 the Riccati residual), so ε is taken between λmax(R) and
   1/λmax(V^{-½}Hwx(X)Hxw(X)V^{-½}) (:func:`_eps_candidates`), and
   :func:`._links_hinf.check_upper` — in double-double above
   LONG_DOUBLE_SIZE (:mod:`._links_check`) — decides; nothing else is trusted.

Measured on the 10×10 mesh (1504 states, 99 links, load ~2 on 2 cores):
γ_lo = 389.0211 in 11 s, 8 Newton steps at γ_hi = 389.2156, the certificate
(ε between 1e-8 and 4e-7; scaled margin 5e-9 – 1.2e-8 against bounds
1.6e-10 – 3e-10) in 60 s: bracket ratio 5.0e-4, 71 s in all.  The worst-case
closed loop there has ρ(L_K) ≈ 1 − 2e-7 (X_K up to 4e6), which is why ε is
small and the check needs more than long double.  If no offset certifies, the
upper end falls back to the open-loop certificate of
:func:`._links_hinf.lyapunov_bracket` (from the same two solves) and the
status is ``numerical_trouble``.  Nothing here is public API.
"""
from __future__ import annotations

import math
import time

import numpy as np

from . import _mjls_riccati as _ric

__all__ = ["certify_search_free", "newton_upper", "moment_spread", "open_loop_solves", "SEARCH_FREE_STATES",
           "OFFSETS"]

#: n above which :func:`._links_hinf.hinf_norm` takes this route instead of the γ search
SEARCH_FREE_STATES = 600
#: γ_hi = γ_lo (1 + c·tol) for c in OFFSETS, in order; the last two only when γ_lo is below the norm
#: (then the bracket is certified but wider than tol: ``numerical_trouble``)
OFFSETS = (0.5, 0.8, 4.0, 32.0)
#: Newton steps before giving up (the 10×10 mesh at γ = 389.2156 certifies after 7)
MAX_STEPS = 20
#: scaled Riccati residual at which the sequence counts as converged
CONVERGED = 1e-11
#: scaled Riccati residual below which each value is tried as a certificate
ATTEMPT = 1e-8
#: the last Newton step's and the certificate's Stein solves
FINAL_RTOL = 1e-10


def _newton(game, gamma, G, progress=None, attempt=None):
    """Inexact Newton from G (a policy value) at γ until ``attempt(G, K, R)`` returns a certificate.

    Returns (certificate, None) or (None, reason).  ``attempt`` is called
    with each value G_k of the last policy K and its Riccati residual R ⪰ 0.
    """
    K = None
    for it in range(MAX_STEPS):
        F, Kn, ok = game.step([G], gamma)
        if not ok:
            return None, f"V = γ²I − Hww not positive definite at a policy value (γ = {gamma:.8g} below the norm)"
        R = _ric.sym(F[0] - G)
        scale = max(1.0, float(np.abs(F[0]).max()))
        r = float(np.abs(R).max()) / scale
        if not math.isfinite(r) or scale > 1e14:
            return None, "Riccati iterates unbounded (Lemma C.5)"
        if K is not None and r <= ATTEMPT:
            cert = attempt(G, K, R)
            if cert is not None:
                return cert, None
        if r <= CONVERGED:
            return None, "converged without a strict certificate"
        K = Kn[0]
        st = game.stein([K])
        eta = FINAL_RTOL if r <= 1e-7 else min(1e-2, max(r, FINAL_RTOL))
        G = G + st.solve([R], rtol=eta, loosest=1.0)[0]
        if progress is not None:
            progress(f"Newton step {it + 1} at γ = {gamma:.8g}: residual {r:.3g}, GMRES {st.iterations}")
    return None, f"no certificate in {MAX_STEPS} Newton steps"


class _Attempt:
    """Try G + εX (module docstring, step 4) at a value G of the policy K with Riccati residual R."""

    def __init__(self, game, mf, gamma, check):
        self.game, self.mf, self.gamma, self.check = game, mf, gamma, check
        self.last = self.X = None
        self.tries = 0

    def __call__(self, G, K, R):
        lam_R = float(np.linalg.eigvalsh(R)[-1])
        fresh = self.X is None
        if fresh:
            self.X = self._direction(K)
        cert = self._try(G, self.X, lam_R)
        if cert is None and not fresh:  # the direction of an earlier gain (kept: one solve less) failed
            self.X = self._direction(K)
            cert = self._try(G, self.X, lam_R)
        return cert

    def _direction(self, K):
        """X with X − L_K(X) = I + E, ‖E‖ ≤ 1e-4‖I‖_F (one loose Stein solve)."""
        return self.game.stein([K]).solve([np.eye(self.game.n)], rtol=1e-4, loosest=1.0)[0]

    def _try(self, G, X, lam_R):
        for eps in _eps_candidates(self.game, G, X, self.gamma, lam_R):
            self.tries += 1
            c = self.check(self.mf, G + eps * X, self.gamma, eps)
            if c.passed:
                return c
            if self.last is None or c.min_eig - c.threshold > self.last.min_eig - self.last.threshold:
                self.last = c
        return None


def _eps_candidates(game, G, X, gamma, lam_R):
    """ε for G + εX: between λmax(R) (the residual to dominate) and 1/λmax(Hxw(X) V⁻¹ Hwx(X)) (the quadratic term).

    The Schur complement of Λ(G + εX) is ≈ ε(X − L X) − R − ε² Hxw(X)V⁻¹Hwx(X):
    the geometric mean of the two ends first, then a decade either side.
    Only :func:`._links_hinf.check_upper` decides.
    """
    n, mom = game.n, game.mom
    Hw = mom.quad(G)[n:, n:]
    V = gamma * gamma * np.eye(game.m) - Hw
    lv, vec = np.linalg.eigh(V)
    if lv[0] <= 0:
        return []
    H2 = mom.quad(X, Iz=0.0)
    W = (H2[n:, :n] @ H2[:n, n:])
    Vi = vec @ np.diag(lv ** -0.5) @ vec.T
    q = float(np.linalg.eigvalsh(_ric.sym(Vi @ W @ Vi))[-1])
    e_hi = 1.0 / q if q > 0 else 1.0
    e_lo = max(lam_R, 1e-16 * e_hi)
    if e_lo >= e_hi:
        return []
    mid = math.sqrt(e_lo * e_hi)
    return [mid] + [e for e in (mid * 10, mid / 10) if e_lo < e < e_hi]


def newton_upper(game, mf, gamma, G1, check, progress=None):
    """An upper certificate at γ from the Newton sequence started at G1 (module docstring, steps 3–4).

    ``check``: :func:`._links_hinf.check_upper` (passed in: that module imports this one).
    Returns (UpperCertificate or None, reason or None).
    """
    attempt = _Attempt(game, mf, gamma, check)
    cert, why = _newton(game, gamma, G1, progress, attempt)
    if cert is None and attempt.last is not None:
        return attempt.last, why
    return cert, why


def moment_spread(mf, game=None):
    """:meth:`._hinf_sinusoid.Spread.of_moments` with E[AᵀXA] and E[CᵀC] in the moment form's low-rank terms.

    The generic :class:`~._hinf_sinusoid.Spread` forms each link's n×n
    deviation L_iˣR_iˣ densely (2n³ flops a link: 99 × 13.6 GFlop for one
    residual at the 10×10 mesh); here they are R_iᵀ(v_i L_iᵀ X L_i)R_i with r_i = 7
    and ĀᵀXĀ goes through the sparse Ā: the same sums, n²·r flops a link.
    """
    from . import _hinf_sinusoid as _sin
    from ._links_game import MomentGame
    game = MomentGame(mf) if game is None else game
    sp = _sin.Spread.of_moments(mf, game)
    mom = game.mom
    sp.open_loop = lambda X: mom.state_quad(X)
    sp.output_weight = lambda: mom.state_quad(np.zeros((mom.n, mom.n)), 1.0)
    return sp


def open_loop_solves(game):
    """(V, X₀): V − L₀(V) = E[CᵀC] (to 1e-11) and X₀ − L₀(X₀) = I (to 1e-6; only bounds rounding) at K = 0."""
    mom, n, m = game.mom, game.n, game.m
    st = game.stein([np.zeros((m, n))])
    V = st.solve([mom.state_quad(np.zeros((n, n)), 1.0)], rtol=1e-11)[0]
    X0 = st.solve([np.eye(n)], rtol=1e-6, loosest=1.0)[0]
    return V, X0


def certify_search_free(mf, game, tol, checks, progress=None):
    """(HinfCertificate, reason or None, detail) by steps 1–4 of the module docstring.

    ``checks``: (check_upper, mean_witness, open_loop_upper) of :mod:`._links_hinf`.
    """
    from . import _hinf_sinusoid as _sin
    from ._hinf_certificate import verdict
    check_upper, mean_witness, open_loop_upper = checks
    t0 = time.perf_counter()
    V, X0 = open_loop_solves(game)
    t1 = time.perf_counter()
    low = _sin.sinusoid_witness(moment_spread(mf, game), solved=(V, X0))
    if low is None or not low.passed:
        low = mean_witness(mf, game.mom)
    t2 = time.perf_counter()
    detail = dict(route_kind="search-free", tried=[], open_loop_seconds=t1 - t0, lower_seconds=t2 - t1)
    up = None
    if low.passed:
        for c in OFFSETS:
            gamma = low.gamma * (1 + c * tol)
            try:
                cand, why = newton_upper(game, mf, gamma, V, check_upper, progress)
            except (np.linalg.LinAlgError, ValueError) as e:      # a Stein solve failed: this γ is undecided
                cand, why = None, f"Newton sequence failed: {e}"
            detail["tried"].append(dict(gamma=gamma, passed=bool(cand is not None and cand.passed), reason=why))
            if cand is not None and cand.passed:
                up = cand
                break
    if up is None:
        up = open_loop_upper(mf, game, V, X0, tol)
    detail["upper_seconds"] = time.perf_counter() - t2
    cert, reason = verdict(up, low, tol)
    return cert, reason, detail
