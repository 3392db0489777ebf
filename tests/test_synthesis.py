"""Tests of meshflight.solvers.synthesis (Theorem 5.4, §5.7 of the seed thesis).

Sources: "thesis" = the seed thesis (P. Seiler 2001), shared/seed text;
"targets" = shared/reference/thesis-targets.md rows 5.1–5.5;
"design" = shared/design.md, "Numerical notes".
"""
from __future__ import annotations

import numpy as np
import pytest

from meshflight.errors import MeshflightError
from meshflight.plots import plot_loss_curve
from meshflight.solvers.synthesis import (GeneralizedPlant, MJLSControllerMatrices,
                                          critical_loss_probability, hinf_synthesis, loss_sweep)
from meshflight.solvers.thesis_examples import (SECOND_ORDER_A, second_order_example,
                                                vehicle_following_example)


@pytest.fixture(scope="module")
def sweep_571():
    """Fig 5.3 curve on a coarse grid (one synthesis ≈ 0.3 s)."""
    ps = [0.0, 0.02, 0.05, 0.08, 0.1, 0.105, 0.11, 0.115, 0.12]
    return loss_sweep(second_order_example, ps)


# --- construction and validation -------------------------------------------

def _lti_mats():
    A = np.array([[0.5, 0.1], [0.0, 0.8]])
    return dict(A=A, B1=np.eye(2), B2=np.array([[0.0], [1.0]]), C1=np.eye(2),
                D11=np.zeros((2, 2)), D12=np.zeros((2, 1)), C2=np.array([[1.0, 0.0]]),
                D21=np.zeros((1, 2)))


@pytest.mark.parametrize("change, match", [
    (dict(B2=np.ones((3, 1))), "B2 of mode 0 is 3×1, expected 2×1"),
    (dict(P=[0.5, 0.6]), "sum to"),
    (dict(P=[0.5, 0.5], A=[np.eye(2)] * 3), "3 mode matrices but P gives probabilities for 2"),
    (dict(A=np.array([[np.nan, 0], [0, 1]])), "non-finite"),
    (dict(P=[[0.9, 0.1], [0.2, 0.8]]), "i.i.d."),
    (dict(D22=np.ones((1, 1))), "D22"),
    (dict(dt=0.0), "positive sample time"),
])
def test_plant_validation(change, match):
    kw = _lti_mats() | dict(P=[1.0], dt=0.1)
    kw |= change
    with pytest.raises(MeshflightError, match=match):
        GeneralizedPlant(**kw)


def test_plant_accepts_zero_d22_and_equal_rows():
    kw = _lti_mats()
    plant = GeneralizedPlant(**kw, P=[[0.3, 0.7], [0.3, 0.7]], dt=0.1, D22=np.zeros((1, 1)))
    assert plant.n_modes == 2 and np.allclose(plant.P, [0.3, 0.7])


def test_close_loop_matches_eq_5_11():
    plant = second_order_example(0.1)
    rng = np.random.default_rng(0)
    ctrl = MJLSControllerMatrices([rng.normal(size=(2, 2)) for _ in range(2)],
                                  [rng.normal(size=(2, 1)) for _ in range(2)],
                                  [rng.normal(size=(1, 2)) for _ in range(2)], plant.dt)
    cl = plant.close_loop(ctrl)
    i = 1   # received mode
    A, B2, C2 = plant.A[i], plant.B2[i], plant.C2[i]
    expect = np.block([[A, B2 @ ctrl.Cc[i]], [ctrl.Bc[i] @ C2, ctrl.Ac[i]]])
    assert np.allclose(cl.A[i], expect)
    assert np.allclose(cl.B[i], np.vstack([plant.B1[i], ctrl.Bc[i] @ plant.D21[i]]))
    assert np.allclose(cl.C[i], np.hstack([plant.C1[i], plant.D12[i] @ ctrl.Cc[i]]))


