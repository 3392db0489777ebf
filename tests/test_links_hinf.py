"""The moment route of the H∞ norm (independent links, issue 14) against the enumeration, and its checks.

References: the Theorem 5.3 LMI (cvxpy + Clarabel) on the 2^k-mode
enumeration, the mode-by-mode Riccati game and Stein operator of the
enumerated MJLS (:class:`~meshflight.solvers._mjls_riccati.Game`), and the
theorem itself (no G can certify a γ below a certified lower bound).
"""
from __future__ import annotations

import importlib

import numpy as np
import pytest
import scipy.sparse as sp

import meshflight as mf
from meshflight.errors import MeshflightError
from meshflight.solvers import _link_extraction as lx
from meshflight.solvers import _links_hinf as lh
from meshflight.solvers import _mjls_riccati as ric
from meshflight.solvers._links_game import MomentGame
from meshflight.solvers.hinf import hinf_norm

from test_mjls_links import PLATOON, _independent, random_links

lin = importlib.import_module("meshflight.solvers.linearize")    # the module, not the function


def _game_of(en):
    p = en.P[0]
    return ric.Game(list(en.A), list(en.B), list(en.C), list(en.D), np.tile(p, (en.n_modes, 1)), p, True)


def test_moment_hamiltonian_and_stein_operator_equal_the_enumerated_game():
    mm = random_links(11, 6, n=7)
    en = mm.enumerate()
    rng = np.random.default_rng(0)
    X = rng.normal(size=(7, 7))
    G = X @ X.T
    K = rng.normal(size=(mm.n_inputs, 7)) * 0.2
    ref, got = _game_of(en), MomentGame(mm)
    np.testing.assert_allclose(got.hamiltonian([G])[0], ref.hamiltonian([G])[0], rtol=1e-12, atol=1e-12)
    F = ref.closed_loop([K])
    LX = sum(p * f.T @ G @ f for p, f in zip(en.P[0], F))
    st = got.stein([K])
    np.testing.assert_allclose(st.apply(G), LX, rtol=1e-12, atol=1e-12)
    Y = st.solve([np.eye(7)])[0]               # Kronecker LU (n ≤ DENSE_STATES)
    np.testing.assert_allclose(Y - st.apply(Y), np.eye(7), atol=1e-10)


def test_gmres_stein_solve_of_a_larger_moment_form():
    mm = random_links(12, 5, n=30)             # n > DENSE_STATES: GMRES preconditioned by the mean Stein solve
    st = MomentGame(mm).stein([np.zeros((mm.n_inputs, 30))])
    Y = st.solve([np.eye(30)], rtol=1e-11)[0]
    assert st.iterations > 0
    assert np.abs(Y - st.apply(Y) - np.eye(30)).max() < 1e-8 * np.abs(Y).max()


@pytest.mark.parametrize("seed,k,n", [(5, 2, 5), (6, 4, 5), (13, 8, 4), (14, 2, 25)])
def test_moment_route_equals_the_lmi_on_the_enumeration(seed, k, n):
    mm = random_links(seed, k, n=n)
    got = hinf_norm(mm, route="moment")
    ref = hinf_norm(mm.enumerate(), method="lmi")
    assert got.status == "success" and got.detail["route"] == "moment"
    assert got.certificate.upper.kind == "moment"
    assert got.gamma == pytest.approx(ref.gamma, rel=1e-4)
    lo, hi = got.bracket
    assert lo <= ref.gamma * (1 + 1e-6) and ref.gamma <= hi * (1 + 1e-6)
    assert mf.solvers.verify_certificate(mm, got.certificate) == (True, True)
    # Theorem 5.3: no G satisfies the strict inequality below the norm, so the check must refuse there
    assert not lh.check_upper(mm, got.certificate.upper.G[0], 0.99 * lo).passed


