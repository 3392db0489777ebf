"""mf.trim and ``meshflight trim`` (issue 16): hover, straight flight, the rotating-frame coordinated turn."""
from __future__ import annotations

import numpy as np
import pytest

import meshflight as mf
from meshflight.cli import main
from meshflight.components.errors import AnalysisError
from meshflight.components.uav_nonlinear import YamahaR50Nonlinear, earth_state

LEADER = "thesis/ch6_uav_mesh_leader.toml"
NL = {"vehicle.type": "YamahaR50Nonlinear"}
VEHICLES = [f"v_{i}_{j}" for i in (1, 2, 3) for j in (1, 2, 3)]
CENTER = [0.0, 300.0]
OMEGA = 0.05


def consistent(d, t, tol=1e-9):
    """Every block's inputs equal the outputs that drive them, evaluated block by block (Block.evaluate)."""
    outs = {n: d.blocks[n].evaluate(t.time, xc=t[n][0], xd=t[n][1], u=_inputs(d, n, t[n][2]),
                                    theta=_theta(d.blocks[n]))["y"] for n in d.blocks}
    for (db, dp), (sb, sp) in d.connections.items():
        assert np.abs(_inputs(d, db, t[db][2])[dp] - outs[sb][sp]).max() <= tol, f"{sb}.{sp} -> {db}.{dp}"
    return outs


def _theta(b):
    return 1 if b.n_modes > 1 else 0     # Bernoulli: 1 = received


def _inputs(d, n, u):
    out, k = {}, 0
    for p, port in d.blocks[n].inputs.items():
        out[p] = u[k:k + port.size]
        k += port.size
    return out


@pytest.fixture(scope="module")
def turn(request):
    from meshflight.topologies import path
    d = mf.load(path(LEADER), overrides=dict(NL, **{"vehicle.frame_center": CENTER}))
    return d, mf.trim(d, "turn", yaw_rate=OMEGA)


def test_hover_trim_is_the_formation_at_rest(topo):
    d = mf.load(topo(LEADER), overrides=NL)
    t = mf.trim(d)
    assert t.residual <= 1e-9 and t.motion == "hover"
    for n in VEHICLES:        # at rest at its place of Eq 3.1: the initial condition
        assert np.abs(t[n][0][:11]).max() <= 1e-9
        assert np.abs(t[n][0] - d.blocks[n].initial_continuous).max() <= 1e-9
    consistent(d, t)


def test_straight_flight_trim(topo):
    d = mf.load(topo(LEADER), overrides=dict(NL, **{"reference.pole": 0.0}))
    t = mf.trim(d, "straight", speed=3.0, time=10.0)      # the command of Fig 6.3 holds 3 ft/s after t = 6 s
    assert t.residual <= 1e-9 and t.steady_residual <= 1e-9
    consistent(d, t)
    for n in VEHICLES:
        rates = d.blocks[n].evaluate(xc=t[n][0], u=_inputs(d, n, t[n][2]))["dxc"]
        assert np.abs(rates[:11]).max() <= 1e-9                          # at rest in the body
        assert np.abs(rates[11:14] - [3.0, 0.0, 0.0]).max() <= 1e-9       # moving north at 3 ft/s
        # u̇ = 0 with no pitch rate: X_u u − g a − g sin θ = 0 (Eq 6.1 with full gravity)
        x = t[n][0]
        assert -0.126 * x[0] - 32.2 * x[6] - 32.2 * np.sin(x[5]) + x[9] * x[1] - x[3] * x[8] == \
            pytest.approx(0.0, abs=1e-9)


def test_straight_flight_refusals_and_free_command(topo):
    d = mf.load(topo(LEADER), overrides=NL)
    with pytest.raises(AnalysisError, match="not steady.*'ref'"):      # F_c = 1/(s + 0.01) forgets the position
        mf.trim(d, "straight", speed=3.0, time=10.0)
    d0 = mf.load(topo(LEADER), overrides=dict(NL, **{"reference.pole": 0.0}))
    with pytest.raises(AnalysisError, match="no straight trim found"):  # the command says 3 ft/s, not 5
        mf.trim(d0, "straight", speed=5.0, time=10.0)
    t = mf.trim(d0, "straight", speed=5.0, time=10.0, free=["cmd.y"])
    assert t.residual <= 1e-9
    assert np.abs(t.signals["cmd.y"] - [0.0, 5.0, 0.0, 0.0]).max() <= 1e-9   # [ẏ ẋ ż ψ̇]


def test_fixed_output_moves_the_hover_point(topo):
    # the leader's reference held at y = 5 ft, x = 20 ft: cmd and ref drop out, the formation hovers there
    # (at hover δ = 0, so Shim's PD law needs e = 0: every vehicle at its place of Eq 3.1 relative to the reference)
    d = mf.load(topo(LEADER), overrides=NL)
    t = mf.trim(d, fix={"ref.reference": [5.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]})
    assert t.residual <= 1e-9 and "ref" not in t.residuals and "cmd" not in t.residuals
    for n in VEHICLES:
        place = d.blocks[n].initial_continuous[11:13]
        assert np.abs(t[n][0][11:13] - (place + [20.0, 5.0])).max() <= 1e-9
    with pytest.raises(AnalysisError, match="no state or port 'nope'"):
        mf.trim(d, fix={"v_1_1.nope": 0.0})


