"""Network channel blocks: Bernoulli and Gilbert–Elliott packet loss, fixed delay.

A lossy channel is a discrete block with a mode process θ(k).  Its loss
policy says what the receiver sees when a packet is lost:

``zero``  y = θ u (Eqs 4.1, 4.11: the lost measurement reads 0);
``hold``  y = θ u + (1 − θ) y_prev (the last received value, initially ``initial``);
``flag``  as ``hold``, plus an output ``received`` = θ so the receiving
          controller can switch, e.g. fall back to predecessor-only control.

Mode order (the index θ used by the MJLS): Bernoulli: 0 = lost, 1 = received.
Gilbert–Elliott: θ = 2·s + r with s ∈ {0 = good, 1 = bad} the hidden channel
state and r ∈ {0 = lost, 1 = received}.

A channel owns its mode semantics, once, here (issue 12 item 2): the class
methods :meth:`_Lossy.transition` and :meth:`_Lossy.initial` map a parameter
set to the mode process, and the class attributes ``received_modes``,
``nominal_mode`` and ``lost_mode`` say which mode indices mean "received",
"undisturbed" and "lost".  The solvers read them through
:func:`mode_semantics` (and the frozen
:class:`~meshflight.solvers.mjls_provenance.ChannelInfo`); nothing else
writes a transition matrix or parses a mode label.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from meshflight.components.errors import ParameterError

from .base import Block, Parameter, REQUIRED, register
from .limits import limits

POLICIES = ("hold", "zero", "flag")


def stationary(P: np.ndarray) -> np.ndarray:
    """The stationary distribution π = π P of a transition matrix (the default θ(0))."""
    P = np.asarray(P, dtype=float)
    if P.shape[0] == 1:
        return np.ones(1)
    w, v = np.linalg.eig(P.T)
    k = int(np.argmin(abs(w - 1.0)))
    pi = np.real(v[:, k])
    return pi / pi.sum()


class _Lossy(Block):
    """A lossy channel: a mode process θ(k) and the loss policy applied to the packet.

    Subclasses declare their mode semantics once, as class data and class
    methods of the parameter set (no block instance is needed to evaluate
    them, so a sweep over a probability rebuilds nothing):

    ``transition(params)``  the mode transition matrix;
    ``initial(params)``     the distribution of θ(0) (stationary by default);
    ``received_modes``      the modes in which a packet arrives;
    ``nominal_mode``        the undisturbed mode (received, good state);
    ``lost_mode``           the mode of a channel that delivers nothing;
    ``loss_parameter``      the parameter a loss sweep varies (None: none).
    """

    received_modes: tuple = ()
    nominal_mode: int = 0
    lost_mode: int = 0
    loss_parameter: str | None = None
    _probabilities: tuple = ()

    common = (
        Parameter("size", 1, kind="int", doc="number of scalars in a packet"),
        Parameter("unit", "", kind="str", doc="unit of the carried signal (empty: any)"),
        Parameter("policy", "hold", kind="str", doc="what a lost packet reads: hold, zero or flag"),
        Parameter("initial", 0.0, doc="value held before the first packet arrives", initial=True),
    )

    def setup(self):
        p = self.params
        if p["policy"] not in POLICIES:
            raise ParameterError(f"parameter 'policy' of block {self.name!r} ({self.type_name}) must be one of "
                                 f"{', '.join(POLICIES)}, got {p['policy']!r}", block=self.name,
                                 where=("params", "policy"))
        if p["size"] < 1:
            raise ParameterError(f"parameter 'size' of block {self.name!r} must be ≥ 1", block=self.name,
                                 where=("params", "size"))
        self._check_probabilities()
        self.declare_input("u", p["size"], p["unit"])
        self.declare_output("y", p["size"], p["unit"])
        if p["policy"] == "flag":
            self.declare_output("received", 1, "1", feedthrough=())
        if p["policy"] in ("hold", "flag"):
            self.declare_discrete_state("held", p["size"], p["initial"], p["unit"])

    def _check_probabilities(self):
        for name in self._probabilities:
            v = self.params[name]
            if not 0.0 <= v <= 1.0:
                raise ParameterError(f"parameter {name!r} of block {self.name!r} ({self.type_name}) is a "
                                     f"probability and must lie in [0, 1], got {v}", block=self.name,
                                     where=("params", name))

    @classmethod
    def transition(cls, params) -> np.ndarray:
        """The mode transition matrix for the parameter set ``params`` (a mapping)."""
        raise NotImplementedError

    @classmethod
    def initial(cls, params) -> np.ndarray:
        """Distribution of θ(0) for ``params``: the stationary distribution of :meth:`transition`."""
        return stationary(cls.transition(params))

    def mode_transition(self) -> np.ndarray:
        """This block's transition matrix (:meth:`transition` of its parameters)."""
        return self.transition(self.params)

    def initial_mode_distribution(self) -> np.ndarray:
        """This block's θ(0) distribution (:meth:`initial` of its parameters)."""
        return self.initial(self.params)

    def received(self, theta):
        return theta

    def output(self, t, xc, xd, u, theta):
        r = self.received(theta)
        if self.params["policy"] == "zero":
            out = {"y": r * u["u"]}
        else:
            out = {"y": r * u["u"] + (1 - r) * xd}
        if self.params["policy"] == "flag":
            out["received"] = r
        return out

    def update(self, t, xc, xd, u, theta):
        if self.params["policy"] == "zero":
            return xd
        r = self.received(theta)
        return r * u["u"] + (1 - r) * xd