def test_mode_convention_of_examples():
    # thesis §5.7.1: θ = 0 (probability p) is the dropped packet, y = 0.
    plant = second_order_example(0.2)
    assert plant.mode_names == ("lost", "received")
    assert np.allclose(plant.P, [0.2, 0.8])
    assert not np.any(plant.C2[0]) and np.any(plant.C2[1])


# --- §5.7.1 second-order example --------------------------------------------

def test_inverse_spectral_radius_squared():
    # targets 5.1 / thesis §5.7.1: 1/ρ(A)² ≈ 0.228 (eigenvalues −1.3739, 2.0946)
    rho = max(abs(np.linalg.eigvals(SECOND_ORDER_A)))
    assert rho == pytest.approx(2.0946, abs=1e-4)
    assert 1 / rho**2 == pytest.approx(0.228, abs=5e-4)


def test_critical_loss_probability():
    # targets 5.2 / thesis §5.7.1: Eq 5.13 infeasible above p* = 0.121; ±0.5 %
    p_star = critical_loss_probability(second_order_example, 0.0, 0.2, tol=1e-5)
    assert p_star == pytest.approx(0.121, rel=5e-3)
    # p* < 1/ρ(A)² = 0.228 (thesis: the interval in between is the conservativeness)
    assert p_star < 0.228


def test_critical_loss_probability_independent():
    # Same threshold from a direct search over constant observer gains K:
    # ρ(p A⊗A + (1−p)(A+KC₂)⊗(A+KC₂)) = 1 (Theorem 5.2 applied to the
    # estimation error), the Y-block of Eq 5.13; no SDP involved.
    from scipy.optimize import brentq, minimize
    A, C2 = SECOND_ORDER_A, second_order_example(0.0).C2[1]

    def best_radius(p):
        def rho(k):
            Ak = A + k.reshape(2, 1) @ C2
            return max(abs(np.linalg.eigvals(p * np.kron(A, A) + (1 - p) * np.kron(Ak, Ak))))
        return minimize(rho, np.array([-5.0, 8.0]), method="Nelder-Mead",
                        options=dict(xatol=1e-10, fatol=1e-12, maxiter=4000)).fun

    p_direct = brentq(lambda p: best_radius(p) - 1, 0.1, 0.2, xtol=1e-7)
    p_star = critical_loss_probability(second_order_example, 0.0, 0.2, tol=1e-6)
    assert p_star == pytest.approx(p_direct, abs=2e-5)


@pytest.mark.parametrize("p", [0.1212, 0.13, 0.2])
def test_infeasible_above_p_star(p):
    # thesis §5.7.1: "For packet loss rates above p* = 0.121, the LMI condition is infeasible"
    r = hinf_synthesis(second_order_example(p))
    assert r.status == "infeasible" and r.gamma == np.inf and r.controller is None


def test_fig_5_3_shape(sweep_571):
    # targets 5.3 / thesis Fig 5.3: reasonable below p = 0.1, sharp knee near 0.11
    assert all(s == "success" for s in sweep_571.status)
    n = dict(zip(sweep_571.p, sweep_571.normalized))
    assert n[0.0] == pytest.approx(1.0, abs=1e-3)
    assert np.all(np.diff(sweep_571.normalized) > 0)          # monotone in p
    assert n[0.05] < 1.5 and n[0.1] < 2.5                     # "reasonable" region
    assert n[0.12] > 20                                       # past the knee
    # the knee: the slope over [0.11, 0.12] is > 20× that over [0, 0.1]
    assert (n[0.12] - n[0.11]) / 0.01 > 20 * (n[0.1] - n[0.0]) / 0.1


def test_every_controller_verified(sweep_571):
    # brief: closed-loop γ by mjls.hinf_norm within 1e-3 of the LMI γ
    for r in sweep_571.results:
        assert r.verified, r.message
        assert abs(r.closed_loop_gamma - r.gamma) <= 1e-3 * r.gamma
        assert r.closed_loop_gamma <= r.gamma * (1 + 1e-4)    # LMI certifies ‖·‖∞ < γ


