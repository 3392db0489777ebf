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


# -- FMI 2 model exchange of a sampled block (was refused; FMI 3 in tests/test_fmi_me_sampled.py) --------------
def _sampled_fmu(tmp_path, monkeypatch, block, name):
    from meshflight.fmus.export import export_fmu
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    return export_fmu(block, str(tmp_path / f"{name}.fmu"), fmi_version=2, interface="me", sample_time=0.1)


def test_fmi2_me_export_of_a_sampled_block_follows_the_recursion_and_fmpy(tmp_path, monkeypatch):
    from fmpy.validation import validate_fmu
    from meshflight.components import block_type
    from test_fmi_me_sampled import B, C, D, X0, A, _controller
    monkeypatch.delenv("MESHFLIGHT_FMU_LOOP", raising=False)
    path = _sampled_fmu(tmp_path, monkeypatch, _controller(), "k2")
    assert validate_fmu(path) == []
    d = Diagram(sample_time=0.1, name="open")
    d.add(block_type("Constant")("c", value=1.0))
    d.add(FmuBlock("k", path=path))
    d.connect("c.y", "k.u")
    r = simulate(d.build(), 1.0)
    x, want = np.array(X0), []
    for _ in r.time:                      # y(k) = C xd(k) + D u, xd(k+1) = A xd(k) + B u, u = 1 (closed form)
        want.append(float((C @ x)[0]) + D)
        x = A @ x + B[:, 0]
    np.testing.assert_allclose(r["k.y"], want, atol=1e-12)
    res = fmpy.simulate_fmu(path, stop_time=1.0, output_interval=0.1, start_values={"u": 1.0}, output=["y"])
    after = {round(float(t) / 0.1): float(y) for t, y in zip(res["time"], res["y"])}   # the value after each event
    np.testing.assert_allclose([after[k] for k in range(len(r.time))], want, atol=1e-12)
    b = FmuBlock("k", path=path)
    assert b.self_sampled and b.n_disc == 0          # refused by the linearizer, as the FMI 3 export
    from meshflight.errors import FMUError
    with pytest.raises(FMUError, match="samples its discrete states itself"):
        b.linearize_block(np.zeros(0), np.zeros(0), np.zeros(1), 0)


def test_fmi2_me_sampled_loop_and_delay_equal_the_native_diagram(tmp_path, monkeypatch):
    from meshflight.components import block_type
    from test_fmi_me_sampled import _controller
    path = _sampled_fmu(tmp_path, monkeypatch, _controller(), "k2")

    def loop(ctrl):
        d = Diagram(sample_time=0.1, name="loop")
        d.add(block_type("LagVehicle")("car", tau=0.5, x0=1.0))
        d.add(ctrl)
        d.connect("car.position", "k.u")
        d.connect("k.y", "car.accel")
        return d.build()
    native = simulate(loop(_controller()), 3.0, method="blockwise")
    fmu = simulate(loop(FmuBlock("k", path=path)), 3.0)
    for name in ("car.position", "car.velocity", "k.y"):
        np.testing.assert_allclose(fmu[name], native[name], atol=1e-9, err_msg=name)
    zp = _sampled_fmu(tmp_path, monkeypatch, block_type("DelayChannel")("z", steps=2), "z2")

    def delay(block):
        d = Diagram(sample_time=0.1, name="delay")
        d.add(block_type("Ramp")("r"))
        d.add(block)
        d.connect("r.y", "z.u")
        return d.build()
    out = simulate(delay(FmuBlock("z", path=zp)), 1.0)
    np.testing.assert_allclose(out["z.y"], np.maximum(out.time - 0.2, 0.0), atol=1e-12)     # y(t_k) = r(t_{k-2})
