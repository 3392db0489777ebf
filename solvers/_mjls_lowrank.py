"""Stein solvers for i.i.d. MJLS whose modes differ by a low-rank matrix.

Packet-loss models have this structure: losing a packet removes the few
scalars the channel carries, so [A_j − Ā, B_j − B̄] has rank r (the number
of those scalars, 1–4 in the thesis' examples) for every mode j.  With the
closed loop F_j = A_j + B_j K of one Newton step on eq. C.16,

    Σ_j p_j F_jᵀ X F_j = F̄ᵀ X F̄ + W Z(X) Wᵀ,   Z(X) = Σ_j U_jᵀ X U_j (r×r),

where √p_j [ΔA_j ΔB_j] = U_j Vᵀ and W = [I; K]ᵀ V.  The generalized Stein
equation X − L(X) = R is therefore one ordinary Stein equation in the mean
closed loop F̄ plus a rank-r² correction, solved exactly by
Sherman–Morrison–Woodbury on the Kronecker operator: r(r+1)/2 + 1 ordinary
Stein solves sharing one Schur form and an r(r+1)/2 linear system.

The ordinary Stein solves use the real Schur form F̄ = Q T Qᵀ, the Cayley
map T_c = (T + I)⁻¹(T − I) (which keeps T's quasi-triangular canonical
form and turns X − TᵀXT = R̃ into T_cᵀY + Y T_c = −2 (T+I)⁻ᵀ R̃ (T+I)⁻¹)
and LAPACK's Bartels–Stewart ``dtrsyl`` inside a recursive block splitting.
Measured at n = 139 (one BLAS thread): 6–11 ms per solve against 147 ms
for SLICOT SB03MD on the same Schur form, residual 2e-15 relative.

Because a Schur form costs ~25 n³ flops (25 ms at n = 139, 40 s at
n = 1500 on the two-core machine), :class:`ClosedLoopSolver` keeps one
exact SMW inverse at a reference gain K_ref and solves for nearby K by
GMRES preconditioned with it, rebuilding the reference only when GMRES
would cost more than a rebuild.
"""
from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg as sla

class IterativeSolveError(np.linalg.LinAlgError):
    """A GMRES (or low-rank) Stein solve did not reach its tolerance.

    The one failure signal of the iterative kernels here and in
    :mod:`._mjls_riccati` (it used to be ``StopIteration`` in places).  A
    subclass of ``LinAlgError``, so a caller that treats any linear-algebra
    failure alike needs no change; the public functions turn it into a
    :class:`~meshflight.components.errors.SolverError` or an "undecided" verdict.
    """



TRSYL_BLOCK = 96            # leaf size of the recursive Sylvester solver (64–140 alike at n = 139, 64 best at 1500)
RANK_TOL = 1e-13            # singular values below RANK_TOL·‖[Ā B̄]‖_F count as zero
MAX_RANK = 6                # above, r(r+1)/2 + 1 Stein solves per reference cost more than GMRES
# A residual is accepted at ‖R − A X‖ ≤ rtol‖R‖ + ROUNDING_FLOOR‖X‖: the
# second term is the rounding of X − L(X) itself (~ε‖X‖ per product), which
# no iteration gets below when ‖X‖ ≫ ‖R‖ (ρ(L) near 1).
ROUNDING_FLOOR = 1e4 * np.finfo(float).eps
CAYLEY_MIN_DIST = 1e-3      # min |1 + λ(F̄)| for the Cayley map; closer to −1 falls back to SB03MD


def _sym(X):
    return 0.5 * (X + X.T)


