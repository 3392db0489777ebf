"""TypeCast: the explicit conversion between signal types that ``connect`` does not make implicitly.

A native block's output is a ``Real``; an FMU's Integer, Boolean or Enumeration input
refuses it at ``connect`` (:mod:`meshflight.components.signal_types`).  Put a
``TypeCast`` between them to say the conversion is meant::

    [[blocks]]
    name = "to_mode"
    type = "TypeCast"
    params = { output_type = "Enumeration", declared_type = "Mode" }

The cast is y = u: it rounds nothing.  A value reaching an FMU must already be
integral and in range, 0/1 for a Boolean, or an item of the enumeration, and is
refused there otherwise (naming the variable and the time).  The other way
(``input_type = "Boolean"``, ``output_type = "Real"``) it passes the 0/1 or the
item value on as a number.  It has no state; its linearization is the identity.
(No rounding option: the master treats a block whose Jacobian is constant as
affine, and ⌊u⌋ has the constant Jacobian 0, so a rounding cast would be
stepped as the constant ⌊0⌋.)
"""
from __future__ import annotations

from meshflight.components.base import Block, Parameter
from meshflight.components.errors import ParameterError
from meshflight.components.signal_types import SIGNAL_TYPES


class TypeCast(Block):
    """Explicit signal-type conversion y = u; see the module docstring.

    Parameters
    ----------
    name : str
    **params
        ``input_type``, ``output_type`` (FMI type names), ``declared_type`` (an
        enumeration's type name, on its enumeration side), ``size``, ``unit``.
    """

    type_name = "TypeCast"
    parameters = (
        Parameter("input_type", "Real", kind="str", doc="type of the input: Real, Float32, Integer, Int8 … "
                  "UInt64, Boolean or Enumeration"),
        Parameter("output_type", "Real", kind="str", doc="type of the output (same names)"),
        Parameter("declared_type", "", kind="str", doc="declared type name of the enumeration side (e.g. Mode)"),
        Parameter("size", 1, kind="int", doc="number of elements"),
        Parameter("unit", "", kind="str", doc="unit of the signal (empty: any)"),
    )

    def setup(self):
        p = self.params
        for key in ("input_type", "output_type"):
            if p[key] not in SIGNAL_TYPES:
                raise ParameterError(f"parameter {key!r} of block {self.name!r} (TypeCast) must be one of "
                                     f"{', '.join(SIGNAL_TYPES)}, got {p[key]!r}", block=self.name,
                                     where=("params", key))
        enum = "Enumeration" in (p["input_type"], p["output_type"])
        if enum and not p["declared_type"]:
            raise ParameterError(f"block {self.name!r} (TypeCast): an Enumeration side needs 'declared_type' (the "
                                 "enumeration's type name, as its FMU declares it)", block=self.name)
        dt = lambda t: p["declared_type"] if t == "Enumeration" else ""  # noqa: E731
        self.declare_input("u", p["size"], p["unit"], signal_type=p["input_type"],
                           declared_type=dt(p["input_type"]))
        self.declare_output("y", p["size"], p["unit"], signal_type=p["output_type"],
                            declared_type=dt(p["output_type"]))

    def output(self, t, xc, xd, u, theta):
        return {"y": u["u"]}
