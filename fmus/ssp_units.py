"""Units of SSP connections: compatible units are converted, incompatible ones refused.

A connection joins an output in one unit to an input in another (``ft`` → ``m``,
``km/h`` → ``m/s``, ``deg`` → ``rad``).  Each unit is resolved to its SI base-unit
exponents (kg, m, s, A, K, mol, cd, rad) with a factor and an offset, as SSP 1.0's
``ssc:Unit``/``ssc:BaseUnit`` and FMI's ``UnitDefinitions`` define them: the value in
SI is ``factor · value + offset``.  Where a unit is defined, in this order:

1. the ``UnitDefinitions`` of the FMU behind the port (an FmuBlock's model description;
   a ``<Unit>`` without ``<BaseUnit>`` defines nothing);
2. the SSD's own ``ssd:Units``;
3. meshflight's SI names (:func:`base_unit`: ``m``, ``s``, ``kg``, ``N``, ``m/s2`` …, factor 1).

An FMU and the SSD that define one unit name differently are refused (both
definitions named).  Two units with the same exponents convert exactly by
``y = (f_a / f_b) · x + (o_a − o_b) / f_b``; different exponents, or a unit defined
nowhere, are refused with one error naming the SSD file and line, the connection
and both units.  Units that are equal as written are never looked up.  Parameter bindings given
in another unit than their variable's are converted by the same rules (:func:`binding_value`), and a
connector may declare another unit than its FMU variable's when they convert
(:func:`check_connector_unit`).  :func:`export_definition` gives the ``BaseUnit`` meshflight writes for
the units of its own FMUs and SSDs (scaled ones such as ``ft`` with their factor).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .ssp_types import parse_with_lines, ssp_error

SI = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
_SSC = "{http://ssp-standard.org/SSP1/SystemStructureCommon}"
_BASE = {"m": {"m": 1}, "s": {"s": 1}, "kg": {"kg": 1}, "A": {"A": 1}, "K": {"K": 1}, "mol": {"mol": 1},
         "cd": {"cd": 1}, "rad": {"rad": 1}, "N": {"kg": 1, "m": 1, "s": -2}, "Hz": {"s": -1},
         "W": {"kg": 1, "m": 2, "s": -3}, "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "1": {}}


#: scaled units meshflight's blocks declare (the thesis' UAVs are in feet) or that are common in SSP files:
#: name -> (SI exponents, factor); they are *written* with their definition (:func:`export_definition`) but
#: not assumed when reading a unit nobody defined (an importer must be told what ``ft`` is)
_SCALED = {"ft": ({"m": 1}, 0.3048), "in": ({"m": 1}, 0.0254), "km": ({"m": 1}, 1000.0),
           "cm": ({"m": 1}, 0.01), "mm": ({"m": 1}, 0.001), "ms": ({"s": 1}, 0.001),
           "min": ({"s": 1}, 60.0), "h": ({"s": 1}, 3600.0), "g": ({"kg": 1}, 0.001),
           "deg": ({"rad": 1}, math.pi / 180.0)}
#: units with an offset, only on their own: name -> (SI exponents, factor, offset)
_AFFINE = {"degC": ({"K": 1}, 1.0, 273.15), "degF": ({"K": 1}, 5.0 / 9.0, 273.15 - 32.0 * 5.0 / 9.0)}


def _parse(unit: str, table: dict) -> tuple[dict[str, int], float] | None:
    """SI exponents and factor of a product/quotient of the names in ``table`` (name -> (exponents, factor))."""
    if not unit:
        return None
    num, *den = unit.replace(" ", "").split("/")
    out: dict[str, int] = {}
    factor = 1.0
    for sign, part in [(1, num)] + [(-1, d) for d in den]:
        for tok in re.split(r"[*.]", part):
            m = re.fullmatch(r"([A-Za-z]+|1)(-?\d+)?", tok)
            if not m or m.group(1) not in table:
                return None
            k = int(m.group(2) or 1) * sign
            exps, f = table[m.group(1)]
            factor *= f ** k
            for b, e in exps.items():
                out[b] = out.get(b, 0) + e * k
    return {b: e for b, e in out.items() if e}, factor


def base_unit(unit: str) -> dict[str, int] | None:
    """SI exponents of a unit string such as ``m/s2`` or ``kg*m/s2``; None if unknown.

    Parameters
    ----------
    unit : str

    Returns
    -------
    dict or None
        ``{base unit: exponent}`` without zero exponents.
    """
    parsed = _parse(unit, {k: (v, 1.0) for k, v in _BASE.items()})
    return None if parsed is None else parsed[0]


def export_definition(unit: str) -> dict[str, str] | None:
    """The ``BaseUnit`` attributes meshflight writes for ``unit`` (FMI ``UnitDefinitions``, SSP ``ssc:BaseUnit``).

    SI names (:func:`base_unit`) have factor 1; scaled names (``ft`` = 0.3048 m, ``deg`` = π/180 rad,
    ``km/h`` …) carry their factor, ``degC`` / ``degF`` their offset, so another tool, or meshflight's own
    import (:class:`UnitTable`), can convert them.

    Parameters
    ----------
    unit : str
        ``"m/s2"``, ``"ft/s"``, ``"1/s"``, ``"degC"`` …

    Returns
    -------
    dict or None
        ``{"m": "1", "s": "-2", "factor": "0.3048"}`` style attributes (zero exponents, factor 1 and
        offset 0 left out); None for a unit meshflight does not know (written without a BaseUnit).
    """
    if unit in _AFFINE:
        exps, factor, offset = _AFFINE[unit]
    else:
        table = {k: (v, 1.0) for k, v in _BASE.items()}
        table.update(_SCALED)
        parsed = _parse(unit, table)
        if parsed is None:
            return None
        (exps, factor), offset = parsed, 0.0
    attrs = {b: str(exps[b]) for b in SI if exps.get(b)}
    if not math.isclose(factor, 1.0, rel_tol=1e-15):
        attrs["factor"] = repr(factor)
    if offset:
        attrs["offset"] = repr(offset)
    return attrs


def same_unit(a: str, b: str) -> bool:
    """Whether two unit strings are the same as written (spaces, ``^`` and ``**`` ignored), or one is empty."""
    norm = lambda u: u.replace(" ", "").replace("^", "").replace("**", "")  # noqa: E731
    return not a or not b or norm(a) == norm(b)


@dataclass(frozen=True)
class UnitDef:
    """One unit: SI exponents (in the order of :data:`SI`), factor and offset, and where it was defined.

    Attributes
    ----------
    name : str
    exponents : tuple of int
    factor, offset : float
        SI value = factor · value + offset.
    source : str
        ``"the FMU x.fmu"``, ``"the SSD (line 7)"`` or ``"meshflight's SI units"``.
    """

    name: str
    exponents: tuple
    factor: float = 1.0
    offset: float = 0.0
    source: str = ""

    def describe(self) -> str:
        """``m·s-2 × 0.3048 + 0`` style text of the definition (for messages)."""
        dims = "·".join(f"{b}{'' if e == 1 else e}" for b, e in zip(SI, self.exponents) if e) or "1"
        extra = (f" × {self.factor:g}" if self.factor != 1.0 else "") + (f" + {self.offset:g}" if self.offset else "")
        return f"{dims}{extra}"


def _from_attrs(name: str, attrs, source: str) -> UnitDef:
    get = lambda k, d: attrs.get(k, d) if isinstance(attrs, dict) else getattr(attrs, k, d)  # noqa: E731
    return UnitDef(name, tuple(int(get(b, 0) or 0) for b in SI), float(get("factor", 1.0) or 1.0),
                   float(get("offset", 0.0) or 0.0), source)


def ssd_units(ssp: str) -> dict[str, UnitDef]:
    """The ``ssd:Units`` of an ``.ssd`` file or of an archive's ``SystemStructure.ssd``, by name.

    Parameters
    ----------
    ssp : str
        The ``.ssd`` or ``.ssp`` (already checked by the loader).

    Returns
    -------
    dict
    """
    from . import archive
    if ssp.lower().endswith(".ssd"):
        with open(ssp, "rb") as fh:
            text = fh.read()
    else:
        text = archive.read_member(ssp, "SystemStructure.ssd")
    root = parse_with_lines(text)
    from .ssp_types import LINE
    out = {}
    for u in root.findall(f"{_SSD}Units/{_SSC}Unit"):
        base = u.find(f"{_SSC}BaseUnit")
        attrs = {k: v for k, v in (base.attrib if base is not None else {}).items() if k != LINE}
        out[u.get("name")] = _from_attrs(u.get("name"), attrs, f"the SSD (line {u.get(LINE)})")
    return out


class UnitTable:
    """Unit definitions for the connections of one SSD (see the module docstring).

    Parameters
    ----------
    d : Diagram
        Its blocks (FmuBlocks bring their FMU's ``UnitDefinitions``).
    ssp : str
        The ``.ssd`` / ``.ssp``, for its ``ssd:Units`` and for messages.
    """

    def __init__(self, d, ssp: str):
        self.d, self.ssp = d, ssp
        self._ssd: dict[str, UnitDef] | None = None

    def _fmu_unit(self, block, unit: str) -> UnitDef | None:
        """``unit`` as the FMU of ``block`` (a block name, or an FmuInfo) defines it, or None."""
        info = block if hasattr(block, "md") else getattr(self.d.blocks.get(block), "info", None)
        md = getattr(info, "md", None)
        for u in getattr(md, "unitDefinitions", None) or []:
            if u.name == unit and u.baseUnit is not None:
                import os
                return _from_attrs(unit, u.baseUnit, f"the FMU {os.path.basename(info.path)}")
        return None

    def resolve(self, block, unit: str, err) -> UnitDef | None:
        """The definition of ``unit`` on a port of ``block`` (its name, or its FMU's FmuInfo); None if defined
        nowhere.  ``err(message)`` makes the error for an FMU and the SSD that define it differently."""
        if self._ssd is None:
            self._ssd = ssd_units(self.ssp)
        fmu, ssd = self._fmu_unit(block, unit), self._ssd.get(unit)
        if fmu is not None and ssd is not None and (
                fmu.exponents != ssd.exponents or not math.isclose(fmu.factor, ssd.factor, rel_tol=1e-12)
                or not math.isclose(fmu.offset, ssd.offset, rel_tol=1e-12, abs_tol=1e-15)):
            raise err(f"unit {unit!r} is defined as {fmu.describe()} by {fmu.source} but as {ssd.describe()} "
                      f"by {ssd.source}")
        if fmu is not None or ssd is not None:
            return fmu or ssd
        exps = base_unit(unit)
        return None if exps is None else UnitDef(unit, tuple(exps.get(b, 0) for b in SI), 1.0, 0.0,
                                                  "meshflight's SI units")

    def conversion(self, src: tuple[str, str, str], dst: tuple[str, str, str], element) -> tuple[float, float]:
        """``(k, b)`` with ``value in dst's unit = k · value in src's unit + b``; ``(1, 0)`` for equal units.

        Parameters
        ----------
        src, dst : tuple of str
            ``(block, port label, unit)`` of the output and of the input (``("a", "a.y", "ft")``).
        element : Element
            The ssd:Connection, for the line.

        Raises
        ------
        FMUError
            Incompatible units (different SI exponents), a unit defined nowhere, or conflicting definitions.
        """
        (sb, sl, su), (db, dl, du) = src, dst
        if same_unit(su, du):
            return 1.0, 0.0
        what = f"mismatched units connecting {sl} ({su}) to {dl} ({du})"
        err = lambda msg: ssp_error(f"{what}: {msg}", self.ssp, element, block=db)  # noqa: E731
        a, b = self.resolve(sb, su, err), self.resolve(db, du, err)
        for unit, ud in ((su, a), (du, b)):
            if ud is None:
                raise err(f"{unit!r} is defined neither by the FMU nor in the SSD's Units (an ssc:Unit with a "
                          "BaseUnit), so it cannot be converted")
        if a.exponents != b.exponents:
            raise err(f"{su!r} is {a.describe()} and {du!r} is {b.describe()}; their SI base units differ, so "
                      "they do not convert")
        return a.factor / b.factor, (a.offset - b.offset) / b.factor


def binding_value(value: float, unit: str, var_unit: str, info, ssp: str, what: str) -> float:
    """A parameter binding's value given in ``unit``, in its variable's ``var_unit`` (same rules as connections).

    Parameters
    ----------
    value : float
    unit, var_unit : str
        The binding's and the variable's unit.
    info : FmuInfo
        The component's FMU (its ``UnitDefinitions``).
    ssp : str
        The ``.ssd`` / ``.ssp`` (its ``ssd:Units``; the file of errors).
    what : str
        ``"component 'a': parameter binding 'tau'"``, for messages.

    Raises
    ------
    FMUError
        Units that do not convert (named), a unit defined nowhere, conflicting definitions.
    """
    if same_unit(unit, var_unit):
        return value
    from meshflight.components.errors import FMUError
    table = UnitTable(None, ssp)
    head = f"{what} is given in {unit!r} but the variable is in {var_unit!r}"
    err = lambda msg: FMUError(f"{head}: {msg}", file=ssp)  # noqa: E731
    a, b = table.resolve(info, unit, err), table.resolve(info, var_unit, err)
    for u, ud in ((unit, a), (var_unit, b)):
        if ud is None:
            raise err(f"{u!r} is defined neither by the FMU nor in the SSD's Units, so it cannot be converted")
    if a.exponents != b.exponents:
        raise err(f"{unit!r} is {a.describe()} and {var_unit!r} is {b.describe()}; their SI base units differ")
    return (a.factor * value + a.offset - b.offset) / b.factor


def check_connector_unit(unit: str, vunit: str, info, ssp: str, err) -> None:
    """A connector in another unit than its variable's must convert to it (SSP 1.0 converts between them).

    The values then travel in the connector's unit, and a connection converts from one connector's unit to
    the other's: composed, that is the conversion between the two variables' own units, which is what the
    connection applies (:mod:`.ssp_units`).  So a compatible connector unit changes no value; one that does
    not convert (other SI base units, or defined nowhere) is refused here, at the connector.

    Parameters
    ----------
    unit, vunit : str
        The connector's and its FMU variable's unit.
    info : FmuInfo
        The component's FMU (its ``UnitDefinitions``).
    ssp : str
        The ``.ssd`` / ``.ssp`` (its ``ssd:Units``).
    err : callable
        ``err(message) -> FMUError`` at the connector's line.

    Raises
    ------
    FMUError
        Units that do not convert, or a unit defined nowhere.
    """
    if same_unit(unit, vunit):
        return
    table = UnitTable(None, ssp)
    a, b = table.resolve(info, unit, err), table.resolve(info, vunit, err)
    head = f"unit {unit!r}, but the FMU variable is in {vunit!r}"
    for u, ud in ((unit, a), (vunit, b)):
        if ud is None:
            raise err(f"{head}, and {u!r} is defined neither by the FMU nor in the SSD's Units (an ssc:Unit with "
                      "a BaseUnit), so it cannot be converted")
    if a.exponents != b.exponents:
        raise err(f"{head}: {unit!r} is {a.describe()} and {vunit!r} is {b.describe()}; their SI base units "
                  "differ, so they do not convert")
