"""Certified H∞ numbers (issue 11): every answer certified both ways, or refused.

Sources of the asserted numbers: the Theorem 5.3 LMI solved by cvxpy/Clarabel
(an independent formulation), the certificates' own independent checks,
determinism across processes and executors (the same bits), and the
monotonicity of the feasibility test in γ (Theorem 5.3: the feasible set of
the bounded real lemma is an interval [γ*, ∞)).
"""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import meshflight as mf
from meshflight.solvers import _mjls_riccati as ric
from meshflight.solvers import hinf as H
from meshflight.solvers import sweep
from meshflight.solvers.linearize import with_loss_probability
from meshflight.solvers.mjls import MJLS, h2_norm, hinf_norm, sms
from meshflight.topologies import path

LOSSY = "examples/platoon_leader_lossy.toml"


@pytest.fixture(scope="module")
def platoon():
    return {pol: mf.linearize(mf.load(path(LOSSY), overrides={"channel.policy": pol}))
            for pol in ("hold", "zero")}


def _assert_certified(m, r, tol=1e-4):
    assert r.status == "success", r.detail.get("reason")
    lo, hi = r.bracket
    assert lo <= float(r) <= hi and hi / lo - 1 <= tol
    assert H.verify_certificate(m, r.certificate) == (True, True)


@pytest.mark.parametrize("pol", ["hold", "zero"])
def test_lossy_platoon_21_points_certified_and_monotone(platoon, pol):
    """The README example over p = 0, 0.05, …, 1: certified, and γ(p) non-decreasing.

    γ(p) is non-decreasing in the loss probability for this loop (the
    received-mode closed loop is the designed one; losing more packets only
    adds the held-signal error), so a dip is a wrong number.
    """
    m = platoon[pol]
    gam = []
    for p in np.linspace(0.0, 1.0, 21):
        mp = with_loss_probability(m, float(p))
        r = hinf_norm(mp)
        assert (r.status == "not_sms") == (not sms(mp)[0])
        if r.status == "not_sms":
            gam.append(np.inf)
            continue
        _assert_certified(mp, r)
        gam.append(float(r))
    g = np.array(gam)
    fin = g[np.isfinite(g)]
    if pol == "zero":
        # Read as zero, a lost leader position makes the absolute position (an
        # eigenvalue 1 of every mode) observable: not SMS for any p > 0.
        assert len(fin) == 1
        return
    assert len(fin) == 20                                  # SMS for p < 1
    assert np.all(np.diff(fin) >= -2e-4 * fin[:-1])


@pytest.mark.parametrize("p", [0.2, 0.5, 0.8])
def test_lossy_platoon_default_agrees_with_lmi(platoon, p):
    """Default method against the Theorem 5.3 LMI (Clarabel) within 1e-3 (the issue's acceptance)."""
    mp = with_loss_probability(platoon["hold"], p)
    r = hinf_norm(mp)
    lmi = H._lmi(mp)[0]
    assert float(r) == pytest.approx(lmi, rel=1e-3)
    _assert_certified(mp, r)


@pytest.mark.slow
@pytest.mark.parametrize("pol", ["hold", "zero"])
def test_lossy_platoon_all_points_against_lmi(platoon, pol):
    for p in np.linspace(0.05, 0.95, 19):
        mp = with_loss_probability(platoon[pol], float(p))
        r = hinf_norm(mp)
        if r.status == "not_sms":
            continue
        assert float(r) == pytest.approx(H._lmi(mp)[0], rel=1e-3)


def test_readme_example_value_at_p02(platoon):
    """p = 0.2: the certified bracket excludes the 77×-too-high 54.92 of the first wave."""
    mp = with_loss_probability(platoon["hold"], 0.2)
    r = hinf_norm(mp)
    _assert_certified(mp, r)
    assert 0.70 < r.bracket[0] and r.bracket[1] < 0.72          # LMI (independent): 0.7106


def test_feasibility_is_monotone_on_a_gamma_grid(platoon):
    """At p = 0.5 the old test flipped 8 times between 0.87 and 1.56 (issue 11)."""
    mp = with_loss_probability(platoon["hold"], 0.5)
    game = H._game(mp)
    verdicts = [ric.newton_test(game, g)["feasible"] for g in np.linspace(0.80, 1.6, 41)]
    assert None not in verdicts
    first = verdicts.index(True)
    assert all(verdicts[first:]) and not any(verdicts[:first])


