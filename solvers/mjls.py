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

from meshflight.components.errors import AnalysisError, MeshflightError, SolverError

from . import _mjls_riccati as _ric
from . import _mjls_structure as _st
from . import _sms
from . import mjls_links as _links
from ._sms import NEAR_ONE, SMS_MARGIN  # noqa: F401  (re-exported: sms' margins)
from ._sms import fast_sms as _fast_sms
from .hinf import HinfResult, hinf_norm, verify_certificate

__all__ = ["MJLS", "sms", "hinf_norm", "h2_norm", "HinfResult", "SMSCertificate",
           "second_moment_radius", "verify_certificate"]

_PROB_TOL = 1e-9
MAX_ENTRY = 1e150      # a product of two entries must stay finite (1e308)


def _as_mats(name, mats, n_modes=None):
    if isinstance(mats, np.ndarray) and mats.ndim == 2:
        mats = [mats]
    out = []
    for j, M in enumerate(mats):
        try:
            M = np.array(M)
            if np.iscomplexobj(M):
                raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) is complex; an MJLS has real matrices")
            M = M.astype(float)
        except (TypeError, ValueError, AttributeError) as e:
            raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) is not a numeric matrix: {e}") from None
        if M.ndim == 1:
            M = M.reshape(1, -1) if name in ("C",) else M.reshape(-1, 1)
        if M.ndim != 2:
            raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) must be a matrix, got shape {M.shape}")
        if not np.all(np.isfinite(M)):
            raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) has non-finite entries")
        if M.size and np.abs(M).max() > MAX_ENTRY:
            raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) has an entry of magnitude {np.abs(M).max():.3g}, "
                                  f"beyond {MAX_ENTRY:g}: its products overflow; rescale the signals' units")
        out.append(M)
    if not out:
        raise MeshflightError(f"MJLS: {name} is empty: give one matrix per mode")
    if n_modes is not None and len(out) != n_modes:
        raise MeshflightError(f"MJLS: {name} has {len(out)} modes but A has {n_modes}")
    return tuple(out)


def _check_prob(P, N):
    P = np.array(P, dtype=float)
    if not np.all(np.isfinite(P)):
        raise MeshflightError("MJLS: P has non-finite entries")
    if P.ndim == 1:
        if P.shape[0] != N:
            raise MeshflightError(f"MJLS: probability vector P has length {P.shape[0]} but there are {N} modes")
        rows = P[None, :]
    elif P.ndim == 2:
        if P.shape != (N, N):
            raise MeshflightError(f"MJLS: transition matrix P has shape {P.shape}; expected ({N}, {N})")
        rows = P
    else:
        raise MeshflightError(f"MJLS: P must be an N×N matrix or a length-N vector, got shape {P.shape}")
    bad = np.argwhere((rows < -_PROB_TOL) | (rows > 1 + _PROB_TOL))
    if bad.size:
        i, j = bad[0]
        raise MeshflightError(f"MJLS: probability P[{i},{j}] = {rows[i, j]} is outside [0, 1]"
                              if P.ndim == 2 else f"MJLS: probability P[{j}] = {rows[i, j]} is outside [0, 1]")
    sums = rows.sum(axis=1)
    for i, s in enumerate(sums):
        if abs(s - 1.0) > _PROB_TOL:
            what = f"row {i} of P (from mode {i})" if P.ndim == 2 else "the probability vector P"
            raise MeshflightError(f"MJLS: {what} sums to {s!r}, not 1")
    return np.clip(P, 0.0, 1.0)


def _stationary(P):
    """Stationary distribution π = πP; Cesàro limit from uniform if not unique."""
    N = P.shape[0]
    M = np.vstack([P.T - np.eye(N), np.ones((1, N))])
    b = np.zeros(N + 1)
    b[-1] = 1.0
    pi, *_ = np.linalg.lstsq(M, b, rcond=None)
    if np.linalg.matrix_rank(P.T - np.eye(N), tol=1e-10) < N - 1 or np.any(pi < -1e-9):
        v = np.full(N, 1.0 / N)
        acc, Pk = np.zeros(N), np.eye(N)
        for _ in range(2000):
            acc += v @ Pk
            Pk = Pk @ P
        pi = acc / 2000
    pi = np.clip(pi, 0.0, None)
    return pi / pi.sum()