def _sylv(A, B, C):
    """Solve Aᵀ X + X B = C for upper quasi-triangular A, B (real Schur canonical form).

    Recursive splitting (Jonsson & Kågström 2002) so that most flops are
    matrix products; leaves of size ≤ TRSYL_BLOCK go to LAPACK dtrsyl.
    """
    m, n = C.shape
    if m <= TRSYL_BLOCK and n <= TRSYL_BLOCK:
        X, scale, info = sla.lapack.dtrsyl(A, B, C, trana="T", tranb="N", isgn=1)
        if info < 0:
            raise ValueError(f"dtrsyl: argument {-info} illegal")
        return X / scale if scale != 1.0 else X
    if m >= n:
        k = m // 2
        if A[k, k - 1] != 0.0:          # never split a 2×2 block
            k += 1
        X1 = _sylv(A[:k, :k], B, C[:k])
        X2 = _sylv(A[k:, k:], B, C[k:] - A[:k, k:].T @ X1)
        return np.vstack([X1, X2])
    k = n // 2
    if B[k, k - 1] != 0.0:
        k += 1
    X1 = _sylv(A, B[:k, :k], C[:, :k])
    X2 = _sylv(A, B[k:, k:], C[:, k:] - X1 @ B[:k, k:])
    return np.hstack([X1, X2])


def _quasi_eigs(T):
    """Eigenvalues of a real quasi-triangular T from its diagonal blocks (O(n))."""
    n = T.shape[0]
    lam = np.diag(T).astype(complex)
    sub = np.flatnonzero(np.diag(T, -1) != 0.0)          # block (i, i+1) for i in sub
    if sub.size:
        a, d = T[sub, sub], T[sub + 1, sub + 1]
        bc = T[sub, sub + 1] * T[sub + 1, sub]
        h = 0.5 * (a + d)
        root = np.sqrt(complex(1) * (0.25 * (a - d) ** 2 + bc))
        lam[sub], lam[sub + 1] = h + root, h - root
    return lam


class SchurStein:
    """X − FᵀXF = R for one n×n matrix F (Schur form computed once).

    ``schur``: a real Schur form (T, Q) of F known by other means
    (:func:`._stein_structured.structured_schur`), used instead of a dense reduction.
    """

    def __init__(self, F, schur=None):
        n = F.shape[0]
        self.n = n
        T, Q = sla.schur(F, output="real") if schur is None else schur
        self.Q = Q
        lam = _quasi_eigs(T)
        self.rho = float(np.abs(lam).max()) if n else 0.0
        self.cayley = bool(np.abs(1.0 + lam).min() >= CAYLEY_MIN_DIST) if n else True
        if self.cayley:
            Minv = np.linalg.inv(T + np.eye(n))
            # (T + I)⁻¹ has T's block structure; clear the rounding below it.
            keep = np.triu(np.ones((n, n), dtype=bool), -1)
            keep[np.arange(1, n), np.arange(n - 1)] = T[np.arange(1, n), np.arange(n - 1)] != 0.0
            Minv[~keep] = 0.0
            self.Tc = np.eye(n) - 2.0 * Minv
            self.QM = Q @ Minv
        else:
            self.T = T

    # Schur coordinates: X = Q Y Qᵀ.
    def rhs(self, R):
        """Right-hand side in Cayley/Schur coordinates for a full R."""
        if self.cayley:
            return -2.0 * (self.QM.T @ R @ self.QM)
        return self.Q.T @ R @ self.Q

    def rhs_lowrank(self, W, E):
        """Right-hand side for R = W E Wᵀ without n³ work."""
        if self.cayley:
            G = self.QM.T @ W
            return -2.0 * (G @ E @ G.T)
        G = self.Q.T @ W
        return G @ E @ G.T

    def solve_schur(self, C):
        if self.cayley:
            return _sym(_sylv(self.Tc, self.Tc, C))
        import slycot
        out = slycot.sb03md57(self.T, np.eye(self.n), -_sym(C), dico="D", job="X", fact="F", trana="N")
        return _sym(out[2] / out[3])

    def back(self, Y):
        return _sym(self.Q @ Y @ self.Q.T)

    def solve(self, R):
        return self.back(self.solve_schur(self.rhs(R)))


