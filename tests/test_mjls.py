"""Tests of meshflight.solvers.mjls: SMS, H∞ and H2 of Markov jump linear systems.

References used for expected values:
* brute-force second-moment operator ρ((Pᵀ⊗I)·blkdiag(A_i⊗A_i)), shared/design.md
  "Numerical notes" (written out independently below);
* LMI of Theorem 5.3 (eq. 5.6) / coupled bounded real lemma, solved by Clarabel;
* python-control ``ct.norm`` (slycot AB13DD for p='inf', Gramians for p=2);
* Monte Carlo simulation of eq. 5.1 with impulse inputs.
"""
from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from meshflight.errors import MeshflightError
from meshflight.solvers import _mjls_lowrank as lr
from meshflight.solvers import _mjls_riccati as ric
from meshflight.solvers.mjls import MJLS, HinfResult, h2_norm, hinf_norm, sms


def random_mjls(seed, n, N, iid, m=1, q=1, target=0.8, dt=1.0):
    """Seeded random MJLS scaled so that its second-moment radius is ``target``."""
    rng = np.random.default_rng(seed)
    A = [rng.standard_normal((n, n)) for _ in range(N)]
    B = [rng.standard_normal((n, m)) for _ in range(N)]
    C = [rng.standard_normal((q, n)) for _ in range(N)]
    D = [0.2 * rng.standard_normal((q, m)) for _ in range(N)]
    if iid:
        P = rng.dirichlet(np.ones(N))
    else:
        P = rng.dirichlet(np.ones(N), size=N)
    r = brute_radius(A, P if P.ndim == 2 else np.tile(P, (N, 1)))
    s = math.sqrt(target / r)             # the radius scales with the square of A
    return MJLS([s * a for a in A], B, C, D, P, dt)


def brute_radius(A, P):
    """ρ((Pᵀ ⊗ I_{n²}) blkdiag(A_i ⊗ A_i)), design.md "Numerical notes"."""
    n = A[0].shape[0]
    N = len(A)
    blk = np.zeros((N * n * n, N * n * n))
    for i, a in enumerate(A):
        blk[i * n * n:(i + 1) * n * n, i * n * n:(i + 1) * n * n] = np.kron(a, a)
    return float(np.abs(np.linalg.eigvals(np.kron(P.T, np.eye(n * n)) @ blk)).max())


# --------------------------------------------------------------------------- SMS
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("N", [2, 3, 4])
@pytest.mark.parametrize("iid", [True, False])
@pytest.mark.parametrize("target", [0.7, 1.3])
def test_sms_matches_brute_force_kronecker(seed, N, iid, target):
    m = random_mjls(seed, 3, N, iid, target=target)
    stable, radius = sms(m)
    want = brute_radius(list(m.A), m.transition_matrix)   # brute-force Kronecker, design.md
    assert radius == pytest.approx(want, rel=1e-9)
    assert stable == (want < 1)


def test_sms_uses_transpose_of_P():
    # design.md: using P instead of Pᵀ changes ρ by up to 44 %.  This seeded
    # case must tell the two apart (4.7 %, computed here), and sms() must match
    # the Pᵀ form.  Two-state chains are reversible, so P and Pᵀ give the same
    # spectrum there; three modes are needed.
    m = random_mjls(22, 3, 3, False, target=0.9)
    A, P = list(m.A), m.transition_matrix
    right = brute_radius(A, P)
    wrong = brute_radius(A, P.T)           # the same formula with P in place of Pᵀ
    assert abs(right - wrong) > 1e-2 * right
    assert sms(m)[1] == pytest.approx(right, rel=1e-9)


@pytest.mark.parametrize("iid", [True, False])
def test_sms_arpack_path_matches_dense(iid):
    # n = 26: N·n² > 1200 switches to ARPACK; dense brute force is the reference.
    m = random_mjls(7, 26, 2, iid, target=0.9)
    assert sms(m)[1] == pytest.approx(brute_radius(list(m.A), m.transition_matrix), rel=1e-7)


def test_sms_scalar_iid_value():
    # One-dimensional modes a = 0.5, 1.2 with p = (0.5, 0.5): ρ = 0.5·0.25 + 0.5·1.44 = 0.845 (by hand).
    m = MJLS.iid([[[0.5]], [[1.2]]], [[[1.0]]] * 2, [[[1.0]]] * 2, [[[0.0]]] * 2, [0.5, 0.5])
    assert sms(m) == (True, pytest.approx(0.845, rel=1e-12))


