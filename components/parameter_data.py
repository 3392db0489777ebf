"""Which of a block's parameters are data (inputs of its compiled functions) and which are structure.

A block's compiled casadi functions (:mod:`.compiled`) take its *data
parameters* as an input vector ``p``; everything else that shapes the
functions is its *structure*, the key of the compile cache
(:meth:`Block.structure <meshflight.components.base.Block.structure>`):

* **data**: parameters of kind ``float``, not initial conditions, with a
  nonzero value, that the dynamics read symbolically — LagVehicle's τ and
  leak, a channel's loss probabilities, a source's times and amplitudes, a
  controller's gain (λ of §3.5), the UAV controller's ``K_*``; and the
  nonzero elements of the vector parameters a block type declares with
  :func:`vector_data` — TransferFunction's and DiagonalTransferFunction's
  ``num``/``den``, whose realization is written in them symbolically (one
  entry ``num[i]`` of ``p`` per element).  Blocks that differ only in these
  share one set.
* **structure**: the type; whether the block reads a channel's mode; every
  parameter of another kind (sizes, matrices such as a DiscreteStateSpace's
  A or a TransferFunctionMatrix's entries, strings, flags), shown in the key
  by its value; of a :func:`vector_data` vector, its length and its zero
  elements (a transfer function's order and feedthrough); a float whose value
  is exactly 0 (casadi folds ``0·x`` away, so keeping the constant keeps the
  dependence pattern and every number as it was); a float the dynamics branch
  on in Python (tried as a symbol, it raises); and what ``setup`` derived from
  the parameters (ports, states, matrices stored on the block), by a
  fingerprint of the block's attributes — so a parameter folded into such a
  matrix is structural in effect, whatever its kind.

Initial-condition parameters are neither: they do not enter the functions.
The master's sample time T is no block parameter: no block is constructed
with it, and it enters only the discretization (:mod:`meshflight.solvers.cosim`
groups, the linearizer's held step, FMU export), which read
``diagram.sample_time``; a diagram at another T shares its blocks
(:func:`meshflight.topologies.rebuild.with_sample_time`).
"""
from __future__ import annotations

import numpy as np

from .compiled import CompileCache, element_of, symbolic_dynamics

__all__ = ["check_vector_data", "compile_data", "data_parameters", "fingerprint", "structure_key", "vector_data",
           "vector_data_of"]

#: block attributes that are not products of setup (or not of the dynamics)
_NOT_STRUCTURE = frozenset({"name", "_params", "_compiled", "mode_of", "_x0c", "_x0d"})

#: data-capable parameters by (type, structural values, candidates, fingerprint)
_CAPABLE = CompileCache(maxsize=512)


#: per type: may its instances stand for themselves in a key (hashable, compared by value)?
_BY_VALUE: dict[type, bool] = {}


def _by_value(t: type) -> bool:
    ok = _BY_VALUE.get(t)
    if ok is None:
        ok = _BY_VALUE[t] = t.__hash__ is not None and t.__eq__ is not object.__eq__
    return ok


def _frozen(v):
    """A hashable, exact description of a setup product (unknown objects: their identity, never shared)."""
    if isinstance(v, dict):
        return ("dict",) + tuple((k, _frozen(x)) for k, x in v.items())
    if isinstance(v, np.ndarray):
        return ("ndarray", v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, (list, tuple)):
        return (type(v).__name__,) + tuple(_frozen(x) for x in v)
    if isinstance(v, float):
        return ("float", repr(v))
    if v is None or isinstance(v, (bool, int, str, complex, np.generic)):
        return v
    if _by_value(type(v)):
        try:
            hash(v)
            return v
        except TypeError:                  # a dataclass holding a list, say
            pass
    return ("id", id(v))


def fingerprint(block) -> tuple:
    """What ``setup`` stored on ``block`` (ports, states, derived matrices), hashable and exact.

    Parameters
    ----------
    block : Block

    Returns
    -------
    tuple
    """
    return tuple((k, _frozen(v)) for k, v in sorted(vars(block).items()) if k not in _NOT_STRUCTURE)


#: per block type: (its vector parameters read element by element, the check of their values)
_VECTOR_DATA: dict[type, tuple[tuple[str, ...], object]] = {}