def deviation_factors(M, p, tol=RANK_TOL, max_rank=MAX_RANK, seed=0):
    """Low-rank factors of the mode deviations √p_j (M_j − M̄).

    Parameters
    ----------
    M : list of (n, k) arrays
        Per-mode [A_j B_j] (or A_j alone).
    p : (N,) array
        Mode probabilities.

    Returns
    -------
    (U, V) with √p_j (M_j − M̄) = U[j] Vᵀ, U[j] (n×r), V (k×r) orthonormal,
    or None when the rank exceeds ``max_rank``.  The rank is found by a
    randomized range finder (Halko, Martinsson & Tropp 2011) and verified on
    the whole stacked matrix, so the cost is O(N n k r) even at n = 1500.
    """
    Mbar = sum(pj * Mj for pj, Mj in zip(p, M))
    S = np.vstack([math.sqrt(pj) * (Mj - Mbar) for pj, Mj in zip(p, M)])
    k = S.shape[1]
    scale = max(np.linalg.norm(Mbar), np.linalg.norm(S), 1e-300)
    probe = min(k, max_rank + 8)
    rng = np.random.default_rng(seed)
    Y = S @ rng.standard_normal((k, probe))
    Qy, _ = np.linalg.qr(Y)
    small = Qy.T @ S                       # probe × k
    Us, s, Vt = np.linalg.svd(small, full_matrices=False)
    r = int(np.sum(s > tol * scale))
    if r > max_rank:
        return None
    Ufull = Qy @ (Us[:, :r] * s[:r])
    V = Vt[:r].T
    # Verify: the range finder can only miss directions; check all of S.
    if np.linalg.norm(S - Ufull @ V.T) > 10 * tol * scale * math.sqrt(max(1, k)):
        return None
    n = M[0].shape[0]
    U = [Ufull[j * n:(j + 1) * n] for j in range(len(M))]
    return U, V


class LowRankInverse:
    """Exact inverse of X ↦ X − F̄ᵀXF̄ − W (Σ_j U_jᵀ X U_j) Wᵀ (Sherman–Morrison–Woodbury)."""

    def __init__(self, Fbar, W, U):
        t0 = time.perf_counter()
        self.ss = ss = SchurStein(Fbar)
        r = W.shape[1]
        self.r = r
        self.Ut = [ss.Q.T @ u for u in U]
        self.idx = np.triu_indices(r)
        self.basis = []
        k = len(self.idx[0])
        Phi = np.zeros((k, k))
        for col, (a, b) in enumerate(zip(*self.idx)):
            E = np.zeros((r, r))
            E[a, b] = E[b, a] = 1.0
            Y = ss.solve_schur(ss.rhs_lowrank(W, E))
            self.basis.append(Y)
            Phi[:, col] = self._z(Y)[self.idx]
        self.cap = np.eye(k) - Phi
        self.lu = sla.lu_factor(self.cap) if k else None
        self.seconds = time.perf_counter() - t0

    def _z(self, Y):
        return sum(u.T @ Y @ u for u in self.Ut)

    def solve(self, R):
        ss = self.ss
        Y = ss.solve_schur(ss.rhs(R))
        if self.basis:
            z = sla.lu_solve(self.lu, self._z(Y)[self.idx])
            Y = Y + np.tensordot(z, np.array(self.basis), axes=1)
        return ss.back(Y)


