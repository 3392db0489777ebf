"""Where a mode MJLS came from: a frozen description built with the model (issue 12 item 3).

A linearization result is never annotated after construction: the names,
the channels (as frozen :class:`ChannelInfo`, not the diagram's Block
objects), the joint mode tuples, the reduction basis, the unreduced model
and the structured copy for the SMS radius are all given to
:class:`~meshflight.solvers.mjls_model.MJLS` at once, as one
:class:`Provenance`, and a changed model (another loss probability, a
reduction) is a new object with a new provenance.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from meshflight.components.errors import AnalysisError

__all__ = ["ChannelInfo", "Provenance", "joint_mode"]


def _frozen(a) -> np.ndarray:
    """A read-only float array: ``a`` itself when it already is one (a replace() shares it), else a copy."""
    if isinstance(a, np.ndarray) and a.dtype == float and not a.flags.writeable:
        return a
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class ChannelInfo:
    """A channel's mode process as the linearization saw it (no Block object is kept).

    The meaning of the modes and the map from parameters to the transition
    matrix belong to the channel class (:mod:`meshflight.components.channels`);
    this description keeps the parameter values and asks the class again
    when a parameter changes (:meth:`with_params`).

    Parameters
    ----------
    name : str
        The channel block's name.
    kind : str
        Its block type, e.g. ``"BernoulliChannel"``.
    labels : tuple of str
        One label per mode of the channel, in index order.
    transition : ndarray
        The channel's own mode transition matrix (read-only).
    initial : ndarray
        Distribution of θ(0) (read-only).
    bernoulli : bool
        The channel has a single loss probability that a sweep may change
        (its class declares a ``loss_parameter``; :meth:`with_loss_probability`).
    params : tuple of (str, float)
        The channel's probabilities (its mode process parameters), sorted by name.
    received : tuple of int
        The modes in which a packet arrives (empty: the block declares none).
    nominal : int
        The undisturbed mode (packet received, channel in its good state).
    lost : int or None
        The mode in which the channel delivers nothing, or None.
    """

    name: str
    kind: str
    labels: tuple
    transition: np.ndarray = field(compare=False, repr=False)
    initial: np.ndarray = field(compare=False, repr=False)
    bernoulli: bool = False
    params: tuple = ()
    received: tuple = ()
    nominal: int = 0
    lost: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "labels", tuple(str(s) for s in self.labels))
        object.__setattr__(self, "transition", _frozen(self.transition))
        object.__setattr__(self, "initial", _frozen(self.initial))
        object.__setattr__(self, "params", tuple(sorted((str(k), float(v)) for k, v in dict(self.params).items())))
        object.__setattr__(self, "received", tuple(int(k) for k in self.received))
        k = self.transition.shape[0]
        if self.transition.shape != (k, k) or self.initial.shape != (k,) or len(self.labels) != k:
            raise AnalysisError(f"channel {self.name!r}: transition {self.transition.shape}, initial "
                                f"{self.initial.shape} and {len(self.labels)} labels do not describe one "
                                "mode process", block=self.name)
        modes = list(self.received) + [self.nominal] + ([] if self.lost is None else [self.lost])
        if any(not 0 <= j < k for j in modes):
            raise AnalysisError(f"channel {self.name!r}: a received, nominal or lost mode lies outside "
                                f"0..{k - 1}", block=self.name)

    @classmethod
    def of(cls, block) -> "ChannelInfo":
        """The description of a channel block (its parameters as they are now)."""
        from meshflight.components.channels import mode_semantics
        sem = mode_semantics(block)
        return cls(block.name, block.type_name, tuple(block.mode_labels()), block.mode_transition(),
                   block.initial_mode_distribution(), sem["loss_parameter"] is not None, sem["params"],
                   sem["received"], sem["nominal"], sem["lost"])

    @property
    def n_modes(self) -> int:
        """Number of modes of this channel."""
        return self.transition.shape[0]

    def _class(self):
        from meshflight.components.channels import channel_class
        cls = channel_class(self.kind)
        if cls is None or not self.params:
            raise AnalysisError(f"channel {self.name!r} ({self.kind}) has no parameters a new mode process "
                                "could be computed from", block=self.name)
        return cls

    @property
    def loss_probability(self) -> float | None:
        """The loss probability of a channel with a ``loss_parameter`` (Pr(θ = lost)); None for others."""
        if not self.bernoulli:
            return None
        return dict(self.params)[self._class().loss_parameter]

    def with_params(self, **values: float) -> "ChannelInfo":
        """The same channel with some probabilities changed; the channel class computes the new process."""
        cls = self._class()
        unknown = sorted(set(values) - set(dict(self.params)))
        if unknown:
            raise AnalysisError(f"channel {self.name!r} ({self.kind}) has no parameter {unknown[0]!r} "
                                f"(it has {', '.join(k for k, _ in self.params)})", block=self.name)
        params = {**dict(self.params), **{k: float(v) for k, v in values.items()}}
        return dataclasses.replace(self, transition=cls.transition(params), initial=cls.initial(params),
                                   params=params)

    def with_loss_probability(self, p: float) -> "ChannelInfo":
        """The same channel with loss probability ``p`` (Bernoulli: rows (p, 1 − p), θ(0) ~ (p, 1 − p))."""
        if not self.bernoulli:
            raise AnalysisError(f"channel {self.name!r} ({self.kind}) has no single loss probability",
                                block=self.name)
        return self.with_params(**{self._class().loss_parameter: p})


def joint_mode(channels, which: str) -> int:
    """Index of the joint mode with every channel in its ``which`` mode (first channel most significant).

    Parameters
    ----------
    channels : sequence of ChannelInfo
        In joint-mode order, as :attr:`Provenance.channels`.
    which : {"nominal", "lost"}
        ``"nominal"``: every channel undisturbed; ``"lost"``: every channel delivering nothing.

    Raises
    ------
    AnalysisError
        A channel declares no ``which`` mode.
    """
    k = 0
    for c in channels:
        j = c.nominal if which == "nominal" else c.lost if which == "lost" else None
        if j is None:
            raise AnalysisError(f"channel {c.name!r} ({c.kind}) declares no {which!r} mode", block=c.name)
        k = k * c.n_modes + int(j)
    return k


@dataclass(frozen=True)
class Provenance:
    """Where a mode MJLS came from (frozen: results are never annotated afterwards).

    ``None`` means "not known" (a model built from matrices alone).

    Parameters
    ----------
    source : str or None
        The topology file.
    state_names, input_names, output_names : tuple of str or None
        Names of x, w and z (``"car3.spacing_error"``); a reduced model's
        states are ``"xi[i]"``.
    full_state_names : tuple of str or None
        Names of the unreduced state (the rows of ``basis``).
    mode_labels : tuple of str or None
        One label per mode, e.g. ``"ch1=lost, ch2=received"``.
    channels : tuple of ChannelInfo
        The channels of the diagram, in joint-mode order (first most significant).
    mode_tuples : tuple of tuple of int or None
        Each mode's channel modes (θ_1, …, θ_k).
    basis : ndarray or None
        x = basis · ξ + an unobservable part (orthonormal columns); None if nothing was reduced.
    projection : ndarray or None
        ξ = projection · x (basisᵀ).
    jacobian_method : str
        How the mode matrices were obtained (``"exact"``, ``"central"``, …).
    unreduced : MJLS or None
        The model before the unobservable subspace was removed.
    sms_model : MJLS or None
        The same quotient in structure-keeping coordinates, for the SMS radius.
    """

    source: str | None = None
    state_names: tuple | None = None
    full_state_names: tuple | None = None
    input_names: tuple | None = None
    output_names: tuple | None = None
    mode_labels: tuple | None = None
    channels: tuple = ()
    mode_tuples: tuple | None = None
    basis: np.ndarray | None = field(default=None, compare=False, repr=False)
    projection: np.ndarray | None = field(default=None, compare=False, repr=False)
    jacobian_method: str = "exact"
    unreduced: object = field(default=None, compare=False, repr=False)
    sms_model: object = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        for name in ("state_names", "full_state_names", "input_names", "output_names", "mode_labels"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, tuple(str(s) for s in v))
        object.__setattr__(self, "channels", tuple(self.channels))
        if any(not isinstance(c, ChannelInfo) for c in self.channels):
            raise AnalysisError("Provenance: channels must be ChannelInfo descriptions (no Block objects)")
        if self.mode_tuples is not None:
            object.__setattr__(self, "mode_tuples", tuple(tuple(int(k) for k in t) for t in self.mode_tuples))
        for name in ("basis", "projection"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _frozen(getattr(self, name)))

    def check(self, n: int, m: int, q: int, N: int) -> None:
        """Raise AnalysisError unless this describes a model with n states, m inputs, q outputs, N modes."""
        for what, names, size in (("input_names", self.input_names, m), ("output_names", self.output_names, q),
                                  ("state_names", self.state_names, n), ("mode_labels", self.mode_labels, N),
                                  ("mode_tuples", self.mode_tuples, N)):
            if names is not None and len(names) != size:
                raise AnalysisError(f"MJLS: {what} has {len(names)} entries; expected {size}", file=self.source)
        if self.channels and int(np.prod([c.n_modes for c in self.channels])) != N:
            raise AnalysisError(f"MJLS: the channels {', '.join(c.name for c in self.channels)} have "
                                f"{int(np.prod([c.n_modes for c in self.channels]))} joint modes; the model {N}",
                                file=self.source)
        if self.mode_tuples is not None and self.channels and any(len(t) != len(self.channels)
                                                                  for t in self.mode_tuples):
            raise AnalysisError("MJLS: a mode tuple does not have one entry per channel", file=self.source)
        if self.basis is not None and (self.basis.ndim != 2 or self.basis.shape[1] != n or (
                self.full_state_names is not None and self.basis.shape[0] != len(self.full_state_names))):
            raise AnalysisError(f"MJLS: basis has shape {self.basis.shape}; expected (full states, {n})",
                                file=self.source)
        if self.projection is not None and (self.projection.ndim != 2 or self.projection.shape[0] != n):
            raise AnalysisError(f"MJLS: projection has shape {self.projection.shape}; expected ({n}, full states)",
                                file=self.source)
        for what, other in (("unreduced", self.unreduced), ("sms_model", self.sms_model)):
            if other is not None and getattr(other, "n_modes", None) != N:
                raise AnalysisError(f"MJLS: the {what} model must be an MJLS with the same {N} modes",
                                    file=self.source)
        u = self.unreduced
        if u is not None and (u.n_inputs, u.n_outputs) != (m, q):
            raise AnalysisError(f"MJLS: the unreduced model has {u.n_inputs} inputs and {u.n_outputs} outputs; "
                                f"this one {m} and {q}", file=self.source)