def test_lmi_method_is_certified_and_reports_a_certified_number(platoon):
    """Clarabel's own optimum is 3.6e-4 high here; the reported number lies in the certified bracket."""
    mp = with_loss_probability(platoon["hold"], 0.2)
    r = hinf_norm(mp, method="lmi")
    _assert_certified(mp, r)
    assert r.method == "lmi"


def _marginal(seed, kind, iid):
    """A 2-mode MJLS whose first mode has a marginal eigenvalue (1, a Jordan block at 1, or −1)."""
    rng = np.random.default_rng(seed)
    n = 3
    A0 = 0.5 * rng.standard_normal((n, n)) / np.sqrt(n)
    if kind == "one":
        A0[0, :] = 0.0
        A0[0, 0] = 1.0
    elif kind == "jordan":
        A0[:2, :] = 0.0
        A0[:2, :2] = [[1.0, 1.0], [0.0, 1.0]]
    else:
        A0[0, :] = 0.0
        A0[0, 0] = -1.0
    A1 = rng.standard_normal((n, n))
    A1 *= 0.5 / max(abs(np.linalg.eigvals(A1)))
    B = [rng.standard_normal((n, 1)) for _ in range(2)]
    C = [rng.standard_normal((2, n)) for _ in range(2)]
    D = [0.1 * rng.standard_normal((2, 1)) for _ in range(2)]
    if iid:
        P = [0.3, 0.7]
    else:
        P = [[0.2, 0.8], [0.4, 0.6]]
    return MJLS([A0, A1], B, C, D, P, 0.1)


CASES = [(s, k, iid) for s in range(9) for k in ("one", "jordan", "minus") for iid in (True, False)]


@pytest.mark.parametrize("seed,kind,iid", CASES)
def test_marginal_mode_family_agrees_with_lmi(seed, kind, iid):
    """54 random MJLS with a marginal mode: default method vs the LMI, certificate checked."""
    m = _marginal(seed, kind, iid)
    stable, _ = sms(m)
    r = hinf_norm(m)
    if not stable:
        assert r.status == "not_sms" and np.isinf(float(r))
        return
    _assert_certified(m, r)
    lmi = H._lmi(m)[0]
    assert float(r) == pytest.approx(lmi, rel=1e-3)


def test_tampered_certificates_fail_their_checks(platoon):
    mp = with_loss_probability(platoon["hold"], 0.5)
    r = hinf_norm(mp)
    cert = r.certificate
    assert H.verify_certificate(mp, cert) == (True, True)
    G = [g.copy() for g in cert.upper.G]
    G[0][0, 0] *= 0.9
    bad_up = dataclasses.replace(cert.upper, G=tuple(G))
    assert H.verify_certificate(mp, dataclasses.replace(cert, upper=bad_up))[0] is False
    lower_gamma = dataclasses.replace(cert.upper, gamma=cert.upper.gamma * 0.99)
    assert H.verify_certificate(mp, dataclasses.replace(cert, upper=lower_gamma))[0] is False
    bad_lo = dataclasses.replace(cert.lower, gamma=cert.lower.gamma * 1.01)
    assert H.verify_certificate(mp, dataclasses.replace(cert, lower=bad_lo))[1] is False
    K = [k * 3.0 for k in cert.lower.K]
    bad_k = dataclasses.replace(cert.lower, K=tuple(K))
    assert H.verify_certificate(mp, dataclasses.replace(cert, lower=bad_k))[1] is False


SCRIPT = """
import json, meshflight as mf
from meshflight.solvers.linearize import with_loss_probability
m = mf.linearize(mf.load(mf.topologies.path("examples/platoon_leader_lossy.toml")))
out = []
for p in (0.2, 0.5, 0.8):
    r = mf.solvers.hinf_norm(with_loss_probability(m, p))
    out.append([float(r).hex(), r.bracket[0].hex(), r.bracket[1].hex(), r.status])
print(json.dumps(out))
"""


