"""Figure of the feasible (p, R) region of thesis §4.5 (Fig 4.4).

Kept apart from :mod:`.estimation` so the analysis imports no matplotlib.
"""
from __future__ import annotations

import os


def save_feasible_region(region, path) -> str:
    """Draw ``region`` (a :class:`~meshflight.solvers.estimation.FeasibleRegion`) to a PNG.

    Parameters
    ----------
    region : FeasibleRegion
        Rates, ``p_max`` and the (b, n) they were computed for.
    path : str or os.PathLike
        Output file.

    Returns
    -------
    str
        The path written.
    """
    # Agg canvas on a bare Figure: no pyplot state, no change to the global backend.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.4), dpi=150, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    R, p = region.rates, region.p_max
    ax.fill_between(R, 0.0, p, color="tab:blue", alpha=0.25, lw=0,
                    label="feasible: $p\\,\\rho(e^{A_c bn/R})^2 < 1$")
    ax.plot(R, p, color="tab:blue", lw=2, label="$p_{max}(R) = 1/\\rho(e^{A_c bn/R})^2$")
    ax.set_xscale("log")
    ax.set_xlim(R.min(), R.max())
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel("useful bit rate R [bit/s]")
    ax.set_ylabel("packet loss probability p [–]")
    ax.set_title(f"Feasible (p, R) region for a stabilizing controller\n"
                 f"(thesis §4.5, Fig 4.4; n = {region.n} states, b = {region.bits} bits)")
    ax.text(0.04, 0.62, "infeasible:\nno stabilizing controller\n(Theorem 4.3)", transform=ax.transAxes,
            ha="left", va="center", fontsize=9, color="0.3")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    path = os.fspath(path)
    fig.savefig(path)
    return path
