"""The explicit document's [analysis], [synthesis] and [formation] tables, checked against the diagram.

Split from :mod:`.loader` (which builds the blocks and connections); every
error is a :class:`~meshflight.components.errors.TopologyError` with the
file and the line of the table.
"""
from __future__ import annotations

from typing import Any

from meshflight.components.errors import TopologyError

from .diagram import Diagram, Formation
from .schema import expect, short, unknown_key

ANALYSIS_KEYS = {"inputs", "outputs", "propagation_model"}
FORMATION_KEYS = {"kind", "pattern", "leader", "followers", "info"}


def _synthesis(syn: Any, d: Diagram, source: str | None, lines) -> None:
    """Check ``[synthesis]`` (controls, measurements) and leave the control slots open in ``d``."""
    if not isinstance(syn, dict):
        raise TopologyError("[synthesis] must be a table with 'controls' and 'measurements'", file=source)
    d.synthesis = dict(syn)
    for key in ("controls", "measurements"):
        refs = syn.get(key, [])
        if not isinstance(refs, list) or not all(isinstance(r, str) for r in refs):
            raise TopologyError(f"[synthesis] {key} must be an array of \"block.port\" strings, got {refs!r}"[:300],
                                file=source, line=lines.table_key("synthesis", key))
    for ref in syn.get("controls", []):
        b, _, port = str(ref).partition(".")
        if b not in d.blocks or port not in d.blocks[b].inputs:
            raise TopologyError(f"[synthesis] control {ref!r} is not an input port of the diagram "
                                "(the open slot the controller will drive)", file=source,
                                line=lines.table_key("synthesis", "controls"), block=b, port=port)
        if (b, port) in d.connections:
            raise TopologyError(f"[synthesis] control {ref!r} is connected; the controller slot must be left open",
                                file=source, line=lines.table_key("synthesis", "controls"), block=b, port=port)
        d.open_inputs.add((b, port))


def _analysis(a: Any, d: Diagram, source: str | None, lines) -> dict:
    """Check the shape of ``[analysis]``: ``inputs`` are ``"block.port"`` strings, ``outputs`` strings or
    ``{signal, weight}`` tables.  Whether the ports exist is checked by the analysis that reads them
    (:func:`meshflight.solvers.linearize.linearize`), which names the port."""
    line = lines.table_key("analysis", "analysis")
    expect(a, dict, "[analysis]", source, line)
    extra = sorted(set(a) - ANALYSIS_KEYS)
    if extra:
        raise TopologyError(unknown_key("[analysis]", extra[0], ANALYSIS_KEYS), file=source,
                            line=lines.table_key("analysis", extra[0]) or line)

    def port(ref, what, key, outputs_only):
        ln = lines.table_key("analysis", key) or line
        expect(ref, str, f"[analysis] {what}", source, ln)
        b, _, p = ref.partition(".")
        blk = d.blocks.get(b)
        return (blk.outputs.get(p) or blk.inputs.get(p)) if blk is not None else None

    for ref in expect(a.get("inputs", []), list, "[analysis] inputs", source, line):
        port(ref, "input", "inputs", False)
    for o in expect(a.get("outputs", []), list, "[analysis] outputs", source, line):
        if isinstance(o, dict):
            extra = sorted(set(o) - {"signal", "weight"})
            if extra or "signal" not in o:
                raise TopologyError(f"[analysis] output {short(o)} must be a table {{signal = \"block.port\", "
                                    "weight = w}", file=source, line=lines.table_key("analysis", "outputs") or line)
            p = port(o["signal"], "output", "outputs", True)
            w = o.get("weight", 1.0)
            ws = w if isinstance(w, list) else [w]
            if (not ws or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in ws)
                    or (isinstance(w, list) and p is not None and len(ws) not in (1, p.size))):
                size = p.size if p is not None else "its port's size in"
                raise TopologyError(f"[analysis] weight of {o['signal']!r} must be a number or {size} numbers, "
                                    f"got {short(w)}", file=source, line=lines.table_key("analysis", "outputs") or line)
        else:
            port(o, "output", "outputs", True)
    model = a.get("propagation_model", "diagram")
    if model not in ("diagram", "continuous"):
        raise TopologyError(f"[analysis] propagation_model must be \"diagram\" or \"continuous\", got {short(model)}",
                            file=source, line=lines.table_key("analysis", "propagation_model") or line)
    return dict(a)


def _formation(f: Any, d: Diagram, source: str | None, lines) -> Formation:
    """Check a ``[formation]`` table: every follower names its spacing error and control output."""
    line = lines.table_key("formation", "formation")
    expect(f, dict, "[formation]", source, line)
    extra = sorted(set(f) - FORMATION_KEYS)
    if extra:
        raise TopologyError(unknown_key("[formation]", extra[0], FORMATION_KEYS), file=source, line=line)
    kind = expect(f.get("kind", "string"), str, "[formation] kind", source, line)
    pattern = expect(f.get("pattern", ""), str, "[formation] pattern", source, line)
    leader = expect(f.get("leader", {}), dict, "[formation] leader", source, line)
    info = expect(f.get("info", {}), dict, "[formation] info", source, line)
    followers = expect(f.get("followers", []), list, "[formation] followers (an array of tables)", source, line)
    for i, fo in enumerate(followers):
        what = f"[formation] follower #{i + 1}"
        expect(fo, dict, what, source, line)
        for key in ("name", "spacing_error", "control"):
            if key not in fo:
                raise TopologyError(f"{what} needs {key!r} (name, spacing_error and control)", file=source, line=line)
        for key, v in fo.items():
            if key in ("name", "spacing_error", "control", "position", "disturbance"):
                expect(v, str, f"{what}: {key}", source, line)
        expect(fo["name"], str, f"{what}: name", source, line)
        for key in ("spacing_error", "control", "position"):
            if key in fo:
                b, _, port = fo[key].partition(".")
                if b not in d.blocks or port not in d.blocks[b].outputs:
                    raise TopologyError(f"{what} ({fo['name']!r}): {key} {fo[key]!r} is not an output port of the "
                                        "diagram", file=source, line=line, block=b, port=port)
    return Formation(kind=kind, pattern=pattern, leader=dict(leader), followers=list(followers), info=dict(info))