def test_same_bits_in_fresh_processes_and_thread_counts():
    outs = []
    for threads in ("1", "2", "1"):
        env = dict(__import__("os").environ, OPENBLAS_NUM_THREADS=threads, OMP_NUM_THREADS=threads)
        res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=300)
        assert res.returncode == 0, res.stderr
        outs.append(json.loads(res.stdout.strip().splitlines()[-1]))
    assert outs[0] == outs[1] == outs[2]
    assert all(row[3] == "success" for row in outs[0])


def test_sweep_rows_identical_on_every_executor(platoon):
    m = platoon["hold"]
    ps = [0.0, 0.3, 0.6, 0.9]
    serial = sweep.loss_sweep(m, ps)
    runs = {"processes": "processes", "int": 2}
    with ThreadPoolExecutor(2) as pool:
        runs["threads"] = pool
        got = {k: sweep.loss_sweep(m, ps, executor=v) for k, v in runs.items()}
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        Client = None
    if Client is not None:
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as c, \
                Client(c) as client:
            got["dask"] = sweep.loss_sweep(m, ps, executor=client)
    for name, rows in got.items():
        for a, b in zip(serial, rows):
            assert (a["gamma"], a["bracket"], a["status"]) == (b["gamma"], b["bracket"], b["status"]), name
    assert all(r["status"] == "success" for r in serial)


def test_result_type_is_always_hinf_result(platoon):
    mp = with_loss_probability(platoon["hold"], 0.3)
    a = hinf_norm(mp)
    b = hinf_norm(mp, return_info=True)
    assert isinstance(a, H.HinfResult) and isinstance(b, H.HinfResult)
    assert float(a) == a.gamma and a == b and a + 0 == float(a)
    assert json.loads(json.dumps({"g": a}))["g"] == float(a)


def test_zero_state_mjls_gives_the_static_norm():
    D = [np.array([[3.0]]), np.array([[1.0]])]
    m = MJLS([np.zeros((0, 0))] * 2, [np.zeros((0, 1))] * 2, [np.zeros((1, 0))] * 2, D, [0.5, 0.5])
    assert sms(m) == (True, 0.0)
    assert float(hinf_norm(m)) == pytest.approx(np.sqrt(0.5 * 9 + 0.5 * 1))      # closed form √E[D²]
    assert h2_norm(m) == pytest.approx(np.sqrt(5.0))


def test_h2_norm_scales_instead_of_overflowing():
    A = [np.diag([0.5, 0.9]), np.diag([0.7, 0.2])]
    C, D = [np.ones((1, 2))] * 2, [np.zeros((1, 1))] * 2
    base = h2_norm(MJLS(A, [np.ones((2, 1))] * 2, C, D, [0.3, 0.7], 0.1))
    # Unscaled, Bᵀ(CᵀC-Gramian)B would be ~1e500: ‖(αB, βC)‖₂ = αβ‖(B, C)‖₂ (D = 0).
    big = h2_norm(MJLS(A, [1e150 * np.ones((2, 1))] * 2, [1e100 * c for c in C], D, [0.3, 0.7], 0.1))
    assert big == pytest.approx(1e250 * base, rel=1e-12)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), "x", True])
def test_mjls_rejects_bad_dt(bad):
    with pytest.raises(mf.MeshflightError, match="dt must be"):
        MJLS([np.eye(1) * 0.5], [np.ones((1, 1))], [np.ones((1, 1))], [np.zeros((1, 1))], [1.0], bad)


def test_mjls_rejects_complex_matrices():
    with pytest.raises(mf.MeshflightError, match="complex"):
        MJLS([np.eye(1) * 0.5j], [np.ones((1, 1))], [np.ones((1, 1))], [np.zeros((1, 1))], [1.0])


def test_lti_frequency_witness_is_checked(platoon):
    """p = 0: one mode; the lower end is σ̄(G(e^{iω})) at the peak, checked by a fresh solve."""
    mp = with_loss_probability(platoon["hold"], 0.0)
    r = hinf_norm(mp)
    _assert_certified(mp, r)
    assert r.certificate.upper.kind == "pencil"
    bad = dataclasses.replace(r.certificate.lower, gamma=r.certificate.lower.gamma * 1.001)
    assert H.verify_certificate(mp, dataclasses.replace(r.certificate, lower=bad))[1] is False
    import control as ct
    assert float(r) == pytest.approx(float(ct.norm(mp.mode(1), p="inf")), rel=1e-4)     # slycot AB13DD


