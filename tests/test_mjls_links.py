"""Independent Bernoulli links: the moment form against full enumeration (issue 14).

References are independent of the code under test: the 2^k-mode
enumeration built by the linearizer itself mode by mode, second-moment
radii and H2 Gramians from dense Kronecker algebra written here, and the
Theorem 5.3 LMI (cvxpy + Clarabel) on the enumerated MJLS.
"""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import meshflight as mf
from meshflight.errors import AnalysisError
from meshflight.solvers.mjls import MJLS, h2_norm, sms
from meshflight.solvers.hinf import hinf_norm
from meshflight.solvers.mjls_links import IndependentLinksMJLS, LinkTerm

PLATOON = "topologies/examples/platoon_independent_links.toml"
UAV = "topologies/thesis/ch6_uav_mesh_leader.toml"


# -- independent references ---------------------------------------------------------------------
def kron_radius(m: MJLS) -> float:
    """ρ(Σ_j p_j A_j ⊗ A_j), dense (i.i.d. modes)."""
    p = m.P[0]
    return float(np.abs(np.linalg.eigvals(sum(pj * np.kron(a, a) for pj, a in zip(p, m.A)))).max())


def kron_h2(m: MJLS) -> float:
    """‖S‖₂ from Ḡ = Σ p_j (C_jᵀC_j + A_jᵀ Ḡ A_j) solved as one Kronecker linear system."""
    n, p = m.n_states, m.P[0]
    L = np.eye(n * n) - sum(pj * np.kron(a.T, a.T) for pj, a in zip(p, m.A))
    Q = sum(pj * c.T @ c for pj, c in zip(p, m.C))
    G = np.linalg.solve(L, Q.reshape(-1)).reshape(n, n)
    return math.sqrt(sum(pj * (np.trace(d.T @ d) + np.trace(b.T @ G @ b)) for pj, b, d in zip(p, m.B, m.D)))


def random_links(seed: int, k: int, n: int = 5, m: int = 2, q: int = 2, marginal: bool = False):
    """A stable moment-form system with k rank-1 or rank-2 links (optionally a mode at |λ| = 0.999)."""
    rng = np.random.default_rng(seed)
    A0 = rng.normal(size=(n, n))
    A0 *= 0.6 / max(abs(np.linalg.eigvals(A0)))
    if marginal:
        V = np.linalg.qr(rng.normal(size=(n, n)))[0]
        A0 = V @ np.diag([0.999] + list(rng.uniform(-0.5, 0.5, n - 1))) @ V.T
    links = []
    for i in range(k):
        r = 1 + i % 2
        L = rng.normal(size=(n + q, r)) * 0.3
        R = rng.normal(size=(r, n + m)) * 0.3
        if marginal:
            R[:, :n] -= (R[:, :n] @ V[:, :1]) @ V[:, :1].T   # the slow mode is untouched by the links
        links.append(LinkTerm(f"ch{i}", float(rng.uniform(0.05, 0.6)), L, R))
    return IndependentLinksMJLS(A0, rng.normal(size=(n, m)), rng.normal(size=(q, n)), rng.normal(size=(q, m)),
                                links, 0.1)


# -- the moment form itself ---------------------------------------------------------------------
@pytest.mark.parametrize("seed,k,marginal", [(0, 1, False), (1, 3, False), (2, 5, False), (3, 6, True),
                                             (4, 4, True)])
def test_radius_and_h2_equal_the_enumeration(seed, k, marginal):
    mm = random_links(seed, k, marginal=marginal)
    en = mm.enumerate()
    assert en.n_modes == 2 ** k and abs(en.P[0].sum() - 1) < 1e-12
    ok, r = sms(mm)
    assert r == pytest.approx(kron_radius(en), rel=1e-9, abs=1e-12)
    if r < 1:
        assert h2_norm(mm) == pytest.approx(kron_h2(en), rel=1e-6)


@pytest.mark.parametrize("seed,k", [(5, 2), (6, 4), (7, 3)])
def test_hinf_equals_the_lmi_on_the_enumeration(seed, k):
    mm = random_links(seed, k)
    got = hinf_norm(mm)
    ref = hinf_norm(mm.enumerate(), method="lmi")
    assert got.status == "success"
    assert got.gamma == pytest.approx(ref.gamma, rel=1e-4)
    lo, hi = got.bracket
    assert lo <= ref.gamma * (1 + 1e-6) and ref.gamma <= hi * (1 + 1e-6)
    assert mf.solvers.verify_certificate(mm, got.certificate) == (True, True)


