"""``meshflight synthesize``: mode-dependent H∞ output feedback (Theorem 5.4) for a topology's open slot.

The topology leaves the controller slot open (``[synthesis]`` controls and
measurements); for each loss probability the Eq 5.9 plant is extracted from
the diagram, the Eq 5.13 LMI is solved, the controller of Eq 5.17 rebuilt and
its closed loop checked independently with :func:`meshflight.solvers.hinf_norm`.
``-o`` writes the topology with the slot closed by an ``MJLSController`` block
(the controller of the largest feasible p), ready to co-simulate with real
packet losses.
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from meshflight.errors import AnalysisError
from meshflight.report import Section, StagedDir, write_report


def synthesize_sweep(diagram, ps, progress=None, workers: int = 1, time_limit: float | None = None):
    """Synthesize at each p; return rows and the results.

    ``workers`` = 1 solves in increasing p, each point warm-started from the
    previous success; more (0: one per core) solves in local processes.
    ``time_limit`` (seconds per point) is passed to ``hinf_synthesis``.
    """
    from meshflight.solvers.plant import generalized_plant
    from meshflight.solvers.progress import Progress
    from meshflight.solvers.sweep import run
    from meshflight.solvers.synthesis import synthesis_chunk
    order = sorted(set(float(p) for p in ps) | {0.0})
    bar = Progress("synthesis", len(order), enabled=progress)
    n = (os.cpu_count() or 1) if workers == 0 else workers
    executor = n if n > 1 and len(order) > 1 else None
    bar.update(0, f"solving the LMI of Eq 5.13 at p={order[0]:.3g}" if executor is None else f"{n} processes")
    points = [(p, generalized_plant(diagram, p)) for p in order]
    done = run(synthesis_chunk, points, {"time_limit": time_limit}, executor=executor, piece=None,
               progress=lambda k, total, row: bar.update(k, _note(order, k, row, executor)))
    results = dict(done)
    bar.close()
    g0 = results[0.0].gamma if results[0.0].status == "success" else math.inf
    rows = []
    for p in [float(x) for x in ps]:
        r = results[p]
        rows.append({"p": p, "gamma": r.gamma, "normalized": r.gamma / g0 if math.isfinite(g0) else math.inf,
                     "closed_loop_gamma": r.closed_loop_gamma, "verified": bool(r.verified), "status": r.status,
                     "message": r.message})
    return rows, results


def _note(order, k, row, executor) -> str:
    """The progress note after ``k`` points: the last one's γ, and the point now solving (serial runs)."""
    last = f"p={row[0]:.3g} gave γ={row[1].gamma:.4g}"
    if executor is None and k < len(order):
        return f"{last}; solving the LMI of Eq 5.13 at p={order[k]:.3g}"
    return last


def controller_topology(diagram, result, path: str, design_p: float) -> str:
    """Write the diagram with its open slot closed by the synthesized ``MJLSController``.

    The document is the one the loader recorded (:func:`meshflight.topologies.writer.closed_document`);
    the file is replaced atomically.
    """
    from meshflight.topologies.writer import closed_document, toml_text
    chans = [c.name for c in diagram.channels]
    if len(chans) != 1:
        raise AnalysisError(f"the controller reads one channel's mode; the diagram has {len(chans)} channels",
                            file=diagram.source)
    c = result.controller
    # the channel runs at the loss probability the controller was designed for
    params = {chans[0]: {"p": float(design_p)}} if "p" in getattr(diagram.blocks[chans[0]], "params", {}) else {}
    blocks = [{"name": "controller", "type": "MJLSController",
               "params": {"Ac": [a.tolist() for a in c.Ac], "Bc": [b.tolist() for b in c.Bc],
                          "Cc": [m.tolist() for m in c.Cc], "channel": chans[0]}}]
    conns = []
    meas, ctrl = list(diagram.synthesis.measurements), list(diagram.synthesis.controls)
    size = lambda ref: diagram.blocks[ref.split(".")[0]].port(ref.split(".")[1]).size
    if len(meas) == 1:
        conns.append({"from": meas[0], "to": "controller.y"})
    else:
        blocks.append({"name": "controller_in", "type": "Mux", "params": {"sizes": [size(r) for r in meas]}})
        conns += [{"from": r, "to": f"controller_in.u{k + 1}"} for k, r in enumerate(meas)]
        conns.append({"from": "controller_in.y", "to": "controller.y"})
    if len(ctrl) == 1:
        conns.append({"from": "controller.u", "to": ctrl[0]})
    else:
        blocks.append({"name": "controller_out", "type": "Demux", "params": {"sizes": [size(r) for r in ctrl]}})
        conns.append({"from": "controller.u", "to": "controller_out.u"})
        conns += [{"from": f"controller_out.y{k + 1}", "to": r} for k, r in enumerate(ctrl)]
    doc = closed_document(diagram, params=params, blocks=blocks, connections=conns)
    text = toml_text(doc, [f"{os.path.basename(diagram.source or diagram.name)} with the controller of Theorem 5.4",
                           f"(gamma = {result.gamma:.6g}, closed-loop check {result.closed_loop_gamma:.6g}), "
                           "written by meshflight synthesize"])
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)
    return path


