"""Chapter 6: the Yamaha R-50 blocks, mesh stability (Fig 6.5), the λ design and the lossy MJLS."""
from __future__ import annotations

import numpy as np
import pytest

import meshflight as mf
from meshflight.components.uav import MeshSpacingError, ShimController, YamahaR50
from meshflight.solvers import uav_analysis as ua
from meshflight.solvers.interconnect import is_lti_continuous

G = 32.2   # ft/s², thesis §6.2

# Eq 6.1 as printed in the seed (lines ~1560–1570), with the errata of
# shared/reference/thesis-targets.md: A₁ row 2 reads 0 −0.425 0 0 g 0 0 g 0 0 0,
# and B₁ has 11 rows (rows u…θ zero, then a, b, w, r, r_fb).
A1_THESIS = [
    [-0.126, 0, 0, 0, 0, -G, -G, 0, 0, 0, 0],
    [0, -0.425, 0, 0, G, 0, 0, G, 0, 0, 0],                          # errata row 2
    [-0.168, 0.087, 0, 0, 0, 0, 36.705, 161.109, 0, 0, 0],
    [-0.082, -0.052, 0, 0, 0, 0, 63.576, -19.493, 0, 0, 0],
    [0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, -1, 0, 0, -3.444, 0.829, 0, 0, 0],
    [0, 0, -1, 0, 0, 0, 0.361, -3.444, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, -38.995, 9.640, -0.760, 8.423, 0],
    [0, 0, -1.33, 0, 0, 0, 0, 0, 0.057, -5.511, -44.873],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 1.816, -11.021],
]
B1_THESIS = [[0, 0, 0, 0]] * 6 + [
    [-0.842, 2.823, 0, 0],       # a
    [-2.409, -0.351, 0, 0],      # b
    [0, 0, 70.504, 0],           # w
    [0, 0, 23.626, 44.873],      # r
    [0, 0, 0, 0],                # r_fb
]
# Shim's gains, Eq 6.3
K_PHI, K_V, K_Y, K_THETA, K_U, K_X, K_W, K_Z, K_PSI = -0.55, -0.02, -0.01, 0.55, -0.02, -0.01, 0.035, 0.12, 1.0


def thesis_plant():
    """A, B of Eq 6.2 built from the matrices above: positions and heading integrate u, v, w, r."""
    A = np.zeros((15, 15))
    A[:11, :11] = A1_THESIS
    A[11, 0] = A[12, 1] = A[13, 8] = A[14, 9] = 1.0
    B = np.vstack([np.array(B1_THESIS, float), np.zeros((4, 4))])
    Ca = np.zeros((2, 15)); Ca[0, 4] = Ca[1, 5] = 1.0                       # [φ θ]
    C = np.zeros((4, 15)); C[0, 12] = C[1, 11] = C[2, 13] = C[3, 14] = 1.0  # [y x z ψ]
    Cd = np.zeros((4, 15)); Cd[0, 1] = Cd[1, 0] = Cd[2, 8] = Cd[3, 9] = 1.0  # [v u w r]
    Ka = np.array([[K_PHI, 0], [0, K_THETA], [0, 0], [0, 0]])
    Kp = np.diag([K_Y, K_X, K_Z, K_PSI])
    Kd = np.diag([K_V, K_U, K_W, 0.0])
    return A, B, Ca, C, Cd, Ka, Kp, Kd


@pytest.fixture(scope="module")
def pred_mesh(topo):
    return mf.load(topo("thesis/ch6_uav_mesh_predecessor.toml"))


@pytest.fixture(scope="module")
def topo():
    from pathlib import Path
    root = Path(__file__).resolve().parents[1] / "topologies"
    return lambda rel: root / rel


