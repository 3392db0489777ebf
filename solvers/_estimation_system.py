"""Plant, checks, the Riccati step and the Theorem 4.3 bound shared by
:mod:`meshflight.solvers.estimation` (thesis Chapter 4), which re-exports the public names."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshflight.components.errors import AnalysisError

# --------------------------------------------------------------------------- checks

def _matrix(name: str, value, what: str) -> np.ndarray:
    """A finite real 2-D float array; scalars become 1×1 (V = W = 1 in §4.4.3)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise AnalysisError(f"{name} ({what}) is not a real matrix: {exc}") from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim == 1 and name in ("V", "W"):
        raise AnalysisError(f"{name} ({what}) must be a square matrix; got shape {arr.shape}")
    if arr.ndim == 1:
        arr = arr.reshape(1, -1) if name == "C" else arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise AnalysisError(f"{name} ({what}) must be 2-D; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise AnalysisError(f"{name} ({what}) has non-finite entries")
    return arr


def _probability(p) -> float:
    try:
        p = float(p)
    except (TypeError, ValueError):
        raise AnalysisError(f"loss probability p must be a number in [0, 1]; got {p!r}") from None
    if not (0.0 <= p <= 1.0):  # also rejects NaN
        raise AnalysisError(f"loss probability p must lie in [0, 1]; got {p}")
    return p


def _square(name: str, X: np.ndarray, size: int, what: str, against: str) -> None:
    if X.shape != (size, size):
        raise AnalysisError(f"{name} ({what}) must be {size}×{size} to match {against}; "
                              f"got {X.shape[0]}×{X.shape[1]}")


def _spectral_radius(A: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


@dataclass(frozen=True)
class LossySystem:
    """The plant of Eq 4.10 with its noise variances, checked once.

    Parameters
    ----------
    A : (n, n) array_like
        State matrix.
    B : (n, n_w) array_like
        Plant noise input matrix (``x(k+1) = A x(k) + B w(k)``).
    C : (n_y, n) array_like
        Output matrix.
    V : (n_y, n_y) array_like
        Sensor noise variance ``E[v vᵀ]``, symmetric positive definite.
    W : (n_w, n_w) array_like
        Plant noise variance ``E[w wᵀ]``, symmetric positive semidefinite
        (the thesis asks ``W > 0``; ``W = 0`` is allowed here).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    V: np.ndarray
    W: np.ndarray

    @classmethod
    def from_matrices(cls, A, B, C, V, W) -> "LossySystem":
        """Validate shapes, finiteness and definiteness; raise AnalysisError naming the matrix."""
        A = _matrix("A", A, "state matrix")
        B = _matrix("B", B, "plant noise input matrix")
        C = _matrix("C", C, "output matrix")
        V = _matrix("V", V, "sensor noise variance")
        W = _matrix("W", W, "plant noise variance")
        n = A.shape[0]
        _square("A", A, n, "state matrix", f"its {n} rows")
        if B.shape[0] != n:
            raise AnalysisError(f"B (plant noise input matrix) has {B.shape[0]} rows; A has {n}")
        if C.shape[1] != n:
            raise AnalysisError(f"C (output matrix) has {C.shape[1]} columns; A has {n} states")
        _square("V", V, C.shape[0], "sensor noise variance", f"C with {C.shape[0]} rows")
        _square("W", W, B.shape[1], "plant noise variance", f"B with {B.shape[1]} columns")
        for name, X, strict in (("V", V, True), ("W", W, False)):
            if not np.allclose(X, X.T, atol=1e-12 * max(1.0, np.abs(X).max())):
                raise AnalysisError(f"{name} must be symmetric")
            lam = np.linalg.eigvalsh(X).min()
            if (strict and lam <= 0) or lam < -1e-12 * max(1.0, np.abs(X).max()):
                need = "positive definite (V > 0, §4.4.1)" if strict else "positive semidefinite"
                raise AnalysisError(f"{name} must be {need}; smallest eigenvalue {lam:.3g}")
        return cls(A, B, C, V, W)

    @property
    def n(self) -> int:
        """State dimension ``n_x``."""
        return self.A.shape[0]

    @property
    def BWBt(self) -> np.ndarray:
        """``B W Bᵀ``, the plant noise term of the Riccati recursion."""
        return self.B @ self.W @ self.B.T

    def initial_covariance(self, M0) -> np.ndarray:
        """Checked ``M(0) = X_0``.

        Parameters
        ----------
        M0 : (n, n) array_like or None
            Initial prediction covariance; ``None`` means 0 (x(0) known exactly).
        """
        if M0 is None:
            return np.zeros((self.n, self.n))
        M0 = _matrix("M0", M0, "initial prediction covariance X_0")
        _square("M0", M0, self.n, "initial prediction covariance X_0", f"A ({self.n} states)")
        if np.linalg.eigvalsh(0.5 * (M0 + M0.T)).min() < -1e-12 * max(1.0, np.abs(M0).max()):
            raise AnalysisError("M0 (initial prediction covariance X_0) must be positive semidefinite")
        return 0.5 * (M0 + M0.T)


def _riccati(plant: LossySystem, M: np.ndarray, received: np.ndarray | bool):
    """One step of Theorem 4.2 for a batch of covariances ``M`` of shape (..., n, n).

    Returns ``(F, Z, M_next)``.  Where a packet is lost ``F = 0`` and ``Z = M``.
    ``Z`` is formed in Joseph form, ``(I−FC) M (I−FC)ᵀ + F V Fᵀ``, equal to the
    ``M − M Cᵀ[C M Cᵀ + V]⁻¹ C M`` of Theorem 4.2 but positive semidefinite by
    construction, which matters when ``M`` has grown by ``ρ(A)^{2k}`` along a
    long run of losses.
    """
    A, C, V = plant.A, plant.C, plant.V
    CM = C @ M
    S = CM @ C.T + V
    F = np.swapaxes(np.linalg.solve(S, CM), -1, -2)  # M Cᵀ S⁻¹ (S symmetric)
    received = np.asarray(received, dtype=bool)
    F = np.where(received[..., None, None], F, 0.0)
    IFC = np.eye(plant.n) - F @ C
    Z = IFC @ M @ np.swapaxes(IFC, -1, -2) + F @ V @ np.swapaxes(F, -1, -2)
    Z = 0.5 * (Z + np.swapaxes(Z, -1, -2))
    Mn = A @ Z @ A.T + plant.BWBt
    return F, Z, 0.5 * (Mn + np.swapaxes(Mn, -1, -2))


def _theta(theta, length: int | None = None) -> np.ndarray:
    th = np.asarray(theta)
    if th.ndim != 1:
        raise AnalysisError(f"theta (packet received flags) must be 1-D; got shape {th.shape}")
    if not np.all(np.isin(th, (0, 1))):
        raise AnalysisError("theta (packet received flags) must contain only 0 (lost) and 1 (received)")
    if length is not None and th.shape[0] != length:
        raise AnalysisError(f"theta has {th.shape[0]} entries; y has {length} samples")
    return th.astype(bool)


# --------------------------------------------------------------------------- Theorem 4.3

@dataclass(frozen=True)
class CriticalLossRate:
    """The Theorem 4.3 bound ``p ρ(A)² < 1``.

    Attributes
    ----------
    p_c : float
        ``1/ρ(A)²`` when ``ρ(A) > 1``; ``1.0`` when ``ρ(A) ≤ 1``, where the
        theorem puts no constraint on p (a stable plant needs no packets).
        ``float(result)`` gives ``p_c``.
    rho : float
        Spectral radius ``ρ(A)``.
    sufficient : bool
        True when C is square and invertible: then ``p ρ(A)² < 1`` is also
        sufficient for bounded ``σ̄(E[M(k)])``.  Otherwise it is only
        necessary (§4.4.3 shows a system with a smaller true threshold).
    """

    p_c: float
    rho: float
    sufficient: bool

    def admits(self, p: float) -> bool:
        """Whether ``p ρ(A)² < 1`` (Theorem 4.3); for ρ(A) < 1 even p = 1 is admitted."""
        return _probability(p) * self.rho ** 2 < 1.0

    def __float__(self) -> float:
        return self.p_c


def critical_loss_rate(A, C=None) -> CriticalLossRate:
    """Critical loss rate ``p_c = 1/ρ(A)²`` of Theorem 4.3.

    Uniform boundedness of ``σ̄(E[M(k)])`` implies ``p ρ(A)² < 1``, i.e.
    ``p < p_c`` (necessary, for (A, B) stabilizable); if C is nonsingular the
    condition is also sufficient.

    Parameters
    ----------
    A : (n, n) array_like
        State matrix of Eq 4.10.
    C : (n_y, n) array_like, optional
        Output matrix; used only to decide whether the bound is sufficient.

    Returns
    -------
    CriticalLossRate
        ``p_c = 1/ρ(A)²`` if ``ρ(A) > 1``, else ``1.0`` (no constraint).
    """
    A = _matrix("A", A, "state matrix")
    _square("A", A, A.shape[0], "state matrix", f"its {A.shape[0]} rows")
    sufficient = False
    if C is not None:
        C = _matrix("C", C, "output matrix")
        if C.shape[1] != A.shape[0]:
            raise AnalysisError(f"C (output matrix) has {C.shape[1]} columns; A has {A.shape[0]} states")
        sufficient = C.shape[0] == C.shape[1] and np.linalg.matrix_rank(C) == C.shape[0]
    rho = _spectral_radius(A)
    return CriticalLossRate(1.0 / rho ** 2 if rho > 1.0 else 1.0, rho, bool(sufficient))
