"""``meshflight demo``: the main job — the thesis' Chapter 6 study of nine helicopters.

Co-simulates the 3×3 UAV mesh with packet losses (MCAP log and plots),
analyses mesh stability, extracts the packet-loss MJLS of the whole
formation, sweeps the loss probability and writes the HTML report to
``out/demo/`` (built in a staging directory and moved into place, so a
failed run leaves no half-written report).
"""
from __future__ import annotations

import os

from meshflight.report import StagedDir


def demo(args) -> int:
    from meshflight.uav_study import run_study
    out = args.out
    points = 11 if args.quick else 21
    print(f"meshflight demo: formation flight of nine helicopters (thesis Chapter 6), "
          f"{points}-point packet-loss sweep; progress on stderr", flush=True)
    with StagedDir(out) as tmp:
        res = run_study(tmp, quick=args.quick, progress=True, points=points)
    prop = res.get("propagation") or {}
    report = os.path.join(out, "report.html")
    print("summary:")
    if prop:
        print(f"  mesh stability, predecessor following: peak σ̄(T_o) {prop.get('sigma_peak', float('nan')):.3f} at "
              f"{prop.get('sigma_omega', float('nan')):.2f} rad/s, peak ρ(T_o) {prop.get('rho_peak', float('nan')):.3f} "
              f"at {prop.get('rho_omega', float('nan')):.2f} rad/s (thesis 2.27 at 2.44, 1.77 at 1.15)")
    h = res.get("hinf") or []
    if h:
        print(f"  packet-loss MJLS: {res.get('states')} states; γ(0) = {h[0]['gamma']:.4g}, γ(1) = {h[-1]['gamma']:.4g}")
    print(f"  loss policies: the co-simulation uses 'flag' (a follower that misses the leader packet flies on its "
          f"predecessors, as a real one would); the MJLS analysis uses '{res.get('policy', 'zero')}' "
          "(y_c = θ y, the thesis' model behind Fig 6.9); the report says why")
    if res.get("crossover") is not None:
        print(f"  leader information stops helping above p ≈ {res['crossover']:.3f} (thesis ≈ 0.50)")
    print(f"  log: {os.path.join(out, os.path.basename(res.get('log') or 'lossy_run.mcap'))}")
    print(f"report: {report}")
    return 0