def test_turn_trim_of_the_formation(turn):
    d, t = turn
    assert t.residual <= 1e-9
    consistent(d, t)
    c = np.array(CENTER)
    for n in VEHICLES:
        x = t[n][0]
        # rigid rotation about the centre: earth-frame velocity = Ω ẑ × (p − c) (NED), so |V| = Ω |p − c|
        v_earth = earth_state(x, 0.0, CENTER)
        R = np.array(mf.components.uav_nonlinear.rotation(x[4], x[5], x[14]), float)
        v = R @ x[[0, 1, 8]]
        rel = v_earth[11:13] - c
        assert np.abs(v[:2] - OMEGA * np.array([-rel[1], rel[0]])).max() <= 1e-9
        assert abs(v[2]) <= 1e-9
        assert 0 < x[4] < 0.05        # banked into the turn (right turn, centre to the east)
    assert np.linalg.norm(d.blocks["v_1_1"].evaluate(xc=t["v_1_1"][0])["dxc"]) > 0   # sanity: not the rest state


def test_turn_trim_linearization_is_constant_in_the_rotating_frame(turn):
    d, t = turn
    # The earth-frame vehicle flying the same turn: its Jacobian is periodic along the turn, while the
    # turning-frame one, T A_e(t) T⁻¹ − Ω S (S the xy rotation generator), is the same at every time.
    n = "v_2_3"
    xf, u = t[n][0], t[n][2]
    vf = d.blocks[n]
    ve = YamahaR50Nonlinear("earth")
    Jf = [np.array(M, float) for M in vf.compiled().jac_fn(0.0, xf, np.zeros(0), u, 0)]
    A_rot = []
    A_e = []
    for tk in (4.0, 23.0):
        chi = OMEGA * tk
        xe = earth_state(xf, chi, CENTER)
        ue = u.copy()
        ue[-1] = 0.0                                             # the earth frame does not turn
        rates = ve.evaluate(xc=xe, u=_inputs(d, n, ue))["dxc"]
        # xe(t) is the steady turn: position on the circle, heading advancing at Ω
        rel = xe[11:13] - np.array(CENTER)
        assert np.abs(rates[11:13] - OMEGA * np.array([-rel[1], rel[0]])).max() <= 1e-9
        assert rates[14] == pytest.approx(OMEGA, abs=1e-9) and np.abs(rates[:11]).max() <= 1e-9
        Je = np.array(ve.compiled().jac_fn(0.0, xe, np.zeros(0), ue, 0)[0], float)
        T = np.eye(15)
        T[11:13, 11:13] = [[np.cos(chi), np.sin(chi)], [-np.sin(chi), np.cos(chi)]]
        S = np.zeros((15, 15))
        S[11, 12], S[12, 11] = 1.0, -1.0                        # −Ω S: ẋ += Ω y, ẏ −= Ω x
        A_e.append(Je)
        A_rot.append(T @ Je @ T.T + OMEGA * S)
    assert np.abs(A_e[0] - A_e[1]).max() > 1.0                  # periodic in the earth frame
    for A in A_rot:
        assert np.abs(A - Jf[0]).max() <= 1e-9
    # the whole formation: the MJLS at the turn trim (time-invariant) is second-moment stable at p = 0.2
    m = mf.linearize(mf.load(d.source, overrides=dict(NL, **{"vehicle.frame_center": CENTER, "channel.p": 0.2})),
                     op=t)
    stable, radius = mf.solvers.sms(m)
    assert stable and radius < 1


def test_turn_refused_outside_the_validity_range(turn):
    d, _ = turn
    with pytest.raises(AnalysisError, match="validity range of block 'v_.*body_velocity"):
        mf.trim(d, "turn", yaw_rate=0.2)         # 0.2 rad/s × 300 ft = 60 ft/s > max_speed 30 ft/s


def test_turn_needs_a_turning_frame(topo):
    with pytest.raises(AnalysisError, match="turning frame"):
        mf.trim(mf.load(topo(LEADER)), "turn", yaw_rate=0.05)
    with pytest.raises(AnalysisError, match="unknown motion"):
        mf.trim(mf.load(topo(LEADER)), "loop")


def test_cli_trim(topo, capsys):
    assert main(["trim", str(topo(LEADER)), "--set", "vehicle.type=YamahaR50Nonlinear",
                 "--set", "vehicle.frame_center=[0,300]", "--motion", "turn", "--yaw-rate", "0.05", "--json"]) == 0
    import json
    doc = json.loads(capsys.readouterr().out)
    assert doc["motion"] == "turn" and doc["residual"] <= 1e-9
    assert doc["vehicles"]["v_1_1"]["speed"] == pytest.approx(OMEGA * 300.0, rel=0.02)
    assert main(["trim", str(topo(LEADER)), "--motion", "turn", "--yaw-rate", "0.05"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "turning frame" in err
