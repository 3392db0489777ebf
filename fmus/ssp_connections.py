"""SSP connections between scalar connectors, turned into port connections of a Diagram.

An SSD connects scalars: a vector port ``accel`` of size n appears as connectors
``accel[1]`` … ``accel[n]``.  When every element of an input port comes from the
same element of one output port (``y[i] → accel[i]``), the two ports are
connected directly.  Otherwise — elements swapped (``y[1] → accel[2]``), taken
from several ports, or a scalar feeding one element — the elements are routed
through a static selection: a native ``Gain`` whose matrix K has one 1 per row
(``accel = K y``), fed by a ``Mux`` when the elements come from several ports.
Both are exact, have no state and linearize exactly.

A connection may name its input first (SSP 1.0: the connectors' kinds give the
direction).  Element types are checked before any routing
(:mod:`meshflight.components.signal_types`), and the selection blocks carry the
types of the elements they route.

Units (:mod:`.ssp_units`): an output and an input in different but compatible units
(``ft`` → ``m``) are joined through an exact conversion ``y = k u + b``: the
``Gain`` (k; the selection's own gain when elements are routed), and for units with
an offset a ``Sum`` with a ``Constant`` b.  Incompatible units are refused.

Refused, naming the SSD line and connector: an input element connected twice, a
vector input of which only some elements are connected, a whole vector output
connected to one element, an output joined to an output (or input to input),
elements of types that do not connect, connections carrying a transformation,
and units that do not convert.
"""
from __future__ import annotations

import re

import numpy as np

from meshflight.components.errors import MeshflightError
from meshflight.components.signal_types import element_problem, element_types

from .ssp_types import ssp_error
from .ssp_units import UnitTable, same_unit
from .values import element_units

_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")


def _split(connector: str) -> tuple[str, int | None]:
    m = _INDEXED.match(connector)
    return (m.group(1), int(m.group(2))) if m else (connector, None)


def connect_elements(d, connections: list, ssp: str) -> None:
    """Add SSD connections to diagram ``d`` (blocks already added).

    Parameters
    ----------
    d : Diagram
    connections : list of ssd:Connection elements
    ssp : str
        The archive, for messages.
    """
    from meshflight.components import block_type
    units = UnitTable(d, ssp)
    by_port: dict[tuple[str, str], dict[int | None, tuple[str, str, int | None, str]]] = {}
    where: dict[tuple[str, str], dict] = {}         # (block, input port) -> {element: connection}, for lines
    for c in connections:
        sb, sc, db, dc = c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector")
        label = f"{sb}.{sc} -> {db}.{dc}"
        if sb is None or db is None:
            raise ssp_error(f"connection {label} uses a system connector; not supported", ssp, c)
        extra = [e.tag.split("}")[-1] for e in c if e.tag.split("}")[-1] not in ("Annotations", "ConnectionGeometry")]
        if extra:
            raise ssp_error(f"connection {label} carries a {extra[0]}; transformations on connections are not "
                            "supported", ssp, c, block=db, port=dc)
        sp, si = _split(sc)
        dp, di = _split(dc)
        (sb, sp, si, sc), (db, dp, di, dc) = _directed(d, (sb, sp, si, sc), (db, dp, di, dc), label, ssp, c)
        slot = by_port.setdefault((db, dp), {})
        if di in slot:
            raise ssp_error(f"connector {db}.{dc} is connected twice (from {slot[di][3]} and from {sb}.{sc})",
                            ssp, c, block=db, port=dp)
        slot[di] = (sb, sp, si, f"{sb}.{sc}")
        where.setdefault((db, dp), {})[di] = c
    for (db, dp), slot in by_port.items():
        _route(d, db, dp, slot, where[(db, dp)], ssp, block_type, units)


def _directed(d, start, end, label: str, ssp: str, c):
    """``(source, target)`` of a connection: SSP 1.0 lets ``start`` be the input (the kinds give the
    direction); both ends outputs, or both inputs, are refused."""
    def role(b, p):
        blk = d.blocks.get(b)
        if blk is None:
            return None
        return "output" if p in blk.outputs else "input" if p in blk.inputs else None
    rs, re_ = role(start[0], start[1]), role(end[0], end[1])
    if rs == "input" and re_ == "output":
        return end, start
    if rs is not None and rs == re_:
        raise ssp_error(f"connection {label}: both ends are {rs}s ({start[0]}.{start[3]} and {end[0]}.{end[3]}); "
                        "a connection joins an output to an input", ssp, c, block=end[0], port=end[1])
    return start, end


