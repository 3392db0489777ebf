"""The explicit document's [analysis], [synthesis] and [formation] tables, checked against the diagram.

Split from :mod:`.loader` (which builds the blocks and connections); every
error is a :class:`~meshflight.components.errors.TopologyError` with the
file and the line of the table.  ``[analysis]`` and ``[synthesis]`` become the
typed, frozen :class:`~.specs.AnalysisSpec` and :class:`~.specs.SynthesisSpec`
the diagram carries, with the line of each key.
"""
from __future__ import annotations

from typing import Any

from meshflight.components.errors import TopologyError

from .diagram import Diagram, Formation
from .schema import expect, short, unknown_key
from .specs import PROPAGATION_MODELS, AnalysisSpec, OutputSpec, SynthesisSpec

ANALYSIS_KEYS = {"inputs", "outputs", "propagation_model"}
SYNTHESIS_KEYS = {"controls", "measurements"}
FORMATION_KEYS = {"kind", "pattern", "leader", "followers", "info"}


def _key_lines(table: str, given: dict, lines) -> tuple[tuple[str, int], ...]:
    """``(key, line)`` of the table's header (key ``""``) and of each key in ``given``, when the file has the table.

    A table a pattern filled in (its defaults) is not in the file and has no lines.
    """
    head = lines.table_line(table) if lines is not None else None
    if head is None:
        return ()
    found = [("", head)] + [(k, lines.table_key(table, k)) for k in given if isinstance(k, str)]
    return tuple((k, ln) for k, ln in found if ln is not None)


def _synthesis(syn: Any, d: Diagram, source: str | None, lines) -> SynthesisSpec:
    """Check ``[synthesis]`` (controls, measurements), leave the control slots open in ``d``, return its spec."""
    if not isinstance(syn, dict):
        raise TopologyError("[synthesis] must be a table with 'controls' and 'measurements'", file=source,
                            line=lines.table_key("synthesis", "synthesis"))
    extra = sorted(set(syn) - SYNTHESIS_KEYS)
    if extra:
        raise TopologyError(unknown_key("[synthesis]", extra[0], SYNTHESIS_KEYS), file=source,
                            line=lines.table_key("synthesis", extra[0]))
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
    return SynthesisSpec(controls=tuple(syn.get("controls", [])), measurements=tuple(syn.get("measurements", [])),
                         source=source, lines=_key_lines("synthesis", syn, lines))


def _output(o: Any, d: Diagram, source: str | None, ln: int | None) -> OutputSpec:
    """One entry of ``[analysis] outputs``: a ``"block.port"`` string or a ``{signal, weight}`` table."""
    if not isinstance(o, dict):
        return OutputSpec(expect(o, str, "[analysis] output", source, ln))
    extra = sorted(set(o) - {"signal", "weight"})
    if extra or "signal" not in o:
        raise TopologyError(f"[analysis] output {short(o)} must be a table {{signal = \"block.port\", "
                            "weight = w}", file=source, line=ln)
    ref = expect(o["signal"], str, "[analysis] output", source, ln)
    b, _, p = ref.partition(".")
    blk = d.blocks.get(b)
    port = (blk.outputs.get(p) or blk.inputs.get(p)) if blk is not None else None
    w = o.get("weight", 1.0)
    ws = w if isinstance(w, list) else [w]
    if (not ws or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in ws)
            or (isinstance(w, list) and port is not None and len(ws) not in (1, port.size))):
        size = port.size if port is not None else "its port's size in"
        raise TopologyError(f"[analysis] weight of {ref!r} must be a number or {size} numbers, "
                            f"got {short(w)}", file=source, line=ln)
    return OutputSpec(ref, tuple(float(x) for x in w) if isinstance(w, list) else float(w))


def _analysis(a: Any, d: Diagram, source: str | None, lines) -> AnalysisSpec:
    """The :class:`AnalysisSpec` of ``[analysis]``, its shape checked: ``inputs`` are ``"block.port"`` strings,
    ``outputs`` strings or ``{signal, weight}`` tables.  Whether the ports exist is checked by the analysis
    that reads them (:func:`meshflight.solvers.linearize.linearize`), which names the port and, from the
    spec, the line."""
    line = lines.table_key("analysis", "analysis")
    expect(a, dict, "[analysis]", source, line)
    extra = sorted(set(a) - ANALYSIS_KEYS)
    if extra:
        raise TopologyError(unknown_key("[analysis]", extra[0], ANALYSIS_KEYS), file=source,
                            line=lines.table_key("analysis", extra[0]) or line)
    ln_in = lines.table_key("analysis", "inputs") or line
    inputs = tuple(expect(ref, str, "[analysis] input", source, ln_in)
                   for ref in expect(a.get("inputs", []), list, "[analysis] inputs", source, line))
    ln_out = lines.table_key("analysis", "outputs") or line
    outputs = tuple(_output(o, d, source, ln_out)
                    for o in expect(a.get("outputs", []), list, "[analysis] outputs", source, line))
    model = a.get("propagation_model", "diagram")
    if model not in PROPAGATION_MODELS:
        raise TopologyError(f"[analysis] propagation_model must be \"diagram\" or \"continuous\", got {short(model)}",
                            file=source, line=lines.table_key("analysis", "propagation_model") or line)
    return AnalysisSpec(inputs=inputs, outputs=outputs, propagation_model=model, source=source,
                        lines=_key_lines("analysis", a, lines))


def analysis_spec(table: Any, diagram: Diagram, source: str | None = None) -> AnalysisSpec:
    """The checked :class:`AnalysisSpec` of an ``[analysis]`` table that comes from no TOML file.

    For other loaders (the SSP archive's annotation, :mod:`meshflight.fmus.ssp`);
    errors are :class:`~meshflight.components.errors.TopologyError` naming ``source``.

    Parameters
    ----------
    table : dict
        ``inputs``, ``outputs``, ``propagation_model``.
    diagram : Diagram
        The diagram the table describes (for the sizes of weighted ports).
    source : str, optional
        The file, for messages.

    Returns
    -------
    AnalysisSpec
    """
    return _analysis(table, diagram, source, _NoLines())


class _NoLines:
    """The line map of a document that has no text."""

    def table_key(self, table: str, key: str) -> None:
        return None

    def table_line(self, table: str) -> None:
        return None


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
