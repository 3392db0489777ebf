"""Benchmark: formations with one independent lossy link per vehicle (issue 14), in one run.

For each formation, the same diagram with ONE shared link (2 modes, the
baseline measured in this run) and with independent links (the moment form,
k + 1 terms):

* extraction (``linearize(reduce=False)``), reduction, SMS;
* the ratio of each to the shared-link time;
* memory: the moment form stores M₀ and Σ r_i (2n + q + m) numbers for the
  links; a Gramian is n² doubles (8 n² bytes) whichever form;
* H∞ at one p with its certificate where it fits the budget, against the
  full 2^k-mode enumeration's time on a small formation;
* H∞ by the moment route (:mod:`meshflight.solvers._links_hinf`) against the
  2k-mode equivalent (the baseline) on the platoon and the 9-UAV mesh, and
  on the 10×10 mesh the certified norm to tol 1e-3 by the search-free route
  (:func:`mesh_hinf_10x10`), with the structured against the dense Schur form
  and the open-loop bracket as same-run baselines.

Formations: the 9-UAV mesh (8 links), the 10×10 UAV mesh (99 links), the
lossy platoon at 5, 100 and 1000 followers (``--quick``: up to 100).

    python benchmarks/bench_links.py [--quick | --mesh-10x10-only]

Results: benchmarks/results/links.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time

import meshflight as mf
from meshflight.solvers.hinf import hinf_norm
from meshflight.solvers.mjls import sms

HERE = os.path.dirname(os.path.abspath(__file__))
PLATOON = "examples/platoon_independent_links.toml"
UAV = "examples/uav_mesh_independent_links.toml"


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def load(name, links, **over):
    over = {"channel.links": links, **over}
    if name == PLATOON and "pattern.followers" in over:
        n = over["pattern.followers"]
        over["analysis.outputs"] = [f"e{i}.e" for i in range(1, n + 1)] + [
            {"signal": f"u{i}.y", "weight": 0.1} for i in range(1, n + 1)]
    return mf.load(mf.topologies.path(name), overrides=over)


def formation(label, name, hinf=False, shared_reduce=True, **over):
    """One formation, shared link then independent links.

    ``shared_reduce=False``: the shared-link baseline is only extracted (its dense unobservable-subspace
    reduction is O(n³) repeated SVDs, minutes at 6000 states; the moment form's is block by block).
    """
    row = dict(formation=label)
    for links in ("shared", "independent"):
        d = load(name, links, **over)
        m_raw, t_x = timed(lambda: mf.linearize(d, reduce=False))
        if links == "shared" and not shared_reduce:
            row[links] = dict(states=m_raw.n_states, links=len(d.channels), extract_seconds=t_x,
                              reduce="not run (dense O(n³) reduction)")
            continue
        m, t_lin = timed(lambda: mf.linearize(d))
        (stable, radius), t_sms = timed(lambda: sms(m))
        r = dict(states=m.n_states, links=len(d.channels), extract_seconds=t_x, linearize_seconds=t_lin,
                 reduce_seconds=max(t_lin - t_x, 0.0), sms_seconds=t_sms, stable=stable, radius=radius,
                 gramian_mb=8 * m.n_states ** 2 / 1e6)
        if links == "independent":
            r["terms"] = m.n_links + 1
            r["stored_mb"] = 8 * (m.A0.size + m.B0.size + m.C0.size + m.D0.size
                                  + sum(t.L.size + t.R.size for t in m.links)) / 1e6
        if hinf:
            h, t_h = timed(lambda: hinf_norm(m))
            r.update(hinf_seconds=t_h, gamma=h.gamma, bracket=list(h.bracket), status=h.status)
        row[links] = r
    s, i = row["shared"], row["independent"]
    row["ratio_extract"] = i["extract_seconds"] / s["extract_seconds"]
    if "sms_seconds" in s:
        row["ratio_sms"] = i["sms_seconds"] / max(s["sms_seconds"], 1e-9)
    shared_sms = f"{s['sms_seconds']:.2f} s" if "sms_seconds" in s else "not run"
    print(f"{label:>24}: n={i['states']:5d} k={i['links']:4d}  extract {i['extract_seconds']:7.2f} s "
          f"(shared {s['extract_seconds']:6.2f} s, ×{row['ratio_extract']:.1f})  reduce {i['reduce_seconds']:6.2f} s  "
          f"SMS {i['sms_seconds']:6.2f} s (shared {shared_sms})  radius {i['radius']:.10f}"
          + (f"  H∞ {i['gamma']:.6g} {i['status']} in {i['hinf_seconds']:.1f} s" if hinf else ""))
    return row


def enumeration_baseline():
    """H∞ of the 5-link platoon: moment form (6 terms) against the enumerated 32-mode MJLS."""
    m = mf.linearize(load(PLATOON, "independent"))
    hm, t_m = timed(lambda: hinf_norm(m))
    en = m.enumerate()
    he, t_e = timed(lambda: hinf_norm(en))
    print(f"platoon, 5 links, H∞: moment form {t_m:.2f} s ({hm.gamma:.6f}, {hm.status}), enumeration of "
          f"{en.n_modes} modes {t_e:.2f} s ({he.gamma:.6f}, {he.status}): ×{t_e / t_m:.1f}")
    return dict(moment_seconds=t_m, enumeration_seconds=t_e, modes=en.n_modes, ratio=t_e / t_m,
                gamma_moment=hm.gamma, gamma_enumeration=he.gamma, status=[hm.status, he.status])


def hinf_routes(label, name, **over):
    """H∞ of the independent-link form by the moment route against the 2k-mode equivalent (the baseline)."""
    import warnings
    m = mf.linearize(load(name, "independent", **over))
    row = dict(formation=label, states=m.n_states, links=m.n_links)
    for route in ("equivalent", "moment"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            h, t = timed(lambda: hinf_norm(m, route=route))
        row[route] = dict(seconds=t, gamma=h.gamma, bracket=list(h.bracket), status=h.status,
                          upper_kind=h.certificate.upper.kind if h.certificate and h.certificate.upper else None)
    row["ratio"] = row["equivalent"]["seconds"] / row["moment"]["seconds"]
    e, o = row["equivalent"], row["moment"]
    print(f"{label:>24}: H∞ equivalent {e['seconds']:.1f} s ({e['gamma']:.7g}, {e['status']}, bracket "
          f"[{e['bracket'][0]:.6g}, {e['bracket'][1]:.6g}]); moment {o['seconds']:.1f} s ({o['gamma']:.7g}, "
          f"{o['status']}, [{o['bracket'][0]:.6g}, {o['bracket'][1]:.6g}]): ×{row['ratio']:.1f}")
    return row


def mesh_hinf_10x10():
    """10×10 mesh, 99 links, moment form: H∞ at p = 0.2 with its certificate, and the pieces against their baselines.

    * ``hinf_norm(m, tol=1e-3)``: the search-free route (:mod:`meshflight.solvers._links_upper`):
      sinusoid lower end, one Newton sequence at γ_lo(1 + 5e-4), a strict
      certificate checked in double-double; then ``verify_certificate``;
    * the real Schur form of Ā: structured (:mod:`meshflight.solvers._stein_structured`)
      against ``scipy.linalg.schur`` (the dense reduction the Stein solves used), same run;
    * :func:`~meshflight.solvers._links_hinf.lyapunov_bracket` (the loose open-loop bracket of the
      previous sessions), same run.
    """
    import warnings

    import numpy as np
    import scipy.linalg as sla
    from meshflight.solvers import _links_hinf, _stein_structured, verify_certificate
    from meshflight.solvers._links_game import MomentGame
    load0 = os.getloadavg()
    d = load(UAV, "independent", **{"pattern.rows": 10, "pattern.cols": 10})
    m, t_lin = timed(lambda: mf.linearize(d))
    n = m.n_states
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        h, t_h = timed(lambda: hinf_norm(m, tol=1e-3))
    ok, t_v = timed(lambda: verify_certificate(m, h.certificate))
    A = m.mean()[0]
    _, t_ss = timed(lambda: _stein_structured.structured_schur(A))
    _, t_ds = timed(lambda: sla.schur(A, output="real"))
    cert, t_b = timed(lambda: _links_hinf.lyapunov_bracket(m, MomentGame(m)))
    lo, hi = h.bracket
    up = h.certificate.upper
    row = dict(states=n, links=m.n_links, p=float(m.links[0].p), tol=1e-3, linearize_seconds=t_lin,
               hinf_seconds=t_h, status=h.status, gamma=h.gamma, bracket=[lo, hi], bracket_ratio=hi / lo - 1,
               verified=list(ok), verify_seconds=t_v, upper_eps=up.eps if up is not None else None,
               upper_margin=[up.min_eig, up.threshold] if up is not None else None,
               detail={k: v for k, v in h.detail.items() if k != "route"},
               schur_structured_seconds=t_ss, schur_dense_seconds=t_ds, schur_ratio=t_ds / t_ss,
               open_loop_bracket=[cert.lower.gamma, cert.upper.gamma], open_loop_bracket_seconds=t_b,
               load_before=load0, load_after=os.getloadavg())
    print(f"UAV mesh 10×10, 99 links: H∞ {h.status} bracket [{lo:.7g}, {hi:.7g}] (ratio {hi / lo - 1:.2e}) in "
          f"{t_h:.1f} s, re-checked {tuple(ok)} in {t_v:.1f} s; Schur form of Ā structured {t_ss:.2f} s vs dense "
          f"{t_ds:.1f} s (×{t_ds / t_ss:.0f}); open-loop bracket [{cert.lower.gamma:.6g}, {cert.upper.gamma:.6g}] "
          f"in {t_b:.1f} s; load {load0[0]:.2f} → {os.getloadavg()[0]:.2f}")
    return row


def _mesh_only(path):
    """Re-measure the mesh_10x10_hinf key alone and update it in ``path``."""
    out = json.load(open(path)) if os.path.exists(path) else {}
    out["mesh_10x10_hinf"] = mesh_hinf_10x10()
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print("updated mesh_10x10_hinf in", path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 1000-car platoon and the 10×10 mesh")
    ap.add_argument("--mesh-10x10-only", action="store_true",
                    help="only the 10×10 mesh's certified H∞; updates that key of the results")
    args = ap.parse_args()
    if args.mesh_10x10_only:
        return _mesh_only(os.path.join(HERE, "results", "links.json"))
    out = dict(machine=platform.platform(), cpus=os.cpu_count(), load_before=os.getloadavg())
    out["hinf_enumeration"] = enumeration_baseline()
    rows = [formation("platoon, 5 followers", PLATOON, hinf=True),
            formation("UAV mesh 3×3", UAV, hinf=True),
            formation("platoon, 100 followers", PLATOON, **{"pattern.followers": 100})]
    if not args.quick:
        rows.append(formation("UAV mesh 10×10", UAV, **{"pattern.rows": 10, "pattern.cols": 10}))
        rows.append(formation("platoon, 1000 followers", PLATOON, shared_reduce=False, **{"pattern.followers": 1000}))
    out["formations"] = rows
    out["hinf_routes"] = [hinf_routes("platoon, 5 links", PLATOON), hinf_routes("UAV mesh 3×3, 8 links", UAV)]
    if not args.quick:
        out["mesh_10x10_hinf"] = mesh_hinf_10x10()
    out["max_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    out["load_after"] = os.getloadavg()
    path = os.path.join(HERE, "results", "links.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()