def _route(d, db, dp, slot, conns, ssp, block_type, units):
    """Connect one input port from its element sources (directly, or through an exact selection; through
    a unit conversion where the units differ); ``conns`` maps each element (None: the whole port) to its
    ssd:Connection, for the line in errors."""
    c = next(iter(conns.values()))
    sources = {(sb, sp) for sb, sp, _, _ in slot.values()}
    identity = len(sources) == 1 and all(si == di for di, (_, _, si, _) in slot.items())
    try:
        inp = d.blocks[db].port(dp, "in") if db in d.blocks else None
    except MeshflightError:
        inp = None
    if inp is not None and inp.size == 1 and set(slot) == {None} and slot[None][2] is not None:
        slot = {1: slot[None]}          # a scalar input fed by one element of a vector output
        identity = False
    whole = inp is None or (identity and (set(slot) == {None} or set(slot) == set(range(1, inp.size + 1))))
    if whole:
        # the ordinary case (or an unknown block or port, which connect() reports)
        sb, sp, _, _ = next(iter(slot.values()))
        try:
            out = d.blocks[sb].port(sp, "out") if inp is not None else None
        except (KeyError, MeshflightError):
            out = None
        convert = out is not None and out.size == inp.size and not same_unit(out.unit, inp.unit)
        kb = _port_conversion(units, (sb, sp, out), (db, dp, inp), c) if convert else None
        try:
            if convert:
                _convert(d, f"{sb}.{sp}", db, dp, inp, out.unit, kb, ssp, c, block_type)
            else:
                d.connect(f"{sb}.{sp}", f"{db}.{dp}")
        except MeshflightError as e:
            raise ssp_error(e.detail, ssp, c, block=e.block, port=e.port) from None
        return
    n = inp.size
    missing = sorted(set(range(1, n + 1)) - set(k for k in slot if k is not None))
    if missing or None in slot:
        which = f"{dp}[{missing[0]}]" if missing else dp
        raise ssp_error(f"connector {db}.{which} is not connected while other elements of input {db}.{dp} are; "
                       "a vector input is connected whole or not at all", ssp, c, block=db, port=dp)
    # sources in order of first use, each an output port of some size
    order: list[tuple[str, str]] = []
    for k in range(1, n + 1):
        key = slot[k][:2]
        if key not in order:
            order.append(key)
    offsets, total, unit = _source_offsets(d, db, dp, inp, order, ssp, c)
    K, bias = _selection(d, db, dp, inp, slot, conns, offsets, total, units, ssp, c)
    _add_selection(d, db, dp, inp, order, offsets, K, bias, unit, ssp, c, block_type)


def _port_conversion(units, src, dst, c) -> list[tuple[float, float]]:
    """``(k, b)`` per element from output ``src`` to input ``dst`` (``(block, port name, Port)`` each, of one
    size), element by element when a port's units are listed per element (``"ft,ft,ft,rad"``)."""
    (sb, sp, out), (db, dp, inp) = src, dst
    n = inp.size
    su, du = element_units(out.unit, n), element_units(inp.unit, n)
    name = (lambda b, p, i: f"{b}.{p}[{i + 1}]") if n > 1 and (len(set(su)) > 1 or len(set(du)) > 1) \
        else (lambda b, p, i: f"{b}.{p}")
    return [units.conversion((sb, name(sb, sp, i), su[i]), (db, name(db, dp, i), du[i]), c) for i in range(n)]


def _source_offsets(d, db, dp, inp, order, ssp, c):
    """Column offset and size of each source output in the stacked source vector, its total size and the
    sources' common unit ("" when they differ); refuses a missing output."""
    offsets, total = {}, 0
    for sb, sp in order:
        try:
            out = d.blocks[sb].port(sp, "out")
        except (KeyError, MeshflightError):
            raise ssp_error(f"connection to {db}.{dp}: no output {sp!r} on component {sb!r}", ssp, c,
                            block=sb, port=sp) from None
        offsets[(sb, sp)] = (total, out.size)
        total += out.size
    src_units = {d.blocks[sb].outputs[sp].unit for sb, sp in order}
    return offsets, total, src_units.pop() if len(src_units) == 1 else ""


def _selection(d, db, dp, inp, slot, conns, offsets, total, units, ssp, c) -> tuple[np.ndarray, np.ndarray]:
    """The matrix K (one nonzero per row: 1, or the unit factor) and bias b with ``input = K · stacked
    sources + b``; refuses an element out of range, a vector output feeding one element, element types
    that do not connect and units that do not convert (:mod:`.ssp_units`)."""
    n = inp.size
    K, bias = np.zeros((n, total)), np.zeros(n)
    dst_units = element_units(inp.unit, n)
    dst_types = element_types(inp)
    for k in range(1, n + 1):
        sb, sp, si, label = slot[k]
        off, size = offsets[(sb, sp)]
        if si is None and size > 1:
            raise ssp_error(f"connection {label} -> {db}.{dp}[{k}]: a vector output of size {size} cannot feed "
                            "one element", ssp, conns.get(k, c), block=db, port=dp)
        j = 1 if si is None else si
        if not 1 <= j <= size:
            raise ssp_error(f"connection {label} -> {db}.{dp}[{k}]: output {sb}.{sp} has {size} elements", ssp,
                            conns.get(k, c), block=sb, port=sp)
        src_type = element_types(d.blocks[sb].outputs[sp])[j - 1]
        why = element_problem(src_type, dst_types[k - 1])
        if why is not None:
            raise ssp_error(f"mismatched types in connection {label} -> {db}.{dp}[{k}]: {why}", ssp,
                            conns.get(k, c), block=db, port=dp)
        src_unit = element_units(d.blocks[sb].outputs[sp].unit, size)[j - 1]
        K[k - 1, off + j - 1], bias[k - 1] = units.conversion(
            (sb, f"{sb}.{sp}", src_unit), (db, f"{db}.{dp}", dst_units[k - 1]), conns.get(k, c))
    return K, bias


