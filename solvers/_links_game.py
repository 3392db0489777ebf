"""The i.i.d. H∞ Riccati game of a moment form (independent Bernoulli links), without enumerating modes.

For the moment form M(θ) = M₀ + Σ θ_i L_i R_i (:mod:`.mjls_links`) with
independent flags, every expectation the game needs is

    E[M(θ)ᵀ W M(θ)] = M̄ᵀ W M̄ + Σ_i v_i R_iᵀ (L_iᵀ W L_i) R_i,   v_i = q_i (1 − q_i),

k + 1 terms of which k are low rank (r_i ≈ 2–8 scalars a link), where the
enumerated MJLS has 2^k modes and its exact equivalent 2k.  :class:`MomentGame`
offers the interface :func:`~._mjls_riccati.newton_test` and
:class:`~._hinf_search.GammaSearch` use (``step``, ``stein``, ``perturbed``),
so the Newton test, the γ search and the certificates are the same
algorithms as for an MJLS; only the expectation changes.

The Stein equation of one Newton step, X − L_K(X) = R with

    L_K(X) = F̄ᵀ X F̄ + Σ_i v_i T_iᵀ (L_iˣᵀ X L_iˣ) T_i,   F̄ = Ā + B̄K,  T_i = R_i [I; K],

is solved by a Kronecker LU for small n, else by GMRES preconditioned with
the mean closed loop's ordinary Stein solve (X − F̄ᵀXF̄ = R by one real Schur
form, :class:`~._mjls_lowrank.SchurStein`): the neglected part is the k
low-rank terms.  Above REUSE_STATES, when the mean open loop Ā is block
triangular (formation meshes), the preconditioner is Ā's Stein solve from the
structured Schur form of :mod:`._stein_structured` (0.8 s at n = 1504 instead
of a 33 s dense reduction), shared by every gain: GMRES then also recovers the
feedback B̄K (5 iterations at rtol 1e-9 on the 10×10 mesh at γ = 389.4).  Memory is a few n² matrices (G, one Schur basis, the GMRES
basis of ≤ 60 n² vectors), never N·n² per mode.  Nothing here is public API.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sps

from . import _mjls_lowrank as _lr
from . import _mjls_riccati as _ric
from . import _stein_structured as _ss

#: n up to which the Stein equation is solved by the LU of its n²×n² Kronecker matrix
DENSE_STATES = 24
#: GMRES iterations per Stein solve before it is reported unconverged (IterativeSolveError)
MAX_GMRES = 120
#: above this many states a Schur-form preconditioner is kept across gains (a Schur form at
#: n = 1504 takes ~40 s on the two-core machine, a GMRES iteration ~1.6 s)
REUSE_STATES = 300
#: n above which a sparse Ā is kept for ĀᵀXĀ
SPARSE_STATES = 300
#: iterations with an old preconditioner above which it is rebuilt at the current gain (≈ its cost)
REBUILD_ITERATIONS = 25


class Moments:
    """The mean and the low-rank variance terms of a moment form, as plain arrays.

    Attributes
    ----------
    n, m, q : int
        States, disturbances, errors.
    Mbar : ndarray, (n + q, n + m)
        E[M(θ)] = M₀ + Σ q_i L_i R_i.
    terms : list of (v, L, R)
        The links with variance v_i > 0 and their factors.
    """

    def __init__(self, mf):
        self.n, self.m, self.q = mf.n_states, mf.n_inputs, mf.n_outputs
        A, B, C, D = mf.mean()
        self.Mbar = np.block([[A, B], [C, D]])
        self.terms = [(t.variance, np.asarray(t.L, float), np.asarray(t.R, float)) for t in mf.links
                      if t.variance > 0]
        self.k = len(self.terms)
        n = self.n
        self.Lx = np.hstack([L[:n] for _, L, _ in self.terms]) if self.terms else np.zeros((n, 0))
        self.Lz = np.hstack([L[n:] for _, L, _ in self.terms]) if self.terms else np.zeros((self.q, 0))
        self.R = np.vstack([R for _, _, R in self.terms]) if self.terms else np.zeros((0, n + self.m))
        self.cuts = np.cumsum([0] + [L.shape[1] for _, L, _ in self.terms])
        self.v = np.array([v for v, _, _ in self.terms])
        A = self.Mbar[:n, :n]
        # a sparse Ā (formation meshes: 1.7 % filled at n = 1504) makes ĀᵀXĀ n·nnz flops instead of 2n³
        self.A_sparse = sps.csr_matrix(A) if n > SPARSE_STATES and np.count_nonzero(A) < 0.05 * A.size else None

    def congruence(self, X, K=None):
        """F̄ᵀ X F̄ for F̄ = Ā + B̄K (K None: Ā), through the sparse Ā when there is one."""
        n = self.n
        A, B = self.Mbar[:n, :n], self.Mbar[:n, n:]
        if self.A_sparse is None:
            F = A if K is None else A + B @ K
            return F.T @ X @ F
        XF = np.asarray(self.A_sparse.T @ X).T                  # X Ā (X symmetric)
        if K is not None:
            XF = XF + (X @ B) @ K
        out = np.asarray(self.A_sparse.T @ XF)
        return out if K is None else out + K.T @ (B.T @ XF)

    def inner(self, X, Iz: float = 1.0) -> np.ndarray:
        """blockdiag(v_i L_iᵀ diag(X, Iz·I) L_i), the links' r×r weights (Σr × Σr, block diagonal)."""
        S = np.zeros((self.R.shape[0], self.R.shape[0]))
        if not self.k:
            return S
        XL = X @ self.Lx
        for i, (a, b) in enumerate(zip(self.cuts[:-1], self.cuts[1:])):
            blk = self.Lx[:, a:b].T @ XL[:, a:b]
            if Iz:
                blk = blk + Iz * (self.Lz[:, a:b].T @ self.Lz[:, a:b])
            S[a:b, a:b] = self.v[i] * 0.5 * (blk + blk.T)
        return S

    def state_quad(self, X, Iz: float = 0.0) -> np.ndarray:
        """E[A(θ)ᵀ X A(θ)] + Iz·E[C(θ)ᵀ C(θ)] (the open loop's second-moment operator and weight)."""
        n = self.n
        H = self.congruence(X)
        if Iz:
            C = self.Mbar[n:, :n]
            H = H + Iz * (C.T @ C)
        if self.k:
            Rx = self.R[:, :n]
            H = H + Rx.T @ (self.inner(X, Iz) @ Rx)
        return _ric.sym(H)

    def quad(self, X, T=None, Iz: float = 1.0) -> np.ndarray:
        """E[(M(θ) T)ᵀ diag(X, Iz·I) (M(θ) T)] for a column map T ((n + m) × c; default I)."""
        n = self.n
        Mb = self.Mbar if T is None else self.Mbar @ T
        R = self.R if T is None else self.R @ T
        top = Mb[:n]
        if T is None and self.A_sparse is not None:
            XB = X @ top[:, n:]
            AXB = np.asarray(self.A_sparse.T @ XB)
            H = np.block([[self.congruence(X), AXB], [AXB.T, top[:, n:].T @ XB]])
        else:
            H = top.T @ (X @ top)
        if Iz:
            H = H + Iz * (Mb[n:].T @ Mb[n:])
        if self.k:
            H = H + R.T @ (self.inner(X, Iz) @ R)
        return _ric.sym(H)


