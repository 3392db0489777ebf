"""A lower end for the H∞ norm of an i.i.d. MJLS: a deterministic sinusoid and its exact mean-square gain.

For a deterministic disturbance w(k) = Re(a e^{iωk}) (it depends on no mode,
so it is admissible for every information pattern of thesis eq. 5.3), split
the state into its mean and the deviation, x = x̄ + e.  The mean obeys the
mean system (Ā, B̄) because θ(k) is independent of x(k); the deviation obeys

    e(k+1) = A_θ e(k) + ΔM_θˣ [x̄(k); w(k)],    ΔM_θ = M_θ − M̄,

with E e = 0 and no cross terms (θ(k) is independent of e(k)).  In the
stationary periodic regime the time averages are exact:

    avg E‖z‖² = ½ a* N(ω) a,   avg ‖w‖² = ½ a* a,
    N(ω) = Ō*Ō + Σ_j v_j T_j* (L_jᵀ diag(V, I) L_j) T_j,
    J = [(e^{iω}I − Ā)⁻¹B̄; I],  Ō = M̄ᶻ J,  T_j = R_j J,

where V solves the open loop's Stein equation V − E[A_θᵀ V A_θ] = E[C_θᵀ C_θ]
(one solve, independent of ω and a) and the deviation is written
ΔM_j = L_j R_j with weight v_j: for enumerated modes L_j = I, R_j = M_j − M̄,
v_j = p_j; for independent links the moment form's low-rank factors.  At
ω = 0 or π, a is real and the ½ drop out of both.  Truncated to T steps the
disturbance has finite energy and a gain tending to √(a*Na / a*a), so the
norm is at least that: γ_lo = √λmax(N(ω)) at the peak over ω.

The certified value subtracts the effect of V's rounding: with the residual
E_V of the stored V, the true V differs by (I − L)⁻¹(E_V), bounded in the
Loewner order by ‖E_V‖₂ · X_I/(1 − r_I), X_I the solution for the identity
(residual r_I), as in :func:`._hinf_lower.check_lower`; and 1e-9 relative
for the complex solves (the margin of the one-mode frequency witness).

On the 9-UAV mesh of thesis ch. 6 this witness (its peak is at ω = 0, a
constant disturbance) comes within 3e-4 of the norm at every loss
probability measured, where the pulse-then-feedback disturbance of
:func:`._hinf_lower.check_lower` stays 27–55 % below it: the worst
disturbance there builds up over ~1e7 steps, a sinusoid is already
stationary.  Nothing here is public API.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from ._hinf_base import LowerCertificate
from ._mjls_lowrank import IterativeSolveError as _IterativeSolveError

__all__ = ["Spread", "sinusoid_witness", "check_sinusoid"]

#: relative margin left for the rounding of the complex solves (as the one-mode frequency witness)
MARGIN = 1e-9
#: frequencies of the coarse grid on [0, π] (plus the mean system's eigenvalue angles)
GRID = 65
#: above this many states no Schur form of Ā (≈ 40 s at n = 1504): an LU per frequency on a
#: grid of LARGE_GRID points and a short refinement
SCHUR_STATES = 400
LARGE_GRID = 9
#: GMRES restarts (of 60) allowed to a Stein solve without low-rank factors: the witness is
#: optional, a solve that crawls is abandoned (IterativeSolveError) and the next witness tried
MAX_RESTARTS = 20


class Spread:
    """Mean and deviations of an i.i.d. system, and its open-loop Stein solve.

    Parameters
    ----------
    n, m, q : int
        States, disturbances, errors.
    Mbar : ndarray, (n + q, n + m)
        E[M_θ], M_θ = [[A_θ, B_θ], [C_θ, D_θ]].
    factors : list of (v, L, R)
        E[M_θᵀ W M_θ] = M̄ᵀ W M̄ + Σ v L... : the deviations ΔM = L R with weight v.
    stein : callable
        ``stein(Q) -> X`` solving X − E[A_θᵀ X A_θ] = Q (the open loop).
    """

    def __init__(self, n, m, q, Mbar, factors, stein):
        self.n, self.m, self.q = n, m, q
        self.Mbar, self.factors, self.stein = Mbar, factors, stein

    @classmethod
    def of_modes(cls, m):
        """From an i.i.d. :class:`~meshflight.solvers.mjls.MJLS` (its active modes); None for Markov P."""
        if not m.is_iid or m.n_states == 0:
            return None
        act = m._active()
        p = np.array([m.P[0, j] for j in act])
        M = [np.block([[m.A[j], m.B[j]], [m.C[j], m.D[j]]]) for j in act]
        Mbar = sum(pj * Mj for pj, Mj in zip(p, M))
        eye = np.eye(m.n_states + m.n_outputs)
        factors = [(float(pj), eye, Mj - Mbar) for pj, Mj in zip(p, M) if pj > 0]
        return cls(m.n_states, m.n_inputs, m.n_outputs, Mbar, factors, _open_loop_stein([m.A[j] for j in act], p))

    @classmethod
    def of_moments(cls, mf, game=None):
        """From an :class:`~meshflight.solvers.mjls_links.IndependentLinksMJLS` (its low-rank link terms)."""
        from ._links_game import MomentGame
        game = MomentGame(mf) if game is None else game
        mom = game.mom
        st = game.stein([np.zeros((mom.m, mom.n))])
        return cls(mom.n, mom.m, mom.q, mom.Mbar, list(mom.terms),
                   lambda Q: st.solve([Q], rtol=1e-11)[0])

    def open_loop(self, X):
        """E[A_θᵀ X A_θ] from the mean and the factors."""
        n = self.n
        A = self.Mbar[:n, :n]
        out = A.T @ X @ A
        for v, L, R in self.factors:
            LR = L[:n] @ R[:, :n]
            out = out + v * (LR.T @ X @ LR)
        return 0.5 * (out + out.T)

    def output_weight(self):
        """E[C_θᵀ C_θ]."""
        n = self.n
        C = self.Mbar[n:, :n]
        out = C.T @ C
        for v, L, R in self.factors:
            LR = L[n:] @ R[:, :n]
            out = out + v * (LR.T @ LR)
        return 0.5 * (out + out.T)


def _open_loop_stein(A, p):
    """X ↦ the solution of X − Σ p_j A_jᵀ X A_j = Q (:func:`._mjls_riccati.open_loop_solver`).

    The low-rank factors are used whenever they exist; plain GMRES gets
    MAX_RESTARTS restarts (the witness is optional: a crawling solve is abandoned).
    """
    from . import _mjls_riccati as _ric
    solve = _ric.open_loop_solver(list(A), np.tile(p, (len(A), 1)), p, True, maxiter=MAX_RESTARTS)
    return lambda Q: solve([Q], rtol=1e-11)[0]


class _Witness:
    """N(ω) of the module docstring for one V, with the rounding terms."""

    def __init__(self, sp: Spread, solved=None):
        n = sp.n
        self.sp = sp
        Q = sp.output_weight()
        V, X = (sp.stein(Q), sp.stein(np.eye(n))) if solved is None else solved
        self.res_V = float(np.linalg.norm(V - sp.open_loop(V) - Q, 2))
        r_I = float(np.linalg.norm(X - sp.open_loop(X) - np.eye(n), 2))
        ok = bool(np.all(np.isfinite(V)) and np.all(np.isfinite(X)) and r_I < 0.5)
        self.ok = ok and bool(np.linalg.eigvalsh(0.5 * (X + X.T))[0] > 0)
        X = X / (1.0 - r_I) if self.ok else X
        self.S, self.E = [], []
        for v, L, _ in sp.factors:
            W = L[:n].T @ V @ L[:n] + L[n:].T @ L[n:]
            self.S.append(v * 0.5 * (W + W.T))
            self.E.append(v * (L[:n].T @ X @ L[:n]))
        self.schur = n <= SCHUR_STATES
        self.T = self.U = self.UB = None          # the Schur form of Ā, made for a grid (use_schur)

    def use_schur(self):
        """Factor Ā once (complex Schur form) for many frequencies; below SCHUR_STATES only."""
        if self.schur and self.T is None:
            sp = self.sp
            self.T, self.U = sla.schur(sp.Mbar[:sp.n, :sp.n].astype(complex), output="complex")
            self.UB = self.U.conj().T @ sp.Mbar[:sp.n, sp.n:]

    def forms(self, w):
        """(N(ω), its error form) as m × m Hermitian matrices."""
        sp = self.sp
        n = sp.n
        if self.T is not None:
            X = self.U @ sla.solve_triangular(np.exp(1j * w) * np.eye(n) - self.T, self.UB)
        else:
            X = np.linalg.solve(np.exp(1j * w) * np.eye(n) - sp.Mbar[:n, :n], sp.Mbar[:n, n:])
        J = np.vstack([X, np.eye(sp.m)])
        O = sp.Mbar[n:] @ J
        N = O.conj().T @ O
        E = np.zeros_like(N)
        for (_, _, R), S, Ek in zip(sp.factors, self.S, self.E):
            T = R @ J
            N = N + T.conj().T @ S @ T
            E = E + T.conj().T @ Ek @ T
        return 0.5 * (N + N.conj().T), 0.5 * (E + E.conj().T)

    def peak(self, w):
        return float(np.linalg.eigvalsh(self.forms(w)[0])[-1])

    def certified(self, w, a) -> tuple[float, float, float]:
        """(γ_lo, a*Na, error) for the amplitude ``a`` at ω (real a at ω = 0, π)."""
        N, E = self.forms(w)
        a = np.asarray(a, dtype=complex)
        a = a / np.linalg.norm(a)
        num = float(np.real(a.conj() @ N @ a))
        err = self.res_V * float(np.real(a.conj() @ E @ a)) + MARGIN * abs(num)
        g2 = num - err
        return (math.sqrt(g2) if g2 > 0 else 0.0), num, err


def _frequencies(sp: Spread):
    n = sp.n
    if n > SCHUR_STATES:
        return np.linspace(0.0, math.pi, LARGE_GRID)
    lam = np.linalg.eigvals(sp.Mbar[:n, :n])
    near = np.abs(np.angle(lam[np.abs(lam) > 0.5]))
    near = near[np.argsort(-np.abs(lam[np.abs(lam) > 0.5]))][:32]
    return np.unique(np.concatenate([np.linspace(0.0, math.pi, GRID), near]))


def _amplitude(N, w):
    """Top eigenvector of N; real at ω = 0 and π, where the disturbance a·(±1)^k must be real."""
    if w in (0.0, math.pi) or abs(math.sin(w)) < 1e-15:
        lam, vec = np.linalg.eigh(np.real(N))
        return vec[:, -1].astype(complex)
    lam, vec = np.linalg.eigh(N)
    return vec[:, -1]


def sinusoid_witness(sp: Spread | None, solved=None, frequency=None, need=None) -> LowerCertificate | None:
    """The certified gain of the best sinusoid over a refined frequency grid (module docstring).

    ``solved``: (V, X_I) when the caller has already solved the open loop's
    Stein equations for E[C_θᵀC_θ] and I (their residuals are computed here).
    ``frequency``: an ω to try first (the peak at a neighbouring sweep point);
    when its certified gain reaches ``need`` the grid is skipped (on the
    9-UAV sweep one frequency instead of ~100).  A hint changes the cost,
    never the validity: the witness is certified at whatever ω it names.
    Returns a :class:`~._hinf_base.LowerCertificate` with ``kind="sinusoid"``,
    ``frequency`` = ω and ``w0`` = the unit amplitude a, or None (Markov P,
    no states, or the open loop's Stein solve failed).
    """
    if sp is None:
        return None
    try:
        wit = _Witness(sp, solved)
    except (np.linalg.LinAlgError, ValueError, _IterativeSolveError):
        return None
    if not wit.ok:
        return None
    if frequency is not None and need is not None and 0.0 <= frequency <= math.pi:
        hinted = _at(wit, float(frequency))
        if hinted.gamma >= need:
            return hinted
    wit.use_schur()
    ws = _frequencies(sp)
    vals = np.array([wit.peak(w) for w in ws])
    k = int(np.argmax(vals))
    best_w = float(ws[k])
    lo, hi = float(ws[max(k - 1, 0)]), float(ws[min(k + 1, len(ws) - 1)])
    if hi > lo:
        from scipy.optimize import minimize_scalar
        r = minimize_scalar(lambda w: -wit.peak(w), bounds=(lo, hi), method="bounded",
                            options={"xatol": 1e-12, "maxiter": 500 if wit.schur else 12})
        if -r.fun > vals[k]:
            best_w = float(r.x)
    return _at(wit, best_w)


def _at(wit: _Witness, w: float) -> LowerCertificate:
    """The certified witness of the best amplitude at ω."""
    a = _amplitude(wit.forms(w)[0], w)
    g, num, err = wit.certified(w, a)
    return LowerCertificate(g, (), a, None, num, 1.0, err, g > 0, (), math.nan, "sinusoid", w)


def check_sinusoid(sp: Spread, certificate: LowerCertificate) -> bool:
    """Re-check a sinusoid witness from the system alone: fresh Stein solves, the stored ω and a."""
    try:
        wit = _Witness(sp)
    except (np.linalg.LinAlgError, ValueError, _IterativeSolveError):
        return False
    if not wit.ok:
        return False
    g, _, _ = wit.certified(float(certificate.frequency), certificate.w0)
    # The fresh solves differ from the stored ones in their last digits.
    return bool(g >= certificate.gamma * (1 - 1e-7))