def test_r50_block_matrices_are_the_corrected_thesis_ones():
    A, B = thesis_plant()[:2]
    mats = YamahaR50("heli").compiled().affine(0)
    np.testing.assert_array_equal(mats["Acc"], A)
    np.testing.assert_array_equal(mats["Bc"][:, :4], B)           # δ input
    np.testing.assert_array_equal(mats["Bc"][:, 4:], B)           # input-reflected disturbance
    heli = YamahaR50("heli", x0=-10.0, y0=20.0)
    y = heli.evaluate()["y"]
    np.testing.assert_array_equal(y["pose"], [20.0, -10.0, 0.0, 0.0])   # p = [y x z ψ], Fig 6.2
    assert heli.outputs["position"].unit == "ft" and heli.outputs["velocity"].unit == "ft/s"
    assert heli.outputs["attitude"].unit == "rad" and heli.outputs["angular_rate"].unit == "rad/s"


def test_shim_controller_is_eq_6_3_sampled():
    k = ShimController("k")
    assert k.sampled and not is_lti_continuous(k)     # held over the 100 ms step (§6.2)
    e, de, att = np.array([1.0, 2.0, 3.0, 4.0]), np.array([0.5, -1.0, 2.0, 7.0]), np.array([0.1, -0.2])
    d = k.evaluate(u={"error": e, "error_rate": de, "attitude": att})["y"]["delta"]
    want = [-K_PHI * att[0] + K_V * de[0] + K_Y * e[0],      # δ_lat, Eq 6.3
            -K_THETA * att[1] + K_U * de[1] + K_X * e[1],    # δ_lon
            K_W * de[2] + K_Z * e[2],                        # δ_col
            K_PSI * e[3]]                                    # δ_ped
    np.testing.assert_allclose(d, want, rtol=1e-14)
    # Eq 6.6 with λ = 0.4 and the flag fallback: full gain K on e when the packet is lost
    kl = ShimController("kl", lam=0.4, leader=True, fallback=True)
    el = np.array([2.0, 0.0, -1.0, 1.0])
    u = {"error": e, "error_rate": de, "attitude": att, "leader_error": el, "leader_error_rate": 0 * de}
    lost = kl.evaluate(u=dict(u, received=0.0))["y"]["delta"]
    got = kl.evaluate(u=dict(u, received=1.0))["y"]["delta"]
    np.testing.assert_allclose(lost, want, rtol=1e-14)
    mixed = k.evaluate(u={"error": 0.4 * e + 0.6 * el, "error_rate": 0.4 * de, "attitude": att})["y"]["delta"]
    np.testing.assert_allclose(got, mixed, rtol=1e-14)


def test_mesh_spacing_error_averages_eq_3_1():
    blk = MeshSpacingError("e", spacing=[[-10, 0, 0, 0], [0, 10, 0, 0]])
    a1 = np.array([0, 0, 0, 0, 1, 2, 0, 0.0])
    a2 = np.array([10, 10, 0, 0, 3, 0, 0, 0.0])
    own = np.array([10, 0, 0, 0, 0, 0, 0, 0.0])
    y = blk.evaluate(u={"ahead1": a1, "ahead2": a2, "own": own})["y"]
    # ε^R = a1 − own − δ^R = [0 0 0 0], ε^C = a2 − own − δ^C = [0 0 0 0]; rates averaged
    np.testing.assert_allclose(y["e"], [0, 0, 0, 0])
    np.testing.assert_allclose(y["e_rate"], [2, 1, 0, 0])


def _peaks(T, ws):
    sig = np.array([np.linalg.svd(T(w), compute_uv=False)[0] for w in ws])
    rho = np.array([np.max(np.abs(np.linalg.eigvals(T(w)))) for w in ws])
    i, j = int(np.argmax(sig)), int(np.argmax(rho))
    return sig[i], ws[i], rho[j], ws[j]