@pytest.mark.parametrize("iid", [True, False])
def test_sms_certificate(iid):
    stable_m = random_mjls(3, 3, 2, iid, target=0.8)
    ok, r, cert = sms(stable_m, certificate=True)
    assert ok and cert.status == "success" and cert.margin > 0      # Theorem 5.1/5.2: G exists iff SMS
    unstable_m = random_mjls(3, 3, 2, iid, target=1.2)
    ok, r, cert = sms(unstable_m, certificate=True)
    assert not ok and cert.status == "infeasible"


# --------------------------------------------------------------------------- H∞
@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("N", [2, 3])
@pytest.mark.parametrize("iid", [True, False])
def test_hinf_lmi_and_riccati_agree(seed, N, iid):
    m = random_mjls(100 + seed, 3, N, iid, m=2, q=2, target=0.85)
    g_lmi = hinf_norm(m, method="lmi")             # Theorem 5.3 (eq. 5.6) / coupled BRL via Clarabel
    g_ric = hinf_norm(m, method="riccati")
    assert g_ric == pytest.approx(g_lmi, rel=1e-3)


def test_hinf_contract_example():
    # shared/checks/contract.py "LMI and Riccati agree (2 modes, i.i.d.)"; the
    # LMI value 52.50299 is Clarabel's (this file's run), the Riccati one must match it to 1e-3.
    A = [np.array([[0.9, 0.3], [0.0, 0.5]]), np.array([[1.05, 0.3], [0.0, 0.5]])]
    m = MJLS(A, [np.eye(2)] * 2, [np.eye(2)] * 2, [np.zeros((2, 2))] * 2, np.array([0.5, 0.5]), 1.0)
    gl = hinf_norm(m, method="lmi", return_info=True)
    gr = hinf_norm(m, method="riccati", return_info=True)
    assert isinstance(gr, HinfResult) and gr.status == "success" and gl.status == "success"
    assert gr.gamma == pytest.approx(gl.gamma, rel=1e-3)
    assert gr.bracket[0] <= gl.gamma * (1 + 1e-6) and gl.gamma <= gr.bracket[1] * (1 + 1e-6)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("method", ["auto", "riccati", "lmi"])
def test_single_mode_equals_python_control(seed, method):
    m = random_mjls(200 + seed, 4, 1, True, m=2, q=2, target=0.7)
    ref = ct.norm(m.mode(0), p="inf")          # python-control / slycot AB13DD
    assert hinf_norm(m, method=method) == pytest.approx(ref, rel=1e-3)
    assert h2_norm(m) == pytest.approx(ct.norm(m.mode(0), p=2), rel=1e-8)   # python-control H2


def test_zero_probability_mode_is_ignored():
    # p = (1, 0): the second (unstable) mode never occurs, so the norm is mode 0's (python-control).
    A = [np.array([[0.5, 0.2], [-0.1, 0.7]]), np.array([[3.0, 0.0], [0.0, 3.0]])]
    B = [np.array([[1.0], [0.5]])] * 2
    C = [np.array([[1.0, 0.0]])] * 2
    D = [np.zeros((1, 1))] * 2
    m = MJLS(A, B, C, D, [1.0, 0.0], 1.0)
    assert hinf_norm(m, method="riccati") == pytest.approx(ct.norm(m.mode(0), p="inf"), rel=1e-3)


def test_hinf_gmres_path_matches_dense_path(monkeypatch):
    m = random_mjls(11, 8, 2, True, m=2, q=2, target=0.85)
    dense = hinf_norm(m, method="riccati", tol=1e-6)
    # force GMRES + Schur preconditioner: the option as an argument of the kernels ...
    game = ric.Game(list(m.A), list(m.B), list(m.C), list(m.D), m.P, m.P[0], True)
    gmres = ric.Game(list(m.A), list(m.B), list(m.C), list(m.D), m.P, m.P[0], True,
                     ric.KernelOptions(dense_unknowns=0, lowrank=False))
    for g in (0.999 * dense, 1.001 * dense):              # the verdict on either side of the norm
        a, b = ric.newton_test(game, g), ric.newton_test(gmres, g)
        assert a["feasible"] == b["feasible"] == (g > dense)
    assert game.stein([np.zeros((2, 8))]).dense and not gmres.stein([np.zeros((2, 8))]).dense
    # ... and as the default hinf_norm uses (hinf_norm does not take options yet)
    monkeypatch.setattr(ric, "DEFAULT_OPTIONS", ric.KernelOptions(dense_unknowns=0))
    assert hinf_norm(m, method="riccati", tol=1e-6) == pytest.approx(dense, rel=2e-6)


