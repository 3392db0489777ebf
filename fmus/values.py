"""Typed FMU variables: which fmpy getter/setter each FMI type needs, and the checked conversion.

meshflight signals are float64.  An FMU variable of another type is read and
written with its own FMI function (``fmi2SetInteger``, ``fmi3SetFloat32``,
``fmi3SetUInt16``…) and converted on the way, never silently:

* Float32: rounded to the nearest float32; a value outside float32's range
  is an error.
* Integer, Int8 … UInt64, Enumeration: the value must be integral (to
  1e-9·max(1, |v|), the rounding of a computed signal) and inside the type's
  range; an enumeration value must be one of the declared items.  Read back
  exactly (an Int64/UInt64 beyond 2⁵³ cannot be a float64 signal: error).
* Boolean: the value must be 0 or 1; read back as 0.0 / 1.0.
* String, Binary and Clock cannot be signals: :func:`check_signal_type`
  refuses them where they would be connected (inputs and outputs), naming
  the variable; unconnected ones (parameters, locals) are left alone.
"""
from __future__ import annotations

import numpy as np

from meshflight.components.signal_types import FLOAT_TYPES, INT_RANGE

FLOATS = FLOAT_TYPES
NOT_SIGNALS = ("String", "Binary", "Clock")
_F32_MAX = float(np.finfo(np.float32).max)


class ValueTypeError(ValueError):
    """A value that the variable's FMI type cannot hold (the instance adds block, file and time)."""


def check_signal_type(v, role: str) -> None:
    """Refuse a variable that cannot be a signal (String, Binary, Clock) as an input or output."""
    if v.type in NOT_SIGNALS or (v.type not in FLOATS and v.type not in INT_RANGE
                                 and v.type not in ("Boolean", "Enumeration")):
        raise ValueTypeError(f"{role} variable {v.name!r} is of type {v.type}; a {v.type} cannot be a "
                             "meshflight signal (numeric types only: Real/Float64/Float32, integers, Boolean, "
                             "Enumeration)")