class ClosedLoopSolver:
    """X − Σ_j p_j (A_j + B_jK)ᵀ X (A_j + B_jK) = R for a sequence of gains K.

    One :class:`LowRankInverse` at a reference K_ref is kept; a solve at
    another K runs right-preconditioned GMRES with it (true residuals,
    relative tolerance ``rtol``).  The reference is rebuilt at the current K
    when GMRES needed more iterations than a rebuild is worth (measured
    times), or when it fails to converge — then the solve is exact.
    """

    def __init__(self, A, B, p, factors):
        self.A, self.B, self.p = A, B, p
        self.Abar = sum(pj * a for pj, a in zip(p, A))
        self.Bbar = sum(pj * b for pj, b in zip(p, B))
        self.U, V = factors
        n = A[0].shape[0]
        self.Vx, self.Vw = V[:n], V[n:]
        self.ref = None
        self.Kref = None
        self.stale = False
        self.t_iter = None
        self.rebuilds = 0

    def _W(self, K):
        return self.Vx if K is None else self.Vx + K.T @ self.Vw

    def _Fbar(self, K):
        return self.Abar if K is None else self.Abar + self.Bbar @ K

    def _rebuild(self, K):
        self.ref = LowRankInverse(self._Fbar(K), self._W(K), self.U)
        self.Kref = None if K is None else K.copy()
        self.stale = False
        self.rebuilds += 1

    def operator(self, K):
        Fb, W, U = self._Fbar(K), self._W(K), self.U

        def apply(X):
            Z = sum(u.T @ X @ u for u in U)
            return X - _sym(Fb.T @ X @ Fb) - _sym(W @ Z @ W.T)
        return apply

    def _same(self, K):
        if K is None or self.Kref is None:
            return K is None and self.Kref is None and self.ref is not None
        return K.shape == self.Kref.shape and np.array_equal(K, self.Kref)

    def solve(self, K, R, rtol=1e-10):
        """Returns (X, iterations).

        The residual test is ‖R − (X − L(X))‖_F ≤ rtol‖R‖_F +
        ROUNDING_FLOOR‖X‖_F.  A residual relative to ‖R‖ alone cannot be met
        when ‖X‖ ≫ ‖R‖ (ρ(L) near 1, e.g. a held signal that integrates while
        packets are lost): rounding in X − L(X) is ~ε‖X‖.  Treating that
        unreachable tolerance as a failed solve made the Newton test call a
        feasible γ infeasible (issue 11); a plain backward error (rtol·‖X‖)
        instead was too loose for the increments' sign test at n = 139.
        """
        if self.ref is None or self.stale:
            self._rebuild(K)
        apply = self.operator(K)
        exact = self._same(K)
        budget = 2 if exact else self._budget()
        X, its, ok = _gmres(apply, self.ref.solve, R, rtol, budget)
        if not ok and not exact:
            self._rebuild(K)
            X, its2, ok = _gmres(apply, self.ref.solve, R, rtol, 4)
            its += its2
        if not ok:
            raise IterativeSolveError(f"low-rank Stein solve: residual above rtol={rtol:g} (plus rounding) after rebuild")
        if not exact and its > max(2, budget // 2):
            self.stale = True           # the next gain gets a fresh reference
        return X, its

    def _budget(self):
        # GMRES iterations worth one rebuild, from a flop model (never from
        # timings: a budget read off the clock made the iteration, and so the
        # answer, differ from run to run).  A rebuild is a Schur form (~25 n³)
        # plus r(r+1)/2 + 1 Stein solves (~6 n³ each); an iteration is one
        # preconditioner solve and one operator application (~10 n³).
        k = self.ref.r * (self.ref.r + 1) // 2 + 1
        return int(min(30, max(3, round((25 + 6 * k) / 10))))


def _gmres(apply, prec, R, rtol, maxiter):
    """Right-preconditioned GMRES on n×n matrices.

    Converged when the true residual ‖R − A X‖_F ≤ rtol‖R‖_F +
    ROUNDING_FLOOR‖X‖_F (see :meth:`ClosedLoopSolver.solve`).  Returns
    (X, iterations, ok).
    """
    bnorm = np.linalg.norm(R)
    if bnorm == 0.0:
        return np.zeros_like(R), 0, True
    Vs, Zs = [R / bnorm], []
    H = np.zeros((maxiter + 1, maxiter))
    X = None
    for k in range(maxiter):
        Z = prec(Vs[k])
        Zs.append(Z)
        w = apply(Z)
        for _ in range(2):                       # twice is enough (Giraud et al. 2005)
            for i, v in enumerate(Vs):
                h = float(np.vdot(v, w))
                H[i, k] += h
                w = w - h * v
        H[k + 1, k] = np.linalg.norm(w)
        e1 = np.zeros(k + 2)
        e1[0] = bnorm
        y, *_ = np.linalg.lstsq(H[:k + 2, :k + 1], e1, rcond=None)
        est = np.linalg.norm(H[:k + 2, :k + 1] @ y - e1)
        X = sum(yi * z for yi, z in zip(y, Zs))
        scale = bnorm + ROUNDING_FLOOR * np.linalg.norm(X) / rtol
        last = H[k + 1, k] <= 1e-14 * bnorm or k == maxiter - 1
        if est <= 0.5 * rtol * scale or last:
            res = np.linalg.norm(R - apply(X))
            if res <= rtol * scale:
                return _sym(X), k + 1, True
            if last:
                return _sym(X), k + 1, False
        Vs.append(w / H[k + 1, k])
    return _sym(X), maxiter, False