def test_hinf_warm_start_hints_do_not_change_result():
    m = random_mjls(12, 4, 2, True, m=1, q=2, target=0.8)
    cold = hinf_norm(m, method="riccati")
    for kw in ({"gamma0": cold * 1.3}, {"gamma0": cold * 0.7}, {"bracket": (0.2 * cold, 5 * cold)}):
        assert hinf_norm(m, method="riccati", **kw) == pytest.approx(cold, rel=1e-3)


@pytest.mark.parametrize("method", ["auto", "riccati", "lmi"])
def test_not_sms_gives_inf(method):
    m = random_mjls(5, 3, 2, True, target=1.1)
    assert hinf_norm(m, method=method) == math.inf
    info = hinf_norm(m, method=method, return_info=True)
    assert info.status == "not_sms" and info.gamma == math.inf
    assert h2_norm(m) == math.inf


# --------------------------------------------------------------------------- H2
def monte_carlo_h2(m: MJLS, runs: int, horizon: int, seed: int):
    """E Σ_l Σ_k ‖z_l(k)‖² for impulses w = e_l δ(k), θ(0) ~ m.initial (h2_norm's definition)."""
    rng = np.random.default_rng(seed)
    A, B, C, D = (np.stack(x) for x in (m.A, m.B, m.C, m.D))
    P, N = m.transition_matrix, m.n_modes
    cum = np.cumsum(P, axis=1)
    samples = np.zeros(runs)
    for l in range(m.n_inputs):
        theta = rng.choice(N, size=runs, p=m.initial)
        e = np.zeros(m.n_inputs)
        e[l] = 1.0
        energy = np.sum((D[theta] @ e) ** 2, axis=1)
        x = B[theta] @ e
        for _ in range(horizon):
            theta = (rng.random(runs)[:, None] > cum[theta]).sum(axis=1)
            energy += np.sum(np.einsum("rij,rj->ri", C[theta], x) ** 2, axis=1)
            x = np.einsum("rij,rj->ri", A[theta], x)
        samples += energy
    return samples.mean(), samples.std(ddof=1) / math.sqrt(runs)


@pytest.mark.parametrize("iid", [True, False])
@pytest.mark.parametrize("seed", [0, 1])
def test_h2_matches_monte_carlo(iid, seed):
    m = random_mjls(300 + seed, 3, 2, iid, m=2, q=2, target=0.6)
    mean, se = monte_carlo_h2(m, runs=20000, horizon=80, seed=seed)   # 0.6⁸⁰ ≈ 2e-18: truncation negligible
    assert h2_norm(m) ** 2 == pytest.approx(mean, abs=4.5 * se)       # 4.5σ Monte Carlo interval


# --------------------------------------------------------------------------- MJLS class
def test_properties_and_mode():
    m = random_mjls(1, 3, 2, False, m=2, q=1)
    assert (m.n_modes, m.n_states, m.n_inputs, m.n_outputs) == (2, 3, 2, 1)
    assert not m.is_iid
    assert m.transition_matrix.shape == (2, 2)
    assert m.stationary @ m.transition_matrix == pytest.approx(m.stationary)
    sys = m.mode(1)
    assert isinstance(sys, ct.StateSpace) and sys.dt == 1.0
    assert np.array_equal(sys.A, m.A[1])
    iid = MJLS.iid(m.A, m.B, m.C, m.D, [0.25, 0.75], dt=0.1, mode_labels=["ch=lost", "ch=received"])
    assert iid.is_iid and np.allclose(iid.transition_matrix, [[0.25, 0.75], [0.25, 0.75]])
    assert iid.jacobian_method == "exact" and iid.mode_labels[1] == "ch=received"
    # identical rows are the thesis' i.i.d. case (§5.3 writes P = [[p, 1−p], [p, 1−p]])
    assert MJLS(m.A, m.B, m.C, m.D, [[0.25, 0.75], [0.25, 0.75]], 0.1).is_iid