def test_mesh_stability_matches_python_control_and_fig_6_5(pred_mesh):
    import control as ct
    A, B, Ca, C, Cd, Ka, Kp, Kd = thesis_plant()
    # T_o(s) = [I + H_stab K]⁻¹ H_stab K (§6.3) by hand: with K(s) = Kp + s Kd realised from
    # velocities, T_o = C (sI − Acl)⁻¹ B (Kp + s Kd), and s C(sI − Acl)⁻¹B = C Acl (sI − Acl)⁻¹B + C B
    Acl = A - B @ Ka @ Ca - B @ (Kp @ C + Kd @ Cd)
    To = ct.ss(Acl, B @ Kp, C, 0) + ct.ss(Acl, B @ Kd, C @ Acl, C @ B @ Kd)
    ws = np.linspace(0.5, 4.0, 3501)
    s_pk, s_w, r_pk, r_w = _peaks(lambda w: To(1j * w), ws)
    got = ua.mesh_propagation(pred_mesh)
    assert got["sigma_peak"] == pytest.approx(s_pk, rel=1e-6)
    assert got["rho_peak"] == pytest.approx(r_pk, rel=1e-6)
    assert got["sigma_omega"] == pytest.approx(s_w, abs=2e-3)
    assert got["rho_omega"] == pytest.approx(r_w, abs=2e-3)
    # thesis Fig 6.5 (target 6.1): σ̄ 2.27 at 2.44 rad/s, ρ 1.77 at 1.15 rad/s; tolerances of the issue
    assert got["sigma_peak"] == pytest.approx(2.27, rel=0.01)
    assert got["sigma_omega"] == pytest.approx(2.44, rel=0.05)
    assert got["rho_peak"] == pytest.approx(1.77, rel=0.01)
    assert got["rho_omega"] == pytest.approx(1.15, rel=0.05)
    # target 6.2: eigenvector [−0.08+0.32i; 0.94; 0.01−0.01i; 0] (printed to two decimals)
    v = np.array([complex(*c) for c in got["rho_vector"]])
    np.testing.assert_allclose(v, [-0.08 + 0.32j, 0.94, 0.01 - 0.01j, 0.0], atol=0.02)
    # §3.5: λ = 0.4 < 1/‖T_o‖∞ (thesis: 1/2.27)
    assert 0.4 < got["lambda_bound"]


def test_sampled_mesh_stability_matches_python_control(pred_mesh):
    import control as ct
    A, B, Ca, C, Cd, Ka, Kp, Kd = thesis_plant()
    h = 0.1   # §6.2: sampled every 100 ms, ZOH
    plant = ct.c2d(ct.ss(A, B, np.vstack([Ca, C, Cd]), 0), h, method="zoh")
    K8 = np.hstack([Kp, Kd])
    loop = ct.feedback(plant, np.hstack([Ka, K8]))          # ū = −K_a[φ θ] + K8 (m_ahead − m_own)
    T8 = ct.ss(loop.A, loop.B @ K8, loop.C[2:6], 0, h)     # m_ahead → p
    ws = np.linspace(0.5, 4.0, 3501)
    T = lambda w: T8(np.exp(1j * w * h)) @ np.vstack([np.eye(4), 1j * w * np.eye(4)])
    s_pk, s_w, r_pk, r_w = _peaks(T, ws)
    got = ua.mesh_propagation(pred_mesh, sampled=True)
    assert got["dt"] == h
    assert got["sigma_peak"] == pytest.approx(s_pk, rel=1e-6)
    assert got["rho_peak"] == pytest.approx(r_pk, rel=1e-6)
    assert got["rho_omega"] == pytest.approx(r_w, abs=2e-3)
    # the sampled loop amplifies more than the continuous design (2.27, 1.77 in Fig 6.5)
    assert got["sigma_peak"] > 2.27 and got["rho_peak"] > 1.77


def _peak_x_errors(d):
    r = mf.simulate(d, t_final=30.0, record=[f"e_{v}.e" for v in ("1_2", "1_3", "2_3", "3_3")])
    return [float(np.abs(r[f"e_{v}.e"][:, 1]).max()) for v in ("1_2", "1_3", "2_3", "3_3")]