@pytest.mark.parametrize("bad", [[[1.0, 2.0], [3.0]], 1e300])
def test_mjls_rejects_ragged_and_huge_matrices(bad):
    A = bad if isinstance(bad, list) else [[bad]]
    with pytest.raises(mf.MeshflightError, match="MJLS"):
        MJLS([A], [np.ones((1, 1))], [np.ones((1, 1))], [np.zeros((1, 1))], [1.0])


@pytest.fixture(scope="module")
def cold03(platoon):
    mp = with_loss_probability(platoon["hold"], 0.3)
    return mp, hinf_norm(mp)


@pytest.mark.parametrize("hint", [1e300, float("nan"), -5.0, 0.0])
def test_useless_hints_are_ignored(cold03, hint):
    """gamma0 is tested, never trusted: an absurd one gives the cold answer (issue 18: 1e300 used to fail)."""
    mp, cold = cold03
    r = hinf_norm(mp, gamma0=hint, bracket=(hint, hint))
    assert r.status == "success" and float(r) == float(cold)


def test_non_numeric_hint_is_an_error(platoon):
    mp = with_loss_probability(platoon["hold"], 0.3)
    with pytest.raises(mf.MeshflightError, match="gamma0 must be a number"):
        hinf_norm(mp, gamma0="x")


def test_large_loop_is_certified_by_the_sinusoid_without_value_iteration():
    """A random 150-state packet-loss loop (benchmarks/bench_mjls_hinf.py).  The pulse-then-feedback
    disturbance needed ~2 400 value-iteration steps here (beyond the default ~130 at this size, so the
    default was numerical_trouble); the deterministic sinusoid certifies the lower end with two Stein
    solves, and a larger witness budget changes nothing."""
    import sys
    sys.path.insert(0, __import__("os").path.join(__import__("os").path.dirname(__file__), "..", "benchmarks"))
    from bench_mjls_hinf import packet_loss
    m = packet_loss(150, 0.5, seed=150)
    default = hinf_norm(m)
    _assert_certified(m, default)
    assert default.certificate.lower.kind == "sinusoid"
    r = hinf_norm(m, witness_steps=5000)
    _assert_certified(m, r)
    assert float(r) == float(default) and r.bracket == default.bracket


@pytest.mark.parametrize("bad", [-1, 2.5, "x", True])
def test_witness_steps_must_be_a_count(platoon, bad):
    with pytest.raises(mf.MeshflightError, match="witness_steps"):
        hinf_norm(with_loss_probability(platoon["hold"], 0.3), witness_steps=bad)


@pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-8, 1e-5])
def test_certificate_hints_change_the_cost_not_the_answer(platoon, eps):
    """A sweep's ε hint (right or wrong) is tried first, never trusted: the same γ and upper end, certified.

    Sources: the certificate's independent check (verify_certificate) and the
    LMI value 0.7106 at p = 0.2 (test_readme_example_value_at_p02).
    """
    mp = with_loss_probability(platoon["hold"], 0.2)
    cold = hinf_norm(mp)
    assert cold.detail["hints"]["eps"] in (0.0,) + H._cert.EPS_LADDER
    r = hinf_norm(mp, hints={"eps": eps})
    _assert_certified(mp, r)
    assert float(r) == float(cold) and r.bracket[1] == cold.bracket[1]
    assert 0.70 < r.bracket[0] and r.bracket[1] < 0.72


