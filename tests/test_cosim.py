"""Co-simulation of the Chapter 2 platoons against independent computations and the thesis."""
from __future__ import annotations

import json
import subprocess
import sys

import control as ct
import numpy as np
import pytest

import meshflight as mf
from meshflight.components import Step
from meshflight.topologies import path

S_ = ct.tf("s")
H = 1 / (S_ ** 2 * (0.1 * S_ + 1))           # Eq 2.6
K1 = (2 * S_ + 1) / (0.05 * S_ + 1)          # Eq 2.7
K2 = (2 * S_ + 2) / (0.05 * S_ + 1)          # Fig 2.13


def lead_accel(t):
    """Eq 2.8 in the time domain: a 2 m/s^2 trapezoid between 1 s and 13 s."""
    return np.interp(t, [0, 1, 3, 11, 13, 1e9], [0, 0, 2, 2, 0, 0])


@pytest.fixture(scope="module")
def predecessor_run():
    return mf.simulate(mf.load(path("thesis/ch2_predecessor.toml")), 40.0)


def test_e1_equals_S_times_X0(predecessor_run):
    # Eq 2.3: E1 = S X0 with X0 = H U0, computed independently by python-control
    r = predecessor_run
    S = 1 / (1 + H * K1)
    _, e1 = ct.forced_response(S * H, r.time, lead_accel(r.time))
    err = np.max(np.abs(r["e1.e"] - e1)) / np.max(np.abs(e1))
    assert err < 1e-3, err


@pytest.mark.parametrize("i", [2, 3, 4, 5])
def test_errors_propagate_through_T(predecessor_run, i):
    # Eq 2.4: E_i = T E_{i-1}, T = HK/(1+HK): the whole string by python-control
    r = predecessor_run
    L = H * K1
    G = (1 / (1 + L)) * H * (L / (1 + L)) ** (i - 1)
    _, e = ct.forced_response(ct.minreal(G, verbose=False), r.time, lead_accel(r.time))
    assert np.max(np.abs(r[f"e{i}.e"] - e)) / np.max(np.abs(e)) < 1e-3


@pytest.mark.parametrize("topo,ratio", [("thesis/ch2_predecessor.toml", 1.10),      # Fig 2.6
                                        ("thesis/ch2_predecessor_k2.toml", 1.18)])  # Fig 2.14
def test_peak_error_ratio_car5_over_car4(topo, ratio):
    f = mf.simulate(mf.load(path(topo)), 40.0).followers()
    assert f[-1]["peak_spacing_error"] / f[-2]["peak_spacing_error"] == pytest.approx(ratio, abs=0.01)


def test_leader_predecessor_attenuates_errors(predecessor_run):
    # Fig 2.8: e1, u1 equal those of Fig 2.6 (same law for the first follower); errors then shrink
    # down the chain, while the control effort grows but stays bounded (Eq 2.16, ||T_lp|| < 1).
    r = mf.simulate(mf.load(path("thesis/ch2_leader_predecessor.toml")), 40.0)
    np.testing.assert_allclose(r["e1.e"], predecessor_run["e1.e"], atol=1e-9)
    np.testing.assert_allclose(r["u1.y"], predecessor_run["k1.y"], atol=1e-8)
    peaks = [f["peak_spacing_error"] for f in r.followers()]
    assert all(b < a for a, b in zip(peaks, peaks[1:])), peaks
    # successive peaks shrink by at least ||T_lp||_inf = 0.605 is not guaranteed; by ||t_lp||_1 they are bounded:
    # independent check of e5 with python-control, E5 = T_lp^4 S_lp X0 (Eqs 2.14, 2.15)
    Kp = Kl = K1 / 2
    Slp = 1 / (1 + H * (Kp + Kl))
    Tlp = H * Kp * Slp
    _, e5 = ct.forced_response(ct.minreal(Slp * H * Tlp ** 4, verbose=False), r.time, lead_accel(r.time))
    assert np.max(np.abs(r["e5.e"] - e5)) < 1e-3 * np.max(np.abs(e5))
    u = [f["peak_control"] for f in r.followers()]
    assert max(u) < 1.2 * u[0]


