"""Pattern generators: expand a ``[pattern]`` table into the explicit form.

String patterns of the thesis' Chapter 2 (N followers behind leader ``v0``):

``predecessor``         u_i = K e_i                                 (Eq 2.2)
``leader_predecessor``  u_i = K_p e_i + K_l (x_0 − x_i − iδ)         (Eq 2.13)
``bidirectional``       u_i = K_p e_i − K_f e_{i+1}, u_N = K_p e_N   (Eq 2.26)

with e_i = x_{i−1} − x_i − δ.  The leader ``v0`` is driven by the ``[leader]``
source: its acceleration (default, Eq 2.8), or with ``leader_speed_gain = k``
in ``[pattern]`` a speed reference it tracks, u_0 = k (r − v_0).  Vehicles are named ``v0`` (leader) … ``vN``,
spacing sensors ``e1`` … ``eN`` and controllers ``k1`` … ``kN``.  The shared
vehicle and controller are the tables ``[vehicle]`` and ``[controller]``
(``type`` plus parameters), so ``--set vehicle.tau=0.2`` reaches every car.

New patterns register themselves in :data:`PATTERNS` with :func:`pattern`.
"""
from __future__ import annotations

from typing import Any, Callable

from meshflight.components.errors import TopologyError

PATTERNS: dict[str, Callable[[dict, str | None], dict]] = {}


class _Tracked(dict):
    """The ``[pattern]`` table, remembering which keys the generator read (the rest are unknown keys)."""

    def __init__(self, *a):
        super().__init__(*a)
        self.read: set = set()

    def get(self, key, default=None):
        self.read.add(key)
        return super().get(key, default)

    def __getitem__(self, key):
        self.read.add(key)
        return super().__getitem__(key)

    def __contains__(self, key):
        self.read.add(key)
        return super().__contains__(key)


def pattern(name: str):
    """Decorator registering a pattern generator ``fn(doc, source) -> explicit doc``."""
    def deco(fn):
        PATTERNS[name] = fn
        return fn
    return deco


def expand(doc: dict, source: str | None) -> dict:
    """Expand a patterned topology document into the explicit form."""
    from .schema import suggest
    pat = doc.get("pattern")
    if not isinstance(pat, dict) or "kind" not in pat:
        raise TopologyError("[pattern] needs a 'kind' (one of: " + ", ".join(sorted(PATTERNS)) + ")", file=source,
                            where=("pattern", "kind"))
    kind = pat["kind"]
    if not isinstance(kind, str):
        raise TopologyError(f"[pattern] kind must be a string (one of: {', '.join(sorted(PATTERNS))}), "
                            f"got {kind!r}"[:300], file=source, where=("pattern", "kind"))
    if kind not in PATTERNS:
        raise TopologyError(f"unknown pattern kind {kind!r}{suggest(kind, PATTERNS)} "
                            f"(known: {', '.join(sorted(PATTERNS))})", file=source, where=("pattern", "kind"))
    if doc.get("blocks") or "connections" in doc:
        raise TopologyError("a file with [pattern] must not also list [[blocks]] or [[connections]]", file=source)
    doc = dict(doc)
    doc["pattern"] = tracked = _Tracked(pat)
    out = PATTERNS[kind](doc, source)
    unread = sorted(set(pat) - tracked.read - {"kind"})
    if unread:
        used = sorted(tracked.read & set(pat) | {"kind"})
        raise TopologyError(f"[pattern]: unknown key {unread[0]!r}{suggest(unread[0], tracked.read)} (kind {kind!r} "
                            f"does not read it; keys used: {', '.join(used)})", file=source,
                            where=("pattern", unread[0]))
    return out


def spec(doc: dict, table: str, default_type: str | None, source: str | None) -> tuple[str, dict]:
    """Split a ``[table]`` of a patterned file into (block type, params)."""
    t = doc.get(table)
    if t is None:
        if default_type is None:
            raise TopologyError(f"the pattern needs a [{table}] table", file=source)
        return default_type, {}
    if not isinstance(t, dict):
        raise TopologyError(f"[{table}] must be a table", file=source, where=(table, table))
    t = dict(t)
    typ = t.pop("type", default_type)
    if typ is None:
        raise TopologyError(f"[{table}] needs a 'type'", file=source, where=(table, "type"))
    return typ, t


