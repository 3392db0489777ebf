"""Blocks tested alone, without a diagram (bdsim style)."""
from __future__ import annotations

import control as ct
import numpy as np
import pytest

from meshflight.components import (Block, LagVehicle, LeadAcceleration, PiecewiseLinear, PointMass, Ramp, Step,
                                   Sum, TransferFunction, SpacingError, BernoulliChannel, GilbertElliottChannel,
                                   DelayChannel)
from meshflight.errors import MeshflightError, ParameterError


def test_lag_vehicle_derivatives():
    # H(s) = 1/(s^2 (tau s + 1)), Eq 2.6: x' = v, v' = a, a' = (u - a)/tau
    v = LagVehicle("v", tau=0.1, x0=-5.0)
    out = v.evaluate(xc=[1.0, 2.0, 3.0], u={"accel": 4.0})
    np.testing.assert_allclose(out["dxc"], [2.0, 3.0, (4.0 - 3.0) / 0.1])
    assert out["y"]["position"] == 1.0
    np.testing.assert_allclose(v.initial_continuous, [-5.0, 0.0, 0.0])


@pytest.mark.parametrize("num,den", [([2, 1], [0.05, 1]), ([2, 2], [0.05, 1]), ([2, 1, 0.1], [0.05, 1, 0]),
                                     ([1], [1, 3, 2]), ([3], [1])])
def test_transfer_function_realization_matches_python_control(num, den):
    # independent check: python-control's frequency response of num/den
    k = TransferFunction("k", num=num, den=den)
    M = k.compiled().affine(0)
    w = np.array([0.1, 0.93, 5.0, 40.0])
    n = M["Acc"].shape[0]
    got = [(M["Cc"] @ np.linalg.solve(1j * wi * np.eye(n) - M["Acc"], M["Bc"]) + M["D"])[0, 0] if n else M["D"][0, 0]
           for wi in w]
    want = ct.tf(num, den)(1j * w)
    np.testing.assert_allclose(got, np.ravel(want), rtol=1e-10)


def test_improper_transfer_function_is_rejected():
    with pytest.raises(ParameterError, match="improper"):
        TransferFunction("k", num=[1, 0, 0], den=[1, 1])


def test_lead_acceleration_is_eq_2_8():
    # Eq 2.8: trapezoid 0 -> 2 m/s^2 over [1, 3] s, held to 11 s, back to 0 at 13 s
    src = LeadAcceleration("lead")
    f = src.compiled().out_fn
    vals = [float(f(t, [], [], [], 0)) for t in (0.5, 2.0, 3.0, 7.0, 12.0, 13.0, 20.0)]
    np.testing.assert_allclose(vals, [0, 1, 2, 2, 1, 0, 0])
    # it takes the leader from rest to 20 m/s: integral of the trapezoid (thesis §2.4.1)
    t = np.linspace(0, 14, 14001)
    a = np.array([float(f(ti, [], [], [], 0)) for ti in t])
    assert np.trapezoid(a, t) == pytest.approx(20.0, rel=1e-6)


def test_sources_step_ramp_table():
    assert float(Step("s", t_step=1.0, final=3.0).compiled().out_fn(1.5, [], [], [], 0)) == 3.0
    assert float(Ramp("r", t_start=2.0, slope=0.5).compiled().out_fn(4.0, [], [], [], 0)) == 1.0
    tab = PiecewiseLinear("p", times=[0, 1, 2], values=[0, 10, 0]).compiled().out_fn
    assert float(tab(0.5, [], [], [], 0)) == 5.0 and float(tab(5, [], [], [], 0)) == 0.0


def test_spacing_error_and_sum():
    e = SpacingError("e", spacing=[5.0])
    assert e.evaluate(u={"ahead": 0.0, "own": -7.0})["y"]["e"][0] == 2.0  # e = x_ahead - x_own - delta
    s = Sum("s", weights=[0.5, 0.5])
    assert s.evaluate(u={"u1": 2.0, "u2": 4.0})["y"]["y"][0] == 3.0


def test_feedthrough_is_refined_symbolically():
    # vehicles read no input directly; a proper TF with D != 0 does
    assert LagVehicle("v").compiled().feedthrough["position"] == ()
    assert TransferFunction("k", num=[2, 1], den=[0.05, 1]).compiled().feedthrough["y"] == ("u",)
    assert TransferFunction("k2", num=[1], den=[1, 1]).compiled().feedthrough["y"] == ()
    assert DelayChannel("d", steps=2).compiled().feedthrough["y"] == ()


def test_parameter_validation_messages():
    with pytest.raises(ParameterError, match="unknown parameter 'tua'"):
        LagVehicle("v", tua=0.1)
    with pytest.raises(ParameterError, match="must be a number"):
        LagVehicle("v", tau="fast")
    with pytest.raises(ParameterError, match="finite"):
        LagVehicle("v", tau=float("inf"))
    with pytest.raises(ParameterError, match="missing parameter 'num'"):
        TransferFunction("k")
    with pytest.raises(ParameterError, match="probability"):
        BernoulliChannel("c", p=1.5)


def test_duplicate_port_names_fail_at_declaration():
    class Bad(Block):
        def setup(self):
            self.declare_input("u")
            self.declare_input("u")
    with pytest.raises(MeshflightError, match="declares input 'u' twice"):
        Bad("b")


@pytest.mark.parametrize("policy,lost,received", [("zero", 0.0, 2.0), ("hold", 7.0, 2.0), ("flag", 7.0, 2.0)])
def test_channel_policies(policy, lost, received):
    # Eqs 4.1/4.11: zero reads y = theta*u; hold keeps the last received value (here 7)
    ch = BernoulliChannel("c", p=0.3, policy=policy)
    xd = [7.0] if policy != "zero" else []
    assert ch.evaluate(xd=xd, u={"u": 2.0}, theta=0)["y"]["y"][0] == lost
    assert ch.evaluate(xd=xd, u={"u": 2.0}, theta=1)["y"]["y"][0] == received
    np.testing.assert_allclose(ch.mode_transition(), [[0.3, 0.7], [0.3, 0.7]])


def test_gilbert_elliott_transition_and_stationary_loss():
    g = GilbertElliottChannel("g", p_gb=0.1, p_bg=0.4, loss_good=0.05, loss_bad=0.8)
    P = g.mode_transition()
    np.testing.assert_allclose(P.sum(axis=1), 1.0)
    pi = g.initial_mode_distribution()
    # closed form: Pr(bad) = p_gb / (p_gb + p_bg) = 0.2; loss rate = 0.8*0.05 + 0.2*0.8 = 0.2
    assert pi[2] + pi[3] == pytest.approx(0.2)
    assert pi[0] + pi[2] == pytest.approx(0.8 * 0.05 + 0.2 * 0.8)


def test_point_mass():
    out = PointMass("m", v0=3.0).evaluate(u={"accel": 2.0})
    np.testing.assert_allclose(out["dxc"], [3.0, 2.0])
