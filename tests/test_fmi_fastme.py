"""The compiled integrator for model-exchange FMUs without event indicators (issue 13 item 9, fmus/fastme.py).

References: closed forms of the fixtures' ODEs, and the scipy DOP853 path (``MESHFLIGHT_FMU_LOOP=python``)
at the same tolerances.  Fixtures: the lag of tests/resources/fmi_events (FMI 2 ME, der(x) = (k u − x)/a,
a = 0.3, k = 1, x0 = 0.5), a LagVehicle exported as FMI 3 ME.  FMUs with event indicators:
tests/test_fmi_me_events_fast.py.
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fmpy")

from fmi_fixtures import build_fmu  # noqa: E402
from meshflight.components import block_type  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.stepping import FmuInstance  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402


def _lag_run(path, monkeypatch, loop=None):
    if loop:
        monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", loop)
    else:
        monkeypatch.delenv("MESHFLIGHT_FMU_LOOP", raising=False)
    d = Diagram(sample_time=0.05, name="lag")
    d.add(block_type("Constant")("cu", value=1.0))
    d.add(FmuBlock("lag", path=path))
    d.connect("cu.y", "lag.u")
    return simulate(d.build(), 1.0)


def test_lag_through_the_compiled_integrator_matches_the_closed_form_and_scipy(tmp_path, monkeypatch):
    path = build_fmu("lag", tmp_path)
    inst = FmuInstance(FmuBlock("lag", path=path))
    try:
        assert inst._compiled_me() is not None          # no event indicators: the C path
    finally:
        inst.free()
    fast, slow = _lag_run(path, monkeypatch), _lag_run(path, monkeypatch, "python")
    x = 1.0 + (0.5 - 1.0) * np.exp(-fast.time / 0.3)    # x(t) = k u + (x0 − k u) e^{−t/a}
    np.testing.assert_allclose(fast["lag.y"], x, atol=1e-9)
    np.testing.assert_allclose(fast["lag.y"], slow["lag.y"], atol=1e-9)


def test_step_event_requested_after_a_compiled_step_is_handled(tmp_path, monkeypatch):
    path = build_fmu("lag", tmp_path, defines=("STEP_EVENT",), fmu_name="lag_step")
    monkeypatch.delenv("MESHFLIGHT_FMU_LOOP", raising=False)
    inst = FmuInstance(FmuBlock("lag", path=path))
    try:
        inst.set_inputs(np.array([1.0, 1.0]))
        for k in range(20):
            inst.do_step(0.05 * k, 0.05)
        steps = [t for t, kind in inst.events if kind == "step"]
        assert len(steps) == 1
        # the event follows the first accepted step ending above 0.8: x(t_s) > 0.8 (closed form), and the
        # solution goes on unchanged to x(1) = 1 − 0.5 e^{−1/0.3}
        assert 1.0 - 0.5 * np.exp(-steps[0] / 0.3) > 0.8
        assert abs(inst.get_states()[0] - (1.0 - 0.5 * np.exp(-1.0 / 0.3))) < 1e-9
    finally:
        inst.free()


def test_exported_me_vehicle_matches_the_closed_form(tmp_path, monkeypatch):
    # LagVehicle (tau = 0.1) from rest with accel = 1: x(t) = t²/2 − τt + τ²(1 − e^(−t/τ))
    from meshflight.fmus.export import export_fmu
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    path = export_fmu(block_type("LagVehicle")("v", tau=0.1), str(tmp_path / "v.fmu"), fmi_version=3,
                      interface="me", sample_time=0.01)
    d = Diagram(sample_time=0.01, name="v")
    d.add(block_type("Constant")("c", value=1.0))
    d.add(FmuBlock("v", path=path))
    d.connect("c.y", "v.accel")
    r = simulate(d.build(), 2.0)
    t = r.time
    np.testing.assert_allclose(r["v.position"], t * t / 2 - 0.1 * t + 0.01 * (1 - np.exp(-t / 0.1)), atol=1e-9)
