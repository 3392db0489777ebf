"""Checking a block parameter's value against its declared kind (split from :mod:`.base`).

Every failure is a :class:`~meshflight.components.errors.ParameterError`
naming the parameter and the block; a huge integer or a long value is
described in a short repr (:func:`_short`), never converted to decimal.
:class:`FrozenParams` holds the checked values of a block, read-only.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from meshflight.components.errors import ParameterError
from meshflight.components.limits import limits

def _digits(v: int) -> int:
    """Decimal digits of a big integer, without str() (which refuses over 4300 digits)."""
    v, d = abs(v), int(math.log10(abs(v)))
    while d > 0 and 10 ** d > v:
        d -= 1
    while 10 ** (d + 1) <= v:
        d += 1
    return d + 1


def _short(v: Any, n: int = 60, unprintable=lambda v: type(v).__name__) -> str:
    """A repr of ``v`` of at most ``n`` characters; a huge int is described, never converted to decimal."""
    if isinstance(v, int) and not isinstance(v, bool) and v.bit_length() > 64:
        return f"an integer of {_digits(v)} digits"
    try:
        r = repr(v)
    except (ValueError, RecursionError):
        return unprintable(v)
    return r if len(r) <= n else r[:n - 3] + "..."


def _has_bool(value: Any) -> bool:
    """True if a (nested) list holds a boolean; a boolean is not a number (issue 18)."""
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, (bool, np.bool_)):
            return True
        if isinstance(v, (list, tuple)):
            stack.extend(v)
    return False


def _validate_value(block: str, btype: str, p: Any, value: Any) -> Any:
    """``value`` of parameter ``p`` (a :class:`~.base.Parameter`) of block ``block`` checked against
    ``p.kind`` and the limits (normalized)."""
    where = f"parameter {p.name!r} of block {block!r} ({btype})"

    def finite(x: float) -> float:
        if not math.isfinite(x):
            raise ParameterError(f"{where} must be finite, got {x!r}", block=block, where=("params", p.name))
        return x

    kind = p.kind
    if kind == "any":
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise ParameterError(f"{where} must be true or false, got {value!r}", block=block, where=("params", p.name))
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ParameterError(f"{where} must be a string, got {value!r}", block=block, where=("params", p.name))
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ParameterError(f"{where} must be an integer, got {_short(value)}", block=block,
                                 where=("params", p.name))
        if abs(int(value)) > limits().max_size:  # every integer parameter counts something (a size, steps)
            raise ParameterError(f"{where} = {_short(int(value))} exceeds the limit max_size = {limits().max_size}",
                                 block=block, where=("params", p.name))
        return int(value)
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ParameterError(f"{where} must be a number, got {_short(value)}", block=block,
                                 where=("params", p.name))
        try:
            return finite(float(value))
        except OverflowError:
            raise ParameterError(f"{where} is out of range for a float", block=block,
                                 where=("params", p.name)) from None
    if kind in ("vector", "matrix"):
        if _has_bool(value):
            raise ParameterError(f"{where} must be numeric; booleans are not numbers, got {_short(value)}",
                                 block=block, where=("params", p.name))
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise ParameterError(f"{where} must be a numeric {'list' if kind == 'vector' else 'list of lists'}, "
                                 f"got {_short(value)}", block=block, where=("params", p.name)) from None
        if isinstance(value, (bool, str)) or arr.dtype == object:
            raise ParameterError(f"{where} must be numeric, got {value!r}", block=block, where=("params", p.name))
        if kind == "vector":
            arr = np.atleast_1d(arr)
            if arr.ndim != 1:
                raise ParameterError(f"{where} must be a flat list of numbers, got {value!r}", block=block,
                                     where=("params", p.name))
        else:
            arr = np.atleast_2d(arr)
            if arr.ndim != 2:
                raise ParameterError(f"{where} must be a list of rows, got {value!r}", block=block,
                                     where=("params", p.name))
        if not np.all(np.isfinite(arr)):
            raise ParameterError(f"{where} must be finite, got {_short(value)}", block=block, where=("params", p.name))
        if arr.size > limits().max_size:
            raise ParameterError(f"{where} has {arr.size} entries (limit max_size = {limits().max_size})", block=block,
                                 where=("params", p.name))
        return arr
    raise ParameterError(f"{where} has an unknown kind {kind!r}", block=block, where=("params", p.name))


class FrozenParams(Mapping):
    """A block's parameter values, read-only (a block is a description: nothing changes it after setup).

    A mapping of parameter name to its validated value; numpy arrays are
    stored as read-only copies, so ``block.params["A"][0, 0] = 1`` fails like
    ``block.params["A"] = 1`` does.  Picklable (process sweeps ship blocks).

    Parameters
    ----------
    values : mapping
        Validated values by parameter name (see :func:`_validate_value`).
    """

    __slots__ = ("_values",)

    def __init__(self, values: Mapping[str, Any]):
        frozen = {}
        for k, v in values.items():
            if isinstance(v, np.ndarray) and v.flags.writeable:
                v = v.copy()
                v.flags.writeable = False
            frozen[k] = v
        object.__setattr__(self, "_values", frozen)

    def __getitem__(self, key: str) -> Any:
        return self._values[key]

    def __iter__(self):
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __setattr__(self, key, value):
        raise AttributeError("a block's parameters are read-only; build another block (or a parameter context)")

    def __reduce__(self):
        return (FrozenParams, (self._values,))

    def __repr__(self) -> str:
        return f"FrozenParams({self._values!r})"

    def replaced(self, **changes: Any) -> "FrozenParams":
        """A copy with ``changes`` applied (the values are not validated again)."""
        return FrozenParams({**self._values, **changes})