class MomentStein:
    """X − L_K(X) = R for the closed loop w = Kx of a moment form (module docstring).

    ``ref``: a one-element list shared by the Stein solvers of one game, holding
    the Schur-form preconditioner of an earlier gain; GMRES is run with it
    while that costs fewer iterations than a new Schur form (REBUILD_ITERATIONS),
    then the preconditioner is rebuilt at the current gain.
    """

    def __init__(self, mom: Moments, K, ref=None):
        n = mom.n
        self.mom, self.n, self.iterations = mom, n, 0
        IK = np.vstack([np.eye(n), K])
        self.K = np.asarray(K, float)
        self.Fbar = mom.Mbar[:n] @ IK
        self.T = mom.R @ IK                      # Σr × n
        self.lu = self.pre = None                # factored on the first solve (apply alone needs neither)
        self.ref = [None] if ref is None else ref

    def _factor(self):
        n, mom = self.n, self.mom
        if n <= DENSE_STATES:
            M = np.eye(n * n) - np.kron(self.Fbar.T, self.Fbar.T)
            for i, (a, b) in enumerate(zip(mom.cuts[:-1], mom.cuts[1:])):
                Fi = mom.Lx[:, a:b] @ self.T[a:b]
                M -= mom.v[i] * np.kron(Fi.T, Fi.T)
            self.lu = sla.lu_factor(M)
        elif self.ref[0] is not None and n > REUSE_STATES:
            self.pre = self.ref[0]                               # (SchurStein, the F̄ it was built for)
        elif n > REUSE_STATES and (open_loop := _ss.structured_stein(self.mom.Mbar[:n, :n])) is not None:
            self.pre = self.ref[0] = (open_loop, None)           # Ā's structured Schur form, for every gain
        else:
            self.pre = self.ref[0] = (_lr.SchurStein(self.Fbar), self.Fbar)

    def apply(self, X):
        """L_K(X)."""
        mom = self.mom
        Y = mom.congruence(X, self.K)
        if mom.k:
            Y = Y + self.T.T @ (mom.inner(X, 0.0) @ self.T)
        return _ric.sym(Y)

    def solve(self, R, x0=None, rtol=1e-11, maxiter=None, loosest=1e-9):
        """Solve X − L_K(X) = R[0]; returns [X] (the interface of :class:`~._mjls_riccati.Stein`).

        GMRES runs to min(rtol, ``loosest``) (the Newton test's increment sign
        test needs 1e-9; an inexact Newton step passes a larger ``loosest``).
        """
        R0 = _ric.sym(np.asarray(R[0], float))
        n = self.n
        if self.lu is None and self.pre is None:
            self._factor()
        if self.lu is not None:
            return [_ric.sym(sla.lu_solve(self.lu, R0.reshape(-1)).reshape(n, n))]
        op = lambda Z: Z - self.apply(Z)
        X, its, ok = _lr._gmres(op, self.pre[0].solve, R0, min(rtol, loosest), maxiter or MAX_GMRES)
        self.iterations += its
        if (not ok or its > REBUILD_ITERATIONS) and self.pre[1] is not self.Fbar:
            self.pre = self.ref[0] = (_lr.SchurStein(self.Fbar), self.Fbar)     # a new reference at this gain
            X, its, ok = _lr._gmres(op, self.pre[0].solve, R0, min(rtol, loosest), maxiter or MAX_GMRES)
            self.iterations += its
        if not ok:
            raise _lr.IterativeSolveError(f"moment-form Stein solve: GMRES did not converge in {its} iterations")
        return [X]


