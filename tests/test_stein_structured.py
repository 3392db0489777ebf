"""The structured Schur form of a block-triangular matrix and the search-free H∞ certificate (issue 14).

References: scipy.linalg.solve_discrete_lyapunov (dense Bartels–Stewart,
independent of the Schur form built here) for the Stein solutions; the
definition of a real Schur form (Q orthogonal, Q T Qᵀ = A, T upper
quasi-triangular); the moment route's γ search and its certificate (the
route the search-free one replaces at scale) for the norm of the 3×3 mesh;
Theorem 5.3 itself for the tampered certificates (no G proves a γ below a
certified lower bound).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg as sla

import meshflight as mf
from meshflight.solvers import _links_game as lg
from meshflight.solvers import _links_hinf as lh
from meshflight.solvers import _links_upper as lu
from meshflight.solvers import _stein_structured as ss
from meshflight.solvers._links_game import MomentGame
from meshflight.solvers._mjls_structure import triangular_blocks
from meshflight.solvers.hinf import HinfWarning

MESH = "topologies/examples/uav_mesh_independent_links.toml"


def block_triangular(seed, sizes, near_one=False):
    """A random matrix, block lower-triangular under a random permutation, ρ < 1; one eigenvalue 1 − 1e-6."""
    rng = np.random.default_rng(seed)
    n = sum(sizes)
    A = np.zeros((n, n))
    start = 0
    for i, b in enumerate(sizes):
        s = slice(start, start + b)
        D = rng.normal(size=(b, b))
        D *= 0.9 / max(abs(np.linalg.eigvals(D)))
        if near_one and i == len(sizes) // 2:
            w, V = np.linalg.eig(D)
            k = int(np.argmax(np.abs(w.imag) < 1e-12)) if np.any(np.abs(w.imag) < 1e-12) else None
            if k is None:
                D[:, :] = np.diag(np.r_[1 - 1e-6, 0.5 * np.ones(b - 1)])
            else:
                w = w.copy()
                w[k] = 1 - 1e-6
                D = np.real(V @ np.diag(w) @ np.linalg.inv(V))
        A[s, s] = D
        A[s, :start] = rng.normal(size=(b, start)) * (rng.random((b, start)) < 0.05) * 0.3
        start += b
    p = rng.permutation(n)
    return A[np.ix_(p, p)]


@pytest.mark.parametrize("seed,sizes,near_one", [(0, [1, 3, 2, 10, 4] * 8, False),
                                                 (1, [2, 7, 10, 1, 5] * 6, True),
                                                 (2, [10] * 15, False)])
def test_structured_schur_is_a_real_schur_form_and_solves_the_stein_equation(seed, sizes, near_one):
    A = block_triangular(seed, sizes, near_one)
    n = A.shape[0]
    T, Q = ss.structured_schur(A)
    np.testing.assert_allclose(Q.T @ Q, np.eye(n), atol=1e-13)
    np.testing.assert_allclose(Q @ T @ Q.T, A, atol=1e-13)
    assert not np.any(np.tril(T, -2)) and np.all(np.diag(T, -1)[:-1] * np.diag(T, -1)[1:] == 0)  # 1×1, 2×2 blocks
    # T's 1×1 and 2×2 blocks carry the diagonal blocks' eigenvalues (those of the whole A are ill-conditioned)
    lam = np.concatenate([np.linalg.eigvals(A[np.ix_(b, b)]) for b in triangular_blocks([A])])
    mine = lg._lr._quasi_eigs(T)
    assert max(np.abs(lam - x).min() for x in mine) < 1e-9 and max(np.abs(mine - x).min() for x in lam) < 1e-9
    rng = np.random.default_rng(seed + 10)
    R = rng.normal(size=(n, n))
    R = R @ R.T
    X = ss.structured_stein(A).solve(R)
    ref = sla.solve_discrete_lyapunov(A.T, R)          # X = AᵀXA + R, dense and independent
    res = lambda Y: np.abs(Y - A.T @ Y @ A - R).max() / np.abs(Y).max()
    assert res(X) < 1e-14
    # forward error ≤ κ·ε with κ ~ ‖X‖/‖R‖ (1 near 1 − 1e-6: measured 5e5, scipy's residual 3e-14, ours 3e-15)
    kappa = max(1.0, np.abs(ref).max() / np.abs(R).max())
    assert np.abs(X - ref).max() <= 1e-10 * kappa * np.abs(ref).max()
    if near_one:
        assert kappa > 1e4


def test_no_structure_no_form(monkeypatch):
    rng = np.random.default_rng(3)
    assert ss.structured_schur(rng.normal(size=(40, 40))) is None           # one strongly connected block
    A = block_triangular(4, [7, 3])
    assert ss.structured_schur(A) is not None
    monkeypatch.setattr(ss, "MAX_BLOCK", 6)
    assert ss.structured_schur(A) is None                                   # a block too large to pay off
    assert ss.structured_schur(A, triangular_blocks([A])) is None


@pytest.fixture(scope="module")
def mesh2():
    from test_mjls_links import UAV, _independent
    return mf.linearize(_independent(UAV, **{"pattern.rows": 2, "pattern.cols": 2, "channel.p": 0.3}))


@pytest.fixture(scope="module")
def mesh3():
    return mf.linearize(mf.load(MESH))          # 139 states, 8 independent links, 22 diagonal blocks


def _mean_open_loop_stein(mesh):
    A, _, C, _ = mesh.mean()
    Q = C.T @ C
    X = ss.structured_stein(A).solve(Q)
    ref = sla.solve_discrete_lyapunov(A.T, Q)
    assert len(triangular_blocks([A])) > 1
    assert np.abs(X - ref).max() <= 1e-10 * np.abs(ref).max()


def test_structured_stein_of_the_2x2_mesh_mean_open_loop(mesh2):
    _mean_open_loop_stein(mesh2)


@pytest.mark.slow
def test_structured_stein_of_the_3x3_mesh_mean_open_loop(mesh3):
    _mean_open_loop_stein(mesh3)


def test_moment_stein_with_the_structured_preconditioner_at_a_gain(mesh2, monkeypatch):
    n, m = mesh2.n_states, mesh2.n_inputs
    K = 1e-3 * np.random.default_rng(5).normal(size=(m, n))
    R = np.eye(n)
    dense = MomentGame(mesh2).stein([K])             # n ≤ REUSE_STATES: a dense Schur form of F̄ = Ā + B̄K
    X_ref = dense.solve([R], rtol=1e-11)[0]
    monkeypatch.setattr(lg, "REUSE_STATES", 20)
    game = MomentGame(mesh2)
    st = game.stein([K])
    X = st.solve([R], rtol=1e-11)[0]
    assert game.ref[0][1] is None                    # the open loop's structured form: not rebuilt for this gain
    assert 0 < st.iterations <= lg.REBUILD_ITERATIONS
    assert np.abs(X - X_ref).max() <= 1e-9 * np.abs(X_ref).max()
    assert np.abs(X - st.apply(X) - R).max() <= 1e-9 * np.abs(X).max()


def _search_free(mf, tol=1e-3):
    mp = pytest.MonkeyPatch()
    mp.setattr(lu, "SEARCH_FREE_STATES", 0)          # the route of n > 600, taken here at any size
    try:
        return mf_hinf(mf, tol=tol, route="moment")
    finally:
        mp.undo()


def mf_hinf(*a, **k):
    return mf.solvers.hinf_norm(*a, **k)


def _check_search_free(mm, h, ref):
    """The search-free result: certified within tol around the γ search's bracket, re-checked, tamper-proof."""
    assert h.status == "success" and h.detail["route_kind"] == "search-free"
    lo, hi = h.bracket
    assert hi / lo - 1 <= 1e-3 and h.certificate.upper.kind == "moment"
    assert ref.status == "success" and lo <= ref.bracket[1] and ref.bracket[0] <= hi
    assert mf.solvers.verify_certificate(mm, h.certificate) == (True, True)
    up = h.certificate.upper
    G = up.G[0]
    assert lh.check_upper(mm, G, up.gamma, up.eps).passed
    assert not lh.check_upper(mm, 0.98 * G, up.gamma, up.eps).passed                  # G scaled: Λ indefinite
    assert not lh.check_upper(mm, G, lo * (1 - 1e-3), up.eps).passed                  # γ below the lower end
    bad = dataclasses.replace(h.certificate, upper=dataclasses.replace(up, gamma=lo * 0.999))
    assert mf.solvers.verify_certificate(mm, bad)[0] is False


