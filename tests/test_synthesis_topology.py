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
from meshflight.solvers.thesis_examples import (RELATIVE_INPUT_MAP, relative_following_example,
                                                second_order_example, vehicle_following_example)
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
                          "-o", str(out), "--json", "--report", str(tmp_path / "rep")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)["synthesis"]
    # the report shows the controller written to -o (largest p), with B_c0 = 0 as in the thesis' Eq 5.18
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rep["controller"]["p"] == 0.1 and np.allclose(rep["controller"]["Bc"][0], 0.0)
    assert "Controller at p = 0.1" in (tmp_path / "rep" / "report.html").read_text()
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
    assert np.allclose(d.blocks["controller"].params["Ac"], rep["controller"]["Ac"])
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
    # the caveat of the pole shift: the same controller behind a real leader (no shift) that
    # accelerates to 20 m/s (Eq 2.8) falls far behind, it expects the leader to coast back to rest
    run = mf.simulate(_moving_leader(out, tmp_path, leak=0.0), 60.0, seed=0, record=["e.e", "v1.velocity"])
    assert run["v1.velocity"][-1] == pytest.approx(20.0, rel=1e-6) and abs(run["e.e"][-1]) > 50


def _moving_leader(topo, tmp_path, leak):
    """The closed-loop topology with the leader driven by the Eq 2.8 trapezoid (0 → 20 m/s)."""
    text = open(topo).read().replace('type = "Constant"\nparams = { value = 0.0, unit = "m/s2" }',
                                     'type = "LeadAcceleration"\nparams = { unit = "m/s2" }', 1)
    assert "LeadAcceleration" in text
    moving = tmp_path / "moving.toml"
    moving.write_text(text)
    return mf.load(str(moving), overrides={} if leak is None else {"v1.leak": leak})


def test_relative_plant_equals_the_two_car_model():
    # relative_following_example against python-control's ZOH model of the two unshifted cars:
    # transfer functions from u1, d2 (ε_d = 0.1) and u2 to the spacing error x1 − x2
    import control as ct
    T, tau = 0.1, 0.1
    car = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -1 / tau]])
    b = np.array([[0], [0], [1 / tau]])
    A = np.block([[car, np.zeros((3, 3))], [np.zeros((3, 3)), car]])
    B = np.block([[b, np.zeros((3, 2))], [np.zeros((3, 1)), 0.1 * b, b]])
    ref = ct.c2d(ct.ss(A, B, [[1.0, 0, 0, -1, 0, 0]], 0), T, "zoh")
    pl = relative_following_example(0.3, T)
    rel = ct.ss(pl.A[1], np.hstack([pl.B1[1][:, :2], pl.B2[1]]), pl.C1[1][:1], 0, T)
    for w in (0.05, 1.0, 10.0):
        z = np.exp(1j * w * T)
        np.testing.assert_allclose(rel(z), ref(z), rtol=1e-9)
    assert np.allclose(np.abs(np.linalg.eigvals(pl.A[1])), [1, 1, np.exp(-1), np.exp(-1)])   # no shift


def test_relative_design_follows_a_real_leader_under_losses(tmp_path):
    # a controller designed in relative coordinates (no pole shift), deployed on the two-car topology
    # with a real, unshifted leader: the closed loop the linearizer extracts from the topology is SMS and
    # its H∞ norm is the synthesis' γ (the common motion is unobservable from z and reduced away);
    # co-simulated through the Eq 2.8 manoeuvre with Bernoulli losses, the follower keeps up
    import dataclasses
    r = hinf_synthesis(relative_following_example(0.3, 0.1))
    assert r.status == "success" and r.verified
    d = mf.load(path("thesis/ch5_vehicle_following.toml"), overrides={"v1.leak": 0.0})
    from meshflight.synthesize_cmd import controller_topology
    out = tmp_path / "rel.toml"
    controller_topology(d, dataclasses.replace(r, controller=r.controller.with_input_map(RELATIVE_INPUT_MAP)),
                        str(out), 0.3)
    m = mf.linearize(mf.load(str(out)))
    assert sms(m)[0]
    assert hinf_norm(m) == pytest.approx(r.closed_loop_gamma, rel=1e-3)
    moving = _moving_leader(out, tmp_path, leak=0.0)
    for seed in range(3):
        run = mf.simulate(moving, 60.0, seed=seed, record=["e.e", "v1.velocity"])
        assert 0.2 < np.mean(run["ch.theta"] == 0) < 0.4
        assert run["v1.velocity"][-1] == pytest.approx(20.0, rel=1e-6)
        assert np.max(np.abs(run["e.e"])) < 3.0 and abs(run["e.e"][-1]) < 1e-3


def test_parallel_synthesis_sweep_equals_the_serial_one():
    from meshflight.synthesize_cmd import synthesize_sweep
    d = mf.load(SECOND)
    ps = [0.0, 0.05, 0.1]
    serial, _ = synthesize_sweep(d, ps)
    parallel, results = synthesize_sweep(d, ps, workers=2)
    assert [r["p"] for r in parallel] == ps and all(r["verified"] for r in parallel)
    for a, b in zip(serial, parallel):
        assert b["gamma"] == pytest.approx(a["gamma"], rel=3e-4)   # both within gamma_tol of the LMI optimum
    res = subprocess.run([sys.executable, "-m", "meshflight.cli", "synthesize", SECOND, "--workers", "-1"],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "--workers" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = subprocess.run([sys.executable, "-m", "meshflight.cli", "synthesize", SECOND, "--time-limit", "0"],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "--time-limit" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_relative_topology_synthesizes_a_controller_that_keeps_up(tmp_path):
    # ch5_relative_following.toml is relative_following_example (exactly, as transfer functions); the
    # CLI designs on it and the written loop, driven by the Eq 2.8 leader acceleration, keeps r bounded
    import control as ct
    topo = path("thesis/ch5_relative_following.toml")
    a, b = generalized_plant(mf.load(topo), 0.3), relative_following_example(0.3, 0.1)
    for i in range(2):
        sa, sb = (ct.ss(q.A[i], np.hstack([q.B1[i], q.B2[i]]), np.vstack([q.C1[i], q.C2[i]]),
                        np.block([[q.D11[i], q.D12[i]], [q.D21[i], np.zeros((q.ny, q.nu))]]), 0.1)
                  for q in (a, b))
        for w in (0.05, 1.0, 10.0):
            np.testing.assert_allclose(sa(np.exp(0.1j * w)), sb(np.exp(0.1j * w)), rtol=1e-9, atol=1e-12)
    out = tmp_path / "follow_rel.toml"
    res = subprocess.run([sys.executable, "-m", "meshflight.cli", "synthesize", topo, "--loss", "0:0.3:2",
                          "-o", str(out), "--json"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)["synthesis"]
    assert all(r["verified"] for r in rows)
    run = mf.simulate(_moving_leader(out, tmp_path, leak=None), 60.0, seed=3, record=["rel.position"])
    r = run["rel.position"]
    assert 0.2 < np.mean(run["ch.theta"] == 0) < 0.4
    assert np.max(np.abs(r)) < 3.0 and abs(r[-1]) < 1e-3
