"""Mesh patterns of the thesis' Chapter 6: a formation of Yamaha R-50 helicopters.

``uav_mesh_predecessor``  ū_ij = K(s) e_ij                                   (Eq 6.5)
``uav_mesh_leader``       ū_ij = λK(s) e_ij + (1 − λ)K(s)(p_11 − p_ij − Δ_ij)  (Eq 6.6)

with Δ_ij = (i − 1)δ^C + (j − 1)δ^R and e_ij the averaged spacing error of
§3.3 (ε^R alone in the first row, ε^C alone in the first column).  The
leader v_1_1 tracks the reference r = F(s)w of Fig 6.8 with Shim's
controller (Eq 6.4); w is a velocity command (the ``[reference]`` table:
``pole`` a of F_c(s) = 1/(s + a), and the piecewise-linear command
``times``/``values`` along ``direction``).

Names (1-based, row i, column j): vehicles ``v_i_j``, controllers ``k_i_j``,
spacing errors ``e_i_j`` (``e_1_1`` is the leader's tracking error r − p_11),
leader errors ``el_i_j``, the command source ``cmd``, the reference filter
``ref`` and, in ``uav_mesh_leader``, the leader broadcast ``leader_link``
(one channel, default ``BernoulliChannel``) read by every follower except
the leader's neighbours (level 1), which sense the leader directly.

The ``[channel]`` policy decides what a follower does with a lost packet:
``zero`` (y_c = θy, Ch. 4–5), ``hold`` (last received value) or ``flag``
(fall back to predecessor-only control with the full gain K); select it with
``--set channel.policy=zero``.
"""
from __future__ import annotations

from meshflight.components.errors import TopologyError

from .patterns import Builder, bound_blocks, channel_spec, get, pattern, spec

MEASUREMENT_UNIT = "ft,ft,ft,rad,ft/s,ft/s,ft/s,rad/s"
POSE_RATE_UNIT = "ft/s,ft/s,ft/s,rad/s"

#: the lead velocity command of Fig 6.3: from rest to 3 ft/s in x
DEFAULT_REFERENCE = {"pole": 0.01, "times": [0.0, 1.0, 6.0], "values": [0.0, 0.0, 3.0],
                     "direction": [0.0, 1.0, 0.0, 0.0]}


def _vec4(pat: dict, key: str, default: list, source):
    v = pat.get(key, default)
    if not isinstance(v, list) or len(v) != 4 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                         for x in v):
        raise TopologyError(f"[pattern] {key} must be 4 numbers [y, x, z, psi], got {v!r}", file=source,
                            where=("pattern", key))
    return [float(x) for x in v]


def _leader_links(b: Builder, doc: dict, source: str | None, kind: str, rows: int, cols: int):
    """The leader broadcast: ``link(i, j)`` names the channel follower (i, j) reads, or None when it senses
    the leader directly; with ``links = "shared"`` one channel ``leader_link`` serves every follower beyond
    the leader's neighbours, with ``"independent"`` every follower has its own ``ch_v_i_j``."""
    if kind != "uav_mesh_leader" or rows * cols <= 3 and "channel" not in doc:
        return None, None, None
    chtype, chparams, links = channel_spec(doc, source)
    chparams = dict(chparams)
    chparams.setdefault("policy", "zero")
    chparams["size"] = 8
    chparams.setdefault("unit", MEASUREMENT_UNIT)
    if links == "shared":
        if rows * cols <= 3:        # every follower is a neighbour of the leader
            return None, None, None
        b.block("leader_link", chtype, **chparams)
        b.wire("v_1_1.measurement", "leader_link.u")
        return (lambda i, j: None if i + j == 3 else "leader_link"), chparams["policy"], links
    for i in range(1, rows + 1):
        for j in range(1, cols + 1):
            if i == j == 1:
                continue
            b.block(f"ch_v_{i}_{j}", chtype, **chparams)
            b.wire("v_1_1.measurement", f"ch_v_{i}_{j}.u")
    return (lambda i, j: f"ch_v_{i}_{j}"), chparams["policy"], links


