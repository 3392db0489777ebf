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
  on the 10×10 mesh a certified (loose) bracket from two Stein solves and the
  cost of one Newton step (the search to tol 1e-4 does not fit the 2-minute
  budget and is not run).

Formations: the 9-UAV mesh (8 links), the 10×10 UAV mesh (99 links), the
lossy platoon at 5, 100 and 1000 followers (``--quick``: up to 100).

    python benchmarks/bench_links.py [--quick]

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
    """10×10 mesh, 99 links, moment form: what is certified within the budget, and the cost of the pieces.

    * the certified bracket of :func:`~meshflight.solvers._links_hinf.lyapunov_bracket`
      (two open-loop Stein solves, one rigorous upper check, the mean system's
      frequency witness), re-checked by ``verify_certificate``;
    * one Hamiltonian E[Mᵀ diag(G, I) M] and one Stein solve at a new gain with
      the open loop's Schur form as preconditioner (the cost of one Newton step
      of the γ search, which is not run: ~15 tests × ~5 steps).
    """
    import numpy as np
    from meshflight.solvers import _links_hinf, verify_certificate
    from meshflight.solvers._links_game import MomentGame
    m = mf.linearize(load(UAV, "independent", **{"pattern.rows": 10, "pattern.cols": 10}))
    game = MomentGame(m)
    n = m.n_states
    cert, t_b = timed(lambda: _links_hinf.lyapunov_bracket(m, game))
    ok, t_v = timed(lambda: verify_certificate(m, cert))
    H, t_h = timed(lambda: game.hamiltonian([np.eye(n)])[0])
    K = np.linalg.solve(1e6 * np.eye(m.n_inputs) - H[n:, n:], H[n:, :n])     # a worst-case gain at γ = 1000
    st = game.stein([K])
    _, t_s = timed(lambda: st.solve([np.eye(n)], rtol=1e-10))
    up, lo = cert.upper, cert.lower
    row = dict(states=n, links=m.n_links, bracket_seconds=t_b, verify_seconds=t_v, verified=list(ok),
               upper=up.gamma if up is not None and up.passed else None,
               lower=lo.gamma if lo is not None and lo.passed else None,
               hamiltonian_seconds=t_h, newton_step_stein_seconds=t_s, newton_step_gmres_iterations=st.iterations,
               norm_to_tol="not run: the γ search needs ~15 Newton tests of ~5 Stein solves each")
    lo_s, up_s = (f"{v:.6g}" if v is not None else "not certified" for v in (row["lower"], row["upper"]))
    print(f"UAV mesh 10×10, 99 links: certified bracket [{lo_s}, {up_s}] in {t_b:.1f} s "
          f"(re-checked {tuple(ok)} in {t_v:.1f} s); one Hamiltonian {t_h:.2f} s, one Newton-step Stein solve "
          f"{t_s:.1f} s ({st.iterations} GMRES iterations, reused Schur form)")
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 1000-car platoon and the 10×10 mesh")
    args = ap.parse_args()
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
