"""A sampled block exported as FMI 3 model exchange keeps its sampling (issue 13, item 6).

(FMI 2 model exchange does the same with ``fmi2NewDiscreteStates``: tests/test_fmi_audit_me.py.)

The FMU announces a time event every h (``nextEventTime``); at the event t_k its discrete state takes
the value computed at t_{k-1} and the next one is computed from the values at t_k — the order of the
co-simulation step.  References: the closed form of the DiscreteStateSpace recursion (computed here),
``fmpy.simulate_fmu`` on the same FMU, and the native diagram (simulated blockwise, as FMU diagrams are).
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fmpy")

from meshflight.components import block_type  # noqa: E402
from meshflight.components.errors import FMUError  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.export import export_fmu  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402

A, B, C, D = np.array([[0.5, 0.1], [0.0, 0.8]]), np.array([[1.0], [0.5]]), np.array([[-0.3, -0.2]]), -0.4
X0, H = [0.2, -0.1], 0.1


def _controller():
    return block_type("DiscreteStateSpace")("k", A=A.tolist(), B=B.tolist(), C=C.tolist(), D=[[D]], x0=X0)


@pytest.fixture(scope="module")
def me_fmu(tmp_path_factory):
    import os
    d = tmp_path_factory.mktemp("me_sampled")
    os.environ["MESHFLIGHT_CACHE"] = str(d / "cache")
    return export_fmu(_controller(), str(d / "k.fmu"), fmi_version=3, interface="me", sample_time=H)


def test_me_export_of_a_sampled_block_follows_the_recursion_and_fmpy(me_fmu):
    import fmpy
    from fmpy.validation import validate_fmu
    assert validate_fmu(me_fmu) == []
    d = Diagram(sample_time=H, name="open")
    d.add(block_type("Constant")("c", value=1.0))
    d.add(FmuBlock("k", path=me_fmu))
    d.connect("c.y", "k.u")
    r = simulate(d.build(), 1.0)
    x, want = np.array(X0), []
    for _ in r.time:                      # y(k) = C xd(k) + D u, xd(k+1) = A xd(k) + B u, u = 1
        want.append(float((C @ x)[0]) + D)
        x = A @ x + B[:, 0]
    np.testing.assert_allclose(r["k.y"], want, atol=1e-12)
    res = fmpy.simulate_fmu(me_fmu, stop_time=1.0, output_interval=H, start_values={"u": 1.0}, output=["y"])
    # fmpy records each time event twice (before, after); the value after the event at t_k is y(k)
    after = {}
    for t, y in zip(res["time"], res["y"]):
        after[round(float(t) / H)] = float(y)
    np.testing.assert_allclose([after[k] for k in range(len(r.time))], want, atol=1e-12)


def test_closed_loop_through_the_me_fmu_equals_the_native_diagram(me_fmu):
    def loop(ctrl):
        d = Diagram(sample_time=H, name="loop")
        d.add(block_type("LagVehicle")("car", tau=0.5, x0=1.0))
        d.add(ctrl)
        d.connect("car.position", "k.u")
        d.connect("k.y", "car.accel")
        return d.build()
    native = simulate(loop(_controller()), 3.0, method="blockwise")
    fmu = simulate(loop(FmuBlock("k", path=me_fmu)), 3.0)
    for name in ("car.position", "car.velocity", "k.y"):
        np.testing.assert_allclose(fmu[name], native[name], atol=1e-9, err_msg=name)


def test_self_sampled_me_fmu_is_not_linearized_as_continuous(me_fmu):
    b = FmuBlock("k", path=me_fmu)
    assert b.self_sampled and b.n_disc == 0
    with pytest.raises(FMUError, match="samples its discrete states itself .* use its co-simulation export"):
        b.linearize_block(np.zeros(0), np.zeros(0), np.zeros(1), 0)


def test_delay_channel_exported_as_me_delays_by_its_steps(tmp_path):
    # a ramp r(t) = t through a 2-step DelayChannel: y(t_k) = r(t_{k-2}) = t_k - 2h after two steps of the
    # initial value 0 (the native block's semantics), through the FMI 3 ME export the same to 1e-12
    z = block_type("DelayChannel")("z", steps=2)
    path = export_fmu(z, str(tmp_path / "z.fmu"), fmi_version=3, interface="me", sample_time=H)

    def diagram(block):
        d = Diagram(sample_time=H, name="delay")
        d.add(block_type("Ramp")("r"))
        d.add(block)
        d.connect("r.y", "z.u")
        return d.build()
    native = simulate(diagram(block_type("DelayChannel")("z", steps=2)), 1.0)
    fmu = simulate(diagram(FmuBlock("z", path=path)), 1.0)
    np.testing.assert_allclose(native["z.y"], np.maximum(native.time - 2 * H, 0.0), atol=1e-12)
    np.testing.assert_allclose(fmu["z.y"], native["z.y"], atol=1e-12)
