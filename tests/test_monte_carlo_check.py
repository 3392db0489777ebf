"""The built-in check (issue 14, item 6): MJLS moment recursions against the Monte Carlo ensemble."""
import itertools
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import meshflight as mf
from meshflight.solvers import ensemble_check as ec
from meshflight.solvers.linearize import linearize, with_loss_probability
from meshflight.solvers.mjls import MJLS
from meshflight.solvers.mjls_moments import output_moments

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PLATOON = os.path.join(ROOT, "topologies", "examples", "platoon_leader_lossy.toml")
UAV = os.path.join(ROOT, "topologies", "thesis", "ch6_uav_mesh_leader.toml")
THREE = os.path.join(ROOT, "tests", "resources", "ensemble", "three_links.toml")


def _brute_force(A, B, C, D, P, pi0, w, e, o, x0, steps):
    """E[z] and E[z²] by summing over every mode sequence θ(0…steps) with its probability (independent of the
    recursion: each sequence's trajectory is simulated exactly)."""
    N = len(A)
    mean = np.zeros((steps + 1, C[0].shape[0]))
    second = np.zeros_like(mean)
    for seq in itertools.product(range(N), repeat=steps + 1):
        pr = pi0[seq[0]] * np.prod([P[seq[k], seq[k + 1]] for k in range(steps)])
        x = x0.copy()
        for k, i in enumerate(seq):
            z = C[i] @ x + D[i] @ w[k] + o[k, i]
            mean[k] += pr * z
            second[k] += pr * z * z
            if k < steps:
                x = A[i] @ x + B[i] @ w[k] + e[k, i]
    return mean, second


def test_moment_recursion_equals_the_sum_over_mode_sequences():
    rng = np.random.default_rng(3)
    n, m, q, N, steps = 3, 2, 2, 3, 5
    A = [0.5 * rng.normal(size=(n, n)) for _ in range(N)]
    B = [rng.normal(size=(n, m)) for _ in range(N)]
    C = [rng.normal(size=(q, n)) for _ in range(N)]
    D = [rng.normal(size=(q, m)) for _ in range(N)]
    P = rng.random((N, N))
    P /= P.sum(axis=1, keepdims=True)                   # a Markov chain, not i.i.d.
    pi0 = np.array([0.2, 0.5, 0.3])
    w, e, o = rng.normal(size=(steps + 1, m)), rng.normal(size=(steps, N, n)), rng.normal(size=(steps + 1, N, q))
    x0 = rng.normal(size=n)
    mdl = MJLS(A, B, C, D, P, dt=0.1)
    t = output_moments(mdl, steps, w, state_excitation=e, output_offset=o, initial=pi0, x0=x0)
    mean, second = _brute_force(A, B, C, D, P, pi0, w, e, o, x0, steps)
    np.testing.assert_allclose(t.mean, mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(t.second, second, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(t.mode_probability[-1], pi0 @ np.linalg.matrix_power(P, steps), rtol=1e-12)


def test_moment_form_equals_its_enumeration():
    # the independent-links moment form (k + 1 low-rank terms) against its 2^k-mode enumeration
    from meshflight.solvers.mjls_links import IndependentLinksMJLS, LinkTerm
    rng = np.random.default_rng(0)
    n, m, q, k, steps = 4, 2, 3, 3, 6
    links = [LinkTerm(f"l{i}", p, 0.4 * rng.normal(size=(n + q, 1)), 0.4 * rng.normal(size=(1, n + m)))
             for i, p in enumerate([0.2, 0.5, 0.7])]
    M = IndependentLinksMJLS(0.3 * rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=(q, n)),
                             rng.normal(size=(q, m)), links, 0.1)
    w, e, o = rng.normal(size=(steps + 1, m)), rng.normal(size=(steps, k + 1, n)), rng.normal(size=(steps + 1, k + 1, q))
    a = output_moments(M, steps, w, state_excitation=e, output_offset=o, x0=np.ones(n))
    tups = list(itertools.product((0, 1), repeat=k))                  # enumerate(): first link most significant
    per_mode = lambda x: np.stack([x[:, 0] + sum(t[i] * x[:, 1 + i] for i in range(k)) for t in tups], axis=1)
    b = output_moments(M.enumerate(), steps, w, state_excitation=per_mode(e), output_offset=per_mode(o),
                       x0=np.ones(n))
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.second, b.second, rtol=1e-12, atol=1e-11)


