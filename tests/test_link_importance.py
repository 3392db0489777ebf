"""Which links matter (issue 15 item 3): link_ranking, ∂γ/∂p_i by the envelope theorem, upgrade_frontier.

Sources of the asserted numbers:

* ∂γ/∂p_i (Riccati dual) against central finite differences of γ*(p), the
  fold of the Riccati game found by bisection on Newton-test verdicts alone
  (no dual, no derivative formula), each γ* inside hinf_norm's certified
  bracket at its p — the issue's acceptance, 1e-3 relative;
* the same derivative from the dual variable of the moment-form LMI solved by
  cvxpy + Clarabel (an independent SDP, built from the link terms, not the
  2k-mode equivalent);
* γ with a link ideal against hinf_norm of the 2^k-mode enumeration
  (``m.enumerate()``, another model of the same formation); "not SMS" against
  the spectral radius of the dense Kronecker second-moment operator (numpy).
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

import meshflight as mf
from meshflight.components.errors import AnalysisError
from meshflight.solvers import _link_envelope as env
from meshflight.solvers import link_importance as li
from meshflight.solvers.mjls_links import IndependentLinksMJLS, LinkTerm

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PLATOON = os.path.join(ROOT, "topologies", "examples", "platoon_independent_links.toml")
MESH = os.path.join(ROOT, "topologies", "examples", "uav_mesh_independent_links.toml")


@pytest.fixture(scope="module")
def platoon():
    return mf.linearize(mf.load(PLATOON))


def random_links(seed=3, n=4, k=3, p=0.3):
    """A random SMS moment form: 4 states, 1 input, 2 outputs, 3 rank-one links."""
    rng = np.random.default_rng(seed)
    A0 = rng.standard_normal((n, n))
    A0 *= 0.5 / max(abs(np.linalg.eigvals(A0)))
    B0, C0, D0 = rng.standard_normal((n, 1)), rng.standard_normal((2, n)), 0.1 * rng.standard_normal((2, 1))
    links = [LinkTerm(f"ch{i}", p, 0.4 * rng.standard_normal((n + 2, 1)), 0.4 * rng.standard_normal((1, n + 1)))
             for i in range(k)]
    return IndependentLinksMJLS(A0, B0, C0, D0, links, 0.1)


def fold_gamma(m, guess):
    """γ* = the smallest γ with a stabilizing Riccati solution, to 1e-11 relative (Newton verdicts only)."""
    g, _, _, gap = env._fold(env._game(m), guess * (1 - 2e-3), guess * (1 + 2e-3), 1e-11)
    assert gap <= 1e-10
    return g


def central_differences(m, g0, h, links=None):
    out = []
    for i in (range(m.n_links) if links is None else links):
        ps = m.loss_probabilities
        up, dn = ps.copy(), ps.copy()
        up[i] += h
        dn[i] -= h
        out.append((fold_gamma(m.with_loss_probability(up), g0) - fold_gamma(m.with_loss_probability(dn), g0))
                   / (2 * h))
    return np.array(out)


def test_envelope_derivative_matches_finite_differences_on_the_platoon(platoon):
    d = li.dgamma_dp(platoon)
    assert d["status"] == "estimate"
    fd = central_differences(platoon, d["gamma"], 1e-3)
    # the acceptance: 1e-3 relative (measured 1e-4: the O(h²) and the fold's √gap)
    np.testing.assert_allclose(d["dgamma_dp"], fd, rtol=1e-3)
    # every link matters at p = 0.2 (a lost leader packet is held): derivatives 0.057 … 0.068
    assert np.all(fd > 0.05) and np.all(fd < 0.08)


def test_fold_lies_in_the_certified_bracket(platoon):
    # The finite differences above use γ* from Newton verdicts; hinf_norm certifies it both ways.
    r = mf.solvers.hinf_norm(platoon, tol=1e-4)
    assert r.status == "success"
    g = fold_gamma(platoon, float(r))
    assert r.bracket[0] <= g <= r.bracket[1]


def test_random_system_riccati_lmi_and_finite_differences_agree():
    m = random_links()
    ric = li.dgamma_dp(m)
    lmi = li.dgamma_dp(m, method="lmi")
    fd = central_differences(m, ric["gamma"], 1e-3)
    assert ric["status"] == "estimate"
    np.testing.assert_allclose(ric["dgamma_dp"], fd, rtol=1e-3)
    np.testing.assert_allclose(lmi["dgamma_dp"], fd, rtol=1e-3)
    assert abs(lmi["gamma"] / ric["gamma"] - 1) < 1e-5         # the SDP's optimum and the Riccati fold
    assert np.all(np.abs(fd) > 1e-2)                           # not a vacuous comparison of zeros


def test_dual_is_the_worst_case_second_moment():
    # Complementary slackness tr(ZΛ) = 0 with Λ assembled from the model (E|z|² = γ² E|w|² in steady state)
    m = random_links(seed=5)
    d = env.riccati_dual(m, float(mf.solvers.hinf_norm(m)))
    n, q = m.n_states, m.n_outputs
    W = np.zeros((n + q, n + q))
    W[:n, :n], W[n:, n:] = d["G"], np.eye(q)
    Mbar = env._mean_block(m)
    E = Mbar.T @ W @ Mbar + sum(t.variance * (t.dense().T @ W @ t.dense()) for t in m.links)
    Lam = E - np.block([[d["G"], np.zeros((n, 1))], [np.zeros((1, n)), d["gamma"] ** 2 * np.eye(1)]])
    assert abs(np.trace(d["Z"] @ Lam)) < 1e-6 * np.trace(d["Z"]) * d["gamma"] ** 2
    assert 1 - d["rho"] < 1e-4 and d["psd_error"] < 1e-9


@pytest.mark.slow
def test_platoon_lmi_dual_close_to_riccati(platoon):
    # Clarabel's optimum on this badly scaled LMI is ~3e-4 high (docs/api.md: certified numbers), so the
    # two routes agree to ~2 % here (1e-3 on the well-scaled random system above)
    ric = li.dgamma_dp(platoon)
    lmi = li.dgamma_dp(platoon, method="lmi")
    np.testing.assert_allclose(lmi["dgamma_dp"], ric["dgamma_dp"], rtol=2.5e-2)


def kron_radius(m):
    """ρ of X ↦ E[A X Aᵀ] from the dense Kronecker matrix of the enumeration (numpy only)."""
    e = m.enumerate()
    p = np.asarray(e.P[0])
    T = sum(pj * np.kron(A, A) for pj, A in zip(p, e.A))
    return max(abs(np.linalg.eigvals(T)))


@pytest.mark.slow
def test_ranking_on_the_platoon(platoon):
    rows = li.link_ranking(platoon, budget=2.0)
    assert [r["rank"] for r in rows] == [1, 2, 3, 4, 5]
    top = rows[0]
    # γ with the top link ideal: hinf_norm of the enumerated 2^5-mode MJLS (16 modes of positive probability)
    ps = platoon.loss_probabilities.copy()
    ps[top["index"]] = 0.0
    ref = mf.solvers.hinf_norm(platoon.with_loss_probability(ps).enumerate(), tol=1e-4)
    assert top["status_ideal"] == "success" and ref.status == "success"
    assert abs(top["gamma_ideal"] / float(ref) - 1) < 1e-4
    # a link always lost: the held leader packet is never refreshed, an eigenvalue 1 of the second-moment
    # operator (dense Kronecker radius 1 − 8e-15 measured): marginal, not SMS
    ps[top["index"]] = 1.0
    assert kron_radius(platoon.with_loss_probability(ps)) >= 1.0 - 1e-9
    assert all(r["status_lost"] == "not_sms" and r["range"] == math.inf for r in rows)
    # every range is infinite, so the derivative decides: ranks equal the derivative's
    assert [r["derivative_rank"] for r in rows] == [1, 2, 3, 4, 5]
    assert all(rows[k]["dgamma_dp"] >= rows[k + 1]["dgamma_dp"] for k in range(4))
    # budget K = 2: γ(ideal) = 0.6606 (certified); every single ideal link meets 2γ(ideal), no lost one does
    assert abs(rows.ideal["gamma"] - 0.66063) < 1e-4
    assert all(r["meets_budget_ideal"] is True and r["meets_budget_lost"] is False for r in rows)
    # an ideal link lowers γ below the operating point's
    assert all(r["bracket_ideal"][1] < rows.operating["bracket"][0] for r in rows)
    text = li.ranking_text(rows)
    assert text.splitlines()[2].split()[1] == top["link"] and "0.7114" in text


def test_rows_do_not_depend_on_the_executor():
    m = random_links(seed=7)
    calls = []
    serial = li.link_ranking(m, tol=1e-4, progress=lambda done, total, row: calls.append((done, total)))
    pooled = li.link_ranking(m, tol=1e-4, executor=2)
    assert calls == [(k, 7) for k in range(1, 8)]          # 1 operating point + 2 × 3 links, one count
    assert [dict(r) for r in serial] == [dict(r) for r in pooled]
    assert serial.operating == pooled.operating


def test_ranking_range_against_the_enumeration():
    m = random_links(seed=7)
    rows = li.link_ranking(m, tol=1e-5)
    for r in rows:
        for key, val in (("ideal", 0.0), ("lost", 1.0)):
            ps = m.loss_probabilities.copy()
            ps[r["index"]] = val
            ref = mf.solvers.hinf_norm(m.with_loss_probability(ps).enumerate(), method="lmi", tol=1e-5)
            lo, hi = r[f"bracket_{key}"]
            assert r[f"status_{key}"] == "success"
            assert lo * (1 - 1e-6) <= float(ref) <= hi * (1 + 1e-6)
    ranges = [r["range"] for r in rows]
    assert ranges == sorted(ranges, reverse=True) and ranges[-1] != ranges[0]


def test_upgrade_frontier_on_a_random_system():
    m = random_links(seed=7)
    rows = li.link_ranking(m, budget=1.5)
    up = li.upgrade_frontier(m, rows, 1.5, p_tol=2e-3)
    assert [u["k"] for u in up] == [0, 1, 2, 3]
    assert up[-1]["status"] == "all_p" and up[-1]["p_max"] == 1.0    # every link ideal: γ = γ(ideal)
    level = up[0]["level"]
    for u in up[:-1]:
        if u["status"] != "certified":
            continue
        a, b = u["bracket"]
        assert b - a <= 2e-3
        # independent check by the Riccati fold: γ*(p_max) ≤ level < γ*(first failure)
        at = li._CommonLoss(m, [rows[j]["index"] for j in range(u["k"])])
        ga = mf.solvers.hinf_norm(at(a), tol=1e-6)
        gb = mf.solvers.hinf_norm(at(b), tol=1e-6)
        assert ga.bracket[1] <= up[0]["fail_level"] and gb.bracket[0] >= level * (1 - 1e-9)
    certified = [u["p_max"] for u in up if u["p_max"] is not None]
    assert certified == sorted(certified)         # upgrading one more link never lowers p_max here


def test_bad_input(platoon):
    with pytest.raises(AnalysisError, match="moment form"):
        li.link_ranking(platoon.enumerate())
    with pytest.raises(AnalysisError, match="outside"):
        li.link_ranking(platoon, p=1.5)
    with pytest.raises(AnalysisError, match="budget"):
        li.upgrade_frontier(platoon, [], 0.5)
    with pytest.raises(AnalysisError, match="method"):
        li.dgamma_dp(platoon, method="newton")


def test_public_names_are_documented():
    from test_docstrings import documented
    import inspect
    for name in li.__all__:
        obj = getattr(li, name)
        params = [p for p in inspect.signature(obj).parameters if not p.startswith("_") and p != "self"]
        missing = set(params) - documented(obj.__doc__)
        assert not missing, f"{name}: undocumented {missing}"


@pytest.mark.slow
def test_mesh_ranks_the_first_rank_first():
    # issue 15 item 4: the leader's neighbours v_1_2, v_2_1 get the two most important links
    m = mf.linearize(mf.load(MESH))
    rows = li.link_ranking(m, tol=1e-3, executor=2)
    assert {rows[0]["link"], rows[1]["link"]} == {"ch_v_1_2", "ch_v_2_1"}
    assert {r["link"] for r in rows if r["derivative_rank"] <= 2} == {"ch_v_1_2", "ch_v_2_1"}
    assert rows[-1]["link"] == "ch_v_3_3"
    # the derivative of v_2_1 against central differences of the Riccati fold with h = 0.01 (at h = 1e-3 the
    # fold's ~4e-5 reproducibility on this mesh gives ±2 %; benchmarks/bench_link_ranking.py)
    i = m.channels.index("ch_v_2_1")
    d = rows.operating["dgamma_dp"][i]
    vals = []
    for s in (1, -1):
        ps = m.loss_probabilities.copy()
        ps[i] += s * 0.01
        g1 = rows.operating["fold"]["gamma"] + s * 0.01 * d
        vals.append(env._fold(env._game(m.with_loss_probability(ps)), g1 * (1 - 3e-3), g1 * (1 + 3e-3), 1e-9)[0])
    assert d == pytest.approx((vals[0] - vals[1]) / 0.02, rel=1e-3)


def test_figure_colours_the_most_important_link_widest(tmp_path):
    import re
    from meshflight.link_figure import link_importance_figure
    d = mf.load(PLATOON)
    # rows as link_ranking returns them (ranges given here: the drawing is under test, not the numbers)
    ranges = {"ch_v1": 0.3, "ch_v2": 0.1, "ch_v3": 0.2, "ch_v4": 0.05, "ch_v5": 0.01}
    rows = [dict(link=k, rank=n, range=v, dgamma_dp=v) for n, (k, v) in
            enumerate(sorted(ranges.items(), key=lambda kv: -kv[1]), 1)]
    out = link_importance_figure(d, rows, str(tmp_path / "links.svg"))
    svg = open(out, encoding="utf-8").read()
    widths = {}
    for name in ranges:
        g = re.search(rf'<g id="link:{name}">(.*?)</g>', svg, re.S)
        assert g, name
        w = re.search(r"stroke-width:\s*([0-9.]+)", g.group(1))
        widths[name] = float(w.group(1)) if w else 1.0          # matplotlib omits the SVG default width 1
    # width 1 + 3·(range − min)/(max − min) points: the widest is ch_v1 (range 0.3), the thinnest ch_v5
    assert max(widths, key=widths.get) == "ch_v1" and min(widths, key=widths.get) == "ch_v5"
    assert widths["ch_v1"] / widths["ch_v5"] == pytest.approx(4.0, rel=1e-6)
    with pytest.raises(mf.MeshflightError, match="not a block"):
        link_importance_figure(d, [dict(rows[0], link="nope")], str(tmp_path / "x.svg"))