def test_lambda_design_attenuates_level_by_level(topo):
    """Target 6.3 (Figs 6.6, 6.7): x errors of (1,2), (1,3), (2,3), (3,3), levels 1–4."""
    pred = _peak_x_errors(mf.load(topo("thesis/ch6_uav_mesh_predecessor.toml")))
    lead = _peak_x_errors(mf.load(topo("thesis/ch6_uav_mesh_leader.toml")))
    assert all(b > 1.1 * a for a, b in zip(pred, pred[1:])), pred     # Fig 6.6: amplified
    assert all(b < 0.75 * a for a, b in zip(lead, lead[1:])), lead    # Fig 6.7: attenuated
    assert lead[0] == pytest.approx(pred[0], rel=1e-9)                # (1,2) follows the leader alone


@pytest.fixture(scope="module")
def lossy(topo):
    return mf.linearize(mf.load(topo("thesis/ch6_uav_mesh_leader.toml")))


def test_lossy_mesh_mjls_structure(lossy):
    m = lossy
    # Fig 6.8: w = 4 velocity commands, z = 8 spacing errors (4 each) and 9 δ inputs (4 each)
    assert (m.n_modes, m.n_inputs, m.n_outputs) == (2, 4, 68)
    assert 130 <= m.n_states <= 160
    assert m.mode_labels == ["leader_link=lost", "leader_link=received"]


@pytest.mark.slow
def test_single_mode_norms_match_independent_model(lossy):
    import control as ct
    # shared/reference/thesis-targets.md, independent model with `zero`: 6.56 (p = 0), 109.7 (p = 1)
    assert ct.norm(lossy.mode(1), p="inf") == pytest.approx(6.56, rel=0.005)
    assert ct.norm(lossy.mode(0), p="inf") == pytest.approx(109.7, rel=0.005)


@pytest.mark.slow
def test_crossover_near_one_half(lossy):
    """Target 6.4: γ(p) passes γ(1) between p = 0.45 and 0.50 (independent model: 0.4625–0.4813)."""
    from meshflight.solvers.linearize import with_loss_probability
    from meshflight.solvers.mjls import hinf_norm
    g = {p: hinf_norm(with_loss_probability(lossy, p), method="riccati", tol=1e-3) for p in (0.45, 0.5)}
    g1 = 109.7     # independent model, p = 1
    assert g[0.45] < g1 < g[0.5]


def test_hold_policy_is_unbounded_at_p1(topo):
    """thesis-targets.md: with `hold` the p = 1 norm is unbounded (the held value never updates)."""
    from meshflight.solvers.linearize import with_loss_probability
    from meshflight.solvers.mjls import sms
    m = mf.linearize(mf.load(topo("thesis/ch6_uav_mesh_leader.toml"), overrides={"channel.policy": "hold"}))
    assert not sms(with_loss_probability(m, 1.0))[0]
    assert sms(with_loss_probability(m, 0.2))[0]


@pytest.mark.slow      # ~30 s on the loaded 2-core machine (60 co-simulations)
def test_monte_carlo_second_moment_agrees_with_mjls(topo, lossy):
    """E z² of the x error of (3,3) under random losses (p = 0.3) vs the MJLS second-moment recursion."""
    from meshflight.solvers.linearize import with_loss_probability
    over = {"reference.times": [0.0], "reference.values": [3.0], "channel.p": 0.3}   # constant 3 ft/s command
    d = mf.load(topo("thesis/ch6_uav_mesh_leader.toml"), overrides=over)
    m = mf.linearize(d)
    steps = 40
    row = m.output_names.index("e_3_3.e[1]")
    pred = ua.second_moments(with_loss_probability(m, 0.3), np.array([0, 3.0, 0, 0]), steps, [row])[:, 0]
    runs = np.array([mf.simulate(d, t_final=steps * 0.1, seed=s, record=["e_3_3.e"])["e_3_3.e"][:, 1]
                     for s in range(60)])
    sq = runs ** 2
    est, se = sq.mean(axis=0), sq.std(axis=0, ddof=1) / np.sqrt(len(runs))
    k = [10, 20, 40]
    assert np.all(np.abs(est[k] - pred[k]) <= 4 * se[k] + 1e-9 * pred[k]), (est[k], pred[k], se[k])
    assert np.all(pred[k] > 0)
