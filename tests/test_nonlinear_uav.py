"""The rigid-body Yamaha R-50 (issue 16): one vehicle with the hover model, rigid-body terms, turning frame,
and the nonlinear formation against its linear predictions."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import meshflight as mf
from meshflight import nonlinear_check as nc
from meshflight.components.errors import ParameterError
from meshflight.components.uav import YamahaR50, r50_augmented
from meshflight.components.uav_nonlinear import YamahaR50Nonlinear, earth_state, rotation

G = 32.2   # ft/s², Eq 6.1
LEADER = "thesis/ch6_uav_mesh_leader.toml"
PREDECESSOR = "thesis/ch6_uav_mesh_predecessor.toml"


def jacobians(block, xc, u):
    J = [np.array(M, float) for M in block.compiled().jac_fn(0.0, xc, np.zeros(0), u, 0)]
    return J[0], J[2], J[6], J[8]


def test_hover_linearization_equals_the_hover_model():
    # Eq 6.2 with the errata of thesis-targets.md (r50_augmented; tests/test_uav.py checks it against the print)
    A, B = r50_augmented()
    nl, lin = YamahaR50Nonlinear("v"), YamahaR50("h")
    Ac, Bc, Cc, D = jacobians(nl, np.zeros(15), np.zeros(9))
    assert np.abs(Ac - A).max() <= 1e-9
    assert np.abs(Bc[:, :4] - B).max() <= 1e-9 and np.abs(Bc[:, 4:8] - B).max() <= 1e-9   # delta, disturbance
    L = lin.compiled().affine(0)
    assert np.abs(Cc - L["Cc"]).max() <= 1e-9 and np.abs(D[:, :8] - L["D"]).max() <= 1e-9


@pytest.mark.parametrize("name", [LEADER, PREDECESSOR])
def test_the_ch6_formations_swap_the_vehicle(topo, name):
    # --set vehicle.type=YamahaR50Nonlinear: the formation's linearization at hover is the hover model's
    lin = mf.linearize(mf.load(topo(name)), reduce=False)
    nl = mf.linearize(mf.load(topo(name), overrides={"vehicle.type": "YamahaR50Nonlinear"}), reduce=False)
    assert nl.n_states == lin.n_states and nl.n_modes == lin.n_modes
    for a, b in zip(lin.A + lin.B + lin.C + lin.D, nl.A + nl.B + nl.C + nl.D):
        assert np.abs(a - b).max() <= 1e-9


def test_rigid_body_terms_against_closed_forms():
    v = YamahaR50Nonlinear("v")
    phi, theta, psi = 0.3, -0.2, 0.7
    uvw = np.array([4.0, -1.5, 0.8])
    p, q, r = 0.05, -0.03, 0.1
    x = np.zeros(15)
    x[[0, 1, 8]], x[[2, 3, 9]], x[4], x[5], x[14] = uvw, [p, q, r], phi, theta, psi
    dx = v.evaluate(xc=x, u={"delta": np.zeros(4)})["dxc"]
    # position: body → NED through the ZYX Euler rotation (scipy's, an independent implementation)
    R = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()
    assert np.abs(dx[11:14] - R @ uvw).max() <= 1e-12
    assert np.abs(np.array(rotation(phi, theta, psi), float) - R).max() <= 1e-12
    # Euler-angle rates of the ZYX sequence (closed form)
    assert dx[4] == pytest.approx(p + np.tan(theta) * (q * np.sin(phi) + r * np.cos(phi)), abs=1e-12)
    assert dx[5] == pytest.approx(q * np.cos(phi) - r * np.sin(phi), abs=1e-12)
    assert dx[14] == pytest.approx((q * np.sin(phi) + r * np.cos(phi)) / np.cos(theta), abs=1e-12)
    # translational: identified X_u, Y_v (Eq 6.1), full gravity, Coriolis r v − q w etc.
    u_, v_, w_ = uvw
    assert dx[0] == pytest.approx(-0.126 * u_ - G * np.sin(theta) + r * v_ - q * w_, abs=1e-12)
    assert dx[1] == pytest.approx(-0.425 * v_ + G * np.sin(phi) * np.cos(theta) + p * w_ - r * u_, abs=1e-12)
    assert dx[8] == pytest.approx(-0.760 * w_ + 8.423 * r + G * (np.cos(phi) * np.cos(theta) - 1) + q * u_ - p * v_,
                                  abs=1e-12)


def test_turning_frame_is_the_earth_frame_seen_rotating():
    # a state and its rates in a frame turning at Ω equal the earth-frame ones rotated, minus Ω ẑ × (p − c)
    c = [10.0, 200.0]
    v_f = YamahaR50Nonlinear("f", frame_center=c)
    v_e = YamahaR50Nonlinear("e")
    rng = np.random.default_rng(3)
    x_f = rng.normal(0, 0.1, 15)
    x_f[11:14] = [5.0, -3.0, 1.0]
    omega, chi = 0.07, 0.9
    x_e = earth_state(x_f, chi, c)
    d_f = v_f.evaluate(xc=x_f, u={"delta": np.zeros(4), "frame_rate": omega})["dxc"]
    d_e = v_e.evaluate(xc=x_e, u={"delta": np.zeros(4)})["dxc"]
    Rz = np.array([[np.cos(chi), -np.sin(chi)], [np.sin(chi), np.cos(chi)]])
    rel = x_f[11:13] - np.array(c)
    expected = Rz.T @ d_e[11:13] - omega * np.array([-rel[1], rel[0]])
    assert np.abs(d_f[11:13] - expected).max() <= 1e-12
    assert d_f[14] == pytest.approx(d_e[14] - omega, abs=1e-12)
    assert np.abs(d_f[:11] - d_e[:11]).max() <= 1e-12


def test_parameters_are_checked():
    with pytest.raises(ParameterError, match="frame_center"):
        YamahaR50Nonlinear("v", frame_center=[1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match="max_tilt"):
        YamahaR50Nonlinear("v", max_tilt=0.0)
    with pytest.raises(ParameterError, match="integrator"):
        YamahaR50Nonlinear("v", integrator="euler")


def test_rk4_stepping_matches_cvodes(topo):
    # the batched RK4 of the nonlinear check against the master's CVODES (tolerances 1e-10), thesis manoeuvre
    ov = {"channel.p": 0.2}
    runs = {}
    for integ in ("rk4", "cvodes"):
        d = nc._diagram(topo(LEADER), "hover", 1.0, True, dict(ov, **{"vehicle.integrator": integ}))
        refs = nc._followers(d)
        runs[integ] = _series(mf.simulate(d, 30.0, seed=0, record=refs), refs)
    assert np.abs(runs["rk4"] - runs["cvodes"]).max() <= 1e-6 * np.abs(runs["cvodes"]).max()   # 2e-8 measured


def _series(r, refs):
    return np.hstack([np.atleast_2d(r[ref]) for ref in refs])


def test_nonlinear_and_linear_runs_agree_at_one_percent_amplitude(topo):
    # the thesis' manoeuvre (Fig 6.6/6.7) at 1 % of its amplitude, leader packets lost at p = 0.2
    ov = {"channel.p": 0.2}
    dn = nc._diagram(topo(LEADER), "hover", 0.01, True, ov)
    dl = nc._diagram(topo(LEADER), "hover", 0.01, False, ov)
    refs = nc._followers(dn)
    rn = mf.simulate(dn, 30.0, seed=0, record=refs)
    rl = mf.simulate(dl, 30.0, seed=0, record=refs)
    assert np.array_equal(rn.modes["leader_link"], rl.modes["leader_link"])
    assert 0.2 * 301 * 0.5 < (rn.modes["leader_link"] == 0).sum() < 0.2 * 301 * 1.5
    en, el = _series(rn, refs), _series(rl, refs)
    assert np.abs(el).max() > 0.05                    # 1 % of a ~10 ft peak
    assert np.abs(en - el).max() <= 0.01 * np.abs(el).max()


def test_turn_at_one_percent_agrees_with_the_rotating_frame_linearization(topo):
    # the 90° turn at 1 % of its yaw rate: rigid body vs the MJLS of the rotating frame on the same losses
    ov = {"channel.p": 0.2}
    d = nc._diagram(topo(LEADER), "turn", 0.01, True, ov)
    refs = nc._followers(d)
    r = mf.simulate(d, 30.0, seed=0, record=refs + ["turn.y"])
    m, residual = nc._linear_model(nc._diagram(topo(LEADER), "turn", 1.0, True, ov), ["turn.y"], refs)
    assert residual <= 1e-9
    z = nc.mjls_run(m, 0.01 * np.array([[nc._table(k * 0.1, [0, 1, 3], [0, 0, nc.TURN_RATE])] for k in range(301)]),
                    r.modes["leader_link"])
    e = _series(r, refs)
    assert np.abs(e).max() > 0.03
    assert np.abs(z - e).max() <= 0.01 * np.abs(e).max()


def test_turn_check_hover_model_fails_rotating_frame_holds(topo):
    res = nc.check_manoeuvre(topo(LEADER), "turn", amplitudes=(1.0,), rms=False)
    row = res["rows"][0]
    assert row["hover model"] == 0.0 and row["hover model deviation"] == 1.0
    assert row["nonlinear"] > 1.0                                         # ft: a 90° turn moves the errors
    assert row["rotating-frame linearization deviation"] < 0.05          # 1.7 % measured
    assert res["parting"]["hover model"] == 1.0
    assert res["parting"]["rotating-frame linearization"] is None       # within 10 % on this grid


def test_earth_axis_turn_diverges_where_the_hover_model_stays_bounded(topo):
    # 90° of heading while flying north at 3 ft/s with the errors of Eqs 6.5–6.6 in earth axes: Shim's gains act
    # through the heading rotation; the hover model (ψ decoupled from x, y) sees a bounded manoeuvre
    ov = {"channel.p": 0.2}
    refs = nc._followers(nc._diagram(topo(LEADER), "earth_turn", 1.0, False, ov))
    lin = mf.simulate(nc._diagram(topo(LEADER), "earth_turn", 1.0, False, ov), 30.0, seed=0, record=refs)
    assert nc.peak(lin, refs) < 20.0                                     # 11.4 ft measured
    with pytest.raises(mf.errors.SimulationError, match="non-finite"):
        mf.simulate(nc._diagram(topo(LEADER), "earth_turn", 1.0, True, ov), 30.0, seed=0, record=refs)
    small = mf.simulate(nc._diagram(topo(LEADER), "earth_turn", 0.01, True, ov), 30.0, seed=0, record=refs)
    assert abs(nc.peak(small, refs) / (0.01 * nc.peak(lin, refs)) - 1) < 0.01   # 0.17 % at 1 %


def test_parting_amplitude_is_log_interpolated():
    rows = [{"amplitude": 1.0, "status": "ok", "m deviation": 0.05},
            {"amplitude": 4.0, "status": "ok", "m deviation": 0.15}]
    # deviation 0.10 halfway between 0.05 and 0.15, in log amplitude: √(1·4) = 2
    assert nc.parting(rows, "m") == pytest.approx(2.0)
    assert nc.parting(rows[:1], "m") is None
    assert nc.parting(rows[:1] + [{"amplitude": 4.0, "status": "diverged"}], "m") == 1.0


def test_nonlinear_check_refuses_other_formations(topo):
    from meshflight.nonlinear_report import nonlinear_sections
    with pytest.raises(mf.errors.AnalysisError, match="R-50 helicopters.*'predecessor'"):
        nonlinear_sections(str(topo("thesis/ch2_predecessor.toml")))


def test_predecessor_formation_without_channel(topo):
    # no leader broadcast: no loss probability is set, the check still runs (hover model within 1 % at 1 %)
    res = nc.check_manoeuvre(topo(PREDECESSOR), "hover", amplitudes=(0.01,), rms=False)
    assert res["loss_probability"] == 0.0
    assert res["rows"][0]["hover model deviation"] < 0.01


@pytest.mark.slow
def test_analyze_nonlinear_check_report(topo, tmp_path, capsys):
    from meshflight.cli import main
    out = tmp_path / "rep"
    assert main(["analyze", str(topo(LEADER)), "--nonlinear-check", "--report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "nonlinear check" in text and "turn" in text and "straight" in text
    import json
    doc = json.loads((out / "report.json").read_text())
    sec = doc["nonlinear_check"]
    assert set(sec["manoeuvres"]) == {"hover", "straight", "turn", "earth_turn"}
    # docs/nonlinear.md: the hover model parts by 10 % at 2.85× the thesis' manoeuvre, the rotating frame at 3.91×
    assert sec["manoeuvres"]["hover"]["parting"]["hover model"] == pytest.approx(2.85, rel=0.01)
    assert sec["manoeuvres"]["turn"]["parting"]["rotating-frame linearization"] == pytest.approx(3.91, rel=0.01)
    assert (out / "nonlinear_deviation.png").exists() and (out / "hover.mcap").exists()