def test_accepts_nested_lists():
    m = MJLS([[[0.5]]], [[[1.0]]], [[[1.0]]], [[[0.0]]], [1.0])
    assert m.n_states == 1 and m.is_iid


def _one(N=2):
    z = np.zeros((1, 1))
    return [np.eye(2) * 0.5] * N, [np.ones((2, 1))] * N, [np.ones((1, 2))] * N, [z] * N


@pytest.mark.parametrize("P, match", [
    ([[0.5, 0.4], [0.5, 0.5]], r"row 0 of P \(from mode 0\) sums to"),
    ([[1.2, -0.2], [0.5, 0.5]], r"P\[0,0\] = 1.2 is outside \[0, 1\]"),
    ([0.7, 0.7], "probability vector P sums to"),
    ([0.5, 0.5, 0.0], "length 3 but there are 2 modes"),
    ([[0.5, 0.5]], r"shape \(1, 2\); expected \(2, 2\)"),
    ([[np.nan, 1.0], [0.5, 0.5]], "non-finite"),
])
def test_bad_probabilities(P, match):
    A, B, C, D = _one()
    with pytest.raises(MeshflightError, match=match):
        MJLS(A, B, C, D, P, 1.0)


def test_bad_matrices():
    A, B, C, D = _one()
    with pytest.raises(MeshflightError, match=r"B\[1\] \(mode 1\) has shape \(3, 1\)"):
        MJLS(A, [B[0], np.ones((3, 1))], C, D, [0.5, 0.5])
    with pytest.raises(MeshflightError, match=r"A\[0\] \(mode 0\) has non-finite"):
        MJLS([np.full((2, 2), np.inf), A[1]], B, C, D, [0.5, 0.5])
    with pytest.raises(MeshflightError, match="C has 1 modes but A has 2"):
        MJLS(A, B, C[:1], D, [0.5, 0.5])
    with pytest.raises(MeshflightError, match="input_names has 2 entries; expected 1"):
        MJLS(A, B, C, D, [0.5, 0.5], input_names=["a", "b"])
    m = MJLS(A, B, C, D, [0.5, 0.5])
    with pytest.raises(MeshflightError, match="unknown method 'newton'"):
        hinf_norm(m, method="newton")
    with pytest.raises(MeshflightError, match="mode 5 does not exist"):
        m.mode(5)