@pytest.mark.slow   # suite budget: 10 min on 2 cores
def test_controller_structure_at_p_012():
    # targets 5.4 / thesis §5.7.1 Eq 5.18 at p = 0.12: B_c0 = 0, C_c0 ≈ C_c1,
    # A_c0 ≈ A − B₂C_c0, A_c1 ≈ A + B_c1C₂ − B₂C_c1 (mode 0 = packet dropped).
    plant = second_order_example(0.12)
    r = hinf_synthesis(plant)
    assert r.status == "success" and r.verified
    c = r.controller
    A, B2, C2 = plant.A[1], plant.B2[1], plant.C2[1]
    assert np.all(c.Bc[0] == 0)
    assert np.allclose(c.Cc[0], c.Cc[1], rtol=2e-2, atol=0)
    scale = np.linalg.norm(A)
    assert np.linalg.norm(c.Ac[0] - (A - B2 @ c.Cc[0])) < 2e-2 * scale
    assert np.linalg.norm(c.Ac[1] - (A + c.Bc[1] @ C2 - B2 @ c.Cc[1])) < 2e-2 * scale
    # thesis values at p = 0.12: B_c1 = [−5.4482, 8.3861]ᵀ, C_c = [0.4815, 3.7916]
    assert np.allclose(c.Bc[1].ravel(), [-5.4482, 8.3861], rtol=1e-2)
    assert np.allclose(c.Cc[1].ravel(), [0.4815, 3.7916], rtol=1e-2)


def test_observer_gain_grows_with_p():
    # thesis §5.7.1: B_c1 = [−4.7403, 7.4543]ᵀ at p = 0.01, larger at 0.12
    r = hinf_synthesis(second_order_example(0.01))
    assert np.allclose(r.controller.Bc[1].ravel(), [-4.7403, 7.4543], rtol=3e-2)


@pytest.mark.parametrize("method", ["minimize", "bisection"])
def test_methods_agree(method):
    # both γ searches must land on the same optimum (brief: "try both")
    ref = 25.894349   # γ at p = 0.1 by direct minimization, Clarabel tol 1e-10 (this module)
    r = hinf_synthesis(second_order_example(0.1), method=method)
    assert r.verified and r.gamma_lmi == pytest.approx(ref, rel=2e-4)


# --- one mode against python-control ---------------------------------------

def test_one_mode_against_slycot_norm():
    # thesis-targets: check p = 0 (one mode) against a standard single-mode algorithm.
    # ct.hinfsyn is no reference here: python-control 0.10.2 calls slycot SB10AD
    # (continuous time) even for a discrete plant, and SB10DD's success flag was
    # not monotone in γ on this plant (measured); so the synthesized controller is
    # checked with slycot AB13DD (ct.norm(·, "inf")), the design's LTI reference.
    import control as ct
    mats = second_order_example(0.0).modes()[1]
    plant = GeneralizedPlant.from_lti(*mats, dt=1.0)
    r = hinf_synthesis(plant)
    assert r.verified
    K = r.controller
    A, B1, B2, C1, D11, D12, C2, D21 = mats
    cl = ct.ss(np.block([[A, B2 @ K.Cc[0]], [K.Bc[0] @ C2, K.Ac[0]]]),
               np.vstack([B1, K.Bc[0] @ D21]), np.hstack([C1, D12 @ K.Cc[0]]), D11, 1.0)
    assert ct.norm(cl, p="inf") == pytest.approx(r.gamma_lmi, rel=1e-3)
    # same optimum as the two-mode plant at p = 0 (the lost mode never occurs)
    assert r.gamma_lmi == pytest.approx(hinf_synthesis(second_order_example(0.0)).gamma_lmi,
                                        rel=1e-5)


# --- §5.7.2 vehicle following ----------------------------------------------

def test_vehicle_following_plant():
    plant = vehicle_following_example(0.3, 0.1)
    assert (plant.nx, plant.nw, plant.nz, plant.ny, plant.nu) == (6, 8, 2, 6, 1)
    # leader (rows 0-2 of y) goes over the link; the follower's own state does not
    assert not np.any(plant.C2[0][:3]) and np.allclose(plant.C2[0][3:], plant.C2[1][3:])
    lead = plant.A[0][:3, :3]
    # shift ε = 0.1 rad/s: the double-integrator poles at e^{−εT}
    assert np.allclose(sorted(np.linalg.eigvals(lead).real)[1:], np.exp(-0.1 * 0.1), atol=1e-9)