def test_mean_and_second_moment_of_the_equivalent_are_exact():
    mm = random_links(8, 4)
    eq = mm.equivalent()
    en = mm.enumerate()
    W = np.diag(np.arange(1.0, mm.n_states + mm.n_outputs + 1))
    blk = lambda j, s: np.block([[s.A[j], s.B[j]], [s.C[j], s.D[j]]])
    for s in (eq, en):
        mean = sum(p * blk(j, s) for j, p in enumerate(s.P[0]))
        second = sum(p * blk(j, s).T @ W @ blk(j, s) for j, p in enumerate(s.P[0]))
        if s is eq:
            ref_mean, ref_second = mean, second
    np.testing.assert_allclose(mean, ref_mean, atol=1e-12)
    np.testing.assert_allclose(second, ref_second, rtol=1e-11, atol=1e-12)


def test_immutable_and_new_objects_for_new_probabilities():
    mm = random_links(9, 3)
    with pytest.raises(AttributeError):
        mm.dt = 1.0
    with pytest.raises(ValueError):
        mm.A0[0, 0] = 1.0
    other = mm.with_loss_probability(0.5, channel="ch1")
    assert list(other.loss_probabilities) == [mm.links[0].p, 0.5, mm.links[2].p]
    assert mm.links[1].p != 0.5
    per_link = mm.with_loss_probability([0.1, 0.2, 0.3])
    assert list(per_link.loss_probabilities) == [0.1, 0.2, 0.3]
    with pytest.raises(AnalysisError, match="no link named"):
        mm.with_loss_probability(0.5, channel="nope")
    with pytest.raises(AnalysisError, match="outside"):
        mm.with_loss_probability(1.5)


def test_enumeration_refused_beyond_4096_modes():
    mm = random_links(10, 13, n=2, m=1, q=1)
    with pytest.raises(AnalysisError, match="2\\^13 modes"):
        mm.enumerate()
    assert sms(mm)[0] in (True, False)          # the moment form itself still analyses


# -- extraction from topologies -----------------------------------------------------------------
def _independent(path, **over):
    n = over.get("pattern.followers")
    if n is not None and path == PLATOON:     # the shipped [analysis] names five followers
        over["analysis.outputs"] = [f"e{i}.e" for i in range(1, n + 1)] + [
            {"signal": f"u{i}.y", "weight": 0.1} for i in range(1, n + 1)]
    return mf.load(path, overrides={"channel.links": "independent", **over})


@pytest.mark.parametrize("path,over", [
    (PLATOON, {"pattern.followers": 3}),
    (PLATOON, {"pattern.followers": 4, "channel.policy": "zero"}),
    (UAV, {"pattern.rows": 2, "pattern.cols": 2, "channel.p": 0.3}),
])
def test_extracted_moment_form_equals_mode_by_mode_linearization(path, over):
    d = _independent(path, **over)
    mm = mf.linearize(d, reduce=False)
    full = mf.linearize(d, reduce=False, moment=False)
    assert isinstance(mm, IndependentLinksMJLS) and isinstance(full, MJLS)
    en = mm.enumerate()
    assert en.n_modes == full.n_modes == 2 ** len(d.channels)
    np.testing.assert_allclose(en.P[0], full.P[0], atol=1e-15)
    for X, Y in ((en.A, full.A), (en.B, full.B), (en.C, full.C), (en.D, full.D)):
        for a, b in zip(X, Y):
            np.testing.assert_allclose(a, b, atol=1e-12 * max(1.0, np.abs(b).max()))


def test_reduced_moment_form_norms_equal_the_enumeration():
    d = _independent(PLATOON, **{"pattern.followers": 3})
    mm, full = mf.linearize(d), mf.linearize(d, moment=False)
    assert mm.n_states == full.n_states
    h_m, h_f = hinf_norm(mm), hinf_norm(full, method="lmi")
    assert h_m.status == "success" and h_m.gamma == pytest.approx(h_f.gamma, rel=1e-4)
    assert h2_norm(mm) == pytest.approx(h2_norm(full), rel=1e-6)
    # the reduction keeps the block-triangular structure, so each radius is computed block by block
    # (identical followers' repeated eigenvalues never meet in one eigenproblem)
    assert sms(mm)[1] == pytest.approx(sms(full)[1], rel=1e-9)


def test_per_link_probability_override_and_sweep():
    d = _independent(PLATOON, **{"pattern.followers": 3, "ch_v2.p": 0.6})
    mm = mf.linearize(d)
    assert mm.channels == ["ch_v1", "ch_v2", "ch_v3"]
    assert list(mm.loss_probabilities) == [0.2, 0.6, 0.2]
    from meshflight.solvers.linearize import with_loss_probability
    swept = with_loss_probability(mm, 0.4)
    assert list(swept.loss_probabilities) == [0.4, 0.4, 0.4]
    # more loss on every link can only hurt: γ is monotone in p for this design
    g = [hinf_norm(with_loss_probability(mm, p)).gamma for p in (0.0, 0.3, 0.6)]
    assert g[0] < g[1] < g[2]


