"""Benchmark: communication requirements (issue 15) — the (T, p_max) frontier.

Measured in one run, so the ratios hold on any machine:

* the 3×3 helicopter mesh (``thesis/ch6_uav_mesh_leader``, policy 'zero',
  139 states), budget K = 2 over the ideal network, 8 log-spaced sample times
  from 0.05 s to 0.4 s: the frontier on two processes (the issue's budget:
  < 2 min on 2 cores) and serially;
* the baseline it replaces: at T = 0.1 s, the same search on p with the full
  certified norm (``hinf_norm``, tol 1e-4) at every point instead of the
  budget test at the level, to the same p tolerance — the ratio is the gain of
  "a test at the budget is enough";
* the lossy platoon (23 states) at T = 0.1 s, both ways.

Usage: ``python benchmarks/bench_requirements.py [--quick]`` (quick: 3 sample
times, no serial run of the mesh).  Times are wall clock; ``load_average``
before and after shows how shared the cores were.
Writes ``benchmarks/results/requirements.json``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
import warnings

import numpy as np

import meshflight as mf
from meshflight.solvers.hinf import HinfWarning, hinf_norm
from meshflight.solvers.requirements import MEETS, FAILS, UNDECIDED, _model_fn, frontier, max_loss
from meshflight.topologies import path
from meshflight.topologies.rebuild import with_sample_time

HERE = os.path.dirname(os.path.abspath(__file__))


def _models(d, Ts):
    return [(T, mf.linearize(with_sample_time(d, T) if not math.isclose(T, d.sample_time) else d)) for T in Ts]


def _naive(m, budget, p_tol):
    """The same search on p, each point decided by the full certified norm (its bracket against the level)."""
    at = _model_fn(m, None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HinfWarning)
        lo0, hi0 = hinf_norm(at(0.0)).bracket

        def test(p):
            lo, hi = hinf_norm(at(p)).bracket
            v = MEETS if hi < budget * lo0 else FAILS if lo > budget * hi0 else UNDECIDED
            return dict(verdict=v, how="hinf_norm", gamma_bracket=[lo, hi])
        return max_loss(at, budget * lo0, fail_level=budget * hi0, p_tol=p_tol, test=test)


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def _row(r):
    return {k: r.get(k) for k in ("T", "p_max", "bracket", "status", "tests", "gamma_at_p_max")}


def main(quick: bool = False) -> dict:
    out: dict = {"machine": platform.platform(), "cpus": os.cpu_count(), "load_average_before": os.getloadavg()}
    p_tol = 1e-3
    # --- the lossy platoon --------------------------------------------------
    d = mf.load("topologies/examples/platoon_leader_lossy.toml")
    (pm,) = _models(d, [0.1])
    rows, t_fast = _timed(lambda: frontier([pm], 2.0, p_tol=p_tol, gamma_at_p_max=False))
    naive, t_naive = _timed(lambda: _naive(pm[1], 2.0, p_tol))
    out["platoon"] = dict(budget_test_s=t_fast, full_norm_s=t_naive, ratio=t_naive / t_fast, row=_row(rows[0]),
                          full_norm_row=dict(p_max=naive["p_max"], bracket=naive["bracket"], status=naive["status"],
                                             tests=len(naive["tests"])))
    print(f"platoon T=0.1 K=2: budget tests {t_fast:.2f} s, full norms {t_naive:.2f} s (×{t_naive / t_fast:.1f}); "
          f"p_max {rows[0]['p_max']:.5g} vs {naive['p_max']}")
    # --- the 3×3 mesh ---------------------------------------------------------
    d = mf.load(path("thesis/ch6_uav_mesh_leader.toml"), overrides={"channel.policy": "zero"})
    Ts = [float(t) for t in (np.geomspace(0.05, 0.4, 3 if quick else 8))]
    models, t_lin = _timed(lambda: _models(d, Ts))
    par, t_par = _timed(lambda: frontier(models, 2.0, p_tol=p_tol, gamma_at_p_max=False, executor=2))
    mesh = dict(sample_times=Ts, linearize_s=t_lin, processes2_s=t_par, budget_s=120.0,
                budget_met=bool(t_lin + t_par < 120.0), rows=[_row(r) for r in par])
    print(f"3x3 mesh, {len(Ts)} sample times: linearize {t_lin:.1f} s, frontier on 2 processes {t_par:.1f} s "
          f"(budget 120 s {'met' if t_lin + t_par < 120 else 'NOT met'})")
    for r in par:
        print(f"  T={r['T']:.4g}: p_max {r['p_max']}, bracket {r['bracket']}, {r['status']}, {r['tests']} tests")
    if not quick:
        ser, t_ser = _timed(lambda: frontier(models, 2.0, p_tol=p_tol, gamma_at_p_max=False))
        assert [_row(r) for r in ser] == mesh["rows"], "serial and process rows differ"
        mesh.update(serial_s=t_ser, parallel_speedup=t_ser / t_par)
        print(f"  serial {t_ser:.1f} s (×{t_ser / t_par:.2f} for two processes); rows identical")
        T01 = [m for T, m in models if math.isclose(T, 0.1, rel_tol=0.02)]
        m01 = T01[0] if T01 else mf.linearize(d)
        (fast,), t_fast = _timed(lambda: frontier([(0.1, m01)], 2.0, p_tol=p_tol, gamma_at_p_max=False))
        naive, t_naive = _timed(lambda: _naive(m01, 2.0, p_tol))
        mesh["baseline_T0.1"] = dict(budget_test_s=t_fast, full_norm_s=t_naive, ratio=t_naive / t_fast,
                                     row=_row(fast), full_norm_row=dict(p_max=naive["p_max"], bracket=naive["bracket"],
                                                                        status=naive["status"],
                                                                        tests=len(naive["tests"])))
        print(f"  T=0.1: budget tests {t_fast:.1f} s against full certified norms {t_naive:.1f} s "
              f"(×{t_naive / t_fast:.2f}); brackets {fast['bracket']} vs {naive['bracket']}")
    out["uav_mesh"] = mesh
    out["load_average_after"] = os.getloadavg()
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "requirements.json"), "w") as f:
        json.dump(out, f, indent=1, default=float)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
