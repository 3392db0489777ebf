"""Numerical kernels of :mod:`meshflight.solvers.stability`: frequency responses and the L1 norm of Eq 2.9."""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from meshflight.components.errors import AnalysisError


def _hessenberg_lu(M):
    """In-place LU of a stack of upper Hessenberg matrices (partial pivoting between adjacent rows)."""
    nw, n, _ = M.shape
    swaps = np.zeros((n, nw), bool)
    ls = np.zeros((n, nw), complex)
    for k in range(n - 1):
        sw = np.abs(M[:, k + 1, k]) > np.abs(M[:, k, k])
        if sw.any():
            tmp = M[sw, k].copy()
            M[sw, k] = M[sw, k + 1]
            M[sw, k + 1] = tmp
        piv = M[:, k, k]
        piv = np.where(piv == 0, 1e-300, piv)
        l = M[:, k + 1, k] / piv
        M[:, k + 1, k:] -= l[:, None] * M[:, k, k:]
        swaps[k], ls[k] = sw, l
    return M, swaps, ls


def _hessenberg_solve(U, swaps, ls, Y):
    """Solve with the factors of :func:`_hessenberg_lu` (Y: stack of right-hand sides, overwritten)."""
    n = U.shape[1]
    for k in range(n - 1):
        sw = swaps[k]
        if sw.any():
            tmp = Y[sw, k].copy()
            Y[sw, k] = Y[sw, k + 1]
            Y[sw, k + 1] = tmp
        Y[:, k + 1] -= ls[k][:, None] * Y[:, k]
    for k in range(n - 1, -1, -1):
        if k < n - 1:
            Y[:, k] -= np.einsum("fj,fjm->fm", U[:, k, k + 1:], Y[:, k + 1:])
        Y[:, k] /= U[:, k, k][:, None]
    return Y


def frequency_response(A, B, C, D, omega, dt: float = 0.0, chunk: int = 256) -> np.ndarray:
    """G(jω) = C (sI − A)⁻¹ B + D at s = jω (or z = e^{jω dt}), by linear solves.

    A is reduced once to upper Hessenberg form, A = Q Hₕ Qᵀ (backward
    stable); each (sI − Hₕ) Y = Qᵀ B is then solved by Gaussian elimination
    with partial pivoting between adjacent rows — O(n²) per frequency,
    vectorized over the grid — plus one step of iterative refinement, and
    G = (C Q) Y + D.  (No inverse is formed.)

    Parameters
    ----------
    A, B, C, D : array_like
        State space.
    omega : array_like
        Frequencies (rad/s).
    dt : float
        0 for continuous time, else the sample time (z = e^{jω dt}).
    chunk : int
        Frequencies solved at once (memory).

    Returns
    -------
    ndarray, shape (len(omega), p, m), complex
    """
    omega = np.atleast_1d(np.asarray(omega, float))
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
    n = A.shape[0]
    s = np.exp(1j * omega * dt) if dt else 1j * omega
    out = np.empty((omega.size, C.shape[0], B.shape[1]), complex)
    if n == 0:
        out[:] = D
        return out
    Hh, Q = sla.hessenberg(A, calc_q=True)
    Bq, Cq = Q.T @ B, C @ Q
    for k0 in range(0, omega.size, chunk):
        sk = s[k0:k0 + chunk]
        M = -np.broadcast_to(Hh, (sk.size, n, n)).astype(complex)
        M[:, np.arange(n), np.arange(n)] += sk[:, None]
        U, swaps, ls = _hessenberg_lu(M)
        Y = _hessenberg_solve(U, swaps, ls, np.broadcast_to(Bq, (sk.size,) + Bq.shape).astype(complex))
        R = Bq - sk[:, None, None] * Y + Hh @ Y             # residual of (sI − Hₕ) Y = Qᵀ B
        Y += _hessenberg_solve(U, swaps, ls, R)
        out[k0:k0 + chunk] = Cq @ Y + D
    return out


def l1_norm(sys, rtol: float = 1e-6) -> float:
    """‖t‖₁ of the impulse response of a stable LTI system (Eq 2.9).

    SISO: ∫₀^∞ |t(τ)| dτ (+|D|).  MIMO: the induced L∞ → L∞ norm,
    max_i Σ_j ‖t_ij‖₁.  Continuous systems are integrated on a uniform grid
    fine against the fastest pole and long against the slowest (exact
    propagation e^{A dτ}, composite Simpson); discrete ones sum |t_k|.

    Parameters
    ----------
    sys : control.StateSpace
        Stable, continuous or discrete.
    rtol : float
        Relative accuracy of the integral.

    Returns
    -------
    float
    """
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    if n == 0:
        return float(np.max(np.abs(D).sum(axis=1)))
    lam = np.linalg.eigvals(A)
    dt = float(sys.dt) if getattr(sys, "dt", 0) not in (None, True) and sys.dt else 0.0
    if dt:
        if np.max(np.abs(lam)) >= 1:
            raise AnalysisError(f"‖t‖₁ of an unstable discrete system (poles {_fmt_poles(lam[np.abs(lam) >= 1])})")
        decay = -np.log(np.max(np.abs(lam)))
        steps = int(min(2e6, np.ceil(-np.log(rtol) / max(decay, 1e-12)))) + 1
        acc, x = np.abs(D).copy(), B.copy()
        for _ in range(steps):
            acc += np.abs(C @ x)
            x = A @ x
        return float(np.max(acc.sum(axis=1)))
    if np.max(lam.real) >= 0:
        raise AnalysisError(f"‖t‖₁ of an unstable system (poles {_fmt_poles(lam[lam.real >= 0])})")
    slow, fast = -np.max(lam.real), np.max(np.abs(lam))
    t_end = -np.log(rtol) / slow * 1.5
    h = min(0.02 / fast, t_end / 2000.0)
    steps = int(np.ceil(t_end / h / 2.0)) * 2
    Phi = sla.expm(A * h)
    vals = np.empty((steps + 1,) + D.shape)
    x = B.copy()
    for k in range(steps + 1):
        vals[k] = C @ x
        x = Phi @ x
    w = np.ones(steps + 1)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    entry = h / 3.0 * np.tensordot(w, np.abs(vals), axes=1) + np.abs(D)
    return float(np.max(entry.sum(axis=1)))


def _fmt_poles(p) -> str:
    return ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" if abs(z.imag) > 1e-12 else f"{z.real:.4g}"
                     for z in np.atleast_1d(p)[:8])