def test_search_free_route_on_the_2x2_mesh(mesh2):
    # measured: [75.88133, 75.91927] against the γ search's [75.88133, 75.88254] (64 states, 3 links)
    _check_search_free(mesh2, _search_free(mesh2), mf_hinf(mesh2, tol=1e-4, route="moment"))


def test_search_free_route_refuses_when_the_sinusoid_is_below_the_norm():
    from test_mjls_links import random_links
    mm = random_links(6, 4, n=12)
    ref = mf_hinf(mm.enumerate(), method="lmi").gamma             # the Theorem 5.3 LMI on the 16-mode enumeration
    with pytest.warns(HinfWarning):
        h = _search_free(mm)
    lo, hi = h.bracket
    assert h.status == "numerical_trouble" and hi / lo - 1 > 1e-3             # measured [15.52, 34.02]
    assert lo <= ref * (1 + 1e-6) and ref <= hi
    assert mf.solvers.verify_certificate(mm, h.certificate) == (True, True)


@pytest.mark.slow
def test_search_free_route_certifies_the_3x3_mesh(mesh3):
    # the γ search of the moment route at tol 1e-4 is the reference (the route the search-free one replaces)
    _check_search_free(mesh3, _search_free(mesh3), mf_hinf(mesh3, tol=1e-4, route="moment"))   # [109.28436, 109.28619]