def _deterministic(topo, over, steps):
    d = mf.load(topo, overrides=over).build()
    traj, comps, w = ec.predict(d, linearize(d), steps)
    r = mf.simulate(d, steps * d.sample_time, seed=0, method="exact")
    Z = np.stack([w[j] * (r[ref] if r[ref].ndim == 1 else r[ref][:, c]) for j, (ref, c) in enumerate(comps)], axis=1)
    return traj, Z


@pytest.mark.parametrize("topo,over,steps", [
    (PLATOON, {"channel.p": 0.0}, 400),                              # the leader's ramp, first-order held
    (UAV, {"channel.p": 0.0}, 60),
    (THREE, {"ch1.p": 0.0, "ch3.p": 0.0, "ch2.loss_good": 0.0, "ch2.loss_bad": 0.0}, 120),
    # every packet lost: ch3 holds 0 while car 1 sits at -5 m, the drift at the operating point acts
    (THREE, {"ch1.p": 1.0, "ch3.p": 1.0, "ch2.loss_good": 1.0, "ch2.loss_bad": 1.0}, 120)])
def test_a_deterministic_channel_predicts_the_simulation(topo, over, steps):
    # with p in {0, 1} the ensemble is one run: mean = the run, second moment = its square, to 1e-9
    traj, Z = _deterministic(topo, over, steps)
    scale = 1 + np.abs(Z).max()
    assert np.abs(traj.mean - Z).max() <= 1e-9 * scale
    assert np.abs(traj.second - Z ** 2).max() <= 1e-9 * scale ** 2
    assert np.abs(Z).max() > 0.5                                       # the excitation is not trivial


@pytest.mark.parametrize("topo,over,runs", [(PLATOON, {}, 1000),
                                            (PLATOON, {"channel.links": "independent"}, 1000),
                                            (THREE, {"ch3.initial": -5.0}, 1000)])
def test_ensemble_agrees_with_the_moment_recursions(topo, over, runs):
    res = ec.monte_carlo_check(mf.load(topo, overrides=over), runs, seed=0)
    assert res["agrees"], res["worst"]
    assert res["max_z_score"] <= res["bound"] and res["bound"] >= 4.0
    assert res["runs"] == runs and res["batched"]
    # the ensemble mean is within 4 standard errors of the prediction at the end of the run for every output
    se = res["ensemble_std"][-1] / np.sqrt(runs)
    assert np.all(np.abs(res["ensemble_mean"][-1] - res["predicted_mean"][-1]) <= 4 * se + 1e-12)


def test_uav_mesh_check_agrees():
    res = ec.monte_carlo_check(mf.load(UAV, overrides={"channel.p": 0.2}), 300, seed=0, t_final=10.0)
    assert res["agrees"] and len(res["outputs"]) == 68


def test_a_wrong_model_disagrees(monkeypatch):
    # the simulation loses 20 % of the packets, the model is linearized at 25 %: max |z| ≈ 18 (measured)
    import meshflight.solvers.linearize as lin
    real = lin.linearize
    monkeypatch.setattr(lin, "linearize", lambda d, **kw: with_loss_probability(real(d, **kw), 0.25))
    res = ec.monte_carlo_check(mf.load(PLATOON), 1000, seed=1)
    assert not res["agrees"] and res["max_z_score"] > 10


def test_zero_variance_points():
    # every run equal: a match to 1e-9 is z = 0, anything else is infinite; otherwise |mean - pred| / (std / √R)
    flat = np.ones((5, 3))
    assert ec.z_scores(np.array([1.0, 1.0 + 1e-12, 1.1]), flat).tolist() == [0.0, 0.0, np.inf]
    s = np.array([[0.0], [2.0]])                                       # mean 1, std √2, se 1
    assert ec.z_scores(np.array([0.0]), s)[0] == pytest.approx(1.0, rel=1e-12)
    assert ec.family_bound(10) == 4.0 and ec.family_bound(8020) == pytest.approx(5.2865, abs=1e-4)


