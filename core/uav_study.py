"""The flagship study: formation flight of nine Yamaha R-50 helicopters (thesis Chapter 6).

:func:`run_study` does the whole of Chapter 6 from the shipped topologies
``thesis/ch6_uav_mesh_predecessor.toml`` and ``thesis/ch6_uav_mesh_leader.toml``:

1. mesh stability of predecessor following (Fig 6.5): σ̄(T_o) and ρ[T_o],
   the λ bound of §3.5;
2. time responses of predecessor following (Eq 6.5, Fig 6.6) and of the
   λ = 0.4 design (Eq 6.6, Fig 6.7), same axes;
3. a co-simulation of the nine UAVs with the leader broadcast lost at
   random (MCAP log);
4. the MJLS of Fig 6.8 extracted with :func:`meshflight.linearize` and the
   normalized H∞ performance against the loss probability (Fig 6.9), with
   the single-mode norms of slycot at p = 0 and p = 1 (the 'X' marks) and
   the crossover above which leader information hurts;
5. an HTML report (:func:`meshflight.report.write_report`).
"""
from __future__ import annotations

import math
import os
import sys
import time
from types import SimpleNamespace

import numpy as np

from meshflight.report import Section, write_report
from meshflight.solvers import uav_analysis as ua
from meshflight.solvers.cosim import simulate
from meshflight.solvers.linearize import linearize
from meshflight.topologies import load, path

#: the vehicles of Figs 6.6 and 6.7
FIG_VEHICLES = ("1_2", "1_3", "2_3", "3_3")
PREDECESSOR = "thesis/ch6_uav_mesh_predecessor.toml"
LEADER = "thesis/ch6_uav_mesh_leader.toml"


def _plt():
    from meshflight._pyplot import pyplot
    return pyplot()


def plot_time_responses(results: dict, filename: str, vehicles=FIG_VEHICLES) -> str:
    """Figs 6.6/6.7: δ_lon (left) and x spacing errors (right) of the named vehicles, one row per run.

    ``results`` maps a row label to a :class:`~meshflight.solvers.cosim.SimulationResult`;
    all rows share the axes' scales (as the thesis' two figures do).
    """
    plt = _plt()
    fig, ax = plt.subplots(len(results), 2, figsize=(11, 3.4 * len(results)), sharex=True, sharey="col",
                           squeeze=False)
    for row, (label, r) in enumerate(results.items()):
        for v in vehicles:
            ax[row, 0].plot(r.time, r[f"k_{v}.delta"][:, 1], label=f"({v.replace('_', ',')})")
            ax[row, 1].plot(r.time, r[f"e_{v}.e"][:, 1], label=f"({v.replace('_', ',')})")
        ax[row, 0].set_ylabel(f"{label}\nδ_lon (normalized stick, no unit)")
        ax[row, 1].set_ylabel("x spacing error (ft)")
        for a in ax[row]:
            a.grid(True, alpha=0.3)
            a.legend(fontsize=8, loc="upper right")
    for a in ax[-1]:
        a.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(filename, dpi=110)
    plt.close(fig)
    return filename


def plot_propagation(diagram, filename: str) -> str:
    """Fig 6.5: ρ[T_o(jω)] and σ̄(T_o(jω)), continuous design model and the sampled loop."""
    plt = _plt()
    ws = np.logspace(-2, math.log10(30.0), 800)
    fig, ax = plt.subplots(figsize=(7, 4))
    for sampled, style in ((False, "-"), (True, "--")):
        T = ua.sensed_complementary_sensitivity(diagram, sampled=sampled)
        w = ws[ws < 0.999 * T.nyquist]
        Tw = T(w)
        tag = "sampled 100 ms" if sampled else "continuous (Fig 6.5)"
        ax.semilogx(w, np.linalg.svd(Tw, compute_uv=False)[:, 0], "C0" + style, label=f"σ̄(T_o), {tag}")
        ax.semilogx(w, np.max(np.abs(np.linalg.eigvals(Tw)), axis=1), "C1" + style, label=f"ρ[T_o], {tag}")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_xlabel("ω (rad/s)")
    ax.set_ylabel("gain")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(filename, dpi=110)
    plt.close(fig)
    return filename


