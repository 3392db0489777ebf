"""Issue 13 audit: a model-exchange FMU without continuous states but with event indicators.

It used to take the Python path, which never called ``completedIntegratorStep`` (so its step events
were ignored without a word); it now runs through the compiled integrator (``fmus/c/mf_me.c``), one
step per segment, and both paths call ``completedIntegratorStep`` after every step.  The fixture
``tests/resources/fmi_audit/switch.c`` has the indicator z = t − t_sw and records the time it was
set to at its event.  References: the closed form (the event at t_sw), ``fmpy.simulate_fmu`` (CVode,
which reports t_event = t_sw), and the scipy path (``MESHFLIGHT_FMU_LOOP=python``).
"""
from __future__ import annotations

import os

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from fmi_fixtures import build_fmu  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.stepping import FmuInstance  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402

H, STEPS = 0.01, 30
T_SW = 0.1234567          # switch.xml's start value of t_sw
AUDIT = os.path.join(os.path.dirname(__file__), "resources", "fmi_audit")


@pytest.fixture(scope="module")
def switch(tmp_path_factory):
    return build_fmu("switch", tmp_path_factory.mktemp("switch"), resources=AUDIT)


def _run(path, monkeypatch, loop, **starts):
    if loop == "python":
        monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", "python")
    else:
        monkeypatch.delenv("MESHFLIGHT_FMU_LOOP", raising=False)
    inst = FmuInstance(FmuBlock("sw", path=path, **starts))
    try:
        for k in range(STEPS):
            inst.do_step(k * H, H)
        compiled = inst._compiled_me() is not None
        y, n_events, n_steps, t_event = inst.get_outputs(STEPS * H)
        return compiled, list(inst.events), (y, n_events, n_steps, t_event)
    finally:
        inst.free()


def test_stateless_event_fmu_runs_compiled_and_matches_closed_form_fmpy_and_scipy(switch, monkeypatch):
    compiled, events, (y, n_events, n_steps, t_event) = _run(switch, monkeypatch, "compiled")
    assert compiled
    assert [k for _, k in events] == ["state"]
    assert abs(events[0][0] - T_SW) <= 1e-12 and abs(t_event - T_SW) <= 1e-12          # closed form
    ref = fmpy.simulate_fmu(switch, stop_time=STEPS * H, output_interval=H, relative_tolerance=1e-10,
                            output=["y", "t_event"])
    assert abs(t_event - ref["t_event"][-1]) < 1e-9 and y == ref["y"][-1] == 1.0
    assert n_steps == STEPS               # completedIntegratorStep once per step (it was never called)
    assert n_events == 2                  # the initial event iteration and the state event
    py_compiled, py_events, py_out = _run(switch, monkeypatch, "python")
    assert not py_compiled
    np.testing.assert_allclose([t for t, _ in py_events], [t for t, _ in events], atol=1e-15)
    assert py_out == (y, n_events, n_steps, t_event)


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_step_events_of_a_stateless_fmu_are_handled(switch, monkeypatch, loop):
    _, events, (y, n_events, n_steps, t_event) = _run(switch, monkeypatch, loop, step_events=1.0)
    kinds = [k for _, k in events]
    assert kinds.count("step") == STEPS and kinds.count("state") == 1
    assert n_events == 2 + STEPS and n_steps == STEPS and abs(t_event - T_SW) <= 1e-12


def test_stateless_event_fmu_in_a_diagram_switches_at_the_first_point_after_t_sw(switch, monkeypatch):
    monkeypatch.delenv("MESHFLIGHT_FMU_LOOP", raising=False)
    d = Diagram(sample_time=H, name="sw")
    d.add(FmuBlock("sw", path=switch))
    r = simulate(d.build(), STEPS * H)
    k = int(np.ceil(T_SW / H))            # 13: y is recorded 0 up to t = 0.12, 1 from t = 0.13
    np.testing.assert_array_equal(r["sw.y"], (np.arange(STEPS + 1) >= k).astype(float))
