"""Communication requirements (issue 15): the certified budget test, the p_max search, the frontier, the CLI.

Sources of the asserted numbers: closed forms (a family whose norm is known
exactly), python-control's H∞ norm, a direct bisection on p with the LMI of
eq. 5.6 (cvxpy + Clarabel, not the Riccati code that the budget test uses).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import meshflight as mf
from meshflight.components.errors import AnalysisError, TopologyError
from meshflight.solvers.mjls import MJLS
from meshflight.solvers.requirements import budget_test, frontier, max_loss, requirements
from meshflight.topologies.rebuild import with_sample_time

LOSSY = "topologies/examples/platoon_leader_lossy.toml"


def _family(f, a=0.5):
    """x⁺ = a x + w, z = c_θ x with E c_θ² = f(p): ‖S‖∞ = √f(p) / (1 − a) exactly.

    x does not depend on the modes, so no disturbance can exploit them:
    E‖z‖² = E c² Σ x², and the LTI part 1/(z − a) has peak gain 1/(1 − a) at ω = 0.
    Two modes, c₀ = 1 and c₁ = √(2 f − 1) with probabilities 1/2 (f ≥ 1/2).
    """
    def at(p):
        c1 = math.sqrt(2 * f(p) - 1)
        return MJLS([[[a]], [[a]]], [[[1.0]], [[1.0]]], [[[1.0]], [[c1]]], [[[0.0]], [[0.0]]], [0.5, 0.5], 0.1)
    return at, (lambda p: math.sqrt(f(p)) / (1 - a))


def test_budget_test_verdicts_match_the_closed_form_norm():
    at, gamma = _family(lambda p: 1 + 8 * p)
    g = gamma(0.3)
    for level, want in ((1.01 * g, "meets"), (0.99 * g, "fails")):
        r = budget_test(at(0.3), level)
        assert r["verdict"] == want, r
        lo, hi = r["gamma_bracket"]
        assert lo <= g <= hi


def test_budget_test_agrees_with_python_control_on_one_mode():
    import control as ct
    rng = np.random.default_rng(5)
    A = rng.normal(size=(4, 4))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    B, C, D = rng.normal(size=(4, 2)), rng.normal(size=(3, 4)), 0.1 * rng.normal(size=(3, 2))
    g = ct.norm(ct.ss(A, B, C, D, 0.1), p="inf")
    m = MJLS([A], [B], [C], [D], [1.0], 0.1)
    assert budget_test(m, 1.001 * g)["verdict"] == "meets"
    assert budget_test(m, 0.999 * g)["verdict"] == "fails"


def test_not_sms_fails_and_bad_levels_are_refused():
    m = MJLS([[[1.2]], [[0.1]]], [[[1.0]], [[1.0]]], [[[1.0]], [[1.0]]], [[[0.0]], [[0.0]]], [0.9, 0.1], 0.1)
    r = budget_test(m, 1e6)
    assert r["verdict"] == "fails" and "not second-moment stable" in r["how"]
    with pytest.raises(AnalysisError):
        budget_test(m, -1.0)
    with pytest.raises(AnalysisError):
        budget_test(m, 2.0, fail_level=1.0)


def test_max_loss_finds_the_closed_form_crossing():
    # γ(p)² = (1 + 8p) / 0.25: γ(0) = 2, the budget 2·γ(0) = 4 is reached at p = 3/8
    at, gamma = _family(lambda p: 1 + 8 * p)
    r = max_loss(at, 2 * gamma(0.0), p_tol=1e-3)
    assert r["status"] == "certified"
    lo, hi = r["bracket"]
    assert lo <= 0.375 <= hi and hi - lo <= 1e-3
    assert r["p_max"] == lo
    # p = 3/8 itself is a bisection point where γ equals the level: undecided, and honestly so
    assert [t["p"] for t in r["tests"] if t["verdict"] == "undecided"] == [0.375] == r["undecided"]


def test_max_loss_reports_the_first_crossing_and_the_all_p_case():
    # γ² ∝ 1 + 12 p (1 − p): rises above the level 1 + 12·0.16 (p = 0.2) and comes back at p = 0.8
    f = lambda p: 1 + 12 * p * (1 - p)      # noqa: E731
    at, gamma = _family(f)
    r = max_loss(at, gamma(0.2), p_tol=1e-3, grid=11)
    assert r["status"] == "certified" and r["bracket"][0] <= 0.2 <= r["bracket"][1]
    # the budget is met at every p (the peak f = 4 at p = 1/2 stays below)
    r = max_loss(at, 1.01 * gamma(0.5), grid=11)
    assert r["status"] == "all_p" and r["p_max"] == 1.0 and r["bracket"] == [1.0, None]
    # not even p = 0 meets
    r = max_loss(at, 0.9 * gamma(0.0))
    assert r["status"] == "none" and r["p_max"] is None


def test_max_loss_checks_its_arguments():
    at, _ = _family(lambda p: 1 + p)
    for kw in (dict(p_range=(0.5, 0.2)), dict(grid=1), dict(grid=[0.4, 0.2])):
        with pytest.raises(AnalysisError):
            max_loss(at, 3.0, **kw)


@pytest.fixture(scope="module")
def lossy():
    d = mf.load(LOSSY)
    return d, mf.linearize(d)


def _lmi_gamma(models, p):
    from meshflight.solvers import _hinf_lmi
    return _hinf_lmi.solve(models.at(p))[0]


def test_platoon_p_max_matches_a_direct_lmi_bisection(lossy):
    """Acceptance of issue 15: T = 0.1 s, budget 2, p_max within 1e-3 of a bisection on p with the LMI.

    A bisection with the LMI (Clarabel's γ, no certificate involved) that
    starts from [p_max − 5e-4, p_hi + 5e-4] keeps its crossing inside it when
    the LMI is below the budget at the lower end and above at the upper end;
    that interval is within 1e-3 of p_max, so every bisection step of the
    LMI would land within 1e-3.  (Three SDPs instead of fifteen: each costs
    seconds.)
    """
    from meshflight.solvers.sweep import _Models
    d, m = lossy
    (row,) = frontier([(0.1, m)], 2.0, gamma_at_p_max=False)
    assert row["status"] == "certified"
    p_lo, p_hi = row["bracket"]
    assert p_lo == row["p_max"] and p_hi - p_lo <= 5e-4
    models = _Models(m, None)
    level = 2.0 * _lmi_gamma(models, 0.0)
    # rounded to 1e-5: Clarabel fails outright on the SDP at p_hi + 5e-4 = 0.78214062 (and solves 0.78214)
    a, b = round(p_lo - 5e-4, 5), round(p_hi + 5e-4, 5)
    assert _lmi_gamma(models, a) < level < _lmi_gamma(models, b)
    assert max(row["p_max"] - a, b - row["p_max"]) <= 1e-3
    lo, hi = row["gamma_ref_bracket"]
    assert lo <= row["level"] / 2 <= hi


def test_requirements_over_sample_times_and_bit_rates(lossy):
    d, _ = lossy
    res = requirements(d, 2.0, [0.05, 0.2], packet_bits=160)
    rows = res["frontier"]
    assert [r["T"] for r in rows] == [0.05, 0.2] and [r["rate"] for r in rows] == [3200.0, 800.0]
    for r in rows:
        assert r["status"] == "certified"
        g_lo, g_hi = r["gamma_bracket"]
        assert g_hi <= r["level"] * (1 + 1e-9) and g_lo > 0     # γ at p_max is certified within the budget
    # a slower link tolerates fewer losses (Fig 5.5: the knee moves left as T grows)
    assert rows[0]["p_max"] > rows[1]["p_max"]
    # mf.solvers.requirements is callable as the issue spells it, and gives the same rows
    again = mf.solvers.requirements(d, 2.0, [0.2])["frontier"][0]
    assert again["p_max"] == rows[1]["p_max"] and again["bracket"] == rows[1]["bracket"]


def test_with_sample_time_keeps_overrides_and_refuses_bad_times(lossy):
    d0 = mf.load(LOSSY, overrides={"channel.p": 0.4})
    d1 = with_sample_time(d0, 0.05)
    assert d1.sample_time == 0.05
    m1 = mf.linearize(d1)
    assert m1.dt == 0.05 and m1.P[0] == pytest.approx([0.4, 0.6])     # the override is kept
    for bad in (0.0, -1.0, float("nan"), "0.1"):
        with pytest.raises(TopologyError):
            with_sample_time(d0, bad)


def test_cli_requirements_json_report_and_errors(tmp_path, capsys):
    from meshflight.cli import main
    out = tmp_path / "rep"
    rc = main(["requirements", LOSSY, "--budget", "2", "--sample-times", "0.1", "--packet-bits", "160",
               "--report", str(out), "--json", "-q"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    (row,) = doc["frontier"]
    assert set(row) >= {"T", "p_max", "gamma_at_p_max", "bracket", "rate"}
    assert sorted(p.name for p in out.iterdir()) == ["frontier_R.png", "frontier_T.png", "requirements.json"]
    assert json.loads((out / "requirements.json").read_text()) == doc
    for argv in (["--budget", "0.5"], ["--budget", "x"], ["--budget", "2", "--sample-times", "0,0.1"],
                 ["--budget", "2", "--sample-times", "a:b:c"], ["--budget", "2", "--grid", "1"]):
        assert main(["requirements", LOSSY, *argv, "-q"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "error" in err


def test_estimation_bound_matches_fig_4_4():
    """§4.5: a block with the thesis' A_c (as a transfer function) gives Fig 4.4's p_max at 48 bits per packet."""
    from meshflight.solvers.estimation import A_C_SECTION_45, feasible_region
    from meshflight.solvers.requirements import estimation_bound
    den = ", ".join(f"{c:.17g}" for c in np.poly(A_C_SECTION_45))
    text = f"""
sample_time = 0.1
[[blocks]]
name = "src"
type = "Constant"
params = {{ value = 0.0 }}
[[blocks]]
name = "plant"
type = "TransferFunction"
params = {{ num = [1.0], den = [{den}] }}
[[connections]]
from = "src.y"
to = "plant.u"
"""
    d = mf.load(text=text)
    rates = [30.0, 100.0, 300.0, 3000.0]
    e = estimation_bound(d, "plant", 48, rates)
    assert e["p_max"] == pytest.approx(list(feasible_region(rates=rates).p_max), rel=1e-9)
    assert max(v.real for v in e["eigenvalues"]) == pytest.approx(1.04, abs=0.01)
    with pytest.raises(TopologyError, match="no block 'nope'"):
        estimation_bound(d, "nope", 48, rates)
    with pytest.raises(TopologyError, match="no continuous states"):
        estimation_bound(d, "src", 48, rates)


@pytest.mark.slow
def test_uav_fallback_crossover_matches_fig_6_9():
    """Issue 15 item 4: γ(p) ≤ γ(1) on the 3×3 mesh up to the Fig 6.9 crossover.

    thesis-targets.md: an independent model found the crossover between
    0.4625 and 0.4813 (the thesis: "above about 0.50"); the loss sweep of
    target 6.4 reads 0.466.  The certified p_max must not exceed the upper
    end, and must reach past the lower end.
    """
    d = mf.load("topologies/thesis/ch6_uav_mesh_leader.toml", overrides={"channel.policy": "zero"})
    (row,) = frontier([(0.1, mf.linearize(d))], 1.0, reference="fallback", p_tol=2e-3, gamma_at_p_max=False)
    assert 0.4625 - 2e-3 <= row["p_max"] <= 0.4813
    assert row["gamma_ref"] == pytest.approx(109.7, rel=1e-3)


def test_cli_links_needs_independent_links_and_a_number(capsys):
    from meshflight.cli import main
    assert main(["requirements", LOSSY, "--budget", "2", "--links", "-q"]) == 2
    assert "needs independent links" in capsys.readouterr().err
    assert main(["requirements", "topologies/examples/platoon_independent_links.toml", "--budget", "fallback",
                 "--links", "-q"]) == 2
    assert "give a number --budget" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_links_ranking_and_upgrade(tmp_path, capsys):
    from meshflight.cli import main
    out = tmp_path / "links"
    assert main(["requirements", "topologies/examples/platoon_independent_links.toml", "--budget", "2", "--links",
                 "--json", "--report", str(out), "-q"]) == 0
    doc = json.loads(capsys.readouterr().out)
    links = doc["ranking"]["links"]
    assert len(links) == 5 and len(doc["upgrade"]) == 6
    # with every link upgraded nothing is lost: the budget (K = 2 ≥ 1) holds at every common p
    assert doc["upgrade"][-1]["status"] == "all_p"
    # k = 0 is the plain frontier of the moment form at the topology's T
    d = mf.load("topologies/examples/platoon_independent_links.toml")
    (row,) = frontier([(d.sample_time, mf.linearize(d))], 2.0, p_tol=1e-3, gamma_at_p_max=False)
    assert abs(doc["upgrade"][0]["p_max"] - row["p_max"]) <= 1e-3 + 1e-9
    assert (out / "links.png").exists() and (out / "requirements.json").exists()


def test_moment_form_frontier_in_processes_equals_serial():
    """Independent links: the moment form crosses to worker processes (it pickles) with the same rows."""
    import pickle
    d = mf.load("topologies/examples/platoon_independent_links.toml")
    m = mf.linearize(d)
    m2 = pickle.loads(pickle.dumps(m))
    assert np.array_equal(m2.A0, m.A0) and m2.provenance == m.provenance and m2.channels == m.channels
    serial = frontier([(0.1, m)], 2.0, p_tol=2e-3, gamma_at_p_max=False)
    procs = frontier([(0.1, m)], 2.0, p_tol=2e-3, gamma_at_p_max=False, executor=2)
    keep = ("p_max", "bracket", "status", "tests")
    assert [{k: r[k] for k in keep} for r in procs] == [{k: r[k] for k in keep} for r in serial]
    assert serial[0]["status"] == "certified"


def test_json_has_no_infinity():
    from meshflight.requirements_cmd import _clean
    doc = _clean({"a": [1.0, math.inf, -math.inf], "b": {"c": math.nan, "d": np.float64(2.5)}, "e": (1, 2)})
    assert doc == {"a": [1.0, None, None], "b": {"c": None, "d": 2.5}, "e": [1, 2]}
    json.dumps(doc, allow_nan=False)


def test_fallback_reference_that_is_not_sms_is_said(lossy):
    """The lossy platoon never receiving the leader's position is not SMS (a held/zeroed position: eigenvalue 1)."""
    d, m = lossy
    from meshflight.solvers.mjls import sms
    from meshflight.solvers.sweep import _Models
    assert not sms(_Models(m, None).at(1.0))[0]
    (row,) = frontier([(0.1, m)], 1.0, reference="fallback")
    assert row["status"] == "fallback_not_sms" and row["p_max"] is None and "not second-moment stable" in row["reason"]


def test_hinted_search_means_the_same_and_saves_tests():
    """A hint only reorders the increasing scan: same bracket (to p_tol) with a good hint, still right with a bad one."""
    at, gamma = _family(lambda p: 1 + 8 * p)        # crossing at p = 3/8 for the level 2·γ(0)
    cold = max_loss(at, 4.0 * 1.0001, p_tol=1e-3)
    warm = max_loss(at, 4.0 * 1.0001, p_tol=1e-3, hint=(0.35, 0.40))
    bad = max_loss(at, 4.0 * 1.0001, p_tol=1e-3, hint=(0.5, 0.6))       # both ends above the crossing
    crossing = (4 * 1.0001 ** 2 - 1) / 8                 # f(p) = (γ·(1 − a))² at γ = 4.0004
    for r in (cold, warm, bad):
        assert r["status"] == "certified" and r["bracket"][0] <= crossing <= r["bracket"][1]
    assert len(warm["tests"]) < len(cold["tests"])
