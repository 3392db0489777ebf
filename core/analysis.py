"""``meshflight analyze``: propagation (string/mesh stability) and packet-loss (MJLS) analysis."""
from __future__ import annotations

import json
import math
import os

import numpy as np

from meshflight._pyplot import plt
from meshflight.errors import AnalysisError
from meshflight.report import Section, StagedDir, write_report


def mjls_analysis(diagram, ps=None, *, channel=None, method="auto", progress=None) -> dict:
    """Extract the MJLS of a diagram and sweep its loss probability.

    Parameters
    ----------
    diagram : Diagram
        With Bernoulli channels and an ``[analysis]`` table.
    ps : list of float, optional
        Loss probabilities; default the channels' own p (one point).

    Returns
    -------
    dict
        ``{"modes", "states", "mode_labels", "jacobian", "sms": [{"p", "stable", "radius"}],
        "hinf": [{"p", "gamma", "normalized", "method", "status"}], "single_mode": [...]}``
    """
    from meshflight.components.channels import BernoulliChannel
    from meshflight.solvers.linearize import linearize
    from meshflight.solvers.mjls import hinf_norm
    from meshflight.solvers.sweep import loss_sweep
    chans = diagram.channels
    if not chans:
        raise AnalysisError("the diagram has no channel: a packet-loss analysis needs at least one "
                            "BernoulliChannel (or GilbertElliottChannel)", file=diagram.source)
    if channel is not None and channel not in {c.name for c in chans}:
        raise AnalysisError(f"--channel {channel!r}: no such channel (channels: {', '.join(c.name for c in chans)})",
                            file=diagram.source, block=channel)
    m = linearize(diagram)
    bern = [c for c in chans if isinstance(c, BernoulliChannel)]
    if ps is None:
        if not bern:
            raise AnalysisError("the diagram has no Bernoulli channel to sweep", file=diagram.source)
        ps = [float(bern[0].params["p"])]
    rows = loss_sweep(m, ps, channel=channel, method=method, progress=progress)
    base = getattr(m, "unreduced", None) or m
    single = []
    from meshflight.components.errors import MeshflightError
    from meshflight.solvers.linearize import reduce_unobservable
    from meshflight.solvers.mjls import MJLS
    for k in range(base.n_modes):
        one = MJLS(A=[base.A[k]], B=[base.B[k]], C=[base.C[k]], D=[base.D[k]], P=np.array([1.0]), dt=base.dt,
                   mode_labels=[base.mode_labels[k]])
        try:
            r = hinf_norm(reduce_unobservable(one))
            single.append({"mode": base.mode_labels[k], "gamma": float(r), "status": r.status,
                           "bracket": list(r.bracket)})
        except MeshflightError as e:        # reported in the row, not hidden as a NaN
            single.append({"mode": base.mode_labels[k], "gamma": float("nan"), "status": "error",
                           "reason": str(e)})
    return {"modes": base.n_modes, "states": m.n_states, "mode_labels": list(base.mode_labels),
            "jacobian": m.jacobian_method,
            "sms": [{"p": r["p"], "stable": r["stable"], "radius": r["radius"]} for r in rows],
            "hinf": [{k: r[k] for k in ("p", "gamma", "normalized", "method", "status", "bracket", "reason")
                      if k in r} for r in rows],
            "single_mode": single,
            "inputs": m.input_names, "outputs": m.output_names}


