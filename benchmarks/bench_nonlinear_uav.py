"""Nonlinear co-simulation of the 3×3 R-50 formation against the linear run, in one run (issue 16).

Budget (issue 16): the rigid-body formation (nine YamahaR50Nonlinear, batched casadi) no slower than 10×
the same formation with the hover model YamahaR50 (the master's linear step), each manoeuvre with the
leader broadcast lost at p = 0.2, 30 s at 100 ms.  The rigid body is timed with both its integrators —
``rk4`` (batched fixed-step RK4, what ``analyze --nonlinear-check`` uses) and ``cvodes`` (the master's
CVODES at 1e-10) — alternately with the linear run, ``REPEATS`` times (median), after one warm-up run each
(casadi compiles the batched functions once per process); the largest difference between the two
integrators' spacing errors, relative to their peak, is recorded too.

Prints the figures and writes benchmarks/results/nonlinear_uav.json.
Run: ``python benchmarks/bench_nonlinear_uav.py``.
"""
from __future__ import annotations

import json
import os
import statistics
import time

import numpy as np

from meshflight import nonlinear_check as nc
from meshflight.solvers.cosim import simulate
from meshflight.topologies import path

REPEATS = 5
#: the three manoeuvres of issue 16 (the earth-axis turn diverges at its nominal amplitude)
MANOEUVRES = ("hover", "straight", "turn")
BUDGET = 10.0


def timed(d, refs):
    t0 = time.perf_counter()
    r = simulate(d, nc.T_FINAL, seed=0, record=refs, progress=False)
    return time.perf_counter() - t0, np.hstack([np.atleast_2d(r[x]) for x in refs])


def main() -> dict:
    topo = path("thesis/ch6_uav_mesh_leader.toml")
    out = {"budget_ratio": BUDGET, "repeats": REPEATS, "t_final": nc.T_FINAL, "loss_probability": nc.LOSS,
           "manoeuvres": {}}
    for man in MANOEUVRES:
        ov = {"channel.p": nc.LOSS}
        runs = {"rk4": nc._diagram(topo, man, 1.0, True, dict(ov, **{"vehicle.integrator": "rk4"})),
                "cvodes": nc._diagram(topo, man, 1.0, True, dict(ov, **{"vehicle.integrator": "cvodes"})),
                "linear": nc._diagram(topo, man, 1.0, False, ov)}
        refs = nc._followers(runs["linear"])
        e = {k: timed(d, refs)[1] for k, d in runs.items()}           # warm-up: compilation
        times = {k: [] for k in runs}
        for _ in range(REPEATS):
            for k, d in runs.items():
                times[k].append(timed(d, refs)[0])
        med = {k: statistics.median(v) for k, v in times.items()}
        diff = float(np.abs(e["rk4"] - e["cvodes"]).max() / np.abs(e["cvodes"]).max())
        out["manoeuvres"][man] = {"rk4_s": med["rk4"], "cvodes_s": med["cvodes"], "linear_s": med["linear"],
                                  "ratio": med["rk4"] / med["linear"], "ratio_cvodes": med["cvodes"] / med["linear"],
                                  "rk4_vs_cvodes": diff, "all_s": times}
        print(f"{man:9s} rigid body rk4 {med['rk4']:.3f} s, cvodes {med['cvodes']:.3f} s, hover model "
              f"{med['linear']:.3f} s: ratio {med['rk4'] / med['linear']:.2f} (cvodes "
              f"{med['cvodes'] / med['linear']:.2f}; budget {BUDGET:g}); rk4 vs cvodes {diff:.1e}")
    worst = max(m["ratio"] for m in out["manoeuvres"].values())
    out["worst_ratio"] = worst
    out["within_budget"] = worst <= BUDGET
    out["worst_ratio_cvodes"] = max(m["ratio_cvodes"] for m in out["manoeuvres"].values())
    print(f"worst ratio {worst:.2f} (rk4): {'within' if worst <= BUDGET else 'OVER'} the budget of {BUDGET:g}×; "
          f"cvodes {out['worst_ratio_cvodes']:.2f}")
    res = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "nonlinear_uav.json")
    with open(res, "w", encoding="utf-8") as fh:
        json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