@register
class BernoulliChannel(_Lossy):
    """Packets lost independently with probability ``p`` (θ i.i.d.; 0 = lost, 1 = received)."""

    _probabilities = ("p",)
    received_modes = (1,)
    nominal_mode = 1
    lost_mode = 0
    loss_parameter = "p"
    parameters = (Parameter("p", 0.0, doc="loss probability"),) + _Lossy.common

    def setup(self):
        self.n_modes = 2
        super().setup()

    @classmethod
    def transition(cls, params) -> np.ndarray:
        """Rows (p, 1 − p): θ i.i.d., Pr(lost) = p."""
        row = cls.initial(params)
        return np.vstack([row, row])

    @classmethod
    def initial(cls, params) -> np.ndarray:
        """θ(0) ~ (p, 1 − p), the stationary distribution written exactly."""
        p = float(params["p"])
        return np.array([p, 1.0 - p])

    def mode_labels(self) -> list[str]:
        return ["lost", "received"]


@register
class GilbertElliottChannel(_Lossy):
    """Bursty loss: a two-state Markov channel (good/bad) with a loss probability in each state.

    ``p_gb`` is Pr(good → bad), ``p_bg`` Pr(bad → good); ``loss_good`` and
    ``loss_bad`` the loss probabilities in each state.  Modes θ = 2 s + r.
    """

    _probabilities = ("p_gb", "p_bg", "loss_good", "loss_bad")
    received_modes = (1, 3)
    nominal_mode = 1             # good/received
    lost_mode = 2                # bad/lost
    parameters = (Parameter("p_gb", 0.05, doc="Pr(good → bad) per step"),
                  Parameter("p_bg", 0.5, doc="Pr(bad → good) per step"),
                  Parameter("loss_good", 0.0, doc="loss probability in the good state"),
                  Parameter("loss_bad", 1.0, doc="loss probability in the bad state")) + _Lossy.common

    def setup(self):
        self.n_modes = 4
        super().setup()

    def received(self, theta):
        return ca.fmod(theta, 2)

    @classmethod
    def transition(cls, params) -> np.ndarray:
        """P[2s + r, 2s' + r'] = T[s, s'] · Pr(r' | s') (hidden state chain times the loss in the new state)."""
        p = params
        T = np.array([[1 - p["p_gb"], p["p_gb"]], [p["p_bg"], 1 - p["p_bg"]]])
        loss = np.array([p["loss_good"], p["loss_bad"]])
        P = np.zeros((4, 4))
        for s in range(2):
            for r in range(2):
                for s2 in range(2):
                    for r2 in range(2):
                        P[2 * s + r, 2 * s2 + r2] = T[s, s2] * (1 - loss[s2] if r2 else loss[s2])
        return P

    def mode_labels(self) -> list[str]:
        return ["good/lost", "good/received", "bad/lost", "bad/received"]


