"""Model-exchange FMUs with event indicators through the compiled integrator (issue 13 items 1 and 9).

References: the closed form of the bouncing ball's impacts, ``fmpy.simulate_fmu`` (CVode, rtol 1e-10),
and the scipy DOP853 path (``MESHFLIGHT_FMU_LOOP=python``) at the same tolerances.  Fixtures: the ball of
tests/resources/fmi_events as FMI 2 and FMI 3 ME (der(h) = v, der(v) = −g, z = h, h = 0, v = −e v at an
impact; optional kick at t_kick announced by nextEventTime; optional step events).
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from fmi_fixtures import build_fmu  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.stepping import FmuInstance  # noqa: E402

H = 0.01
G, E = 9.81, 0.8      # bball.xml start values; h(0) = 1 m, v(0) = 0


@pytest.fixture(scope="module", params=["bball", "bball3"], ids=["fmi2", "fmi3"])
def bball(request, tmp_path_factory):
    return build_fmu(request.param, tmp_path_factory.mktemp(request.param))


def _steps(path, monkeypatch, loop=None, n=300, **starts):
    """Step one ball instance n times; ``(events, h, v, n_bounce per step, whether it ran in C)``."""
    if loop:
        monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", loop)
    else:
        monkeypatch.delenv("MESHFLIGHT_FMU_LOOP", raising=False)
    inst = FmuInstance(FmuBlock("ball", path=path, **starts))
    rows = []
    try:
        compiled = inst._compiled_me() is not None
        for k in range(n):
            inst.do_step(k * H, H)
            rows.append(inst.get_outputs((k + 1) * H))
    finally:
        inst.free()
    rows = np.array(rows)
    return inst.events, rows[:, 0], rows[:, 1], rows[:, 2], compiled


def _closed_impacts(t_final=3.0):
    v1, out = math.sqrt(2 * G), [math.sqrt(2 / G)]
    while out[-1] + 2 * E ** len(out) * v1 / G <= t_final:
        out.append(out[-1] + 2 * E ** len(out) * v1 / G)
    return np.array(out)


def test_state_events_in_c_match_the_closed_form_fmpy_and_scipy(bball, monkeypatch):
    ev, h, v, nb, compiled = _steps(bball, monkeypatch)
    assert compiled                                       # event indicators no longer force scipy
    t_ev = np.array([t for t, kind in ev if kind == "state"])
    np.testing.assert_allclose(t_ev, _closed_impacts(), atol=1e-9)
    ref = fmpy.simulate_fmu(bball, stop_time=3.0, relative_tolerance=1e-10, output_interval=H,
                            output=["h", "v", "n_bounce"])
    np.testing.assert_allclose(t_ev, ref["time"][1:][np.diff(ref["n_bounce"]) > 0], atol=1e-6)
    grid = ref[np.abs(ref["time"] / H - np.round(ref["time"] / H)) < 1e-6]
    k = np.round(grid["time"] / H)
    grid = grid[np.r_[k[1:] != k[:-1], True]][1:]          # fmpy's last row at each t_k, k = 1..300
    np.testing.assert_allclose(h, grid["h"], atol=1e-4)
    np.testing.assert_allclose(v, grid["v"], atol=1e-4)
    np.testing.assert_array_equal(nb, grid["n_bounce"])
    ev_s, h_s, v_s, nb_s, compiled_s = _steps(bball, monkeypatch, "python")
    assert not compiled_s
    np.testing.assert_allclose(t_ev, [t for t, kind in ev_s if kind == "state"], atol=1e-11)
    np.testing.assert_allclose(h, h_s, atol=1e-8)
    np.testing.assert_allclose(v, v_s, atol=1e-8)
    np.testing.assert_array_equal(nb, nb_s)


def test_time_and_step_events_in_c_match_scipy(bball, monkeypatch):
    kick = dict(t_kick=1.0, dv=2.0)
    ev, h, v, nb, _ = _steps(bball, monkeypatch, n=150, **kick)
    assert [t for t, kind in ev if kind == "time"] == [pytest.approx(1.0, abs=1e-12)]
    # the kick: v jumps by dv over the step ending at t = 1 s (no impact in [0.99, 1])
    assert abs((v[99] - v[98]) - (2.0 - G * H)) < 1e-9
    for starts in (kick, dict(kick, step_events=1.0)):
        ev, h, v, nb, _ = _steps(bball, monkeypatch, n=150, **starts)
        ev_s, h_s, v_s, nb_s, _ = _steps(bball, monkeypatch, "python", n=150, **starts)
        np.testing.assert_allclose([t for t, k in ev if k == "state"], [t for t, k in ev_s if k == "state"],
                                   atol=1e-11)
        np.testing.assert_allclose(h, h_s, atol=1e-8)
        np.testing.assert_allclose(v, v_s, atol=1e-8)
        np.testing.assert_array_equal(nb, nb_s)
    assert sum(k == "step" for _, k in ev) > 150           # a step event after every accepted step


def test_sign_change_across_a_communication_point_is_an_event_at_its_start(bball, monkeypatch):
    # as if the inputs had jumped: the indicator's sign at the end of the last step (−1) differs from the
    # one at t0 (h > 0), so the event comes first, at t0, before anything is integrated (both paths)
    for loop in (None, "python"):
        if loop:
            monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", loop)
        else:
            monkeypatch.delenv("MESHFLIGHT_FMU_LOOP", raising=False)
        inst = FmuInstance(FmuBlock("ball", path=bball))
        try:
            inst.do_step(0.0, H)
            inst._sign_end = np.array([-1.0])
            inst.do_step(H, H)
            assert inst.events == [(pytest.approx(H, abs=1e-15), "state")]
            assert abs(inst.get_outputs(2 * H)[0] - (1 - G * (2 * H) ** 2 / 2)) < 1e-12   # the ball flies on
        finally:
            inst.free()


def test_a_failing_call_inside_the_c_loop_is_named(tmp_path, monkeypatch):
    # the ball's XML declares 2 event indicators, its C returns fmi2Error for any count but 1
    path = build_fmu("bball", tmp_path, fmu_name="bball_nz2",
                     xml_edit=lambda x: x.replace('numberOfEventIndicators="1"', 'numberOfEventIndicators="2"'))
    from meshflight.errors import FMUError
    for loop, what in ((None, "failed at t = 0 s (compiled integrator)"), ("python", "returned Error at t = 0 s")):
        if loop:
            monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", loop)
        else:
            monkeypatch.delenv("MESHFLIGHT_FMU_LOOP", raising=False)
        inst = FmuInstance(FmuBlock("ball", path=path))
        try:
            with pytest.raises(FMUError, match=re.escape(f"block 'ball': fmi2GetEventIndicators {what}")):
                inst.do_step(0.0, H)
        finally:
            inst.free()
