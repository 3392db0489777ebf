"""Nonlinear co-simulation of the 3×3 R-50 formation against the linear run, in one run (issue 16).

Budget (issue 16): the rigid-body formation (nine YamahaR50Nonlinear, batched casadi CVODES) no slower
than 10× the same formation with the hover model YamahaR50 (exact LTI method), each manoeuvre with the
leader broadcast lost at p = 0.2, 30 s at 100 ms.  Both are timed here, alternately, ``REPEATS`` times
(median), after one warm-up run each (casadi compiles the batched integrator once per process).

Prints the figures and writes benchmarks/results/nonlinear_uav.json.
Run: ``python benchmarks/bench_nonlinear_uav.py``.
"""
from __future__ import annotations

import json
import os
import statistics
import time

from meshflight import nonlinear_check as nc
from meshflight.solvers.cosim import simulate
from meshflight.topologies import path

REPEATS = 5
BUDGET = 10.0


def timed(d, refs) -> float:
    t0 = time.perf_counter()
    simulate(d, nc.T_FINAL, seed=0, record=refs, progress=False)
    return time.perf_counter() - t0


def main() -> dict:
    topo = path("thesis/ch6_uav_mesh_leader.toml")
    out = {"budget_ratio": BUDGET, "repeats": REPEATS, "t_final": nc.T_FINAL, "loss_probability": nc.LOSS,
           "manoeuvres": {}}
    for man in nc.MANOEUVRES:
        ov = {"channel.p": nc.LOSS}
        dn = nc._diagram(topo, man, 1.0, True, ov)
        dl = nc._diagram(topo, man, 1.0, False, ov)
        refs = nc._followers(dn)
        timed(dn, refs), timed(dl, refs)             # warm-up: compilation of the batched functions
        tn, tl = [], []
        for _ in range(REPEATS):
            tn.append(timed(dn, refs))
            tl.append(timed(dl, refs))
        n, lin = statistics.median(tn), statistics.median(tl)
        out["manoeuvres"][man] = {"nonlinear_s": n, "linear_s": lin, "ratio": n / lin,
                                  "nonlinear_all_s": tn, "linear_all_s": tl}
        print(f"{man:9s} rigid body {n:.3f} s, hover model {lin:.3f} s, ratio {n / lin:.2f} (budget {BUDGET:g})")
    worst = max(m["ratio"] for m in out["manoeuvres"].values())
    out["worst_ratio"] = worst
    out["within_budget"] = worst <= BUDGET
    print(f"worst ratio {worst:.2f}: {'within' if worst <= BUDGET else 'OVER'} the budget of {BUDGET:g}×")
    res = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "nonlinear_uav.json")
    with open(res, "w", encoding="utf-8") as fh:
        json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
