"""Tests of meshflight.solvers.estimation (thesis Chapter 4)."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.linalg

from meshflight.errors import AnalysisError, MeshflightError
from meshflight.solvers import estimation as est


def random_system(seed, n=3, ny=1, nw=2, rho=None):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    if rho is not None:
        A *= rho / np.max(np.abs(np.linalg.eigvals(A)))
    B = rng.normal(size=(n, nw))
    C = rng.normal(size=(ny, n))
    L = rng.normal(size=(ny, ny))
    V = L @ L.T + 0.5 * np.eye(ny)
    W = np.diag(rng.uniform(0.5, 2.0, nw))
    return A, B, C, V, W


def hand_kalman_step(A, B, C, V, W, M, theta):
    """Theorem 4.2 written out in its own words (standard, not Joseph, form)."""
    if theta:
        Z = M - M @ C.T @ np.linalg.inv(C @ M @ C.T + V) @ C @ M
    else:
        Z = M
    return A @ Z @ A.T + B @ W @ B.T


# ------------------------------------------------------------------ Theorem 4.2

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_riccati_matches_hand_written_update(seed):
    A, B, C, V, W = random_system(seed, rho=1.2)
    theta = np.random.default_rng(100 + seed).integers(0, 2, size=25)
    M0 = np.eye(3)
    got = est.LossyKalmanFilter(A, B, C, V, W).prediction_covariance(theta, M0)
    M = M0
    for k, th in enumerate(theta):
        M = hand_kalman_step(A, B, C, V, W, M, th)
        # independent computation: the update of Theorem 4.2 transcribed above
        np.testing.assert_allclose(got[k + 1], M, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("seed", [3, 4])
def test_no_loss_converges_to_dare(seed):
    A, B, C, V, W = random_system(seed, ny=2, rho=1.3)
    M = est.LossyKalmanFilter(A, B, C, V, W).prediction_covariance(np.ones(300, int))
    # independent: the filter DARE M = AMAᵀ − AMCᵀ(CMCᵀ+V)⁻¹CMAᵀ + BWBᵀ (Eq 4.20 at steady state)
    X = scipy.linalg.solve_discrete_are(A.T, C.T, B @ W @ B.T, V)
    np.testing.assert_allclose(M[-1], X, rtol=1e-8)


def test_all_lost_is_open_loop_lyapunov():
    A, B, C, V, W = random_system(5, rho=1.1)
    M0 = np.diag([1.0, 2.0, 3.0])
    M = est.LossyKalmanFilter(A, B, C, V, W).prediction_covariance(np.zeros(20, int), M0)
    Q = B @ W @ B.T
    for k in (1, 7, 20):
        Ak = np.linalg.matrix_power(A, k)
        # closed form of Eq 4.21: M(k) = A^k M0 A^kᵀ + Σ_{j<k} A^j Q A^jᵀ
        ref = Ak @ M0 @ Ak.T + sum(np.linalg.matrix_power(A, j) @ Q @ np.linalg.matrix_power(A, j).T
                                   for j in range(k))
        np.testing.assert_allclose(M[k], ref, rtol=1e-9)
    # ρ(A) = 1.1 > 1: Eq 4.21 grows without bound, like ρ² per step
    assert np.trace(M[20]) / np.trace(M[10]) > 1.1 ** (2 * 10) / 10


def test_filter_error_covariance_matches_M():
    # the filter on simulated data: the empirical covariance of x(k) − x̂(k|k−1)
    # over noise realisations must match M(k) (Eq 4.17) for a fixed θ sequence.
    A, B, C, V, W = random_system(6, n=2, ny=1, nw=1, rho=1.1)
    kf = est.LossyKalmanFilter(A, B, C, V, W)
    theta = np.array([1, 0, 0, 1, 1, 0, 1, 0, 0, 0, 1, 1, 0, 0, 0])
    rng = np.random.default_rng(7)
    runs, N = 600, theta.size
    err = np.empty((runs, 2))
    for r in range(runs):
        x = rng.normal(size=2)  # x(0) ~ N(0, I) = N(x_0, X_0)
        ys = np.empty((N, 1))
        for k in range(N):
            ys[k] = C @ x + rng.normal(size=1) * np.sqrt(V[0, 0])
            x = A @ x + B @ (rng.normal(size=1) * np.sqrt(W[0, 0]))
        ys[theta == 0] = np.nan  # lost packets carry no data; the filter must not read them
        out = kf.filter(ys, theta, x0=np.zeros(2), M0=np.eye(2))
        err[r] = x - out.x_predicted[N]
    tr_emp = np.mean(np.sum(err ** 2, axis=1))
    tr_M = np.trace(out.M[N])
    # sample variance of a sum of squares of Gaussians: relative SE ≈ sqrt(2/runs) ≈ 6 %
    assert abs(tr_emp / tr_M - 1) < 4 * np.sqrt(2 / runs)


# ------------------------------------------------------------------ E[M(k)]

def brute_force_expectation(A, B, C, V, W, p, K, M0):
    """Σ over all 2^K loss paths of Pr(path) · M(K|path), with the hand update."""
    total = np.zeros_like(M0)
    for path in itertools.product((0, 1), repeat=K):
        M = M0
        for th in path:
            M = hand_kalman_step(A, B, C, V, W, M, th)
        total += p ** path.count(0) * (1 - p) ** path.count(1) * M
    return total


@pytest.mark.parametrize("p", [0.1, 0.5, 0.9])
def test_exact_matches_brute_force_enumeration(p):
    A, B, C, V, W = random_system(8, rho=1.15)
    M0 = np.eye(3)
    res = est.expected_prediction_covariance(A, B, C, V, W, p, 8, M0=M0, method="exact")
    assert res.method == "exact"
    # independent: explicit sum over the 2^8 paths of Eq 4.22
    np.testing.assert_allclose(res.mean[8], brute_force_expectation(A, B, C, V, W, p, 8, M0), rtol=1e-9)


@pytest.mark.parametrize("seed,p", [(9, 0.3), (10, 0.6)])
def test_exact_and_monte_carlo_agree(seed, p):
    # ρ(A)=1.05 keeps E[M(k)²] finite, so the Monte Carlo standard error is meaningful
    A, B, C, V, W = random_system(seed, rho=1.05)
    ex = est.expected_prediction_covariance(A, B, C, V, W, p, 12, method="exact")
    mc = est.expected_prediction_covariance(A, B, C, V, W, p, 12, method="monte_carlo",
                                            samples=20000, seed=seed)
    assert mc.method == "monte_carlo" and ex.method == "exact"
    z = np.abs(mc.mean[1:] - ex.mean[1:]) / (mc.stderr[1:] + 1e-12)
    # 4.5 standard errors over 12×9 entries: a false alarm has probability < 1e-3
    assert z.max() < 4.5


def test_monte_carlo_is_reproducible_with_seed():
    A, B, C, V, W = random_system(11)
    a = est.expected_prediction_covariance(A, B, C, V, W, 0.4, 5, method="monte_carlo", samples=50, seed=3)
    b = est.expected_prediction_covariance(A, B, C, V, W, 0.4, 5, method="monte_carlo", samples=50, seed=3)
    c = est.expected_prediction_covariance(A, B, C, V, W, 0.4, 5, method="monte_carlo", samples=50, seed=4)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert not np.array_equal(a.mean, c.mean)


def test_auto_falls_back_to_monte_carlo_and_exact_refuses():
    A, B, C, V, W = random_system(12)
    res = est.expected_prediction_covariance(A, B, C, V, W, 0.5, 10, method="auto", max_support=32,
                                             samples=100)
    assert res.method == "monte_carlo"
    with pytest.raises(AnalysisError, match="distinct covariances"):
        est.expected_prediction_covariance(A, B, C, V, W, 0.5, 10, method="exact", max_support=32)


# ------------------------------------------------------------------ Theorem 4.3

@pytest.mark.parametrize("A,C,p_c,sufficient", [
    (np.diag([2.0, 0.5]), np.eye(2), 0.25, True),                     # 1/2² by hand
    (1.5 * np.array([[0.0, -1.0], [1.0, 0.0]]), None, 1 / 2.25, False),  # eigenvalues ±1.5i
    (np.array([[1.2, 5.0], [0.0, 0.3]]), np.array([[1.0, 0.0]]), 1 / 1.44, False),  # triangular
    (np.diag([0.9, -0.5]), np.eye(2), 1.0, True),                     # stable: no constraint
])
def test_critical_loss_rate(A, C, p_c, sufficient):
    r = est.critical_loss_rate(A, C)
    assert float(r) == pytest.approx(p_c, rel=1e-12)
    assert r.sufficient is sufficient
    assert r.admits(0.99 * min(p_c, 1.0)) and (p_c == 1.0 or not r.admits(min(1.0, 1.01 * p_c)))


A_INV = np.array([[1.5, 0.3], [0.0, 0.7]])  # ρ = 1.5, 1/ρ² = 0.4444…


def test_theorem_43_bounded_below_with_C_invertible():
    B = C = V = W = np.eye(2)
    p = 0.97 / 1.5 ** 2
    res = est.expected_prediction_covariance(A_INV, B, C, V, W, p, 14, method="exact")
    # the proof's linear upper bound E[M(k+1)] ≤ p A E[M] Aᵀ + Q with
    # Q = BWBᵀ + (1−p) σ̄(A)² σ̄(C⁻¹V) σ̄(C⁻¹) I has the fixed point X below (Lyapunov)
    s = np.linalg.norm(A_INV, 2)
    Q = np.eye(2) + (1 - p) * s ** 2 * np.eye(2)
    X = scipy.linalg.solve_discrete_lyapunov(np.sqrt(p) * A_INV, Q)
    for Mk in res.mean:
        assert np.linalg.eigvalsh(X - Mk).min() > -1e-9
    assert est.growth_factor(A_INV, B, C, V, W, p, horizon=24) < 1.0


def test_theorem_43_unbounded_above():
    B = C = V = W = np.eye(2)
    p = 1.03 / 1.5 ** 2
    lam = est.growth_factor(A_INV, B, C, V, W, p, horizon=24)
    # Eq 4.25: E[vᵀMv] grows at least like (p ρ²)^k = 1.03^k
    assert lam > 1.0
    assert lam == pytest.approx(1.03, rel=5e-3)


def test_boundedness_threshold_C_invertible_is_one_over_rho_squared():
    r = est.boundedness_threshold(A_INV, np.eye(2), np.eye(2), np.eye(2), np.eye(2), horizon=24)
    assert r.p == pytest.approx(1 / 1.5 ** 2, rel=0.01)  # Theorem 4.3, C nonsingular


def test_boundedness_threshold_stable_plant():
    r = est.boundedness_threshold(np.diag([0.9, 0.2]), np.eye(2), [[1.0, 0.0]], 1.0, np.eye(2))
    assert r.p == 1.0  # ρ(A) < 1: §4.5, "satisfied for any p ∈ [0, 1]"


# ------------------------------------------------------------------ §4.4.3

def test_counterexample_threshold_is_one_sixteenth_not_quarter():
    s = est.counterexample_443()
    assert float(est.critical_loss_rate(s.A, s.C)) == pytest.approx(0.25)  # thesis: 1/ρ(A)² = 0.25
    r = est.boundedness_threshold(s.A, s.B, s.C, s.V, s.W, horizon=24)
    assert r.p == pytest.approx(1 / 16, rel=0.02)  # thesis §4.4.3: 1/16 = 0.0625
    assert r.necessary_bound == pytest.approx(0.25)


@pytest.mark.parametrize("p", [0.1, 0.2])
def test_counterexample_growth_rate(p):
    s = est.counterexample_443()
    # §4.4.3: E[m22(2N)] grows like (16p)^N, i.e. √(16p) per step
    assert est.growth_factor(s.A, s.B, s.C, s.V, s.W, p) == pytest.approx(np.sqrt(16 * p), rel=1e-3)


@pytest.mark.parametrize("p", [0.03, 0.08, 0.2])
def test_counterexample_thesis_lower_bounds(p):
    s = est.counterexample_443()
    m11, m22 = 2.0, 3.0
    res = est.expected_prediction_covariance(s.A, s.B, s.C, s.V, s.W, p, 12,
                                             M0=np.diag([m11, m22]), method="exact")
    # thesis §4.4.3, step (c): E[M(2)] ≥ diag((16p²m11² + 16p m11)/(m11+1), 16p m22)
    lb = np.diag([(16 * p ** 2 * m11 ** 2 + 16 * p * m11) / (m11 + 1), 16 * p * m22])
    assert np.linalg.eigvalsh(res.mean[2] - lb).min() >= -1e-12
    # thesis §4.4.3 by induction: E[m22(2N)] ≥ (16p)^N m22(0)
    for N in range(1, 7):
        assert res.mean[2 * N][1, 1] >= (16 * p) ** N * m22 * (1 - 1e-12)


def test_counterexample_bounded_below_one_sixteenth():
    s = est.counterexample_443()
    res = est.expected_prediction_covariance(s.A, s.B, s.C, s.V, s.W, 0.04, 16, method="exact")
    # A² = 4I splits the state into two scalar chains (x1 at even k, x2 at odd k, …).
    # At position 1 a chain's variance obeys u⁺ = 16u + 1 if lost, 16u/(u+1) + 1 ≤ 17
    # if received, so E[u⁺] ≤ p(16E[u] + 1) + 17(1 − p): from u = 0 it stays below the
    # fixed point ū = (17 − 16p)/(1 − 16p); at position 2 the variance is 4z ≤ 4u.
    p = 0.04
    u_bar = (17 - 16 * p) / (1 - 16 * p)
    assert res.mean[:, 0, 0].max() <= u_bar
    assert res.mean[:, 1, 1].max() <= 4 * u_bar
    assert est.growth_factor(s.A, s.B, s.C, s.V, s.W, 0.04) < 1.0


# ------------------------------------------------------------------ §4.5

def test_section_45_matrix_has_thesis_eigenvalues():
    lam = np.sort_complex(np.linalg.eigvals(est.A_C_SECTION_45))
    # thesis §4.5: eigenvalues 1.04 and −0.19 ± 1.42i (printed to two decimals)
    np.testing.assert_allclose(lam, [-0.19 - 1.42j, -0.19 + 1.42j, 1.04], atol=6e-3)


@pytest.mark.parametrize("R", [100.0, 1000.0])
def test_feasible_region_formula(R):
    reg = est.feasible_region(bits=16, n=3, rates=[R])
    # hand computation: T = bn/R = 48/R (§4.5), p_max = 1/ρ(expm(A_c T))²
    rho = np.max(np.abs(np.linalg.eigvals(scipy.linalg.expm(est.A_C_SECTION_45 * 48.0 / R))))
    assert reg.sample_period[0] == pytest.approx(48.0 / R)
    assert reg.p_max[0] == pytest.approx(1.0 / rho ** 2, rel=1e-10)
    # closed form: ρ(e^{A_c T}) = e^{αT}, α = max Re λ(A_c)
    alpha = np.max(np.linalg.eigvals(est.A_C_SECTION_45).real)
    assert reg.p_max[0] == pytest.approx(np.exp(-2 * alpha * 48.0 / R), rel=1e-9)


def test_feasible_region_stable_plant_and_plot(tmp_path):
    reg = est.feasible_region(np.diag([-1.0, -2.0]), bits=8, rates=[10.0, 100.0])
    np.testing.assert_array_equal(reg.p_max, [1.0, 1.0])  # ρ(e^{A_c T}) < 1: no constraint
    out = est.plot_feasible_region(path=tmp_path / "fig44.png")
    assert open(out, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------ bad input

@pytest.mark.parametrize("p", [-0.1, 1.5, float("nan"), "half"])
def test_bad_probability(p):
    s = est.counterexample_443()
    with pytest.raises(MeshflightError, match="loss probability"):
        est.expected_prediction_covariance(s.A, s.B, s.C, s.V, s.W, p, 3)


@pytest.mark.parametrize("kw,match", [
    (dict(C=[[1.0, 0.0, 0.0]]), "C .output matrix. has 3 columns"),
    (dict(V=np.eye(2)), "V .sensor noise variance. must be 1×1"),
    (dict(W=[[1.0, 2.0], [2.0, 1.0]]), "W .plant noise variance. must be 1×1"),
    (dict(B=[[1.0], [0.0], [0.0]]), "B .plant noise input matrix. has 3 rows"),
    (dict(A=[[0.0, np.inf], [2.0, 0.0]]), "non-finite"),
    (dict(V=-1.0), "positive definite"),
])
def test_bad_matrices(kw, match):
    args = dict(A=[[0.0, 2.0], [2.0, 0.0]], B=[[1.0], [0.0]], C=[[1.0, 0.0]], V=1.0, W=1.0)
    args.update(kw)
    with pytest.raises(MeshflightError, match=match):
        est.LossyKalmanFilter(**args)


def test_bad_theta_rates_and_method():
    s = est.counterexample_443()
    kf = est.LossyKalmanFilter(s.A, s.B, s.C, s.V, s.W)
    with pytest.raises(MeshflightError, match="only 0 .lost. and 1"):
        kf.prediction_covariance([1, 2, 0])
    with pytest.raises(MeshflightError, match="theta has 2 entries; y has 3"):
        kf.filter(np.zeros((3, 1)), [1, 0])
    with pytest.raises(MeshflightError, match="not finite"):
        kf.filter(np.array([[np.nan]]), [1])
    with pytest.raises(MeshflightError, match="rates"):
        est.feasible_region(rates=[100.0, -1.0])
    with pytest.raises(MeshflightError, match="method"):
        est.expected_prediction_covariance(s.A, s.B, s.C, s.V, s.W, 0.1, 3, method="magic")