def test_flag_policy_switches_the_controller_in_the_lost_mode():
    # Eq 6.6 with the flag: w = (1 − λ)·received, so when the packet is lost the controller's
    # derivative with respect to the leader error is 0 and with respect to its own error K_p
    from meshflight.solvers._block_models import block_models
    d = mf.load(UAV, overrides={"channel.policy": "flag", "channel.p": 0.3})
    k = d.blocks["k_3_3"]
    ports = list(k.inputs)
    cols = np.cumsum([0] + [k.inputs[p].size for p in ports])
    lead = slice(cols[ports.index("leader_error")], cols[ports.index("leader_error") + 1])
    lost = block_models(d, {"leader_link": 0})[0]["k_3_3"]["D"]
    got = block_models(d, {"leader_link": 1})[0]["k_3_3"]["D"]
    assert np.abs(lost[:, lead]).max() == 0.0
    lam = d.formation.info["lambda"]
    own = slice(cols[ports.index("error")], cols[ports.index("error") + 1])
    np.testing.assert_allclose(got[:, lead], (1 - lam) / lam * got[:, own], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lost[:, own] * lam, got[:, own], rtol=1e-12, atol=1e-12)
    hold = mf.linearize(mf.load(UAV, overrides={"channel.policy": "hold", "channel.p": 0.3}), reduce=False)
    flag = mf.linearize(d, reduce=False)
    assert np.abs(hold.A[0] - flag.A[0]).max() > 1e-3          # lost mode: fallback ≠ hold
    np.testing.assert_array_equal(hold.A[1], flag.A[1])         # received: the same controller


def test_flag_with_independent_links_is_enumerated_or_refused():
    d = _independent(UAV, **{"pattern.rows": 2, "pattern.cols": 2, "channel.policy": "flag", "channel.p": 0.3})
    m = mf.linearize(d)
    assert isinstance(m, MJLS) and m.n_modes == 8         # flag readers chain two flag-dependent blocks
    with pytest.raises(AnalysisError, match="feedthrough"):
        mf.linearize(d, moment=True)


def test_links_option_is_checked():
    with pytest.raises(mf.errors.TopologyError, match="links must be one of"):
        mf.load(PLATOON, overrides={"channel.links": "each"})
    with pytest.raises(mf.errors.TopologyError, match="no table or block named 'ch_v9'"):
        mf.load(PLATOON, overrides={"channel.links": "independent", "ch_v9.p": 0.1})


def test_analyze_keeps_per_link_probabilities(tmp_path):
    # without --loss, analyze reports the model as loaded: one worse link is not reset to the others' p
    import json
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "meshflight.cli", "analyze", "examples/platoon_independent_links",
                          "--set", "ch_v3.p=0.5", "--json", "--quiet"], capture_output=True, text=True, cwd=tmp_path,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    mj = json.loads(out.stdout)["mjls"]
    assert mj["link_p"] == {"ch_v1": 0.2, "ch_v2": 0.2, "ch_v3": 0.5, "ch_v4": 0.2, "ch_v5": 0.2}
    m = mf.linearize(mf.load(PLATOON, overrides={"ch_v3.p": 0.5}))
    h = hinf_norm(m)
    assert mj["hinf"][0]["gamma"] == pytest.approx(h.gamma, rel=1e-4)
    assert mj["hinf"][0]["bracket"][0] <= h.bracket[1] and h.bracket[0] <= mj["hinf"][0]["bracket"][1]


def test_reduced_coordinates_and_projection():
    # ξ = projection · x and x = basis · ξ + (unobservable part): reduced A = projection · A · basis in every mode
    d = _independent(PLATOON, **{"pattern.followers": 3})
    raw, red = mf.linearize(d, reduce=False), mf.linearize(d)
    full_raw, full_red = mf.linearize(d, reduce=False, moment=False), mf.linearize(d, moment=False)
    T, E = red.projection, red.basis
    np.testing.assert_allclose(T @ E, np.eye(red.n_states), atol=1e-12)
    for theta in ([0, 0, 0], [1, 0, 1], [1, 1, 1]):
        np.testing.assert_allclose(T @ raw.at(theta)[0] @ E, red.at(theta)[0], atol=1e-12)
    for j in range(full_raw.n_modes):
        np.testing.assert_allclose(full_red.projection @ full_raw.A[j] @ full_red.basis, full_red.A[j], atol=1e-12)
        np.testing.assert_allclose(full_raw.C[j] @ full_red.basis, full_red.C[j], atol=1e-12)


def test_too_many_markov_links_are_refused_before_enumerating():
    # 7 Gilbert–Elliott links: 4^7 = 16384 joint modes > 4096 — one clear error, nothing linearized
    d = _independent(PLATOON, **{"pattern.followers": 7,
                                 "channel": {"type": "GilbertElliottChannel", "links": "independent"}})
    with pytest.raises(AnalysisError, match="16384 joint modes"):
        mf.linearize(d)
