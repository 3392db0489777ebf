"""Packet-loss sweeps on an executor: local processes, a concurrent.futures pool, a Dask client."""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import meshflight as mf
from meshflight.errors import AnalysisError
from meshflight.solvers.sweep import loss_sweep, map_jobs

from test_mjls_extraction import A_LOST, A_RECV, scalar_loop

PS = [0.0, 0.2, 0.5, 0.9]


@pytest.fixture(scope="module")
def scalar_mjls():
    return mf.linearize(mf.load(text=scalar_loop(1, 0.3)))


def _closed_form_radius(p):
    # scalar i.i.d. MJLS: E[x²] multiplies by p·a_lost² + (1 − p)·a_recv² per step
    return p * A_LOST ** 2 + (1 - p) * A_RECV ** 2


def test_serial_sweep_matches_the_closed_form(scalar_mjls):
    rows = loss_sweep(scalar_mjls, PS)
    assert [r["p"] for r in rows] == PS
    for r in rows:
        rho = _closed_form_radius(r["p"])
        assert r["radius"] == pytest.approx(rho, rel=1e-9)
        assert r["stable"] == (rho < 1)
    assert rows[0]["normalized"] == pytest.approx(1.0)
    assert all(math.isinf(r["gamma"]) for r in rows if not r["stable"])


@pytest.mark.parametrize("kind", ["processes", "int", "threads", "dask"])
def test_executors_give_the_serial_rows(scalar_mjls, kind):
    serial = loss_sweep(scalar_mjls, PS)
    if kind == "dask":
        distributed = pytest.importorskip("distributed")
        with distributed.Client(processes=False, n_workers=1, threads_per_worker=2,
                                dashboard_address=None) as client:
            rows = loss_sweep(scalar_mjls, PS, executor=client)
    elif kind == "threads":
        with ThreadPoolExecutor(2) as pool:
            rows = loss_sweep(scalar_mjls, PS, executor=pool)
    else:
        rows = loss_sweep(scalar_mjls, PS, executor="processes" if kind == "processes" else 2)
    for a, b in zip(serial, rows):
        assert a["p"] == b["p"] and a["stable"] == b["stable"]
        assert a["radius"] == pytest.approx(b["radius"], rel=1e-12)
        if math.isfinite(a["gamma"]):
            assert b["gamma"] == pytest.approx(a["gamma"], rel=2e-4)   # the bisection tolerance
        else:
            assert math.isinf(b["gamma"])


def test_map_jobs_rejects_an_unknown_executor():
    with pytest.raises(AnalysisError, match="executor must be"):
        map_jobs(abs, [1, 2], "cluster")
    assert map_jobs(abs, [-1, -2], 2) == [1, 2]
    assert np.all(np.array(map_jobs(abs, [-3], "processes")) == [3])


def test_map_jobs_reports_each_finished_job_once():
    seen = []
    with ThreadPoolExecutor(2) as pool:
        out = map_jobs(abs, [-1, -2, -3], pool, on_done=lambda k, r: seen.append((k, r)))
    assert out == [1, 2, 3] and sorted(seen) == [(0, 1), (1, 2), (2, 3)]


@pytest.mark.slow   # suite budget: 10 min on 2 cores
def test_loss_curve_goes_through_the_engine(scalar_mjls):
    """uav_analysis.loss_curve: serial and 2 processes give the same rows bit for bit, each γ within
    tol of a cold hinf_norm (independent search), and the crossover is sweep.crossover's at γ(1)."""
    from meshflight.solvers import uav_analysis as ua
    from meshflight.solvers.linearize import with_loss_probability
    from meshflight.solvers.mjls import hinf_norm
    from meshflight.solvers.sweep import crossover
    ps = [0.0, 0.05, 0.1, 0.15, 0.2]                     # stable for p < 0.25 (closed form above)
    assert all(_closed_form_radius(p) < 1 for p in ps)
    seen = []
    serial = ua.loss_curve(scalar_mjls, ps, tol=1e-6, progress=lambda k, n, r: seen.append((k, n, r["p"])))
    assert seen == [(k + 1, len(ps), p) for k, p in enumerate(ps)]
    parallel = ua.loss_curve(scalar_mjls, ps, tol=1e-6, workers=2)
    keys = ("p", "gamma", "tests", "status", "bracket", "normalized")
    assert [[r[k] for k in keys] for r in serial] == [[r[k] for k in keys] for r in parallel]
    for r in serial:
        ref = hinf_norm(with_loss_probability(scalar_mjls, r["p"]), tol=1e-5)
        assert ref.status == "success" and r["status"] == "success"
        assert r["gamma"] == pytest.approx(float(ref), rel=2e-5)
    rows = [{"p": 0.0, "gamma": 1.0}, {"p": 0.5, "gamma": 3.0}, {"p": 1.0, "gamma": 2.0}]
    assert ua.crossover(rows) == pytest.approx(0.25) == crossover(rows[:2], 2.0, key="gamma")
