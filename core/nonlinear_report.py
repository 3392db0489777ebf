"""The ``analyze --nonlinear-check`` report section: where the hover analysis of the R-50 formation holds.

:func:`nonlinear_sections` runs :func:`meshflight.nonlinear_check.check_manoeuvre`
for the three manoeuvres, the turn trim and its rotating-frame MJLS, and
returns the JSON part and the report sections (figures: the nominal runs,
nonlinear against linear, and the relative deviation against amplitude);
:func:`print_summary` prints the lines of ``meshflight analyze``.
"""
from __future__ import annotations

import os

import numpy as np

from meshflight import nonlinear_check as nc
from meshflight.errors import AnalysisError
from meshflight.report import Section
from meshflight.solvers.linearize import linearize
from meshflight.solvers.mjls import sms
from meshflight.solvers.progress import resolve
from meshflight.solvers.trim import trim
from meshflight.topologies import load, parse_overrides

FIG_ERRORS = ("e_1_2", "e_2_3", "e_3_3")


def _plt():
    from meshflight._pyplot import pyplot
    return pyplot()


def plot_runs(checks: dict, filename: str) -> str:
    """x and y spacing errors of three followers at the nominal amplitude, nonlinear (solid) against linear."""
    plt = _plt()
    fig, ax = plt.subplots(len(checks), 2, figsize=(11, 3.2 * len(checks)), squeeze=False, sharex=True)
    for row, (man, c) in enumerate(checks.items()):
        runs = c["runs"]
        for comp, label in ((1, "x"), (0, "y")):
            a = ax[row, 0 if comp == 1 else 1]
            for k, e in enumerate(FIG_ERRORS):
                ref, lab = f"{e}.e", e[2:].replace("_", ",")
                if "nonlinear" in runs:
                    a.plot(runs["nonlinear"].time, runs["nonlinear"][ref][:, comp], color=f"C{k}",
                           label=f"({lab}) rigid body")
                a.plot(runs["linear"].time, runs["linear"][ref][:, comp], color=f"C{k}", ls="--", lw=1,
                       label=f"({lab}) hover model")
            a.set_ylabel(f"{man}: {label} spacing error (ft)")
            if "nonlinear" not in runs:
                a.set_title("rigid body diverged at the nominal amplitude (hover model only)", fontsize=8)
            a.grid(True, alpha=0.3)
        ax[row, 0].legend(fontsize=7, ncol=2)
    for a in ax[-1]:
        a.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(filename, dpi=100)
    plt.close(fig)
    return filename


def plot_deviation(checks: dict, filename: str) -> str:
    """Relative deviation of each prediction's peak spacing error from the rigid body's, against amplitude."""
    plt = _plt()
    fig, ax = plt.subplots(1, len(checks), figsize=(4.2 * len(checks), 3.6), squeeze=False)
    for k, (man, c) in enumerate(checks.items()):
        a = ax[0, k]
        for key in c["parting"]:
            pts = [(r["amplitude"], r[f"{key} deviation"]) for r in c["rows"] if r["status"] == "ok"]
            if pts:
                a.loglog(*zip(*[(x, max(y, 1e-6)) for x, y in pts]), "o-", label=key)
        div = [r["amplitude"] for r in c["rows"] if r["status"] != "ok"]
        for x in div:
            a.axvline(x, color="k", ls=":", lw=1)
        a.axhline(nc.PARTING, color="r", lw=1, ls="--")
        a.set_ylim(top=1.5)
        a.set_title(f"{man}" + (" (dotted: diverged)" if div else ""), fontsize=9)
        a.legend(fontsize=7)
        a.set_xlabel("amplitude (× nominal)")
        a.grid(True, which="both", alpha=0.3)
    ax[0, 0].set_ylabel("|peak − rigid-body peak| / rigid-body peak")
    fig.tight_layout()
    fig.savefig(filename, dpi=100)
    plt.close(fig)
    return filename


