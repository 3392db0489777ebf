"""Typed ``[analysis]`` and ``[synthesis]`` specifications, and what a loaded diagram was built from.

The loader (:mod:`.sections`) builds and checks these from the TOML tables;
solvers read their fields and never index a TOML table.  Each specification
remembers the file and the line of each key it was read from, so an error a
solver finds later in one of its fields (an analysis input naming a port the
diagram lacks) names the file and the line (:meth:`AnalysisSpec.error`).

:class:`Origin` is what the loader keeps for re-building the diagram in the
topology layer (:mod:`.rebuild`): the explicit document (overrides applied, a
pattern expanded), the ``[pattern]``-form document it was expanded from and
the overrides of generated blocks.  It hands out copies only; solvers and the
CLI do not read it.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

from meshflight.components.errors import MeshflightError, TopologyError

__all__ = ["OutputSpec", "AnalysisSpec", "SynthesisSpec", "Origin", "PROPAGATION_MODELS"]

#: values of ``[analysis] propagation_model``
PROPAGATION_MODELS = ("diagram", "continuous")


class _Located:
    """Lines of the keys of a specification (mixed into the frozen dataclasses below)."""

    source: str | None
    lines: tuple[tuple[str, int], ...]

    def line(self, key: str) -> int | None:
        """The line of ``key`` in :attr:`source` (of its table when the key has none), or None.

        Parameters
        ----------
        key : str
            A key of the table (``"inputs"``, ``"outputs"``, ``"controls"``, ...).
        """
        found = dict(self.lines)
        return found.get(key, found.get(""))

    def error(self, cls: type, key: str, message: str, **where: Any) -> MeshflightError:
        """An error of class ``cls`` about ``key``, naming the file and line the key was read from.

        Parameters
        ----------
        cls : type
            A :class:`~meshflight.components.errors.MeshflightError` subclass.
        key : str
            The key of the table the fault is in.
        message : str
            What is wrong.
        **where
            ``file`` (else :attr:`source`), ``block``, ``port``.
        """
        file = where.pop("file", None) or self.source
        return cls(message, file=file, line=self.line(key), **where)


@dataclass(frozen=True)
class OutputSpec:
    """One performance output of ``[analysis] outputs``.

    Attributes
    ----------
    signal : str
        ``"block.port"`` of an output port.
    weight : float or tuple of float, optional
        As written: one number, or one per component of the port; None when the
        output was given as a plain string (weight 1).
    """

    signal: str
    weight: float | tuple[float, ...] | None = None

    def __post_init__(self):
        if isinstance(self.weight, list):            # a list as read from TOML: kept immutable
            object.__setattr__(self, "weight", tuple(self.weight))

    def table_entry(self) -> str | dict:
        """The entry as TOML data: the string, or ``{signal, weight}``."""
        if self.weight is None:
            return self.signal
        return {"signal": self.signal, "weight": list(self.weight) if isinstance(self.weight, tuple) else self.weight}


@dataclass(frozen=True)
class AnalysisSpec(_Located):
    """The ``[analysis]`` table: exogenous inputs w and performance outputs z of the linearization.

    Attributes
    ----------
    inputs : tuple of str
        ``"block.port"`` of each input (an output port is replaced by w, an input port has w added).
    outputs : tuple of OutputSpec
        The performance outputs, in order.
    propagation_model : {"diagram", "continuous"}
        How the string-stability analysis models a sampled diagram (see
        :func:`meshflight.solvers.stability.propagation`).
    source : str, optional
        The file the table was read from.
    lines : tuple of (str, int)
        ``(key, line)`` of each key found in the file; key ``""`` is the table's header.
    """

    inputs: tuple[str, ...] = ()
    outputs: tuple[OutputSpec, ...] = ()
    propagation_model: str = "diagram"
    source: str | None = None
    lines: tuple[tuple[str, int], ...] = field(default=(), compare=False)

    def __post_init__(self):
        # built in code as well as by the loader: sequences become tuples, "block.port" strings and
        # {signal, weight} tables OutputSpecs, so a spec never holds a mutable TOML value
        object.__setattr__(self, "inputs", tuple(self.inputs))
        object.__setattr__(self, "outputs", tuple(
            o if isinstance(o, OutputSpec) else OutputSpec(o["signal"], o.get("weight")) if isinstance(o, dict)
            else OutputSpec(o) for o in self.outputs))
        if self.propagation_model not in PROPAGATION_MODELS:
            raise TopologyError(f"[analysis] propagation_model must be one of {', '.join(PROPAGATION_MODELS)}, "
                                f"got {self.propagation_model!r}", file=self.source, line=self.line("propagation_model"))

    @property
    def empty(self) -> bool:
        """True when the table names no input, no output and the default model."""
        return not self.inputs and not self.outputs and self.propagation_model == "diagram"

    def as_table(self) -> dict:
        """The specification as a TOML table (the keys that differ from the defaults)."""
        out: dict[str, Any] = {}
        if self.inputs:
            out["inputs"] = list(self.inputs)
        if self.outputs:
            out["outputs"] = [o.table_entry() for o in self.outputs]
        if self.propagation_model != "diagram":
            out["propagation_model"] = self.propagation_model
        return out


@dataclass(frozen=True)
class SynthesisSpec(_Located):
    """The ``[synthesis]`` table: the controller slot of Theorem 5.4.

    Attributes
    ----------
    controls : tuple of str
        ``"block.port"`` of the open input ports the controller drives (u).
    measurements : tuple of str
        ``"block.port"`` of the signals the controller reads (y).
    source : str, optional
        The file the table was read from.
    lines : tuple of (str, int)
        ``(key, line)`` of each key found in the file; key ``""`` is the table's header.
    """

    controls: tuple[str, ...] = ()
    measurements: tuple[str, ...] = ()
    source: str | None = None
    lines: tuple[tuple[str, int], ...] = field(default=(), compare=False)

    def __post_init__(self):
        object.__setattr__(self, "controls", tuple(self.controls))
        object.__setattr__(self, "measurements", tuple(self.measurements))

    @property
    def empty(self) -> bool:
        """True when the diagram has no ``[synthesis]`` table (no controller slot)."""
        return not self.controls and not self.measurements


@dataclass(frozen=True, eq=False)
class Origin:
    """What a loaded diagram was built from, kept for re-building it (:mod:`.rebuild`).

    Made by :meth:`of`, which copies the documents: the explicit document
    (``--set`` overrides applied, a ``[pattern]`` expanded), the document with
    its ``[pattern]`` table before expansion (None for an explicit file) and
    the ``--set NAME.param`` overrides of blocks a pattern generates.  Every
    accessor returns a fresh deep copy, so nothing built from it can change
    the diagram's record.
    """

    _explicit: dict
    _patterned: dict | None = None
    _block_overrides: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def of(cls, explicit: dict, patterned: dict | None = None, block_overrides: dict | None = None) -> "Origin":
        """An Origin holding deep copies of the documents.

        Parameters
        ----------
        explicit : dict
            The explicit document.
        patterned : dict, optional
            The ``[pattern]``-form document before expansion.
        block_overrides : dict, optional
            Overrides of generated blocks.
        """
        return cls(copy.deepcopy(explicit), copy.deepcopy(patterned),
                   tuple(copy.deepcopy(dict(block_overrides or {})).items()))

    def explicit(self) -> dict:
        """A copy of the explicit document."""
        return copy.deepcopy(self._explicit)

    def patterned(self) -> dict | None:
        """A copy of the ``[pattern]``-form document, or None for an explicit file."""
        return copy.deepcopy(self._patterned)

    def pattern(self) -> dict | None:
        """A copy of the ``[pattern]`` table (overrides applied), or None."""
        return copy.deepcopy(self._patterned["pattern"]) if self._patterned else None

    def block_overrides(self) -> dict:
        """A copy of the overrides of generated blocks (``{"ch_v3.p": 0.5}``)."""
        return copy.deepcopy(dict(self._block_overrides))

    def with_top_level(self, **keys: Any) -> "Origin":
        """The same origin with top-level keys (``sample_time``) changed in both documents.

        Parameters
        ----------
        **keys
            Top-level keys and their new values.
        """
        explicit = dict(self.explicit(), **keys)
        patterned = None if self._patterned is None else dict(self.patterned(), **keys)
        return Origin(explicit, patterned, self._block_overrides)