def plot_loss_curve(rows: list[dict], filename: str, refs: dict | None = None) -> str:
    """Fig 6.9: normalized H∞ performance against the loss probability, dashed at γ(1)/γ(0)."""
    plt = _plt()
    p = np.array([r["p"] for r in rows])
    g = np.array([r["normalized"] for r in rows])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(p, g, "o-", ms=3, label="Riccati (Appendix C)")
    last = next((r for r in rows if r["p"] == 1.0), None)
    if last is not None and math.isfinite(last["normalized"]):
        ax.axhline(last["normalized"], ls="--", color="k", lw=0.8, label="p = 1 (no leader information)")
    if refs:
        g0 = rows[0]["gamma"]
        ax.plot([0.0, 1.0], [refs["p0"] / g0, refs["p1"] / g0], "x", color="C3", ms=10, mew=2,
                label="single-mode H∞ (slycot AB13DD)")
    ax.set_xlabel("packet loss probability p")
    ax.set_ylabel("γ(p) / γ(0)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(filename, dpi=110)
    plt.close(fig)
    return filename


def plot_lossy_run(r, filename: str, vehicles=FIG_VEHICLES) -> str:
    """x spacing errors of a co-simulation with random leader-packet losses, and the loss sequence."""
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    for v in vehicles:
        ax[0].plot(r.time, r[f"e_{v}.e"][:, 1], label=f"({v.replace('_', ',')})")
    ax[0].set_ylabel("x spacing error (ft)")
    ax[0].grid(True, alpha=0.3)
    ax[0].legend(fontsize=8)
    for name, th in r.modes.items():
        ax[1].step(r.time, th, where="post", label=f"{name} mode")
    ax[1].set_ylim(-0.2, 1.2)
    ax[1].set_yticks([0, 1], ["lost", "received"])
    ax[1].set_xlabel("time (s)")
    # the legend sits above the strip, outside the axes, so it never covers the mode trace
    ax[1].legend(fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 1.0), frameon=False, borderaxespad=0.1)
    fig.tight_layout()
    fig.savefig(filename, dpi=110)
    plt.close(fig)
    return filename


def _peaks(r, vehicles=FIG_VEHICLES) -> dict:
    return {v: (float(np.abs(r[f"e_{v}.e"][:, 1]).max()), float(np.abs(r[f"k_{v}.delta"][:, 1]).max()))
            for v in vehicles}


def _round4(x) -> float:
    return round(float(x), 4)


def _reporter(t_start: float, progress: bool):
    """(renderer, say): the command's progress renderer if any, and the study's line printer."""
    from meshflight.progress import current
    shown = current()       # the command's renderer: kept lines, and a heartbeat through the silent sweep

    def say(msg: str, stage: str | None = "uav study") -> None:
        line = f"[uav study {time.perf_counter() - t_start:6.1f} s] {msg}"
        if shown is not None:
            if stage is not None:
                shown(stage, 0, 0, msg.strip())
            shown.message(line)
        elif progress:
            sys.stderr.write(line + "\n")
            sys.stderr.flush()
    return shown, say


def _propagation_stage(policy: str, figure: str):
    """Fig 6.5: T_o of predecessor following (continuous, sampled) and T_lp of the λ design."""
    pred = load(path(PREDECESSOR))
    prop = ua.mesh_propagation(pred)
    prop_s = ua.mesh_propagation(pred, sampled=True)
    lead = load(path(LEADER), overrides={"channel.policy": policy})
    lam = float(lead.formation.info["lambda"])
    tlp = ua.mesh_propagation(lead, follower="v_1_3")
    plot_propagation(pred, figure)
    return lead, lam, prop, prop_s, tlp


def _lossy_stage(overrides: dict, seed: int, log: str, figure: str):
    """The nine UAVs with random leader-packet losses, logged: (peaks, fraction of packets lost)."""
    r_loss = simulate(load(path(LEADER), overrides=overrides), 30.0, seed=seed, log=log)
    plot_lossy_run(r_loss, figure)
    return _peaks(r_loss), float(1.0 - np.mean(r_loss.modes["leader_link"]))


