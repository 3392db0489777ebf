"""Co-simulation throughput: a 1000-car predecessor platoon, 60 s at 100 Hz, against baselines in the same run.

Design budget (design.md): identical native blocks ≥ 5 million vehicle-steps per second on 2 cores (the
1000-car platoon under 1.5 s).  Baselines measured in the same run, so the figure is a ratio:

* ``batch by batch``: the same master evaluating and advancing each batch of identical blocks with
  its own numpy calls, i.e. without the sparse step of an all-affine diagram (solvers/_cosim_linear.py);
* ``per_block``: the same platoon advanced one block at a time by a plain Python loop over the same
  ZOH matrices (what a master without batching does);
* the exact method on a 6-car platoon (the whole LTI set as one system), per vehicle-step.

Prints the figures and writes benchmarks/results/cosim.json.  Run: ``python benchmarks/bench_cosim.py``.
"""
from __future__ import annotations

import json
import os
import time
from unittest import mock

import numpy as np

import meshflight as mf
from meshflight.solvers import cosim
from meshflight.solvers.cosim import zoh_matrices
from meshflight.topologies import path

N, T, H = 1000, 60.0, 0.01


def platoon(n: int):
    return mf.load(path("thesis/ch2_predecessor.toml"), overrides={"pattern.followers": n, "sample_time": H})


def batched(n: int, sparse_step: bool = True):
    """Seconds for the blockwise run, and the run (spacing errors of cars 10, n - 1, n)."""
    d = platoon(n)
    with mock.patch.object(cosim, "linear_step", cosim.linear_step if sparse_step else lambda eng, steps: None):
        t0 = time.perf_counter()
        r = mf.simulate(d, T, method="blockwise", record=["e10.e", f"e{n - 1}.e", f"e{n}.e"], progress=False)
        dt = time.perf_counter() - t0
    return dt, r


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


def exact_small(sparse_step: bool = True) -> float:
    d = mf.load(path("thesis/ch2_predecessor.toml"))
    with mock.patch.object(cosim, "linear_step", cosim.linear_step if sparse_step else lambda eng, steps: None):
        t0 = time.perf_counter()
        mf.simulate(d, T, progress=False)
        return (time.perf_counter() - t0) / (6 * round(T / H))


def main() -> dict:
    batched(10)                                   # warm-up: compile the block functions once
    batched(10, sparse_step=False)
    t_batch, r = batched(N)
    t_groups, r_groups = batched(N, sparse_step=False)
    t_batch = min(t_batch, batched(N)[0])         # the better of two runs each: the machine is shared
    t_groups = min(t_groups, batched(N, sparse_step=False)[0])
    agree = max(float(np.max(np.abs(r[n] - r_groups[n]))) / max(float(np.max(np.abs(r_groups[n]))), 1.0)
                for n in r.names)
    steps = round(T / H)
    ref_steps = 300
    t_ref = per_block_loop(N, ref_steps) * steps / ref_steps
    vs = N * steps
    out = {
        "vehicles": N, "steps": steps, "vehicle_steps": vs,
        "batched_s": t_batch, "batched_vehicle_steps_per_s": vs / t_batch,
        "batch_by_batch_s": t_groups, "batch_by_batch_vehicle_steps_per_s": vs / t_groups,
        "speedup_vs_batch_by_batch": t_groups / t_batch, "max_rel_diff_vs_batch_by_batch": agree,
        "per_block_loop_s_extrapolated": t_ref, "speedup_vs_per_block_loop": t_ref / t_batch,
        "exact_method_us_per_vehicle_step_6cars": min(exact_small(), exact_small()) * 1e6,
        "exact_method_batch_by_batch_us_per_vehicle_step_6cars": min(exact_small(False), exact_small(False)) * 1e6,
        "budget_vehicle_steps_per_s": 5e6, "meets_budget": vs / t_batch >= 5e6,
        "peak_e10": float(np.max(np.abs(r["e10.e"]))),
        "peak_e_last": float(np.max(np.abs(r[f"e{N}.e"]))),   # 0: in 60 s the wave does not reach car 1000
    }
    os.makedirs(os.path.join(os.path.dirname(__file__), "results"), exist_ok=True)
    with open(os.path.join(os.path.dirname(__file__), "results", "cosim.json"), "w") as fh:
        json.dump(out, fh, indent=2)
    print(f"{N}-car platoon, {T:g} s at {1 / H:g} Hz: {t_batch:.2f} s = {vs / t_batch / 1e6:.2f} M vehicle-steps/s "
          f"(budget 5 M); batch by batch {t_groups:.2f} s → ×{t_groups / t_batch:.2f} (max rel. diff {agree:.1e}); "
          f"per-block Python loop {t_ref:.1f} s → ×{t_ref / t_batch:.0f}")
    print(f"exact method (6 cars): {out['exact_method_us_per_vehicle_step_6cars']:.2f} µs per vehicle-step "
          f"(batch by batch {out['exact_method_batch_by_batch_us_per_vehicle_step_6cars']:.2f})")
    return out


if __name__ == "__main__":
    main()
