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

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from meshflight.components.errors import AnalysisError

from ._estimation_moments import (BoundednessThreshold, ExpectedCovariance, boundedness_threshold,
                                  counterexample_443, expected_prediction_covariance, growth_factor)
from ._estimation_system import (CriticalLossRate, LossySystem, _matrix, _riccati, _spectral_radius,
                                 _square, _theta, critical_loss_rate)

__all__ = [
    "LossySystem", "LossyKalmanFilter", "FilterResult", "ExpectedCovariance",
    "expected_prediction_covariance", "CriticalLossRate", "critical_loss_rate",
    "growth_factor", "BoundednessThreshold", "boundedness_threshold",
    "counterexample_443", "FeasibleRegion", "feasible_region", "plot_feasible_region",
]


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
                raise AnalysisError("measurement y is not finite at a sample whose packet was received")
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
            raise AnalysisError(f"y must have shape (N, {s.C.shape[0]}); got {y.shape}")
        th = _theta(theta, y.shape[0])
        N, n, ny = y.shape[0], s.n, s.C.shape[0]
        xp = np.zeros((N + 1, n))
        if x0 is not None:
            x0 = _matrix("x0", x0, "initial state mean x_0").reshape(-1)
            if x0.size != n:
                raise AnalysisError(f"x0 (initial state mean x_0) has {x0.size} entries; A has {n} states")
            xp[0] = x0
        out = FilterResult(np.zeros((N, n)), xp, np.zeros((N + 1, n, n)), np.zeros((N, n, n)),
                           np.zeros((N, n, ny)))
        out.M[0] = s.initial_covariance(M0)
        for k in range(N):
            xf, Z, xn, Mn, F = self.step(xp[k], out.M[k], y[k], int(th[k]))
            out.x_filtered[k], out.Z[k], xp[k + 1], out.M[k + 1], out.F[k] = xf, Z, xn, Mn, F
        return out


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
        raise AnalysisError(f"bits and n must be positive; got bits={bits}, n={n}")
    R = np.logspace(1, 4, 200) if rates is None else np.atleast_1d(np.asarray(rates, dtype=float))
    if R.ndim != 1 or not np.all(np.isfinite(R)) or np.any(R <= 0):
        raise AnalysisError("rates R must be a 1-D array of finite positive bit rates [bit/s]")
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