def _hinf_stage(lead, policy: str, quick: bool, points, say, shown, lap):
    """The MJLS of Fig 6.8 and its H∞ curve (Fig 6.9): (m, refs, ps, tol, rows)."""
    t0 = time.perf_counter()
    say(f"extracting the MJLS of Fig 6.8 (policy {policy!r})")
    m = linearize(lead)
    lap("linearize", t0)
    refs = None
    if not quick:       # the 'X' marks; the quick run keeps the Riccati end points only
        t0 = time.perf_counter()
        say(f"single-mode H∞ norms at p = 0 and p = 1 (slycot AB13DD), {m.n_states} states")
        refs = ua.reference_norms(m)
        lap("reference_norms", t0)
    ps = np.linspace(0.0, 1.0, points if points else (11 if quick else 51))
    tol = 5e-3 if quick else 1e-3
    t0 = time.perf_counter()
    say(f"H∞ sweep over {len(ps)} loss probabilities (Riccati, warm starts)")

    if shown is not None:       # the pieces run in worker processes: the stage is what the heartbeat shows
        shown("H∞ sweep", 0, len(ps), "in worker processes")

    def tick(k, n, row):
        lo, hi = row.get("bracket", (float("nan"), float("nan")))
        if shown is not None:
            shown("H∞ sweep", k, n, f"p = {row['p']:.3f} done")
        say(f"  [{k}/{n}] p = {row['p']:.3f}: γ = {row['gamma']:.5g} ({row['status']}, certified "
            f"[{lo:.5g}, {hi:.5g}]), {row['tests']} tests, {row['seconds']:.1f} s", stage=None)
    rows = ua.loss_curve(m, ps, tol=tol, workers=min(2, os.cpu_count() or 1), progress=tick)
    lap("hinf_sweep", t0)
    return m, refs, ps, tol, rows


def _propagation_section(s) -> Section:
    """The Fig 6.5 section: T_o peaks, continuous and sampled, and T_lp."""
    P = _round4
    lam, prop_s, prop, tlp = s.lam, s.prop_s, s.prop, s.tlp
    return Section("Mesh stability of predecessor following (Fig 6.5)",
            text=("T_o is the map from a predecessor's position p = [y x z ψ] to its follower's, from the "
                  "linearized diagram (Eq 6.5 with Shim's controller, Eqs 6.3–6.4, and the R-50 of Eqs "
                  "6.1–6.2 with the corrected A₁ row 2 and 11-row B₁). The thesis' Fig 6.5 is the "
                  "continuous design model; the sampled loop (ZOH at 100 ms, z = e^{jωh}) amplifies "
                  "more.\n\n"
                  f"λ = {lam:g} < 1/‖T_o‖∞ = {prop['lambda_bound']:.3f} (§3.5), so T_lp = λT_o is below 1: "
                  f"σ̄(T_lp) peak {tlp['sigma_peak']:.3f}."),
            numbers={"σ̄(T_o) peak (thesis 2.27)": P(prop["sigma_peak"]),
                     "ω at σ̄ peak, rad/s (thesis 2.44)": P(prop["sigma_omega"]),
                     "ρ[T_o] peak (thesis 1.77)": P(prop["rho_peak"]),
                     "ω at ρ peak, rad/s (thesis 1.15)": P(prop["rho_omega"]),
                     "eigenvector (thesis [−0.08+0.32i; 0.94; 0.01−0.01i; 0])":
                         "[" + "; ".join(f"{c[0]:+.2f}{c[1]:+.2f}i" for c in prop["rho_vector"]) + "]",
                     "sampled loop: σ̄ peak": P(prop_s["sigma_peak"]),
                     "sampled loop: ω at σ̄ peak, rad/s": P(prop_s["sigma_omega"]),
                     "sampled loop: ρ peak": P(prop_s["rho_peak"]),
                     "sampled loop: ω at ρ peak, rad/s": P(prop_s["rho_omega"]),
                     "1/‖T_o‖∞": P(prop["lambda_bound"]),
                     f"σ̄(T_lp) peak, λ = {lam:g}": P(tlp["sigma_peak"])},
            units={f"σ̄(T_lp) peak, λ = {lam:g}": ("—", "T_lp = λ T_o with the leader's broadcast: below 1, "
                                                       "errors shrink from level to level")},
            figures=[("fig6_5_propagation.png", "σ̄(T_o(jω)) and ρ[T_o(jω)]: continuous (solid), sampled "
                                                "100 ms (dashed)")],
            key="propagation", data={"continuous": prop, "sampled": prop_s, "T_lp": tlp})


