"""Signal sources: constants, steps, ramps, piecewise-linear tables and the lead input of Eq 2.8."""
from __future__ import annotations

import casadi as ca
import numpy as np

from meshflight.components.errors import ParameterError

from .base import Block, Parameter, REQUIRED, register, dm


class _Profile(Block):
    """A scalar time profile f(t), output ``y = direction · f(t)``."""

    common = (
        Parameter("direction", [1.0], kind="vector", doc="output = direction × profile (sets the size)"),
        Parameter("unit", "", kind="str", doc="unit of the output (empty: any)"),
    )

    def setup(self):
        self.declare_output("y", len(self.params["direction"]), self.params["unit"])

    def profile(self, t):
        raise NotImplementedError

    def output(self, t, xc, xd, u, theta):
        return {"y": dm(self.params["direction"].reshape(-1, 1)) * self.profile(t)}


def _table(t, times: np.ndarray, values: np.ndarray):
    """Piecewise-linear interpolation, held constant outside the table."""
    y = values[0]
    for k in range(1, len(times)):
        slope = (values[k] - values[k - 1]) / (times[k] - times[k - 1])
        seg = values[k - 1] + slope * (t - times[k - 1])
        y = ca.if_else(t >= times[k - 1], seg, y)
    return ca.if_else(t >= times[-1], values[-1], y)


@register
class PiecewiseLinear(_Profile):
    """Piecewise-linear table f(t) through (times[k], values[k]), constant outside."""

    parameters = (Parameter("times", REQUIRED, "s", kind="vector", doc="breakpoint times, increasing"),
                  Parameter("values", REQUIRED, kind="vector", doc="value at each breakpoint")) + _Profile.common

    def setup(self):
        t, v = self.params["times"], self.params["values"]
        if len(t) != len(v) or len(t) < 1:
            raise ParameterError(f"block {self.name!r} (PiecewiseLinear): 'times' and 'values' must have the "
                                 f"same non-zero length ({len(t)} vs {len(v)})", block=self.name)
        if np.any(np.diff(t) <= 0):
            raise ParameterError(f"block {self.name!r} (PiecewiseLinear): 'times' must increase strictly",
                                 block=self.name)
        super().setup()

    def profile(self, t):
        return _table(t, self.params["times"], self.params["values"])


@register
class Trapezoid(_Profile):
    """Trapezoidal pulse: ramps up from ``t0`` over ``rise``, holds ``dwell``, ramps down over ``fall``.

    The defaults are the lead-vehicle acceleration of Eq 2.8:
    U₀(s) = (e^{-s} − e^{-3s} − e^{-11s} + e^{-13s})/s², a 2 m/s² trapezoid
    that takes the leader from rest to 20 m/s over 12 s.
    """

    parameters = (
        Parameter("t0", 1.0, "s", doc="start of the rise"), Parameter("rise", 2.0, "s", doc="rise time"),
        Parameter("dwell", 8.0, "s", doc="time at the amplitude"), Parameter("fall", 2.0, "s", doc="fall time"),
        Parameter("amplitude", 2.0, doc="height of the pulse"),
    ) + _Profile.common

    def setup(self):
        p = self.params
        if p["rise"] <= 0 or p["fall"] <= 0 or p["dwell"] < 0:
            raise ParameterError(f"block {self.name!r} (Trapezoid): rise and fall must be positive, dwell ≥ 0",
                                 block=self.name)
        super().setup()

    def profile(self, t):
        p = self.params
        t1 = p["t0"] + p["rise"]
        t2 = t1 + p["dwell"]
        t3 = t2 + p["fall"]
        return _table(t, np.array([p["t0"], t1, t2, t3]), np.array([0.0, 1.0, 1.0, 0.0]) * p["amplitude"])


@register
class LeadAcceleration(Trapezoid):
    """The lead-vehicle acceleration of Eq 2.8 (a :class:`Trapezoid` with the thesis' defaults)."""


@register
class Step(_Profile):
    """Step from ``initial`` to ``final`` at ``t_step``."""

    parameters = (Parameter("t_step", 0.0, "s", doc="time of the step"), Parameter("initial", 0.0, doc="value before"),
                  Parameter("final", 1.0, doc="value from t_step on")) + _Profile.common

    def profile(self, t):
        p = self.params
        return ca.if_else(t >= p["t_step"], p["final"], p["initial"])


@register
class Ramp(_Profile):
    """Ramp of ``slope`` starting at ``t_start`` from ``initial``."""

    parameters = (Parameter("t_start", 0.0, "s", doc="start of the ramp"),
                  Parameter("slope", 1.0, doc="rate of change per second"),
                  Parameter("initial", 0.0, doc="value before t_start")) + _Profile.common

    def profile(self, t):
        p = self.params
        return p["initial"] + p["slope"] * ca.fmax(t - p["t_start"], 0.0)


@register
class Constant(_Profile):
    """Constant output ``value`` (times ``direction``)."""

    parameters = (Parameter("value", 0.0, doc="the constant"),) + _Profile.common

    def profile(self, t):
        return self.params["value"] + 0 * t
