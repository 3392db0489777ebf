"""E[M(k)] over the loss process and the loss rate at which it diverges (thesis §4.4.2, §4.4.3).

Re-exported by :mod:`meshflight.solvers.estimation`, where the conventions
(p = probability of a lost packet, W process and V sensor noise variance) are
described.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from meshflight.components.errors import AnalysisError

from ._estimation_system import LossySystem, _probability, _riccati, _spectral_radius, critical_loss_rate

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
        raise AnalysisError(f"merge_rtol must lie in [1e-15, 1); got {rtol}")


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
    AnalysisError
        Bad matrices, p outside [0, 1], unknown method; ``method='exact'`` and
        the distribution needs more than ``max_support`` points.

    Notes
    -----
    Near the divergence threshold ``M(k)`` is heavy-tailed: a run of j losses
    has probability ``p^j`` and inflates M by up to ``ρ(A)^{2j}``, so
    ``E[M(k)²]`` diverges at a loss rate well below the one for ``E[M(k)]``
    (1/256 instead of 1/16 for §4.4.3).  There the Monte Carlo mean
    underestimates ``E[M(k)]`` and its standard error is not a reliable error
    bar; use the exact recursion, which is why ``'auto'`` tries it first.
    """
    plant = LossySystem.from_matrices(A, B, C, V, W)
    p = _probability(p)
    horizon = int(horizon)
    if horizon < 0:
        raise AnalysisError(f"horizon must be ≥ 0; got {horizon}")
    if method not in ("auto", "exact", "monte_carlo"):
        raise AnalysisError(f"method must be 'auto', 'exact' or 'monte_carlo'; got {method!r}")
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
    return _monte_carlo_moments(plant, p, horizon, M0, int(samples), seed)


def _monte_carlo_moments(plant, p, horizon, M0, samples, seed) -> ExpectedCovariance:
    """E[M(k)] as the mean of ``samples`` Riccati paths under random losses, with its standard error."""
    if samples < 2:
        raise AnalysisError(f"samples must be ≥ 2; got {samples}")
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
        raise AnalysisError(f"tol must lie in (0, 1); got {tol}")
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
