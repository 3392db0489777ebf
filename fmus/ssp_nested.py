"""Nested SSP systems and system connectors, flattened into one level of components.

An SSD ``System`` may hold ``System`` elements beside its components, each with
its own connectors, connections and bindings.  meshflight's diagram is flat, so
:func:`flatten` walks the tree and returns:

* every component with its block name — the dotted SSP path with ``_`` for the
  dots (``sub.a`` becomes block ``sub_a``; a clash with another name is refused);
* the connections between components, with every path through a system
  connector resolved: an input connector of a subsystem passes its source on to
  every inner element it feeds, an output connector takes its value from the one
  inner element that drives it (chains through several levels included);
* the systems (with their path), whose ParameterBindings name variables
  relative to themselves (``a.tau`` inside ``sub`` is ``sub.a.tau``).

Refused, naming the connector: a connector of the top-level system (the whole
model has nothing outside to take a value from or give one to), a system output
connector driven twice or never, and a connection to an element that does not
exist.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

from meshflight.components.errors import FMUError

_SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
NS = {"ssd": _SSD}


class Flat:
    """The flattened system: components, connections and systems with their paths."""

    def __init__(self):
        self.components: list[tuple[str, ET.Element]] = []   # (block name, ssd:Component)
        self.paths: dict[str, str] = {}                      # dotted SSP path -> block name
        self.connections: list[ET.Element] = []              # ssd:Connection between block names
        self.systems: list[tuple[str, ET.Element]] = []      # (dotted path prefix, ssd:System)


def _connection(like: ET.Element, sb: str, sc: str, db: str, dc: str) -> ET.Element:
    c = ET.Element(f"{{{_SSD}}}Connection", startElement=sb, startConnector=sc, endElement=db, endConnector=dc)
    from .ssp_types import LINE
    if like.get(LINE):
        c.set(LINE, like.get(LINE))   # errors about the resolved connection point at the SSD line it came from
    c.extend(list(like))              # transformations stay attached, so connect_elements can refuse them
    return c


def flatten(system: ET.Element, ssp: str) -> Flat:
    """Flatten ``system`` (the SSD's top-level ``ssd:System``); see the module docstring."""
    flat = Flat()
    ends = _walk(system, "", flat, ssp)
    top_in, top_out = ends
    for conn, _ in list(top_in.items()) + list(top_out.items()):
        raise FMUError(f"connector {conn!r} of the top-level system {system.get('name')!r} is connected, but "
                       "nothing outside the model can feed or read it; connect the components directly", file=ssp)
    return flat


def _walk(system: ET.Element, prefix: str, flat: Flat, ssp: str):
    """Add this system's contents; return its connectors' resolution.

    Returns ``(inputs, outputs)``: for each input connector of this system the inner
    ``(block, connector)`` endpoints it feeds; for each output connector the one inner
    ``(block, connector, connection element)`` that drives it.
    """
    flat.systems.append((prefix, system))
    local: dict[str, object] = {}          # element name -> "component" or (inputs, outputs) of a subsystem
    for el in system.findall("ssd:Elements/*", NS):
        tag, name = el.tag.split("}")[-1], el.get("name")
        path = prefix + name
        if tag == "Component":
            block = path.replace(".", "_")
            if block in flat.paths.values():
                raise FMUError(f"component {path!r} would become block {block!r}, which another component already "
                               "is; rename one of them", file=ssp)
            flat.paths[path] = block
            flat.components.append((block, el))
            local[name] = "component"
        elif tag == "System":
            local[name] = _walk(el, path + ".", flat, ssp)
        else:
            raise FMUError(f"element {path!r} is an ssd:{tag}; only components and systems are supported", file=ssp)
    feeds: dict[str, list] = {}            # this system's input connector -> inner endpoints
    drives: dict[str, tuple] = {}          # this system's output connector -> inner source
    pending = []
    for c in system.findall("ssd:Connections/ssd:Connection", NS):
        sb, sc, db, dc = c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector")
        label = f"{prefix}{sb or ''}.{sc} -> {prefix}{db or ''}.{dc}"
        for e in (sb, db):
            if e is not None and e not in local:
                raise FMUError(f"connection {label}: no element {prefix + e!r}", file=ssp)
        sources = [(None, None, c)] if sb is None else _sources(local, prefix, sb, sc, c, label, ssp)
        if db is None:
            if dc in drives or len(sources) != 1:
                raise FMUError(f"output connector {prefix}{dc!r} of system {system.get('name')!r} is driven "
                               "twice", file=ssp)
            drives[dc] = sources[0] if sb is not None else ("input", sc, c)
            continue
        targets = _targets(local, prefix, db, dc)
        if sb is None:
            feeds.setdefault(sc, []).extend(targets)
            continue
        pending.append((sources[0], targets))
    for (sblock, sconn, c), targets in pending:
        for tb, tc in targets:
            flat.connections.append(_connection(c, sblock, sconn, tb, tc))
    return feeds, drives


def _sources(local, prefix, element, connector, conn, label, ssp):
    """The one ``(block, connector, connection)`` behind an output ``element.connector`` of this level."""
    kind = local[element]
    if kind == "component":
        return [((prefix + element).replace(".", "_"), connector, conn)]
    _, drives = kind
    src = drives.get(connector)
    if src is None:
        raise FMUError(f"connection {label}: output connector {prefix}{element}.{connector} of the subsystem is "
                       "driven by nothing inside it", file=ssp)
    if src[0] == "input":
        raise FMUError(f"connection {label}: subsystem {prefix}{element} passes its input {src[1]!r} straight "
                       "to its output; connect the elements directly", file=ssp)
    return [src]


def _targets(local, prefix, element, connector):
    """The inner ``(block, connector)`` endpoints an input ``element.connector`` of this level reaches."""
    kind = local[element]
    if kind == "component":
        return [((prefix + element).replace(".", "_"), connector)]
    feeds, _ = kind
    return list(feeds.get(connector, []))


def component_binding_target(key: str, system_prefix: str, paths: dict[str, str]) -> tuple[str, str] | None:
    """``(block, variable)`` of a system-level binding name (relative to its system), or None.

    ``sub.a.tau`` in the top system, or ``a.tau`` inside ``sub``, is variable ``tau`` of block ``sub_a``.
    The longest component path that prefixes the name wins (a variable name may hold dots too).
    """
    full = system_prefix + key
    parts = full.split(".")
    for i in range(len(parts) - 1, 0, -1):
        comp = ".".join(parts[:i])
        if comp in paths:
            return paths[comp], ".".join(parts[i:])
    return None
