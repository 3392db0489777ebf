"""Benchmark: second-moment stability through the common block-triangular structure.

Systems: the thesis' UAV mesh (topologies/thesis/ch6_uav_mesh_leader.toml,
Eq 6.6 with λ = 0.4, the leader's broadcast lost with probability p = 0.5)
at rows × cols = 3×3, 4×4, 5×5 and 10×10 (1504 states), linearized by
meshflight; and a seeded random i.i.d. two-mode MJLS, block lower-triangular
with 30 blocks of 10 states whose order is shuffled (n = 300).

Reported, in one run:

* the 10×10 mesh: ``sms`` time (structured; median of ``--repeat`` runs),
  radius, number and size of the blocks, and the time to find them; the
  unstructured kernel is not run there (ARPACK did not converge in minutes,
  docs/api.md);
* the baseline ratio: structured vs unstructured (``use_structure=False``,
  the code before the decomposition) time on the systems where the
  unstructured one finishes, with the relative difference of the radii.

    python benchmarks/bench_mjls_structure.py [--repeat 3] [--no-10x10]

Results: benchmarks/results/mjls_structure.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time

import numpy as np

import meshflight as mf
from meshflight.solvers import _mjls_structure as st
from meshflight.solvers.linearize import with_loss_probability
from meshflight.solvers.mjls import MJLS, second_moment_radius, sms

HERE = os.path.dirname(os.path.abspath(__file__))
P_LOSS = 0.5


def timed(fn, repeat=1):
    """(result, median seconds over ``repeat`` runs)."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return out, statistics.median(times)


def uav_mesh(rows, cols):
    d = mf.load(mf.topologies.path("thesis/ch6_uav_mesh_leader.toml"),
                overrides={"pattern.rows": rows, "pattern.cols": cols})
    return with_loss_probability(mf.linearize(d), P_LOSS)


def random_triangular(blocks=30, size=10, p=0.5, seed=0):
    """Shuffled block lower-triangular i.i.d. MJLS: block radii spread over [0.5, 0.95], dense coupling below."""
    rng = np.random.default_rng(seed)
    n = blocks * size
    A = [np.tril(rng.standard_normal((n, n)) * 0.02) for _ in range(2)]
    for k, rad in enumerate(np.linspace(0.5, 0.95, blocks)):
        s = slice(k * size, (k + 1) * size)
        for j, a in enumerate(A):
            b = rng.standard_normal((size, size))
            a[s, s] = (rad if j == 0 else 0.9 * rad) * b / np.abs(np.linalg.eigvals(b)).max()
    perm = rng.permutation(n)
    A = [a[np.ix_(perm, perm)] for a in A]
    z = [np.zeros((n, 1))] * 2, [np.zeros((1, n))] * 2, [np.zeros((1, 1))] * 2
    return MJLS.iid(A, *z, [p, 1 - p], dt=0.1)


def compare(name, m, repeat):
    """Structured vs unstructured radius and time on ``m``."""
    blocks, t_blocks = timed(lambda: st.triangular_blocks(st.mode_matrices(m)), repeat)
    r_s, t_s = timed(lambda: second_moment_radius(m), repeat)
    r_u, t_u = timed(lambda: second_moment_radius(m, use_structure=False))
    row = dict(system=name, n=m.n_states, blocks=len(blocks), largest_block=int(max(b.size for b in blocks)),
               structured_seconds=t_s, find_blocks_seconds=t_blocks, unstructured_seconds=t_u,
               speedup=t_u / t_s, radius=r_s, unstructured_radius=r_u, rel_diff=abs(r_s - r_u) / r_u)
    print(f"{name:>22} n={m.n_states:5d} blocks={len(blocks):4d} (≤{row['largest_block']:3d}) "
          f"structured {t_s:8.3f} s  unstructured {t_u:8.2f} s  ×{t_u / t_s:7.1f}  "
          f"radius {r_s:.12f} (rel diff {row['rel_diff']:.1e})")
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs of the structured radius (median)")
    ap.add_argument("--no-10x10", dest="big", action="store_false", help="skip the 10×10 mesh (~1 min to build)")
    args = ap.parse_args()
    second_moment_radius(random_triangular(3, 4))            # imports and BLAS set-up outside the timings
    out = dict(machine=platform.platform(), cpus=os.cpu_count(), load=os.getloadavg(), p_loss=P_LOSS)

    rows = [compare("random 30×10 shuffled", random_triangular(), args.repeat)]
    for r in (3, 4, 5):
        m, t_build = timed(lambda: uav_mesh(r, r))
        rows.append(dict(compare(f"UAV mesh {r}×{r}", m, args.repeat), build_seconds=t_build))
    out["baseline"] = rows

    if args.big:
        m, t_build = timed(lambda: uav_mesh(10, 10))
        blocks, t_blocks = timed(lambda: st.triangular_blocks(st.mode_matrices(m)), args.repeat)
        (stable, radius), t_sms = timed(lambda: sms(m), args.repeat)
        out["uav_10x10"] = dict(n=m.n_states, build_seconds=t_build, sms_seconds=t_sms,
                                find_blocks_seconds=t_blocks, stable=stable, radius=radius,
                                reference_radius=math.exp(-2 * 0.01 * 0.1), blocks=len(blocks),
                                largest_block=int(max(b.size for b in blocks)), unstructured="not run")
        print(f"UAV mesh 10×10 n={m.n_states}: sms {t_sms:.3f} s (blocks {t_blocks:.3f} s, {len(blocks)} blocks "
              f"≤ {out['uav_10x10']['largest_block']}), stable={stable}, radius {radius:.12f}; "
              f"building it (load + linearize + p) {t_build:.1f} s")
    path = os.path.join(HERE, "results", "mjls_structure.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()