def turn_mjls(topology, overrides: dict, yaw_rate: float = nc.TURN_RATE) -> dict:
    """Second-moment radius of the formation's MJLS at hover and at the coordinated-turn trim (rotating frame).

    The leader's reference is the exogenous input (its filter pole would otherwise set the radius).
    """
    out = {}
    for label, o, kw in (("hover", {}, {}),
                         ("turn", {"vehicle.frame_center": [0.0, nc.TURN_RADIUS]}, {"yaw_rate": yaw_rate})):
        ov = dict(nc.with_loss(topology, overrides), **o, **{"vehicle.type": "YamahaR50Nonlinear"})
        d = load(topology, overrides=ov)
        t = trim(d, "turn" if kw else "hover", **kw)
        # w replaces the leader's reference: the radius is the formation's, not the pole 0.01 of F_c(s)
        m = linearize(d, inputs=["ref.reference"], op=t)
        stable, radius = sms(m)
        out[label] = {"trim_residual": t.residual, "sms": bool(stable), "radius": float(radius),
                      "states": m.n_states, "leader_speed": float(np.linalg.norm(t["v_1_1"][0][[0, 1, 8]]))}
    return out


def nonlinear_sections(topology, overrides=None, outdir: str | None = None, amplitudes=None,
                       progress: bool = True) -> tuple[dict, list[Section]]:
    """Run the check and build the report section.

    Parameters
    ----------
    topology : str
        A ``uav_mesh_*`` topology (file or bundled name).
    overrides : list of str or dict, optional
        ``--set`` overrides (``vehicle.type`` is set by the check).
    outdir : str, optional
        Where figures and the MCAP logs go (no figures without it).
    amplitudes : sequence of float, optional
        Manoeuvre amplitudes relative to the nominal one (default :data:`~meshflight.nonlinear_check.AMPLITUDES`).
    progress : bool
        Report the stages to the active progress callback (the CLI's renderer), if any.

    Returns
    -------
    (dict, list of Section)
    """
    ov = parse_overrides(overrides) if isinstance(overrides, (list, tuple)) else dict(overrides or {})
    ov = {k: v for k, v in ov.items() if k != "vehicle.type"}
    amps = tuple(amplitudes or nc.AMPLITUDES)
    d = load(topology, overrides=ov)
    if d.formation.pattern not in ("uav_mesh_leader", "uav_mesh_predecessor"):
        raise AnalysisError("--nonlinear-check needs a formation of R-50 helicopters (pattern uav_mesh_leader or "
                            f"uav_mesh_predecessor), not {d.formation.pattern or 'an explicit diagram'!r}",
                            file=d.source)
    report = resolve(None) if progress else None      # the command's progress renderer (silent under --quiet)
    checks, total = {}, len(nc.MANOEUVRES) + 1
    for k, man in enumerate(nc.MANOEUVRES):
        if report:
            report("nonlinear check", k, total, f"{man}, {len(amps)} amplitudes")
        checks[man] = nc.check_manoeuvre(topology, man, ov, amps, logdir=outdir)
    if report:
        report("nonlinear check", total - 1, total, "turn trim and its MJLS")
    tm = turn_mjls(topology, ov)
    if report:
        report("nonlinear check", total, total, "done")
    doc = {"loss_probability": checks["hover"]["loss_probability"], "amplitudes": list(amps),
           "manoeuvres": {m: {k: v for k, v in c.items() if k != "runs"} for m, c in checks.items()},
           "turn_mjls": tm}
    doc["headline"] = headline(doc)
    sec = Section("Where the hover analysis holds (rigid-body R-50)", text=_text(doc),
                  key="nonlinear_check", data=doc)
    sec.tables = [(f"{man}: worst follower's peak |e| (ft) and deviation from the rigid body", *_table(c))
                  for man, c in checks.items()]
    sec.tables += [(f"{man}: peak |e| (ft) per level i + j − 2 at the nominal amplitude (mesh stability: "
                    "no growth with the level)", ["level", "rigid body", "hover model"],
                    [[lv, f"{v['nonlinear']:.4g}", f"{v['linear']:.4g}"] for lv, v in c["levels"].items()])
                   for man, c in checks.items() if c.get("levels")]
    sec.numbers = {f"{man} parting amplitude ({k})": (v if v is not None else "none on the grid")
                   for man, c in checks.items() for k, v in c["parting"].items()}
    sec.numbers.update({f"{k} second-moment radius": v["radius"] for k, v in tm.items()})
    sec.units = {k: ("× nominal", "smallest amplitude at which the prediction's peak |e| is 10 % off the rigid "
                               "body's (log-interpolated on the grid)") for k in sec.numbers if "parting" in k}
    sec.units.update({f"{k} second-moment radius": ("1", f"spectral radius of the second-moment operator of the "
                                                     f"formation's MJLS at the {k} trim, p = {doc['loss_probability']:g}")
                      for k in tm})
    if outdir:
        sec.figures = [(os.path.basename(plot_runs(checks, os.path.join(outdir, "nonlinear_runs.png"))),
                        "nominal manoeuvres (p = 0.2): rigid body (solid) against the hover model (dashed)"),
                       (os.path.basename(plot_deviation(checks, os.path.join(outdir, "nonlinear_deviation.png"))),
                        "relative deviation of the predicted peak spacing error; red: 10 %")]
        sec.downloads = [(f"{m}.mcap", f"MCAP log of the nominal rigid-body {m} run") for m in checks
                         if checks[m]["runs"].get("log")]
    return doc, [sec]


