"""String propagation (thesis Chapter 2) against independent python-control computations.

Every transfer function is written out by hand here (T = HK/(1+HK) etc.)
and evaluated by python-control; meshflight's values come from the
linearized diagram.
"""
from __future__ import annotations

import functools

import control as ct
import numpy as np
import pytest

import meshflight as mf
from meshflight.errors import AnalysisError
from meshflight.solvers import stability as st

s = ct.tf("s")
H = 1 / (s**2 * (0.1 * s + 1))                       # Eq 2.6
K1 = (2 * s + 1) / (0.05 * s + 1)                    # Eq 2.7
K2 = (2 * s + 2) / (0.05 * s + 1)                    # Fig 2.13


@functools.lru_cache(maxsize=None)
def load(name: str, overrides: tuple = ()):
    return mf.load(mf.topologies.path(f"thesis/{name}.toml"), overrides=dict(overrides))


@functools.lru_cache(maxsize=None)
def prop(name: str, overrides: tuple = ()):
    return st.propagation(load(name, overrides))


def hand_T_S(Kp, Kl=0):
    """Eqs 2.3-2.4 (Kl = 0) and 2.14-2.15: T = H Kp/(1 + H(Kp + Kl)), S = 1/(1 + H(Kp + Kl))."""
    L = H * (Kp + Kl)
    return ct.minreal(H * Kp / (1 + L), verbose=False), ct.minreal(1 / (1 + L), verbose=False)


def resp(sys, w):
    return np.asarray(ct.frequency_response(sys, w).complex).reshape(-1)


def hinf_and_omega(sys):
    """‖sys‖∞ by slycot (AB13DD) and the peak frequency from a dense python-control sweep."""
    g = ct.norm(ct.ss(sys), p="inf")
    w = np.logspace(-2, 2, 200001)
    return g, w[np.argmax(np.abs(resp(sys, w)))]


