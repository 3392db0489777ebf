"""Mesh propagation (thesis Chapter 3) and the MIMO blocks, against independent python-control computations.

H(s) of Eq 3.15 and K(s) of Eq 3.16 are written out by hand below; T_o and
S_o are formed from python-control frequency responses, the level-set
errors E_L = T_o^(L-1) S_o H U_x by python-control time simulation.
"""
from __future__ import annotations

import functools

import control as ct
import numpy as np
import pytest

import meshflight as mf
from meshflight.components import CoupledVehicle, DiagonalTransferFunction, TransferFunctionMatrix
from meshflight.errors import ParameterError, TopologyError
from meshflight.solvers import stability as st

s = ct.tf("s")
Kw = (2 * s + 1) / (0.05 * s + 1)                                     # Eq 3.16, each channel
H = ct.tf([[[1], [0.1]], [[0.2], [1]]],
          [[[0.1, 1, 0, 0], [1, 1, 0, 0]], [[2, 1, 0, 0], [0.2, 1, 0, 0]]])    # Eq 3.15


@functools.lru_cache(maxsize=None)
def load(name: str, overrides: tuple = ()):
    return mf.load(mf.topologies.path(f"thesis/{name}.toml"), overrides=dict(overrides))


@functools.lru_cache(maxsize=None)
def prop(name: str):
    return st.propagation(load(name))


def hand_To(w, lam=1.0):
    """T_lp = [I + H K]⁻¹ H λK (Eq 3.19 with K_p + K_l = K; λ = 1: T_o of Eq 3.9), S_o = [I + HK]⁻¹."""
    Hw = np.moveaxis(np.asarray(ct.frequency_response(H, w).complex), -1, 0)
    kw = np.asarray(ct.frequency_response(Kw, w).complex).reshape(-1)
    HK = Hw * kw[:, None, None]
    I = np.eye(2)[None]
    return np.linalg.solve(I + HK, lam * HK), np.linalg.solve(I + HK, np.broadcast_to(I, HK.shape))


# -- blocks -------------------------------------------------------------------------------------------
def _block_response(block_toml: str, inp: str, out: str, w):
    d = mf.load(None, text=block_toml)
    m = mf.linearize(d, inputs=[inp], outputs=[out])
    return st.frequency_response(m.A[0], m.B[0], m.C[0], m.D[0], w)


def test_coupled_vehicle_is_eq_3_15():
    w = np.logspace(-1, 1.5, 40)
    text = """[[blocks]]\nname='u'\ntype='Constant'\nparams={direction=[0.0,0.0]}\n
[[blocks]]\nname='v'\ntype='CoupledVehicle'\n[[connections]]\nfrom='u.y'\nto='v.accel'\n"""
    G = _block_response(text, "u.y", "v.position", w)
    ref = np.moveaxis(np.asarray(ct.frequency_response(H, w).complex), -1, 0)     # Eq 3.15 by python-control
    assert np.allclose(G, ref, rtol=1e-9, atol=0)
    v = CoupledVehicle("v")
    assert v.n_cont == 8                                              # 2 double integrators + 4 lags: minimal


def test_transfer_function_matrix_and_diagonal():
    w = np.logspace(-1, 1.5, 30)
    num = [[[1.0, 2.0], [0.0]], [[3.0], [1.0, 0.5]]]
    den = [[[1.0, 3.0, 2.0], [1.0]], [[1.0, 1.0], [2.0, 1.0]]]
    text = f"""[[blocks]]\nname='u'\ntype='Constant'\nparams={{direction=[0.0,0.0]}}\n
[[blocks]]\nname='g'\ntype='TransferFunctionMatrix'\nparams={{num={num}, den={den}, gain=2.0}}\n
[[connections]]\nfrom='u.y'\nto='g.u'\n"""
    G = _block_response(text, "u.y", "g.y", w)
    ref = 2.0 * np.moveaxis(np.asarray(ct.frequency_response(ct.tf(num, den), w).complex), -1, 0)
    assert np.allclose(G, ref, rtol=1e-9)
    tm = TransferFunctionMatrix("m", num=num, den=den, minimal=True)
    assert TransferFunctionMatrix("m", num=num, den=den).n_cont == 4   # stacked: 2 + 0 + 1 + 1 states
    assert tm.n_cont == 1     # minimal: (s+2)/((s+1)(s+2)) and 3/(s+1) share s = −1, (s+0.5)/(2s+1) = 0.5
    k = DiagonalTransferFunction("k", num=[2.0, 1.0], den=[0.05, 1.0], size=3, gain=0.5)
    y = k.evaluate(u={"u": [1.0, 2.0, 3.0]})["y"]["y"]
    assert np.allclose(y, 0.5 * 2.0 / 0.05 * np.array([1.0, 2.0, 3.0]))   # D = gain·b0/a0 at x = 0
    with pytest.raises(ParameterError, match="rows"):
        TransferFunctionMatrix("bad", num=[[[1.0]], [[1.0], [2.0]]], den=[[[1.0]], [[1.0], [1.0]]])


