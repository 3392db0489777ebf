"""The propagation part of ``meshflight analyze``: JSON numbers and report sections (Chapters 2 and 3).

:func:`propagation_json` gives the numbers of ``analyze --json``
(``{"propagation": {...}}``, keys in ``docs/api.md``);
:func:`propagation_sections` draws the figures of the report:

* ``propagation_T_S.png``   — |T(jω)|, |S(jω)| of a string (Fig 2.4 / 2.7 / 2.13),
  or ρ[T_o(jω)], σ̄ and σ_min of T_o and σ̄(S_o) of a mesh (Fig 3.5 / 3.8);
* ``disturbance_to_error.png`` — σ̄(T_de(jω)) for N = 1, 2, 5, 10 with the
  uniform bound of Eq 2.25 when ‖T_lp‖∞ < 1 (Figs 2.10, 2.12), strings only;
* ``level_errors.png`` — co-simulated ‖e_L(t)‖ and ‖u_L(t)‖ per level set
  (Figs 2.6, 2.8, 3.7, 3.9);
* ``level_spectra.png`` — ‖E_L(jω)‖ of those errors (Figs 2.5, 3.6).
"""
from __future__ import annotations

import math
import os
import weakref

import numpy as np

from meshflight._pyplot import plt
from meshflight.report import Section

NS = (1, 2, 5, 10)
#: the numbers of one analysis per diagram, for its report (a diagram is never annotated with them)
_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _compute(diagram):
    """Propagation and (strings) disturbance gains, cached on the diagram for the report."""
    from meshflight.solvers.stability import disturbance_to_error, propagation, uniform_bound
    cached = _CACHE.get(diagram)
    if cached is not None:
        return cached
    prop = propagation(diagram)
    tde, bound = None, None
    if diagram.formation.kind == "string":
        tde = disturbance_to_error(diagram, prop.omega, NS, strict=False)
        if prop.T is not None:
            b, uni = uniform_bound(np.abs(prop.T[:, 0, 0]), tde["N"][1]["sigma"], prop.numbers["sigma_peak"],
                                   tde["N"][1]["peak"])
            bound = {"curve": b, "uniform": uni}
    out = (prop, tde, bound)
    _CACHE[diagram] = out
    return out


def propagation_json(diagram) -> dict:
    """The numbers of ``meshflight analyze TOPO --json`` under ``"propagation"``.

    Parameters
    ----------
    diagram : Diagram
        With a string or mesh formation.

    Returns
    -------
    dict
        ``sigma_peak``, ``sigma_omega``, ``rho_peak``, ``rho_omega``,
        ``rho_vector`` ([[re, im], ...]), ``S_at_sigma_peak``, ``t_l1``,
        ``sigma_min_gt1_below`` (rad/s), plus ``kind``, ``pattern``,
        ``note`` and, for strings, ``disturbance_to_error`` (per N: peak,
        its frequency, DC gain, stability) and ``uniform_bound`` (Eq 2.25).
        Keys that do not apply are null.

    Raises
    ------
    AnalysisError
        See :func:`meshflight.solvers.stability.propagation`.
    """
    prop, tde, bound = _compute(diagram)
    out = {k: _num(v) for k, v in prop.numbers.items()}
    out.update(kind=prop.kind, pattern=diagram.formation.pattern, note=prop.note or None)
    if tde is not None:
        out["disturbance_to_error"] = {
            str(N): {"peak": _num(r["peak"]), "peak_omega": _num(r["peak_omega"]), "dc": _num(r["dc"]),
                     "dc_omega": r["dc_omega"], "stable": r["stable"], "unstable_poles": r["unstable_poles"]}
            for N, r in tde["N"].items()}
        out["uniform_bound"] = _num(bound["uniform"]) if bound else None
    return out


def _num(v):
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


# -- figures ------------------------------------------------------------------------------------------
def _fig_T_S(prop, name, outdir) -> tuple[str, str]:
    w = prop.omega
    fig, ax = plt.subplots(figsize=(8, 4.6))
    n = prop.numbers
    if prop.kind == "string":
        ax.semilogx(w, np.abs(prop.T[:, 0, 0]), label="|T(jω)|  (error propagation, Eq 2.4/2.15)", lw=1.6)
        ax.semilogx(w, np.abs(prop.S[:, 0, 0]), label="|S(jω)|  (initial error, Eq 2.3/2.14)", lw=1.6)
        cap = (f"|T(jω)| and |S(jω)| (linear scale, as Fig 2.4). ‖T‖∞ = {n['sigma_peak']:.3f} at "
               f"{n['sigma_omega']:.3f} rad/s, |S| = {n['S_at_sigma_peak']:.3f} there.")
        ax.plot([n["sigma_omega"]], [n["sigma_peak"]], "ko", ms=4)
    else:
        ax.semilogx(w, prop.rho, label="ρ[T(jω)]  (geometric amplification)", lw=1.8)
        ax.semilogx(w, prop.sigma_max, "--", label="σ̄(T(jω))  (peak amplification)", lw=1.2)
        ax.semilogx(w, prop.sigma_min, ":", label="σ_min(T(jω))", lw=1.2)
        ax.semilogx(w, np.linalg.svd(prop.S, compute_uv=False)[:, 0], label="σ̄(S(jω))", lw=1.0, alpha=0.7)
        ax.plot([n["rho_omega"]], [n["rho_peak"]], "ko", ms=4)
        vec = ", ".join(f"{a:.2f}{b:+.2f}i" for a, b in n["rho_vector"])
        cap = (f"ρ, σ̄, σ_min of T_o(jω) and σ̄(S_o(jω)) (as Figs 3.5/3.8). Peak ρ = {n['rho_peak']:.3f} at "
               f"{n['rho_omega']:.3f} rad/s, eigenvector [{vec}]; peak σ̄ = {n['sigma_peak']:.3f} at "
               f"{n['sigma_omega']:.3f} rad/s"
               + (f"; σ_min > 1 below {n['sigma_min_gt1_below']:.3f} rad/s." if n["sigma_min_gt1_below"] else "."))
    ax.axhline(1.0, color="gray", lw=0.8, ls=":")
    ax.set_xlabel("frequency ω (rad/s)")
    ax.set_ylabel("gain")
    ax.set_ylim(bottom=0)
    ax.set_title(f"{name}: error propagation")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "propagation_T_S.png"), dpi=110)
    plt.close(fig)
    return "propagation_T_S.png", cap


