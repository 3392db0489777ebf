"""Monte Carlo ensembles (issue 14, item 5): batched runs, recoverable realizations, MCAP, executors."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import meshflight as mf
from meshflight.solvers.ensemble import run_seed

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PLATOON = os.path.join(ROOT, "topologies", "examples", "platoon_leader_lossy.toml")
THREE = os.path.join(ROOT, "tests", "resources", "ensemble", "three_links.toml")


@pytest.fixture(scope="module")
def platoon():
    return mf.load(PLATOON)


def _same(a, b):
    """Bit-for-bit equal signals and modes of two SimulationResults."""
    assert a.names == b.names
    for n in a.names:
        assert np.array_equal(a[n], b[n]), n
    assert a.modes.keys() == b.modes.keys()
    for c in a.modes:
        assert np.array_equal(a.modes[c], b.modes[c]), c


@pytest.mark.parametrize("topo,over", [(PLATOON, {}), (PLATOON, {"channel.policy": "zero"}), (THREE, {})])
def test_each_run_is_the_single_run_with_its_derived_seed(topo, over):
    # the documented contract: run r of simulate(seed=s, runs=R) is simulate(seed=run_seed(s, r)), bit for bit
    # (THREE: three channels, one of them a 4-mode Gilbert-Elliott chain)
    d = mf.load(topo, overrides=over)
    e = mf.simulate(d, 4.0, seed=11, runs=7)
    assert e.runs == 7 and e.meta["batched"] is True and e.records.shape[2] == 7
    for r in (0, 3, 6):
        one = mf.simulate(d, 4.0, seed=run_seed(11, r))
        _same(e.run(r), one)
        assert e.run(r).meta["seed"] == run_seed(11, r)


def test_ensemble_is_deterministic_under_its_seed_and_independent_of_R(platoon):
    a = mf.simulate(platoon, 3.0, seed=5, runs=6)
    b = mf.simulate(platoon, 3.0, seed=5, runs=6)
    c = mf.simulate(platoon, 3.0, seed=5, runs=3)       # a prefix of the same runs
    d = mf.simulate(platoon, 3.0, seed=6, runs=6)
    assert np.array_equal(a.records, b.records) and np.array_equal(a.modes, b.modes)
    assert np.array_equal(a.records[:, :, :3], c.records)
    assert not np.array_equal(a.modes, d.modes)


def test_run_seed_is_the_spawned_child_of_the_seed():
    # source: numpy's SeedSequence.spawn gives children with spawn_key (r,); their state, 2 words, makes the seed
    child = np.random.SeedSequence(42).spawn(3)[2]
    lo, hi = child.generate_state(2, np.uint32)
    assert run_seed(42, 2) == (int(hi) << 32) | int(lo)
    assert len({run_seed(0, r) for r in range(1000)}) == 1000


def test_statistics_are_those_of_the_runs(platoon):
    e = mf.simulate(platoon, 3.0, seed=1, runs=9)
    stack = np.stack([e.run(r)["e2.e"] for r in range(9)])            # independent: numpy over the runs
    assert np.array_equal(e.samples("e2.e"), stack)
    np.testing.assert_allclose(e.mean("e2.e"), stack.mean(axis=0), rtol=0, atol=1e-15)
    np.testing.assert_allclose(e.std("e2.e"), stack.std(axis=0, ddof=1), rtol=0, atol=1e-15)
    np.testing.assert_allclose(e.second_moment("e2.e"), (stack ** 2).mean(axis=0), rtol=0, atol=1e-15)


def test_loss_rate_of_the_ensemble_is_the_channels(platoon):
    # Bernoulli(p = 0.2): 300 runs × 31 steps; received fraction within 4 binomial standard errors of 0.8
    e = mf.simulate(platoon, 3.0, seed=2, runs=300)
    th = e.modes[:, e.channels.index("ch"), :]
    n = th.size
    assert abs((th == 1).mean() - 0.8) < 4 * np.sqrt(0.8 * 0.2 / n)


def test_generic_step_batches_the_runs_with_the_single_run_numbers(platoon, monkeypatch):
    # without the sparse step (nonlinear blocks, a big exact LTI set) every batch of identical blocks takes
    # an ensemble axis; the sums are grouped as in the single run but over larger matrices: equal to rounding
    import meshflight.solvers.cosim as cosim
    import meshflight.solvers.ensemble as ens
    sparse = mf.simulate(platoon, 2.0, seed=4, runs=3)
    monkeypatch.setattr(ens, "linear_step", lambda *a, **k: None)
    monkeypatch.setattr(cosim, "linear_step", lambda *a, **k: None)
    e = mf.simulate(platoon, 2.0, seed=4, runs=3)
    assert e.meta["path"] == "generic" and e.meta["batched"] is True
    for r in range(3):
        one = mf.simulate(platoon, 2.0, seed=run_seed(4, r))          # the batch-by-batch single run
        for n in one.names:
            np.testing.assert_allclose(e.run(r)[n], one[n], rtol=1e-12, atol=1e-12)
        assert all(np.array_equal(e.run(r).modes[c], one.modes[c]) for c in one.modes)
    assert np.array_equal(e.modes, sparse.modes)
    np.testing.assert_allclose(e.records, sparse.records, rtol=0, atol=1e-9)
    # FMU batches step themselves: then run by run, bit for bit the single runs
    monkeypatch.setattr(cosim, "step_generic", lambda *a, **k: None)
    e = mf.simulate(platoon, 2.0, seed=4, runs=2)
    assert e.meta["path"] == "run by run" and e.meta["batched"] is False
    _same(e.run(1), mf.simulate(platoon, 2.0, seed=run_seed(4, 1)))


def test_ensemble_log_holds_the_runs_and_the_statistics(platoon, tmp_path):
    log = str(tmp_path / "ens.mcap")
    e = mf.simulate(platoon, 2.0, seed=3, runs=5, log=log, log_runs=[0, 4])
    back = mf.read_log(log)
    assert np.array_equal(back["mean/e1.e"], e.mean("e1.e"))          # floats written with repr: exact
    assert np.array_equal(back["std/u3.y"], e.std("u3.y"))
    for r in (0, 4):
        assert np.array_equal(back[f"run{r}/v2.position"], e.run(r)["v2.position"])
        assert np.array_equal(back.modes[f"run{r}/ch"], e.run(r).modes["ch"])
    assert "run1/e1.e" not in back
    assert back.meta["logged_runs"] == [0, 4] and back.meta["runs"] == 5


@pytest.mark.parametrize("kw,match", [({"runs": 0}, "runs must be"), ({"runs": 2.5}, "runs must be"),
                                      ({"runs": True}, "runs must be"),
                                      ({"runs": 2, "theta": {"ch": [1] * 11}}, "exclude each other")])
def test_bad_ensemble_arguments(platoon, kw, match):
    with pytest.raises(mf.errors.SimulationError, match=match):
        mf.simulate(platoon, 1.0, **kw)


def test_ensemble_on_a_dask_cluster_gives_the_local_numbers(platoon):
    distributed = pytest.importorskip("dask.distributed")
    local = mf.simulate(platoon, 2.0, seed=8, runs=6)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        remote = mf.simulate(platoon, 2.0, seed=8, runs=6, executor=client)
    assert np.array_equal(local.records, remote.records) and np.array_equal(local.modes, remote.modes)
    assert remote.seeds == local.seeds


def test_cli_run_runs_json(tmp_path):
    out = subprocess.run([sys.executable, "-m", "meshflight.cli", "run", PLATOON, "--runs", "4", "--t-final", "2",
                          "--json"], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    e = mf.simulate(mf.load(PLATOON), 2.0, seed=0, runs=4)
    peaks = np.abs(e.samples("e1.e")).max(axis=1)
    assert doc["runs"] == 4 and doc["batched"] is True
    assert doc["followers"][0]["peak_spacing_error"]["max"] == pytest.approx(peaks.max(), rel=1e-12)
    bad = subprocess.run([sys.executable, "-m", "meshflight.cli", "run", PLATOON, "--runs", "0"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