class MJLS:
    """A discrete-time Markov jump linear system (thesis eq. 5.1).

    Parameters
    ----------
    A, B, C, D : list of array_like
        One matrix per mode: A_j (n×n), B_j (n×m), C_j (q×n), D_j (q×m).
    P : array_like
        N×N transition matrix, row i = from mode i,
        ``P[i, j] = Pr(θ(k+1)=j | θ(k)=i)``; or a length-N probability
        vector p for i.i.d. modes (p_ij = p_j).
    dt : float or None
        Sample time in seconds (None or 1.0 for a unitless step).
    initial : array_like, optional
        Distribution of θ(0).  Default: p for i.i.d. modes, the stationary
        distribution of P otherwise.
    input_names, output_names, state_names : list of str, optional
        Signal names (w, z, x), e.g. ``"car3.spacing_error"``.
    mode_labels : list of str, optional
        One label per mode, e.g. ``"ch=received"``.
    jacobian_method : str
        How the mode matrices were obtained; ``"exact"`` unless the
        linearizer says otherwise.

    Raises
    ------
    MeshflightError
        Sizes differ between modes, an entry is not finite, a probability is
        outside [0, 1] or a row of P does not sum to 1 (tolerance 1e-9).
    """

    def __init__(self, A, B, C, D, P, dt=None, *, initial=None, input_names=None,
                 output_names=None, state_names=None, mode_labels=None, jacobian_method="exact"):
        self.A = _as_mats("A", A)
        N = len(self.A)
        self.B = _as_mats("B", B, N)
        self.C = _as_mats("C", C, N)
        self.D = _as_mats("D", D, N)
        n = self.A[0].shape[0]
        m, q = self.B[0].shape[1], self.C[0].shape[0]
        for j in range(N):
            for name, M, shape in (("A", self.A[j], (n, n)), ("B", self.B[j], (n, m)),
                                   ("C", self.C[j], (q, n)), ("D", self.D[j], (q, m))):
                if M.shape != shape:
                    raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) has shape {M.shape}; expected {shape}"
                                          f" (n_states={n}, n_inputs={m}, n_outputs={q} from mode 0)")
        if dt is not None and not (isinstance(dt, (int, float, np.floating, np.integer)) and not isinstance(dt, bool)
                                   and math.isfinite(dt) and dt >= 0):
            # dt = 0 marks a continuous-time model (python-control's convention; the linearizer's too)
            raise MeshflightError(f"MJLS: dt must be None, 0 (continuous time) or a positive finite number "
                                  f"of seconds, got {dt!r}")
        P = _check_prob(P, N)
        self._p_vector = P.ndim == 1
        self.P = np.tile(P, (N, 1)) if P.ndim == 1 else P
        self.dt = None if dt is None else float(dt)
        self.is_iid = bool(np.all(np.abs(self.P - self.P[0]) <= 1e-12))
        if initial is None:
            self.initial = self.P[0].copy() if self.is_iid else _stationary(self.P)
        else:
            self.initial = _check_prob(initial, N)
            if self.initial.ndim != 1:
                raise MeshflightError("MJLS: initial must be a length-N probability vector")
        for what, names, size in (("input_names", input_names, m), ("output_names", output_names, q),
                                  ("state_names", state_names, n), ("mode_labels", mode_labels, N)):
            if names is not None and len(names) != size:
                raise MeshflightError(f"MJLS: {what} has {len(names)} entries; expected {size}")
        self.input_names = list(input_names) if input_names is not None else None
        self.output_names = list(output_names) if output_names is not None else None
        self.state_names = list(state_names) if state_names is not None else None
        self.mode_labels = list(mode_labels) if mode_labels is not None else None
        self.jacobian_method = jacobian_method

    @classmethod
    def iid(cls, A, B, C, D, p, dt=None, **kw):
        """MJLS with i.i.d. modes, Pr(θ(k)=j) = p_j (thesis Theorems 5.2, 5.3)."""
        p = np.asarray(p, dtype=float)
        if p.ndim != 1:
            raise MeshflightError("MJLS.iid: p must be a probability vector")
        return cls(A, B, C, D, p, dt, **kw)

    n_modes = property(lambda self: len(self.A), doc="Number of modes N.")
    n_states = property(lambda self: self.A[0].shape[0], doc="State dimension n.")
    n_inputs = property(lambda self: self.B[0].shape[1], doc="Disturbance dimension m (w).")
    n_outputs = property(lambda self: self.C[0].shape[0], doc="Error dimension q (z).")

    @property
    def transition_matrix(self):
        """The N×N transition matrix (rows equal to p when i.i.d.)."""
        return self.P

    @property
    def probabilities(self):
        """p with p_ij = p_j (i.i.d. case only)."""
        if not self.is_iid:
            raise AnalysisError("MJLS: the modes are not i.i.d.; use transition_matrix")
        return self.P[0]

    @property
    def stationary(self):
        """Stationary distribution π of the mode chain (π = πP)."""
        return self.P[0].copy() if self.is_iid else _stationary(self.P)

    def mode(self, j):
        """Mode ``j`` as a python-control ``StateSpace`` (A_j, B_j, C_j, D_j, dt)."""
        import control as ct
        if not 0 <= j < self.n_modes:
            raise MeshflightError(f"MJLS: mode {j} does not exist (N = {self.n_modes})")
        kw = {}
        # python-control reserves '.' in signal names; meshflight's "block.port" becomes "block:port"
        ctname = lambda names: [str(n).replace(".", ":") for n in names]
        if self.input_names:
            kw["inputs"] = ctname(self.input_names)
        if self.output_names:
            kw["outputs"] = ctname(self.output_names)
        if self.state_names:
            kw["states"] = ctname(self.state_names)
        dt = True if self.dt is None else self.dt
        return ct.ss(self.A[j], self.B[j], self.C[j], self.D[j], dt, **kw)

    def __repr__(self):
        kind = "iid p=" + np.array2string(self.P[0], precision=4) if self.is_iid else "Markov"
        return (f"MJLS(n_modes={self.n_modes}, n_states={self.n_states}, n_inputs={self.n_inputs}, "
                f"n_outputs={self.n_outputs}, {kind}, dt={self.dt})")

    # Modes with zero probability never occur (i.i.d. case); dropping them
    # keeps the averaged equations exact and the matrices smaller.
    def _active(self):
        if self.is_iid:
            keep = [j for j in range(self.n_modes) if self.P[0, j] > 0]
            return keep
        return list(range(self.n_modes))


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


@dataclass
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
        except StopIteration as e:
            raise SolverError(f"h2_norm: Gramian equation: {e}", status="numerical_trouble") from e
    return math.sqrt(max(float(val), 0.0))
