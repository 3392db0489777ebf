"""``meshflight analyze``: propagation (string/mesh stability) and packet-loss (MJLS) analysis."""
from __future__ import annotations

import json
import math
import os

import numpy as np

from meshflight._pyplot import plt
from meshflight.errors import AnalysisError
from meshflight.report import Section, StagedDir, write_report


def mjls_analysis(diagram, ps=None, *, channel=None, method="auto", progress=None, executor=None) -> dict:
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
    ps_given = ps
    if ps is None:
        if not bern:
            raise AnalysisError("the diagram has no Bernoulli channel to sweep", file=diagram.source)
        ps = [float(bern[0].params["p"])]
    from meshflight.solvers.mjls_links import IndependentLinksMJLS
    link_p = None
    if (ps_given is None and channel is None and isinstance(m, IndependentLinksMJLS)
            and len(set(m.loss_probabilities)) > 1):
        # links with their own p (--set ch_v3.p=0.5): analyse the model as loaded, not at one common p
        link_p = dict(zip(m.channels, map(float, m.loss_probabilities)))
        rows = [_as_loaded(m, method)]
    else:
        rows = loss_sweep(m, ps, channel=channel, method=method, progress=progress, executor=executor)
    single = []
    from meshflight.components.errors import MeshflightError
    from meshflight.solvers.linearize import reduce_unobservable
    from meshflight.solvers.mjls import MJLS
    from meshflight.solvers.mjls_links import IndependentLinksMJLS
    if isinstance(m, IndependentLinksMJLS):
        # 2^k modes are never formed: the two extreme flag patterns stand for them
        k = m.n_links
        n_modes = 2 ** k
        labels = [f"moment form of {k} independent links ({', '.join(m.channels)}): {k + 1} terms"]
        extremes = [("every link received", m.at(np.ones(k))), ("every link lost", m.at(np.zeros(k)))]
    else:
        base = m.unreduced
        n_modes, labels = base.n_modes, list(base.mode_labels)
        extremes = [(base.mode_labels[j], (base.A[j], base.B[j], base.C[j], base.D[j])) for j in range(n_modes)]
    for label, (A, B, C, D) in extremes:
        one = MJLS(A=[A], B=[B], C=[C], D=[D], P=np.array([1.0]), dt=m.dt, mode_labels=[label])
        try:
            r = hinf_norm(reduce_unobservable(one))
            single.append({"mode": label, "gamma": float(r), "status": r.status,
                           "bracket": list(r.bracket)})
        except MeshflightError as e:        # reported in the row, not hidden as a NaN
            single.append({"mode": label, "gamma": float("nan"), "status": "error",
                           "reason": str(e)})
    return {"modes": n_modes, "states": m.n_states, "mode_labels": labels,
            "jacobian": m.jacobian_method,
            "sms": [{"p": r["p"], "stable": r["stable"], "radius": r["radius"]} for r in rows],
            "hinf": [{k: r[k] for k in ("p", "gamma", "normalized", "method", "status", "bracket", "reason")
                      if k in r} for r in rows],
            "single_mode": single, **({"link_p": link_p} if link_p else {}),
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
    units = {k: ("—", "H∞ norm w → z with the channel held in this mode for ever (slycot AB13DD; ∞: that mode "
                      "alone is not asymptotically stable, e.g. a held packet never refreshed)") for k in numbers}
    return [Section("Packet-loss analysis (MJLS)", text, numbers=numbers, units=units, figures=figs,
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
            from meshflight.monte_carlo import analyze_hook, executor_from
            with executor_from(getattr(args, "scheduler", None)) as ex:
                result["mjls"] = mjls_analysis(diagram, args.loss, channel=args.channel, method=args.method,
                                               executor=ex)
                if outdir:
                    sections += mjls_sections(result["mjls"], outdir, diagram.name)
                if getattr(args, "monte_carlo", None):
                    result["monte_carlo"], mc_sections = analyze_hook(diagram, args, outdir, ex)
                    sections += mc_sections
        elif getattr(args, "monte_carlo", None):
            raise AnalysisError("--monte-carlo needs a diagram with a lossy channel", file=diagram.source)
        if getattr(args, "nonlinear_check", False):
            from meshflight.nonlinear_report import nonlinear_sections
            result["nonlinear_check"], more = nonlinear_sections(args.topology, args.set, outdir)
            sections += more
        if outdir:
            from meshflight.graph_draw import graph_section
            sections.insert(0, graph_section(diagram, outdir))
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
        _print_summary(result, args.report, diagram)
        if "nonlinear_check" in result:
            from meshflight.nonlinear_report import print_summary
            print_summary(result["nonlinear_check"])
        if "monte_carlo" in result:
            from meshflight.monte_carlo import check_line
            print(check_line(result["monte_carlo"]))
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


def _width(text: str) -> int:
    """Columns a string takes on a terminal (combining marks such as the bar of σ̄ take none)."""
    import unicodedata
    return sum(0 if unicodedata.combining(c) else 1 for c in text)


def _pad(text: str, width: int, right: bool = False) -> str:
    fill = " " * max(0, width - _width(text))
    return fill + text if right else text + fill


def _value_text(key: str, v) -> str:
    if v is None:
        return "none" if key == "sigma_min_gt1_below" else "n/a"
    if key == "rho_vector":
        return "[" + ", ".join(f"{a:.3f}{b:+.3f}i" for a, b in v) + "]"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def table_lines(header: list[str], rows: list[list[str]], right: set[int] = frozenset()) -> list[str]:
    """An aligned text table (two spaces between columns; columns in ``right`` right-aligned)."""
    widths = [max(_width(r[j]) for r in [header] + rows) for j in range(len(header))]
    return ["  " + "  ".join(_pad(c, widths[j], j in right) for j, c in enumerate(r)).rstrip()
            for r in [header] + rows]


def propagation_lines(prop: dict, tde_unit: str = "") -> list[str]:
    """The propagation numbers as an aligned quantity | value | unit | meaning table, then σ̄(T_de) per N."""
    from meshflight.quantities import describe
    rows = []
    for k, v in prop.items():
        if k in ("kind", "pattern", "note", "disturbance_to_error"):
            continue
        if k == "uniform_bound" and v is None:
            continue   # exists only when ‖T_lp‖∞ < 1; not a missing number
        lab, unit, mean = describe(k)
        rows.append([lab, _value_text(k, v), unit, mean])
    out = [f"propagation: {prop.get('kind', '?')} formation ({prop.get('pattern') or 'no pattern'})"]
    out += table_lines(["quantity", "value", "unit", "meaning"], rows, right={1})
    if prop.get("note"):
        out.append(f"  note: {prop['note']}")
    tde = prop.get("disturbance_to_error")
    if tde:
        out.append("disturbance-to-error gain σ̄(T_de), every follower's input disturbance to every spacing error"
                   + (f" ({tde_unit})" if tde_unit else "") + ":")
        rows = [[N, _value_text("", r["peak"]), _value_text("", r["peak_omega"]), _value_text("", r["dc"]),
                 "yes" if r["stable"] else "NO"] for N, r in tde.items()]
        out += table_lines(["N followers", "peak", "at ω (rad/s)", "DC gain", "closed loop stable"], rows,
                           right={0, 1, 2, 3})
    return out


def _as_loaded(m, method) -> dict:
    """One sweep row for a moment-form model whose links keep their own loss probabilities."""
    from meshflight.solvers.hinf import hinf_norm
    from meshflight.solvers.linearize import with_loss_probability
    from meshflight.solvers.mjls import sms
    stable, radius = sms(m)
    h = hinf_norm(m, method=method)
    h0 = hinf_norm(with_loss_probability(m, 0.0), method=method)
    return {"p": float(max(m.loss_probabilities)), "stable": stable, "radius": radius, "gamma": float(h),
            "normalized": float(h) / float(h0) if float(h0) > 0 else float("nan"), "method": h.method,
            "status": h.status, "bracket": list(h.bracket)}


def mjls_lines(mj: dict) -> list[str]:
    """The packet-loss sweep as an aligned table, with what each column means."""
    from meshflight.quantities import describe
    out = [f"MJLS: {mj['modes']} modes ({', '.join(mj['mode_labels'])}), {mj['states']} states; "
           f"w = {', '.join(mj['inputs'])}; z = {len(mj['outputs'])} outputs"]
    rows = []
    for h, s in zip(mj["hinf"], mj["sms"]):
        rows.append([f"{h['p']:.3f}", "yes" if s["stable"] else "no", f"{s['radius']:.4f}", f"{h['gamma']:.5g}",
                     f"{h['normalized']:.5g}", _bracket_text(h), h["status"]])
    out += table_lines(["p", "SMS", "radius", "γ", "γ/γ(0)", "certified bracket", "status"], rows,
                       right={0, 2, 3, 4})
    if mj.get("link_p"):
        out.append("  each link keeps its own loss probability (p above is the largest): "
                   + ", ".join(f"{k} {v:g}" for k, v in mj["link_p"].items()))
    for h in mj["hinf"]:
        if h.get("reason"):
            out.append(f"  p = {h['p']:.3f}: {h['reason']}")
    for k, col in (("p", "p"), ("stable", "SMS"), ("radius", "radius"), ("gamma", "γ"), ("normalized", "γ/γ(0)"),
                   ("bracket", "certified bracket")):
        lab, unit, mean = describe(k)
        out.append(f"  {col}: {mean}" + ("" if unit == "—" else f" ({unit})"))
    out.append("  (all columns are dimensionless: probabilities, radii and gains)")
    return out


def _tde_unit(diagram) -> str:
    """Unit of σ̄(T_de): spacing-error unit per disturbance unit, from the first follower's ports."""
    try:
        fo = diagram.formation.followers[0]
        eu = diagram.signal(fo["spacing_error"])[1].unit
        du = diagram.signal(fo["disturbance"])[1].unit
    except (KeyError, IndexError, Exception):   # a formation without a disturbance port: no unit to state
        return ""
    return f"{eu} per {du}" if eu and du else ""


def _print_summary(result: dict, report: str | None, diagram=None) -> None:
    if "propagation" in result:
        print("\n".join(propagation_lines(result["propagation"], _tde_unit(diagram) if diagram else "")))
    if "mjls" in result:
        print("\n".join(mjls_lines(result["mjls"])))
    if report:
        print(f"report: {os.path.join(report, 'report.html')}")