def test_warm_started_upper_certificate_passes_the_independent_check(platoon):
    """The Riccati solves started from the search's gain give a G that check_upper accepts, at the γ of the cold ladder."""
    mp = with_loss_probability(platoon["hold"], 0.5)
    game = H._game(mp)
    out = H._search(mp, game, 1e-4, None, None)
    g = out["hi"] * (1 + 1e-5)
    cold = H._cert.upper_certificate(game, mp, g)
    warm = H._cert.upper_certificate(game, mp, g, out["G"], K_hint=out["K"], eps_first=cold.eps)
    assert cold.passed and warm.passed and warm.gamma == cold.gamma
    assert H._cert.check_upper(mp, warm.G, warm.gamma, warm.eps).passed
    bad = tuple(0.99 * G for G in warm.G)                  # tampered: 1 % smaller G fails
    assert not H._cert.check_upper(mp, bad, warm.gamma, warm.eps).passed
    lmi = H._lmi(mp)[0]                                     # independent: Theorem 5.3 LMI (Clarabel)
    assert warm.gamma == pytest.approx(lmi, rel=1e-3) and warm.gamma >= lmi * (1 - 1e-3)


def test_sparse_long_double_product_is_within_the_dense_rounding_bound():
    """ld_product (the check's cost on sparse [A B]) against exact rational arithmetic."""
    from fractions import Fraction

    from meshflight.solvers import _hinf_certificate as C
    rng = np.random.default_rng(7)
    X = rng.standard_normal((9, 11)) * 10.0 ** rng.integers(-3, 4, (9, 11))
    Y = rng.standard_normal((11, 8)) * (rng.random((11, 8)) < 0.2)
    Y[:, 3] = 0.0                                             # an empty column
    got = C.ld_product(X.astype(C.LD), Y)
    exact = [[sum((Fraction(float(X[i, k])) * Fraction(float(Y[k, j])) for k in range(11)), Fraction(0))
              for j in range(8)] for i in range(9)]
    hi = got.astype(float)
    lo = (got - hi.astype(C.LD)).astype(float)                # exact: a long double is hi + lo
    err = np.array([[abs(Fraction(float(hi[i, j])) + Fraction(float(lo[i, j])) - exact[i][j]) for j in range(8)]
                    for i in range(9)], dtype=float)
    bound = 11 * C.EPS_LD * (np.abs(X) @ np.abs(Y))
    assert np.all(err <= bound) and np.all(got[:, 3] == 0)
    assert np.array_equal(C.ld_product(X.astype(C.LD), np.ones((11, 2))), X.astype(C.LD) @ np.ones((11, 2), C.LD))


def test_eps_window_between_the_ladder_rungs_is_bisected(monkeypatch):
    """The ε search: a margin under rounding raises ε, an indefinite Λ lowers it, and a window
    narrower than the ladder's rungs is bisected (the 9-UAV mesh at p = 0.02 passes only for
    ε in ~(1e-7, 5e-7); slow sibling: test_uav_mesh_p002_upper_end_is_certified)."""
    C = H._cert
    calls = []

    class Game:
        n = 2

        def perturbed(self, E):
            return E[0, 0]

    def stabilizing(eps, gamma, K):
        return {"feasible": True, "G": [eps]}

    def check(m, G, gamma, eps):
        calls.append(eps)
        margin = -1.0 if eps >= 5e-7 else eps - 1e-8     # rounding threshold 2e-7: 1e-8 is lost in it
        return C.UpperCertificate(gamma, (), eps, margin, 2e-7, margin > 2e-7)

    monkeypatch.setattr(C, "_stabilizing", stabilizing)
    monkeypatch.setattr(C, "check_upper", check)
    lad = C._Ladder(Game(), None, 1.0, None, 1.0, None)
    c = lad.run(list(C.EPS_LADDER))
    assert c is not None and c.passed and 2e-7 < c.eps < 5e-7
    assert calls[:3] == [1e-8, 1e-6, 1e-7]                 # 1e-5 above an indefinite 1e-6; 1e-10 … below 1e-8
    assert lad.below == 1e-7 and lad.above == 1e-6 and len(calls) == 4


@pytest.mark.slow
def test_uav_mesh_p002_upper_end_is_certified():
    """The one 9-UAV sweep point left numerical_trouble last session (p = 0.02, tol 1e-3)."""
    from meshflight.solvers import sweep as sw
    m = sw._Models(mf.linearize(mf.load(path("thesis/ch6_uav_mesh_leader.toml"))), None).at(0.02)
    r = hinf_norm(m, tol=1e-3)
    assert r.status == "success" and r.bracket[1] / r.bracket[0] - 1 <= 1e-3
    assert H.verify_certificate(m, r.certificate) == (True, True)
