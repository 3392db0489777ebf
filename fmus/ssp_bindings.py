"""SSP 1.0 ParameterBindings: the start values an SSD binds to its components.

A binding's values come from an ``ssv:ParameterSet``, inline in
``ParameterValues`` or in an ``.ssv`` file inside the archive, and are renamed
and transformed by an optional ``ssm:ParameterMapping`` (inline or ``.ssm``).
Per SSP 1.0 (SystemStructureDescription.xsd, ``TParameterBindings``): the
binding's ``prefix`` is prepended to every name before mapping; later bindings
of one element win over earlier ones; bindings on the system (hierarchical
names ``component.variable``) win over bindings on a component.

Supported: Real, Integer and Boolean values (start values of variables of those types), Real values
in another unit than the variable's when it converts (:func:`.ssp_units.binding_value`), mapping
entries with or without a ``LinearTransformation``.
Refused, naming the parameter: String, Enumeration and Binary values,
other transformations, parameter sets inside the FMU (``sourceBase="component"``),
other MIME types, a source outside the archive, a unit that does not convert to the variable's.
Names that match no variable are ignored, as the standard says, with a warning.
"""
from __future__ import annotations

import os
import warnings
import xml.etree.ElementTree as ET

from meshflight.components.errors import FMUError

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping"}
_SET = "application/x-ssp-parameter-set"
_MAP = "application/x-ssp-parameter-mapping"


def resolve_inside(base: str, src: str | None, what: str, ssp: str) -> str:
    """The file ``src`` refers to, relative to ``base``; refused unless it lies inside ``base``.

    An SSP archive is self-contained: an absolute path, a URI with a scheme, or a
    relative path leaving the archive (``../x.fmu``) would load and execute files the
    archive does not hold.
    """
    if not src:
        raise FMUError(f"{what} has no source", file=ssp)
    if "://" in src or src.startswith(("file:", "/", "\\")) or os.path.isabs(src) or (len(src) > 1 and src[1] == ":"):
        raise FMUError(f"{what} refers to {src!r}, outside the archive (only paths relative to the SSD inside "
                       "the archive are accepted)", file=ssp)
    root = os.path.realpath(base)
    full = os.path.realpath(os.path.join(root, src))
    if os.path.commonpath([root, full]) != root:
        raise FMUError(f"{what} refers to {src!r}, outside the archive (only paths relative to the SSD inside "
                       "the archive are accepted)", file=ssp)
    if not os.path.isfile(full):
        raise FMUError(f"{what} refers to {src!r}, which the archive does not contain", file=ssp)
    return full


def _validate(el: ET.Element, xsd: str, what: str, ssp: str) -> None:
    from lxml import etree
    import fmpy.ssp
    schema = etree.XMLSchema(file=os.path.join(os.path.dirname(fmpy.ssp.__file__), "schema", xsd))
    from .ssp_types import without_lines
    doc = etree.fromstring(ET.tostring(without_lines(el)))
    if not schema.validate(doc):
        errs = "; ".join(f"line {e.line}: {e.message}" for e in list(schema.error_log)[:3])
        raise FMUError(f"{what} does not validate against the SSP 1.0 schema ({xsd}): {errs}", file=ssp)


def _parse_file(path: str, tag: str, what: str, ssp: str) -> ET.Element:
    from . import archive
    size = os.path.getsize(path)
    if size > archive.MAX_XML_BYTES:
        raise FMUError(f"{what}: {os.path.basename(path)} is {size:,} bytes (limit {archive.MAX_XML_BYTES:,})",
                       file=ssp)
    with open(path, "rb") as fh:
        root = archive.parse_xml(fh.read(), ssp, f"{what}: {os.path.basename(path)}")
    if root.tag != tag:
        raise FMUError(f"{what}: {os.path.basename(path)} is not an {tag.split('}')[1]} document", file=ssp)
    return root


def _parameter_set(pset: ET.Element, what: str, ssp: str) -> dict[str, tuple[float, str | None]]:
    _validate(pset, "SystemStructureParameterValues.xsd", what, ssp)
    out = {}
    for p in pset.findall("ssv:Parameters/ssv:Parameter", NS):
        name = p.get("name")
        real, integer, boolean = (p.find(f"ssv:{t}", NS) for t in ("Real", "Integer", "Boolean"))
        try:
            if real is not None:
                out[name] = (float(real.get("value")), real.get("unit") or None)
            elif integer is not None:
                out[name] = (float(int(integer.get("value"))), None)
            elif boolean is not None and boolean.get("value") in ("true", "false", "1", "0"):
                out[name] = (boolean.get("value") in ("true", "1"), None)    # a bool: Boolean variables only
            else:
                kind = p[0].tag.split("}")[-1] if len(p) else "untyped"
                raise FMUError(f"{what}: parameter {name!r} is a {kind} value; only Real, Integer and Boolean "
                               "parameters are supported (String, Enumeration and Binary are not)", file=ssp)
        except (TypeError, ValueError):
            raise FMUError(f"{what}: parameter {name!r} has no valid value", file=ssp) from None
    return out