def mjls_sections(result: dict, outdir: str, name: str) -> list[Section]:
    """Report sections for the packet-loss analysis: H∞ vs p and SMS radius vs p."""
    hinf, sms = result["hinf"], result["sms"]
    ps = [r["p"] for r in hinf]
    gam = [r["gamma"] if math.isfinite(r["gamma"]) else np.nan for r in hinf]
    nor = [r["normalized"] if math.isfinite(r["normalized"]) else np.nan for r in hinf]
    rad = [r["radius"] for r in sms]
    figs = []
    if len(ps) > 1:
        fig, ax = plt.subplots(1, 2, figsize=(11, 4))
        ax[0].plot(ps, nor, "o-")
        ax[0].axhline(1.0, color="gray", lw=0.8, ls=":")
        ax[0].set_xlabel("packet loss probability p")
        ax[0].set_ylabel("γ(p) / γ(0)")
        ax[0].set_title("normalized H∞ performance")
        ax[0].grid(True, alpha=0.3)
        for s in result.get("single_mode", []):
            if math.isfinite(s["gamma"]) and gam[0] == gam[0] and gam[0]:
                ax[0].plot([0.0 if "received" in s["mode"] else 1.0], [s["gamma"] / gam[0]], "x", ms=10, mew=2,
                           color="k")
        ax[1].plot(ps, rad, "s-", color="C1")
        ax[1].axhline(1.0, color="r", lw=0.8, ls="--", label="SMS boundary")
        ax[1].set_xlabel("packet loss probability p")
        ax[1].set_ylabel("spectral radius of the second-moment operator")
        ax[1].set_title("second-moment stability")
        ax[1].legend()
        ax[1].grid(True, alpha=0.3)
        fig.suptitle(name)
        fig.tight_layout()
        fig.savefig(os.path.join(outdir, "mjls_loss_sweep.png"), dpi=110)
        plt.close(fig)
        figs.append(("mjls_loss_sweep.png", "Left: H∞ norm from w to z normalized by p = 0 (× marks: "
                     "single-mode norms by slycot). Right: SMS radius (stable below 1)."))
    rows = [[r["p"], s["stable"], s["radius"], r["gamma"], _bracket_text(r), r["normalized"], r["method"],
             r["status"]] for r, s in zip(hinf, sms)]
    text = (f"The diagram was linearized into a Markov jump linear system with {result['modes']} modes "
            f"({', '.join(result['mode_labels'])}) and {result['states']} states (Jacobians: {result['jacobian']}). "
            f"Exogenous inputs: {', '.join(result['inputs'])}. Performance outputs: {', '.join(result['outputs'])}."
            "\n\nOnly the transition matrix depends on the loss probability, so the sweep reuses one linearization. "
            "H∞ is computed by the Riccati search of Appendix C and certified both ways: the upper end of "
            "each bracket by matrices satisfying the strict Theorem 5.3 inequality, the lower end by an explicit "
            "disturbance with that gain, each checked independently; 'success' means the bracket is within the "
            "tolerance, anything else is flagged in the status column. A point that is not second-moment stable "
            "has an infinite norm.")
    numbers = {f"γ single mode ({s['mode']})": s["gamma"] for s in result.get("single_mode", [])}
    return [Section("Packet-loss analysis (MJLS)", text, numbers=numbers, figures=figs,
                    tables=[("sweep", ["p", "SMS", "radius", "γ", "certified bracket", "γ/γ(0)", "method", "status"],
                             rows)],
                    key="mjls", data={"sweep": result})]


def analyze_command(diagram, args) -> int:
    """Run the analyses that apply to the diagram and print/report them."""
    result: dict = {}
    sections: list[Section] = []
    has_formation = diagram.formation.kind in ("string", "mesh")
    has_channels = bool(diagram.channels)
    if not has_formation and not has_channels and not args.loss:
        raise AnalysisError("nothing to analyze: the diagram has no formation structure (a pattern or a "
                            "[formation] table) and no channel", file=diagram.source)
    if args.loss and not has_channels:
        raise AnalysisError("--loss needs a diagram with a lossy channel (e.g. a BernoulliChannel block)",
                            file=diagram.source)
    staged = StagedDir(args.report) if args.report else None
    outdir = staged.__enter__() if staged else None
    try:
        if has_formation and not has_channels:
            from meshflight.propagation import propagation_json, propagation_sections
            prop = propagation_json(diagram)
            result["propagation"] = prop
            if outdir:
                sections += propagation_sections(diagram, prop, outdir)
        if has_channels:
            result["mjls"] = mjls_analysis(diagram, args.loss, channel=args.channel, method=args.method)
            if outdir:
                sections += mjls_sections(result["mjls"], outdir, diagram.name)
        if outdir:
            write_report(outdir, f"meshflight analysis: {diagram.name}", sections,
                         meta={"topology": diagram.source, "step": diagram.sample_time})
    except BaseException as e:
        if staged:
            staged.__exit__(type(e), e, None)
        raise
    if staged:
        staged.__exit__(None, None, None)
    if args.json:
        print(json.dumps(_clean(result)))
    else:
        _print_summary(result, args.report)
    return 0


def _bracket_text(row: dict) -> str:
    """'[lo, hi]' of a sweep row's certified bracket, '—' when not SMS."""
    lo, hi = row.get("bracket", [math.nan, math.nan])
    if not math.isfinite(lo) and not math.isfinite(hi):
        return "—"
    return f"[{lo:.6g}, {hi:.6g}]"


def _clean(v):
    if isinstance(v, float):
        return v if math.isfinite(v) else None  # JSON has no infinity: null, with "status" saying why
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return _clean(v.item())
    return v


def _print_summary(result: dict, report: str | None) -> None:
    if "propagation" in result:
        p = result["propagation"]
        print("propagation:")
        for k, v in p.items():
            if k != "rho_vector":
                print(f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}")
    if "mjls" in result:
        mj = result["mjls"]
        print(f"MJLS: {mj['modes']} modes, {mj['states']} states")
        print("      p   SMS  radius        gamma   normalized   certified bracket        status")
        for h, s in zip(mj["hinf"], mj["sms"]):
            print(f"  {h['p']:5.3f}  {'yes' if s['stable'] else ' no'}  {s['radius']:.4f}  {h['gamma']:11.5g}  "
                  f"{h['normalized']:11.5g}   {_bracket_text(h):23s}  {h['status']}")
            if h.get("reason"):
                print(f"         {h['reason']}")
    if report:
        print(f"report: {os.path.join(report, 'report.html')}")
