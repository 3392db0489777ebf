"""Markov jump linear systems: second-moment stability, H∞ and H2 norms.

The system (thesis eq. 5.1) is::

    x(k+1) = A_θ(k) x(k) + B_θ(k) w(k)
    z(k)   = C_θ(k) x(k) + D_θ(k) w(k)

with θ a Markov chain on {0, …, N−1}, p_ij = Pr(θ(k+1)=j | θ(k)=i).  When
every row of P is the same vector p the modes are i.i.d. (p_ij = p_j), the
case of the thesis' packet-loss models (§5.3: P = [[p, 1−p], [p, 1−p]]).

Public functions: :func:`sms` (second-moment stability, Theorems 5.1/5.2),
:func:`hinf_norm` (Theorem 5.3 / Appendix C and the coupled bounded real
lemma for general P) and :func:`h2_norm`.  Numerical kernels live in
:mod:`._mjls_riccati` and :mod:`._mjls_structure` (the second-moment radius).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from meshflight.components.errors import SolverError

from . import _mjls_riccati as _ric
from . import _mjls_structure as _st
from . import _sms
from . import mjls_links as _links
from ._sms import NEAR_ONE, SMS_MARGIN  # noqa: F401  (re-exported: sms' margins)
from ._sms import fast_sms as _fast_sms
from .hinf import HinfResult, hinf_norm, verify_certificate
from .mjls_model import MJLS  # noqa: F401  (the model lives there; re-exported)

__all__ = ["MJLS", "sms", "hinf_norm", "h2_norm", "HinfResult", "SMSCertificate",
           "second_moment_radius", "verify_certificate"]

# ---------------------------------------------------------------------------
# Second-moment stability


def second_moment_radius(m: MJLS, use_structure: bool = True) -> float:
    """Spectral radius of the second-moment operator of ``m``.

    With x(k+1) = A_θ(k) x(k) and V_j(k) = E[x(k)x(k)ᵀ 1{θ(k)=j}], the
    second moments obey V_j(k+1) = Σ_i p_ij A_i V_i(k) A_iᵀ, i.e.
    vec V(k+1) = (Pᵀ ⊗ I_{n²}) blkdiag(A_i ⊗ A_i) vec V(k) (Costa & Fragoso
    1993).  For i.i.d. modes the operator collapses to Σ_j p_j A_j ⊗ A_j on
    S = Σ_j V_j (the operator of Theorem 5.2).

    Parameters
    ----------
    m : MJLS
        The system; only A_j and P matter.
    use_structure : bool
        When every A_j is block lower-triangular under one common
        permutation (formation meshes: the strongly connected components of
        the union sparsity graph), ρ is the largest radius of the diagonal
        blocks' sub-MJLS, each computed alone (:mod:`._mjls_structure`, which
        proves it).  False: the whole operator, dense eigenvalues for
        N·n² ≤ 1200 and ARPACK on the matrix-free map otherwise.

    Returns
    -------
    float
        ρ; the system is SMS iff ρ < 1 (:func:`sms` adds the margin).
    """
    if isinstance(m, _links.IndependentLinksMJLS):
        return _links.second_moment_radius(m, use_structure)
    return _st.second_moment_radius(m, use_structure)


@dataclass(frozen=True)
class SMSCertificate:
    """LMI certificate of second-moment stability (Theorems 5.1/5.2).

    Attributes
    ----------
    status : str
        ``"success"`` (G found and verified), ``"infeasible"`` or
        ``"numerical_trouble"``.
    G : list of ndarray or None
        G_i ⪰ I with G_i − A_iᵀ(Σ_j p_ij G_j)A_i ⪰ I (Theorem 5.1, condition
        1); a single G for i.i.d. modes (Theorem 5.2, eq. 5.4).
    margin : float
        Smallest eigenvalue of the verified Lyapunov differences.
    solver_status : str
        Status string of cvxpy/Clarabel.
    """
    status: str
    G: list | None
    margin: float
    solver_status: str


def _sms_lmi(m: MJLS) -> SMSCertificate:
    import cvxpy as cp
    n = m.n_states
    if m.is_iid:
        Gs = [cp.Variable((n, n), symmetric=True)]
        lyap = [Gs[0] - sum(m.P[0, j] * (m.A[j].T @ Gs[0] @ m.A[j]) for j in m._active())]
    else:
        Gs = [cp.Variable((n, n), symmetric=True) for _ in range(m.n_modes)]
        E = [sum(m.P[i, j] * Gs[j] for j in range(m.n_modes) if m.P[i, j]) for i in range(m.n_modes)]
        lyap = [Gs[i] - m.A[i].T @ E[i] @ m.A[i] for i in range(m.n_modes)]
    t = cp.Variable()
    I = np.eye(n)
    cons = [g >> I for g in Gs] + [cp.bmat([[0.5 * (L + L.T)]]) >> I for L in lyap] + [g << t * I for g in Gs]
    prob = cp.Problem(cp.Minimize(t), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as e:
        return SMSCertificate("numerical_trouble", None, float("nan"), f"error: {e}")
    if prob.status in ("infeasible", "infeasible_inaccurate"):
        return SMSCertificate("infeasible", None, float("nan"), prob.status)
    if Gs[0].value is None:
        return SMSCertificate("numerical_trouble", None, float("nan"), prob.status)
    G = [_ric.sym(g.value) for g in Gs]
    if m.is_iid:
        diffs = [G[0] - sum(m.P[0, j] * m.A[j].T @ G[0] @ m.A[j] for j in m._active())]
    else:
        E = [sum(m.P[i, j] * G[j] for j in range(m.n_modes)) for i in range(m.n_modes)]
        diffs = [G[i] - m.A[i].T @ E[i] @ m.A[i] for i in range(m.n_modes)]
    margin = min(min(np.linalg.eigvalsh(g).min(), np.linalg.eigvalsh(_ric.sym(d)).min()) for g, d in zip(G, diffs))
    status = "success" if margin > 0 else "numerical_trouble"
    return SMSCertificate(status, G, float(margin), prob.status)


def sms(m: MJLS, certificate: bool = False):
    """Second-moment stability of an MJLS (thesis §5.4).

    Parameters
    ----------
    m : MJLS
        The system; only A_j and P matter.
    certificate : bool
        Also solve the LMI of Theorem 5.1 (condition 1; Theorem 5.2 / eq. 5.4
        for i.i.d. modes) with cvxpy + Clarabel.

    Returns
    -------
    stable : bool
        True iff radius < 1 − 1e-9 (SMS ⇔ mean-square ⇔ stochastic
        stability, Ji et al. 1991, thesis §5.4).  The margin ``SMS_MARGIN``
        = 1e-9 is far above the rounding of the radius (~1e-14 relative) and
        far below any designed stability margin, so a marginally stable
        system (a mode on the unit circle, radius 1 − 2e-13) is not SMS.
    radius : float
        Spectral radius of the second-moment operator itself,
        ρ((Pᵀ ⊗ I_{n²}) blkdiag(A_i ⊗ A_i)); E‖x(k)‖² decays like radiusᵏ.
        It is not the square root: one mode gives ρ(A)².
    certificate : SMSCertificate
        Only if ``certificate`` is True.
    """
    if isinstance(m, _links.IndependentLinksMJLS):
        if certificate:
            return (*_links.sms(m), _sms_lmi(m.equivalent()))
        return _links.sms(m)
    if m.n_states == 0:
        return (True, 0.0, SMSCertificate("success", [], math.inf, "no states")) if certificate else (True, 0.0)
    stable, r = _sms.verdict(m)
    if certificate:
        return stable, r, _sms_lmi(m)
    return stable, r


# ---------------------------------------------------------------------------
# H2 norm
def h2_norm(m: MJLS) -> float:
    """H2 norm of an MJLS.

    Definition: with x(0) = 0 and θ(0) distributed as ``m.initial`` (p for
    i.i.d. modes, the stationary π of P otherwise),

        ‖S‖₂² = Σ_l E Σ_k ‖z_l(k)‖²,   z_l the response to w = e_l δ(k),

    the expected output energy over unit impulses in each input channel.
    It equals the stationary output power E‖z(k)‖² for unit-intensity white
    w when θ(0) ~ π (Costa, Fragoso & Marques 2005, ch. 4).  Computed from
    the coupled observability Gramians G_i = C_iᵀC_i + A_iᵀ(Σ_j p_ij G_j)A_i:
    ‖S‖₂² = Σ_i π0_i [tr D_iᵀD_i + tr B_iᵀ(Σ_j p_ij G_j)B_i]; for i.i.d.
    modes one Gramian Ḡ = Σ_j p_j (C_jᵀC_j + A_jᵀ Ḡ A_j) (cf. Appendix B,
    eq. B.5).

    Parameters
    ----------
    m : MJLS

    Returns
    -------
    float
        ``inf`` when the system is not SMS.
    """
    m = _links.as_modes(m)
    if m.n_states == 0:
        if m.is_iid:
            return math.sqrt(sum(m.P[0, j] * np.trace(m.D[j].T @ m.D[j]) for j in m._active()))
        return math.sqrt(sum(m.initial[i] * np.trace(m.D[i].T @ m.D[i]) for i in range(m.n_modes)))
    if not _fast_sms(m):
        return math.inf
    # ‖(αB, βC, αβD)‖₂ = αβ‖(B, C, D)‖₂: scale first so that a large B or C cannot overflow.
    alpha = max(1.0, max(float(np.abs(b).max(initial=0.0)) for b in m.B))
    beta = max(1.0, max(float(np.abs(c).max(initial=0.0)) for c in m.C))
    scaled = MJLS(list(m.A), [b / alpha for b in m.B], [c / beta for c in m.C],
                  [(d / alpha) / beta for d in m.D], m.P, m.dt, initial=m.initial)
    return _h2(scaled) * alpha * beta


def _h2(m: MJLS) -> float:
    n = m.n_states
    with _ric.blas_threads(_ric.threads_for(n)):
        try:
            if m.is_iid:
                modes = m._active()
                p = np.array([m.P[0, j] for j in modes])
                A = [m.A[j] for j in modes]
                st = _ric.Stein(A, None, p, True)
                G = st.solve([sum(pj * m.C[j].T @ m.C[j] for pj, j in zip(p, modes))])[0]
                val = sum(pj * (np.trace(m.D[j].T @ m.D[j]) + np.trace(m.B[j].T @ G @ m.B[j]))
                          for pj, j in zip(p, modes))
            else:
                st = _ric.Stein(list(m.A), m.P, None, False)
                G = st.solve([c.T @ c for c in m.C])
                N = m.n_modes
                E = [sum(m.P[i, j] * G[j] for j in range(N)) for i in range(N)]
                val = sum(m.initial[i] * (np.trace(m.D[i].T @ m.D[i]) + np.trace(m.B[i].T @ E[i] @ m.B[i]))
                          for i in range(N))
        except np.linalg.LinAlgError as e:      # IterativeSolveError (GMRES) or a singular Gramian equation
            raise SolverError(f"h2_norm: Gramian equation: {e}", status="numerical_trouble") from e
    return math.sqrt(max(float(val), 0.0))
