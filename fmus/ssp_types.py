"""SSP connectors checked against the FMU variables they stand for, with the SSD line in every error.

An SSD declares for each component connector a ``kind`` (input, output, parameter,
calculatedParameter) and optionally a type (``ssc:Real`` with a unit,
``ssc:Integer``, ``ssc:Boolean``, ``ssc:Enumeration`` with a type name).  SSP 1.0
says a component's connectors must match the variables of its FMU by name; an
archive edited by hand (or written by another tool) may not.  meshflight checks
each connector against the FMU's modelDescription before any block is built and
refuses, naming the SSD line, component and connector:

* a connector that names no variable of the FMU;
* a kind other than the variable's causality (``kind="output"`` on an FMU input),
  and ``inout``, which FMU variables do not have;
* a type of another class than the variable's (``ssc:Real`` on an Integer
  variable; SSP 1.0's Real covers Float64 and Float32, its Integer every FMI 3
  integer width), an enumeration type name other than the variable's declared
  type, String and Binary connectors;
* a unit that does not convert to the variable's (other SI base units, or a unit defined
  nowhere); a connector in a compatible unit (``ft`` on a variable in ``m``) is accepted: the
  conversions connector → connector → variable compose to the one between the two variables'
  units, which the connection applies (:mod:`.ssp_units`).

Connection type checks between the connected variables are those of
:mod:`meshflight.components.signal_types` (made by ``Diagram.connect`` and, element
by element, by :mod:`.ssp_connections`).

The SSD is read with the line of every element (:func:`parse_with_lines`), kept in
the attribute :data:`LINE`; :func:`ssp_error` turns it into ``x.ssd:12: …`` for a
bare ``.ssd`` and ``p.ssp: SystemStructure.ssd line 12: …`` for an archive.
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET
import xml.parsers.expat as expat

from meshflight.components.errors import FMUError

LINE = "{urn:meshflight:source}line"
_SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")
_CLASS = {"Real": ("Real", "Float64", "Float32"), "Boolean": ("Boolean",), "Enumeration": ("Enumeration",),
          "Integer": ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")}


def parse_with_lines(data: bytes) -> ET.Element:
    """Parse an (already checked: no DTD, bounded) XML document, recording each element's line as :data:`LINE`."""
    builder = ET.TreeBuilder()
    parser = expat.ParserCreate(namespace_separator="}")
    fix = lambda name: "{" + name if "}" in name else name  # noqa: E731

    def start(tag, attrs):
        attrs = {fix(k): v for k, v in attrs.items()}
        attrs[LINE] = str(parser.CurrentLineNumber)
        builder.start(fix(tag), attrs)

    parser.StartElementHandler = start
    parser.EndElementHandler = lambda tag: builder.end(fix(tag))
    parser.CharacterDataHandler = builder.data
    parser.Parse(data, True)
    return builder.close()


def without_lines(element: ET.Element) -> ET.Element:
    """A copy of ``element`` without the :data:`LINE` attributes (to validate it against a schema)."""
    import copy
    el = copy.deepcopy(element)
    for e in el.iter():
        e.attrib.pop(LINE, None)
    return el


def ssp_error(message: str, ssp: str, element: ET.Element | None = None, *, block: str | None = None,
              port: str | None = None) -> FMUError:
    """An FMUError at ``element``'s line of the SSD (``ssp`` is the ``.ssd`` or the ``.ssp`` holding it).

    Parameters
    ----------
    message : str
    ssp : str
    element : Element, optional
        Parsed by :func:`parse_with_lines` (or a copy carrying :data:`LINE`).
    block, port : str, optional
    """
    line = element.get(LINE) if element is not None else None
    if line is None:
        return FMUError(message, file=ssp, block=block, port=port)
    if ssp.lower().endswith(".ssd"):
        return FMUError(message, file=ssp, line=int(line), block=block, port=port)
    return FMUError(f"SystemStructure.ssd line {line}: {message}", file=ssp, block=block, port=port)


def _variable(info, name: str):
    """The FMU variable a connector names (``y[2]`` may be element 2 of an FMI 3 array ``y``)."""
    v = info.by_name.get(name)
    if v is None:
        m = _INDEXED.match(name)
        base = info.by_name.get(m.group(1)) if m else None
        if base is not None and getattr(base, "dimensions", None):
            return base
    return v


def check_connectors(block: str, component: ET.Element, info, ssp: str, unit_check=None) -> dict[str, str]:
    """Check every connector of one component against its FMU; return ``{connector: kind}``.

    Parameters
    ----------
    block : str
        The component's block name.
    component : Element
        Its ``ssd:Component``.
    info : FmuInfo
        Its FMU.
    ssp : str
        The archive, for messages.
    unit_check : callable, optional
        ``unit_check(unit, variable_unit, info, ssp, err)`` for a Real connector declaring a unit other than
        its variable's (:func:`.ssp_units.check_connector_unit`: converts, or raises ``err(message)``);
        without it such a connector is refused.

    Raises
    ------
    FMUError
        At the connector's line, naming component and connector (see the module docstring).
    """
    kinds = {}
    for c in component.findall("{http://ssp-standard.org/SSP1/SystemStructureDescription}Connectors/"
                               "{http://ssp-standard.org/SSP1/SystemStructureDescription}Connector"):
        name, kind = c.get("name"), c.get("kind")
        what = f"connector {name!r} of component {block!r}"
        err = lambda msg: ssp_error(f"{what}: {msg}", ssp, c, block=block, port=name)  # noqa: E731,B023
        var = _variable(info, name)
        if var is None:
            near = ", ".join(sorted(n for n, v in info.by_name.items() if v.causality in ("input", "output"))[:12])
            raise err(f"its FMU has no variable {name!r} (inputs and outputs: {near or 'none'})")
        if kind == "inout" or kind != var.causality:
            raise err(f"kind {kind!r} does not match the FMU variable's causality {var.causality!r}")
        typed = [e for e in c if e.tag.startswith("{" + _SSC + "}")]
        if typed:
            ctype = typed[0].tag.split("}")[-1]
            if ctype not in _CLASS:
                raise err(f"an ssc:{ctype} connector cannot carry a meshflight signal (Real, Integer, Boolean and "
                          "Enumeration can)")
            if var.type not in _CLASS[ctype]:
                raise err(f"declared ssc:{ctype}, but the FMU variable is {var.type}; a connector has its "
                          "variable's type")
            dt = getattr(var, "declaredType", None)
            want = getattr(dt, "name", None) if dt is not None else None
            if ctype == "Enumeration" and typed[0].get("name") and want and typed[0].get("name") != want:
                raise err(f"declared enumeration {typed[0].get('name')!r}, but the FMU variable's type is {want!r}")
            unit, vunit = typed[0].get("unit"), var.unit or (getattr(dt, "unit", None) if dt is not None else None)
            if ctype == "Real" and unit and vunit and unit.replace(" ", "") != vunit.replace(" ", ""):
                if unit_check is None:
                    raise err(f"unit {unit!r}, but the FMU variable is in {vunit!r}")
                unit_check(unit, vunit, info, ssp, err)
        kinds[name] = kind
    return kinds