def _time_section(s) -> Section:
    """The Figs 6.6/6.7 section: peak x errors and δ_lon per vehicle."""
    P = _round4
    peaks = s.peaks
    return Section("Time responses (Figs 6.6, 6.7)",
            text=("The leader tracks a reference from rest to 3 ft/s in x (Fig 6.3). With predecessor "
                  "following the x errors and δ_lon grow from (1,2) to (3,3); with λ = 0.4 and the leader's "
                  "broadcast they shrink level by level. Same axes in both rows."),
            tables=[("peak |x spacing error| (ft) and peak |δ_lon| (normalized stick input; the thesis "
                     "gives δ no unit)", ["vehicle", "level",
                     "predecessor: error", "predecessor: δ_lon", "λ = 0.4: error", "λ = 0.4: δ_lon"],
                     [[f"({v.replace('_', ',')})", int(v[0]) + int(v[2]) - 2,
                       P(peaks["predecessor"][v][0]), P(peaks["predecessor"][v][1]),
                       P(peaks["leader_predecessor"][v][0]), P(peaks["leader_predecessor"][v][1])]
                      for v in FIG_VEHICLES])],
            figures=[("fig6_6_7_time_responses.png", "δ_lon, normalized stick input without unit (left), "
                                                     "and x spacing errors in ft (right): "
                                                     "predecessor following (top), λ = 0.4 (bottom)")],
            key="time_responses", data={"peaks": peaks})


def _lossy_section(s) -> Section:
    """The lossy co-simulation section (policy flag, MCAP log)."""
    P = _round4
    peaks, loss, seed, lost_frac = s.peaks, s.loss, s.seed, s.lost_frac
    return Section("Co-simulation with packet losses",
            text=(f"The nine UAVs with the leader broadcast lost with probability {loss:g} (seed {seed}); a "
                  "follower that misses the packet falls back to predecessor-only control with the full "
                  "gain K (policy 'flag'). The run is logged to lossy_run.mcap.\n\n"
                  "Why 'flag' here and 'zero' below: a follower in flight knows that a packet is missing, so "
                  "the co-simulation uses what it would do. Policy 'zero' (y_c = θ y) reads the lost broadcast "
                  "(leader position and velocity) as zero, a jump by the whole leader position that a real "
                  "follower would never act on (at p = 0.2, seed 0, the peak x error of the four vehicles "
                  "of Fig 6.6 is 11.8 ft with 'zero' against 1.65 ft with 'flag'). It is the model of thesis Chapters 4–5 and Fig 6.8, so the "
                  "MJLS analysis uses it to reproduce Fig 6.9 (docs/uav.md, 'What a follower does with a "
                  "lost packet')."),
            numbers={"loss probability": loss, "fraction of packets lost": P(lost_frac),
                     "peak x error (3,3), ft": P(peaks["lossy_flag"]["3_3"][0])},
            figures=[("lossy_run.png", "x spacing errors and the leader-link mode (1 = received)")],
            key="lossy_cosimulation")