LINK_MODES = ("shared", "independent")


def channel_spec(doc: dict, source: str | None) -> tuple[str, dict, str]:
    """Split ``[channel]`` into (block type, params, links).

    ``links = "shared"`` (the default) is one channel read by every follower
    (a broadcast lost for everyone at once); ``"independent"`` gives each
    receiving follower its own channel, named after the link (``ch_v3``),
    whose packets are lost independently of the others'.
    """
    typ, params = spec(doc, "channel", "BernoulliChannel", source)
    links = params.pop("links", "shared")
    if links not in LINK_MODES:
        raise TopologyError(f"[channel] links must be one of {', '.join(map(repr, LINK_MODES))}, got {links!r}"[:300],
                            file=source, where=("channel", "links"))
    return typ, params, links


def get(pat: dict, key: str, default: Any, kind: type | tuple, source: str | None, *, positive: bool = False):
    """``[pattern] key``, type-checked; an integer is a count and is bounded by the ``max_blocks`` limit."""
    from meshflight.components.limits import limits
    v = pat.get(key, default)
    if v is None:
        raise TopologyError(f"[pattern] needs {key!r}", file=source, where=("pattern", key))
    if isinstance(v, bool) or not isinstance(v, kind):
        raise TopologyError(f"[pattern] {key} must be {getattr(kind, '__name__', 'a number')}, got {v!r}"[:300],
                            file=source, where=("pattern", key))
    if positive and v <= 0:
        raise TopologyError(f"[pattern] {key} must be positive, got {v!r}", file=source, where=("pattern", key))
    if kind is int and v > limits().max_blocks:
        raise TopologyError(f"[pattern] {key} = {v} exceeds the limit max_blocks = {limits().max_blocks} (raise it "
                            "with --max-blocks or MESHFLIGHT_MAX_BLOCKS)", file=source, where=("pattern", key))
    return v


def bound_blocks(count: int, what: str, source: str | None, key: str = "rows") -> None:
    """Refuse a pattern that would expand to more than ``max_blocks`` vehicles."""
    from meshflight.components.limits import limits
    if count > limits().max_blocks:
        raise TopologyError(f"[pattern] {what} = {count} vehicles exceeds the limit max_blocks = "
                            f"{limits().max_blocks} (raise it with --max-blocks or MESHFLIGHT_MAX_BLOCKS)",
                            file=source, where=("pattern", key))


def number_in(pat: dict, key: str, default: float, lo: float, hi: float, source: str | None) -> float:
    """``[pattern] key`` as a number in [lo, hi] (booleans and strings are errors)."""
    v = pat.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
        raise TopologyError(f"[pattern] {key} must be a number in [{lo:g}, {hi:g}], got {v!r}"[:300], file=source,
                            where=("pattern", key))
    return float(v)


class Builder:
    """Accumulates blocks and connections of an explicit document."""

    def __init__(self, doc: dict):
        self.doc = {k: v for k, v in doc.items() if k not in ("pattern",)}
        self.blocks: list[dict] = []
        self.connections: list[dict] = []

    def block(self, name: str, typ: str, /, **params) -> str:
        self.blocks.append({"name": name, "type": typ, "params": params})
        return name

    def wire(self, src: str, dst: str) -> None:
        self.connections.append({"from": src, "to": dst})

    def finish(self, formation: dict, analysis_defaults: dict) -> dict:
        out = dict(self.doc)
        out["blocks"] = self.blocks
        out["connections"] = self.connections
        out["formation"] = formation
        analysis = dict(analysis_defaults)
        given = self.doc.get("analysis", {})
        if not isinstance(given, dict):
            raise TopologyError(f"[analysis] must be a table, got {given!r}"[:200], where=("analysis", "analysis"))
        analysis.update(given)
        out["analysis"] = analysis
        return out


def _controller(b: Builder, name: str, typ: str, params: dict, gain: float = 1.0) -> str:
    p = dict(params)
    if gain != 1.0:
        g = p.get("gain", 1.0)
        if isinstance(g, bool) or not isinstance(g, (int, float)):
            raise TopologyError(f"[controller] gain must be a number, got {g!r}"[:300], block=name,
                                where=("controller", "gain"))
        p["gain"] = g * gain
    return b.block(name, typ, **p)