@pytest.mark.parametrize("topo,dc", [("thesis/ch2_bidirectional.toml", -1.0),            # Theorem 2.3: e_i = -1/K_f(0)
                                     ("thesis/ch2_bidirectional_integral.toml", 0.0)])   # Fig 2.12 right: DC gain 0
def test_bidirectional_steady_state_under_constant_disturbance(topo, dc):
    # A unit disturbance on the last car is transferred to every spacing error: e_i = -d_N / K_f(0) (proof of
    # Theorem 2.3, K_f(0) = 1); with an integrator in K_f the steady-state errors vanish.
    d = mf.load(path(topo))
    d.add(Step("dist", t_step=20.0, final=1.0, unit="m/s2"))
    d.connect("dist.y", "v5.disturbance")
    r = mf.simulate(d, 400.0)
    end = r.time > 390
    lead = mf.simulate(mf.load(path(topo)), 400.0)   # same run without the disturbance
    for i in range(1, 6):
        shift = r[f"e{i}.e"][end] - lead[f"e{i}.e"][end]
        assert np.max(np.abs(shift - dc)) < 2e-3, (i, shift[-1])


def test_runs_are_deterministic_and_seeded():
    d = mf.load(path("examples/platoon_leader_lossy.toml"))
    a = mf.simulate(d, 10.0, seed=3)
    b = mf.simulate(d, 10.0, seed=3)
    c = mf.simulate(d, 10.0, seed=4)
    np.testing.assert_array_equal(a["e5.e"], b["e5.e"])
    np.testing.assert_array_equal(a.modes["ch"], b.modes["ch"])
    assert not np.array_equal(a.modes["ch"], c.modes["ch"])
    # the realised theta sequence is recorded, and its loss rate is the channel's p = 0.2 (binomial, 101 draws)
    th = a.modes["ch"]
    assert th.shape == a.time.shape
    assert abs((th == 0).mean() - 0.2) < 4 * np.sqrt(0.2 * 0.8 / th.size)


def test_blockwise_method_converges_to_exact():
    # Gauss-Seidel stepping of each block with its inputs held is first order in h
    d = mf.load(path("thesis/ch2_predecessor.toml"), overrides={"sample_time": 0.001})
    ex = mf.simulate(mf.load(path("thesis/ch2_predecessor.toml")), 40.0)
    bw = mf.simulate(d, 40.0, method="blockwise", record=["e5.e"])
    assert np.max(np.abs(bw["e5.e"][::10] - ex["e5.e"])) < 0.03 * np.max(np.abs(ex["e5.e"]))


def test_set_override_changes_the_run():
    base = mf.simulate(mf.load(path("thesis/ch2_predecessor.toml")), 20.0)
    slow = mf.simulate(mf.load(path("thesis/ch2_predecessor.toml"), overrides={"vehicle.tau": 0.2}), 20.0)
    assert np.max(np.abs(base["e1.e"] - slow["e1.e"])) > 1e-2
    # independent: e1 with tau = 0.2 from python-control
    H2 = 1 / (S_ ** 2 * (0.2 * S_ + 1))
    _, e1 = ct.forced_response((1 / (1 + H2 * K1)) * H2, slow.time, lead_accel(slow.time))
    assert np.max(np.abs(slow["e1.e"] - e1)) < 1e-6


def test_cli_run_json_matches_api():
    out = subprocess.run([sys.executable, "-m", "meshflight.cli", "run", path("thesis/ch2_predecessor.toml"),
                          "--t-final", "40", "--json"], capture_output=True, text=True, check=True)
    doc = json.loads(out.stdout)
    assert doc["steps"] == 4000 and doc["t_final"] == 40.0
    assert [f["name"] for f in doc["followers"]] == ["v1", "v2", "v3", "v4", "v5"]
    api = mf.simulate(mf.load(path("thesis/ch2_predecessor.toml")), 40.0).followers()
    assert doc["followers"][4]["peak_spacing_error"] == pytest.approx(api[4]["peak_spacing_error"], rel=1e-12)