def vector_data(*names: str, check=None):
    """Class decorator: the block type reads its vector parameters ``names`` element by element as data.

    Each element with a nonzero value is an entry ``name[i]`` of ``p``; the
    length and which elements are 0 stay structure (they fix the order and
    the dependence pattern), so a sweep over the values of a fixed-order
    transfer function compiles nothing.  ``check(block, values)`` raises a
    :class:`~meshflight.components.errors.ParameterError` for values the
    block's ``setup`` would refuse; a context runs it on every change.

    Parameters
    ----------
    *names : str
        Vector parameters of the block type (kind ``vector``).
    check : callable, optional
        ``check(block, values)`` with ``values`` the block's parameter mapping.

    Returns
    -------
    callable
        The decorator (it returns the class unchanged).
    """
    def mark(cls):
        _VECTOR_DATA[cls] = (tuple(names), check)
        return cls
    return mark


def vector_data_of(block) -> tuple[str, ...]:
    """The vector parameters ``block``'s type reads element by element (:func:`vector_data`), or ()."""
    for cls in type(block).__mro__:
        if cls in _VECTOR_DATA:
            return _VECTOR_DATA[cls][0]
    return ()


def check_vector_data(block, values) -> None:
    """Run the check its type declared (:func:`vector_data`) on ``values`` for ``block``.

    Raises
    ------
    ParameterError
        As the check (the values ``setup`` would refuse).
    """
    for cls in type(block).__mro__:
        if cls in _VECTOR_DATA:
            check = _VECTOR_DATA[cls][1]
            if check is not None:
                check(block, values)
            return


def _candidates(block) -> list[str]:
    out = [p.name for p in block.parameters
           if p.kind == "float" and not p.initial and isinstance(block.params.get(p.name), float)]
    for name in vector_data_of(block):
        v = block.params.get(name)
        if isinstance(v, np.ndarray) and v.ndim == 1 and v.dtype.kind == "f":
            out.extend(f"{name}[{i}]" for i in range(v.size))
    return out


def _value(block, entry: str):
    name, i = element_of(entry)
    v = block.params[name]
    return v if i is None else v[i]


def _builds(block, names) -> bool:
    try:
        symbolic_dynamics(block, tuple(names))
        return True
    except Exception:  # noqa: BLE001 - a block may branch on a parameter's value in Python: keep it numeric
        return False


def _trial(block, names: list[str]) -> tuple[str, ...]:
    """The candidates the dynamics accept as symbols (a branch on a value raises for that one)."""
    if not names or _builds(block, names):
        return tuple(names)
    symbolic_dynamics(block, ())            # a block that fails with numbers too: its own error, raised
    ok = tuple(n for n in names if _builds(block, [n]))
    return ok if _builds(block, ok) else ()


def _structural_values(block, skip) -> tuple:
    items = []
    vectors = set(vector_data_of(block))
    for p in block.parameters:
        if p.initial or p.name in skip:
            continue
        v = block.params[p.name]
        if p.name in vectors and isinstance(v, np.ndarray) and v.ndim == 1:
            # element entries are data: their positions (None) and the other elements' values are structure
            items.append((p.name, tuple(None if f"{p.name}[{i}]" in skip else repr(float(x))
                                        for i, x in enumerate(v))))
            continue
        items.append((p.name, repr(v.tolist()) if isinstance(v, np.ndarray) else repr(v)))
    return tuple(items)


def data_parameters(block, _fingerprint: tuple | None = None) -> tuple[str, ...]:
    """The float parameters of ``block`` its dynamics read as symbols, whatever their values.

    Parameters
    ----------
    block : Block

    Returns
    -------
    tuple of str
        In declaration order (FMU export makes the ones the dynamics depend on tunable).
    """
    cand = _candidates(block)
    fp = fingerprint(block) if _fingerprint is None else _fingerprint
    key = (type(block), block.mode_of is not None, _structural_values(block, set(cand)), tuple(cand), fp)
    return _CAPABLE.get(key, lambda: _trial(block, cand))


def compile_data(block, _fingerprint: tuple | None = None) -> tuple[str, ...]:
    """The entries of ``block``'s parameter vector ``p``: its data parameters with a nonzero value."""
    return tuple(n for n in data_parameters(block, _fingerprint) if _value(block, n) != 0.0)


def structure_key(block) -> tuple[tuple, tuple[str, ...]]:
    """``(key, data)``: the compile-cache key of ``block`` and the names of its parameter vector.

    Parameters
    ----------
    block : Block

    Returns
    -------
    tuple
        The key (type, mode flag, structural parameter values, data names,
        setup fingerprint) and the data names in ``p``'s order.
    """
    fp = fingerprint(block)
    data = compile_data(block, fp)
    key = (type(block), block.mode_of is not None, _structural_values(block, set(data)), data, fp)
    return key, data
