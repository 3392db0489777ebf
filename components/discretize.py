"""Exact discretization of continuous LTI dynamics over one communication step.

Shared by the co-simulation master, the linearizer (both in
:mod:`meshflight.solvers`) and FMU export (:mod:`meshflight.fmus.codegen`), so it
lives in the bottom layer where all three can use it.  The step is the matrix
exponential of the augmented system (Van Loan's block form), exact for inputs held
constant (ZOH) or linear (FOH) over the step.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla


def foh_matrices(A: np.ndarray, Bz: np.ndarray, Bf: np.ndarray, h: float):
    """Exact discretization with zero-order-held inputs ``Bz`` and first-order-held inputs ``Bf``.

    Returns Φ, Γz, Γf0, Γf1 with x⁺ = Φx + Γz z_k + Γf0 r_k + Γf1 (r_{k+1} − r_k)/h.
    """
    n, mz, mf = A.shape[0], Bz.shape[1], Bf.shape[1]
    N = n + mz + 2 * mf
    Mx = np.zeros((N, N))
    Mx[:n, :n] = A
    Mx[:n, n:n + mz] = Bz
    Mx[:n, n + mz:n + mz + mf] = Bf
    Mx[n + mz:n + mz + mf, n + mz + mf:] = np.eye(mf)
    E = sla.expm(Mx * h)
    return (E[:n, :n], E[:n, n:n + mz], E[:n, n + mz:n + mz + mf], E[:n, n + mz + mf:])


def zoh_matrices(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization: Φ = e^{Ah}, Γ = ∫₀ʰ e^{As} ds B.

    The special case of :func:`foh_matrices` without first-order-held inputs (the
    augmented matrix is then the same (n + m)-square block ``[[A, B], [0, 0]]``).
    """
    Phi, Gam, _, _ = foh_matrices(A, B, np.zeros((A.shape[0], 0)), h)
    return Phi, Gam


__all__ = ["foh_matrices", "zoh_matrices"]