def test_moment_route_equals_the_equivalent_route_on_the_platoon():
    mm = mf.linearize(_independent(PLATOON, **{"pattern.followers": 3}))
    a, b = hinf_norm(mm, route="moment"), hinf_norm(mm, route="equivalent")
    assert a.status == b.status == "success"
    assert a.gamma == pytest.approx(b.gamma, rel=1e-4)
    assert max(a.bracket[0], b.bracket[0]) <= min(a.bracket[1], b.bracket[1])   # both brackets hold the norm


def test_route_selection_and_argument():
    small = random_links(5, 2)
    assert not lh.moment_route(small)          # the equivalent's kernels for small systems
    big = random_links(5, 30, n=200, q=100)
    assert lh.moment_route(big)
    with pytest.raises(MeshflightError, match="route must be"):
        hinf_norm(small, route="enumerate")


def test_affinity_check_catches_interacting_links():
    d = _independent(PLATOON, **{"pattern.followers": 3}).build()
    sig = lin._resolve(d, None, None)
    chans = d.channels
    names, _ = lin._state_names(d, True)
    idx = np.arange(len(names))

    def model(modes, added, extras, sparse=False):       # a θ₁θ₂ product term: not affine in the flags
        out = list(lin._mode_model(d, sig, modes, True, None, added, extras, "auto", {}, sparse))
        if modes[chans[0].name] and modes[chans[1].name]:
            n = out[0].shape[0]
            out[0] = out[0] + 1e-3 * (sp.eye(n, format="csr") if sparse else np.eye(n))
        return tuple(out)
    with pytest.raises(lx.NotAffine, match="differs from the closed loop in A by 0.001"):
        lx.moment_form(d, sig, chans, True, None, names, idx, model)


def test_lyapunov_bracket_holds_the_norm_and_is_rechecked():
    import dataclasses
    mm = random_links(6, 4)
    ref = hinf_norm(mm.enumerate(), method="lmi").gamma
    cert = lh.lyapunov_bracket(mm)
    assert cert.upper.kind == "moment" and cert.upper.passed and cert.lower.passed
    assert cert.lower.gamma <= ref * (1 + 1e-6) and ref <= cert.upper.gamma
    assert mf.solvers.verify_certificate(mm, cert) == (True, True)
    # inflated claims are refused by the re-check: a lower bound above the norm, an upper one below it
    bad = dataclasses.replace(cert, lower=dataclasses.replace(cert.lower, gamma=1.01 * ref),
                              upper=dataclasses.replace(cert.upper, gamma=0.99 * ref))
    assert mf.solvers.verify_certificate(mm, bad) == (False, False)


def test_stein_solves_reuse_one_schur_preconditioner_across_gains(monkeypatch):
    from meshflight.solvers import _links_game as lg
    monkeypatch.setattr(lg, "REUSE_STATES", 10)
    mm = random_links(12, 5, n=30)
    game = MomentGame(mm)
    rng = np.random.default_rng(1)
    first = game.stein([np.zeros((mm.n_inputs, 30))])
    first.solve([np.eye(30)])
    ref = game.ref[0]
    second = game.stein([0.01 * rng.normal(size=(mm.n_inputs, 30))])    # a nearby gain: the old Schur form
    Y = second.solve([np.eye(30)], rtol=1e-11)[0]
    assert game.ref[0] is ref and second.iterations <= lg.REBUILD_ITERATIONS
    assert np.abs(Y - second.apply(Y) - np.eye(30)).max() < 1e-8 * np.abs(Y).max()
    monkeypatch.setattr(lg, "REBUILD_ITERATIONS", 0)                    # any iteration: rebuilt at the new gain
    third = game.stein([0.05 * rng.normal(size=(mm.n_inputs, 30))])
    Y = third.solve([np.eye(30)], rtol=1e-11)[0]
    assert game.ref[0] is not ref and game.ref[0][1] is third.Fbar
    assert np.abs(Y - third.apply(Y) - np.eye(30)).max() < 1e-8 * np.abs(Y).max()
