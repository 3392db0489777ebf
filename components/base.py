"""The block framework: ports, parameters, states and symbolic dynamics.

A :class:`Block` declares its ports, parameters and states in :meth:`Block.setup`
and writes its dynamics once, in casadi symbols:

* continuous states   ``xc' = derivatives(t, xc, xd, u, theta)``
* discrete states     ``xd+ = update(t, xc, xd, u, theta)`` (at the diagram's step)
* outputs             ``y   = output(t, xc, xd, u, theta)``

``u`` is a dict of input vectors by port name and ``theta`` the mode of the
block (only channels have one).  A block holds no run-time values: states and
inputs live in the simulation, so the same block is evaluated numerically,
symbolically (for exact Jacobians) and as generated C code (FMU export).  Its
parameter values are read-only after construction (:class:`FrozenParams`); the
dynamics read them from ``self.params``, which evaluation rebinds without
changing the block (:meth:`Block.bound`): compiling binds the data parameters
to casadi symbols, so the compiled functions take them as an input and blocks
of one structure share them (:mod:`.parameter_data`).

Direct feedthrough is declared per output (default: every input, the
conservative choice) and refined by the symbolic dependence of the output
expression, so an output that provably does not read an input never closes an
algebraic loop.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, ClassVar, Iterable, Sequence

import casadi as ca
import numpy as np

from meshflight.components.errors import ParameterError, MeshflightError
from meshflight.components.limits import limits
from meshflight.components.signal_types import port_type_label
from meshflight.components.values import FrozenParams, _short, _validate_value  # noqa: F401  (_short: schema)

REGISTRY: dict[str, type["Block"]] = {}


def register(cls: type["Block"]) -> type["Block"]:
    """Class decorator: make ``cls`` available to topology files by its name."""
    name = cls.__dict__.get("type_name") or cls.__name__
    cls.type_name = name
    REGISTRY[name] = cls
    return cls


def block_type(name: str) -> type["Block"]:
    """Return the registered block class called ``name``.

    Parameters
    ----------
    name : str
        The topology ``type`` (the class name).

    Returns
    -------
    type

    Raises
    ------
    MeshflightError
        If no block type of that name is registered.
    """
    try:
        return REGISTRY[name]
    except KeyError:
        known = ", ".join(sorted(REGISTRY))
        raise MeshflightError(f"unknown block type {name!r} (known types: {known})") from None


@dataclass(frozen=True)
class Port:
    """A typed port of a block.

    Attributes
    ----------
    name : str
        Port name, unique within its block and direction.
    size : int
        Number of scalar signals.
    unit : str
        Unit string, e.g. ``"m"``, ``"m/s2"``, ``"1"`` (dimensionless).
    direction : {"in", "out"}
    feedthrough : tuple of str or None
        For outputs: the inputs the output may depend on directly; ``None``
        means all inputs (the conservative default).
    optional : bool
        For inputs: may stay unconnected, then it reads ``default``.
    default : float
        Value of an unconnected optional input.
    signal_type, declared_type : str or tuple of str
        FMI type (``"Real"`` for native blocks; an FMU's ``Integer``, ``Float32`` …) and an enumeration's
        declared type (``"Mode(slow=1, mid=2)"``), per element when they differ (see signal_types).
    """

    name: str
    size: int
    unit: str
    direction: str
    feedthrough: tuple[str, ...] | None = None
    optional: bool = False
    default: float = 0.0
    signal_type: str | tuple[str, ...] = "Real"
    declared_type: str | tuple[str, ...] = ""


@dataclass(frozen=True)
class Parameter:
    """A declared block parameter.

    Attributes
    ----------
    name : str
    default : Any
        Default value; ``REQUIRED`` if the parameter must be given.
    unit : str
    kind : {"float", "int", "bool", "str", "vector", "matrix", "any"}
        Type used to validate values from topology files.
    doc : str
        One line for the topology reference.
    initial : bool
        True for initial-condition parameters: they do not change the
        dynamics, so blocks differing only in them are batched together.
    """

    name: str
    default: Any
    unit: str = "1"
    kind: str = "float"
    doc: str = ""
    initial: bool = False


REQUIRED = object()


@dataclass(frozen=True)
class State:
    """A named slice of a block's continuous or discrete state vector.

    Attributes
    ----------
    name : str
    size : int
    offset : int
        Position of the slice in the block's state vector.
    unit : str
    """

    name: str
    size: int
    offset: int
    unit: str = "1"


def describe_port(block: "Block", port: Port) -> str:
    """Format a port the same way in every message.

    Example: ``input 'accel' (1, m/s2) of block 'car3' (LagVehicle)``.

    Parameters
    ----------
    block : Block
    port : Port
        One of ``block``'s ports.

    Returns
    -------
    str
    """
    kind = "input" if port.direction == "in" else "output"
    typed = "" if port.signal_type == "Real" else f", {port_type_label(port)}"
    return f"{kind} {port.name!r} ({port.size}, {port.unit}{typed}) of block {block.name!r} ({block.type_name})"


class Block:
    """Base class of every meshflight block.

    Subclasses declare ``parameters`` (a tuple of :class:`Parameter`),
    implement :meth:`setup` to declare ports and states from the validated
    parameters, and implement some of :meth:`derivatives`, :meth:`update` and
    :meth:`output` in casadi symbols.

    Parameters
    ----------
    name : str
        Block name, unique in its diagram.
    **params
        Parameter values; unknown names and missing required ones raise
        :class:`~meshflight.components.errors.ParameterError`.
    """

    type_name: ClassVar[str] = ""
    parameters: ClassVar[tuple[Parameter, ...]] = ()
    #: channels set this to the number of modes θ can take
    n_modes: ClassVar[int] = 1
    #: a sampled block is evaluated at the communication steps and its outputs
    #: are held over each step even without discrete states (a sampled static
    #: gain, e.g. a controller with zero-order-held output)
    sampled: ClassVar[bool] = False

    def __init__(self, name: str, **params: Any):
        if not isinstance(name, str) or not name or "." in name:
            raise ParameterError(f"block name {name!r} must be a non-empty string without '.'", block=str(name))
        self.name = name
        #: name of the channel whose mode θ this block reads (set by blocks that switch on it)
        self.mode_of: str | None = None
        self._params = FrozenParams(self._validate(params))
        self.inputs: dict[str, Port] = {}
        self.outputs: dict[str, Port] = {}
        self.continuous_states: dict[str, State] = {}
        self.discrete_states: dict[str, State] = {}
        self.n_cont = 0
        self.n_disc = 0
        self._x0c: list[np.ndarray] = []
        self._x0d: list[np.ndarray] = []
        self.setup()
        self._compiled: "BoundCompiled | None" = None

    @property
    def params(self) -> FrozenParams:
        """The parameter values, read-only (a block is a description; see :meth:`bound`)."""
        return self._params

    # -- declaration --------------------------------------------------------------
    def _validate(self, given: dict[str, Any]) -> dict[str, Any]:
        spec = {p.name: p for p in self.parameters}
        unknown = sorted(set(given) - set(spec))
        if unknown:
            import difflib
            known = ", ".join(spec) or "none"
            close = difflib.get_close_matches(unknown[0], list(spec), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ParameterError(f"unknown parameter {unknown[0]!r} for block {self.name!r} ({self.type_name})"
                                 f"{hint}; its parameters are: {known}", block=self.name, where=("params", unknown[0]))
        out = {}
        for p in self.parameters:
            if p.name in given:
                out[p.name] = _validate_value(self.name, self.type_name, p, given[p.name])
            elif p.default is REQUIRED:
                raise ParameterError(f"missing parameter {p.name!r} for block {self.name!r} ({self.type_name})",
                                     block=self.name, where=("params", p.name))
            else:
                out[p.name] = (_validate_value(self.name, self.type_name, p, p.default)
                               if p.default is not None else None)
        return out

    def setup(self) -> None:
        """Declare ports and states; called once from the constructor."""

    def declare_input(self, name: str, size: int = 1, unit: str = "1", *, optional: bool = False,
                      default: float = 0.0, signal_type="Real", declared_type="") -> Port:
        """Declare an input port (see :class:`Port`)."""
        self._check_new(name, self.inputs, "input")
        port = Port(name, self._bounded(size, f"input {name!r}"), unit, "in", None, optional, float(default),
                    signal_type, declared_type)
        self.inputs[name] = port
        return port

    def declare_output(self, name: str, size: int = 1, unit: str = "1", *,
                       feedthrough: Iterable[str] | None = None, signal_type="Real", declared_type="") -> Port:
        """Declare an output port; ``feedthrough`` lists the inputs it reads directly."""
        self._check_new(name, self.outputs, "output")
        ft = None if feedthrough is None else tuple(feedthrough)
        port = Port(name, self._bounded(size, f"output {name!r}"), unit, "out", ft, signal_type=signal_type,
                    declared_type=declared_type)
        self.outputs[name] = port
        return port

    def declare_continuous_state(self, name: str, size: int = 1, initial: Any = 0.0, unit: str = "1") -> State:
        """Declare a slice of the continuous state with its initial value."""
        st = State(name, self._bounded(size, f"continuous state {name!r}"), self.n_cont, unit)
        self.continuous_states[name] = st
        self.n_cont += st.size
        self._x0c.append(self._initial(initial, st))
        return st

    def declare_discrete_state(self, name: str, size: int = 1, initial: Any = 0.0, unit: str = "1") -> State:
        """Declare a slice of the discrete state (updated once per communication step)."""
        st = State(name, self._bounded(size, f"discrete state {name!r}"), self.n_disc, unit)
        self.discrete_states[name] = st
        self.n_disc += st.size
        self._x0d.append(self._initial(initial, st))
        return st

    def _bounded(self, size: Any, what: str) -> int:
        n = int(size)
        if n > limits().max_size:
            raise ParameterError(f"block {self.name!r} ({self.type_name}): {what} has {n} entries (limit "
                                 f"max_size = {limits().max_size}; raise it with MESHFLIGHT_MAX_SIZE)", block=self.name)
        return n

    def _initial(self, initial: Any, st: State) -> np.ndarray:
        # an initial value of the wrong length is a parameter error, not a numpy broadcast error
        try:
            return np.broadcast_to(np.asarray(initial, float), (st.size,)).copy()
        except (ValueError, TypeError):
            got = np.size(initial) if not isinstance(initial, str) else initial
            raise ParameterError(f"initial value of state {st.name!r} of block {self.name!r} ({self.type_name}) "
                                 f"has {got} entries, need {st.size}",
                                 block=self.name) from None

    def _check_new(self, name: str, table: dict, what: str) -> None:
        if name in table:
            raise MeshflightError(f"block {self.name!r} ({self.type_name}) declares {what} {name!r} twice",
                                  block=self.name, port=name)

    # -- dynamics (override) ----------------------------------------------------------
    def derivatives(self, t, xc, xd, u: dict, theta):
        """Continuous-time state derivative (casadi expression of size n_cont)."""
        return ca.SX.zeros(self.n_cont, 1) if self.n_cont else ca.SX(0, 1)

    def update(self, t, xc, xd, u: dict, theta):
        """Discrete state at the next communication step (size n_disc)."""
        return xd

    def output(self, t, xc, xd, u: dict, theta) -> dict:
        """Outputs by port name (casadi expressions)."""
        return {}

    # -- mode process (channels override) ------------------------------------------------
    def mode_transition(self) -> np.ndarray:
        """Transition matrix of this block's mode process (channels only)."""
        return np.ones((1, 1))

    def initial_mode_distribution(self) -> np.ndarray:
        """Distribution of θ(0); by default the stationary distribution."""
        P = self.mode_transition()
        if P.shape[0] == 1:
            return np.ones(1)
        w, v = np.linalg.eig(P.T)
        k = int(np.argmin(abs(w - 1.0)))
        pi = np.real(v[:, k])
        return pi / pi.sum()

    def mode_labels(self) -> list[str]:
        """Names of the modes, in index order."""
        return [str(i) for i in range(self.n_modes)]

    # -- derived -------------------------------------------------------------------------
    @property
    def initial_continuous(self) -> np.ndarray:
        return np.concatenate(self._x0c) if self._x0c else np.zeros(0)

    @property
    def initial_discrete(self) -> np.ndarray:
        return np.concatenate(self._x0d) if self._x0d else np.zeros(0)

    @property
    def is_discrete(self) -> bool:
        """True for blocks with discrete states or declared ``sampled``."""
        return self.n_disc > 0 or self.sampled

    def signature(self) -> tuple:
        """Key under which the master batches identical blocks (type and every dynamics parameter's value).

        Initial-condition parameters are left out: they do not change the
        dynamics.  Blocks evaluated through casadi maps batch by
        :meth:`structure` instead, their parameter vectors stacked.
        """
        items = [("mode_of", self.mode_of is not None)]
        for p in self.parameters:
            if p.initial:
                continue
            v = self.params[p.name]
            items.append((p.name, repr(v.tolist()) if isinstance(v, np.ndarray) else repr(v)))
        return (type(self), tuple(items))

    def structure(self) -> tuple:
        """Key of the compile cache: what shapes the compiled functions, not the data parameters' values.

        The type, whether the block reads a channel's mode, the value of every
        parameter that is no data parameter (sizes, vectors, matrices, strings,
        flags, floats equal to 0 or branched on in Python) and a fingerprint of
        what :meth:`setup` derived (ports, states, stored matrices); see
        :mod:`meshflight.components.parameter_data`.
        """
        return structure_key(self)[0]

    def bound(self, values) -> "Block":
        """This block reading the parameter values ``values`` (a mapping, merged over its own).

        A shallow copy: the block itself is not changed.  Compilation binds
        the data parameters to casadi symbols this way; a parameter context
        binds numbers.

        Parameters
        ----------
        values : mapping
            Parameter name → value (numbers or casadi symbols), not validated.

        Returns
        -------
        Block
        """
        view = copy.copy(self)
        view._params = FrozenParams({**self._params, **dict(values)})
        view._compiled = None
        return view

    def parameter_vector(self, values=None) -> np.ndarray:
        """The vector ``p`` of the compiled functions: the data parameters' values, in order.

        Parameters
        ----------
        values : mapping, optional
            Values to read instead of the block's own (a parameter context's).
        """
        src = self._params if values is None else {**self._params, **dict(values)}
        return parameter_values(src, self.compiled().data)

    def compiled(self) -> "BoundCompiled":
        """Numeric casadi functions of this block at its parameter values (shared by blocks of one structure)."""
        if self._compiled is None:
            key, data = structure_key(self)
            shared = COMPILE_CACHE.get(key, lambda: CompiledBlock(self, data))
            self._compiled = BoundCompiled(shared, parameter_values(self._params, data))
        return self._compiled

    def port(self, name: str, direction: str | None = None) -> Port:
        """Return the port ``name`` (searching outputs then inputs unless told)."""
        tables = {"in": [self.inputs], "out": [self.outputs], None: [self.outputs, self.inputs]}[direction]
        for tab in tables:
            if name in tab:
                return tab[name]
        ins, outs = ", ".join(self.inputs) or "none", ", ".join(self.outputs) or "none"
        raise MeshflightError(f"block {self.name!r} ({self.type_name}) has no "
                              f"{'input' if direction == 'in' else 'output' if direction == 'out' else 'port'} "
                              f"{name!r} (inputs: {ins}; outputs: {outs})", block=self.name, port=name)

    def __repr__(self) -> str:
        return f"{self.type_name}({self.name!r})"

    # -- testing a block alone (bdsim style) --------------------------------------------------
    def evaluate(self, t: float = 0.0, xc=None, xd=None, u: dict | None = None, theta: int = 0,
                 params: dict | None = None) -> dict:
        """Evaluate the block numerically, without a diagram.

        ``params`` evaluates at other values of data parameters (through a
        :class:`~meshflight.components.context.ParameterContext`: validated, no
        new block, no compile).  Returns a dict with ``"y"`` (outputs by
        port), ``"dxc"`` and ``"xd_next"``.
        """
        if params:
            from .context import ParameterContext
            cb = ParameterContext([self]).with_values(self.name, **params).bind(self)
        else:
            cb = self.compiled()
        xc = self.initial_continuous if xc is None else np.asarray(xc, float)
        xd = self.initial_discrete if xd is None else np.asarray(xd, float)
        u = u or {}
        uvec = np.concatenate([np.broadcast_to(np.asarray(u.get(n, p.default), float), (p.size,))
                               for n, p in self.inputs.items()]) if self.inputs else np.zeros(0)
        y = np.asarray(cb.out_fn(t, xc, xd, uvec, theta)).ravel()
        outs, k = {}, 0
        for n, p in self.outputs.items():
            outs[n] = y[k:k + p.size]
            k += p.size
        return {"y": outs, "dxc": np.asarray(cb.deriv_fn(t, xc, xd, uvec, theta)).ravel(),
                "xd_next": np.asarray(cb.update_fn(t, xc, xd, uvec, theta)).ravel()}


def column(x) -> ca.SX:
    """Turn a number, list or numpy array into a casadi column."""
    return ca.SX(np.atleast_1d(np.asarray(x, float)).reshape(-1, 1))


def dm(M: Sequence) -> ca.DM:
    """Numpy matrix to casadi DM (kept as a helper so block code reads short)."""
    return ca.DM(np.atleast_2d(np.asarray(M, float)))


# The compile machinery (casadi Functions of a block, the bounded cache) lives in compiled.py;
# imported at the end because it needs nothing of this module and Block.compiled looks both up here.
from .compiled import COMPILE_CACHE, BoundCompiled, CompileCache, CompiledBlock, parameter_values  # noqa: E402,F401
from .parameter_data import structure_key  # noqa: E402
