"""Certificates for the H∞ norm of an MJLS, both ways, and their independent checks.

Upper bound ‖S‖∞ < γ_hi (thesis Theorem 5.3; the mode-dependent bounded
real lemma for general P): matrices G_i ≻ 0 with the strict inequality

    Λ_i = diag(G_i, γ²I) − M_iᵀ diag(E_i(G), I) M_i ≻ 0,
    M_i = [[A_i, B_i], [C_i, D_i]],  E_i(G) = Σ_j p_ij G_j

(i.i.d. modes: one G and Λ = diag(G, γ²I) − Σ_j p_j M_jᵀ diag(G, I) M_j).
They come from the Riccati equation with the state weight raised by εI,
whose stabilizing solution has G − F(G) = εI ≻ 0.  The check assembles Λ
from the MJLS matrices alone and asks for eigenvalues above a rounding
threshold; it never looks at the iteration that produced G.

Lower bound ‖S‖∞ ≥ γ_lo: an explicit disturbance.  w(0) = w₀ (in the
worst initial mode i₀ for general P), then w(k) = K_θ x(k) — the policy
whose value the Newton test found to violate γ²I − Hww ≻ 0.  When the
closed loop under K is SMS, its energies are exact quadratic forms,

    E Σ‖z‖² = w₀ᵀ(Σ p D_jᵀD_j + Σ p B_jᵀ P_z B_j) w₀,
    E Σ‖w‖² = w₀ᵀ(I + Σ p B_jᵀ P_w B_j) w₀,

with P_z, P_w the solutions of P − L_K(P) = (C + DK)ᵀ(C + DK) and KᵀK.
The best w₀ is a generalized eigenvector.  The check re-solves these
Stein equations, computes their residuals with plain products and bounds
the error of every quadratic form by ‖residual‖₂ · (I − L_K)⁻¹(I) (a
positive operator's inverse is monotone), so γ_lo is a bound even with
the rounding of the solves.  Nothing here is public API.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from . import _mjls_riccati as _ric

from ._hinf_base import (EPS, ROUNDING, HinfCertificate, LowerCertificate,  # noqa: F401  (re-exported)
                         UpperCertificate, _Modes)


# ---------------------------------------------------------------------------
# Upper bound
LD = np.longdouble
EPS_LD = float(np.finfo(LD).eps)      # 1.1e-19 on x86-64 (80-bit), 1.9e-34 where long double is quad


#: below this fraction of nonzero entries a long-double product goes entry by entry (the 9-UAV
#: mesh's [A B] is 13–15 % nonzero: ~6× fewer long-double multiplications than the dense product)
SPARSE_DENSITY = 0.3


def ld_product(X, Y):
    """X @ Y in the dtype of ``X`` (long double), using the zeros of ``Y`` when it is sparse.

    Each entry is a sum of the products X[i, k]·Y[k, j] over the nonzero
    Y[k, j], each product rounded once and summed in X's precision: the same
    rounding bound as the dense product (a sum of at most ``k`` terms, in any
    order), so :func:`check_upper`'s threshold covers both.  For long double,
    where numpy has no BLAS, this is the cost of the check.
    """
    Y = np.asarray(Y)
    if Y.size == 0 or np.count_nonzero(Y) > SPARSE_DENSITY * Y.size:
        return X @ np.asarray(Y, dtype=X.dtype)
    XT = np.ascontiguousarray(X.T)
    out = np.zeros((Y.shape[1], X.shape[0]), dtype=X.dtype)
    for j in range(Y.shape[1]):                   # column j of X @ Y from the rows of Xᵀ it needs
        r = np.flatnonzero(Y[:, j])
        if r.size:
            out[j] = np.asarray(Y[r, j], dtype=X.dtype) @ XT[r]
    return out.T


def lmi_matrices(md: _Modes, G, gamma, dtype=float):
    """The assembled Λ (one per unknown) of the strict Theorem 5.3 inequality.

    Mᵀ diag(E, I) M is formed as [A B]ᵀ E [A B] + [C D]ᵀ [C D] (the zero
    blocks of diag(E, I) skipped: a third fewer long-double products on the
    9-UAV mesh, q = 68 outputs).  Each entry is still a sum of the same
    nonzero products, now with inner dimensions n, n and q instead of n + q
    twice, so the rounding bound of :func:`check_upper` covers it.
    """
    m, n = md.m, md.n
    AB = [np.hstack([a, b]) for a, b in zip(md.A, md.B)]          # exact in double; products in dtype
    CD = [np.hstack([c, d]) for c, d in zip(md.C, md.D)]
    G = [np.asarray(g, dtype=dtype) for g in G]
    E = md.expect(G)
    g2 = np.asarray(gamma, dtype=dtype) ** 2

    def diag_part(X):
        out = np.zeros((n + m, n + m), dtype=dtype)
        out[:n, :n] = X
        out[n:, n:] = g2 * np.eye(m, dtype=dtype)
        return out

    def quad(ab, cd, e):
        Y = ld_product(e, ab)                                   # E [A B], n × (n + m)
        return ld_product(np.ascontiguousarray(Y.T), ab).T + ld_product(np.asarray(cd.T, dtype=dtype), cd)
    if md.iid:
        L = diag_part(G[0])
        for pj, ab, cd in zip(md.p, AB, CD):
            L = L - np.asarray(pj, dtype=dtype) * quad(ab, cd, E[0])
        return [0.5 * (L + L.T)]
    out = []
    for i, (ab, cd) in enumerate(zip(AB, CD)):
        L = diag_part(G[i]) - quad(ab, cd, E[i])
        out.append(0.5 * (L + L.T))
    return out


def _abs_lmi(md: _Modes, G, gamma):
    """Entrywise bound |diag(G, γ²I)| + Σ |M|ᵀ diag(|E(G)|, I) |M| of the terms of Λ."""
    m = md.m
    aAB = [np.abs(np.hstack([a, b])) for a, b in zip(md.A, md.B)]
    aCD = [np.abs(np.hstack([c, d])) for c, d in zip(md.C, md.D)]
    E = md.expect([np.abs(g) for g in G])

    def quad(ab, cd, e):
        return ab.T @ (e @ ab) + cd.T @ cd
    if md.iid:
        S = sum(pj * quad(ab, cd, E[0]) for pj, ab, cd in zip(md.p, aAB, aCD))
        return [sla.block_diag(np.abs(G[0]), gamma * gamma * np.eye(m)) + S]
    return [sla.block_diag(np.abs(g), gamma * gamma * np.eye(m)) + quad(ab, cd, e)
            for g, ab, cd, e in zip(G, aAB, aCD, E)]


def _scaled_margin(L, bound):
    """(λmin of D^{-½} L D^{-½}, the bound it must exceed); D = diag L.

    ``L`` is assembled in long double, ``bound`` is its entrywise rounding
    bound.  Positive definiteness is invariant under the congruence; the
    scaled matrix is rounded to double (error ε|Ls|) and its eigenvalues
    computed with backward error ~(n+m)ε‖Ls‖ (LAPACK); the entries' own
    error is ≤ ‖D^{-½} bound D^{-½}‖₂ (a nonnegative matrix: its Perron value).
    """
    k = L.shape[0]
    if k == 0:
        return math.inf, 0.0
    d = np.diag(L)
    if not np.all(d > 0):
        return -math.inf, 0.0
    s = 1.0 / np.sqrt(d)
    Ls = np.asarray(L * s[:, None] * s[None, :], dtype=float)
    sf = np.asarray(s, dtype=float)
    Bs = bound * sf[:, None] * sf[None, :]
    lam = np.linalg.eigvalsh(Ls)
    rounding = np.linalg.eigvalsh(0.5 * (Bs + Bs.T))[-1] + EPS * np.linalg.norm(Ls) \
        + 4 * k * EPS * max(abs(lam[0]), abs(lam[-1]))
    return float(lam[0]), float(rounding)


def check_upper(m, G, gamma, eps=0.0) -> UpperCertificate:
    """Verify ‖S‖∞ < γ from G alone (strict Theorem 5.3 inequality, G ≻ 0).

    Each Λ_i is assembled from the MJLS matrices in long double (the
    inequality is a small difference of large terms near the norm), scaled
    by its diagonal, and its smallest eigenvalue compared with the rounding
    bound (2(n+m+q) + 2N + 4)·ε_ld·|terms| of the assembly plus that of the
    eigenvalue computation (:func:`_scaled_margin`).
    """
    md = _Modes(m)
    G = [_ric.sym(np.asarray(g, dtype=float)) for g in G]
    if len(G) != (1 if md.iid else md.N) or any(g.shape != (md.n, md.n) for g in G) \
            or not all(np.all(np.isfinite(g)) for g in G):
        return UpperCertificate(float(gamma), tuple(G), eps, -math.inf, 0.0, False)
    q = md.C[0].shape[0]
    c = 1.01 * (2 * (md.n + md.m + q) + 2 * md.N + 4) * EPS_LD
    worst, thr, ok = math.inf, 0.0, True
    pairs = list(zip(lmi_matrices(md, G, gamma, LD), _abs_lmi(md, G, gamma))) + \
        [(np.asarray(g, dtype=LD), np.abs(g)) for g in G]
    for L, A in pairs:
        lam, b = _scaled_margin(L, c * A)
        ok = ok and lam > b
        if lam - b < worst - thr:
            worst, thr = lam, b
    return UpperCertificate(float(gamma), tuple(G), float(eps), float(worst), float(thr), bool(ok))


EPS_LADDER = (1e-8, 1e-6, 1e-5, 1e-10, 1e-7, 1e-9, 1e-12)
#: geometric bisections between the largest ε whose margin was under rounding and the smallest
#: one too large, after the ladder
BISECTIONS = 4


def upper_certificate(game, m, gamma, G_hint=None, *, K_hint=None, eps_first=None) -> UpperCertificate | None:
    """Solve a perturbed Riccati equation at γ and check its solution.

    The state weight is raised by E = ε·s·I with s the largest diagonal entry
    of G − Hxx(G) at the unperturbed solution (at ``G_hint`` when the
    unperturbed solve is skipped), so that G − F(G) = E ≻ 0.
    Near the norm the solution is very sensitive to E (on the lossy platoon
    the closed loop has ρ ≈ 0.999 there, and ε = 1e-6 already has no
    solution 1e-5 above the norm), while a small ε leaves a margin below
    rounding: ε runs through EPS_LADDER (the order in which measured cases
    succeeded: 1e-8 and 1e-6 on the lossy platoon, 1e-5 on the 9-UAV mesh),
    ``eps_first`` first (the ε that passed at a neighbouring sweep point;
    0 means the unperturbed solution).  A larger E raises the perturbed
    norm and the margin alike, so an ε without a stabilizing solution, or
    whose Λ is indefinite, rules out the larger ones and an ε whose margin
    is positive but under rounding the smaller ones: only rungs between the
    two are tried (on the 9-UAV mesh 2 solves instead of 8 where an offset
    has no certificate), then up to BISECTIONS geometric midpoints of that
    window when the ladder's rungs step over it.  The certificate is
    whatever :func:`check_upper` accepts, so the hints and the pruning change
    the cost, never the verdict's validity.

    Parameters
    ----------
    game : Game
    m : MJLS
    gamma : float
    G_hint : list of ndarray, optional
        The search's stabilizing solution at a γ just below (gives s when
        the unperturbed solve is skipped).
    K_hint : list of ndarray, optional
        Its gain: each Riccati solve starts from this policy's value at γ
        (a few Newton steps instead of ~10 from G = 0), cold if that fails.
    eps_first : float, optional
        The ε tried first.

    Returns
    -------
    UpperCertificate or None
        None when no strict solution was found (the caller tries a larger γ).
    """
    order = list(EPS_LADDER)
    if eps_first in order:
        order.remove(eps_first)
        order.insert(0, eps_first)
    plain_first = eps_first is None or eps_first == 0.0 or G_hint is None
    last = None
    if plain_first:
        r0 = _stabilizing(game, gamma, K_hint)
        if not r0["feasible"]:
            return None
        last = check_upper(m, r0["G"], gamma, 0.0)
        if last.passed:
            return last
        G_hint = r0["G"]
    lad = _Ladder(game, m, gamma, K_hint, _weight_scale(game, G_hint), last)
    found = lad.run(order)
    if found is not None:
        return found
    last = lad.last
    if not plain_first and lad.below == 0.0:  # the unperturbed solution, last (smaller than any failed ε)
        r0 = _stabilizing(game, gamma, K_hint)
        if not r0["feasible"]:
            return last
        c = check_upper(m, r0["G"], gamma, 0.0)
        if c.passed or last is None or c.min_eig - c.threshold > last.min_eig - last.threshold:
            last = c
    return last


class _Ladder:
    """The ε search of :func:`upper_certificate`: the window (below, above) and the best failed check."""

    def __init__(self, game, m, gamma, K_hint, scale, last):
        self.game, self.m, self.gamma, self.K, self.s = game, m, gamma, K_hint, scale
        self.below, self.above = 0.0, math.inf   # ε with a margin lost in rounding; ε too large
        self.last = last

    def attempt(self, eps) -> UpperCertificate | None:
        r = _stabilizing(self.game.perturbed(eps * self.s * np.eye(self.game.n)), self.gamma, self.K)
        if not r["feasible"]:
            self.above = min(self.above, eps) if r["feasible"] is False else self.above
            return None
        c = check_upper(self.m, r["G"], self.gamma, eps)
        if c.passed:
            return c
        # Λ indefinite beyond rounding above an ε whose margin was only lost in rounding: this ε
        # is too large for γ.  Otherwise (a margin under rounding, or the solve's own error at a
        # small ε, as on the lossy platoon at 1e-12) a larger ε raises the margin.
        if c.min_eig < -c.threshold and 0.0 < self.below < eps:
            self.above = min(self.above, eps)
        else:
            self.below = max(self.below, eps)
        last = self.last
        if last is None or c.min_eig - c.threshold > last.min_eig - last.threshold:
            self.last = c
        return None

    def run(self, order) -> UpperCertificate | None:
        for eps in order:
            if self.below < eps < self.above and (c := self.attempt(eps)) is not None:
                return c
        # The window may be narrower than the ladder's steps (9-UAV mesh at p = 0.02: margins
        # under rounding up to ε = 1e-7, Λ indefinite from 5e-7; 3.2e-7 passes).
        for _ in range(BISECTIONS if 0 < self.below and self.above < math.inf else 0):
            if self.above / self.below < 1.5:
                break
            if (c := self.attempt(math.sqrt(self.below * self.above))) is not None:
                return c
        return None


def _weight_scale(game, G) -> float:
    """s = the largest diagonal entry of G − Hxx(G) (the x-block of Λ), 1 when not positive."""
    if not game.n:
        return 1.0
    n = game.n
    s = max(float(np.diag(g - h[:n, :n]).max()) for g, h in zip(G, game.hamiltonian(G)))
    return s if s > 0 else 1.0


def _game_policy_value(game, K, gamma):
    """Value of w = K x at γ in ``game`` (its own state weight, perturbation included)."""
    n = game.n
    Qs = []
    for h, k in zip(game.H0, K):
        T = np.vstack([np.eye(n), k])
        Qs.append(_ric.sym(T.T @ h @ T - gamma * gamma * (k.T @ k)))
    return game.stein(list(K)).solve(Qs, rtol=1e-11)


def _stabilizing(game, gamma, K_hint=None):
    """Newton test at γ to rtol 1e-14: from the value of ``K_hint`` when it succeeds, else from G = 0.

    Newton from a policy's value is monotone like the cold start (the value
    is below the stabilizing solution), so a warm start from the search's
    gain just below γ needs 3–5 steps instead of ~10 on the 9-UAV mesh.  A
    warm start from the unperturbed *solution* (not a policy's value of the
    perturbed game) is not: its first increment is indefinite there.
    When V = γ²I − Hww fails at a policy's value, γ is below the norm (a
    proof, not a numerical accident), and the cold start is not tried.
    """
    if K_hint is not None:
        try:
            V = _game_policy_value(game, K_hint, gamma)
            r = _ric.newton_test(game, gamma, G0=V, K0=K_hint, rtol=1e-14)
            if r["feasible"] or r["reason"].startswith("V not positive definite"):
                return r
        except (np.linalg.LinAlgError, ValueError):
            pass
    return _ric.newton_test(game, gamma, rtol=1e-14)


def check_upper_pencil(m, gamma) -> UpperCertificate:
    """‖G‖∞ < γ for a single-mode (LTI) MJLS, by the pencil of γ²I − G(e^{-iω})ᵀG(e^{iω}).

    With z x = Ax + Bw, p = zAᵀp + Cᵀ(Cx + Dw) and γ²w = Dᵀ(Cx + Dw) + zBᵀp,
    the pencil z·E − F (x, p, w) has an eigenvalue z = e^{iω} exactly when γ
    is a singular value of G(e^{iω}) (Boyd, Balakrishnan & Kabamba 1989, in
    discrete time).  With A Schur stable and γ²I − G(1)ᵀG(1) ≻ 0, no
    unit-circle eigenvalue means γ²I − G~G ≻ 0 at every ω, i.e. ‖G‖∞ < γ.
    Near the norm the eigenvalues leave the circle like √(γ − ‖G‖∞), far
    above rounding, which is why this check is used for one mode.
    """
    md = _Modes(m)
    if md.N != 1:
        return UpperCertificate(float(gamma), (), 0.0, -math.inf, 0.0, False, "pencil")
    A, B, C, D = md.A[0], md.B[0], md.C[0], md.D[0]
    n, k = md.n, md.m
    if n and np.abs(np.linalg.eigvals(A)).max() >= 1 - 1e-12:
        return UpperCertificate(float(gamma), (), 0.0, -math.inf, 0.0, False, "pencil")
    G1 = D + C @ np.linalg.solve(np.eye(n) - A, B) if n else D
    if np.linalg.eigvalsh(gamma * gamma * np.eye(k) - G1.T @ G1)[0] <= 0:
        return UpperCertificate(float(gamma), (), 0.0, -math.inf, 0.0, False, "pencil")
    Z, I = np.zeros, np.eye
    E = np.block([[I(n), Z((n, n)), Z((n, k))], [Z((n, n)), -A.T, Z((n, k))], [Z((k, n)), B.T, Z((k, k))]])
    F = np.block([[A, Z((n, n)), B], [C.T @ C, -I(n), C.T @ D], [-D.T @ C, Z((k, n)), gamma * gamma * I(k) - D.T @ D]])
    z = sla.eigvals(F, E)
    z = z[np.isfinite(z)]
    dist = float(np.abs(np.abs(z) - 1.0).min()) if z.size else math.inf
    threshold = 1e-8
    return UpperCertificate(float(gamma), (), 0.0, dist, threshold, bool(dist > threshold), "pencil")


# The lower end lives in ._hinf_lower (imported at the end: it uses the classes above).
def verdict(up, low, tol):
    """(HinfCertificate, reason or None): ``success`` needs both ends certified within ``tol`` (both H∞ routes)."""
    cert = HinfCertificate(up, low)
    if up is None or not up.passed:
        return cert, "no strict Theorem 5.3 certificate found for the upper bound"
    if low is None or not low.passed:
        return cert, "no disturbance found that certifies the lower bound"
    if up.gamma / low.gamma - 1 > tol:
        return cert, f"certified bracket [{low.gamma:.6g}, {up.gamma:.6g}] wider than tol={tol:g}"
    return cert, None


from ._hinf_lower import (WITNESS_FLOPS, check_lower, frequency_witness, lower_witness,  # noqa: E402,F401
                          policy_value, witness_steps)