def _reference(doc: dict, source: str | None) -> dict:
    """The [reference] table over its defaults (pole, times, values, direction), checked."""
    ref = dict(DEFAULT_REFERENCE)
    given = doc.get("reference", {})
    if not isinstance(given, dict):
        raise TopologyError(f"[reference] must be a table (pole, times, values, direction), got {given!r}"[:300],
                            file=source, where=("reference", "reference"))
    ref.update(given)
    if isinstance(ref["pole"], bool) or not isinstance(ref["pole"], (int, float)):
        raise TopologyError(f"[reference] pole must be a number, got {ref['pole']!r}"[:200], file=source,
                            where=("reference", "pole"))
    unknown = sorted(set(ref) - set(DEFAULT_REFERENCE))
    if unknown:
        raise TopologyError(f"[reference] has unknown key {unknown[0]!r} (keys: pole, times, values, direction)",
                            file=source, where=("reference", unknown[0]))
    return ref


def _leader(b: Builder, ctype: str, cparams: dict) -> None:
    """The leader: Shim's controller on the reference error (Eq 6.4)."""
    b.block("e_1_1", "MeshSpacingError", spacing=[[0.0, 0.0, 0.0, 0.0]])
    b.wire("ref.reference", "e_1_1.ahead1")
    b.wire("v_1_1.measurement", "e_1_1.own")
    b.block("k_1_1", ctype, **cparams)
    b.wire("e_1_1.e", "k_1_1.error")
    b.wire("e_1_1.e_rate", "k_1_1.error_rate")
    b.wire("v_1_1.attitude", "k_1_1.attitude")
    b.wire("k_1_1.delta", "v_1_1.delta")


def _uav_follower(b: Builder, i: int, j: int, kind: str, dR: list, dC: list, ctype: str, cparams: dict,
                  lam: float, link, policy) -> dict:
    """Helicopter (i, j): its mesh spacing error, controller (with the leader term), entry of ``followers``."""
    v, e, k = f"v_{i}_{j}", f"e_{i}_{j}", f"k_{i}_{j}"
    ahead, spacing = [], []
    if j > 1:
        ahead.append(f"v_{i}_{j - 1}")
        spacing.append(dR)
    if i > 1:
        ahead.append(f"v_{i - 1}_{j}")
        spacing.append(dC)
    b.block(e, "MeshSpacingError", spacing=spacing)
    for n, a in enumerate(ahead, 1):
        b.wire(f"{a}.measurement", f"{e}.ahead{n}")
    b.wire(f"{v}.measurement", f"{e}.own")
    via = link(i, j) if link else None
    direct = via is None
    if kind == "uav_mesh_leader":
        fallback = policy == "flag" and not direct
        b.block(k, ctype, **dict(cparams, lam=lam, leader=True, fallback=fallback))
        el = f"el_{i}_{j}"
        offset = [(i - 1) * c + (j - 1) * r for c, r in zip(dC, dR)]
        b.block(el, "MeshSpacingError", spacing=[offset])
        b.wire("v_1_1.measurement" if direct else f"{via}.y", f"{el}.ahead1")
        b.wire(f"{v}.measurement", f"{el}.own")
        b.wire(f"{el}.e", f"{k}.leader_error")
        b.wire(f"{el}.e_rate", f"{k}.leader_error_rate")
        if fallback:
            b.wire(f"{via}.received", f"{k}.received")
    else:
        b.block(k, ctype, **cparams)
    b.wire(f"{e}.e", f"{k}.error")
    b.wire(f"{e}.e_rate", f"{k}.error_rate")
    b.wire(f"{v}.attitude", f"{k}.attitude")
    b.wire(f"{k}.delta", f"{v}.delta")
    return {"name": v, "spacing_error": f"{e}.e", "control": f"{k}.delta",
            "position": f"{v}.pose", "measurement": f"{v}.measurement",
            "disturbance": f"{v}.disturbance", "level": i + j - 2, "row": i, "col": j,
            "ahead": ahead, "leader_direct": direct,
            **({"leader_link": via} if via else {})}


