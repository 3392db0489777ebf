"""The short cuts of the packet-loss sweep give the numbers of the plain path.

* the sweep reduces the model once per zero pattern of the transition matrix
  instead of at every p (sweep._Models against linearize.with_loss_probability);
* the warm-start guess extrapolates γ² (sweep._guess);
* the γ search walks away from a bad guess with growing steps
  (_hinf_search.GammaSearch) and still certifies the same γ;
* the executor path sweeps contiguous pieces with warm starts.
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import meshflight as mf
from meshflight.solvers import _hinf_search as hsearch
from meshflight.solvers import sweep
from meshflight.solvers.linearize import with_loss_probability
from meshflight.solvers.mjls import hinf_norm
from meshflight.topologies import path

from test_mjls import random_mjls


@pytest.fixture(scope="module")
def uav_1x4():
    # the reduced formation of benchmarks/bench_uav_sweep.py: 64 states after the reduction
    return mf.linearize(mf.load(path("thesis/ch6_uav_mesh_leader.toml"),
                                overrides={"pattern.rows": 1, "pattern.cols": 4}))


@pytest.mark.parametrize("order", [(0.3, 0.7, 0.0, 1.0, 0.05), (0.0, 1.0, 0.5, 0.2)])
def test_models_reuse_the_reduction_of_with_loss_probability(uav_1x4, order):
    models = sweep._Models(uav_1x4, None)
    for p in order:
        got, want = models.at(p), with_loss_probability(uav_1x4, p)
        assert got.n_states == want.n_states and got.n_modes == want.n_modes
        np.testing.assert_array_equal(np.asarray(got.P), np.asarray(want.P))
        for a, b in zip((*got.A, *got.B, *got.C, *got.D), (*want.A, *want.B, *want.C, *want.D)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max()))
        assert got.mode_labels == want.mode_labels and got.input_names == want.input_names
    assert models.reuse and len(models.reduced) == 3        # patterns: both modes, only lost, only received


def test_models_fall_back_outside_the_unit_interval(uav_1x4):
    with pytest.raises(mf.errors.AnalysisError, match="outside"):
        sweep._Models(uav_1x4, None).at(1.5)


def test_guess_is_exact_when_gamma_squared_is_quadratic_in_p():
    f = lambda p: math.sqrt(40.0 + 3.5e4 * p - 2.0e4 * p * p)     # the shape of γ(p) on the 9-UAV mesh
    rows = [{"p": p, "gamma": f(p)} for p in (0.0, 0.02, 0.04)]
    assert sweep._guess(rows, 0.06) == pytest.approx(f(0.06), rel=1e-12)
    assert sweep._guess(rows[:1], 0.02) == rows[0]["gamma"]
    assert sweep._guess([{"p": 0.0, "gamma": math.inf}], 0.1) is None


@pytest.mark.parametrize("factor", [0.25, 0.97, 1.03, 4.0])
def test_far_guess_gives_the_cold_result_in_fewer_tests(factor, monkeypatch):
    m = random_mjls(12, 4, 2, True, m=1, q=2, target=0.8)
    cold = hinf_norm(m, method="riccati", tol=1e-4)
    fast = hinf_norm(m, method="riccati", tol=1e-4, gamma0=factor * cold, return_info=True)
    assert fast.gamma == pytest.approx(cold, rel=1e-4)       # both certified within tol of the norm
    monkeypatch.setattr(hsearch, "WALK_GROWTH", 2.0)             # the doubling walk it replaced
    slow = hinf_norm(m, method="riccati", tol=1e-4, gamma0=factor * cold, return_info=True)
    assert slow.gamma == pytest.approx(cold, rel=1e-4)
    assert fast.iterations <= slow.iterations


def test_pieces_on_an_executor_give_the_serial_rows(uav_1x4):
    ps = [0.0, 0.1, 0.2, 0.3, 0.4]
    serial = sweep.loss_sweep(uav_1x4, ps, tol=1e-4)
    with ThreadPoolExecutor(2) as pool:
        rows = sweep.loss_sweep(uav_1x4, ps, tol=1e-4, executor=pool)
    assert [r["p"] for r in rows] == ps
    for a, b in zip(serial, rows):
        assert b["radius"] == pytest.approx(a["radius"], rel=1e-12)
        assert b["gamma"] == a["gamma"] and b["bracket"] == a["bracket"]   # the same searches, bit for bit
    assert rows[0]["normalized"] == 1.0
