"""MJLS extraction from diagrams with channels, checked against wiring, closed forms and Monte Carlo."""
from __future__ import annotations

import control as ct
import numpy as np
import pytest

import meshflight as mf
from meshflight.components import Gain, SampleHold
from meshflight.solvers import hinf_norm, sms
from meshflight.solvers.linearize import with_loss_probability
from meshflight.topologies import path

h = 0.1


def scalar_loop(copies: int, p: float, x0: float = 1.0) -> str:
    """`copies` independent loops: plant 1/(s-1), its output sent over a Bernoulli link (y_c = θy), u = -3 y_c."""
    lines = [f"sample_time = {h}"]
    for i in range(copies):
        lines += [f'[[blocks]]\nname = "g{i}"\ntype = "TransferFunction"\nparams = {{ num = [1.0], den = [1.0, -1.0], x0 = [{x0}] }}',
                  f'[[blocks]]\nname = "ch{i}"\ntype = "BernoulliChannel"\nparams = {{ p = {p}, policy = "zero" }}',
                  f'[[blocks]]\nname = "k{i}"\ntype = "Gain"\nparams = {{ k = -3.0 }}',
                  f'[[connections]]\nfrom = "g{i}.y"\nto = "ch{i}.u"',
                  f'[[connections]]\nfrom = "ch{i}.y"\nto = "k{i}.u"',
                  f'[[connections]]\nfrom = "k{i}.y"\nto = "g{i}.u"']
    lines.append('[analysis]\ninputs = ["g0.u"]\noutputs = ["g0.y"]')
    return "\n".join(lines)


# closed form of the sampled loop: lost x+ = e^h x; received x+ = (e^h - 3(e^h - 1)) x  (ZOH of the held u)
A_LOST = np.exp(h)
A_RECV = np.exp(h) - 3 * (np.exp(h) - 1)


def test_scalar_modes_equal_the_closed_form():
    m = mf.linearize(mf.load(text=scalar_loop(1, 0.3)))
    assert m.n_modes == 2 and m.mode_labels == ["ch0=lost", "ch0=received"]
    np.testing.assert_allclose(m.A[0], [[A_LOST]], rtol=1e-12)
    np.testing.assert_allclose(m.A[1], [[A_RECV]], rtol=1e-12)
    np.testing.assert_allclose(m.P, [[0.3, 0.7], [0.3, 0.7]])


@pytest.mark.parametrize("p", [0.0, 0.3, 0.6, 0.65, 0.9])
def test_sms_radius_is_the_scalar_second_moment(p):
    # second-moment operator of a scalar i.i.d. MJLS: r = p a_lost^2 + (1-p) a_recv^2 (Theorem 5.1)
    m = with_loss_probability(mf.linearize(mf.load(text=scalar_loop(1, 0.3)), reduce=False), p)
    stable, radius = sms(m)
    r = p * A_LOST ** 2 + (1 - p) * A_RECV ** 2
    assert radius == pytest.approx(r, rel=1e-9)
    assert stable == (r < 1)


@pytest.mark.parametrize("p,diverges", [(0.3, False), (0.9, True)])
def test_monte_carlo_second_moment_matches_the_mjls(p, diverges):
    copies, steps = 600, 30
    d = mf.load(text=scalar_loop(copies, p))
    r = mf.simulate(d, steps * h, seed=11, record=[f"g{i}.y" for i in range(copies)])
    X = np.stack([r[f"g{i}.y"] for i in range(copies)])          # y = x for 1/(s-1)
    mc = (X ** 2).mean(axis=0)
    se = (X ** 2).std(axis=0, ddof=1) / np.sqrt(copies)
    rad = p * A_LOST ** 2 + (1 - p) * A_RECV ** 2
    mjls = rad ** np.arange(steps + 1)                          # E[x_k^2] = r^k x_0^2, x_0 = 1
    k = np.arange(5, steps + 1, 5)
    assert np.all(np.abs(mc[k] - mjls[k]) < 5 * se[k] + 1e-12), (mc[k], mjls[k])
    if diverges:
        assert mc[-1] > 20 and rad > 1
    else:
        assert mc[-1] < 0.05 and rad < 1


def _lossy_zero():
    return mf.load(path("examples/platoon_leader_lossy.toml"), overrides={"channel.policy": "zero"})


def _replaced(block):
    d = _lossy_zero()
    d.blocks["ch"] = block
    d._built = False
    return d.build()


def test_mode_matrices_equal_wire_and_loss_policy():
    # received = the channel replaced by a wire sampled at h (SampleHold); lost = its policy "zero" (y = 0)
    m = mf.linearize(_lossy_zero(), prune=False, reduce=False)
    wire = mf.linearize(_replaced(SampleHold("ch", unit="m")), prune=False, reduce=False)
    zero = mf.linearize(_replaced(Gain("ch", k=0.0, input_unit="m", output_unit="m")), discrete=True,
                        prune=False, reduce=False)
    for got, want in ((1, wire), (0, zero)):
        for name in "ABCD":
            np.testing.assert_allclose(getattr(m, name)[got], getattr(want, name)[0], atol=1e-12, rtol=1e-12)


