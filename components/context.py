"""Parameter values as data passed to evaluation: :class:`ParameterContext` and batched evaluation.

Drake's model: a system declares, a context holds its values.  A
:class:`~meshflight.components.base.Block` is a description whose own values
are read-only; a :class:`ParameterContext` is a frozen mapping of parameter
values per block that evaluation reads instead.  Its changes are limited to
data parameters (:mod:`.parameter_data`): those are inputs ``p`` of the shared
compiled functions, so evaluating another value needs no rebuilt block and no
new compiled function: τ, a gain, a channel's p, a transfer function's
coefficients of the same order (the vector data of
:func:`~.parameter_data.vector_data`).  A structural parameter (a size, a
state-space matrix, a transfer function's order or its zero coefficients)
changes the functions themselves; changing it means building another block.
The master's sample time is no block parameter
(:func:`meshflight.topologies.rebuild.with_sample_time`).

:class:`BatchCompiled` evaluates a batch of blocks of one structure, their
vectors ``p`` stacked as columns, so blocks that differ only in data values
(vehicles of different τ) are one casadi ``map``.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from .compiled import BoundCompiled, _BoundFunction
from .errors import MeshflightError, ParameterError
from .parameter_data import check_vector_data, data_parameters, vector_data_of
from .values import FrozenParams, _short, _validate_value

__all__ = ["BatchCompiled", "ParameterContext"]


class ParameterContext(Mapping):
    """Frozen parameter values of named blocks, read by evaluation instead of the blocks' own.

    A mapping of block name to that block's values (:class:`~.values.FrozenParams`).
    Immutable: :meth:`with_values` returns a new context.

    Parameters
    ----------
    blocks : iterable of Block
        The blocks it describes (their own values are the starting point).
    """

    __slots__ = ("_blocks", "_values")

    def __init__(self, blocks, _values: Mapping[str, FrozenParams] | None = None):
        blocks = {b.name: b for b in blocks}
        object.__setattr__(self, "_blocks", blocks)
        object.__setattr__(self, "_values", dict(_values) if _values is not None
                           else {n: b.params for n, b in blocks.items()})

    def __getitem__(self, name: str) -> FrozenParams:
        return self._values[name]

    def __iter__(self):
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __setattr__(self, key, value):
        raise AttributeError("a ParameterContext is immutable; with_values returns a new one")

    def __reduce__(self):
        return (ParameterContext, (list(self._blocks.values()), self._values))

    def with_values(self, block: str, **changes: Any) -> "ParameterContext":
        """A new context in which block ``block`` reads ``changes`` (data parameters only, validated).

        A vector parameter the block's type reads element by element
        (:func:`~.parameter_data.vector_data`, a transfer function's ``num``,
        ``den``) takes new values of the same length and the same zero
        elements, checked as the block's ``setup`` checks them.

        Raises
        ------
        ParameterError
            For an unknown block or parameter, a value its kind refuses, a
            structural parameter (it shapes the compiled functions: build
            another block), or a data vector of another length or zero pattern.
        """
        if block not in self._blocks:
            raise ParameterError(f"no block {block!r} in this parameter context", block=str(block))
        b = self._blocks[block]
        spec = {p.name: p for p in b.parameters}
        data = set(b.compiled().data)
        checked = {}
        vectors = vector_data_of(b)
        for name, value in changes.items():
            if name not in spec:
                raise ParameterError(f"block {block!r} ({b.type_name}) has no parameter {name!r}", block=block)
            if name in vectors and isinstance(b.params[name], np.ndarray):
                checked[name] = _same_pattern(b, name, _validate_value(block, b.type_name, spec[name], value), data)
                continue
            if name not in data:
                why = ("it is 0 in the block, a constant of its compiled functions" if name in data_parameters(b)
                       else "it shapes the compiled functions")
                raise ParameterError(f"parameter {name!r} of block {block!r} ({b.type_name}) is structural "
                                     f"({why}): build another block", block=block, where=("params", name))
            checked[name] = _validate_value(block, b.type_name, spec[name], value)
        values = self._values[block].replaced(**checked)
        if any(n in vectors for n in checked):
            check_vector_data(b, values)
        return ParameterContext(self._blocks.values(), {**self._values, block: values})

    @classmethod
    def of(cls, diagram) -> "ParameterContext":
        """The context of a diagram's blocks at their own values (the start of a parameter sweep).

        Parameters
        ----------
        diagram : Diagram

        Returns
        -------
        ParameterContext
        """
        return cls(diagram.blocks.values())

    def with_changes(self, changes: Mapping[str, Any]) -> "ParameterContext":
        """A new context with ``{"block.parameter": value, ...}`` applied (:meth:`with_values` per block).

        Raises
        ------
        ParameterError
            For a key that is not ``block.parameter``, and as :meth:`with_values`.
        """
        by_block: dict[str, dict[str, Any]] = {}
        for key, value in changes.items():
            if not isinstance(key, str) or key.count(".") != 1:
                raise ParameterError(f"a parameter change is named 'block.parameter', got {key!r}"[:200])
            b, name = key.split(".")
            by_block.setdefault(b, {})[name] = value
        ctx = self
        for b, values in by_block.items():
            ctx = ctx.with_values(b, **values)
        return ctx

    def view(self, block):
        """``block`` reading this context's values: a view sharing its compiled functions, ``p`` from here.

        No ``setup`` runs and nothing compiles: the view's :meth:`compiled` is
        the block's shared :class:`~.compiled.CompiledBlock` bound to
        :meth:`vector`, and its ``params`` (read by channels' ``transition``,
        the batch signatures, FMU blocks) are this context's.  A block this
        context does not change is returned as it is.

        Raises
        ------
        ParameterError
            If ``block`` is not the one this context describes under its name
            (another structure: it came from another diagram).
        """
        own = self._blocks.get(block.name)
        if own is None:
            raise ParameterError(f"no block {block.name!r} in this parameter context", block=block.name)
        values = self._values[block.name]
        if values is own.params and block is own:
            return block
        shared = block.compiled().structure
        if own is not block and own.compiled().structure is not shared:
            raise ParameterError(f"block {block.name!r} ({block.type_name}) is not the block this parameter "
                                 "context describes (another structure)", block=block.name)
        view = block.bound(values)
        view._compiled = BoundCompiled(shared, block.parameter_vector(values))   # the view's own cache, set once
        return view

    def vector(self, block) -> np.ndarray:
        """The parameter vector ``p`` of ``block`` (a Block or its name) under this context."""
        b = self._blocks[block] if isinstance(block, str) else block
        return b.parameter_vector(self._values[b.name])

    def bind(self, block) -> BoundCompiled:
        """The compiled functions of ``block`` (a Block or its name) at this context's values."""
        b = self._blocks[block] if isinstance(block, str) else block
        return BoundCompiled(b.compiled().structure, self.vector(b))


