"""First and second moments of an MJLS driven by a deterministic excitation, step by step.

For x(k+1) = A_θ(k) x(k) + b_θ(k)(k), z(k) = C_θ(k) x(k) + d_θ(k)(k) with a
Markov mode process Pr(θ(k+1) = j | θ(k) = i) = p_ij (thesis Eq 4.3; an
i.i.d. process is the case p_ij = p_j), the mode-conditioned moments

    π_i(k) = Pr(θ(k) = i),  q_i(k) = E[x(k) 1{θ(k)=i}],  Q_i(k) = E[x(k) x(k)ᵀ 1{θ(k)=i}]

obey the exact recursions (Costa, Fragoso & Marques, *Discrete-Time Markov
Jump Linear Systems*, 2005, Prop. 3.35, with an input term)

    π_j(k+1) = Σ_i p_ij π_i(k)
    q_j(k+1) = Σ_i p_ij (A_i q_i(k) + π_i(k) b_i(k))
    Q_j(k+1) = Σ_i p_ij (A_i Q_i Aᵢᵀ + A_i q_i b_iᵀ + b_i q_iᵀ Aᵢᵀ + π_i b_i b_iᵀ)

and E[z(k)] = Σ_i (C_i q_i + π_i d_i), E[z_r(k)²] = Σ_i [C_i Q_i Cᵢᵀ + 2 C_i q_i d_iᵀ
+ π_i d_i d_iᵀ]_rr.  For an MJLS with exogenous input w, b_i = B_i w(k) (+ any
state excitation) and d_i = D_i w(k) (+ any output offset).

:func:`output_moments` takes any :class:`~meshflight.solvers.mjls.MJLS` (N
enumerated modes, general P); its cost is N n³ per step.  The moment form of
independent Bernoulli links (:class:`~meshflight.solvers.mjls_links.IndependentLinksMJLS`,
[A B; C D](θ) = M₀ + Σ θ_l L_l R_l) takes :func:`_moments_independent`
instead: k + 1 low-rank terms, never 2^k modes.  There the excitation terms
are given per term of [1, θ_1, …, θ_k] instead of per mode.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshflight.components.errors import AnalysisError


@dataclass
class MomentTrajectory:
    """Predicted moments of the outputs z(k), k = 0 … steps.

    Attributes
    ----------
    mean : ndarray, shape (steps + 1, q)
        E[z(k)].
    second : ndarray, shape (steps + 1, q)
        E[z(k)²], componentwise.
    mode_probability : ndarray, shape (steps + 1, N)
        π(k) (one column of ones for the moment form).
    """

    mean: np.ndarray
    second: np.ndarray
    mode_probability: np.ndarray

    @property
    def variance(self) -> np.ndarray:
        """E[z²] − E[z]², clipped at 0 (rounding can make it −1e-16)."""
        return np.maximum(self.second - self.mean ** 2, 0.0)


def _excitation(m, w, state_excitation, output_offset, steps):
    """b_i(k) (steps, N, n) and d_i(k) (steps + 1, N, q) from w(k) and the extra terms."""
    N, n, q = m.n_modes, m.n_states, m.n_outputs
    w = np.zeros((steps + 1, m.n_inputs)) if w is None else np.asarray(w, float).reshape(steps + 1, m.n_inputs)
    b = np.stack([w[:steps] @ B.T for B in m.B], axis=1) if m.n_inputs else np.zeros((steps, N, n))
    d = np.stack([w @ D.T for D in m.D], axis=1) if m.n_inputs else np.zeros((steps + 1, N, q))
    if state_excitation is not None:
        e = np.asarray(state_excitation, float)
        b = b + (e.reshape(steps, 1, n) if e.ndim == 2 else e.reshape(steps, N, n))
    if output_offset is not None:
        o = np.asarray(output_offset, float)
        d = d + (o.reshape(steps + 1, 1, q) if o.ndim == 2 else o.reshape(steps + 1, N, q))
    return b, d


def output_moments(m, steps: int, w=None, *, state_excitation=None, output_offset=None, initial=None,
                   x0=None) -> MomentTrajectory:
    """Mean and second moment of every output of an MJLS over ``steps`` steps.

    Parameters
    ----------
    m : MJLS
        Any number of modes, i.i.d. or Markov P (``m.P``); ``m.initial`` is π(0) unless ``initial`` is given.
    steps : int
    w : array_like, shape (steps + 1, n_inputs), optional
        Deterministic exogenous input w(k) (default 0).
    state_excitation : array_like, shape (steps, n) or (steps, N, n), optional
        Added to x(k+1) (mode-independent, or per mode θ(k); for the moment form
        (steps, k + 1, n): the coefficients of 1, θ_1, …, θ_k).
    output_offset : array_like, shape (steps + 1, q) or (steps + 1, N, q), optional
        Added to z(k) (mode-independent, or per mode θ(k); moment form as above).
    initial : array_like, shape (N,), optional
        π(0).
    x0 : array_like, shape (n,), optional
        Deterministic x(0) (default 0).

    Returns
    -------
    MomentTrajectory
    """
    if not isinstance(steps, (int, np.integer)) or steps < 0:
        raise AnalysisError(f"steps must be a whole number ≥ 0, got {steps!r}")
    if hasattr(m, "links") and hasattr(m, "A0"):          # the moment form of independent links
        return _moments_independent(m, int(steps), w, state_excitation, output_offset, x0)
    N, n = m.n_modes, m.n_states
    P = np.asarray(m.P, float)
    P = np.tile(P, (N, 1)) if P.ndim == 1 else P
    pi = np.asarray(m.initial if initial is None else initial, float).reshape(N)
    b, d = _excitation(m, w, state_excitation, output_offset, steps)
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, float).reshape(n)
    q = [p * x0 for p in pi]
    Q = [p * np.outer(x0, x0) for p in pi]
    mean = np.zeros((steps + 1, m.n_outputs))
    second = np.zeros((steps + 1, m.n_outputs))
    probs = np.zeros((steps + 1, N))
    for k in range(steps + 1):
        probs[k] = pi
        for i in range(N):
            C, di = m.C[i], d[k, i]
            Cq = C @ q[i]
            mean[k] += Cq + pi[i] * di
            second[k] += np.einsum("rj,rj->r", C @ Q[i], C) + 2 * Cq * di + pi[i] * di * di
        if k == steps:
            break
        nq, nQ = [], []
        for i in range(N):
            A, bi = m.A[i], b[k, i]
            Aq = A @ q[i]
            nq.append(Aq + pi[i] * bi)
            cross = np.outer(Aq, bi)
            nQ.append(A @ Q[i] @ A.T + cross + cross.T + pi[i] * np.outer(bi, bi))
        q = [sum(P[i, j] * nq[i] for i in range(N)) for j in range(N)]
        Q = [sum(P[i, j] * nQ[i] for i in range(N)) for j in range(N)]
        pi = P.T @ pi
    return MomentTrajectory(mean, second, probs)


def _link_terms(m, steps, state_excitation, output_offset):
    """Per-term excitation of a moment-form model: e (steps, k+1, n), o (steps+1, k+1, q) on [1, θ_1, …, θ_k]."""
    k, n, q = m.n_links, m.n_states, m.n_outputs

    def terms(x, rows, width):
        out = np.zeros((rows, k + 1, width))
        if x is not None:
            x = np.asarray(x, float)
            if x.ndim == 2:
                out[:, 0] = x.reshape(rows, width)
            else:
                out[:] = x.reshape(rows, k + 1, width)
        return out
    return terms(state_excitation, steps, n), terms(output_offset, steps + 1, q)


def _moments_independent(m, steps, w, state_excitation, output_offset, x0) -> MomentTrajectory:
    """Moments of the moment form [A B; C D](θ) = M₀ + Σ θ_l L_l R_l, θ_l independent, received w.p. q_l.

    ``m`` is a :class:`~meshflight.solvers.mjls_links.IndependentLinksMJLS`.  θ(k) is independent of
    x(k), so on ξ = [x; w; 1] with second moment Ξ, the excitation terms as a last column
    (e_l, o_l the coefficients of θ_l, :func:`_link_terms`):

        E[x⁺] = M̄_x E[ξ],   E[x⁺x⁺ᵀ] = M̄_x Ξ M̄_xᵀ + Σ v_l L̃_x,l (R̃_l Ξ R̃_lᵀ) L̃_x,lᵀ,   v_l = q_l (1 − q_l),

    the issue's E[AᵀGA] = ĀᵀGĀ + Σ p_l(1 − p_l) A_lᵀGA_l transposed, with each
    link's term kept low rank: L̃_l = [L_l, (e_l; o_l)], R̃_l = blkdiag(R_l, 1).
    """
    k, n, nw, nz = m.n_links, m.n_states, m.n_inputs, m.n_outputs
    e, o = _link_terms(m, steps, state_excitation, output_offset)
    w = np.zeros((steps + 1, nw)) if w is None else np.asarray(w, float).reshape(steps + 1, nw)
    qs = np.array([t.q for t in m.links])
    var = qs * (1 - qs)
    M0 = np.block([[m.A0, m.B0], [m.C0, m.D0]])
    Mbar0 = M0 + sum((ql * t.L) @ t.R for ql, t in zip(qs, m.links)) if k else M0
    Rt = [np.block([[t.R, np.zeros((t.R.shape[0], 1))], [np.zeros((1, n + nw)), np.ones((1, 1))]]) for t in m.links]
    x = np.zeros(n) if x0 is None else np.asarray(x0, float).reshape(n)
    X = np.outer(x, x)
    mean = np.zeros((steps + 1, nz))
    second = np.zeros((steps + 1, nz))
    for kk in range(steps + 1):
        c = np.concatenate([e[kk] if kk < steps else np.zeros((k + 1, n)), o[kk]], axis=1)   # (k+1, n+q)
        Mbar = np.hstack([Mbar0, (c[0] + qs @ c[1:])[:, None]])
        u = np.concatenate([w[kk], [1.0]])
        mu = np.concatenate([x, u])
        Xi = np.block([[X, np.outer(x, u)], [np.outer(u, x), np.outer(u, u)]])
        S = Mbar @ Xi @ Mbar.T
        for l, t in enumerate(m.links):
            if var[l] > 0:
                Lt = np.hstack([t.L, c[1 + l][:, None]])
                S += var[l] * (Lt @ (Rt[l] @ Xi @ Rt[l].T) @ Lt.T)
        xm = Mbar @ mu
        mean[kk] = xm[n:]
        second[kk] = np.diag(S)[n:]
        x, X = xm[:n], S[:n, :n]
    return MomentTrajectory(mean, second, np.ones((steps + 1, 1)))