def _leader_links(b: Builder, doc: dict, source: str | None, kind: str, n: int):
    """The leader's position as follower i reads it: directly, over one shared link ``ch``, or over ``ch_v{i}``."""
    if "channel" not in doc:
        return lambda i: "v0.position"
    if kind != "leader_predecessor":
        raise TopologyError("[channel] (the leader broadcast) needs kind = \"leader_predecessor\"", file=source,
                            where=("channel", "channel"))
    chtype, chparams, links = channel_spec(doc, source)
    if chparams.get("policy") == "flag":
        raise TopologyError("[channel] policy 'flag' needs a controller that reads the flag; string patterns "
                            "use 'hold' or 'zero'", file=source, where=("channel", "policy"))
    names = ["ch"] if links == "shared" else [f"ch_v{i}" for i in range(1, n + 1)]
    for name in names:
        b.block(name, chtype, **dict(chparams, unit="m"))
        b.wire("v0.position", f"{name}.u")
    if links == "shared":
        return lambda i: "ch.y"
    return lambda i: f"ch_v{i}.y"


def _leader_source(b: Builder, kv, ltype: str, lparams: dict, source: str | None) -> None:
    """The leader's input: its acceleration (Eq 2.8), or a speed reference tracked as u_0 = k_v (r − v_0)."""
    if kv is None:
        lparams.setdefault("unit", "m/s2")
        b.block("lead", ltype, **lparams)
        b.wire("lead.y", "v0.accel")
        return
    if isinstance(kv, bool) or not isinstance(kv, (int, float)) or kv <= 0:
        raise TopologyError(f"[pattern] leader_speed_gain must be a positive number, got {kv!r}", file=source,
                            where=("pattern", "leader_speed_gain"))
    lparams.setdefault("unit", "m/s")
    b.block("lead", ltype, **lparams)
    b.block("vc", "Sum", weights=[1.0, -1.0], unit="m/s")
    b.block("kv", "Gain", k=float(kv), input_unit="m/s", output_unit="m/s2")
    b.wire("lead.y", "vc.u1")
    b.wire("v0.velocity", "vc.u2")
    b.wire("vc.y", "kv.u")
    b.wire("kv.y", "v0.accel")


def _follower(b: Builder, i: int, kind: str, delta: float, ctype: str, cparams: dict, leader, leader_signal) -> dict:
    """Follower i's spacing error, controller(s) and control sum; its entry of ``formation.followers``.

    ``leader`` is (type, params, predecessor gain, leader gain) of the
    leader-following term (kind ``leader_predecessor``), else None.
    """
    b.block(f"e{i}", "SpacingError", spacing=[delta])
    b.wire(f"v{i - 1}.position", f"e{i}.ahead")
    b.wire(f"v{i}.position", f"e{i}.own")
    control = f"k{i}.y"
    if kind == "leader_predecessor":
        kltype, klparams, gp, gl = leader
        _controller(b, f"k{i}", ctype, cparams, gp)
        b.wire(f"e{i}.e", f"k{i}.u")
        b.block(f"el{i}", "SpacingError", spacing=[i * delta])
        b.wire(leader_signal(i), f"el{i}.ahead")
        b.wire(f"v{i}.position", f"el{i}.own")
        _controller(b, f"kl{i}", kltype, klparams, gl)
        b.wire(f"el{i}.e", f"kl{i}.u")
        b.block(f"u{i}", "Sum", weights=[1.0, 1.0], unit="m/s2")
        b.wire(f"k{i}.y", f"u{i}.u1")
        b.wire(f"kl{i}.y", f"u{i}.u2")
        control = f"u{i}.y"
    elif kind in ("predecessor", "bidirectional"):
        _controller(b, f"k{i}", ctype, cparams)
        b.wire(f"e{i}.e", f"k{i}.u")
    b.wire(control, f"v{i}.accel")
    return {"name": f"v{i}", "spacing_error": f"e{i}.e", "control": control,
            "position": f"v{i}.position", "disturbance": f"v{i}.disturbance", "level": i}


