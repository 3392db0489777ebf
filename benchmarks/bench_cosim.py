"""Co-simulation throughput: a 1000-car predecessor platoon, 60 s at 100 Hz, against baselines in the same run.

Design budget (design.md): identical native blocks ≥ 5 million vehicle-steps per second on 2 cores (the
1000-car platoon under 1.5 s).  Baselines measured in the same run, so the figure is a ratio:

* ``per_block``: the same platoon advanced one block at a time by a plain Python loop over the same
  ZOH matrices (what a master without batching does);
* the exact method on a 6-car platoon (the whole LTI set as one system), per vehicle-step.

Prints the figures and writes benchmarks/results/cosim.json.  Run: ``python benchmarks/bench_cosim.py``.
"""
from __future__ import annotations

import json
import os
import time

import numpy as np

import meshflight as mf
from meshflight.solvers.cosim import zoh_matrices
from meshflight.topologies import path

N, T, H = 1000, 60.0, 0.01


def platoon(n: int):
    return mf.load(path("thesis/ch2_predecessor.toml"), overrides={"pattern.followers": n, "sample_time": H})


def batched(n: int) -> tuple[float, float]:
    d = platoon(n)
    t0 = time.perf_counter()
    r = mf.simulate(d, T, method="blockwise", record=[f"e{n}.e", f"e{n - 1}.e"], progress=False)
    dt = time.perf_counter() - t0
    return dt, float(np.max(np.abs(r[f"e{n}.e"])))


def per_block_loop(n: int, steps: int) -> float:
    """Reference: a Python loop over vehicles and controllers with the same discretized matrices."""
    A = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -10.0]])
    B = np.array([[0], [0], [10.0]])
    Pv, Gv = zoh_matrices(A, B, H)
    Ak, Bk, Ck, Dk = np.array([[-20.0]]), np.array([[1.0]]), np.array([[-780.0]]), np.array([[40.0]])
    Pk, Gk = zoh_matrices(Ak, Bk, H)
    xv = [np.array([-5.0 * i, 0, 0]) for i in range(n + 1)]
    xk = [np.zeros(1) for _ in range(n)]
    t0 = time.perf_counter()
    for k in range(steps):
        a0 = 2.0 if 3 <= k * H <= 11 else 0.0
        u = [None] * n
        for i in range(n):
            e = xv[i][0] - xv[i + 1][0] - 5.0
            u[i] = Ck @ xk[i] + Dk[0] * e
            xk[i] = Pk @ xk[i] + Gk[:, 0] * e
        xv[0] = Pv @ xv[0] + Gv[:, 0] * a0
        for i in range(n):
            xv[i + 1] = Pv @ xv[i + 1] + Gv[:, 0] * u[i][0]
    return time.perf_counter() - t0


def exact_small() -> float:
    d = mf.load(path("thesis/ch2_predecessor.toml"))
    t0 = time.perf_counter()
    mf.simulate(d, T, progress=False)
    return (time.perf_counter() - t0) / (6 * round(T / H))


def main() -> dict:
    batched(10)                                   # warm-up: compile the block functions once
    t_batch, peak = batched(N)
    steps = round(T / H)
    ref_steps = 300
    t_ref = per_block_loop(N, ref_steps) * steps / ref_steps
    vs = N * steps
    out = {
        "vehicles": N, "steps": steps, "vehicle_steps": vs,
        "batched_s": t_batch, "batched_vehicle_steps_per_s": vs / t_batch,
        "per_block_loop_s_extrapolated": t_ref, "speedup_vs_per_block_loop": t_ref / t_batch,
        "exact_method_us_per_vehicle_step_6cars": exact_small() * 1e6,
        "budget_vehicle_steps_per_s": 5e6, "meets_budget": vs / t_batch >= 5e6,
        "peak_e_last": peak,
    }
    os.makedirs(os.path.join(os.path.dirname(__file__), "results"), exist_ok=True)
    with open(os.path.join(os.path.dirname(__file__), "results", "cosim.json"), "w") as fh:
        json.dump(out, fh, indent=2)
    print(f"{N}-car platoon, {T:g} s at {1 / H:g} Hz: {t_batch:.2f} s = {vs / t_batch / 1e6:.2f} M vehicle-steps/s "
          f"(budget 5 M); per-block Python loop {t_ref:.1f} s → ×{t_ref / t_batch:.0f}")
    print(f"exact method (6 cars): {out['exact_method_us_per_vehicle_step_6cars']:.2f} µs per vehicle-step")
    return out


if __name__ == "__main__":
    main()