@pytest.mark.parametrize("over,match", [({"analysis.inputs": ["k1.y"]}, "not a time source"),
                                        ({"analysis.inputs": []}, "varies over the run")])
def test_refused_when_the_mjls_cannot_see_the_excitation(over, match):
    with pytest.raises(mf.errors.AnalysisError, match=match):
        ec.monte_carlo_check(mf.load(THREE, overrides=over), 10)


def test_cli_analyze_monte_carlo(tmp_path):
    from meshflight.monte_carlo import check_line
    cmd = [sys.executable, "-m", "meshflight.cli", "analyze", PLATOON, "--monte-carlo", "200", "--seed", "3"]
    out = subprocess.run(cmd + ["--json", "--report", str(tmp_path / "rep")], capture_output=True, text=True,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    mc = json.loads(out.stdout)["monte_carlo"]
    assert mc["runs"] == 200 and mc["agrees"] is True and 0 < mc["max_z_score"] <= mc["bound"]
    ref = ec.monte_carlo_check(mf.load(PLATOON), 200, seed=3)
    assert mc["max_z_score"] == pytest.approx(ref["max_z_score"], rel=1e-12)
    assert (tmp_path / "rep" / "monte_carlo.png").stat().st_size > 10_000
    line = check_line(mc)
    assert line.startswith("Monte Carlo check: 200 runs") and line.endswith("agrees") and "\n" not in line
    bad = subprocess.run([sys.executable, "-m", "meshflight.cli", "analyze", PLATOON, "--monte-carlo", "0"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_check_and_sweep_on_a_dask_cluster_give_the_local_numbers():
    # item 7: --scheduler ADDRESS maps the ensemble's pieces and the loss sweep's pieces over the cluster
    import contextlib
    import io
    distributed = pytest.importorskip("dask.distributed")
    from meshflight.cli import main
    ch5 = os.path.join(ROOT, "topologies", "thesis", "ch5_second_order.toml")
    local = ec.monte_carlo_check(mf.load(PLATOON), 50, seed=2, t_final=10.0)
    docs = []
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            remote = ec.monte_carlo_check(mf.load(PLATOON), 50, seed=2, t_final=10.0, executor=client)
        for extra in ([], ["--scheduler", cluster.scheduler_address]):
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                assert main(["-q", "analyze", ch5, "--loss", "0:0.1:3", "--json"] + extra) == 0
            docs.append(json.loads(buf.getvalue()))
    assert remote["max_z_score"] == local["max_z_score"]
    assert np.array_equal(remote["ensemble_mean"], local["ensemble_mean"])
    assert docs[0]["mjls"] == docs[1]["mjls"] and len(docs[0]["mjls"]["hinf"]) == 3


def test_unreachable_scheduler_is_one_error_line(tmp_path):
    env = {**os.environ, "MESHFLIGHT_SCHEDULER_TIMEOUT": "1"}
    out = subprocess.run([sys.executable, "-m", "meshflight.cli", "run", PLATOON, "--runs", "2", "--scheduler",
                          "tcp://127.0.0.1:9"], capture_output=True, text=True, cwd=tmp_path, timeout=120, env=env)
    assert out.returncode == 2 and "cannot connect to the Dask scheduler" in out.stderr
    # One error line; a loaded machine may also show the watchdog's stamped progress line before it.
    lines = [ln for ln in out.stderr.strip().splitlines() if not ln.startswith("[meshflight ")]
    assert len(lines) == 1 and lines[0].startswith("meshflight: error:")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["examples/platoon_independent_links.toml", "examples/uav_mesh_independent_links.toml"])
def test_shipped_independent_link_examples_agree(name):
    # the moment form (one Bernoulli link per follower) against 1000 runs: max |z| 3.65 and 4.50 measured
    res = ec.monte_carlo_check(mf.load(os.path.join(ROOT, "topologies", name)), 1000, seed=0)
    assert res["agrees"], res["worst"]