# -- propagation --------------------------------------------------------------------------------------
def test_To_and_So_match_hand_formulas():
    p = prop("ch3_mesh_predecessor")
    To, So = hand_To(p.omega)
    assert np.max(np.abs(p.T - To)) <= 1e-7 * np.max(np.abs(To))
    assert np.max(np.abs(p.S - So)) <= 1e-7 * np.max(np.abs(So))
    assert p.ratio_mismatch < 1e-6                                    # E_L = T_o E_(L-1) for every level (Eq 3.9)


def test_mesh_numbers_against_dense_hand_evaluation_and_thesis():
    n = prop("ch3_mesh_predecessor").numbers
    w = np.linspace(1.1, 1.5, 40001)
    To, _ = hand_To(w)
    ev, vec = np.linalg.eig(To)
    rho = np.max(np.abs(ev), axis=1)
    k = int(np.argmax(rho))
    assert n["rho_peak"] == pytest.approx(rho[k], rel=1e-8)          # dense python-control sweep
    assert n["rho_omega"] == pytest.approx(w[k], rel=1e-4)
    v = vec[k][:, np.argmax(np.abs(ev[k]))]
    v = v / np.linalg.norm(v) * np.exp(-1j * np.angle(v[np.argmax(np.abs(v))]))
    got = np.array([complex(a, b) for a, b in n["rho_vector"]])
    assert np.allclose(got, v, atol=1e-5)
    assert n["rho_peak"] == pytest.approx(1.30, rel=0.01)             # thesis Fig 3.5: peak ρ = 1.30
    assert n["rho_omega"] == pytest.approx(1.29, rel=0.03)            # thesis Fig 3.5: at 1.29 rad/s
    assert np.allclose(got, [0.30 + 0.30j, 0.90], atol=0.01)          # thesis Fig 3.5: [0.30+0.30i, 0.90]
    assert n["sigma_min_gt1_below"] == pytest.approx(2.0, rel=0.03)   # thesis §3.4.1: σ_min > 1 below 2 rad/s
    wb = np.linspace(1.9, 2.1, 20001)
    smin = np.linalg.svd(hand_To(wb)[0], compute_uv=False)[:, -1]
    assert n["sigma_min_gt1_below"] == pytest.approx(wb[np.argmax(smin < 1)], abs=2e-5)
    sv = np.linalg.svd(hand_To(w)[0], compute_uv=False)[:, 0]
    assert n["sigma_peak"] == pytest.approx(sv.max(), rel=1e-8)      # ‖T_o‖∞ from the same sweep


def test_leader_mesh_is_lambda_To():
    p = prop("ch3_mesh_leader")
    Tlp, _ = hand_To(p.omega, lam=0.5)                                # K_l = K_p = K/2 ⇒ T_lp = T_o/2 (§3.4.2)
    assert np.max(np.abs(p.T - Tlp)) <= 1e-7 * np.max(np.abs(Tlp))
    assert p.numbers["rho_peak"] == pytest.approx(0.65, rel=0.01)     # thesis Fig 3.8: 0.65
    assert p.numbers["rho_omega"] == pytest.approx(1.29, rel=0.03)    # thesis Fig 3.8: at 1.29 rad/s
    assert p.numbers["sigma_min_gt1_below"] is None


def test_mesh_t_l1_against_python_control_impulse_response():
    p = prop("ch3_mesh_predecessor")
    To = ct.minreal(ct.feedback(ct.ss(H) * ct.ss(Kw * ct.tf(np.eye(2).tolist(), np.ones((2, 2, 1)).tolist())),
                                np.eye(2)), verbose=False)
    t = np.linspace(0.0, 60.0, 120001)
    r = ct.impulse_response(To, t)
    y = np.asarray(r.outputs)                                         # (out, in, time)
    ref = max(sum(np.trapezoid(np.abs(y[i, j]), t) for j in range(2)) for i in range(2))   # induced ∞-norm
    assert p.numbers["t_l1"] == pytest.approx(ref, rel=1e-3)


# -- time domain: level sets ---------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def run(name: str):
    return mf.simulate(load(name), 30.0, seed=0)


def _lead_ux(t):
    """Eq 2.8: trapezoid, 0 → 2 m/s² over 1–3 s, held to 11 s, back to 0 at 13 s."""
    return np.interp(t, [0, 1, 3, 11, 13, 100], [0, 0, 2, 2, 0, 0])


