"""Mode-dependent controllers and signal routing: MJLSController (Eq 5.10), Mux, Demux."""
from __future__ import annotations

import casadi as ca
import numpy as np

from meshflight.components.errors import ParameterError

from .base import Block, Parameter, REQUIRED, register, dm


def _modes(block: str, name: str, value, rows: int | None = None, cols: int | None = None) -> list[np.ndarray]:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"parameter {name!r} of block {block!r} (MJLSController) must be a list of "
                             f"matrices, one per mode", block=block, where=("params", name)) from None
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or not np.all(np.isfinite(arr)):
        raise ParameterError(f"parameter {name!r} of block {block!r} (MJLSController) must be a finite list of "
                             f"matrices (one per mode), got shape {arr.shape}", block=block, where=("params", name))
    if (rows is not None and arr.shape[1] != rows) or (cols is not None and arr.shape[2] != cols):
        raise ParameterError(f"parameter {name!r} of block {block!r} (MJLSController): each matrix must be "
                             f"{rows}×{cols}, got {arr.shape[1]}×{arr.shape[2]}", block=block, where=("params", name))
    return [a for a in arr]


@register
class MJLSController(Block):
    """Mode-dependent dynamic output feedback, Eq 5.10 of the thesis:

    x_c(k+1) = A_c,θ(k) x_c(k) + B_c,θ(k) y(k),   u(k) = C_c,θ(k) x_c(k),

    where θ(k) is the mode of the channel named by ``channel`` (for a
    Bernoulli channel mode 0 = lost, 1 = received), i.e. the controller knows
    which packets arrived.  ``Ac``, ``Bc``, ``Cc`` list one matrix per mode,
    as returned by :func:`meshflight.solvers.hinf_synthesis`.
    """

    parameters = (
        Parameter("Ac", REQUIRED, kind="any", doc="A_c per mode (list of n_c×n_c matrices)"),
        Parameter("Bc", REQUIRED, kind="any", doc="B_c per mode (list of n_c×n_y matrices)"),
        Parameter("Cc", REQUIRED, kind="any", doc="C_c per mode (list of n_u×n_c matrices)"),
        Parameter("channel", REQUIRED, kind="str", doc="name of the channel whose mode the controller reads"),
        Parameter("input_unit", "", kind="str", doc="unit of the measurement y"),
        Parameter("output_unit", "", kind="str", doc="unit of the control u"),
        Parameter("x0", None, kind="vector", doc="initial controller state (default zeros)", initial=True),
    )

    def setup(self):
        p = self.params
        self.Ac = _modes(self.name, "Ac", p["Ac"])
        n = self.Ac[0].shape[0]
        self.Bc = _modes(self.name, "Bc", p["Bc"], rows=n)
        self.Cc = _modes(self.name, "Cc", p["Cc"], cols=n)
        if not (len(self.Ac) == len(self.Bc) == len(self.Cc)) or any(a.shape != (n, n) for a in self.Ac):
            raise ParameterError(f"block {self.name!r} (MJLSController): Ac, Bc, Cc need the same number of "
                                 f"modes and square Ac", block=self.name)
        self.mode_of = p["channel"]
        self.declare_input("y", self.Bc[0].shape[1], p["input_unit"])
        self.declare_output("u", self.Cc[0].shape[0], p["output_unit"], feedthrough=())
        self.declare_discrete_state("x", n, np.zeros(n) if p["x0"] is None else p["x0"])

    def signature(self):
        return (type(self), repr([a.tolist() for a in self.Ac + self.Bc + self.Cc]), self.mode_of is not None)

    def _select(self, mats, theta):
        out = dm(mats[0]) * 0
        for k, M in enumerate(mats):
            out = out + ca.if_else(theta == k, 1, 0) * dm(M)
        return out

    def update(self, t, xc, xd, u, theta):
        return self._select(self.Ac, theta) @ xd + self._select(self.Bc, theta) @ u["y"]

    def output(self, t, xc, xd, u, theta):
        return {"u": self._select(self.Cc, theta) @ xd}


@register
class Mux(Block):
    """Stack inputs ``u1`` … ``uN`` (sizes ``sizes``) into one vector output ``y``."""

    parameters = (Parameter("sizes", [1, 1], kind="vector", doc="size of each input"),
                  Parameter("unit", "", kind="str", doc="unit of every signal"))

    def setup(self):
        sizes = [int(s) for s in self.params["sizes"]]
        if any(s < 1 for s in sizes) or any(s != v for s, v in zip(sizes, self.params["sizes"])):
            raise ParameterError(f"block {self.name!r} (Mux): sizes must be positive integers", block=self.name)
        self.sizes = sizes
        for k, s in enumerate(sizes):
            self.declare_input(f"u{k + 1}", s, self.params["unit"])
        self.declare_output("y", sum(sizes), self.params["unit"])

    def output(self, t, xc, xd, u, theta):
        return {"y": ca.vertcat(*[u[f"u{k + 1}"] for k in range(len(self.sizes))])}


@register
class Demux(Block):
    """Split a vector input ``u`` into outputs ``y1`` … ``yN`` of sizes ``sizes``."""

    parameters = (Parameter("sizes", [1, 1], kind="vector", doc="size of each output"),
                  Parameter("unit", "", kind="str", doc="unit of every signal"))

    def setup(self):
        self.sizes = [int(s) for s in self.params["sizes"]]
        self.declare_input("u", sum(self.sizes), self.params["unit"])
        for k, s in enumerate(self.sizes):
            self.declare_output(f"y{k + 1}", s, self.params["unit"])

    def output(self, t, xc, xd, u, theta):
        out, k = {}, 0
        for i, s in enumerate(self.sizes):
            out[f"y{i + 1}"] = u["u"][k:k + s]
            k += s
        return out
