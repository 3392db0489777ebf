"""Benchmark: the packet-loss H∞ sweep of the 9-UAV MJLS (thesis Fig 6.9) and Riccati vs LMI.

Measured in one run, so the ratios hold on any machine:

* linearization of ``thesis/ch6_uav_mesh_leader.toml`` into the two-mode MJLS;
* the budget's sweep, :func:`meshflight.solvers.sweep.loss_sweep` (SMS and H∞
  at 51 points p = 0 … 1, tol 1e-3), serial and on two processes, against the
  per-point path it replaced (reduce the model at every p, SMS twice, start
  the search from the previous γ, doubling walk), measured in the same run;
* the 51-point Fig 6.9 curve of :func:`~meshflight.solvers.uav_analysis.loss_curve`
  (Riccati, log-quadratic warm starts), serial and with two worker processes;
* Riccati against the LMI of Theorem 5.3 (cvxpy + Clarabel) at p = 0.3 on a
  reduced 1×4 formation of the same vehicles (the LMI is out of reach at
  ~140 states: > 600 s from n ≈ 80, design.md), their agreement and speed ratio;
* Riccati at p = 0.3 on the full formation (tol 1e-4);
* the cost of certificates (issue 11): the serial 51-point sweep with every
  point certified both ways, against the same sweep (same models, same warm
  starts) through the uncertified H∞ code of ``UNCERTIFIED_REV``, imported from
  git beside the current one; and the certificates' own share of the time.

Usage: ``python benchmarks/bench_uav_sweep.py [--quick | --certificates-only]`` (quick: 11
points, no serial sweeps, no baseline; certificates-only: the certificate cost alone).  Times are wall clock; ``load_average`` before and
after shows how shared the two cores were.
Writes ``benchmarks/results/uav_sweep.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings

import numpy as np

import meshflight as mf
from meshflight.solvers import uav_analysis as ua
from meshflight.solvers.hinf import HinfWarning
from meshflight.solvers.mjls import MJLS, hinf_norm
from meshflight.solvers.sweep import loss_sweep
from meshflight.topologies import path

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
UNCERTIFIED_REV = "4d85549"     # the last commit before certified H∞ (issue 11)


def _uncertified_module():
    """solvers/mjls.py and its kernels as of UNCERTIFIED_REV, importable beside the current ones."""
    import importlib
    import subprocess
    import sys
    import tempfile
    tmp = tempfile.mkdtemp(prefix="mjls_uncertified_")
    pkg = os.path.join(tmp, "mjls_uncertified")
    os.makedirs(pkg)
    for name in ("mjls.py", "_mjls_riccati.py", "_mjls_lowrank.py", "_mjls_structure.py"):
        src = subprocess.run(["git", "-C", ROOT, "show", f"{UNCERTIFIED_REV}:solvers/{name}"],
                             check=True, capture_output=True, text=True).stdout
        with open(os.path.join(pkg, name), "w", encoding="utf-8") as f:
            f.write(src)
    open(os.path.join(pkg, "__init__.py"), "w").close()
    sys.path.insert(0, tmp)
    return importlib.import_module("mjls_uncertified.mjls")


def _certificate_cost(m, ps, tol):
    """Serial sweep, certified (current) against uncertified (UNCERTIFIED_REV), same models and guesses.

    The two sweeps are interleaved point by point (each keeps its own chain of
    γ guesses and, for the certified one, certificate hints, as ``loss_sweep``
    does), so a change of the machine's load during the run hits both alike.
    """
    from meshflight.solvers import sweep as sw
    old = _uncertified_module()
    models = sw._Models(m, None)
    mats = [models.at(float(p)) for p in ps]
    c = dict(seconds=0.0, rows=[], certificate_seconds=0.0, hints={})
    u = dict(seconds=0.0, rows=[])
    for p, mp in zip(ps, mats):
        g0 = sw._guess(c["rows"], float(p))
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HinfWarning)    # the row's status and bracket carry it
            r = hinf_norm(mp, tol=tol, gamma0=g0, hints=c["hints"])
        c["seconds"] += time.perf_counter() - t0
        c["hints"] = r.detail.get("hints", {})
        c["certificate_seconds"] += r.detail.get("certificate_seconds", 0.0)
        c["rows"].append({"p": float(p), "gamma": float(r), "status": r.status, "bracket": list(r.bracket)})
        g0 = sw._guess(u["rows"], float(p))
        t0 = time.perf_counter()
        om = old.MJLS(list(mp.A), list(mp.B), list(mp.C), list(mp.D), mp.P[0] if mp.is_iid else mp.P, mp.dt)
        try:
            g = float(old.hinf_norm(om, tol=tol, gamma0=g0))
        except Exception:                  # noqa: BLE001 - the old code raised SolverError
            g = float("nan")
        u["seconds"] += time.perf_counter() - t0
        u["rows"].append({"p": float(p), "gamma": g})
    return dict(certified_s=c["seconds"], uncertified_s=u["seconds"], ratio=c["seconds"] / u["seconds"],
                certificate_seconds=c["certificate_seconds"],
                certificate_share=c["certificate_seconds"] / c["seconds"],
                all_success=all(r["status"] in ("success", "not_sms") for r in c["rows"]),
                statuses={s: sum(r["status"] == s for r in c["rows"]) for s in {r["status"] for r in c["rows"]}},
                max_rel_diff=max((abs(a["gamma"] - b["gamma"]) / a["gamma"] for a, b in zip(c["rows"], u["rows"])
                                  if np.isfinite(a["gamma"]) and np.isfinite(b["gamma"])), default=0.0),
                rows=c["rows"], uncertified_rows=u["rows"])


def _at(m, p):
    return MJLS(list(m.A), list(m.B), list(m.C), list(m.D), [p, 1.0 - p], m.dt)


def _per_point_sweep(m, ps, tol):
    """The sweep before the short cuts: each point reduced and SMS-tested again, guess = previous γ."""
    from meshflight.solvers import _hinf_search as ric
    from meshflight.solvers.linearize import with_loss_probability
    from meshflight.solvers.mjls import sms
    saved, ric.WALK_GROWTH = ric.WALK_GROWTH, 2.0
    try:
        rows, g = [], None
        for p in ps:
            mp = with_loss_probability(m, p)
            stable, _ = sms(mp)
            kw = {"gamma0": g} if g is not None else {}
            gam = hinf_norm(mp, method="auto", tol=tol, **kw) if stable else float("inf")
            g = gam if np.isfinite(gam) else g
            rows.append({"p": float(p), "gamma": float(gam)})
        return rows
    finally:
        ric.WALK_GROWTH = saved


def _report_cost(cc):
    print(f"certified sweep {cc['certified_s']:.1f} s against uncertified {cc['uncertified_s']:.1f} s "
          f"(×{cc['ratio']:.2f}; certificates {cc['certificate_seconds']:.1f} s = "
          f"{100 * cc['certificate_share']:.0f} %), all certified: {cc['all_success']}, "
          f"γ within {cc['max_rel_diff']:.1e} of the uncertified code")


def _certificates_only(output) -> dict:
    """Re-measure ``certificate_cost`` alone (the rest of the JSON is kept as it was)."""
    load = os.getloadavg()
    m = mf.linearize(mf.load(path("thesis/ch6_uav_mesh_leader.toml")))
    cc = _certificate_cost(m, np.linspace(0.0, 1.0, 51), 1e-3)
    cc["load_average"] = [load, os.getloadavg()]
    _report_cost(cc)
    out = {}
    if os.path.exists(output):
        with open(output, encoding="utf-8") as fh:
            out = json.load(fh)
    out["certificate_cost"] = cc
    with open(output, "w", encoding="utf-8") as fh:
        json.dump(out, fh, indent=2)
    print(f"wrote {output} (certificate_cost)")
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="11 sweep points, parallel sweep only")
    ap.add_argument("--output", default=os.path.join(HERE, "results", "uav_sweep.json"))
    ap.add_argument("--certificates-only", action="store_true",
                    help="only the 51-point certified-vs-uncertified comparison; updates that key of --output")
    args = ap.parse_args(argv)
    if args.certificates_only:
        return _certificates_only(args.output)
    out: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                             "load_average": os.getloadavg()}, "quick": args.quick}

    t0 = time.perf_counter()
    m = mf.linearize(mf.load(path("thesis/ch6_uav_mesh_leader.toml")))
    out["linearize_s"] = time.perf_counter() - t0
    out["states"] = m.n_states
    print(f"linearize: {out['linearize_s']:.2f} s, {m.n_states} states, {m.n_modes} modes")

    ps = np.linspace(0.0, 1.0, 11 if args.quick else 51)
    t0 = time.perf_counter()
    sw = loss_sweep(m, ps, tol=1e-3, executor=2, progress=False)
    out["loss_sweep_parallel_s"] = time.perf_counter() - t0
    print(f"loss_sweep, {len(ps)} points, 2 processes: {out['loss_sweep_parallel_s']:.1f} s")
    if not args.quick:
        t0 = time.perf_counter()
        sw1 = loss_sweep(m, ps, tol=1e-3, progress=False)
        out["loss_sweep_serial_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        base = _per_point_sweep(m, ps, 1e-3)
        out["per_point_baseline_s"] = time.perf_counter() - t0
        out["loss_sweep_speedup_serial"] = out["per_point_baseline_s"] / out["loss_sweep_serial_s"]
        out["loss_sweep_speedup_parallel"] = out["per_point_baseline_s"] / out["loss_sweep_parallel_s"]
        out["loss_sweep_max_rel_diff"] = max(
            abs(a["gamma"] - b["gamma"]) / b["gamma"] for a, b in zip(sw1 + sw, base + base)
            if np.isfinite(b["gamma"]))
        print(f"loss_sweep serial {out['loss_sweep_serial_s']:.1f} s; per-point baseline "
              f"{out['per_point_baseline_s']:.1f} s (×{out['loss_sweep_speedup_serial']:.2f} serial, "
              f"×{out['loss_sweep_speedup_parallel']:.2f} on 2 processes); γ within "
              f"{out['loss_sweep_max_rel_diff']:.1e} of the baseline")
    out["loss_sweep_curve"] = [{"p": r["p"], "gamma": r["gamma"], "normalized": r["normalized"]} for r in sw]
    t0 = time.perf_counter()
    rows = ua.loss_curve(m, ps, tol=1e-3, workers=2)
    out["sweep_parallel_s"] = time.perf_counter() - t0
    out["sweep_points"] = len(ps)
    out["crossover"] = ua.crossover(rows)
    out["gamma_p0"], out["gamma_p1"] = rows[0]["gamma"], rows[-1]["gamma"]
    out["tests_per_point"] = float(np.mean([r["tests"] for r in rows]))
    print(f"{len(ps)}-point sweep, 2 processes: {out['sweep_parallel_s']:.1f} s "
          f"({out['tests_per_point']:.1f} Riccati tests per point), crossover p = {out['crossover']}")
    if not args.quick:
        t0 = time.perf_counter()
        ua.loss_curve(m, ps, tol=1e-3, workers=1)
        out["sweep_serial_s"] = time.perf_counter() - t0
        out["parallel_speedup"] = out["sweep_serial_s"] / out["sweep_parallel_s"]
        print(f"{len(ps)}-point sweep, serial: {out['sweep_serial_s']:.1f} s "
              f"(speed-up {out['parallel_speedup']:.2f}×)")
    out["curve"] = [{"p": r["p"], "gamma": r["gamma"], "normalized": r["normalized"], "tests": r["tests"]}
                    for r in rows]

    cc = _certificate_cost(m, ps, 1e-3)
    out["certificate_cost"] = cc
    _report_cost(cc)

    t0 = time.perf_counter()
    full = hinf_norm(_at(m, 0.3), method="riccati", tol=1e-4, return_info=True)
    out["full_riccati_p03"] = {"gamma": full.gamma, "seconds": time.perf_counter() - t0, "tests": full.iterations,
                               "status": full.status, "bracket": list(full.bracket)}
    print(f"9 UAVs, p = 0.3, Riccati tol 1e-4: γ = {full.gamma:.6g} in {out['full_riccati_p03']['seconds']:.1f} s")

    small = mf.linearize(mf.load(path("thesis/ch6_uav_mesh_leader.toml"),
                                 overrides={"pattern.rows": 1, "pattern.cols": 4}))   # v_1_3, v_1_4 read the channel
    ms = _at(small, 0.3)
    t0 = time.perf_counter()
    g_r = hinf_norm(ms, method="riccati", tol=1e-6)
    t_r = time.perf_counter() - t0
    t0 = time.perf_counter()
    g_l = hinf_norm(ms, method="lmi")
    t_l = time.perf_counter() - t0
    out["reduced_1x4"] = {"states": small.n_states, "p": 0.3, "riccati": g_r, "lmi": g_l,
                          "relative_difference": abs(g_r - g_l) / g_l, "riccati_s": t_r, "lmi_s": t_l,
                          "speed_ratio": t_l / t_r}
    print(f"1x4 formation ({small.n_states} states), p = 0.3: Riccati {g_r:.7g} ({t_r:.2f} s), "
          f"LMI {g_l:.7g} ({t_l:.1f} s): relative difference {abs(g_r - g_l) / g_l:.1e}, "
          f"Riccati {t_l / t_r:.0f}× faster")
    out["machine"]["load_average_after"] = os.getloadavg()
    os.makedirs(os.path.dirname(args.output), exist_ok=True)
    with open(args.output, "w", encoding="utf-8") as fh:
        json.dump(out, fh, indent=2)
    print(f"wrote {args.output}")
    return out


if __name__ == "__main__":
    main()
