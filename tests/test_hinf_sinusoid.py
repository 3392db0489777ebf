"""The deterministic-sinusoid lower end of a certified H∞ bracket (solvers/_hinf_sinusoid.py).

Sources of the numbers: an exact time-domain recursion of the mean and the
covariance (no Stein solve, no frequency response), a Monte Carlo simulation
of the MJLS itself, python-control's norm for one mode, and the Theorem 5.3
LMI for random systems with marginal modes.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import meshflight as mf
from meshflight.solvers import _hinf_sinusoid as S
from meshflight.solvers import hinf as H
from meshflight.solvers.mjls import MJLS, hinf_norm, sms
from meshflight.solvers.mjls_links import as_modes
from meshflight.topologies import path


def _random(seed, n=3, m=2, q=2, N=2, marginal=False):
    rng = np.random.default_rng(seed)
    A = []
    for j in range(N):
        a = rng.standard_normal((n, n))
        a *= (0.9 if j else 0.7) / max(abs(np.linalg.eigvals(a)))
        A.append(a)
    if marginal:                 # a lost-packet mode that integrates: eigenvalue exactly 1
        A[0][0, :] = 0.0
        A[0][0, 0] = 1.0
    B = [rng.standard_normal((n, m)) for _ in range(N)]
    C = [rng.standard_normal((q, n)) for _ in range(N)]
    D = [0.2 * rng.standard_normal((q, m)) for _ in range(N)]
    p = rng.dirichlet(np.ones(N))
    return MJLS(A, B, C, D, list(p), 0.1)


def _recursion_gain2(m, w, a, periods=400):
    """avg E‖z‖² / avg ‖w‖² of w(k) = Re(a e^{iωk}) by the exact mean/covariance recursion over whole periods."""
    act = m._active()
    p = [m.P[0, j] for j in act]
    A, B, C, D = ([M[j] for j in act] for M in (m.A, m.B, m.C, m.D))
    Ab, Bb = sum(q * x for q, x in zip(p, A)), sum(q * x for q, x in zip(p, B))
    n = m.n_states
    xbar, Sig = np.zeros(n), np.zeros((n, n))
    K = int(round(2 * math.pi / w)) if w > 0 else 1
    total = periods * max(K, 50)
    zs, ws = 0.0, 0.0
    for k in range(total):
        wk = np.real(a * np.exp(1j * w * k))
        if k >= total // 2:
            zs += sum(q * np.sum((c @ xbar + d @ wk) ** 2) for q, c, d in zip(p, C, D))
            zs += sum(q * np.trace(c @ Sig @ c.T) for q, c in zip(p, C))
            ws += float(wk @ wk)
        dev = [(aj - Ab) @ xbar + (bj - Bb) @ wk for aj, bj in zip(A, B)]
        Sig = sum(q * (aj @ Sig @ aj.T + np.outer(dj, dj)) for q, aj, dj in zip(p, A, dev))
        xbar = Ab @ xbar + Bb @ wk
    return zs / ws


@pytest.mark.parametrize("seed", range(3))
def test_gain_formula_matches_the_time_domain_recursion(seed):
    m = _random(seed, marginal=seed % 2 == 1)
    assert sms(m)[0]
    sp = S.Spread.of_modes(m)
    wit = S._Witness(sp)
    for w in (0.0, 0.9):
        N, _ = wit.forms(w)
        a = S._amplitude(N, w)
        num = float(np.real(a.conj() @ N @ a))
        ref = _recursion_gain2(m, w, a, periods=200)
        assert num == pytest.approx(ref, rel=2e-3)


def test_gain_formula_matches_monte_carlo_of_the_mjls():
    """Simulate θ(k) itself (not the moment recursion) for the constant disturbance."""
    m = _random(7, n=2, m=1, q=1)
    sp = S.Spread.of_modes(m)
    N, _ = S._Witness(sp).forms(0.0)
    a = np.array([1.0])
    pred = float(np.real(N[0, 0]))
    rng = np.random.default_rng(3)
    R, T, burn = 3000, 250, 100
    x = np.zeros((R, 2))
    acc = 0.0
    p = m.P[0]
    for k in range(T):
        th = (rng.random(R) >= p[0]).astype(int)
        A = np.stack([m.A[j] for j in th])
        Bw = np.stack([m.B[j][:, 0] for j in th])
        z = np.einsum("rij,rj->ri", np.stack([m.C[j] for j in th]), x) + np.stack([m.D[j][:, 0] for j in th]) * a[0]
        if k >= burn:
            acc += float(np.mean(np.sum(z * z, axis=1)))
        x = np.einsum("rij,rj->ri", A, x) + Bw * a[0]
    mc = acc / (T - burn)
    assert mc == pytest.approx(pred, rel=0.03)


def test_one_mode_equals_python_control():
    import control as ct
    rng = np.random.default_rng(11)
    a = rng.standard_normal((4, 4))
    a *= 0.8 / max(abs(np.linalg.eigvals(a)))
    b, c, d = rng.standard_normal((4, 2)), rng.standard_normal((3, 4)), 0.1 * rng.standard_normal((3, 2))
    m = MJLS([a, a], [b, b], [c, c], [d, d], [0.4, 0.6], 0.1)   # two identical modes: no variance term
    w = S.sinusoid_witness(S.Spread.of_modes(m))
    ref = float(ct.norm(ct.ss(a, b, c, d, 0.1), p="inf"))
    assert w.passed and w.gamma <= ref * (1 + 1e-9)
    assert w.gamma == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_never_above_the_lmi_norm_with_marginal_modes(seed):
    m = _random(100 + seed, marginal=seed % 3 == 0)
    if not sms(m)[0]:
        pytest.skip("not SMS")
    w = S.sinusoid_witness(S.Spread.of_modes(m))
    lmi = H._lmi(m)[0]
    assert w.passed and w.gamma <= lmi * (1 + 1e-6)
    assert S.check_sinusoid(S.Spread.of_modes(m), w)


@pytest.mark.parametrize("seed", (101, 104))
def test_a_frequency_hint_is_certified_where_it_points_or_ignored(seed):
    """The hint only skips the grid: the witness it gives is re-checked, and a low one falls back."""
    m = _random(seed)
    sp = S.Spread.of_modes(m)
    grid = S.sinusoid_witness(sp)
    hinted = S.sinusoid_witness(sp, frequency=grid.frequency, need=0.999 * grid.gamma)
    assert hinted.frequency == grid.frequency and hinted.gamma == pytest.approx(grid.gamma, rel=1e-12)
    other = 0.0 if grid.frequency > 0.3 else math.pi       # a hint far from the peak
    low = S.sinusoid_witness(sp, frequency=other, need=math.inf)   # not enough: the grid is searched
    assert low.frequency == grid.frequency and low.gamma == grid.gamma
    taken = S.sinusoid_witness(sp, frequency=other, need=0.0)      # enough: taken as it is
    assert taken.frequency == other and 0 < taken.gamma < grid.gamma
    assert S.check_sinusoid(sp, taken) and S.check_sinusoid(sp, hinted)


@pytest.fixture(scope="module")
def platoon():
    return mf.linearize(mf.load(path("examples/platoon_leader_lossy.toml")))


def test_lossy_platoon_lower_end_is_the_sinusoid_and_tampering_fails(platoon):
    mp = platoon                 # its own p = 0.2 (README); at p = 0.5 a feedback policy is higher
    r = hinf_norm(mp)
    lo = r.certificate.lower
    assert r.status == "success" and lo.kind == "sinusoid"
    assert H.verify_certificate(mp, r.certificate) == (True, True)
    raised = dataclasses.replace(lo, gamma=lo.gamma * 1.001)
    assert H.verify_certificate(mp, dataclasses.replace(r.certificate, lower=raised))[1] is False
    moved = dataclasses.replace(lo, frequency=lo.frequency + 0.5)
    assert H.verify_certificate(mp, dataclasses.replace(r.certificate, lower=moved))[1] is False
    turned = dataclasses.replace(lo, w0=np.roll(lo.w0, 1) if lo.w0.size > 1 else -1j * lo.w0 + 0.7)
    assert not S.check_sinusoid(S.Spread.of_modes(mp), turned) or lo.w0.size == 1


def test_moment_form_and_its_enumeration_give_the_same_witness():
    m = mf.linearize(mf.load(path("examples/platoon_independent_links.toml")))
    a = S.sinusoid_witness(S.Spread.of_moments(m))
    b = S.sinusoid_witness(S.Spread.of_modes(as_modes(m)))
    assert a.passed and b.passed
    assert a.gamma == pytest.approx(b.gamma, rel=1e-8)
    assert S.check_sinusoid(S.Spread.of_moments(m), a)


@pytest.mark.slow
def test_uav_mesh_sweep_points_are_certified_at_tol_1e3():
    """Thesis Fig 6.9's MJLS: the pulse witness stayed 27–55 % low here; the sinusoid closes the bracket."""
    from meshflight.solvers import sweep as sw
    m = mf.linearize(mf.load(path("thesis/ch6_uav_mesh_leader.toml")))
    models = sw._Models(m, None)
    for p in (0.1, 0.5):
        r = hinf_norm(models.at(p), tol=1e-3)
        assert r.status == "success" and r.certificate.lower.kind == "sinusoid"
        assert r.bracket[1] / r.bracket[0] - 1 <= 1e-3