def _platoon_by_hand(t_final: float, h: float = 0.01):
    """The blockwise master's semantics written out for ch2_predecessor.toml (Eqs 2.2, 2.6-2.8).

    Vehicles H(s) = 1/(s²(0.1s+1)) and controllers K1 = (2s+1)/(0.05s+1) = 40 - 780/(s+20), each
    discretized alone with its input held (scipy's ZOH); at t_k every output is evaluated in
    feedthrough order (positions, e_i = p_{i-1} - p_i - 5, u_i = K1 e_i), then every state advanced.
    """
    from scipy.signal import cont2discrete
    Pv, Gv, *_ = cont2discrete((np.array([[0, 1, 0], [0, 0, 1], [0, 0, -10.0]]), np.array([[0], [0], [10.0]]),
                                np.eye(3), np.zeros((3, 1))), h, method="zoh")
    Pk, Gk, *_ = cont2discrete((np.array([[-20.0]]), np.array([[1.0]]), np.array([[-780.0]]), np.array([[40.0]])),
                               h, method="zoh")
    xv = np.array([[-5.0 * i, 0, 0] for i in range(6)])     # x0 = -i δ, at rest
    xk = np.zeros(5)
    steps = round(t_final / h)
    e, u = np.zeros((steps + 1, 5)), np.zeros((steps + 1, 5))
    for k in range(steps + 1):
        e[k] = xv[:-1, 0] - xv[1:, 0] - 5.0
        u[k] = -780.0 * xk + 40.0 * e[k]
        a = np.concatenate([[lead_accel(k * h)], u[k]])
        xk = Pk[0, 0] * xk + Gk[0, 0] * e[k]
        xv = xv @ Pv.T + a[:, None] * Gv[:, 0]
    return e, u


def test_blockwise_master_equals_the_platoon_stepped_by_hand():
    r = mf.simulate(mf.load(path("thesis/ch2_predecessor.toml")), 20.0, method="blockwise")
    e, u = _platoon_by_hand(20.0)
    for i in range(5):
        assert np.max(np.abs(r[f"e{i + 1}.e"] - e[:, i])) < 1e-10 * np.max(np.abs(e[:, i]))
        assert np.max(np.abs(r[f"k{i + 1}.y"] - u[:, i])) < 1e-10 * np.max(np.abs(u[:, i]))


def _without_linear_step(monkeypatch):
    import meshflight.solvers.cosim as cosim
    monkeypatch.setattr(cosim, "linear_step", lambda eng, steps: None)


@pytest.mark.parametrize("method", ["blockwise", "exact"])
@pytest.mark.parametrize("topo", ["thesis/ch2_bidirectional.toml", "thesis/ch2_leader_predecessor.toml",
                                  "thesis/ch3_mesh_leader.toml", "thesis/ch6_uav_mesh_predecessor.toml"])
def test_linear_step_agrees_with_the_batches(monkeypatch, topo, method):
    # An all-affine diagram is stepped by a few sparse products (solvers/_cosim_linear.py); the reference is
    # the same master evaluating batch by batch (and the exact LTI set by its own Φ, Γ): equal to rounding
    # (spacing errors are differences of ~300 m positions, then times gains of 40), every signal.
    def run():
        d = mf.load(path(topo))
        car = next(b for b in d.blocks.values() if "disturbance" in b.inputs)
        port = car.inputs["disturbance"]
        d.add(Step("dist", t_step=2.0, final=0.5, direction=[1.0] * port.size, unit=port.unit))   # fed through Γ
        d.connect("dist.y", f"{car.name}.disturbance")
        return mf.simulate(d, 15.0, method=method)
    fast = run()
    _without_linear_step(monkeypatch)
    ref = run()
    assert fast.names == ref.names
    for n in ref.names:
        scale = max(np.max(np.abs(ref[n])), 1.0)
        assert np.max(np.abs(fast[n] - ref[n])) < 1e-10 * scale, n