def _mapping(mapping: ET.Element, base: str, what: str, ssp: str) -> dict[str, tuple[str, float, float]]:
    if mapping.get("type", _MAP) != _MAP:
        raise FMUError(f"{what}: parameter mapping of type {mapping.get('type')!r} is not supported "
                       f"(only {_MAP})", file=ssp)
    if mapping.get("sourceBase", "SSD") != "SSD":
        raise FMUError(f"{what}: a parameter mapping inside the component (sourceBase='component') is not "
                       "supported", file=ssp)
    tag = f"{{{NS['ssm']}}}ParameterMapping"
    if mapping.get("source"):
        pm = _parse_file(resolve_inside(base, mapping.get("source"), f"{what}: parameter mapping", ssp), tag, what, ssp)
    else:
        pm = mapping.find("ssm:ParameterMapping", NS)
        if pm is None:
            raise FMUError(f"{what}: ParameterMapping has neither a source nor an inline ssm:ParameterMapping",
                           file=ssp)
    _validate(pm, "SystemStructureParameterMapping.xsd", what, ssp)
    out = {}
    for e in pm.findall("ssm:MappingEntry", NS):
        factor, offset = 1.0, 0.0
        for t in e:
            kind = t.tag.split("}")[-1]
            if kind == "Annotations":
                continue
            if kind != "LinearTransformation":
                raise FMUError(f"{what}: mapping entry {e.get('source')!r} -> {e.get('target')!r} uses a {kind}; "
                               "only LinearTransformation is supported", file=ssp)
            factor, offset = float(t.get("factor", 1.0)), float(t.get("offset", 0.0))
        out[e.get("source")] = (e.get("target"), factor, offset)
    return out


def binding_values(owner: ET.Element, base: str, ssp: str, where: str) -> dict[str, tuple[float, str | None]]:
    """``{name: (value, unit)}`` bound by the ParameterBindings of one SSD element (a Component or a System).

    Parameters
    ----------
    owner : Element
        The ``ssd:Component`` or ``ssd:System``.
    base : str
        Directory holding the SSD (sources are relative to it).
    ssp : str
        The archive, for messages.
    where : str
        How messages name the element, e.g. ``"component 'v1'"``.
    """
    out: dict[str, tuple[float, str | None]] = {}
    for k, b in enumerate(owner.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS)):
        what = f"parameter binding {k + 1} of {where}"
        if b.get("type", _SET) != _SET:
            raise FMUError(f"{what} is of type {b.get('type')!r}; only {_SET} is supported", file=ssp)
        if b.get("sourceBase", "SSD") != "SSD":
            raise FMUError(f"{what}: a parameter set inside the component (sourceBase='component') is not supported",
                           file=ssp)
        tag = f"{{{NS['ssv']}}}ParameterSet"
        if b.get("source"):
            pset = _parse_file(resolve_inside(base, b.get("source"), what, ssp), tag, what, ssp)
        else:
            values = b.find("ssd:ParameterValues", NS)
            pset = values.find("ssv:ParameterSet", NS) if values is not None else None
            if pset is None:
                raise FMUError(f"{what} has neither a source nor an inline ssv:ParameterSet", file=ssp)
        prefix = b.get("prefix", "")
        values = {prefix + n: v for n, v in _parameter_set(pset, what, ssp).items()}
        m = b.find("ssd:ParameterMapping", NS)
        if m is not None:
            entries = _mapping(m, base, what, ssp)
            mapped = {}
            for n, (val, unit) in values.items():
                if n in entries:
                    target, factor, offset = entries[n]
                    if isinstance(val, bool):     # a Boolean is renamed, never transformed into a number
                        if (factor, offset) != (1.0, 0.0):
                            raise FMUError(f"{what}: parameter {n!r} is a Boolean value; a LinearTransformation "
                                           "cannot apply to it", file=ssp)
                        mapped[target] = (val, unit)
                        continue
                    mapped[target] = (factor * val + offset, unit if factor == 1.0 and offset == 0.0 else None)
                else:
                    mapped[n] = (val, unit)
            values = mapped
        clash = sorted(n for n, (v, _) in values.items() if n in out and out[n][0] != v)
        if clash:
            # SSP tools disagree here: meshflight applies the later binding, libcosim was measured to keep the
            # first one (docs/fmi.md), so the archive means different things in different tools
            warnings.warn(f"{ssp}: {what} sets {', '.join(clash)} again, to another value than an earlier binding "
                          "of the same element; meshflight applies the later value, but libcosim keeps the first: "
                          "edit the earlier binding instead so that every tool agrees", stacklevel=3)
        out.update(values)
    return out