def _fig_tde(prop, tde, bound, name, outdir) -> tuple[str, str]:
    w = tde["omega"]
    fig, ax = plt.subplots(figsize=(8, 4.6))
    for N, r in tde["N"].items():
        lab = f"N = {N}" + ("" if r["stable"] else "  (closed loop UNSTABLE)")
        ax.semilogx(w, r["sigma"], lw=1.5, ls="-" if r["stable"] else "--", label=lab)
    if bound and bound["uniform"] is not None:
        ax.semilogx(w, bound["curve"], "k:", lw=1.2, label="Eq 2.25 bound (all N)")
        ax.axhline(bound["uniform"], color="k", lw=0.8, ls="-.", label=f"uniform bound {bound['uniform']:.3g}")
    ax.set_xlabel("frequency ω (rad/s)")
    ax.set_ylabel("σ̄(T_de(jω))")
    ax.set_yscale("log")
    ax.set_title(f"{name}: disturbance-to-error gain")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "disturbance_to_error.png"), dpi=110)
    plt.close(fig)
    return ("disturbance_to_error.png", "σ̄(T_de(jω)) from every follower's input disturbance to every spacing error "
            "for N = 1, 2, 5, 10 followers (as Figs 2.10/2.12); dashed curves are frequency responses of loops "
            "that are not stable (shown as the transfer-function formula of Eq 2.27 would give them).")


def level_errors(diagram, result=None) -> dict:
    """Co-simulated ‖e(t)‖ and ‖u(t)‖ per level set L (all vehicles of a level, and their mean).

    Returns
    -------
    dict
        ``{"time", "levels": {L: {"vehicles", "e_norm": (n_t, n_v), "u_norm": (n_t, n_v)}}}``.
    """
    from meshflight.solvers.cosim import simulate
    f = diagram.formation
    r = simulate(diagram, diagram.t_final or 40.0, seed=0) if result is None else result
    out = {"time": r.time, "levels": {}}
    for fo in f.followers:
        L = int(fo["level"])
        e = np.atleast_2d(r[fo["spacing_error"]].T).T
        u = np.atleast_2d(r[fo["control"]].T).T
        lv = out["levels"].setdefault(L, {"vehicles": [], "e": [], "u": []})
        lv["vehicles"].append(fo["name"])
        lv["e"].append(e)
        lv["u"].append(u)
    for L, lv in out["levels"].items():
        lv["e_norm"] = np.stack([np.linalg.norm(e, axis=1) for e in lv["e"]], axis=1)
        lv["u_norm"] = np.stack([np.linalg.norm(u, axis=1) for u in lv["u"]], axis=1)
    out["levels"] = dict(sorted(out["levels"].items()))
    out["dt"] = float(r.time[1] - r.time[0])
    return out


