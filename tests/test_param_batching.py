"""The master batches blocks of one structure whose data parameters differ (issue 12, item 1): one casadi map
with the parameter vectors stacked, the same numbers as each block alone."""
from __future__ import annotations

import casadi as ca
import numpy as np

import meshflight as mf
from meshflight.components.base import Block, Parameter
from meshflight.components.sources import Constant
from meshflight.solvers.cosim import _Engine
from meshflight.topologies.diagram import Diagram


class DragVehicle(Block):
    """ẋ = v, v̇ = u − c v|v| (quadratic drag: nonlinear, so the master maps its casadi functions)."""

    type_name = "DragVehicle"
    parameters = (Parameter("c", 0.1, "1/m", doc="drag coefficient"),)

    def setup(self):
        self.declare_input("accel", 1, "m/s2")
        self.declare_continuous_state("position", 1, 0.0, "m")
        self.declare_continuous_state("velocity", 1, 0.0, "m/s")
        self.declare_output("velocity", 1, "m/s", feedthrough=())

    def derivatives(self, t, xc, xd, u, theta):
        return ca.vertcat(xc[1], u["accel"] - self.params["c"] * xc[1] * ca.fabs(xc[1]))

    def output(self, t, xc, xd, u, theta):
        return {"velocity": xc[1]}


def _diagram(cs):
    d = Diagram(sample_time=0.05)
    d.add(Constant("u", value=2.0, unit="m/s2"))
    for i, c in enumerate(cs):
        d.add(DragVehicle(f"v{i}", c=c))
        d.connect("u.y", f"v{i}.accel")
    return d


def test_different_drag_coefficients_are_one_batch_equal_to_each_alone():
    cs = [0.05, 0.2, 0.8]
    d = _diagram(cs)
    groups = [g for g in _Engine(d).groups if g.kind == "casadi"]
    assert len(groups) == 1 and groups[0].nb == 3
    r = mf.simulate(d, 4.0)
    for i, c in enumerate(cs):
        alone = mf.simulate(_diagram([c]), 4.0)
        assert np.array_equal(r[f"v{i}.velocity"], alone["v0.velocity"])
        # terminal velocity sqrt(u/c) (v̇ = 0), approached from below
        assert r[f"v{i}.velocity"][-1] <= np.sqrt(2.0 / c) + 1e-9


def test_an_ensemble_of_the_batch_equals_the_single_run():
    d = _diagram([0.05, 0.8])
    single = mf.simulate(d, 2.0)
    many = mf.simulate(d, 2.0, runs=3)
    for r in range(3):                 # no channels: every run is the single run (to the ensemble's rounding)
        for i in range(2):
            np.testing.assert_allclose(many.run(r)[f"v{i}.velocity"], single[f"v{i}.velocity"], rtol=0, atol=1e-12)