def _strictly_proper_hinf_optimum(mats):
    """Optimal ‖·‖∞ of one LTI mode over strictly proper controllers, independently of
    Eq 5.13: delay the measurement by one step (u = C_c x_c is K(z) = z⁻¹K'(z), K' proper),
    map z = (1 + s)/(1 − s) (the bilinear map keeps the H∞ norm and the controller class)
    and let slycot SB10AD (python-control's hinfsyn) find the continuous-time optimum."""
    import control as ct
    A, B1, B2, C1, D11, D12, C2, D21 = mats
    n, nw, nu, nz, ny = A.shape[0], B1.shape[1], B2.shape[1], C1.shape[0], C2.shape[0]
    Aa = np.block([[A, np.zeros((n, ny))], [C2, np.zeros((ny, ny))]])
    B = np.hstack([np.vstack([B1, D21]), np.vstack([B2, np.zeros((ny, nu))])])
    C = np.vstack([np.hstack([C1, np.zeros((nz, ny))]), np.hstack([np.zeros((ny, n)), np.eye(ny)])])
    D = np.block([[D11, D12], [np.zeros((ny, nw)), np.zeros((ny, nu))]])
    M = np.linalg.inv(np.eye(n + ny) + Aa)
    P = ct.ss((Aa - np.eye(n + ny)) @ M, np.sqrt(2) * M @ B, np.sqrt(2) * C @ M, D - C @ M @ B)
    return ct.hinfsyn(P, ny, nu)[2]


@pytest.mark.parametrize("build", [lambda: second_order_example(0.0),
                                   lambda: vehicle_following_example(0.0, 0.1),
                                   # 13 s of the 9 min 42 s suite (fresh clone, 2 cores): the same
                                   # plant and code as T = 0.1, sampled 5× finer; --runslow runs it
                                   pytest.param(lambda: vehicle_following_example(0.0, 0.02), marks=pytest.mark.slow)],
                         ids=["5.7.1", "5.7.2-T0.1", "5.7.2-T0.02"])
def test_nominal_gamma_against_slycot_sb10ad(build):
    # at p = 0 only the "received" mode occurs and Theorem 5.4 is the standard discrete H∞
    # problem over strictly proper controllers: the LMI optimum must equal SB10AD's
    # (measured: 11.52437, 1.045532, 0.968924) and the controller must achieve it
    plant = build()
    ref = _strictly_proper_hinf_optimum(plant.modes()[1])
    r = hinf_synthesis(plant)
    assert r.status == "success" and r.verified, r.message
    assert r.gamma_lmi == pytest.approx(ref, rel=2e-4)
    assert r.closed_loop_gamma == pytest.approx(ref, rel=1e-3)


@pytest.mark.slow
def test_vehicle_following_methods_agree():
    # ≈ 40 s (the margin root search takes ~15 solves); §5.7.2 at p = 0.5, T = 0.1 s: the minimization and the margin root search are two
    # different searches on Eq 5.13 and must land on the same γ
    plant = vehicle_following_example(0.5, 0.1)
    a = hinf_synthesis(plant, method="minimize")
    b = hinf_synthesis(plant, method="bisection")
    assert a.verified and b.verified and a.method == "minimize" and b.method == "bisection"
    assert a.gamma_lmi == pytest.approx(b.gamma_lmi, rel=3e-4)