def _loss_section(s) -> Section:
    """The Figs 6.8/6.9 section: the MJLS and its certified H∞ curve."""
    P = _round4
    m, policy, tol, refs, cross, rows = s.m, s.policy, s.tol, s.refs, s.cross, s.rows
    g0, g1, ps, timings = s.g0, s.g1, s.ps, s.timings
    return Section("Packet-loss analysis (Figs 6.8, 6.9)",
            text=(f"The generalized plant of Fig 6.8 extracted with meshflight.linearize: a two-mode MJLS "
                  f"with {m.n_states} states, w = the leader's velocity command through F_c(s) = 1/(s + 0.01) "
                  f"(ZOH at 100 ms), z = every spacing error and every control effort "
                  f"({m.n_outputs} outputs). Lost-packet policy '{policy}'"
                  + (" (y_c = θ y: the thesis' model of a lost packet, which its Fig 6.9 crossover "
                     "assumes; the co-simulation above uses 'flag', what a flying follower would do)"
                     if policy == "zero" else "")
                  + f". The curve is the Riccati "
                  f"bisection of Appendix C (relative tolerance {tol:g})"
                  + ("; the X marks are slycot's single-mode H∞ norms at p = 0 and p = 1." if refs else
                     " (quick run: no slycot cross-check).")
                  + ("\n\nEach γ is certified from above by matrices satisfying the strict Theorem 5.3 "
                     "inequality (the 'certified upper' column). The lower end is certified by an explicit "
                     "disturbance; for this formation the worst-case closed loop at the norm is within "
                     "~1e-6 of marginal, so the disturbances found in the time budget prove only the "
                     "'certified lower' column and such points are flagged 'numerical_trouble' (see "
                     "docs/api.md).")
                  + (f"\n\nAbove p ≈ {cross:.3f} the formation does worse than with no leader information "
                     f"(thesis: about 0.50)." if cross is not None else
                     "\n\nNo crossover with γ(1) was found on this grid.")),
            numbers={"states": m.n_states, "γ(0), Riccati": P(g0),
                     "γ(0), slycot": P(refs["p0"]) if refs else None,
                     "γ(1), Riccati": P(g1), "γ(1), slycot": P(refs["p1"]) if refs else None,
                     "γ(1)/γ(0)": P(g1 / g0), "crossover p (thesis ≈ 0.50)": P(cross) if cross else None,
                     "sweep points": len(ps), "sweep time, s": timings["hinf_sweep"]},
            tables=[("normalized H∞ performance",
                     ["p", "γ", "γ/γ(0)", "certified lower", "certified upper", "status", "Riccati tests"],
                     [[P(r["p"]), P(r["gamma"]), P(r["normalized"]), P(r["bracket"][0]), P(r["bracket"][1]),
                       r["status"], r["tests"]] for r in rows])],
            figures=[("fig6_9_loss.png", "normalized H∞ performance vs packet loss rate (Fig 6.9)")],
            key="packet_loss", data={"rows": rows, "reference_norms": refs})


def _time_stage(lam: float, cruise: dict, figure: str) -> dict:
    """Figs 6.6, 6.7: predecessor following and the λ design co-simulated for 30 s; peaks by design."""
    r_pred = simulate(load(path(PREDECESSOR), overrides=cruise), 30.0)
    r_lead = simulate(load(path(LEADER), overrides=cruise), 30.0)
    plot_time_responses({"predecessor (Eq 6.5)": r_pred, f"λ = {lam:g} (Eq 6.6)": r_lead}, figure)
    return {"predecessor": _peaks(r_pred), "leader_predecessor": _peaks(r_lead)}


def _write_study(outdir: str, st: SimpleNamespace, lead, quick: bool, t_start: float) -> dict:
    """The report's sections (the diagram first) written into ``outdir``; the paths by format."""
    sections = [_propagation_section(st), _time_section(st), _lossy_section(st), _loss_section(st)]
    from meshflight.graph_draw import graph_section
    sections.insert(0, graph_section(lead, outdir, title="The diagram (λ = 0.4 design, Eq 6.6)"))
    st.timings["total"] = round(time.perf_counter() - t_start, 3)
    return write_report(outdir, "Formation flight of nine helicopters (thesis Chapter 6)", sections,
                        meta={"quick": quick, "policy": st.policy, "seconds": st.timings["total"]})


def _summary(st: SimpleNamespace, report: str, figures: list, log: str) -> dict:
    """The dict :func:`run_study` returns (its Returns section)."""
    return {"report": report, "figures": figures,
            "log": log, "propagation": st.prop, "propagation_sampled": st.prop_s, "T_lp": st.tlp,
            "peaks": st.peaks,
            "hinf": [{"p": r["p"], "gamma": r["gamma"], "normalized": r["normalized"], "status": r["status"],
                      "bracket": r["bracket"]} for r in st.rows],
            "reference_norms": st.refs, "crossover": st.cross, "states": st.m.n_states, "policy": st.policy,
            "timings": st.timings}


