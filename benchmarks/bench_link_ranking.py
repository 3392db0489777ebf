"""Benchmark: link ranking of the 3×3 UAV mesh with 8 independent leader links (issue 15 item 5).

Measured in one run, so the ratios hold on any machine:

* linearization of ``topologies/examples/uav_mesh_independent_links.toml``
  (139 states, 8 links at p = 0.2) into its moment form;
* :func:`meshflight.solvers.link_importance.link_ranking` at tol 1e-3 — the
  operating point's certified γ and its 8 envelope derivatives, then 16
  certified γ with one link ideal / lost — on two worker processes (the
  budget: < 60 s on 2 cores) and serially (the baseline), with the rows
  compared for identity;
* the envelope derivative (one Riccati fold bisection + one ARPACK eigenvector
  for all 8 links) against central finite differences of the fold for one
  link (two fold bisections), i.e. ×8 for all links.

Usage: ``python benchmarks/bench_link_ranking.py [--quick]`` (quick: no serial
baseline).  Times are wall clock; ``load_average`` before and after shows how
shared the two cores were.  Writes ``benchmarks/results/link_ranking.json``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time

import numpy as np

import meshflight as mf
from meshflight.solvers import _link_envelope as env
from meshflight.solvers import link_importance as li

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
MESH = os.path.join(ROOT, "topologies", "examples", "uav_mesh_independent_links.toml")
TOL = 1e-3


def _timed(fn, *a, **k):
    t0 = time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t0


def _fd_one_link(m, gamma, slope, i, h=1e-2):
    """Central difference of the Riccati fold in p_i: two bisections of Newton tests to 1e-9.

    h = 0.01, not 1e-3: on this mesh the fold found by Newton verdicts is reproducible only to
    ~4e-5 relative (γ ≈ 109: ±0.004), which a step of 1e-3 turns into ±2 % (measured:
    34.4 at h = 1e-3, 39.8 at 3e-4, 34.9966 at 0.02, 34.9994 at 0.01).
    """
    vals = []
    for s in (1, -1):
        ps = m.loss_probabilities.copy()
        ps[i] += s * h
        mp = m.with_loss_probability(ps)
        g1 = gamma + s * h * slope
        g, _, _, _ = env._fold(env._game(mp), g1 * (1 - 3e-3), g1 * (1 + 3e-3), 1e-9)
        vals.append(g)
    return (vals[0] - vals[1]) / (2 * h)


def _summary(rows):
    return [dict(rank=r["rank"], link=r["link"], gamma_ideal=r["gamma_ideal"], status_ideal=r["status_ideal"],
                 bracket_ideal=r["bracket_ideal"], gamma_lost=r["gamma_lost"], status_lost=r["status_lost"],
                 bracket_lost=r["bracket_lost"], range=r["range"], dgamma_dp=r["dgamma_dp"],
                 derivative_rank=r["derivative_rank"]) for r in rows]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the serial baseline")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    m, t_lin = _timed(lambda: mf.linearize(mf.load(MESH)))
    print(f"linearized: {m} in {t_lin:.2f} s")
    pooled, t_pool = _timed(li.link_ranking, m, tol=TOL, executor=2)
    print(f"link_ranking on 2 processes: {t_pool:.1f} s (budget 60 s)")
    print(li.ranking_text(pooled))
    res = dict(machine=platform.platform(), cpus=os.cpu_count(), tol=TOL, model=repr(m), linearize_s=t_lin,
               ranking_processes_s=t_pool, budget_s=60.0, within_budget=t_pool < 60.0,
               operating=pooled.operating, rows=_summary(pooled))
    if not args.quick:
        serial, t_ser = _timed(li.link_ranking, m, tol=TOL)
        same = [dict(r) for r in serial] == [dict(r) for r in pooled] and serial.operating == pooled.operating
        print(f"serial baseline: {t_ser:.1f} s; processes/serial = {t_pool / t_ser:.2f}; identical rows: {same}")
        res.update(ranking_serial_s=t_ser, processes_over_serial=t_pool / t_ser, identical_rows=same)
    g = pooled.operating["fold"]["gamma"] if pooled.operating.get("fold") else pooled.operating["gamma"]
    (d_env, t_env) = _timed(li.dgamma_dp, m, tol=TOL)
    i = int(np.argmax(d_env["dgamma_dp"]))
    fd, t_fd = _timed(_fd_one_link, m, g, float(d_env["dgamma_dp"][i]), i)
    rel = abs(d_env["dgamma_dp"][i] / fd - 1)
    print(f"envelope derivative (all 8 links, norm + fold + eigenvector): {t_env:.1f} s; finite differences of "
          f"the fold for one link: {t_fd:.1f} s (x8 = {8 * t_fd:.1f} s for all); link {m.channels[i]}: "
          f"envelope {d_env['dgamma_dp'][i]:.6g}, FD {fd:.6g} (rel {rel:.1e})")
    res.update(envelope_s=t_env, fd_one_link_s=t_fd, fd_all_links_projected_s=8 * t_fd,
               fd_over_envelope=8 * t_fd / t_env,
               fd_check=dict(link=m.channels[i], envelope=float(d_env["dgamma_dp"][i]), finite_difference=fd,
                             relative=rel))
    res["load_average"] = dict(before=load0, after=os.getloadavg())
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    out = os.path.join(HERE, "results", "link_ranking.json")
    with open(out, "w", encoding="utf-8") as f:
        json.dump(res, f, indent=1, default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else str(v))
    print(f"wrote {out}; load average before {load0}, after {res['load_average']['after']}")


if __name__ == "__main__":
    main()
