"""Signal types of ports, and which connections between them keep values right.

Every native block's ports carry ``Real`` (float64) values.  An FMU's ports carry
the types its variables declare — FMI 2 ``Real``, ``Integer``, ``Boolean``,
``Enumeration``; FMI 3 ``Float64``, ``Float32``, ``Int8`` … ``UInt64``, ``Boolean``,
``Enumeration`` — and :meth:`meshflight.topologies.diagram.Diagram.connect` checks
them element by element with :func:`connection_problem`.  The rules follow what
the standards connect without a conversion block:

* **same class, any width** — a float to a float (SSP 1.0 has one ``Real``
  connector type for FMI 3's Float64 and Float32), an integer to an integer
  (one ``Integer`` type for Int8 … UInt64): allowed.  A value that the
  narrower type cannot hold is refused when it is set, never wrapped; a
  Float64 reaching a Float32 is rounded to the nearest float32 (documented in
  docs/fmi.md).
* **integer to float** — allowed: exact below 2⁵³ (beyond it the read is
  refused); Modelica converts Integer to Real implicitly (Modelica 3.6,
  §10.6.13), and so does SSP's Real connector.
* **Boolean to Boolean** — allowed.
* **Enumeration to Enumeration** — allowed only for the same declared type
  (same name, and the same items when both sides list them).
* **everything else is refused**: a float into an integer, Boolean or
  enumeration (it would have to be rounded or thresholded), a Boolean or an
  enumeration into a number or into each other (Modelica needs
  ``BooleanToReal`` / ``Integer(e)`` for these; there is no implicit
  conversion).  Convert explicitly with a ``TypeCast`` block
  (:mod:`meshflight.fmus.typecast`), whose values are still checked where they
  land.
"""
from __future__ import annotations

FLOAT_TYPES = ("Real", "Float64", "Float32")
INT_RANGE = {
    "Integer": (-2 ** 31, 2 ** 31 - 1),
    "Int8": (-2 ** 7, 2 ** 7 - 1), "UInt8": (0, 2 ** 8 - 1),
    "Int16": (-2 ** 15, 2 ** 15 - 1), "UInt16": (0, 2 ** 16 - 1),
    "Int32": (-2 ** 31, 2 ** 31 - 1), "UInt32": (0, 2 ** 32 - 1),
    "Int64": (-2 ** 63, 2 ** 63 - 1), "UInt64": (0, 2 ** 64 - 1),
}
SIGNAL_TYPES = FLOAT_TYPES + tuple(INT_RANGE) + ("Boolean", "Enumeration")


def type_class(t: str) -> str:
    """``"float"``, ``"integer"``, ``"boolean"`` or ``"enumeration"`` of an FMI type name."""
    if t in FLOAT_TYPES:
        return "float"
    if t in INT_RANGE:
        return "integer"
    if t in ("Boolean", "Enumeration"):
        return t.lower()
    raise ValueError(f"{t!r} is not a signal type (types: {', '.join(SIGNAL_TYPES)})")


def element_types(port) -> list[tuple[str, str]]:
    """``(type, declared type)`` of every element of a port (a uniform port stores one of each)."""
    n = port.size
    ts = port.signal_type if isinstance(port.signal_type, tuple) else (port.signal_type,) * n
    ds = port.declared_type if isinstance(port.declared_type, tuple) else (port.declared_type,) * n
    return list(zip(ts, ds))


def _label(t: str, declared: str) -> str:
    return f"Enumeration {declared}" if t == "Enumeration" and declared else t


def _a(word: str) -> str:
    return ("an " if word[:1] in "AEIOU" else "a ") + word


def port_type_label(port) -> str:
    """The type of a port in messages: ``Integer``, ``Enumeration Mode(slow=1, mid=2)``, ``Integer,Real``."""
    labels = [_label(t, d) for t, d in element_types(port)]
    return labels[0] if len(set(labels)) == 1 else ",".join(labels)


def _enum_parts(declared: str) -> tuple[str, str | None]:
    name, _, items = declared.partition("(")
    return name.strip(), (items.rstrip(")").replace(" ", "") if items else None)


def element_problem(src: tuple[str, str], dst: tuple[str, str]) -> str | None:
    """Why a value of type ``src`` cannot feed an input of type ``dst`` (None when it can).

    Parameters
    ----------
    src, dst : tuple of str
        ``(type, declared type)`` of the output element and of the input element.

    Returns
    -------
    str or None
    """
    (st, sd), (dt, dd) = src, dst
    sc, dc = type_class(st), type_class(dt)
    if sc == dc == "enumeration":
        (sn, si), (dn, di) = _enum_parts(sd), _enum_parts(dd)
        if sn != dn:
            return (f"an enumeration of type {sn or '(undeclared)'} cannot feed one of type {dn or '(undeclared)'}; "
                    "enumerations connect only to the same declared type")
        if si is not None and di is not None and si != di:
            return (f"the two declarations of enumeration {sn} differ ({sd} and {dd}); the same item values would "
                    "mean different things")
        return None
    if sc == dc or (sc == "integer" and dc == "float"):
        return None
    why = {"float": "it would have to be rounded or thresholded", "boolean": "a Boolean is not a number",
           "enumeration": "an enumeration item is not a number"}.get(sc, "there is no implicit conversion")
    return (f"{_a(_label(st, sd))} value cannot feed {_a(_label(dt, dd))} input ({why}; convert explicitly with a "
            "TypeCast block)")


def connection_problem(out, inp) -> str | None:
    """Why output port ``out`` cannot feed input port ``inp`` element by element (None when it can).

    Parameters
    ----------
    out, inp : Port
        Of equal size.

    Returns
    -------
    str or None
        The first problem, naming the element of a vector port.
    """
    pairs = list(zip(element_types(out), element_types(inp)))
    for k, (s, d) in enumerate(pairs):
        if s == d:
            continue
        why = element_problem(s, d)
        if why is not None:
            return why if len(pairs) == 1 else f"element {k + 1}: {why}"
    return None


__all__ = ["FLOAT_TYPES", "INT_RANGE", "SIGNAL_TYPES", "type_class", "element_types", "port_type_label",
           "element_problem", "connection_problem"]
