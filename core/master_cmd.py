"""``meshflight check TOPO --master jacobi|gauss-seidel|direct --step H [--order a,b,…]``.

Reports whether a co-simulation master's coupling is stable at step H, from
the linearized blocks (:mod:`meshflight.solvers.master_stability`), with the
largest stable step.  The verdict is information, not a failure: exit 0.
"""
from __future__ import annotations

import json

from meshflight.components.errors import AnalysisError

_NAMES = {"jacobi": "Jacobi (outputs transferred after every block's step, as libcosim and fmpy.ssp)",
          "gauss-seidel": "Gauss–Seidel (blocks stepped in order, each with the outputs of those before it)",
          "direct": "meshflight's direct coupling (outputs at t_k solved with the inputs of t_k)"}


def add_arguments(parser) -> None:
    """The ``check`` options of the master stability check."""
    parser.add_argument("--master", choices=sorted(_NAMES),
                        help="report whether this co-simulation master is stable at --step (see docs/fmi.md)")
    parser.add_argument("--step", type=float, metavar="H", help="communication step of --master (default: sample_time)")
    parser.add_argument("--order", metavar="A,B,...", help="block order of --master gauss-seidel (default: file order)")


def master_check(d, args) -> int:
    """Print the verdict of ``--master`` at ``--step`` for diagram ``d`` (text, or JSON with ``--json``)."""
    from meshflight.solvers.master_stability import master_stability
    if args.order and args.master != "gauss-seidel":
        raise AnalysisError("--order applies to --master gauss-seidel only", file=d.source)
    order = [s.strip() for s in args.order.split(",") if s.strip()] if args.order else None
    r = master_stability(d, args.master, args.step, order)
    if getattr(args, "json", False):
        print(json.dumps({"master": r.master, "step": r.step, "spectral_radius": r.spectral_radius,
                          "verdict": r.verdict, "largest_stable_step": r.largest_stable_step, "order": r.order}))
        return 0
    hstar = ("any step up to 1e4·H" if r.largest_stable_step == float("inf")
             else f"{r.largest_stable_step:.4g} s (to 1e-4)")
    print(f"master: {_NAMES[r.master]}" + (f", order {', '.join(r.order)}" if r.order else ""))
    print(f"step {r.step:g} s: {r.verdict} (spectral radius of the one-step map {r.spectral_radius:.6g})")
    print(f"largest stable step: {hstar}")
    return 0