def _same_pattern(b, name: str, value: np.ndarray, data: set) -> np.ndarray:
    """``value`` of the vector parameter ``name`` of ``b`` if it keeps the structure: length and the zero elements.

    The elements that are entries of ``p`` take any nonzero value; the others
    are constants of the compiled functions (their number fixes the order of
    a transfer function, their zeros its dependence pattern).
    """
    own = b.params[name]
    keeps = value.shape == own.shape and all(
        (x != 0.0) if f"{name}[{i}]" in data else (x == own[i]) for i, x in enumerate(value))
    if not keeps:
        raise ParameterError(f"parameter {name!r} of block {b.name!r} ({b.type_name}): {_short(value.tolist())} "
                             f"changes what is structural in it (its length {own.size} and which elements of "
                             f"{_short(own.tolist())} are 0 fix the order and the compiled functions): build another "
                             "block",
                             block=b.name, where=("params", name))
    return value


class BatchCompiled:
    """The compiled functions of blocks of one structure, evaluated as one batch with stacked parameters.

    ``out_map``, ``update_map`` are ``(t, Xc, Xd, U, theta)`` with one column
    per block (as ``out_fn.map(nb)``), ``p`` of block j in column j of
    :attr:`P`.  :meth:`integrator` is the CVODES step of the continuous states.

    Parameters
    ----------
    blocks : list of Block
        Blocks of one :meth:`~meshflight.components.base.Block.structure`.
    context : ParameterContext, optional
        Values to evaluate at (default: the blocks' own).

    Raises
    ------
    MeshflightError
        If the blocks do not share one compiled set.
    """

    def __init__(self, blocks, context: ParameterContext | None = None):
        bound = [b.compiled() for b in blocks]
        self.structure = s = bound[0].structure
        other = next((b for b, c in zip(blocks, bound) if c.structure is not s), None)
        if other is not None:
            raise MeshflightError(f"block {other.name!r} ({other.type_name}) has another structure than "
                                  f"{blocks[0].name!r}: it cannot share its batch", block=other.name)
        nb = len(blocks)
        cols = [context.vector(b) if context is not None else c.p for b, c in zip(blocks, bound)]
        self._set(np.column_stack(cols) if s.n_p else np.zeros((0, nb)))

    def _set(self, P: np.ndarray) -> None:
        s = self.structure
        self.P, self.nb = P, P.shape[1]
        self.out_map = _BoundFunction(s.out_p.map(self.nb), P)
        self.update_map = _BoundFunction(s.update_p.map(self.nb), P)

    def tiled(self, runs: int) -> "BatchCompiled":
        """The batch repeated ``runs`` times (run-major columns: block j of run r is column r·nb + j).

        Parameters
        ----------
        runs : int
            Realizations evaluated at once (the ensembles' axis).

        Returns
        -------
        BatchCompiled
        """
        out = object.__new__(BatchCompiled)
        out.structure = self.structure
        out._set(np.tile(self.P, (1, int(runs))))
        return out

    def integrator(self, h: float):
        """``step(x0=X, p=Q)["xf"]``: the continuous states after one step h, CVODES at 1e-10, xd, u, θ held.

        Called as the master's mapped one-block integrator: ``Q`` stacks
        (xd, u, θ, t0) per column; the parameters are appended here.
        """
        s = self.structure
        xc = ca.SX.sym("xc", s.n_cont)
        q = ca.SX.sym("p", s.n_disc + s.n_u + 2 + s.n_p)
        tau = ca.SX.sym("tau")
        xd, u = q[:s.n_disc], q[s.n_disc:s.n_disc + s.n_u]
        th, t0, par = q[s.n_disc + s.n_u], q[s.n_disc + s.n_u + 1], q[s.n_disc + s.n_u + 2:]
        dae = {"x": xc, "p": q, "t": tau, "ode": s.deriv_p(t0 + tau, xc, xd, u, th, par)}
        F = ca.integrator("step", "cvodes", dae, 0.0, h, {"abstol": 1e-10, "reltol": 1e-10}).map(self.nb)
        P = self.P

        def step(x0, p):
            return {"xf": F(x0=x0, p=np.vstack([p, P]))["xf"]}
        return step
