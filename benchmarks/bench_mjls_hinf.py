"""Benchmark: MJLS H∞ norm, Riccati (Newton + γ search) against the LMI of Theorem 5.3.

Random stable two-mode i.i.d. MJLS (seeded), p = (0.5, 0.5).  For n = 10, 30,
45, 60 both methods run in the same process (speedup = t_lmi / t_riccati);
then the Riccati method alone at n = 150 and a 51-point sweep over the loss
probability p at n = 150, each point warm-started (gamma0) from the previous.

    python benchmarks/bench_mjls_hinf.py [--quick] [--sweep-points 51]

``--quick`` skips the LMI for n ≥ 45 (Clarabel: 19 s at n = 40, 221 s at 60,
shared/design.md).  Results: benchmarks/results/mjls_hinf.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from meshflight.solvers.mjls import MJLS, hinf_norm


def random_iid(n, p, seed=0, m=2, q=4):
    rng = np.random.default_rng(seed)
    A1 = rng.standard_normal((n, n)) / np.sqrt(n)
    A1 *= 0.9 / np.abs(np.linalg.eigvals(A1)).max()
    A2 = A1 + 0.3 * rng.standard_normal((n, n)) / np.sqrt(n)
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((q, n))
    D = np.zeros((q, m))
    return MJLS.iid([A1, A2], [B, B], [C, C], [D, D], [1 - p, p], dt=0.1)


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the LMI for n >= 45")
    ap.add_argument("--sweep-points", type=int, default=51)
    ap.add_argument("--sweep-n", type=int, default=150)
    args = ap.parse_args()
    rows = []
    print(f"{'n':>5} {'t_riccati[s]':>13} {'t_lmi[s]':>10} {'speedup':>9} {'gamma_ric':>12} {'gamma_lmi':>12} {'rel.diff':>9}")
    for n in (10, 30, 45, 60):
        m = random_iid(n, 0.5, seed=n)
        ric, t_r = timed(lambda: hinf_norm(m, method="riccati", return_info=True))
        row = dict(n=n, t_riccati=t_r, gamma_riccati=ric.gamma, riccati_tests=ric.iterations, **ric.detail)
        if args.quick and n >= 45:
            row.update(t_lmi=None, gamma_lmi=None, speedup=None, rel_diff=None)
        else:
            lmi, t_l = timed(lambda: hinf_norm(m, method="lmi", return_info=True))
            row.update(t_lmi=t_l, gamma_lmi=lmi.gamma, speedup=t_l / t_r,
                       rel_diff=abs(ric.gamma - lmi.gamma) / lmi.gamma, lmi_status=lmi.detail["solver_status"])
        rows.append(row)
        fmt = lambda v, f: (f % v) if v is not None else "-"
        print(f"{n:5d} {t_r:13.3f} {fmt(row['t_lmi'], '%10.3f'):>10} {fmt(row['speedup'], '%9.1f'):>9} "
              f"{ric.gamma:12.6g} {fmt(row['gamma_lmi'], '%12.6g'):>12} {fmt(row['rel_diff'], '%9.1e'):>9}")
    n = args.sweep_n
    m = random_iid(n, 0.5, seed=n)
    single, t_single = timed(lambda: hinf_norm(m, method="riccati", return_info=True))
    print(f"riccati alone n={n}: {t_single:.2f} s, gamma={single.gamma:.6g}, tests={single.iterations}")
    ps = np.linspace(0.0, 1.0, args.sweep_points)
    sweep, g_prev = [], None
    t0 = time.perf_counter()
    for p in ps:
        mp = random_iid(n, float(p), seed=n)
        r, t = timed(lambda: hinf_norm(mp, method="auto", return_info=True, gamma0=g_prev))
        g_prev = r.gamma if np.isfinite(r.gamma) else None
        sweep.append(dict(p=float(p), gamma=r.gamma, seconds=t, tests=r.iterations, method=r.method, status=r.status))
    t_sweep = time.perf_counter() - t0
    print(f"{args.sweep_points}-point sweep n={n}: {t_sweep:.1f} s "
          f"(median {np.median([s['seconds'] for s in sweep]):.2f} s/point)")
    out = dict(machine=platform.platform(), cpus=os.cpu_count(), quick=args.quick, rows=rows,
               riccati_alone=dict(n=n, seconds=t_single, gamma=single.gamma, tests=single.iterations),
               sweep=dict(n=n, points=args.sweep_points, seconds=t_sweep, results=sweep))
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "mjls_hinf.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()
