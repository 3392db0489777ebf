"""CLI and report glue of the Monte Carlo ensembles: ``run --runs R``, ``analyze --monte-carlo R``, ``--scheduler``.

The numbers come from :mod:`meshflight.solvers.ensemble` (the batched
ensemble) and :mod:`meshflight.solvers.ensemble_check` (the MJLS moment
recursions against the ensemble); this module prints them, writes the JSON
and draws the report figure.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os

import numpy as np

from meshflight._pyplot import plt
from meshflight.errors import MeshflightError
from meshflight.report import Section


@contextlib.contextmanager
def executor_from(address: str | None):
    """A ``dask.distributed.Client`` connected to ``address`` (closed afterwards), or None without one.

    Raises
    ------
    MeshflightError
        When dask.distributed is missing or the scheduler cannot be reached within
        ``MESHFLIGHT_SCHEDULER_TIMEOUT`` seconds (default 10).
    """
    if not address:
        yield None
        return
    try:
        from dask.distributed import Client
    except ImportError:
        raise MeshflightError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
    try:
        wait = float(os.environ.get("MESHFLIGHT_SCHEDULER_TIMEOUT", "10"))
    except ValueError:
        raise MeshflightError("MESHFLIGHT_SCHEDULER_TIMEOUT must be a number of seconds") from None
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)     # its connection warnings would add lines to the one error line
    try:
        client = Client(address, timeout=f"{wait}s")
    except Exception as e:      # noqa: BLE001 — any failure to connect (refused, timed out, bad address, comm)
        raise MeshflightError(f"cannot connect to the Dask scheduler at {address!r}: "
                              f"{type(e).__name__}: {e}"[:300]) from None
    finally:
        quiet.setLevel(level)
    try:
        yield client
    finally:
        client.close()


def run_command(d, args) -> int:
    """``meshflight run TOPO --runs R``: an ensemble; summary per follower over the runs, optional MCAP log."""
    from meshflight.solvers.cosim import simulate
    with executor_from(getattr(args, "scheduler", None)) as ex:
        e = simulate(d, args.t_final, seed=args.seed, runs=args.runs, log=args.log, method=args.method,
                     executor=ex)
    rows = []
    for f in e.meta.get("formation", {}).get("followers", []):
        row = {"name": f["name"]}
        for key, sig in (("spacing_error", f.get("spacing_error")), ("control", f.get("control"))):
            if sig in e.names:
                x = np.abs(e.samples(sig)).reshape(e.runs, -1).max(axis=1)      # peak of each run
                row[f"peak_{key}"] = {"mean": float(x.mean()), "max": float(x.max()),
                                      "std": float(x.std(ddof=1)) if e.runs > 1 else 0.0}
        rows.append(row)
    received = {c: float((e.modes[:, i, :] % 2 == 1).mean()) for i, c in enumerate(e.channels)}
    if args.json:
        print(json.dumps({"runs": e.runs, "seed": args.seed, "t_final": float(e.time[-1]), "steps": e.steps,
                          "batched": e.meta["batched"], "path": e.meta["path"], "followers": rows,
                          "received_fraction": received}))
        return 0
    how = {"sparse": "batched, sparse step", "generic": "batched, generic step"}.get(e.meta["path"], "run by run")
    print(f"{d.name}: {e.runs} runs ({how}) of {e.steps} steps to t = {e.time[-1]:g} s; "
          f"run r has seed run_seed({args.seed}, r)")
    for r in rows:
        parts = [f"peak {k.split('_', 1)[1].replace('_', ' ')} {v['mean']:.4g} ± {v['std']:.2g} (max {v['max']:.4g})"
                 for k, v in r.items() if k != "name"]
        print(f"  {r['name']:>8}: " + ", ".join(parts))
    for c, fr in received.items():
        print(f"  {c}: {fr:.3%} of packets received")
    if args.log:
        print(f"log: {args.log} (run 0 and the ensemble mean/std)")
    return 0


def check_line(mc: dict) -> str:
    """The one text line of ``analyze --monte-carlo``."""
    verdict = "agrees" if mc["agrees"] else "DISAGREES"
    w = mc["worst"]
    return (f"Monte Carlo check: {mc['runs']} runs against the MJLS moment recursions, max |z| = "
            f"{mc['max_z_score']:.3g} over {mc['points']} points (bound {mc['bound']:.3g}; {mc['beyond_4_sigma']} "
            f"beyond 4σ; worst: {w['moment']} of {w['output']} at t = {w['t']:g} s): {verdict}")


def analyze_hook(diagram, args, outdir: str | None, executor=None):
    """``analyze --monte-carlo R``: (JSON entry, report sections)."""
    from meshflight.solvers.ensemble_check import monte_carlo_check
    res = monte_carlo_check(diagram, args.monte_carlo, seed=getattr(args, "seed", 0) or 0, executor=executor)
    keys = ("runs", "seed", "max_z_score", "agrees", "bound", "points", "beyond_4_sigma", "worst",
            "max_z_mean", "max_z_second", "batched")
    entry = {k: res[k] for k in keys}
    sections = [_section(res, outdir, diagram.name)] if outdir else []
    return entry, sections


def _section(res: dict, outdir: str, name: str) -> Section:
    fig = os.path.join(outdir, "monte_carlo.png")
    plot_check(res, fig, name)
    text = ("The mean and second moment of every analysed output, predicted step by step by the MJLS moment "
            "recursions (mode-conditioned first and second moments, exact for a general transition matrix), "
            f"against an ensemble of {res['runs']} co-simulations (seed {res['seed']}). Each point's z-score uses "
            "the ensemble's own standard error, with Johnson's (1978) correction for the ensemble's skewness; "
            "points where every run is equal must match to 1e-9. "
            f"The check agrees when the largest |z| is at most {res['bound']:.3g}: 4σ, raised to the Bonferroni "
            f"bound for a family-wise false-alarm rate of 0.1 % over the {res['points']} points compared.")
    numbers = {"runs": res["runs"], "max |z|": res["max_z_score"], "bound on max |z|": res["bound"],
               "points beyond 4σ": res["beyond_4_sigma"], "agrees": res["agrees"]}
    return Section("Monte Carlo check of the MJLS", text, numbers=numbers,
                   figures=[("monte_carlo.png", "Predicted mean ± 2 predicted σ (band) and the ensemble's mean "
                             "(line) and mean ± 2 ensemble std (dashed), weighted outputs z.")],
                   key="monte_carlo", data={k: res[k] for k in ("runs", "max_z_score", "agrees", "bound")})


def plot_check(res: dict, path: str, name: str, count: int = 4) -> str:
    """Figure of the check: up to ``count`` outputs (the worst one first)."""
    names = res["outputs"]
    worst = names.index(res["worst"]["output"])
    picks = [worst] + [j for j in range(len(names)) if j != worst][:count - 1]
    t = res["time"]
    fig, axes = plt.subplots(len(picks), 1, figsize=(9, 2.4 * len(picks)), sharex=True, squeeze=False)
    for ax, j in zip(axes[:, 0], picks):
        mu = res["predicted_mean"][:, j]
        sd = np.sqrt(np.maximum(res["predicted_second"][:, j] - mu ** 2, 0.0))
        ax.fill_between(t, mu - 2 * sd, mu + 2 * sd, color="C0", alpha=0.25, label="predicted mean ± 2σ")
        ax.plot(t, mu, color="C0", lw=1.5, label="predicted mean")
        em, es = res["ensemble_mean"][:, j], res["ensemble_std"][:, j]
        ax.plot(t, em, color="C3", lw=1, ls="-", label=f"ensemble mean ({res['runs']} runs)")
        ax.plot(t, em - 2 * es, color="C3", lw=0.8, ls="--", label="ensemble mean ± 2 std")
        ax.plot(t, em + 2 * es, color="C3", lw=0.8, ls="--")
        ax.set_ylabel(names[j])
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="best")
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(f"{name}: MJLS moments against the Monte Carlo ensemble (max |z| = {res['max_z_score']:.3g})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