CASES = {
    "ch2_predecessor": (K1, 0),
    "ch2_predecessor_k2": (K2, 0),
    "ch2_leader_predecessor": (K1 / 2, K1 / 2),     # K_l = K_p = K/2 (Fig 2.7)
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_T_and_S_match_hand_formulas(name):
    p = prop(name)
    T, S = hand_T_S(*CASES[name])
    w = p.omega
    Th, Sh = resp(T, w), resp(S, w)
    assert np.max(np.abs(p.T[:, 0, 0] - Th)) <= 1e-6 * np.max(np.abs(Th))
    assert np.max(np.abs(p.S[:, 0, 0] - Sh)) <= 1e-6 * np.max(np.abs(Sh))
    g, wpk = hinf_and_omega(T)
    n = p.numbers
    assert n["sigma_peak"] == pytest.approx(g, rel=1e-6)              # slycot AB13DD
    assert n["sigma_omega"] == pytest.approx(wpk, rel=1e-3)           # dense python-control sweep
    assert n["rho_peak"] == pytest.approx(n["sigma_peak"], rel=1e-12)   # SISO: ρ = σ̄ = |T|
    assert n["rho_vector"] == [[1.0, 0.0]]
    assert n["S_at_sigma_peak"] == pytest.approx(abs(resp(S, [n["sigma_omega"]])[0]), rel=1e-6)


def test_thesis_values_predecessor():
    n = prop("ch2_predecessor").numbers
    assert n["sigma_peak"] == pytest.approx(1.21, rel=0.01)           # thesis Fig 2.4: ‖T‖∞ = 1.21
    assert n["sigma_omega"] == pytest.approx(0.93, rel=0.03)          # thesis Fig 2.4: ω₀ = 0.93 rad/s
    assert n["S_at_sigma_peak"] == pytest.approx(0.50, rel=0.01)      # thesis Fig 2.4: |S(jω₀)| = 0.50
    assert n["t_l1"] == pytest.approx(1.37, rel=0.01)                 # thesis §2.4.1: ‖t‖₁ = 1.37
    assert prop("ch2_predecessor_k2").numbers["sigma_peak"] == pytest.approx(1.44, rel=0.01)   # Fig 2.13
    lp = prop("ch2_leader_predecessor").numbers
    assert lp["sigma_peak"] == pytest.approx(0.605, rel=0.01)         # thesis Fig 2.7: ‖T_lp‖∞ = 0.605
    assert lp["sigma_omega"] == pytest.approx(0.93, rel=0.03)         # thesis Fig 2.7: at 0.93 rad/s


def test_t_l1_against_python_control_impulse_response():
    T, _ = hand_T_S(K1)
    t = np.linspace(0.0, 80.0, 160001)
    _, y = ct.impulse_response(T, t)
    ref = np.trapezoid(np.abs(np.ravel(y)), t)                        # ∫|t(τ)|dτ, python-control impulse response
    assert prop("ch2_predecessor").numbers["t_l1"] == pytest.approx(ref, rel=1e-4)
    sysT = prop("ch2_predecessor").T_system
    assert sysT.nstates == 4                                          # minimal: HK/(1+HK) has degree 4


def test_T_is_the_same_between_every_pair_of_cars():
    p = prop("ch2_predecessor")
    assert p.ratio_mismatch < 1e-7


def test_set_controller_num_changes_T_as_python_control_predicts():
    over = (("controller.num", (3.0, 1.0)),)
    p = st.propagation(load("ch2_predecessor", over))
    T3, _ = hand_T_S((3 * s + 1) / (0.05 * s + 1))                    # K = (3s+1)/(0.05s+1), the --set value
    g, wpk = hinf_and_omega(T3)
    assert p.numbers["sigma_peak"] == pytest.approx(g, rel=1e-6)      # slycot AB13DD
    assert p.numbers["sigma_omega"] == pytest.approx(wpk, rel=1e-3)
    assert abs(p.numbers["sigma_peak"] - 1.21) > 0.01                 # differs from K1's 1.21 (Fig 2.4)


def _hand_tde(T, S, N, w):
    """Eq 2.23: T_de = −S H X_N with X_N lower triangular, 1 on the diagonal, (T−1)T^(k−1) below."""
    Tw, SHw = resp(T, w), resp(S * H, w)
    out = np.empty(w.size)
    for k in range(w.size):
        X = np.eye(N, dtype=complex)
        for i in range(N):
            for j in range(i):
                X[i, j] = (Tw[k] - 1) * Tw[k] ** (i - j - 1)
        out[k] = np.linalg.svd(-SHw[k] * X, compute_uv=False)[0]
    return out


@pytest.mark.parametrize("name", ["ch2_predecessor", "ch2_leader_predecessor"])
def test_disturbance_to_error_matches_eq_2_23(name):
    w = np.logspace(-1.5, 1.5, 121)
    r = st.disturbance_to_error(load(name), w, Ns=(1, 2, 5))
    T, S = hand_T_S(*CASES[name])
    for N in (1, 2, 5):
        assert np.allclose(r["N"][N]["sigma"], _hand_tde(T, S, N, w), rtol=1e-7, atol=1e-12)


def test_uniform_bound_of_eq_2_25_holds_for_leader_predecessor():
    r = st.disturbance_to_error(load("ch2_leader_predecessor"), Ns=(1, 2, 5, 10))
    T, S = hand_T_S(K1 / 2, K1 / 2)
    b, _ = st.uniform_bound(np.abs(resp(T, r["omega"])), r["N"][1]["sigma"])
    tn, shn = ct.norm(ct.ss(T), p="inf"), ct.norm(ct.ss(ct.minreal(S * H, verbose=False)), p="inf")
    from meshflight.propagation import propagation_json
    uni = propagation_json(load("ch2_leader_predecessor"))["uniform_bound"]
    assert uni == pytest.approx(shn * (1 + (1 + tn) / (1 - tn)), rel=1e-6)   # Eq 2.25 with slycot norms
    for N in (1, 2, 5, 10):
        assert np.all(r["N"][N]["sigma"] <= b * (1 + 1e-9))          # Eq 2.25, frequency-wise, every N
    pre = st.disturbance_to_error(load("ch2_predecessor"), Ns=(1, 10))
    assert pre["N"][10]["peak"] > 3 * pre["N"][1]["peak"]             # Theorem 2.2: grows with N (Fig 2.10 left)


def test_bidirectional_dc_gain_theorem_2_3():
    r = st.disturbance_to_error(load("ch2_bidirectional"), Ns=(1, 2, 5, 10))
    for N in (1, 2, 5, 10):
        U = np.triu(np.ones((N, N)))
        # proof of Theorem 2.3: T_de(0) = −U_N / K_f(0), K_f(0) = 1 here
        assert r["N"][N]["dc"] == pytest.approx(np.linalg.svd(U, compute_uv=False)[0], rel=1e-8)
        assert r["N"][N]["dc"] >= np.sqrt(N) - 1e-9


def _bidirectional_interconnect(K, N):
    """Independent python-control model of Eq 2.26 (u_i = K e_i − K e_{i+1}, u_N = K e_N)."""
    blocks = []
    for i in range(1, N + 1):
        blocks.append(ct.ss(H, inputs=f"u{i}", outputs=f"x{i}", name=f"v{i}"))
        blocks.append(ct.ss(K, inputs=f"e{i}", outputs=f"kp{i}", name=f"kp{i}"))
        if i < N:
            blocks.append(ct.ss(K, inputs=f"e{i + 1}", outputs=f"kf{i}", name=f"kf{i}"))
        blocks.append(ct.summing_junction([f"x{i - 1}", f"-x{i}"], f"e{i}", name=f"s{i}"))
        blocks.append(ct.summing_junction([f"kp{i}"] + ([f"-kf{i}"] if i < N else []) + [f"d{i}"], f"u{i}",
                                          name=f"t{i}"))
    return ct.interconnect(blocks, inplist=["x0"] + [f"d{i}" for i in range(1, N + 1)],
                           outlist=[f"e{i}" for i in range(1, N + 1)])


def test_bidirectional_integral_is_unstable_at_N_10_as_python_control_says():
    Ki = (2 * s**2 + s + 0.1) / (s * (0.05 * s + 1))                  # Fig 2.12 right
    r = st.disturbance_to_error(load("ch2_bidirectional_integral"), Ns=(5, 10), strict=False)
    for N in (5, 10):
        ref = np.max(np.linalg.eigvals(_bidirectional_interconnect(Ki, N).A).real)
        assert r["N"][N]["stable"] == (ref < 1e-9)
    assert not r["N"][10]["stable"]
    assert max(p[0] for p in r["N"][10]["unstable_poles"]) == pytest.approx(
        np.max(np.linalg.eigvals(_bidirectional_interconnect(Ki, 10).A).real), rel=1e-6)
    assert r["N"][5]["peak"] > r["N"][10]["peak"]                     # the jω-axis claim of §2.5.3
    with pytest.raises(AnalysisError, match="not stable: pole"):
        st.disturbance_to_error(load("ch2_bidirectional_integral"), Ns=(10,))


def test_design_lambda_split():
    d = st.design_lambda(K1, 1.30, margin=0.9)
    assert d.lam == pytest.approx(0.9 / 1.30) and d.Tlp_norm == pytest.approx(0.9)    # §3.5 step 2
    w = np.array([0.3, 1.0, 3.0])
    assert np.allclose(resp(d.Kp + d.Kl, w), resp(K1, w))            # K_p + K_l = K (§3.5 step 3)
    with pytest.raises(AnalysisError):
        st.design_lambda(K1, -1.0)


# -- bad input ----------------------------------------------------------------------------------------
def test_no_formation_is_an_analysis_error():
    d = mf.load(None, text="[[blocks]]\nname='c'\ntype='Constant'\n[[blocks]]\nname='v'\ntype='PointMass'\n"
                           "[[connections]]\nfrom='c.y'\nto='v.accel'\n")
    with pytest.raises(AnalysisError, match="needs a string or mesh formation"):
        st.propagation(d)


def test_unstable_loop_names_the_poles():
    d = load("ch2_predecessor", (("controller.num", (-2.0, 1.0)),))
    with pytest.raises(AnalysisError, match=r"not stable: pole\(s\) [-0-9.]"):
        st.propagation(d)


def test_unknown_analysis_signal():
    path = mf.topologies.path("thesis/ch2_predecessor.toml")
    with open(path) as fh:
        text = fh.read() + '\n[analysis]\noutputs = ["e9.e"]\n'
    d = mf.load(path, text=text)
    with pytest.raises(AnalysisError, match="e9"):
        st.propagation(d)


def test_non_square_loop():
    text = """
[[blocks]]
name = "lead"
type = "LeadAcceleration"
[[blocks]]
name = "up"
type = "Gain"
params = { k = [[1.0], [0.0]] }
[[blocks]]
name = "v0"
type = "CoupledVehicle"
[[blocks]]
name = "v1"
type = "CoupledVehicle"
[[blocks]]
name = "e1"
type = "SpacingError"
params = { spacing = [5.0, 0.0] }
[[blocks]]
name = "k1"
type = "DiagonalTransferFunction"
params = { num = [2.0, 1.0], den = [0.05, 1.0] }
[[connections]]
from = "lead.y"
to = "up.u"
[[connections]]
from = "up.y"
to = "v0.accel"
[[connections]]
from = "v0.position"
to = "e1.ahead"
[[connections]]
from = "v1.position"
to = "e1.own"
[[connections]]
from = "e1.e"
to = "k1.u"
[[connections]]
from = "k1.y"
to = "v1.accel"
[formation]
kind = "mesh"
leader = { name = "v0", position = "v0.position", input = "lead.y" }
followers = [{ name = "v1", spacing_error = "e1.e", control = "k1.y", position = "v1.position", level = 1 }]
"""
    d = mf.load(None, text=text)
    with pytest.raises(AnalysisError, match="non-square loop"):
        st.propagation(d)


def test_cli_exit_2_on_unstable(capsys):
    from meshflight.cli import main
    rc = main(["analyze", str(mf.topologies.path("thesis/ch2_predecessor.toml")), "--json",
               "--set", "controller.num=[-2,1]"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "not stable" in err[0]


def test_cli_json_contract(capsys):
    import json
    from meshflight.cli import main
    assert main(["analyze", str(mf.topologies.path("thesis/ch2_predecessor.toml")), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)["propagation"]
    for k in ("sigma_peak", "sigma_omega", "rho_peak", "rho_omega", "rho_vector", "S_at_sigma_peak", "t_l1",
              "sigma_min_gt1_below"):
        assert k in doc
    assert doc["sigma_peak"] == pytest.approx(prop("ch2_predecessor").numbers["sigma_peak"])
