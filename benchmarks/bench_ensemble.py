"""Monte Carlo ensembles: R = 1000 loss realizations of the 6-car lossy platoon, batched against sequential runs.

Design budget (design.md, issue 14 item 5): a 1000-run ensemble at least 50× faster than 1000 sequential
``simulate`` calls, measured in the same run.  The sequential baseline is measured on a subset of
``SEQUENTIAL`` runs (the same seeds as the ensemble's first runs) and scaled to R linearly — each
sequential run costs the same, so the scaling is exact up to timing noise; the figure says so.  Every
measured sequential run is also compared with its realization in the ensemble (bit for bit).

Cases: the shipped platoon (one Bernoulli channel shared by the followers) and the same platoon with
one independent link per follower (5 channels).  Prints the figures and writes
benchmarks/results/ensemble.json.  Run: ``python benchmarks/bench_ensemble.py``.
"""
from __future__ import annotations

import json
import os
import time

import numpy as np

import meshflight as mf
from meshflight.solvers.ensemble import run_seed
from meshflight.topologies import path

R = 1000
SEQUENTIAL = 50
SEED = 0


def case(name: str, overrides: dict) -> dict:
    d = mf.load(path("examples/platoon_leader_lossy.toml"), overrides=overrides)
    mf.simulate(d, 1.0, seed=SEED, progress=False)                 # compile the blocks once, outside the timings
    t0 = time.perf_counter()
    e = mf.simulate(d, seed=SEED, runs=R, progress=False)
    batched = time.perf_counter() - t0
    t0 = time.perf_counter()
    singles = [mf.simulate(d, seed=run_seed(SEED, r), progress=False) for r in range(SEQUENTIAL)]
    seq = (time.perf_counter() - t0) / SEQUENTIAL
    identical = all(np.array_equal(e.run(r)[n], s[n]) for r, s in enumerate(singles) for n in s.names)
    row = {"case": name, "channels": len(e.channels), "runs": R, "steps": e.steps,
           "recorded_values_per_step": int(e.records.shape[1]), "batched_s": batched,
           "sequential_measured_runs": SEQUENTIAL, "sequential_per_run_s": seq,
           "sequential_scaled_s": seq * R, "ratio": seq * R / batched,
           "batched_us_per_run_step": 1e6 * batched / (R * e.steps),
           "sequential_us_per_step": 1e6 * seq / e.steps, "runs_identical_to_sequential": identical,
           "budget_ratio": 50.0, "meets_budget": bool(seq * R / batched >= 50.0)}
    print(f"{name}: {R} runs × {e.steps} steps batched in {batched:.2f} s "
          f"({row['batched_us_per_run_step']:.2f} µs per run-step); sequential {seq * 1e3:.1f} ms per run "
          f"(measured on {SEQUENTIAL} runs, scaled to {R}: {seq * R:.1f} s); ratio {row['ratio']:.0f} "
          f"(budget ≥ 50: {'met' if row['meets_budget'] else 'NOT met'}); the {SEQUENTIAL} runs equal the "
          f"ensemble's bit for bit: {identical}")
    return row


def main() -> None:
    rows = [case("platoon_leader_lossy (shared link)", {}),
            case("platoon_leader_lossy, independent links", {"channel.links": "independent"})]
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "ensemble.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as fh:
        json.dump({"benchmark": "bench_ensemble", "cpu_count": os.cpu_count(),
                   "load_average_1min": os.getloadavg()[0], "cases": rows,
                   "note": f"sequential time measured on {SEQUENTIAL} runs and scaled linearly to {R}"}, fh, indent=1)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