def run_study(outdir: str, quick: bool = False, progress: bool = True, *, policy: str = "zero",
              loss: float = 0.2, seed: int = 0, points: int | None = None) -> dict:
    """Run the whole Chapter 6 study and write its report into ``outdir``.

    Parameters
    ----------
    outdir : str
        Report directory (created): report.html/.md/.json, PNG figures, ``lossy_run.mcap``.
    quick : bool
        11 loss probabilities instead of 51 (a smoke run, under a minute).
    progress : bool
        Progress lines on stderr.
    policy : {"zero", "hold", "flag"}
        Lost-packet policy of the leader broadcast for the MJLS sweep (``zero``
        reproduces the crossover of Fig 6.9).
    loss : float
        Loss probability of the lossy co-simulation (which uses the ``flag``
        fallback: a follower that misses the leader packet keeps formation on
        its predecessors with the full gain K).
    seed : int
        Seed of the packet-loss draws.
    points : int, optional
        Number of loss probabilities of the sweep (default 11 quick, 51 otherwise).

    Returns
    -------
    dict
        ``report`` (path of report.html), ``figures``, ``log``, ``propagation``
        (Fig 6.5 numbers), ``peaks`` (Figs 6.6/6.7 x errors and δ_lon by
        vehicle), ``hinf`` (p, γ, normalized), ``reference_norms``,
        ``crossover``, ``states``, ``timings`` (s).
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}

    shown, say = _reporter(t_start, progress)

    def lap(key: str, t0: float) -> None:
        timings[key] = round(time.perf_counter() - t0, 3)

    os.makedirs(outdir, exist_ok=True)
    fig = lambda name: os.path.join(outdir, name)

    # 1. mesh stability (Fig 6.5)
    t0 = time.perf_counter()
    say("mesh stability of predecessor following (Fig 6.5)")
    lead, lam, prop, prop_s, tlp = _propagation_stage(policy, fig("fig6_5_propagation.png"))
    lap("mesh_stability", t0)

    # 2. time responses (Figs 6.6, 6.7): an exact integrator for the reference, so the cruise is 3 ft/s
    t0 = time.perf_counter()
    say("co-simulating predecessor following and the λ = 0.4 design (Figs 6.6, 6.7)")
    cruise = {"reference.pole": 0.0}
    peaks = _time_stage(lam, cruise, fig("fig6_6_7_time_responses.png"))
    lap("time_responses", t0)

    # 3. the nine UAVs with random leader-packet losses (flag fallback), logged
    t0 = time.perf_counter()
    say(f"co-simulating the formation with leader packets lost at p = {loss:g} (MCAP log)")
    log = fig("lossy_run.mcap")
    peaks["lossy_flag"], lost_frac = _lossy_stage(dict(cruise, **{"channel.p": loss, "channel.policy": "flag"}),
                                                  seed, log, fig("lossy_run.png"))
    lap("lossy_cosim", t0)

    # 4. the MJLS of Fig 6.8 and the sweep of Fig 6.9
    m, refs, ps, tol, rows = _hinf_stage(lead, policy, quick, points, say, shown, lap)
    cross = ua.crossover(rows)
    plot_loss_curve(rows, fig("fig6_9_loss.png"), refs)
    g0, g1 = rows[0]["gamma"], rows[-1]["gamma"]

    # 5. the report
    say("writing the report")
    st = SimpleNamespace(lam=lam, prop=prop, prop_s=prop_s, tlp=tlp, peaks=peaks, loss=loss, seed=seed,
                         lost_frac=lost_frac, m=m, policy=policy, tol=tol, refs=refs, cross=cross, g0=g0, g1=g1,
                         ps=ps, timings=timings, rows=rows)
    paths = _write_study(outdir, st, lead, quick, t_start)
    say(f"done in {timings['total']:.1f} s")     # outdir may be a staging folder: the caller names the final path
    return _summary(st, paths.get("html", os.path.join(outdir, "report.html")),
                    [fig(f) for f in ("fig6_5_propagation.png", "fig6_6_7_time_responses.png",
                                      "lossy_run.png", "fig6_9_loss.png")], log)
