"""``meshflight requirements TOPO --budget K``: which loss rates, sample times and bit rates meet a budget.

The numbers come from :func:`meshflight.solvers.requirements.requirements`
(certified budget tests, a bracketing search on p per sample time); this
module prints them, writes the JSON document and draws the feasible region.
"""
from __future__ import annotations

import argparse
import json
import math
import os

from meshflight.errors import MeshflightError


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = -1.0
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number")
    return v


def _times(text: str) -> list[float]:
    """A comma list (0.05,0.1,0.2) or START:STOP:COUNT, log-spaced."""
    import numpy as np
    try:
        if ":" in text:
            a, b, n = text.split(":")
            a, b, n = float(a), float(b), int(n)
            if not (0 < a < b and n >= 2):
                raise ValueError
            vals = list(np.geomspace(a, b, n))
        else:
            vals = [float(t) for t in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--sample-times {text!r}: expected T1,T2,... or START:STOP:COUNT "
                                         "(log-spaced), e.g. 0.05:0.4:4") from None
    if not vals or any(not (v > 0 and math.isfinite(v)) for v in vals):
        raise argparse.ArgumentTypeError(f"--sample-times {text!r}: sample times must be positive seconds")
    return [float(v) for v in vals]


def _budget(text: str):
    if text == "fallback":
        return "fallback"
    return _positive(text)


