"""Synthesis from topologies with an open controller slot, and the synthesized controller as a block."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import meshflight as mf
from meshflight.solvers import hinf_norm, sms
from meshflight.solvers.plant import generalized_plant
from meshflight.solvers.synthesis import hinf_synthesis
from meshflight.solvers.thesis_examples import second_order_example, vehicle_following_example
from meshflight.topologies import path

SECOND = path("thesis/ch5_second_order.toml")


@pytest.mark.parametrize("p", [0.0, 0.1])
def test_plant_from_topology_equals_the_thesis_plant(p):
    # §5.7.1 built by hand (solvers.thesis_examples) vs extracted from the diagram by the linearizer
    a, b = generalized_plant(mf.load(SECOND), p), second_order_example(p)
    for name in ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21"):
        for i in range(2):
            np.testing.assert_allclose(getattr(a, name)[i], getattr(b, name)[i], atol=1e-14)
    np.testing.assert_allclose(a.P, [p, 1 - p])


@pytest.mark.parametrize("T", [0.1, 0.02])
def test_vehicle_following_plant_from_topology_equals_eq_5_19(T):
    # §5.7.2: the topology's plant (the co-simulation's ZOH) against Eq 5.19 built by hand with the
    # same discretization, per mode, as transfer functions from [w; u] to [z; y] (state bases may differ)
    import control as ct
    a = generalized_plant(mf.load(path("thesis/ch5_vehicle_following.toml"), overrides={"sample_time": T}), 0.3)
    b = vehicle_following_example(0.3, T, discretization="zoh")
    np.testing.assert_allclose(a.P, b.P)
    for i in range(2):
        sa, sb = (ct.ss(q.A[i], np.hstack([q.B1[i], q.B2[i]]), np.vstack([q.C1[i], q.C2[i]]),
                        np.block([[q.D11[i], q.D12[i]], [q.D21[i], np.zeros((q.ny, q.nu))]]), T)
                  for q in (a, b))
        for w in (0.05, 1.0, 10.0):
            z = np.exp(1j * w * T)
            np.testing.assert_allclose(sa(z), sb(z), rtol=1e-7, atol=1e-10)


def test_synthesize_cli_json_and_controller_topology(tmp_path):
    out = tmp_path / "ctrl.toml"
    res = subprocess.run([sys.executable, "-m", "meshflight.cli", "synthesize", SECOND, "--loss", "0:0.1:3",
                          "-o", str(out), "--json"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)["synthesis"]
    assert [r["p"] for r in rows] == [0.0, 0.05, 0.1]
    assert all(r["verified"] and r["status"] == "success" for r in rows)
    # γ(0) = 11.52 and γ(0.1)/γ(0) = 2.25 from the hand-built plant (solvers.thesis_examples, tests/test_synthesis.py)
    assert rows[0]["gamma"] == pytest.approx(11.524, rel=2e-3)
    assert rows[2]["normalized"] == pytest.approx(2.247, rel=1e-2)
    for r in rows:
        assert abs(r["closed_loop_gamma"] - r["gamma"]) <= 1e-3 * r["gamma"]
    # the written topology closes the slot with an MJLSController reading the channel's mode
    d = mf.load(str(out), overrides={"plant.x0": [1.0, -1.0]})
    assert d.blocks["controller"].type_name == "MJLSController" and d.blocks["controller"].mode_of == "ch"
    assert d.blocks["ch"].params["p"] == pytest.approx(0.1)
    # its linearization is the closed loop of Eq 5.11: SMS, and its H∞ norm is the synthesized γ
    m = mf.linearize(d, reduce=False)
    assert sms(m)[0]
    assert hinf_norm(m) == pytest.approx(rows[2]["gamma"], rel=2e-3)


def test_synthesized_controller_keeps_the_state_bounded_under_losses(tmp_path):
    # co-simulation with real Bernoulli losses: the MJLS is SMS, so E|x(k)|^2 -> 0; check the sample
    # mean over 40 seeds decays like the MJLS second moment predicts (bounded, and small at the end)
    r = hinf_synthesis(second_order_example(0.1))
    assert r.status == "success"
    out = tmp_path / "ctrl.toml"
    from meshflight.synthesize_cmd import controller_topology
    controller_topology(mf.load(SECOND), r, str(out), 0.1)
    d = mf.load(str(out), overrides={"plant.x0": [1.0, -1.0]})
    peaks, finals = [], []
    for seed in range(40):
        run = mf.simulate(d, 60.0, seed=seed, record=["plant.y"])
        x = run["plant.y"]
        peaks.append(np.max(np.abs(x)))
        finals.append(np.sum(x[-1] ** 2))
    m = mf.linearize(d, reduce=False)
    stable, radius = sms(m)
    assert stable and radius < 1
    assert max(peaks) < 50 and np.mean(finals) < 1e-3


def test_missing_slot_and_d22_errors(tmp_path):
    with pytest.raises(mf.MeshflightError, match=r"\[synthesis\]"):
        generalized_plant(mf.load(path("examples/platoon_leader_lossy.toml")))
    text = open(SECOND).read().replace('controls = ["control.u"]', 'controls = ["nothing.u"]')
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(mf.MeshflightError, match="not an input port"):
        mf.load(str(p))
    # a measurement that reads the control directly: D22 != 0
    text = open(SECOND).read().replace('measurements = ["ch.y"]', 'measurements = ["ch.y", "control.y"]')
    p.write_text(text)
    with pytest.raises(mf.MeshflightError, match="D22"):
        generalized_plant(mf.load(str(p)), 0.1)


def test_vehicle_following_controller_cosimulated_with_losses(tmp_path):
    # issue 5 acceptance, §5.7.2 from the topology (ZOH at T = 0.1 s, leader poles at s = -0.1):
    # synthesize at p = 0.3, check the closed loop is SMS (Theorem 5.2 via sms) and that the
    # co-simulated spacing error stays bounded and decays under random Bernoulli losses (≈ 15 s)
    d = mf.load(path("thesis/ch5_vehicle_following.toml"))
    r = hinf_synthesis(generalized_plant(d, 0.3))
    assert r.status == "success" and r.verified
    from meshflight.synthesize_cmd import controller_topology
    out = tmp_path / "follow.toml"
    controller_topology(d, r, str(out), 0.3)
    closed = mf.load(str(out), overrides={"v2.x0": -2.0})   # start 2 m behind: e(0) = 2 m
    assert sms(mf.linearize(closed))[0]
    for seed in range(5):
        run = mf.simulate(closed, 60.0, seed=seed, record=["e.e"])
        e = run["e.e"]
        lost = np.mean(run["ch.theta"] == 0)
        assert 0.2 < lost < 0.4                              # Bernoulli losses at p = 0.3 happened
        assert np.max(np.abs(e)) < 10 and abs(e[-1]) < 0.05 * abs(e[0])