def _look_behind(b: Builder, doc: dict, source: str | None, ctype: str, cparams: dict, followers: list) -> None:
    """Bidirectional string: re-route u_i = K_p e_i − K_f e_{i+1} for i < N (``followers`` updated in place)."""
    n = len(followers)
    ftype, fparams = spec(doc, "follower_controller", ctype, source)
    if "follower_controller" not in doc:
        fparams = cparams
    b.connections = [c for c in b.connections if not (c["to"].endswith(".accel") and c["to"] != "v0.accel")]
    for i in range(1, n + 1):
        if i < n:
            _controller(b, f"kf{i}", ftype, fparams)
            b.wire(f"e{i + 1}.e", f"kf{i}.u")
            b.block(f"u{i}", "Sum", weights=[1.0, -1.0], unit="m/s2")
            b.wire(f"k{i}.y", f"u{i}.u1")
            b.wire(f"kf{i}.y", f"u{i}.u2")
            b.wire(f"u{i}.y", f"v{i}.accel")
            followers[i - 1]["control"] = f"u{i}.y"
        else:
            b.wire(f"k{i}.y", f"v{i}.accel")


def _string(doc: dict, source: str | None, kind: str) -> dict:
    pat = doc["pattern"]
    n = get(pat, "followers", None, int, source, positive=True)
    delta = float(get(pat, "spacing", 5.0, (int, float), source))
    vtype, vparams = spec(doc, "vehicle", "LagVehicle", source)
    ctype, cparams = spec(doc, "controller", None, source)
    ltype, lparams = spec(doc, "leader", "LeadAcceleration", source)
    for forbidden in ("x0",):
        if forbidden in vparams:
            raise TopologyError(f"[vehicle] {forbidden} is set by the pattern (x_i(0) = -i·spacing)", file=source,
                                where=("vehicle", forbidden))
    b = Builder(doc)
    kv = pat.get("leader_speed_gain")
    for i in range(n + 1):
        b.block(f"v{i}", vtype, **dict(vparams, x0=-i * delta))
    _leader_source(b, kv, ltype, lparams, source)
    lam = pat.get("lambda")
    leader = None
    if kind == "leader_predecessor":
        if "leader_controller" in doc:
            kltype, klparams = spec(doc, "leader_controller", ctype, source)
            gp, gl = 1.0, 1.0
        else:
            lam = number_in(pat, "lambda", 0.5, 0.0, 1.0, source)
            kltype, klparams, gp, gl = ctype, cparams, lam, 1.0 - lam
        leader = (kltype, klparams, gp, gl)
    leader_signal = _leader_links(b, doc, source, kind, n)
    followers = [_follower(b, i, kind, delta, ctype, cparams, leader, leader_signal) for i in range(1, n + 1)]
    if kind == "bidirectional":
        _look_behind(b, doc, source, ctype, cparams, followers)
    formation = {"kind": "string", "pattern": kind,
                 "leader": {"name": "v0", "position": "v0.position", "input": "lead.y"},
                 "followers": followers,
                 "info": {"N": n, "spacing": delta, **({"lambda": lam} if kind == "leader_predecessor" else {}),
                          **({"links": "shared" if leader_signal(1) == "ch.y" else "independent"}
                             if "channel" in doc else {})}}
    analysis = {"inputs": ["lead.y"], "outputs": [f["spacing_error"] for f in followers]}
    return b.finish(formation, analysis)


@pattern("predecessor")
def predecessor(doc: dict, source: str | None) -> dict:
    """Predecessor following, Eq 2.2: u_i = K(s) e_i."""
    return _string(doc, source, "predecessor")


@pattern("leader_predecessor")
def leader_predecessor(doc: dict, source: str | None) -> dict:
    """Predecessor and leader following, Eq 2.13.

    ``lambda`` (default 0.5) splits ``[controller]`` = K into K_p = λK and
    K_l = (1−λ)K (§3.5); a ``[leader_controller]`` table gives K_l
    explicitly, ``[controller]`` then being K_p.  A ``[channel]`` table
    (e.g. ``type = "BernoulliChannel"``, ``p``, ``policy``) broadcasts the
    leader's position to the followers over one lossy link, block ``ch``.
    """
    return _string(doc, source, "leader_predecessor")


@pattern("bidirectional")
def bidirectional(doc: dict, source: str | None) -> dict:
    """Bidirectional, Eq 2.26: u_i = K_p e_i − K_f e_{i+1}; the last car uses K_p only.

    ``[controller]`` is K_p; ``[follower_controller]`` is K_f (default K_p).
    """
    return _string(doc, source, "bidirectional")
