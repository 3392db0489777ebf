"""The formation graph with its radio links coloured by importance (issue 15 item 3).

:func:`link_importance_figure` draws the vehicles where ``meshflight check
--draw`` puts them (:mod:`meshflight.graph_draw`'s formation slots: a string
left to right, a mesh on its grid), the sensed neighbour relations in grey,
and one arc per independent link from the vehicle that sends (the leader's
broadcast) to the follower that receives, coloured and widened by the link's
importance from :func:`meshflight.solvers.link_importance.link_ranking` and
labelled with its rank.
"""
from __future__ import annotations

import math

from meshflight.errors import MeshflightError

from . import graph_draw as _gd


def _sender(diagram, channel, vehicles, pred) -> str | None:
    """The vehicle upstream of a channel block (breadth first against the signal flow)."""
    frontier, seen = [channel], {channel}
    while frontier:
        nxt = []
        for x in frontier:
            for y in pred.get(x, ()):
                if y in vehicles:
                    return y
                if y not in seen:
                    seen.add(y)
                    nxt.append(y)
        frontier = nxt
    return None


def _links(diagram, rows, slots):
    """(row, sender, receiver) for every ranked link the drawing can place."""
    names = list(diagram.blocks)
    edges = _gd._edges(diagram)
    home = _gd._home(names, edges, set(slots))
    pred: dict[str, list[str]] = {}
    for a, b in edges:
        pred.setdefault(b, []).append(a)
    out = []
    for r in rows:
        if r["link"] not in diagram.blocks:
            raise MeshflightError(f"link_importance_figure: link {r['link']!r} is not a block of diagram "
                                  f"{diagram.name!r}", block=r["link"])
        dst = home[r["link"]][0]
        src = _sender(diagram, r["link"], set(slots), pred)
        if dst is None or src is None:
            raise MeshflightError(f"link_importance_figure: cannot place link {r['link']!r} between two vehicles",
                                  block=r["link"])
        out.append((r, src, dst))
    return out


def _score(rows):
    """What the colour shows: the range γ(p_i=1) − γ(p_i=0) when every one is finite, else ∂γ/∂p_i."""
    if all(math.isfinite(r["range"]) for r in rows):
        return [r["range"] for r in rows], "γ(p_i=1) − γ(p_i=0)"
    return [r["dgamma_dp"] if math.isfinite(r["dgamma_dp"]) else 0.0 for r in rows], \
        "∂γ/∂p_i (γ(p_i=1) = ∞ for some link)"


def link_importance_figure(diagram, rows, path: str, title: str | None = None) -> str:
    """Draw the formation with each independent link coloured by its importance.

    Parameters
    ----------
    diagram : Diagram
        The loaded topology (a string or mesh formation).
    rows : LinkRanking or list of dict
        From :func:`~meshflight.solvers.link_importance.link_ranking` of its linearization.
    path : str
        Output file, .svg or .png.
    title : str, optional
        Default: the diagram's name and what the colour shows.

    Returns
    -------
    str
        ``path``.

    Raises
    ------
    MeshflightError
        The diagram has no string/mesh formation, a link is not one of its blocks, or the path is unusable.
    """
    import matplotlib
    from matplotlib.patches import FancyArrowPatch
    from meshflight._pyplot import pyplot
    _gd.check_draw_path(path)
    diagram.build()
    f = diagram.formation
    slots = _gd._vehicle_slots(f) if f.kind in ("string", "mesh") else {}
    if len(slots) < 2:
        raise MeshflightError(f"link_importance_figure: diagram {diagram.name!r} has no string or mesh formation "
                              "to draw the links on", file=getattr(diagram, "source", None))
    if not rows:
        raise MeshflightError("link_importance_figure: no ranked links to draw")
    placed = _links(diagram, rows, slots)
    score, what = _score([r for r, _, _ in placed])
    lo, hi = min(score), max(score)
    plt = pyplot()
    cmap = matplotlib.colormaps["plasma_r"]
    pos = {v: (c * 2.0, -r * 2.0) for v, (c, r) in slots.items()}
    with matplotlib.rc_context({"svg.fonttype": "none"}):
        fig, ax = plt.subplots(figsize=(max(5.0, 1.4 * len({c for c, _ in slots.values()}) + 2), 4.6))
        for fo in f.followers:                       # sensed neighbours (mesh: 'ahead'; string: the predecessor)
            ahead = fo.get("ahead") or ([] if f.kind == "mesh" else
                                         [v for v, (c, _) in slots.items() if c == slots[fo["name"]][0] - 1])
            for a in ahead:
                if a in pos:
                    ax.annotate("", pos[fo["name"]], pos[a], arrowprops=dict(arrowstyle="->", color="#bbb", lw=1.0))
        for (r, src, dst), s in zip(placed, score):
            u = 0.5 if hi == lo else (s - lo) / (hi - lo)
            arc = FancyArrowPatch(pos[src], pos[dst], arrowstyle="-|>", mutation_scale=10, lw=1.0 + 3.0 * u,
                                  color=cmap(0.15 + 0.8 * u), connectionstyle="arc3,rad=0.28", alpha=0.9,
                                  shrinkA=12, shrinkB=12, zorder=2)
            arc.set_gid(f"link:{r['link']}")
            ax.add_patch(arc)
            x, y = pos[dst]
            ax.text(x + 0.35, y + 0.35, f"#{r['rank']}", fontsize=8, color=cmap(0.15 + 0.8 * u), weight="bold")
        leader = f.leader.get("name")
        for v, (x, y) in pos.items():
            ax.plot([x], [y], "o", ms=24, mfc="#fde3c8" if v == leader else "#e3ecf7", mec="#357", zorder=3)
            ax.text(x, y, v, ha="center", va="center", fontsize=6, zorder=4)
        sm = matplotlib.cm.ScalarMappable(cmap=cmap, norm=matplotlib.colors.Normalize(lo, hi if hi > lo else lo + 1))
        cb = fig.colorbar(sm, ax=ax, shrink=0.6, fraction=0.04)
        cb.set_label(what, fontsize=8)
        xs, ys = [x for x, _ in pos.values()], [y for _, y in pos.values()]
        sag = max(math.dist(pos[a], pos[b]) for _, a, b in placed) * 0.28 / 2     # the deepest arc
        ax.set_xlim(min(xs) - 1.2, max(xs) + 1.2)
        ax.set_ylim(min(ys) - max(1.2, sag + 0.6), max(ys) + max(1.6, sag + 0.6))
        ax.set_aspect("equal")
        ax.axis("off")
        ax.set_title(title or f"{diagram.name}: independent links ranked (#1 most important)", fontsize=9)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return path
