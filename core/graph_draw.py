"""The diagram drawn: blocks as boxes, connections as arrows, channels marked with their loss model.

``meshflight check TOPO --draw graph.svg`` and every report use :func:`draw_graph`.
The layout follows the formation when the diagram says what it is (its pattern
metadata, :class:`~meshflight.topologies.Formation`): a string left to right by
vehicle (a long one in rows of :data:`WRAP`), a mesh on its grid of rows and columns, each vehicle's own blocks
(spacing error, controller, ...) stacked above it and the blocks several
vehicles share (leader input, broadcast channel) in a row on top.  Otherwise the
blocks are layered by signal flow (longest path from the sources after the
feedback edges are set aside, as in Sugiyama's layered drawing).  matplotlib only.

In an SVG every block is a group ``id="block:NAME"`` holding its label texts and
every connection a group ``id="conn:SRC.PORT->DST.PORT"`` holding its arrow path.
"""
from __future__ import annotations

import os

from meshflight.errors import MeshflightError

FORMATS = (".svg", ".png")
_W, _H = 3.2, 1.25            # horizontal and vertical pitch of the layout (data units)
_BOX_W, _BOX_H = 2.5, 0.8
WRAP = 12                     # vehicles per row of a drawn string


def check_draw_path(path: str) -> str:
    """Refuse an output file that cannot be a drawing (wrong suffix, a folder, no such folder), before work."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in FORMATS:
        raise MeshflightError(f"--draw: the file must end in .svg or .png, got {ext or 'no suffix'!r}", file=path)
    if os.path.isdir(path):
        raise MeshflightError("--draw: the path is a folder; give a file name", file=path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise MeshflightError("--draw: the folder to write into does not exist", file=path)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise MeshflightError("--draw: the folder is not writable", file=path)
    return path


def channel_model(block) -> str | None:
    """The loss model of a network block in words (``"Bernoulli p=0.2, hold"``); None for other blocks."""
    p, t = getattr(block, "params", {}), block.type_name
    if t == "BernoulliChannel":
        model = f"Bernoulli p={p['p']:g}"
    elif t == "GilbertElliottChannel":
        model = (f"Gilbert-Elliott p_gb={p['p_gb']:g} p_bg={p['p_bg']:g} "
                 f"loss {p['loss_good']:g}/{p['loss_bad']:g}")
    elif t == "DelayChannel":
        return f"delay {p['steps']} step" + ("s" if p["steps"] != 1 else "")
    elif getattr(block, "n_modes", 1) > 1:
        model = f"{block.n_modes}-mode channel"
    else:
        return None
    return model + (f", {p['policy']}" if "policy" in p else "")


# -- layout -----------------------------------------------------------------------------------------------
def _edges(diagram) -> list[tuple[str, str]]:
    seen, out = set(), []
    for (db, _dp), (sb, _sp) in diagram.connections.items():
        if (sb, db) not in seen and sb != db:
            seen.add((sb, db))
            out.append((sb, db))
    return out


def _layers(names: list[str], edges: list[tuple[str, str]]) -> dict[str, int]:
    """Longest-path layers of the graph without its DFS back edges (feedback loops)."""
    succ = {n: [] for n in names}
    for a, b in edges:
        succ[a].append(b)
    state, back = {}, set()
    indeg = {n: 0 for n in names}
    for a, b in edges:
        indeg[b] += 1
    roots = [n for n in names if indeg[n] == 0] + names
    for r in roots:
        if r in state:
            continue
        stack = [(r, iter(succ[r]))]
        state[r] = 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[node] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                back.add((node, nxt))
            elif nxt not in state:
                state[nxt] = 1
                stack.append((nxt, iter(succ[nxt])))
    dag = [(a, b) for a, b in edges if (a, b) not in back]
    indeg = {n: 0 for n in names}
    for _, b in dag:
        indeg[b] += 1
    layer = {n: 0 for n in names}
    todo = [n for n in names if indeg[n] == 0]
    dsucc = {n: [] for n in names}
    for a, b in dag:
        dsucc[a].append(b)
    while todo:
        n = todo.pop()
        for m in dsucc[n]:
            layer[m] = max(layer[m], layer[n] + 1)
            indeg[m] -= 1
            if indeg[m] == 0:
                todo.append(m)
    return layer


def _layered(names: list[str], edges: list[tuple[str, str]]) -> dict[str, tuple[float, float]]:
    layer = _layers(names, edges)
    pred = {n: [] for n in names}
    for a, b in edges:
        pred[b].append(a)
    cols: dict[int, list[str]] = {}
    for n in names:
        cols.setdefault(layer[n], []).append(n)
    rank = {n: float(i) for L in cols.values() for i, n in enumerate(L)}
    for _ in range(2):        # barycentre sweeps: a block sits near the blocks that feed it
        for L in sorted(cols):
            bary = {n: (sum(rank[m] for m in pred[n]) / len(pred[n]) if pred[n] else rank[n]) for n in cols[L]}
            cols[L].sort(key=lambda n: bary[n])
            rank.update({n: float(i) for i, n in enumerate(cols[L])})
    return {n: (layer[n] * _W, -rank[n] * _H) for n in names}


def _vehicle_slots(f) -> dict[str, tuple[float, float]]:
    """Grid slot (column, row) of each vehicle of a string or mesh formation."""
    slots = {}
    if f.leader.get("name"):
        slots[f.leader["name"]] = (0.0, 0.0) if f.kind == "string" else (1.0, 1.0)
    for k, fo in enumerate(f.followers):
        if f.kind == "mesh":
            r, c = fo.get("index") or (fo.get("row"), fo.get("col"))
            if r is None or c is None:
                return {}
            slots[fo["name"]] = (float(c), float(r))
        else:
            slots[fo["name"]] = (float(fo.get("level", k + 1)), 0.0)
    return slots


def _home(names, edges, vehicles) -> dict[str, tuple[str | None, int]]:
    """Each block's vehicle: the one it feeds first downstream (else is fed by), with the distance; None if shared."""
    succ, pred = {n: [] for n in names}, {n: [] for n in names}
    for a, b in edges:
        succ[a].append(b)
        pred[b].append(a)
    home = {}
    for n in names:
        if n in vehicles:
            home[n] = (n, 0)
            continue
        for nbr in (succ, pred):
            frontier, seen, dist, hit = [n], {n}, 0, []
            while frontier and not hit:
                dist += 1
                nxt = []
                for x in frontier:
                    for y in nbr[x]:
                        if y not in seen:
                            seen.add(y)
                            nxt.append(y)
                hit = [y for y in nxt if y in vehicles]
                frontier = nxt
            if hit:
                break
        home[n] = (hit[0], dist) if len(hit) == 1 else (None, dist)
    return home


