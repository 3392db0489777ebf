"""Vehicle blocks of the thesis' Chapter 2: the lagged double integrator and the point mass."""
from __future__ import annotations

import casadi as ca

from .base import Block, Parameter, register


@register
class LagVehicle(Block):
    """Double integrator with a first-order actuator lag, Eq 2.6.

    H(s) = 1 / (s² (τ s + 1)): the commanded acceleration ``accel`` reaches
    the vehicle through a lag of time constant τ.  An input-reflected
    disturbance ``disturbance`` (Eq 2.18, X = H (U + D)) is optional.
    ``leak`` > 0 moves the two integrator poles to s = −leak: the thesis
    shifts the leader's marginal poles this way in §5.7.2 so that the
    synthesis LMI is feasible.

    States: position (m), velocity (m/s), acceleration (m/s²).
    """

    parameters = (
        Parameter("tau", 0.1, "s", doc="actuator time constant τ"),
        Parameter("x0", 0.0, "m", doc="initial position", initial=True),
        Parameter("v0", 0.0, "m/s", doc="initial velocity", initial=True),
        Parameter("leak", 0.0, "1/s", doc="moves the two integrator poles to s = -leak (the pole shift of §5.7.2)"),
    )

    def setup(self):
        if self.params["leak"] < 0:
            from meshflight.components.errors import ParameterError
            raise ParameterError(f"parameter 'leak' of block {self.name!r} (LagVehicle) must be ≥ 0", block=self.name,
                                 where=("params", "leak"))
        if self.params["tau"] <= 0:
            from meshflight.components.errors import ParameterError
            raise ParameterError(f"parameter 'tau' of block {self.name!r} (LagVehicle) must be positive, "
                                 f"got {self.params['tau']}", block=self.name, where=("params", "tau"))
        self.declare_input("accel", 1, "m/s2")
        self.declare_input("disturbance", 1, "m/s2", optional=True)
        self.declare_continuous_state("position", 1, self.params["x0"], "m")
        self.declare_continuous_state("velocity", 1, self.params["v0"], "m/s")
        self.declare_continuous_state("acceleration", 1, 0.0, "m/s2")
        for name, unit in (("position", "m"), ("velocity", "m/s"), ("acceleration", "m/s2")):
            self.declare_output(name, 1, unit, feedthrough=())

    def derivatives(self, t, xc, xd, u, theta):
        tau, eps = self.params["tau"], self.params["leak"]
        return ca.vertcat(xc[1] - eps * xc[0], xc[2] - eps * xc[1], (u["accel"] + u["disturbance"] - xc[2]) / tau)

    def output(self, t, xc, xd, u, theta):
        return {"position": xc[0], "velocity": xc[1], "acceleration": xc[2]}


@register
class PointMass(Block):
    """Point mass, H(s) = 1/s²: the input is the acceleration (thesis §2.3).

    States: position (m), velocity (m/s).
    """

    parameters = (
        Parameter("x0", 0.0, "m", doc="initial position", initial=True),
        Parameter("v0", 0.0, "m/s", doc="initial velocity", initial=True),
    )

    def setup(self):
        self.declare_input("accel", 1, "m/s2")
        self.declare_input("disturbance", 1, "m/s2", optional=True)
        self.declare_continuous_state("position", 1, self.params["x0"], "m")
        self.declare_continuous_state("velocity", 1, self.params["v0"], "m/s")
        self.declare_output("position", 1, "m", feedthrough=())
        self.declare_output("velocity", 1, "m/s", feedthrough=())

    def derivatives(self, t, xc, xd, u, theta):
        return ca.vertcat(xc[1], u["accel"] + u["disturbance"])

    def output(self, t, xc, xd, u, theta):
        return {"position": xc[0], "velocity": xc[1]}