def _table(c) -> tuple[list, list]:
    keys = list(c["parting"])
    header = ["amplitude", "rigid body"] + [f"{k} (deviation)" for k in keys]
    rows = []
    for r in c["rows"]:
        if r["status"] != "ok":
            rows.append([r["amplitude"], "diverged"] + ["—"] * len(keys))
            continue
        rows.append([r["amplitude"], f"{r['nonlinear']:.4g}"] +
                     [f"{r[k]:.4g} ({100 * r[k + ' deviation']:.1f} %)" for k in keys])
    return header, rows


def headline(doc: dict) -> str:
    """The finding in one sentence per manoeuvre."""
    parts = []
    for man, c in doc["manoeuvres"].items():
        p = c["parting"]
        main = "rotating-frame linearization" if man == "turn" else "hover model"
        a = p.get(main)
        where = f"parts by 10 % at {a:.3g}× the nominal amplitude" if a is not None else \
            "holds within 10 % over the whole grid"
        div = [r["amplitude"] for r in c["rows"] if r["status"] != "ok"]
        if div:
            where += f" (the rigid body diverges from {min(div):g}×)"
        parts.append(f"{man}: the {main} {where}")
    turn = doc["manoeuvres"].get("turn")
    if turn and turn["parting"].get("hover model") is not None:
        parts.append("the hover model predicts no spacing error in a turn at all (it has no turning frame)")
    return "; ".join(parts) + "."


def _text(doc: dict) -> str:
    tm = doc["turn_mjls"]
    return (f"{doc['headline']}\n\n"
            "Each manoeuvre is co-simulated with YamahaR50Nonlinear (rigid-body kinematics, Coriolis terms, full "
            "gravity rotation, the identified terms of Eq 6.1) and compared at the same amplitude with the linear "
            "co-simulation of the hover model YamahaR50, with the RMS envelope of the MJLS (second moments, "
            f"p = {doc['loss_probability']:g}) and, for the turn, with the rotating-frame linearization run on the "
            "same loss sequence. Peaks: worst follower, y and x spacing errors. The MJLS RMS is an expectation "
            "over loss sequences, so part of its deviation is the realisation's, not the model's.\n\n"
            f"Rotating-frame MJLS of the coordinated turn (Ω = {nc.TURN_RATE:.4g} rad/s about a centre "
            f"{nc.TURN_RADIUS:g} ft away, trim residual {tm['turn']['trim_residual']:.2g}): second-moment "
            f"radius {tm['turn']['radius']:.6f} against {tm['hover']['radius']:.6f} at hover — the MJLS machinery "
            "applies to the turning formation because the trim is an equilibrium of the turning frame.")


def print_summary(doc: dict) -> None:
    """The lines ``meshflight analyze --nonlinear-check`` prints."""
    print("nonlinear check (rigid-body R-50, worst follower's peak |e| in ft):")
    print(f"  {doc['headline']}")
    for man, c in doc["manoeuvres"].items():
        parts = ", ".join(f"{k} {v:.3g}×" if v is not None else f"{k} none" for k, v in c["parting"].items())
        print(f"  {man:9s} parting at: {parts}")
        for r in c["rows"]:
            if r["status"] != "ok":
                print(f"    a = {r['amplitude']:<6g} diverged")
                continue
            devs = "  ".join(f"{k} {100 * r[k + ' deviation']:.1f} %" for k in c["parting"])
            print(f"    a = {r['amplitude']:<6g} rigid body {r['nonlinear']:.4g}   {devs}")
    tm = doc["turn_mjls"]
    print(f"  second-moment radius: hover {tm['hover']['radius']:.6f}, turn trim {tm['turn']['radius']:.6f}")