def _controller_section(rows, results, outdir: str | None = None) -> list:
    """Report section with the controller of the largest feasible p (Eq 5.18 form).

    The matrices are shown as matrices and, with ``outdir``, written there as ``controller.npz`` and
    ``controller.json`` (linked from the section) for download.
    """
    ok = [r for r in rows if r["status"] == "success"]
    if not ok:
        return []
    p = max(ok, key=lambda r: r["p"])["p"]
    c = results[p].controller
    names = ["lost (θ = 0)", "received (θ = 1)"] if c.n_modes == 2 else [f"mode {i}" for i in range(c.n_modes)]
    eig = [np.linalg.eigvals(a) for a in c.Ac]
    table = [[names[i], np.atleast_2d(c.Ac[i]), np.atleast_2d(c.Bc[i]), np.atleast_2d(c.Cc[i]),
              ", ".join(f"{abs(e):.4g}" for e in sorted(eig[i], key=abs, reverse=True))] for i in range(c.n_modes)]
    text = (f"x_c(k+1) = A_c,θ(k) x_c(k) + B_c,θ(k) y(k), u(k) = C_c,θ(k) x_c(k) (Eq 5.10), designed for p = {p:g}: "
            f"n_c = {c.n_c}, γ = {results[p].gamma:.6g}, closed-loop check {results[p].closed_loop_gamma:.6g}. "
            "B_c of the lost mode acts only on the measurements that still arrive.")
    tables = [("controller matrices per mode", ["mode", "A_c", "B_c", "C_c", "eigenvalue moduli of A_c"], table)] \
        if c.n_c <= 8 else []
    downloads = []
    if outdir:
        from meshflight.report import write_matrices
        downloads = write_matrices(outdir, "controller", {"Ac": list(c.Ac), "Bc": list(c.Bc), "Cc": list(c.Cc)})
        text += f" Index k of Ac_k, Bc_k, Cc_k in the downloads is the mode: {', '.join(names)}."
    return [Section(f"Controller at p = {p:g}", text, tables=tables, key="controller", downloads=downloads,
                    data={"p": p, "Ac": [a.tolist() for a in c.Ac], "Bc": [b.tolist() for b in c.Bc],
                          "Cc": [m.tolist() for m in c.Cc]})]


def synthesize_command(diagram, args) -> int:
    from meshflight.components.channels import BernoulliChannel
    from meshflight.plots import plot_loss_curve
    bern = [c for c in diagram.channels if isinstance(c, BernoulliChannel)]
    if not bern:
        raise AnalysisError("synthesis needs a BernoulliChannel in the diagram (the lossy link)", file=diagram.source)
    ps = args.loss or [float(bern[0].params["p"])]
    rows, results = synthesize_sweep(diagram, ps, workers=getattr(args, "workers", 1),
                                     time_limit=getattr(args, "time_limit", None))
    staged = StagedDir(args.report) if args.report else None
    if staged:
        with staged as tmp:
            figs = []
            if len(rows) > 1:
                plot_loss_curve([r["p"] for r in rows], [r["normalized"] for r in rows],
                                os.path.join(tmp, "synthesis_loss_curve.png"), title=diagram.name)
                figs.append(("synthesis_loss_curve.png", "γ(p)/γ(0) of the optimal mode-dependent controller"))
            sec = Section("Mode-dependent H∞ synthesis (Theorem 5.4)",
                          "For each loss probability the plant of Eq 5.9 was extracted from the diagram, the LMI of "
                          "Eq 5.13 solved and the controller of Eq 5.17 rebuilt; its closed loop was checked "
                          "independently by the MJLS H∞ norm.",
                          figures=figs, key="synthesis",
                          tables=[("synthesis", ["p", "γ", "γ/γ(0)", "closed-loop γ", "verified", "status"],
                                   [[r["p"], r["gamma"], r["normalized"], r["closed_loop_gamma"], r["verified"],
                                     r["status"]] for r in rows])], data={"rows": rows})
            from meshflight.graph_draw import graph_section
            sections = [graph_section(diagram, tmp), sec] + _controller_section(rows, results, tmp)
            write_report(tmp, f"meshflight synthesis: {diagram.name}", sections, meta={"topology": diagram.source})
    if args.output:
        ok = [r for r in rows if r["status"] == "success"]
        if not ok:
            raise AnalysisError("no loss probability gave a controller: nothing to write", file=diagram.source)
        best = max(ok, key=lambda r: r["p"])
        controller_topology(diagram, results[best["p"]], args.output, best["p"])
    if args.json:
        clean = lambda v: v if not isinstance(v, float) or math.isfinite(v) else None
        print(json.dumps({"synthesis": [{k: clean(v) for k, v in r.items()} for r in rows]}))
    else:
        print("      p          γ     γ/γ(0)   closed-loop γ  verified  status")
        for r in rows:
            print(f"  {r['p']:5.3f}  {r['gamma']:9.5g}  {r['normalized']:9.4g}  {r['closed_loop_gamma']:13.6g}  "
                  f"{'yes' if r['verified'] else 'no ':>8}  {r['status']}")
        for r in rows:
            if r["status"] != "success" and r["message"]:
                print(f"  p = {r['p']:.3f}: {r['message']}")
        if args.output:
            print(f"controller topology: {args.output}")
        if args.report:
            print(f"report: {os.path.join(args.report, 'report.html')}")
    return 0