@pytest.mark.parametrize("method", ["blockwise", "exact"])
def test_linear_step_with_discrete_blocks_agrees_with_the_batches(monkeypatch, method):
    # Discrete states in the step matrix, and (exact method) signals held over the step into the LTI set:
    # a 2-step DelayChannel from k3 and a DiscreteStateSpace on e2 (with feedthrough) disturb cars 5 and 4.
    from meshflight.components import DelayChannel, DiscreteStateSpace

    def run():
        d = mf.load(path("thesis/ch2_predecessor.toml"))
        d.add(DelayChannel("dl", steps=2, unit="m/s2"))
        d.connect("k3.y", "dl.u")
        d.connect("dl.y", "v5.disturbance")
        d.add(DiscreteStateSpace("obs", A=[[0.9, 0.1], [0, 0.8]], B=[[0], [1.0]], C=[[0.1, 0.05]], D=[[0.03]],
                                 input_unit="m", output_unit="m/s2"))
        d.connect("e2.e", "obs.u")
        d.connect("obs.y", "v4.disturbance")
        return mf.simulate(d, 30.0, method=method)
    fast = run()
    _without_linear_step(monkeypatch)
    ref = run()
    assert np.max(np.abs(ref["obs.y"])) > 1.0 and np.max(np.abs(ref["dl.y"])) > 1.0
    for n in ref.names:
        assert np.max(np.abs(fast[n] - ref[n])) < 1e-10 * max(np.max(np.abs(ref[n])), 1.0), n


@pytest.mark.parametrize("method", ["blockwise", "exact"])
def test_linear_step_reports_a_diverging_signal_like_the_batches(monkeypatch, method):
    # K with a pole at +1000/s grows ~e^10 per step.  Blockwise, the equilibrium stays exactly zero until the
    # leader moves (t = 1 s) and both evaluations name the same signal at the same instant.  The exact
    # closed-loop Φ leaves rounding at the equilibrium, which diverges before; the instant agrees, the first of
    # the overflowing states depends on the order of the sums.
    d = lambda: mf.load(path("thesis/ch2_predecessor.toml"), overrides={"controller.den": [-0.001, 1.0]})
    msgs = []
    for patch in (False, True):
        if patch:
            _without_linear_step(monkeypatch)
        with np.errstate(over="ignore", invalid="ignore"), \
                pytest.raises(mf.errors.SimulationError, match="became non-finite at t = ") as err:
            mf.simulate(d(), 5.0, method=method)
        msgs.append(str(err.value))
    if method == "blockwise":
        assert msgs[0] == msgs[1] and "'k1.y' became non-finite at t = 1.75 s" in msgs[0]
    else:
        assert msgs[0].split(" at t = ")[1] == msgs[1].split(" at t = ")[1]


def test_linear_step_is_used_only_for_affine_diagrams():
    # channels are switched rows of the sparse step (one matrix per mode, picked per run), so the
    # channel diagram of ch5 steps there too; a batch that is not affine sends the diagram to the batches
    from meshflight.solvers._cosim_linear import linear_step
    from meshflight.solvers.cosim import _Engine
    for topo, method, used, nonaffine in [("thesis/ch2_predecessor.toml", "blockwise", True, False),
                                          ("thesis/ch2_predecessor.toml", "exact", True, False),
                                          ("thesis/ch5_second_order.toml", "blockwise", True, False),
                                          ("thesis/ch5_second_order.toml", "blockwise", False, True)]:
        eng = _Engine(mf.load(path(topo)), None, method)
        for g in eng.groups:
            g.tabulate(eng.h, 12)
        if nonaffine:
            next(g for g in eng.groups if g.affine).affine = False
        assert (linear_step(eng, 10) is not None) == used, topo
