"""Estimation over a lossy link (thesis Chapter 4).

The plant of Eq 4.10, ``x(k+1) = A x(k) + B w(k)``, ``y(k) = C x(k) + v(k)``,
is observed through a Bernoulli packet-loss channel ``y_c(k) = θ(k) y(k)``
(Eq 4.11) with ``Pr[θ(k) = 0] = p``: ``p`` is the probability that a packet
is lost, ``θ(k) = 1`` means it was received.  ``W = E[w wᵀ]`` is the plant
(process) noise variance and ``V = E[v vᵀ]`` the sensor (measurement) noise
variance, exactly as in §4.4.1.  The estimator knows θ(k).

What lives here:

- :class:`LossyKalmanFilter` — the time-varying Kalman filter of Theorem 4.2
  (Eq 4.18) and its Riccati recursion for the prediction error covariance
  ``M(k)`` along a realised loss sequence (Eq 4.22).
- :func:`expected_prediction_covariance` — ``E[M(k)]`` over the loss process,
  by exact recursion over the distribution of ``M(k)`` or by Monte Carlo.
- :func:`critical_loss_rate` — the bound ``p ρ(A)² < 1`` of Theorem 4.3.
- :func:`growth_factor`, :func:`boundedness_threshold` — the loss rate at
  which ``E[M(k)]`` actually diverges, found numerically; it differs from
  ``1/ρ(A)²`` for the counterexample of §4.4.3 (:func:`counterexample_443`).
- :func:`feasible_region`, :func:`plot_feasible_region` — the (p, R) region of
  §4.5 / Fig 4.4, ``p ρ(e^{A_c b n / R})² < 1``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from meshflight.errors import AnalysisError, MeshflightError

__all__ = [
    "LossySystem", "LossyKalmanFilter", "FilterResult", "ExpectedCovariance",
    "expected_prediction_covariance", "CriticalLossRate", "critical_loss_rate",
    "growth_factor", "BoundednessThreshold", "boundedness_threshold",
    "counterexample_443", "FeasibleRegion", "feasible_region", "plot_feasible_region",
]


# --------------------------------------------------------------------------- checks

def _matrix(name: str, value, what: str) -> np.ndarray:
    """A finite real 2-D float array; scalars become 1×1 (V = W = 1 in §4.4.3)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MeshflightError(f"{name} ({what}) is not a real matrix: {exc}") from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim == 1 and name in ("V", "W"):
        raise MeshflightError(f"{name} ({what}) must be a square matrix; got shape {arr.shape}")
    if arr.ndim == 1:
        arr = arr.reshape(1, -1) if name == "C" else arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise MeshflightError(f"{name} ({what}) must be 2-D; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MeshflightError(f"{name} ({what}) has non-finite entries")
    return arr


def _probability(p) -> float:
    try:
        p = float(p)
    except (TypeError, ValueError):
        raise MeshflightError(f"loss probability p must be a number in [0, 1]; got {p!r}") from None
    if not (0.0 <= p <= 1.0):  # also rejects NaN
        raise MeshflightError(f"loss probability p must lie in [0, 1]; got {p}")
    return p


def _square(name: str, X: np.ndarray, size: int, what: str, against: str) -> None:
    if X.shape != (size, size):
        raise MeshflightError(f"{name} ({what}) must be {size}×{size} to match {against}; "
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
        """Validate shapes, finiteness and definiteness; raise MeshflightError naming the matrix."""
        A = _matrix("A", A, "state matrix")
        B = _matrix("B", B, "plant noise input matrix")
        C = _matrix("C", C, "output matrix")
        V = _matrix("V", V, "sensor noise variance")
        W = _matrix("W", W, "plant noise variance")
        n = A.shape[0]
        _square("A", A, n, "state matrix", f"its {n} rows")
        if B.shape[0] != n:
            raise MeshflightError(f"B (plant noise input matrix) has {B.shape[0]} rows; A has {n}")
        if C.shape[1] != n:
            raise MeshflightError(f"C (output matrix) has {C.shape[1]} columns; A has {n} states")
        _square("V", V, C.shape[0], "sensor noise variance", f"C with {C.shape[0]} rows")
        _square("W", W, B.shape[1], "plant noise variance", f"B with {B.shape[1]} columns")
        for name, X, strict in (("V", V, True), ("W", W, False)):
            if not np.allclose(X, X.T, atol=1e-12 * max(1.0, np.abs(X).max())):
                raise MeshflightError(f"{name} must be symmetric")
            lam = np.linalg.eigvalsh(X).min()
            if (strict and lam <= 0) or lam < -1e-12 * max(1.0, np.abs(X).max()):
                need = "positive definite (V > 0, §4.4.1)" if strict else "positive semidefinite"
                raise MeshflightError(f"{name} must be {need}; smallest eigenvalue {lam:.3g}")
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
            raise MeshflightError("M0 (initial prediction covariance X_0) must be positive semidefinite")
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
        raise MeshflightError(f"theta (packet received flags) must be 1-D; got shape {th.shape}")
    if not np.all(np.isin(th, (0, 1))):
        raise MeshflightError("theta (packet received flags) must contain only 0 (lost) and 1 (received)")
    if length is not None and th.shape[0] != length:
        raise MeshflightError(f"theta has {th.shape[0]} entries; y has {length} samples")
    return th.astype(bool)


# --------------------------------------------------------------------------- Theorem 4.2

@dataclass(frozen=True)
class FilterResult:
    """Output of :meth:`LossyKalmanFilter.filter` for ``k = 0 … N−1``.

    Attributes
    ----------
    x_filtered : (N, n) ndarray
        ``x̂(k|k)`` of Eq 4.18.
    x_predicted : (N+1, n) ndarray
        ``x̂(k|k−1)``; row 0 is ``x_0``, row N the one-step prediction past the data.
    M : (N+1, n, n) ndarray
        Prediction error covariance ``M(k)`` (Eq 4.17), ``M(0) = X_0``.
    Z : (N, n, n) ndarray
        Filtered error covariance ``Z(k)`` (Eq 4.16).
    F : (N, n, n_y) ndarray
        Observer gain ``F(k)``; zero where the packet was lost.
    """

    x_filtered: np.ndarray
    x_predicted: np.ndarray
    M: np.ndarray
    Z: np.ndarray
    F: np.ndarray


class LossyKalmanFilter:
    """Kalman filter with Bernoulli-lost measurements (Theorem 4.2, Eq 4.18).

    With ``C_θ = θ C`` and ``D_θ = θ I`` (Eq 4.12) the recursion is::

        F(k)   = M(k) C_θᵀ [C_θ M(k) C_θᵀ + D_θ V D_θᵀ]⁻¹
        Z(k)   = M(k) − F(k) C_θ M(k)
        M(k+1) = A Z(k) Aᵀ + B W Bᵀ

    so a lost packet (θ = 0) gives ``F = 0``, ``Z = M`` and the open-loop step
    ``M(k+1) = A M Aᵀ + B W Bᵀ`` (Eq 4.21/4.22).  The filter holds only the
    model; data and covariances are passed in and returned.

    Parameters
    ----------
    A, B, C, V, W : array_like
        Plant of Eq 4.10: ``V`` is the sensor (measurement) noise variance,
        ``W`` the plant (process) noise variance; see :class:`LossySystem`.
    """

    def __init__(self, A, B, C, V, W):
        self.system = LossySystem.from_matrices(A, B, C, V, W)

    def step(self, x_pred, M, y, theta: int):
        """Process one sample ``y_c(k) = θ(k) y(k)``.

        Parameters
        ----------
        x_pred : (n,) array_like
            ``x̂(k|k−1)``.
        M : (n, n) array_like
            ``M(k)``.
        y : (n_y,) array_like
            Measurement ``y(k)``; ignored (may be NaN) when ``theta = 0``.
        theta : {0, 1}
            1 if the packet arrived.

        Returns
        -------
        x_filt, Z, x_pred_next, M_next, F
            ``x̂(k|k)``, ``Z(k)``, ``x̂(k+1|k)``, ``M(k+1)``, ``F(k)``.
        """
        s = self.system
        received = bool(_theta([theta])[0])
        x_pred = np.asarray(x_pred, dtype=float).reshape(s.n)
        M = np.asarray(M, dtype=float).reshape(s.n, s.n)
        F, Z, M_next = _riccati(s, M, received)
        x_filt = x_pred
        if received:
            y = np.asarray(y, dtype=float).reshape(s.C.shape[0])
            if not np.all(np.isfinite(y)):
                raise MeshflightError("measurement y is not finite at a sample whose packet was received")
            x_filt = x_pred + F @ (y - s.C @ x_pred)
        return x_filt, Z, s.A @ x_filt, M_next, F

    def prediction_covariance(self, theta, M0=None) -> np.ndarray:
        """``M(0) … M(N)`` along a realised loss sequence (Eq 4.22).

        Parameters
        ----------
        theta : (N,) array_like of {0, 1}
            Received flags θ(0) … θ(N−1).
        M0 : (n, n) array_like, optional
            ``M(0) = X_0``; default 0.

        Returns
        -------
        (N+1, n, n) ndarray
        """
        th = _theta(theta)
        M = np.empty((th.size + 1, self.system.n, self.system.n))
        M[0] = self.system.initial_covariance(M0)
        for k, r in enumerate(th):
            M[k + 1] = _riccati(self.system, M[k], r)[2]
        return M

    def filter(self, y, theta, x0=None, M0=None) -> FilterResult:
        """Run Eq 4.18 over a record.

        Parameters
        ----------
        y : (N, n_y) array_like
            Measurements ``y(k)``; rows with ``theta = 0`` are ignored.
        theta : (N,) array_like of {0, 1}
            Received flags.
        x0 : (n,) array_like, optional
            ``x̂(0|−1) = x_0``; default 0.
        M0 : (n, n) array_like, optional
            ``M(0) = X_0``; default 0.

        Returns
        -------
        FilterResult
        """
        s = self.system
        y = np.asarray(y, dtype=float)
        if y.ndim == 1 and s.C.shape[0] == 1:
            y = y[:, None]
        if y.ndim != 2 or y.shape[1] != s.C.shape[0]:
            raise MeshflightError(f"y must have shape (N, {s.C.shape[0]}); got {y.shape}")
        th = _theta(theta, y.shape[0])
        N, n, ny = y.shape[0], s.n, s.C.shape[0]
        xp = np.zeros((N + 1, n))
        if x0 is not None:
            x0 = _matrix("x0", x0, "initial state mean x_0").reshape(-1)
            if x0.size != n:
                raise MeshflightError(f"x0 (initial state mean x_0) has {x0.size} entries; A has {n} states")
            xp[0] = x0
        out = FilterResult(np.zeros((N, n)), xp, np.zeros((N + 1, n, n)), np.zeros((N, n, n)),
                           np.zeros((N, n, ny)))
        out.M[0] = s.initial_covariance(M0)
        for k in range(N):
            xf, Z, xn, Mn, F = self.step(xp[k], out.M[k], y[k], int(th[k]))
            out.x_filtered[k], out.Z[k], xp[k + 1], out.M[k + 1], out.F[k] = xf, Z, xn, Mn, F
        return out


# --------------------------------------------------------------------------- E[M(k)]

@dataclass(frozen=True)
class ExpectedCovariance:
    """``E[M(k)]`` over the loss process, ``k = 0 … horizon``.

    Attributes
    ----------
    mean : (K+1, n, n) ndarray
        ``E[M(k)]``.
    stderr : (K+1, n, n) ndarray
        Standard error of each entry of ``mean`` (zeros for ``method='exact'``).
    method : str
        ``'exact'`` or ``'monte_carlo'`` — what was actually used.
    p : float
        Loss probability.
    support : (K+1,) ndarray of int
        Exact: number of distinct covariances carried at step k.
        Monte Carlo: number of sample paths.
    """

    mean: np.ndarray
    stderr: np.ndarray
    method: str
    p: float
    support: np.ndarray

    @property
    def k(self) -> np.ndarray:
        """Time steps ``0 … horizon``."""
        return np.arange(self.mean.shape[0])

    @property
    def sigma_max(self) -> np.ndarray:
        """``σ̄(E[M(k)])``, the quantity whose boundedness Theorem 4.3 is about."""
        return np.linalg.norm(self.mean, ord=2, axis=(1, 2))

    @property
    def trace(self) -> np.ndarray:
        """``tr E[M(k)]``."""
        return np.einsum("kii->k", self.mean)


def _check_rtol(rtol) -> None:
    if not (1e-15 <= float(rtol) < 1.0):
        raise MeshflightError(f"merge_rtol must lie in [1e-15, 1); got {rtol}")


def _merge(Ms: np.ndarray, w: np.ndarray, rtol: float):
    """Merge covariances equal to ``rtol`` (relative to each matrix's largest entry).

    Merged points are replaced by their weighted mean, so ``E[M]`` at this step
    is unchanged; only later steps see the (second-order) effect.
    """
    N, n, _ = Ms.shape
    iu = np.triu_indices(n)
    flat = Ms[:, iu[0], iu[1]]
    scale = np.abs(flat).max(axis=1)
    e = np.floor(np.log2(np.maximum(scale, 1e-300)))
    q = np.rint(flat / (rtol * np.exp2(e))[:, None]).astype(np.int64)
    keys = np.concatenate([e[:, None].astype(np.int64), q], axis=1)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    G = int(inv.max()) + 1
    wg = np.bincount(inv, weights=w, minlength=G)
    Mg = np.zeros((G, n * n))
    np.add.at(Mg, inv, Ms.reshape(N, -1) * w[:, None])
    Mg /= np.where(wg > 0, wg, 1.0)[:, None]
    return Mg.reshape(G, n, n), wg


def _exact_moments(plant: LossySystem, p: float, horizon: int, M0, rtol: float, cap: int):
    """Recursion over the distribution of M(k): each support point branches into
    lost (weight p) and received (weight 1−p); equal covariances are merged.
    Returns None if more than ``cap`` distinct covariances would be needed."""
    Ms, w = M0[None].copy(), np.ones(1)
    mean = [M0.copy()]
    support = [1]
    for _ in range(horizon):
        lost = _riccati(plant, Ms, False)[2] if p > 0 else Ms[:0]
        recv = _riccati(plant, Ms, True)[2] if p < 1 else Ms[:0]
        Ms = np.concatenate([lost, recv])
        w = np.concatenate([w * p if p > 0 else w[:0], w * (1 - p) if p < 1 else w[:0]])
        Ms, w = _merge(Ms, w, rtol)
        if w.size > cap:
            return None
        mean.append(np.einsum("i,ijk->jk", w, Ms))
        support.append(w.size)
    return np.array(mean), np.array(support)


def expected_prediction_covariance(A, B, C, V, W, p, horizon: int, M0=None, method: str = "auto",
                                   samples: int = 4000, seed=0, merge_rtol: float = 1e-12,
                                   max_support: int | None = None) -> ExpectedCovariance:
    """``E[M(k)]``, ``k = 0 … horizon``, over the Bernoulli loss process (Eq 4.22).

    ``E[M(k)]`` is the expectation over θ(0) … θ(k−1) that Theorem 4.3 bounds,
    and ``tr E[Z(k)]`` is the estimation cost of Eq 4.19.

    Parameters
    ----------
    A, B, C, V, W : array_like
        Plant of Eq 4.10; ``V`` sensor noise variance, ``W`` plant noise variance.
    p : float
        Probability that a packet is lost, in [0, 1].
    horizon : int
        Last time step K.
    M0 : (n, n) array_like, optional
        ``M(0) = X_0``; default 0, which makes ``E[M(k)]`` nondecreasing in k.
    method : {'auto', 'exact', 'monte_carlo'}
        ``'exact'`` enumerates all ``2^k`` loss paths as a recursion over the
        distribution of ``M(k)``, merging paths whose covariances agree to
        ``merge_rtol``; it fails if more than ``max_support`` distinct
        covariances are needed.  ``'monte_carlo'`` averages ``samples`` paths.
        ``'auto'`` tries exact and falls back to Monte Carlo.
    samples : int
        Monte Carlo sample paths.
    seed : int, numpy.random.Generator or None
        Seed of the ``numpy.random.Generator`` drawing θ.
    merge_rtol : float
        Relative tolerance under which two covariances count as equal.
    max_support : int, optional
        Largest number of distinct covariances the exact recursion may carry;
        default ``2²² / n²`` (about 32 MB per array of covariances).

    Returns
    -------
    ExpectedCovariance

    Raises
    ------
    MeshflightError
        Bad matrices, p outside [0, 1], unknown method.

    Notes
    -----
    Near the divergence threshold ``M(k)`` is heavy-tailed: a run of j losses
    has probability ``p^j`` and inflates M by up to ``ρ(A)^{2j}``, so
    ``E[M(k)²]`` diverges at a loss rate well below the one for ``E[M(k)]``
    (1/256 instead of 1/16 for §4.4.3).  There the Monte Carlo mean
    underestimates ``E[M(k)]`` and its standard error is not a reliable error
    bar; use the exact recursion, which is why ``'auto'`` tries it first.
    AnalysisError
        ``method='exact'`` and the distribution needs more than ``max_support`` points.
    """
    plant = LossySystem.from_matrices(A, B, C, V, W)
    p = _probability(p)
    horizon = int(horizon)
    if horizon < 0:
        raise MeshflightError(f"horizon must be ≥ 0; got {horizon}")
    if method not in ("auto", "exact", "monte_carlo"):
        raise MeshflightError(f"method must be 'auto', 'exact' or 'monte_carlo'; got {method!r}")
    M0 = plant.initial_covariance(M0)
    _check_rtol(merge_rtol)
    if max_support is None:
        max_support = max(1024, (1 << 22) // plant.n ** 2)
    if method in ("auto", "exact"):
        res = _exact_moments(plant, p, horizon, M0, merge_rtol, max_support)
        if res is not None:
            return ExpectedCovariance(res[0], np.zeros_like(res[0]), "exact", p, res[1])
        if method == "exact":
            raise AnalysisError(f"exact E[M(k)] needs more than {max_support} distinct covariances "
                                f"by k = {horizon}; shorten the horizon, raise max_support or use "
                                "method='monte_carlo'")
    samples = int(samples)
    if samples < 2:
        raise MeshflightError(f"samples must be ≥ 2; got {samples}")
    rng = np.random.default_rng(seed)
    Ms = np.broadcast_to(M0, (samples, plant.n, plant.n)).copy()
    mean = np.empty((horizon + 1, plant.n, plant.n))
    se = np.empty_like(mean)
    mean[0], se[0] = M0, 0.0
    for k in range(horizon):
        received = rng.random(samples) >= p  # Pr[θ = 0] = p
        Ms = _riccati(plant, Ms, received)[2]
        mean[k + 1] = Ms.mean(axis=0)
        se[k + 1] = Ms.std(axis=0, ddof=1) / math.sqrt(samples)
    return ExpectedCovariance(mean, se, "monte_carlo", p, np.full(horizon + 1, samples))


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
            raise MeshflightError(f"C (output matrix) has {C.shape[1]} columns; A has {A.shape[0]} states")
        sufficient = C.shape[0] == C.shape[1] and np.linalg.matrix_rank(C) == C.shape[0]
    rho = _spectral_radius(A)
    return CriticalLossRate(1.0 / rho ** 2 if rho > 1.0 else 1.0, rho, bool(sufficient))


# --------------------------------------------------------------------------- divergence

def growth_factor(A, B, C, V, W, p, horizon: int = 32, merge_rtol: float = 1e-4,
                  max_support: int = 1 << 17) -> float:
    """Per-step growth factor λ of ``E[M(k)]``, estimated from its increments.

    From ``M(0) = 0``, ``T(k) = tr E[M(k)]`` is nondecreasing.  When ``E[M]``
    converges its increments die out geometrically; at the divergence
    threshold they tend to a constant (linear growth); above it they grow like
    λ^k.  The estimate is ``λ = [(T(K) − T(3K/4)) / (T(3K/4) − T(K/2))]^{1/L}``
    with window length L (even, so the period-2 pattern of §4.4.3 cancels).
    λ > 1 means ``E[M(k)]`` diverges.  For the counterexample above 1/16,
    λ → √(16 p), since ``E[m₂₂(2N)]`` grows like ``(16p)^N`` (§4.4.3).

    Parameters
    ----------
    A, B, C, V, W : array_like
        Plant of Eq 4.10 (``V`` sensor noise, ``W`` plant noise variance).
    p : float
        Loss probability.
    horizon : int
        K; reduced automatically so ``ρ(A)^{2K}`` stays far from overflow.
    merge_rtol : float
        Merging tolerance of the distribution recursion (see
        :func:`expected_prediction_covariance`); mean-merging makes its effect
        second order.
    max_support : int
        Cap on distinct covariances.

    Returns
    -------
    float
        λ; ``0.0`` when ``E[M]`` has converged to round-off.
    """
    plant = LossySystem.from_matrices(A, B, C, V, W)
    _check_rtol(merge_rtol)
    return _growth(plant, _probability(p), int(horizon), merge_rtol, max_support)


def _growth(plant: LossySystem, p: float, horizon: int, rtol: float, cap: int) -> float:
    rho = _spectral_radius(plant.A)
    if rho > 1:
        horizon = min(horizon, int(250.0 / (2.0 * math.log10(rho))))
    L = max(2, (horizon // 4) // 2 * 2)
    K = 4 * L
    res = _exact_moments(plant, p, K, np.zeros((plant.n, plant.n)), rtol, cap)
    if res is None:
        raise AnalysisError(f"growth of E[M(k)] at p = {p:g} needs more than {cap} distinct "
                            f"covariances by k = {K}; lower the horizon or raise merge_rtol")
    T = np.einsum("kii->k", res[0])
    late, early = T[K] - T[K - L], T[K - L] - T[K - 2 * L]
    if not np.isfinite(late):
        return math.inf
    if late <= 1e-13 * max(T[K], 1e-300):
        return 0.0
    return (late / early) ** (1.0 / L) if early > 0 else math.inf


@dataclass(frozen=True)
class BoundednessThreshold:
    """Loss rate above which ``E[M(k)]`` diverges, found by bisection.

    Attributes
    ----------
    p : float
        Midpoint of the final bracket.
    lower, upper : float
        ``E[M]`` judged bounded at ``lower`` and divergent at ``upper``.
    necessary_bound : float
        ``min(1, 1/ρ(A)²)`` of Theorem 4.3, the initial upper end.
    horizon : int
        Horizon used for each growth estimate.
    """

    p: float
    lower: float
    upper: float
    necessary_bound: float
    horizon: int

    def __float__(self) -> float:
        return self.p


def boundedness_threshold(A, B, C, V, W, horizon: int = 32, tol: float = 1e-4,
                          merge_rtol: float = 1e-4, max_support: int = 1 << 17) -> BoundednessThreshold:
    """Numerical loss rate at which ``E[M(k)]`` stops being bounded.

    Bisection on the sign of ``log λ(p)`` (:func:`growth_factor`) over
    ``[0, min(1, 1/ρ(A)²)]``; the upper end comes from Theorem 4.3, which
    makes ``p ρ(A)² < 1`` necessary.  With C invertible the answer is
    ``1/ρ(A)²``; for the system of §4.4.3 it is 1/16, not 1/ρ(A)² = 0.25.

    Parameters
    ----------
    A, B, C, V, W : array_like
        Plant of Eq 4.10 (``V`` sensor noise, ``W`` plant noise variance).
    horizon : int
        Horizon of each growth estimate (see :func:`growth_factor`).
    tol : float
        Width of the final bracket.
    merge_rtol, max_support : float, int
        Passed to :func:`growth_factor`.

    Returns
    -------
    BoundednessThreshold
        ``p = 1.0`` (and ``lower = upper = 1``) when ``ρ(A) ≤ 1``;
        ``p = 0`` when ``E[M]`` diverges even without losses ((A, C) not detectable).
    """
    plant = LossySystem.from_matrices(A, B, C, V, W)
    _check_rtol(merge_rtol)
    if not (0.0 < float(tol) < 1.0):
        raise MeshflightError(f"tol must lie in (0, 1); got {tol}")
    bound = float(critical_loss_rate(plant.A))
    if bound >= 1.0:
        return BoundednessThreshold(1.0, 1.0, 1.0, 1.0, int(horizon))
    lo, hi = 0.0, bound
    if _growth(plant, 0.0, horizon, merge_rtol, max_support) > 1.0:
        return BoundednessThreshold(0.0, 0.0, 0.0, bound, int(horizon))
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if _growth(plant, mid, horizon, merge_rtol, max_support) > 1.0:
            hi = mid
        else:
            lo = mid
    return BoundednessThreshold(0.5 * (lo + hi), lo, hi, bound, int(horizon))


def counterexample_443() -> LossySystem:
    """The system of §4.4.3: observable, yet ``p < 1/ρ(A)² = 0.25`` is not sufficient.

    ``A = [[0, 2], [2, 0]]``, ``B = [1; 0]``, ``C = [1 0]``, ``V = W = 1``.
    ``A² = 4I``, so along the received pattern (1, 0, 1, 0, …) the output only
    ever sees the direction ``C`` (Eq 4.27).  Each coordinate chain
    (x₁ at even k → x₂ at odd k → x₁ …) is a scalar system with gain 16 per
    two steps, measured with probability 1−p; ``E[m₂₂(2N)] ≥ (16p)^N m₂₂(0)``
    and ``E[M(k)]`` is bounded iff ``p < 1/16 = 0.0625``.

    Returns
    -------
    LossySystem
    """
    return LossySystem.from_matrices([[0.0, 2.0], [2.0, 0.0]], [[1.0], [0.0]], [[1.0, 0.0]], 1.0, 1.0)


# --------------------------------------------------------------------------- §4.5

#: Continuous-time state matrix of the §4.5 example (eigenvalues 1.04, −0.19 ± 1.42i).
A_C_SECTION_45 = np.array([[1.06, -0.83, 0.71],
                           [0.06, 0.29, 1.62],
                           [-0.10, -1.34, -0.69]])


@dataclass(frozen=True)
class FeasibleRegion:
    """The (p, R) region of §4.5 / Fig 4.4: ``p ρ(e^{A_c T})² < 1`` with ``T = b n / R``.

    Attributes
    ----------
    rates : (m,) ndarray
        Useful bit rate R [bit/s].
    sample_period : (m,) ndarray
        ``T = b n / R`` [s].
    p_max : (m,) ndarray
        ``min(1, 1/ρ(e^{A_c T})²)``: a stabilizing controller exists iff
        ``p < p_max`` (Theorem 4.3 with full-state measurement).
    bits, n : int
        Bits per state measurement b and state dimension n.
    """

    rates: np.ndarray
    sample_period: np.ndarray
    p_max: np.ndarray
    bits: int
    n: int
    A_c: np.ndarray = field(repr=False)


def feasible_region(A_c=A_C_SECTION_45, bits: int = 16, n: int | None = None, rates=None) -> FeasibleRegion:
    """Largest admissible loss probability per bit rate (§4.5, Fig 4.4).

    Vehicle 1 sends its full state (C = I, so Theorem 4.3 is necessary and
    sufficient) every T seconds, each of the n states quantized to b bits:
    ``R = b n / T`` bit/s.  The discrete plant is ``e^{A_c T}``, and a
    stabilizing controller exists iff ``p ρ(e^{A_c b n / R})² < 1``; with
    α = max Re λ(A_c) > 0 this is ``p < e^{−2 α b n / R}``.

    Parameters
    ----------
    A_c : (n, n) array_like
        Continuous-time state matrix [1/s]; default the §4.5 example.
    bits : int
        Bits per state measurement b (16 in §4.5).
    n : int, optional
        Numbers sent per packet; default the size of ``A_c`` (3 in §4.5).
    rates : array_like, optional
        Bit rates R [bit/s], positive; default 200 log-spaced from 10 to 10⁴.

    Returns
    -------
    FeasibleRegion
    """
    A_c = _matrix("A_c", A_c, "continuous-time state matrix")
    _square("A_c", A_c, A_c.shape[0], "continuous-time state matrix", f"its {A_c.shape[0]} rows")
    n = A_c.shape[0] if n is None else int(n)
    if int(bits) <= 0 or n <= 0:
        raise MeshflightError(f"bits and n must be positive; got bits={bits}, n={n}")
    R = np.logspace(1, 4, 200) if rates is None else np.atleast_1d(np.asarray(rates, dtype=float))
    if R.ndim != 1 or not np.all(np.isfinite(R)) or np.any(R <= 0):
        raise MeshflightError("rates R must be a 1-D array of finite positive bit rates [bit/s]")
    T = int(bits) * n / R
    rho = np.array([_spectral_radius(scipy.linalg.expm(A_c * t)) for t in T])
    return FeasibleRegion(R, T, np.minimum(1.0, rho ** -2.0), int(bits), n, A_c)


def plot_feasible_region(region: FeasibleRegion | None = None, path="feasible_region.png", **kwargs):
    """Save Fig 4.4 (the feasible (p, R) region) as a PNG; returns the path.

    Parameters
    ----------
    region : FeasibleRegion, optional
        Default ``feasible_region()`` of the §4.5 example.
    path : str or os.PathLike
        Output file.
    **kwargs
        Passed to :func:`feasible_region` when ``region`` is None.
    """
    from meshflight.solvers._estimation_plots import save_feasible_region

    return save_feasible_region(region if region is not None else feasible_region(**kwargs), path)