def _mesh(doc: dict, source: str | None, kind: str) -> dict:
    pat = doc["pattern"]
    rows = get(pat, "rows", 3, int, source, positive=True)
    cols = get(pat, "cols", 3, int, source, positive=True)
    bound_blocks(rows * cols, "rows × cols", source)
    if rows * cols < 2:
        raise TopologyError("[pattern] a formation needs at least two vehicles (rows × cols ≥ 2)", file=source,
                            where=("pattern", "rows"))
    dR = _vec4(pat, "spacing_row", [-10.0, 0.0, 0.0, 0.0], source)     # δ^R
    dC = _vec4(pat, "spacing_col", [0.0, 10.0, 0.0, 0.0], source)      # δ^C
    vtype, vparams = spec(doc, "vehicle", "YamahaR50", source)
    ctype, cparams = spec(doc, "controller", "ShimController", source)
    for forbidden in ("x0", "y0", "z0", "psi0"):
        if forbidden in vparams:
            raise TopologyError(f"[vehicle] {forbidden} is set by the pattern (the formation's places)", file=source,
                                where=("vehicle", forbidden))
    for forbidden in ("lam", "leader", "fallback"):
        if forbidden in cparams:
            raise TopologyError(f"[controller] {forbidden} is set by the pattern (use [pattern] lambda and "
                                f"[channel] policy)", file=source, where=("controller", forbidden))
    ref = _reference(doc, source)
    lam = 1.0
    if kind == "uav_mesh_leader":
        lam = pat.get("lambda", 0.4)
        if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not 0.0 <= lam <= 1.0:
            raise TopologyError(f"[pattern] lambda must be a number in [0, 1], got {lam!r}", file=source,
                                where=("pattern", "lambda"))
        lam = float(lam)
    elif "channel" in doc:
        raise TopologyError("[channel] (the leader broadcast) needs kind = \"uav_mesh_leader\"", file=source,
                            where=("channel", "channel"))

    b = Builder(doc)
    b.block("cmd", "PiecewiseLinear", times=ref["times"], values=ref["values"], direction=ref["direction"],
            unit=POSE_RATE_UNIT)
    b.block("ref", "ReferenceFilter", pole=ref["pole"])
    b.wire("cmd.y", "ref.command")

    def place(i, j):
        # Eq 3.1 with ε = 0: p_ij = p_11 − (i − 1)δ^C − (j − 1)δ^R, i.e. [y, x, z, ψ]
        return [-(i - 1) * c - (j - 1) * r for c, r in zip(dC, dR)]

    for i in range(1, rows + 1):
        for j in range(1, cols + 1):
            y, x, z, psi = place(i, j)
            b.block(f"v_{i}_{j}", vtype, **dict(vparams, x0=x, y0=y, z0=z, psi0=psi))

    link, policy, links = _leader_links(b, doc, source, kind, rows, cols)
    chan = "leader_link" if links == "shared" and link is not None else None

    _leader(b, ctype, cparams)
    followers = [_uav_follower(b, i, j, kind, dR, dC, ctype, cparams, lam, link, policy)
                 for i in range(1, rows + 1) for j in range(1, cols + 1) if (i, j) != (1, 1)]
    formation = {"kind": "mesh", "pattern": kind,
                 "leader": {"name": "v_1_1", "position": "v_1_1.pose", "measurement": "v_1_1.measurement",
                            "control": "k_1_1.delta", "input": "cmd.y", "tracking_error": "e_1_1.e"},
                 "followers": followers,
                 "info": {"rows": rows, "cols": cols, "spacing_row": dR, "spacing_col": dC,
                          "signal_order": ["y", "x", "z", "psi"], "units": ["ft", "ft", "ft", "rad"],
                          "reference_pole": float(ref["pole"]),
                          **({"lambda": lam, "channel": chan, "policy": policy, "links": links}
                             if kind == "uav_mesh_leader" else {})}}
    # Fig 6.8: w = the leader's velocity command, z = every spacing error and every control effort
    analysis = {"inputs": ["cmd.y"],
                "outputs": [f["spacing_error"] for f in followers] + ["k_1_1.delta"] +
                           [f["control"] for f in followers]}
    return b.finish(formation, analysis)


@pattern("uav_mesh_predecessor")
def uav_mesh_predecessor(doc: dict, source: str | None) -> dict:
    """Predecessor following of R-50 helicopters in a rows × cols mesh, Eq 6.5."""
    return _mesh(doc, source, "uav_mesh_predecessor")


@pattern("uav_mesh_leader")
def uav_mesh_leader(doc: dict, source: str | None) -> dict:
    """Leader and predecessor following, Eq 6.6, with ``lambda`` (default 0.4) and a leader broadcast."""
    return _mesh(doc, source, "uav_mesh_leader")