def channel_class(kind: str):
    """The lossy channel class registered as ``kind``, or None if ``kind`` is not a lossy channel."""
    from .base import REGISTRY
    cls = REGISTRY.get(kind)
    return cls if isinstance(cls, type) and issubclass(cls, _Lossy) else None


def mode_semantics(block) -> dict:
    """What a block's modes mean, from its channel class (the one place that says so).

    Parameters
    ----------
    block : Block
        A block with ``n_modes > 1``.

    Returns
    -------
    dict
        ``params`` (the probabilities, a dict), ``received`` (tuple of modes
        in which a packet arrives), ``nominal`` (the undisturbed mode),
        ``lost`` (the mode that delivers nothing) and ``loss_parameter``.
        A block that is not a lossy channel (e.g. an FMU with modes) declares
        no meaning: ``received`` is empty, ``lost`` None, and ``nominal`` the
        most likely mode at θ(0).
    """
    if isinstance(block, _Lossy):
        cls = type(block)
        return {"params": {k: float(block.params[k]) for k in cls._probabilities},
                "received": tuple(cls.received_modes), "nominal": int(cls.nominal_mode),
                "lost": int(cls.lost_mode), "loss_parameter": cls.loss_parameter}
    return {"params": {}, "received": (), "nominal": int(np.argmax(block.initial_mode_distribution())),
            "lost": None, "loss_parameter": None}


@register
class DelayChannel(Block):
    """Fixed transport delay of ``steps`` communication steps: y(k) = u(k − d)."""

    parameters = (
        Parameter("steps", 1, kind="int", doc="delay d in communication steps"),
        Parameter("size", 1, kind="int", doc="size of the signal"),
        Parameter("unit", "", kind="str", doc="unit of the signal"),
        Parameter("initial", 0.0, doc="output before the first delayed sample arrives", initial=True),
    )

    def setup(self):
        d, n = self.params["steps"], self.params["size"]
        if d < 0 or n < 1:
            raise ParameterError(f"block {self.name!r} (DelayChannel): steps must be ≥ 0 and size ≥ 1",
                                 block=self.name)
        lim = limits()
        if d > lim.max_delay_steps:
            raise ParameterError(f"parameter 'steps' of block {self.name!r} (DelayChannel): a delay of {d} steps "
                                 f"exceeds the limit max_delay_steps = {lim.max_delay_steps} (raise it with "
                                 "MESHFLIGHT_MAX_DELAY_STEPS)", block=self.name, where=("params", "steps"))
        if d * n > lim.max_size:
            raise ParameterError(f"parameter 'steps' of block {self.name!r} (DelayChannel): a delay of {d} steps "
                                 f"× size {n} exceeds the limit max_size = {lim.max_size} buffered values (raise it "
                                 "with MESHFLIGHT_MAX_SIZE)", block=self.name, where=("params", "steps"))
        self.declare_input("u", n, self.params["unit"])
        self.declare_output("y", n, self.params["unit"], feedthrough=() if d else None)
        if d:
            self.declare_discrete_state("buffer", d * n, self.params["initial"], self.params["unit"])

    def output(self, t, xc, xd, u, theta):
        n = self.params["size"]
        return {"y": xd[:n] if self.params["steps"] else u["u"]}

    def update(self, t, xc, xd, u, theta):
        n, d = self.params["size"], self.params["steps"]
        if not d:
            return xd
        return ca.vertcat(xd[n:], u["u"]) if d > 1 else u["u"]


@register
class SampleHold(Block):
    """Zero-order hold: samples its input at each communication instant and holds it over the step.

    A lossless channel: ``BernoulliChannel`` with p = 0 behaves exactly like it.
    """

    sampled = True
    parameters = (Parameter("size", 1, kind="int", doc="size of the signal"),
                  Parameter("unit", "", kind="str", doc="unit of the signal"))

    def setup(self):
        self.declare_input("u", self.params["size"], self.params["unit"])
        self.declare_output("y", self.params["size"], self.params["unit"])

    def output(self, t, xc, xd, u, theta):
        return {"y": u["u"]}