@pytest.mark.slow   # suite budget: 10 min on 2 cores
def test_vehicle_following_T01_shape():
    # ≈ 15 s: each §5.7.2 point is a 48×48 LMI solved 4–8 times
    # targets 5.5 / thesis Fig 5.5 at T = 0.1 s: normalized γ ≥ 1, increasing, knee
    # (design: 1.07 at p=0.5, 2.5 at 0.8, 3.8 at 0.9 with ZOH and a 1e-3 pole scaling;
    # FOH and the continuous-time shift change the numbers, so only the shape is asserted)
    sw = loss_sweep(lambda p: vehicle_following_example(p, 0.1), [0.0, 0.5, 0.9])
    assert all(sw.verified), [r.message for r in sw.results]
    n = sw.normalized
    assert n[0] == pytest.approx(1.0, abs=1e-3)
    assert 1.0 <= n[1] < 1.5
    assert n[2] > 2 * n[1]


@pytest.mark.slow
def test_fig_5_5_all_sample_times():
    # ≈ 2 min (24 points)
    # targets 5.5 / thesis Fig 5.5: good up to p ≈ 0.9 at T = 0.02 s; knee moves left as T grows
    ps = [0.0, 0.5, 0.7, 0.8, 0.9, 0.95]
    curves = {}
    for T in (0.02, 0.05, 0.1, 0.2):
        sw = loss_sweep(lambda p, T=T: vehicle_following_example(p, T), ps)
        assert all(sw.verified), (T, [r.message for r in sw.results])
        assert np.all(np.diff(sw.normalized) >= -1e-3) and np.all(sw.normalized >= 1 - 1e-3)
        curves[T] = dict(zip(ps, sw.normalized))
    assert curves[0.02][0.9] < 2.0                 # "good up to p ≈ 0.9 at T = 0.02 s"
    assert curves[0.02][0.95] > 1.4 * curves[0.02][0.9]   # "... rapidly degrades above 0.9"
    from meshflight.targets_ch5 import knee
    knees = [knee(ps, [curves[T][p] for p in ps]) for T in (0.02, 0.05, 0.1, 0.2)]
    assert knees[0] > 0.9 and all(a > b for a, b in zip(knees, knees[1:]))   # the knee moves left
    for a, b in [(0.02, 0.05), (0.05, 0.1), (0.1, 0.2)]:
        for p in (0.7, 0.8, 0.9):
            assert curves[b][p] > curves[a][p]     # longer T: worse at the same p


def test_plot_loss_curve(tmp_path, sweep_571):
    path = plot_loss_curve(sweep_571.p, sweep_571.normalized, tmp_path / "fig53.png",
                           "Fig 5.3")
    assert (tmp_path / "fig53.png").stat().st_size > 1000 and path


def test_with_input_map_checks_sizes():
    from meshflight.solvers.synthesis import MJLSControllerMatrices
    c = MJLSControllerMatrices([np.eye(2)] * 2, [np.ones((2, 3))] * 2, [np.ones((1, 2))] * 2, 0.1)
    M = np.arange(12.0).reshape(3, 4)
    m = c.with_input_map(M)
    assert np.allclose(m.Bc[1], np.ones((2, 3)) @ M) and m.Bc[1].shape == (2, 4)
    with pytest.raises(MeshflightError, match="has 4 rows"):
        c.with_input_map(np.ones((4, 4)))
    with pytest.raises(MeshflightError, match="3 maps for 2 modes"):
        c.with_input_map([M] * 3)


def test_loss_sweep_on_an_executor_equals_the_serial_one(sweep_571):
    sw = loss_sweep(second_order_example, [0.0, 0.05, 0.1], executor=2)
    ref = dict(zip(sweep_571.p, sweep_571.normalized))
    assert all(sw.verified)
    for p, n in zip(sw.p, sw.normalized):
        assert n == pytest.approx(ref[p], rel=3e-4)


def test_time_limit_gives_numerical_trouble_not_a_hang():
    # §5.7.2 needs several SDPs of ~1 s each: a 0.2 s budget stops it after the first
    r = hinf_synthesis(vehicle_following_example(0.3, 0.1), time_limit=0.2)
    assert r.status == "numerical_trouble" and "time limit" in r.message and r.controller is None
    # the budget is an argument of the solves (no module state), so it does not leak into later calls
    assert hinf_synthesis(second_order_example(0.05)).verified