def _formation_layout(diagram, names, edges):
    f = diagram.formation
    slots = _vehicle_slots(f) if f.kind in ("string", "mesh") else {}
    if len(slots) < 2 or any(v not in diagram.blocks for v in slots):
        return None
    home = _home(names, edges, set(slots))
    groups: dict[str, list[str]] = {v: [] for v in slots}
    shared = []
    for n in names:
        v, _ = home[n]
        if n in slots:
            continue
        (groups[v] if v else shared).append(n)
    most = max(len(g) for g in groups.values())
    # a string stacks each vehicle's blocks above it; a mesh folds them into columns of 3 so the grid stays square
    per_col = most if f.kind == "string" else min(3, most)
    gcols = -(-most // per_col) if most else 1
    cell_w, cell_h = gcols * _W + (0.4 * _W if f.kind == "mesh" else 0.0), (per_col + 1.6) * _H
    if f.kind == "string" and len(slots) > WRAP:    # a long string wraps into rows of WRAP vehicles
        slots = {v: (c % WRAP, 1.0 + c // WRAP) for v, (c, _) in slots.items()}
    pos = {}
    for v, (c, r) in slots.items():
        x, y = c * cell_w, -(r - 1.0) * cell_h
        pos[v] = (x, y)
        members = sorted(groups[v], key=lambda n: -home[n][1])
        for k, n in enumerate(members):
            col, row = divmod(k, per_col)
            pos[n] = (x + col * _W, y + (min(per_col, len(members) - col * per_col) - row) * _H)
    top = max(y for _, y in pos.values()) + 1.5 * _H
    xs = [x for x, _ in pos.values()]
    lo, hi = min(xs), max(xs)
    for k, n in enumerate(shared):
        pos[n] = ((lo + (hi - lo) * (k + 0.5) / len(shared)) if len(shared) > 1 else (lo + hi) / 2, top)
    return pos


def layout(diagram) -> dict[str, tuple[float, float]]:
    """Box centres by block name: the formation's string or mesh if it has one, else layered by signal flow."""
    names = list(diagram.blocks)
    edges = _edges(diagram)
    return _formation_layout(diagram, names, edges) or _layered(names, edges)


# -- drawing ----------------------------------------------------------------------------------------------
def _box_edge(p, q):
    """The point where the segment from box centre p towards q leaves the box."""
    dx, dy = q[0] - p[0], q[1] - p[1]
    if dx == 0 and dy == 0:
        return p
    s = min(_BOX_W / 2 / abs(dx) if dx else float("inf"), _BOX_H / 2 / abs(dy) if dy else float("inf"))
    return (p[0] + dx * s, p[1] + dy * s)


def draw_graph(diagram, path: str, title: str | None = None) -> str:
    """Draw the diagram's blocks and connections to ``path`` (.svg or .png).

    Parameters
    ----------
    diagram : Diagram
    path : str
        Output file; its suffix chooses the format.
    title : str, optional
        Default: the diagram's name, its formation and block/connection counts.

    Returns
    -------
    str
        ``path``.
    """
    import matplotlib
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch
    from meshflight._pyplot import pyplot
    check_draw_path(path)
    plt = pyplot()
    diagram.build()
    pos = layout(diagram)
    xs, ys = [x for x, _ in pos.values()], [y for _, y in pos.values()]
    width, height = max(xs) - min(xs) + _W, max(ys) - min(ys) + 2 * _H
    scale = min(1.0, 60.0 / max(width, height))          # a huge diagram stays a drawable figure
    with matplotlib.rc_context({"svg.fonttype": "none"}):   # labels stay text in the SVG
        fig, ax = plt.subplots(figsize=(max(6.0, width * 0.75 * scale), max(3.0, height * 0.75 * scale)))
        font = 7 if scale == 1.0 else max(3, int(7 * scale))
        for n, b in diagram.blocks.items():
            x, y = pos[n]
            model = channel_model(b)
            box = FancyBboxPatch((x - _BOX_W / 2, y - _BOX_H / 2), _BOX_W, _BOX_H, boxstyle="round,pad=0.02",
                                 fc="#fde3c8" if model else "#e3ecf7", ec="#c05a00" if model else "#357", lw=1.0)
            box.set_gid(f"block:{n}")
            ax.add_patch(box)
            lines = [n, b.type_name] + ([model] if model else [])
            for k, line in enumerate(lines):
                t = ax.text(x, y + (len(lines) - 1) * 0.11 - k * 0.22, line, ha="center", va="center",
                            fontsize=font if k == 0 else font - 1, weight="bold" if k == 0 else "normal",
                            color="#000" if k != 2 else "#a04000")
                t.set_gid(f"block:{n}:label{k}")
        for (db, dp), (sb, sp) in diagram.connections.items():
            a, c = pos[sb], pos[db]
            back = c[0] < a[0] - 1e-9 or (abs(c[0] - a[0]) < 1e-9 and c[1] > a[1])
            arrow = FancyArrowPatch(_box_edge(a, c), _box_edge(c, a), arrowstyle="->", mutation_scale=8,
                                    lw=0.7, color="#a04000" if channel_model(diagram.blocks[sb]) else "#555",
                                    connectionstyle=f"arc3,rad={0.25 if back else 0.06}", alpha=0.8)
            arrow.set_gid(f"conn:{sb}.{sp}->{db}.{dp}")
            ax.add_patch(arrow)
        ax.set_xlim(min(xs) - _W / 2, max(xs) + _W / 2)
        ax.set_ylim(min(ys) - _H, max(ys) + _H)
        ax.set_aspect("equal")
        ax.axis("off")
        f = diagram.formation
        ax.set_title(title or (f"{diagram.name}: {len(diagram.blocks)} blocks, {len(diagram.connections)} "
                               "connections" + (f", {f.kind} formation ({f.pattern})" if f.kind != "none" else "")),
                     fontsize=9)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return path


def graph_section(diagram, outdir: str, filename: str = "graph.png", title: str = "The diagram"):
    """A report section with the drawn diagram (``filename`` written into ``outdir``)."""
    from meshflight.report import Section
    draw_graph(diagram, os.path.join(outdir, filename))
    chans = [f"{c.name} ({channel_model(c)})" for c in diagram.blocks.values() if channel_model(c)]
    f = diagram.formation
    text = (f"{diagram.name}: {len(diagram.blocks)} blocks and {len(diagram.connections)} connections"
            + (f", a {f.kind} formation ({f.pattern}) with {len(f.followers)} followers" if f.kind != "none" else "")
            + (f"; network channels: {', '.join(chans)}." if chans else "; no network channel."))
    cap = ("Blocks (name, type) and connections (arrows point along the signal); network channels in orange with "
           "their loss model and lost-packet policy. "
           + ("Vehicles in formation order, each with the blocks it owns above it; shared blocks on top."
              if f.kind in ("string", "mesh") else "Layered by signal flow."))
    return Section(title, text, figures=[(filename, cap)], key="diagram")