def _fig_levels(lev, kind, name, outdir):
    t = lev["time"]
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    what = "level set" if kind == "mesh" else "car"
    for L, lv in lev["levels"].items():
        ax[0].plot(t, lv["u_norm"].mean(axis=1), lw=1.4, label=f"{what} {L}")
        ax[1].plot(t, lv["e_norm"].mean(axis=1), lw=1.4, label=f"{what} {L}")
    ax[0].set_ylabel("‖u_L(t)‖ (m/s²)")
    ax[1].set_ylabel("‖e_L(t)‖ (m)")
    ax[0].set_title("control input")
    ax[1].set_title("spacing error")
    for a in ax:
        a.set_xlabel("time (s)")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(f"{name}: co-simulation, lead input of Eq 2.8")
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "level_errors.png"), dpi=110)
    plt.close(fig)
    cap = ("Co-simulated Euclidean norms of the control input (left) and averaged spacing error (right) of each "
           + ("level set L = i + j − 2 (vehicles of one level coincide, §3.4.1; as Figs 3.7/3.9)." if kind == "mesh"
              else "follower (as Figs 2.6/2.8)."))
    # spectra ‖E_L(jω)‖ by a Riemann sum of the sampled errors (they have settled by t_final)
    w = np.logspace(-1.5, 1.2, 300)
    dt = lev["dt"]
    ph = np.exp(-1j * np.outer(w, t)) * dt
    fig2, ax2 = plt.subplots(figsize=(8, 4.6))
    for L, lv in lev["levels"].items():
        E = ph @ lv["e"][0]
        ax2.loglog(w, np.linalg.norm(E, axis=1), lw=1.4, label=f"‖E_{L}(jω)‖")
    ax2.set_xlabel("frequency ω (rad/s)")
    ax2.set_ylabel("‖E_L(jω)‖ (m·s)")
    ax2.set_title(f"{name}: frequency content of the spacing errors")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=8)
    fig2.tight_layout()
    fig2.savefig(os.path.join(outdir, "level_spectra.png"), dpi=110)
    plt.close(fig2)
    cap2 = ("‖E_L(jω)‖ of the co-simulated errors (Fourier sum over the run, as the right subplots of Figs 2.5/3.6): "
            "low-frequency content grows from level to level where |T| or σ_min(T_o) exceeds 1.")
    return [("level_errors.png", cap), ("level_spectra.png", cap2)], {
        L: float(lv["e_norm"].max()) for L, lv in lev["levels"].items()}


def propagation_sections(diagram, result: dict, outdir: str) -> list[Section]:
    """Report sections of the propagation analysis, figures drawn into ``outdir``.

    Parameters
    ----------
    diagram : Diagram
    result : dict
        :func:`propagation_json` of the same diagram.
    outdir : str
        Report directory (figures are written there).

    Returns
    -------
    list of Section
    """
    prop, tde, bound = _compute(diagram)
    name = diagram.name
    f = diagram.formation
    figs, tables, data = [], [], {}
    n = result
    if prop.T is not None:
        figs.append(_fig_T_S(prop, name, outdir))
        data["curves"] = {"omega": prop.omega, "T_abs" if prop.kind == "string" else "rho":
                          np.abs(prop.T[:, 0, 0]) if prop.kind == "string" else prop.rho}
    symbol = {"predecessor": "T (Eq 2.4)", "leader_predecessor": "T_lp (Eq 2.15)",
              "mesh_predecessor": "T_o (Eq 3.9)", "mesh_leader_predecessor": "T_lp (Eq 3.19)"}.get(f.pattern, "T")
    text = [f"Formation: {f.kind} ({f.pattern}), {len(f.followers)} followers. The propagation functions come "
            "from the linearized diagram with the lead input as w: S = G_e1 / G_x0 and T = G_eL / G_e(L-1), "
            f"checked to agree for every level (largest relative difference {prop.ratio_mismatch:.1e}). "
            f"Here T is {symbol}."]
    if prop.note:
        text.append(prop.note + ".")
    if prop.T_system is not None:
        text.append(f"T was realized from the predecessor's position to the follower's (a minimal realization with "
                    f"{prop.T_system.nstates} states) to compute ‖t‖₁ of Eq 2.9"
                    + (" (for a mesh: the induced ∞-norm, max row sum of the entries' L1 norms)."
                       if prop.kind == "mesh" else "."))
    numbers = {k: v for k, v in n.items() if k in ("sigma_peak", "sigma_omega", "rho_peak", "rho_omega",
                                                   "S_at_sigma_peak", "t_l1", "sigma_min_gt1_below")}
    if n.get("rho_vector"):
        numbers["rho_vector"] = ", ".join(f"{a:.3f}{b:+.3f}i" for a, b in n["rho_vector"])
    if tde is not None:
        figs.append(_fig_tde(prop, tde, bound, name, outdir))
        rows = [[N, r["peak"], r["peak_omega"], r["dc"], r["stable"]] for N, r in tde["N"].items()]
        tables.append(("disturbance-to-error gain σ̄(T_de) by number of followers N",
                       ["N", "peak", "at ω (rad/s)", "DC gain", "closed loop stable"], rows))
        if bound and bound["uniform"] is not None:
            numbers["uniform bound of Eq 2.25"] = bound["uniform"]
        unstable = [N for N, r in tde["N"].items() if not r["stable"]]
        if unstable:
            text.append(f"With N = {', '.join(map(str, unstable))} followers the closed loop is not stable; their "
                        "σ̄(T_de(jω)) is the transfer-function value on the jω axis, not a gain of the loop.")
    lev = level_errors(diagram)
    lf, peaks = _fig_levels(lev, f.kind, name, outdir)
    figs += lf
    tables.append(("peak ‖e(t)‖ per level (co-simulation)", ["level", "vehicles", "peak ‖e‖ (m)"],
                   [[L, ", ".join(lv["vehicles"]), peaks[L]] for L, lv in lev["levels"].items()]))
    data["level_peaks"] = peaks
    return [Section("Error propagation (Chapters 2-3)", "\n\n".join(text), numbers=numbers, figures=figs,
                    tables=tables, key="propagation", data=data)]