def add_arguments(s) -> None:
    """The options of ``meshflight requirements`` (TOPO and --set come from the CLI's common helper)."""
    s.add_argument("--budget", type=_budget, required=True, metavar="K",
                   help="γ(p, T) may grow to K × γ(0, T) (K ≥ 1); 'fallback': no worse than never receiving the "
                        "lossy links, γ(p, T) ≤ γ(1, T) (the crossover of Fig 6.9)")
    s.add_argument("--sample-times", type=_times, metavar="T1,T2,...",
                   help="sample times to search (or START:STOP:COUNT, log-spaced); default the topology's T × "
                        "(1/4, 1/2, 1, 2, 4)")
    s.add_argument("--packet-bits", type=_positive, metavar="B",
                   help="bits per packet: the frontier is also given over the bit rate R = B / T")
    s.add_argument("--sender", metavar="BLOCK",
                   help="with --packet-bits: overlay the §4.5 estimation bound p·ρ(e^{A_c B/R})² < 1 of this "
                        "block's own dynamics (the state the packets carry)")
    s.add_argument("--channel", help="vary only this channel's loss probability")
    s.add_argument("--p-tol", type=_positive, default=5e-4, metavar="DP",
                   help="width of the bracket on p_max (default 5e-4)")
    s.add_argument("--grid", type=int, default=6, metavar="N",
                   help="points of the first upward scan of p (default 6: 0, 0.2, ..., 1)")
    s.add_argument("--workers", type=int, default=1, metavar="N",
                   help="search the sample times in N local processes (0: one per core; default 1)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="search the sample times on this Dask scheduler")
    s.add_argument("--links", action="store_true",
                   help="instead of the frontier: rank the independent links at the topology's own sample time "
                        "and loss probabilities (γ with each link ideal / always lost, ∂γ/∂p_i), and the largest "
                        "common p that meets the budget when the k most important links get an ideal radio")
    s.add_argument("--report", metavar="DIR", help="write requirements.json and the feasible-region figures")
    s.add_argument("--json", action="store_true", help="print the frontier as one JSON document")


def _row_text(r: dict) -> str:
    T = f"T = {r['T']:.4g} s"
    if "rate" in r:
        T += f" (R = {r['rate']:.4g} bit/s)"
    st = r["status"]
    if st == "all_p":
        if r.get("reference") == "fallback":
            return f"  {T}: the lossy link beats no link at every p tested (up to {r['bracket'][0]:.4g})"
        return f"  {T}: budget met at every p tested, p = 1 included (the loss-free fallback is good enough)"
    if st == "none":
        return f"  {T}: budget not met even at p = 0 (fails at p = {r['bracket'][1]:.4g})"
    if st == "fallback_not_sms":
        return f"  {T}: {r['reason']}"
    if st == "reference_uncertified":
        return f"  {T}: refused: {r.get('reason', '')}"
    lo, hi = r["bracket"]
    rng = f"[{lo:.4g}, {hi:.4g}]" if hi is not None else f"[{lo:.4g}, ?]"
    if r["p_max"] is None:
        return f"  {T}: undecided: no p certified to meet the budget (first failure {hi})"
    g = r.get("gamma_at_p_max")
    gtxt = f", γ(p_max) = {g:.5g} (certified [{r['gamma_bracket'][0]:.5g}, {r['gamma_bracket'][1]:.5g}])" \
        if g is not None else ""
    tag = "" if st == "certified" else f"  [{st}: undecided points {', '.join(f'{u:.4g}' for u in r['undecided'])}]"
    return f"  {T}: p_max = {r['p_max']:.4g}, crossing in {rng}{gtxt}{tag}"


def text(res: dict, name: str) -> str:
    """The frontier as lines of text."""
    ref = "γ(0, T) (the ideal network)" if res["reference"] == "ideal" else "γ(1, T) (never receiving)"
    k = "" if res["reference"] == "fallback" and res["budget"] == 1 else f"{res['budget']:g} × "
    lines = [f"{name}: largest loss probability with γ(p, T) ≤ {k}{ref} (certified budget tests)"]
    lines += [_row_text(r) for r in res["frontier"]]
    if res["all_p"]:
        lines.append("the budget is met at every loss probability for every sample time searched")
    e = res.get("estimation")
    if e is not None:
        lam = max(v.real for v in e["eigenvalues"])
        if lam <= 0:
            lines.append(f"§4.5 estimation bound of {e['sender']}: no limit (largest Re λ = {lam:.3g}: "
                         "no exponential growth)")
        else:
            i = min(range(len(e["rates"])), key=lambda k: abs(e["rates"][k] - res["frontier"][0].get("rate", 0)))
            lines.append(f"§4.5 estimation bound of {e['sender']} (Re λ = {lam:.3g} 1/s): p < {e['p_max'][i]:.4g} "
                         f"at R = {e['rates'][i]:.4g} bit/s (figure frontier_R.png)")
    return "\n".join(lines)


def _json_doc(res: dict, name: str) -> dict:
    keep = ("T", "rate", "p_max", "bracket", "status", "gamma_at_p_max", "gamma_bracket", "gamma_ref",
            "gamma_ref_bracket", "level", "fail_level", "undecided", "tests", "reason")
    rows = [{k: r[k] for k in keep if k in r} for r in res["frontier"]]
    doc = {"topology": name, "budget": res["budget"], "reference": res["reference"],
           "packet_bits": res["packet_bits"], "all_p": res["all_p"], "frontier": rows}
    if res.get("estimation") is not None:
        e = res["estimation"]
        doc["estimation"] = {"sender": e["sender"], "rates": e["rates"], "p_max": e["p_max"]}
    return doc


def figure(res: dict, path: str, over: str = "T") -> str:
    """The feasible region: p_max (with its bracket) against T or against the bit rate R."""
    import numpy as np
    from meshflight._pyplot import pyplot
    plt = pyplot()
    rows = sorted((r for r in res["frontier"] if r["p_max"] is not None),
                  key=lambda r: r["T"] if over == "T" else r["rate"])
    fig, ax = plt.subplots(figsize=(5.5, 4))
    if rows:
        x = np.array([r["T"] if over == "T" else r["rate"] for r in rows])
        y = np.array([r["p_max"] for r in rows])
        hi = np.array([r["bracket"][1] if r["bracket"][1] is not None else 1.0 for r in rows])
        ax.fill_between(x, 0, y, alpha=0.25, label="budget met (certified)")
        ax.fill_between(x, y, hi, color="orange", alpha=0.4, label="crossing (bracket)")
        ax.plot(x, y, marker="o")
    if over == "R" and res.get("estimation") is not None:
        e = res["estimation"]
        ax.plot(e["rates"], e["p_max"], "k--", label="§4.5 estimation bound")
    ax.set_xscale("log")
    ax.set_xlabel("sample time T [s]" if over == "T" else "bit rate R [bit/s]")
    ax.set_ylabel("loss probability p")
    ax.set_ylim(0, 1.02)
    ax.grid(True, alpha=0.3)
    kind = "ideal" if res["reference"] == "ideal" else "fallback"
    ax.set_title(f"γ(p) ≤ {res['budget']:g} × γ({'0' if kind == 'ideal' else '1'})")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def requirements_command(diagram, args) -> int:
    """Search the frontier, print it (or its JSON), write the report folder when asked.

    The CLI has checked ``--report`` (an existing file or an unwritable place is refused before any work).
    """
    from meshflight.monte_carlo import executor_from
    from meshflight.report import StagedDir
    from meshflight.solvers.requirements import requirements
    if args.grid < 2:
        raise MeshflightError(f"--grid {args.grid}: at least 2 points")
    if args.workers < 0:
        raise MeshflightError(f"--workers {args.workers}: expected a whole number ≥ 0")
    budget, reference = (1.0, "fallback") if args.budget == "fallback" else (args.budget, "ideal")
    if args.links:
        return links_command(diagram, args, budget, reference)
    with executor_from(args.scheduler) as client:
        ex = _executor(args, client)
        res = requirements(diagram, budget, args.sample_times, reference=reference, channel=args.channel,
                           p_tol=args.p_tol, grid=args.grid, packet_bits=args.packet_bits,
                           sender=args.sender, executor=ex,
                           progress=_progress())
    doc = _json_doc(res, diagram.name)
    if args.report:
        with StagedDir(args.report) as tmp:
            figure(res, os.path.join(tmp, "frontier_T.png"), "T")
            if args.packet_bits:
                figure(res, os.path.join(tmp, "frontier_R.png"), "R")
            with open(os.path.join(tmp, "requirements.json"), "w") as f:
                json.dump(_clean(doc), f, indent=1, allow_nan=False)
    if args.json:
        print(json.dumps(_clean(doc), allow_nan=False))
    else:
        print(text(res, diagram.name))
        if args.report:
            print(f"report: {args.report}")
    return 0


def _progress():
    from meshflight.solvers.progress import Progress

    class _Bar:
        bar = None

        def __call__(self, done, total, row):
            if self.bar is None:
                self.bar = Progress("requirements", total)
            p = row.get("p_max")
            self.bar.update(done, f"T={row['T']:.3g} p_max={'?' if p is None else f'{p:.4g}'}")
            if done >= total:
                self.bar.close()
    return _Bar()


def _executor(args, client):
    return client if client is not None else (None if args.workers == 1 else (args.workers or os.cpu_count() or 1))


def _upgrade_text(rows: list[dict]) -> str:
    out = ["upgrade these links first (the k most important ideal, every other link at a common p):"]
    for r in rows:
        lo, hi = r["bracket"]
        who = ", ".join(r["upgraded"]) or "none"
        if r["status"] == "all_p":
            res = "the budget is met at every common p"
        elif r["p_max"] is None:
            res = f"not met (status {r['status']})"
        else:
            res = f"p_max = {r['p_max']:.4g} (crossing in [{lo:.4g}, {'?' if hi is None else f'{hi:.4g}'}])" + \
                ("" if r["status"] == "certified" else f" [{r['status']}]")
        out.append(f"  k = {r['k']} ({who}): {res}")
    return "\n".join(out)


def links_command(diagram, args, budget: float, reference: str) -> int:
    """``--links``: the link ranking and the upgrade frontier of a topology with independent links."""
    from meshflight.link_figure import link_importance_figure
    from meshflight.monte_carlo import executor_from
    from meshflight.report import StagedDir
    from meshflight.solvers.link_importance import link_ranking, ranking_text, upgrade_frontier
    from meshflight.solvers.linearize import linearize
    from meshflight.solvers.mjls_links import IndependentLinksMJLS
    if reference != "ideal":
        raise MeshflightError("--links ranks the links against the ideal network: give a number --budget K")
    m = linearize(diagram)
    if not isinstance(m, IndependentLinksMJLS):
        raise MeshflightError(f"--links needs independent links ([channel] links = \"independent\"); "
                              f"{diagram.name} linearizes to {m.n_modes} joint modes", file=diagram.source)
    with executor_from(args.scheduler) as client:
        ex = _executor(args, client)
        rows = link_ranking(m, budget=budget, executor=ex)
        up = upgrade_frontier(m, rows, budget, p_tol=max(args.p_tol, 1e-3), executor=ex)
    doc = {"topology": diagram.name, "budget": budget, "T": m.dt, "ranking": rows.to_dict(), "upgrade": up}
    if args.report:
        with StagedDir(args.report) as tmp:
            link_importance_figure(diagram, rows, os.path.join(tmp, "links.png"))
            with open(os.path.join(tmp, "requirements.json"), "w") as f:
                json.dump(_clean(doc), f, indent=1, allow_nan=False)
    if args.json:
        print(json.dumps(_clean(doc), allow_nan=False))
    else:
        print(f"{diagram.name}: which links matter (T = {m.dt:g} s, budget {budget:g} × γ(every link ideal))")
        print(ranking_text(rows))
        print(_upgrade_text(up))
        if args.report:
            print(f"report: {args.report}")
    return 0


def _clean(v):
    """JSON has no infinity or NaN: they become null (the row's status says why), numpy values plain ones."""
    import numpy as np
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, complex):
        return [_clean(v.real), _clean(v.imag)]
    return v