# --------------------------------------------------------------------------- low-rank Stein path
def packet_loss_mjls(seed, n, p=0.4, rank=1, N=2, m=2, q=3):
    """A_lost = A_recv + b cᵀ (rank ``rank``), the structure of a lossy channel; B, C, D differ too."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) / math.sqrt(n)
    A *= 0.85 / np.abs(np.linalg.eigvals(A)).max()
    b = 0.3 * rng.standard_normal((n, rank)) / math.sqrt(n)
    c = rng.standard_normal((rank, n)) / math.sqrt(n)
    Bm = rng.standard_normal((n, m))
    As = [A + k * (b @ c) for k in range(N)]
    Bs = [Bm + k * (b @ rng.standard_normal((rank, m))) for k in range(N)]
    C = rng.standard_normal((q, n))
    D = 0.1 * rng.standard_normal((q, m))
    pv = np.full(N, (1 - p) / (N - 1))
    pv[0] = p
    return MJLS(As, Bs, [C] * N, [D] * N, pv, 0.1)


@pytest.mark.slow   # suite budget: 10 min on 2 cores
@pytest.mark.parametrize("seed, n, rank, N", [(0, 20, 1, 2), (1, 24, 2, 2), (2, 20, 1, 3)])
def test_lowrank_path_matches_lmi_and_generic(seed, n, rank, N, monkeypatch):
    m = packet_loss_mjls(seed, n, rank=rank, N=N)
    game = ric.Game(list(m.A), list(m.B), list(m.C), list(m.D), m.P, m.P[0], True)
    # n² > 256: the low-rank SMW path; the rows [ΔA_j ΔB_j] span at most rank·(N − 1) directions
    assert game.lowrank is not None and game.lowrank.U[0].shape[1] <= rank * (N - 1)
    g_low = hinf_norm(m, method="riccati", tol=1e-6)
    g_lmi = hinf_norm(m, method="lmi")                     # Theorem 5.3 (eq. 5.6) via Clarabel
    assert g_low == pytest.approx(g_lmi, rel=1e-3)
    generic = ric.Game(list(m.A), list(m.B), list(m.C), list(m.D), m.P, m.P[0], True, ric.KernelOptions(lowrank=False))
    assert generic.lowrank is None
    # the generic path (GMRES + mean-closed-loop preconditioner) as the default hinf_norm uses
    monkeypatch.setattr(ric, "DEFAULT_OPTIONS", ric.KernelOptions(lowrank=False))
    assert hinf_norm(m, method="riccati", tol=1e-6) == pytest.approx(g_low, rel=5e-6)


def test_lowrank_inverse_matches_kronecker():
    # X − F̄ᵀXF̄ − W (Σ U_jᵀXU_j) Wᵀ = R solved by SMW against the n² × n² Kronecker system (n = 7).
    rng = np.random.default_rng(3)
    n, r = 7, 2
    F = rng.standard_normal((n, n))
    F *= 0.7 / np.abs(np.linalg.eigvals(F)).max()
    W = 0.3 * rng.standard_normal((n, r))
    U = [0.4 * rng.standard_normal((n, r)) for _ in range(2)]
    R = rng.standard_normal((n, n))
    R = R + R.T
    X = lr.LowRankInverse(F, W, U).solve(R)
    K = np.eye(n * n) - np.kron(F.T, F.T) - sum(np.kron(W @ u.T, W @ u.T) for u in U)   # row-major vec
    want = np.linalg.solve(K, R.reshape(-1)).reshape(n, n)
    assert np.allclose(X, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())


def test_schur_stein_matches_scipy():
    rng = np.random.default_rng(4)
    n = 150
    F = rng.standard_normal((n, n))
    F *= 0.999 / np.abs(np.linalg.eigvals(F)).max()
    R = rng.standard_normal((n, n))
    R = R @ R.T
    X = lr.SchurStein(F).solve(R)
    assert np.abs(X - F.T @ X @ F - R).max() <= 1e-11 * np.abs(X).max()      # residual of X − FᵀXF = R
    ref = __import__("scipy.linalg").linalg.solve_discrete_lyapunov(F.T, R)
    assert np.allclose(X, ref, rtol=1e-8, atol=1e-8 * np.abs(ref).max())


def test_deviation_factors_rank():
    rng = np.random.default_rng(5)
    n = 30
    A = rng.standard_normal((n, n))
    b, c = rng.standard_normal((n, 1)), rng.standard_normal((1, n))
    U, V = lr.deviation_factors([A, A + b @ c], [0.3, 0.7])
    assert V.shape == (n, 1)
    for j, (a, pj) in enumerate(zip([A, A + b @ c], [0.3, 0.7])):
        mean = 0.3 * A + 0.7 * (A + b @ c)
        assert np.allclose(U[j] @ V.T, math.sqrt(pj) * (a - mean), atol=1e-12 * np.abs(A).max())
    assert lr.deviation_factors([A, A + rng.standard_normal((n, n))], [0.5, 0.5]) is None   # full rank


# --------------------------------------------------------------------------- SMS margin
def test_sms_marginal_mode_is_not_sms():
    # One mode with ρ(A)² = 1 − 2e-13 (radius computed by hand): marginally stable, not SMS (SMS_MARGIN = 1e-9).
    a = math.sqrt(1 - 2e-13)
    m = MJLS([[[a]]], [[[1.0]]], [[[1.0]]], [[[0.0]]], [1.0])
    stable, radius = sms(m)
    assert radius == pytest.approx(1 - 2e-13, abs=1e-15) and not stable
    m2 = MJLS([[[math.sqrt(1 - 2e-9)]]], [[[1.0]]], [[[1.0]]], [[[0.0]]], [1.0])   # radius 1 − 2e-9: SMS
    assert sms(m2)[0]


def test_hinf_marginal_large_system_is_inf():
    # n = 30, two modes (N·n² > 1200: the Lyapunov SMS test of hinf_norm); one eigenvalue at √(1 − 2e-13).
    rng = np.random.default_rng(6)
    n = 30
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    lam = np.linspace(0.2, 0.8, n)
    lam[0] = math.sqrt(1 - 2e-13)
    A = Q @ np.diag(lam) @ Q.T
    B0 = rng.standard_normal((n, 1))
    m = MJLS([A, A], [B0, 0.5 * B0], [np.ones((1, n))] * 2, [np.zeros((1, 1))] * 2, [0.5, 0.5], 1.0)
    assert not sms(m)[0]
    assert hinf_norm(m) == math.inf