def _function(version: int, vtype: str) -> str:
    """The fmpy method suffix for a type: ``Real``, ``Integer``, ``Float32``, ``UInt16``, ``Boolean``…"""
    if version == 2:
        return {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean"}[vtype]
    return "Int64" if vtype == "Enumeration" else vtype


def _enum_values(v) -> set[int] | None:
    dt = getattr(v, "declaredType", None)
    items = getattr(dt, "items", None) if dt is not None else None
    return {int(i.value) for i in items} if items else None


def to_fmi(v, x: float, version: int):
    """Convert one float signal value for variable ``v``; raise :class:`ValueTypeError` if it does not fit.

    Parameters
    ----------
    v : fmpy ModelVariable
    x : float
        The signal value.
    version : {2, 3}
        FMI version (Enumeration values are Integers in FMI 2, Int64 in FMI 3).
    """
    t = v.type
    if t in ("Real", "Float64"):
        return float(x)
    if not np.isfinite(x):
        raise ValueTypeError(f"variable {v.name!r} ({t}) cannot take the value {x!r}")
    if t == "Float32":
        if abs(x) > _F32_MAX:
            raise ValueTypeError(f"variable {v.name!r} (Float32) cannot hold {x!r} (|v| > {_F32_MAX:.4g})")
        return float(np.float32(x))
    k = round(x)
    if t == "Boolean" and (abs(x - k) > 1e-9 or k not in (0, 1)):
        raise ValueTypeError(f"variable {v.name!r} (Boolean) needs 0 or 1, got {x!r}")
    if abs(x - k) > 1e-9 * max(1.0, abs(x)):
        raise ValueTypeError(f"variable {v.name!r} ({t}) needs an integral value, got {x!r}")
    k = int(k)
    if t == "Boolean":
        return bool(k)
    if t == "Enumeration":
        allowed = _enum_values(v)
        if allowed is not None and k not in allowed:
            raise ValueTypeError(f"variable {v.name!r} (Enumeration) has no item {k} (items: "
                                 f"{', '.join(map(str, sorted(allowed)))})")
        return k
    lo, hi = INT_RANGE[t]
    if not lo <= k <= hi:
        raise ValueTypeError(f"variable {v.name!r} ({t}) cannot hold {k} (range {lo} … {hi})")
    return k


def from_fmi(v, value) -> float:
    """A value read from the FMU as a float signal (exactly, or :class:`ValueTypeError`)."""
    if isinstance(value, (bytes, str)):
        raise ValueTypeError(f"variable {v.name!r} returned a {v.type} value")
    f = float(value)
    if v.type in INT_RANGE or v.type == "Enumeration":
        if abs(int(value)) > 2 ** 53:
            raise ValueTypeError(f"variable {v.name!r} ({v.type}) = {int(value)} is beyond 2^53 and cannot be a "
                                 "float64 signal exactly")
    return f


class TypedAccess:
    """Get and set a list of scalar or array variables of mixed FMI types as one float vector.

    Parameters
    ----------
    fmu : fmpy FMU2/FMU3 object
    version : {2, 3}
    variables : list of (ModelVariable, n)
        In vector order; ``n`` is the number of scalars (FMI 3 arrays).
    """

    def __init__(self, fmu, version: int, variables):
        self.version, self.n = version, sum(n for _, n in variables)
        self.groups = []          # (fmpy suffix, [vr], [var], positions, n values, needs conversion)
        by_fn: dict[str, list] = {}
        k = 0
        for v, n in variables:
            by_fn.setdefault(_function(version, v.type), []).append((v, n, k))
            k += n
        for fn, items in by_fn.items():
            pos = np.concatenate([np.arange(k0, k0 + n) for _, n, k0 in items]) if items else np.zeros(0, int)
            vars_flat = [v for v, n, _ in items for _ in range(n)]
            plain = fn in ("Real", "Float64")
            self.groups.append((fn, [v.valueReference for v, _, _ in items], vars_flat, pos, len(pos), plain,
                                getattr(fmu, "set" + fn), getattr(fmu, "get" + fn)))
        self.plain = len(self.groups) == 1 and self.groups[0][5] and np.array_equal(self.groups[0][3],
                                                                                     np.arange(self.n))

    def set(self, x: np.ndarray) -> list:
        """Return the calls ``[(name, thunk)]`` that set ``x`` (conversion errors raise here, before any call)."""
        calls = []
        for fn, vrs, vs, pos, _, plain, setter, _g in self.groups:
            vals = x[pos].tolist() if plain else [to_fmi(v, xi, self.version) for v, xi in zip(vs, x[pos].tolist())]
            calls.append((f"Set{fn}", (lambda s=setter, r=vrs, a=vals: s(r, a))))
        return calls

    def get(self, call) -> np.ndarray:
        """Read every group through ``call(name, thunk)`` (the instance's error wrapper) into one vector."""
        out = np.zeros(self.n)
        for fn, vrs, vs, pos, nv, plain, _s, getter in self.groups:
            vals = call(f"Get{fn}", (lambda g=getter, r=vrs: g(r)) if self.version == 2
                        else (lambda g=getter, r=vrs, m=nv: g(r, m)))
            out[pos] = vals if plain else [from_fmi(v, a) for v, a in zip(vs, vals)]
        return out


def start_value(v) -> float:
    """A variable's declared start value as a float signal (Boolean ``"true"``/``"false"`` → 1/0; none → 0).

    An FMI 3 array's start (several numbers) gives its first element.
    """
    s = v.start
    if s is None:
        return 0.0
    if isinstance(s, str):
        first = s.split()[0] if s.split() else "0"
        if first.lower() in ("true", "false"):
            return 1.0 if first.lower() == "true" else 0.0
        try:
            return float(first)
        except ValueError:
            raise ValueTypeError(f"variable {v.name!r} ({v.type}) has a start value {s!r} that is not a "
                                 "number") from None
    return float(s)


def element_units(unit: str, size: int) -> list[str]:
    """Per-element units of a port or state: meshflight writes a vector's units as ``"ft,ft,ft,rad"``.

    A unit with exactly ``size`` comma-separated parts gives one per element; any other unit is every
    element's.  (An FMU variable is a scalar: ``"ft,ft,ft,rad"`` is not a unit an importer knows.)
    """
    parts = [u.strip() for u in (unit or "").split(",")]
    return parts if size > 1 and len(parts) == size else [unit or ""] * size
