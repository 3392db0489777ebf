"""Benchmark: MJLS H∞ norm, Riccati (Newton + γ search) against the LMI of Theorem 5.3.

Systems: two-mode i.i.d. MJLS built like a packet-loss loop, A_lost =
A_recv + b cᵀ (a rank-1 mode difference, the structure the low-rank Stein
solver exploits), seeded; and the thesis' 9-UAV formation (Figs 6.7–6.9,
139 states, rank-4 mode difference) linearized from
topologies/thesis/ch6_uav_mesh_leader.toml.

Reported, with the pre-optimization implementation (git revision
``BASELINE_REV``, imported from git into a temporary package) measured in
the same run as the reference for the ratios:

* per-point H∞ (cold start, p = 0.5) at n = 150, new and baseline;
* the 51-point loss sweep at n = 150 and on the 9-UAV MJLS, each point
  warm-started from the extrapolated neighbours (as solvers.uav_analysis
  does); the baseline's sweep is timed on its first ``--baseline-points``
  points only (it took 271 s for 51) and reported per point;
* LMI vs Riccati agreement and speedup at n = 10, 30 (and 45, 60 unless --quick);
* with --large: SMS and one H∞ at n ≈ 1500 (block-diagonal stack of
  packet-loss loops with a sparse coupling and one shared lossy channel).

    python benchmarks/bench_mjls_hinf.py [--quick] [--large] [--sweep-points 51]

Results: benchmarks/results/mjls_hinf.json.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

from meshflight.solvers.mjls import MJLS, hinf_norm, sms

BASELINE_REV = "78eff99"        # last commit of solvers/mjls.py before the low-rank / Cayley rewrite
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def packet_loss(n, p, seed=0, m=2, q=4, radius=0.9, coupling=0.3):
    """A_recv random with spectral radius ``radius``; A_lost = A_recv + b cᵀ (rank 1)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    A *= radius / np.abs(np.linalg.eigvals(A)).max()
    b = rng.standard_normal((n, 1))
    c = rng.standard_normal((n, 1))
    b *= coupling / np.linalg.norm(b)
    c *= 1.0 / np.linalg.norm(c)
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((q, n))
    D = np.zeros((q, m))
    return MJLS.iid([A + b @ c.T, A], [B, B], [C, C], [D, D], [p, 1 - p], dt=0.1)


def large_packet_loss(blocks, size, p, seed=0):
    """blocks × size states: packet-loss loops on the diagonal, a sparse chain coupling, one lossy link (rank 2)."""
    rng = np.random.default_rng(seed)
    n = blocks * size
    A = np.zeros((n, n))
    for k in range(blocks):
        a = rng.standard_normal((size, size)) / np.sqrt(size)
        A[k * size:(k + 1) * size, k * size:(k + 1) * size] = 0.85 * a / np.abs(np.linalg.eigvals(a)).max()
        if k:
            A[k * size, (k - 1) * size] = 0.2
    bl = np.zeros((n, 2))
    bl[:size, 0] = rng.standard_normal(size) * 0.1
    bl[size:2 * size, 1] = rng.standard_normal(size) * 0.1
    cl = np.zeros((n, 2))
    cl[:size, :] = rng.standard_normal((size, 2)) / np.sqrt(size)
    B = rng.standard_normal((n, 2)) / np.sqrt(n)
    C = rng.standard_normal((4, n)) / np.sqrt(n)
    D = np.zeros((4, 2))
    return MJLS.iid([A, A + bl @ cl.T], [B, B], [C, C], [D, D], [p, 1 - p], dt=0.1)


def uav9():
    import meshflight as mf
    from meshflight.solvers.linearize import with_loss_probability
    m = mf.linearize(mf.load(os.path.join(ROOT, "topologies/thesis/ch6_uav_mesh_leader.toml")))
    return m, with_loss_probability


def baseline_module():
    """The mjls module as of BASELINE_REV, importable beside the current one."""
    tmp = tempfile.mkdtemp(prefix="mjls_baseline_")
    pkg = os.path.join(tmp, "mjls_baseline")
    os.makedirs(pkg)
    for name in ("mjls.py", "_mjls_riccati.py"):
        src = subprocess.run(["git", "-C", ROOT, "show", f"{BASELINE_REV}:solvers/{name}"],
                             check=True, capture_output=True, text=True).stdout
        with open(os.path.join(pkg, name), "w") as f:
            f.write(src)
    open(os.path.join(pkg, "__init__.py"), "w").close()
    sys.path.insert(0, tmp)
    return importlib.import_module("mjls_baseline.mjls")