def _add_selection(d, db, dp, inp, order, offsets, K, bias, unit, ssp, c, block_type) -> None:
    """Add the selection ``Gain`` (fed by a ``Mux`` when there are several sources, followed by the offset
    of a unit conversion when there is one) and connect it."""
    n = inp.size
    stem = f"{db}_{dp}_ssp"
    gain = f"{stem}_select"
    if gain in d.blocks or f"{stem}_mux" in d.blocks:
        raise ssp_error(f"cannot route the elements of {db}.{dp}: a component is named {gain!r}", ssp, c)
    src_types = [t for sb, sp in order for t in element_types(d.blocks[sb].outputs[sp])]
    _typed(d.add(block_type("Gain")(gain, k=K, input_unit=unit, output_unit=inp.unit)),
           src_types, [src_types[int(np.argmax(K[k] != 0))] for k in range(n)])
    if len(order) == 1:
        sb, sp = order[0]
        d.connect(f"{sb}.{sp}", f"{gain}.u")
    else:
        mux = f"{stem}_mux"
        m = d.add(block_type("Mux")(mux, sizes=[offsets[o][1] for o in order], unit=unit))
        for i, (sb, sp) in enumerate(order):
            _retag(m.inputs, f"u{i + 1}", element_types(d.blocks[sb].outputs[sp]))
        _retag(m.outputs, "y", src_types)
        for i, (sb, sp) in enumerate(order):
            d.connect(f"{sb}.{sp}", f"{mux}.u{i + 1}")
        d.connect(f"{mux}.y", f"{gain}.u")
    _offset(d, f"{gain}.y", db, dp, inp, bias, ssp, c, block_type)


def _convert(d, src: str, db: str, dp: str, inp, unit: str, kb: list, ssp: str, c, block_type) -> None:
    """Join ``src`` (in ``unit``) to input ``db.dp`` through ``y = k u + b`` (one ``(k, b)`` per element)."""
    gain = f"{db}_{dp}_ssp_unit"
    if gain in d.blocks:
        raise ssp_error(f"cannot convert the unit of {db}.{dp}: a component is named {gain!r}", ssp, c)
    d.add(block_type("Gain")(gain, k=np.diag([k for k, _ in kb]), input_unit=unit, output_unit=inp.unit))
    d.connect(src, f"{gain}.u")
    _offset(d, f"{gain}.y", db, dp, inp, np.array([b for _, b in kb]), ssp, c, block_type)


def _offset(d, src: str, db: str, dp: str, inp, bias: np.ndarray, ssp: str, c, block_type) -> None:
    """Connect ``src`` to ``db.dp``, adding ``bias`` on the way (a Constant and a Sum) when it is not zero."""
    if not np.any(bias):
        d.connect(src, f"{db}.{dp}")
        return
    stem = f"{db}_{dp}_ssp_offset"
    if stem in d.blocks or f"{stem}_value" in d.blocks:
        raise ssp_error(f"cannot convert the unit of {db}.{dp}: a component is named {stem!r}", ssp, c)
    d.add(block_type("Constant")(f"{stem}_value", value=1.0, direction=[float(b) for b in bias], unit=inp.unit))
    d.add(block_type("Sum")(stem, weights=[1.0, 1.0], size=inp.size, unit=inp.unit))
    d.connect(src, f"{stem}.u1")
    d.connect(f"{stem}_value.y", f"{stem}.u2")
    d.connect(f"{stem}.y", f"{db}.{dp}")


def _retag(ports: dict, name: str, types: list[tuple[str, str]]) -> None:
    """Give a routing port the types of the elements it carries (a 0/1 selection is exact for every type)."""
    import dataclasses
    if all(t == ("Real", "") for t in types):
        return
    ports[name] = dataclasses.replace(ports[name], signal_type=tuple(t for t, _ in types),
                                      declared_type=tuple(x for _, x in types))


def _typed(gain, sources: list, selected: list) -> None:
    _retag(gain.inputs, "u", sources)
    _retag(gain.outputs, "y", selected)