def test_hinf_at_p0_and_p1_equals_the_single_modes():
    # hold policy: p = 0 -> only 'received' occurs (slycot's LTI norm of that mode); p = 1 -> the held value
    # never updates and the lead drives away: not SMS, infinite (thesis-targets, Chapter 6 note)
    m = mf.linearize(mf.load(path("examples/platoon_leader_lossy.toml")))
    m0 = with_loss_probability(m, 0.0)
    ref = ct.norm(ct.ss(m0.A[1], m0.B[1], m0.C[1], m0.D[1], h), p="inf")
    assert hinf_norm(m0) == pytest.approx(ref, rel=1e-3)
    assert hinf_norm(with_loss_probability(m, 1.0)) == np.inf
    # zero policy: p = 1 is the 'lost' mode alone, a stable loop around absolute position 0, whose norm from the
    # leader's speed reference is infinite too (the leader runs away from the followers' reference)
    assert hinf_norm(with_loss_probability(mf.linearize(_lossy_zero()), 1.0)) == np.inf


def test_continuous_linearization_matches_hand_transfer_functions():
    # Chapter 2 string: w = lead acceleration, z = e1..e3; G_e1 = S H, G_ei = S H T^(i-1) (Eqs 2.3, 2.4)
    s = ct.tf("s")
    H = 1 / (s ** 2 * (0.1 * s + 1))
    K = (2 * s + 1) / (0.05 * s + 1)
    S, T = 1 / (1 + H * K), H * K / (1 + H * K)
    m = mf.linearize(mf.load(path("thesis/ch2_predecessor.toml")), outputs=["e1.e", "e2.e", "e3.e"])
    assert m.dt == 0.0 and m.n_modes == 1
    sysm = m.mode(0)
    for w in (0.3, 0.93, 4.0):
        G = sysm(1j * w)
        for i in range(3):
            want = complex((S * H * T ** i)(1j * w))
            assert G[i, 0] == pytest.approx(want, rel=1e-9)


def test_sampled_linearization_with_w_at_source_outputs_is_the_zoh_model():
    # w enters at source outputs ("u1.y", "d2.y") that feed continuous LTI blocks: the sampled
    # model must be python-control's ZOH discretization of the hand-built two-car model
    # (regression: these columns of B came out zero)
    tau, leak, T = 0.1, 0.1, 0.1
    car = lambda eps: np.array([[-eps, 1, 0], [0, -eps, 1], [0, 0, -1 / tau]])
    b = np.array([[0], [0], [1 / tau]])
    A = np.block([[car(leak), np.zeros((3, 3))], [np.zeros((3, 3)), car(0.0)]])
    B = np.block([[b, np.zeros((3, 2))], [np.zeros((3, 1)), 0.1 * b, b]])   # w = [u1, d2], u
    C = np.array([[1.0, 0, 0, -1, 0, 0]])                                    # e = x1 - x2
    ref = ct.c2d(ct.ss(A, B, C, 0), T, "zoh")
    d = mf.load(path("thesis/ch5_vehicle_following.toml"))
    m = mf.linearize(d, inputs=["u1.y", "d2.y", "control.u"], outputs=["e.e"])
    assert m.dt == T
    for k in range(m.n_modes):
        for w in (0.05, 0.7, 3.0, 20.0):
            z = np.exp(1j * w * T)
            assert np.allclose(m.mode(k)(z), ref(z), rtol=1e-8, atol=1e-12)


def test_loss_sweep_without_channel_is_an_error():
    with pytest.raises(mf.MeshflightError, match="no Bernoulli channel"):
        with_loss_probability(mf.linearize(mf.load(path("thesis/ch2_predecessor.toml"))), 0.5)


def test_unknown_analysis_signal_is_an_error():
    with pytest.raises(mf.MeshflightError, match="no port 'bogus'"):
        mf.linearize(mf.load(path("thesis/ch2_predecessor.toml")), outputs=["e1.bogus"])


def test_prescribed_theta_replays_a_realisation():
    d = mf.load(text=scalar_loop(1, 0.3))
    a = mf.simulate(d, 3.0, seed=5)
    b = mf.simulate(d, 3.0, seed=99, theta={"ch0": a.modes["ch0"]})
    np.testing.assert_array_equal(a["g0.y"], b["g0.y"])
    # and the realisation follows the closed form x_k = prod(a_theta) x_0
    x = np.cumprod(np.where(a.modes["ch0"] == 1, A_RECV, A_LOST))
    np.testing.assert_allclose(a["g0.y"][1:], x[:-1], rtol=1e-10)