def _detail(r):
    """The result's counts and timings (its own Riccati test count is already a column)."""
    return {k: v for k, v in r.detail.items() if k != "riccati_tests"}


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def guess_from(rows, p):
    """Linear extrapolation of log γ from the previous two points.

    The points are upper bounds within tol, so quadratic extrapolation
    amplifies that noise ~4× while the curvature term is ~1e-5 here.
    """
    good = [r for r in rows if math.isfinite(r["gamma"])]
    if not good:
        return {}
    if len(good) == 1:
        return {"gamma0": good[-1]["gamma"]}
    (p1, g1), (p2, g2) = [(r["p"], math.log(r["gamma"])) for r in good[-2:]]
    return {"gamma0": math.exp(g2 + (g2 - g1) * (p - p2) / (p2 - p1))}


def sweep(make, ps, fn=hinf_norm, tol=1e-4):
    rows = []
    t0 = time.perf_counter()
    for p in ps:
        mp = make(float(p))
        r, t = timed(lambda: fn(mp, method="auto", tol=tol, return_info=True, **guess_from(rows, float(p))))
        rows.append(dict(p=float(p), gamma=float(r.gamma), seconds=t, tests=int(r.iterations), method=r.method,
                         status=r.status, bracket=list(getattr(r, "bracket", ())),
                         certificate_seconds=getattr(r, "detail", {}).get("certificate_seconds", 0.0)))
    return rows, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the LMI at n = 45 and 60")
    ap.add_argument("--large", action="store_true", help="SMS and one H∞ at n ≈ 1500 (minutes)")
    ap.add_argument("--sweep-points", type=int, default=51)
    ap.add_argument("--baseline-points", type=int, default=3, help="baseline sweep points timed")
    args = ap.parse_args()
    old = baseline_module()
    warm = packet_loss(10, 0.5)                 # imports and BLAS set-up outside the timings
    hinf_norm(warm, method="riccati"), old.hinf_norm(warm, method="riccati"), hinf_norm(warm, method="lmi")
    out = dict(machine=platform.platform(), cpus=os.cpu_count(), load=os.getloadavg(), quick=args.quick,
               baseline_rev=BASELINE_REV)

    # --- LMI vs Riccati (new and baseline) at small n
    rows = []
    print(f"{'n':>4} {'t_ric':>8} {'t_base':>8} {'t_lmi':>8} {'lmi/ric':>8} {'g_ric':>11} {'g_lmi':>11} "
          f"{'ric-lmi':>8} {'ric-base':>8}")
    for n in ((10, 30) if args.quick else (10, 30, 45, 60)):
        m = packet_loss(n, 0.5, seed=n)
        ric, t_r = timed(lambda: hinf_norm(m, method="riccati", return_info=True))
        base, t_b = timed(lambda: old.hinf_norm(m, method="riccati", return_info=True))
        lmi, t_l = timed(lambda: hinf_norm(m, method="lmi", return_info=True))
        row = dict(n=n, t_riccati=t_r, t_baseline=t_b, t_lmi=t_l, speedup_vs_lmi=t_l / t_r,
                   speedup_vs_baseline=t_b / t_r, gamma_riccati=ric.gamma, gamma_baseline=base.gamma,
                   gamma_lmi=lmi.gamma, rel_diff_lmi=abs(ric.gamma - lmi.gamma) / lmi.gamma,
                   rel_diff_baseline=abs(ric.gamma - base.gamma) / base.gamma, riccati_tests=ric.iterations,
                   lmi_status=lmi.detail["solver_status"], **_detail(ric))
        rows.append(row)
        print(f"{n:4d} {t_r:8.3f} {t_b:8.3f} {t_l:8.2f} {t_l / t_r:8.1f} {ric.gamma:11.6g} {lmi.gamma:11.6g} "
              f"{row['rel_diff_lmi']:8.1e} {row['rel_diff_baseline']:8.1e}")
    out["lmi_vs_riccati"] = rows

    # --- one point at n = 150, cold start
    n = 150
    m = packet_loss(n, 0.5, seed=n)
    new, t_new = timed(lambda: hinf_norm(m, method="riccati", return_info=True))
    base, t_base = timed(lambda: old.hinf_norm(m, method="riccati", return_info=True))
    out["point_n150"] = dict(n=n, seconds=t_new, baseline_seconds=t_base, speedup=t_base / t_new,
                             gamma=new.gamma, baseline_gamma=base.gamma, tests=new.iterations,
                             baseline_tests=base.iterations, rel_diff=abs(new.gamma - base.gamma) / base.gamma,
                             **_detail(new))
    print(f"n={n} one point (cold): {t_new:.2f} s (baseline {t_base:.2f} s, ×{t_base / t_new:.1f}), "
          f"gamma {new.gamma:.7g} vs {base.gamma:.7g}, tests {new.iterations} vs {base.iterations}")

    # --- sweeps
    ps = np.linspace(0.0, 1.0, args.sweep_points)
    res, t_sw = sweep(lambda p: packet_loss(n, p, seed=n), ps)
    bres, t_bsw = sweep(lambda p: packet_loss(n, p, seed=n), ps[1:1 + args.baseline_points], fn=old.hinf_norm)
    per_new = np.mean([r["seconds"] for r in res[1:-1]])
    per_old = t_bsw / max(len(bres), 1)
    out["sweep_n150"] = dict(n=n, points=len(ps), seconds=t_sw, per_point=per_new,
                             certificate_share=sum(r["certificate_seconds"] for r in res) / t_sw,
                             all_success=all(r["status"] in ("success", "not_sms") for r in res),
                             baseline_per_point=per_old, baseline_points=len(bres),
                             speedup_per_point=per_old / per_new, results=res)
    print(f"{len(ps)}-point sweep n={n}: {t_sw:.1f} s ({per_new:.3f} s/point; baseline {per_old:.2f} s/point "
          f"on {len(bres)} points, ×{per_old / per_new:.1f})")

    mu, with_p = uav9()
    res, t_sw = sweep(lambda p: with_p(mu, p), ps)
    bres, t_bsw = sweep(lambda p: with_p(mu, p), ps[1:1 + args.baseline_points], fn=old.hinf_norm)
    per_new = np.mean([r["seconds"] for r in res[1:-1]])
    per_old = t_bsw / max(len(bres), 1)
    out["sweep_uav9"] = dict(n=mu.n_states, points=len(ps), seconds=t_sw, per_point=per_new,
                             certificate_share=sum(r["certificate_seconds"] for r in res) / t_sw,
                             all_success=all(r["status"] in ("success", "not_sms") for r in res),
                             baseline_per_point=per_old, baseline_points=len(bres),
                             speedup_per_point=per_old / per_new, results=res,
                             baseline_results=bres)
    print(f"{len(ps)}-point sweep 9-UAV (n={mu.n_states}): {t_sw:.1f} s ({per_new:.3f} s/point; baseline "
          f"{per_old:.2f} s/point, ×{per_old / per_new:.1f})")
    m9 = with_p(mu, 0.5)
    one, t_one = timed(lambda: hinf_norm(m9, method="riccati", return_info=True))
    out["point_uav9"] = dict(n=m9.n_states, seconds=t_one, gamma=one.gamma, tests=one.iterations, **_detail(one))
    print(f"9-UAV one point p=0.5 (cold): {t_one:.2f} s, gamma {one.gamma:.7g}, tests {one.iterations}")

    if args.large:
        ml = large_packet_loss(100, 15, 0.5)
        (st, rad), t_s = timed(lambda: sms(ml))
        g, t_h = timed(lambda: hinf_norm(ml, method="riccati", return_info=True))
        out["large"] = dict(n=ml.n_states, sms_seconds=t_s, radius=rad, stable=st, hinf_seconds=t_h,
                            gamma=g.gamma, tests=g.iterations, **_detail(g))
        print(f"n={ml.n_states}: sms {t_s:.1f} s (radius {rad:.6f}), H∞ {t_h:.1f} s (gamma {g.gamma:.6g}, "
              f"{g.iterations} tests)")
    path = os.path.join(HERE, "results", "mjls_hinf.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()