class MomentGame(_ric.Game):
    """The disturbance game of eq. C.16 for a moment form (same interface as :class:`~._mjls_riccati.Game`).

    Parameters
    ----------
    mf : IndependentLinksMJLS
    """

    def __init__(self, mf):
        self.mom = Moments(mf)
        self.n, self.m = self.mom.n, self.mom.m
        self.iid, self.nu = True, 1
        self.N = max(2 * self.mom.k, 1)          # modes of the exact equivalent (for the flop models)
        self.E = None                            # added state weight (perturbed game)
        self.ref = [None]                        # the shared Schur preconditioner (MomentStein)
        self.options = _ric.DEFAULT_OPTIONS
        self.lowrank = None

    def perturbed(self, E) -> "MomentGame":
        g = MomentGame.__new__(MomentGame)
        g.__dict__.update(self.__dict__)
        g.E = np.asarray(E, float) if self.E is None else self.E + E
        return g

    def hamiltonian(self, G):
        H = self.mom.quad(np.asarray(G[0], float))
        if self.E is not None:
            H[:self.n, :self.n] += self.E
        return [H]

    def closed_loop(self, K):
        raise NotImplementedError("a moment form has no mode list; use stein(K)")

    def stein(self, K):
        return MomentStein(self.mom, K[0], self.ref)


def d_bound(mom: Moments) -> float:
    """√λmax E[DᵀD]: V(0) = γ²I − E DᵀD must be ≻ 0 (a lower bound on the norm)."""
    n = mom.n
    T = np.vstack([np.zeros((n, mom.m)), np.eye(mom.m)])
    H = mom.quad(np.zeros((n, n)), T)
    return math.sqrt(max(float(np.linalg.eigvalsh(H).max()), 0.0)) if H.size else 0.0


def mean_lower_bound(mom: Moments) -> float:
    """The largest gain of the mean system (Ā, B̄, C̄, D̄) on a frequency grid: E‖z‖² ≥ ‖E z‖²."""
    n = mom.n
    Ab, Bb, Cb, Db = mom.Mbar[:n, :n], mom.Mbar[:n, n:], mom.Mbar[n:, :n], mom.Mbar[n:, n:]
    lam = np.linalg.eigvals(Ab)
    ws = np.concatenate([np.linspace(0.0, np.pi, 17), np.abs(np.angle(lam[np.abs(lam) > 0.5]))[:64]])
    H, Q = sla.hessenberg(Ab, calc_q=True)
    Bh, Ch = Q.T @ Bb, Cb @ Q
    best = 0.0
    for w in ws:
        X = sla.solve(np.exp(1j * w) * np.eye(n) - H, Bh)
        best = max(best, float(np.linalg.norm(Ch @ X + Db, 2)))
    return best