@pytest.mark.parametrize("name,lam", [("ch3_mesh_predecessor", 1.0), ("ch3_mesh_leader", 0.5)])
def test_level_set_errors_match_python_control(name, lam):
    r = run(name)
    f = load(name).formation
    levels = {}
    for fo in f.followers:
        levels.setdefault(fo["level"], []).append(r[fo["spacing_error"]])
    for L, es in levels.items():
        for e in es[1:]:
            assert np.max(np.abs(e - es[0])) < 1e-9                   # one error per level set (§3.4.1)
    # independent: E_1 = S_lp H U (Eq 3.18), E_L = T_lp E_(L-1) (Eq 3.19), as python-control systems
    Hs = ct.ss(H)
    Ks = ct.ss(Kw * ct.tf(np.eye(2).tolist(), np.ones((2, 2, 1)).tolist()))
    HK = Hs * Ks
    So = ct.feedback(ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), np.eye(2)), HK)
    Tlp = lam * ct.feedback(HK, np.eye(2))
    G = ct.minreal(So * Hs, verbose=False)
    t = r.time
    U = np.vstack([_lead_ux(t), np.zeros_like(t)])
    E = np.asarray(ct.forced_response(G, t, U).outputs)
    for L in sorted(levels):
        if L > 1:
            E = np.asarray(ct.forced_response(Tlp, t, E).outputs)
        err = np.max(np.abs(levels[L][0] - E.T))
        assert err < 2e-4 * np.max(np.abs(E)), (L, err)               # python-control interpolates linearly
    peaks = [np.max(np.linalg.norm(levels[L][0], axis=1)) for L in sorted(levels)]
    if lam == 1.0:
        assert np.all(np.diff(peaks) > 0)                             # Fig 3.7: errors grow away from the leader
    else:
        assert np.all(np.diff(peaks) < 0)                             # Fig 3.9: errors shrink


# -- the pattern ----------------------------------------------------------------------------------------
def test_mesh_pattern_structure_and_boundaries():
    d = load("ch3_mesh_predecessor")
    f = d.formation
    assert f.kind == "mesh" and f.info["rows"] == 3 and f.info["cols"] == 3
    names = [fo["name"] for fo in f.followers]
    assert names == ["v_1_2", "v_1_3", "v_2_1", "v_2_2", "v_2_3", "v_3_1", "v_3_2", "v_3_3"]
    lv = {fo["name"]: fo["level"] for fo in f.followers}
    assert lv["v_1_2"] == 1 and lv["v_2_2"] == 2 and lv["v_3_3"] == 4      # L = i + j − 2 (Fig 3.4)
    # boundary vehicles use their one error unaveraged (§3.3): e_1j = ε^R, e_i1 = ε^C
    assert d.connections[("k_1_3", "u")] == ("eR_1_3", "e")
    assert d.connections[("k_3_1", "u")] == ("eC_3_1", "e")
    assert d.connections[("k_2_2", "u")] == ("e_2_2", "y")
    assert np.allclose(d.blocks["e_2_2"].params["weights"], [0.5, 0.5])
    assert np.allclose(d.blocks["v_2_3"].params["p0"], [10.0, -5.0])  # p_ij(0) = −(i−1)δ^C − (j−1)δ^R
    lp = load("ch3_mesh_leader")
    assert np.allclose(lp.blocks["el_3_2"].params["spacing"], [-5.0, 10.0])   # (i−1)δ^C + (j−1)δ^R (Eq 3.17)
    assert lp.blocks["k_2_2"].params["gain"] == 0.5 and lp.blocks["kl_2_2"].params["gain"] == 0.5


def test_mesh_pattern_rejects_bad_tables():
    base = open(mf.topologies.path("thesis/ch3_mesh_predecessor.toml")).read()
    with pytest.raises(TopologyError, match="row_spacing"):
        mf.load(None, text=base.replace("row_spacing = [-5.0, 0.0]", "row_spacing = 5.0"))
    with pytest.raises(TopologyError, match="direction"):
        mf.load(None, text=base.replace("direction = [1.0, 0.0]", "direction = [1.0]"))
    with pytest.raises(TopologyError, match="lambda"):
        mf.load(None, text=base.replace('kind = "mesh_predecessor"', 'kind = "mesh_leader_predecessor"\nlambda = 2'))


def test_design_procedure_gives_lambda_To():
    n = prop("ch3_mesh_predecessor").numbers
    des = st.design_lambda(Kw, n["sigma_peak"])                      # §3.5 step 2: λ < 1/‖T_o‖∞
    p = st.propagation(load("ch3_mesh_leader", (("pattern.lambda", des.lam),)))
    Tlp, _ = hand_To(p.omega, lam=des.lam)                            # §3.5 step 3: T_lp = λ T_o
    assert np.max(np.abs(p.T - Tlp)) <= 1e-7 * np.max(np.abs(Tlp))
    assert p.numbers["sigma_peak"] == pytest.approx(des.Tlp_norm, rel=1e-6) and p.numbers["sigma_peak"] < 1


@pytest.mark.slow
def test_report_figures(tmp_path):
    from meshflight.propagation import propagation_json, propagation_sections
    d = load("ch3_mesh_leader")
    secs = propagation_sections(d, propagation_json(d), str(tmp_path))
    files = [f for sct in secs for f, _ in sct.figures]
    assert {"propagation_T_S.png", "level_errors.png", "level_spectra.png"} <= set(files)
    for f in files:
        assert (tmp_path / f).stat().st_size > 10_000
