"""Model-exchange FMUs with events, and directional derivatives that are cross-checked.

Fixtures are hand-written C FMUs (tests/resources/fmi_events), compiled here
with gcc against the FMI 2 headers fmpy ships; the tests skip without gcc.
References: ``fmpy.simulate_fmu`` (CVode, rtol 1e-10) and closed forms.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from fmi_fixtures import build_fmu  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.stepping import FmuInstance  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402

H = 0.01          # communication step
G, E = 9.81, 0.8  # bball.xml start values of g and e; h(0) = 1 m, v(0) = 0


@pytest.fixture(scope="module", params=["bball", "bball3"], ids=["fmi2", "fmi3"])
def bball(request, tmp_path_factory):
    """The same ball as an FMI 2.0 and an FMI 3.0 model-exchange FMU."""
    return build_fmu(request.param, tmp_path_factory.mktemp(request.param))


def _fmpy(path, t_final=3.0, **starts):
    return fmpy.simulate_fmu(path, stop_time=t_final, relative_tolerance=1e-10, output_interval=H,
                             start_values=starts, output=["h", "v", "n_bounce"])


def _on_grid(ref, n):
    """fmpy's rows at t_k = k H (it also records before and after each event): the last row per t_k."""
    ref = ref[np.abs(ref["time"] / H - np.round(ref["time"] / H)) < 1e-6]
    k = np.round(ref["time"] / H)
    rows = ref[np.r_[k[1:] != k[:-1], True]]
    assert len(rows) == n
    return rows


def _event_times(ref):
    nb = ref["n_bounce"]
    return ref["time"][1:][np.diff(nb) > 0]


def _run(path, t_final=3.0, **starts):
    d = Diagram(sample_time=H, name="ball")
    d.add(FmuBlock("ball", path=path, **starts))
    return simulate(d.build(), t_final)


def test_bouncing_ball_state_events_match_closed_form_and_fmpy(bball):
    b = FmuBlock("ball", path=bball)
    inst = FmuInstance(b)
    try:
        for k in range(300):
            inst.do_step(k * H, H)
    finally:
        inst.free()
    t_events = np.array([t for t, kind in inst.events if kind == "state"])
    # closed form: first impact at √(2 h0/g), then flights of 2 eᵏ v1 / g with v1 = √(2 g h0)
    v1 = math.sqrt(2 * G)
    closed = [math.sqrt(2 / G)]
    while True:
        nxt = closed[-1] + 2 * E ** len(closed) * v1 / G
        if nxt > 3.0:
            break
        closed.append(nxt)
    assert len(t_events) == len(closed) == 6
    np.testing.assert_allclose(t_events, closed, atol=1e-9)
    ref = _fmpy(bball)
    np.testing.assert_allclose(t_events, _event_times(ref), atol=1e-6)     # the bound


def test_bouncing_ball_block_in_a_diagram_matches_fmpy(bball):
    r = _run(bball)
    ref = _on_grid(_fmpy(bball), len(r.time))
    assert r["ball.h"].min() > -1e-9           # it no longer falls through the floor (issue 13: -43.1 m)
    np.testing.assert_allclose(r["ball.h"], ref["h"], atol=1e-4)
    np.testing.assert_allclose(r["ball.v"], ref["v"], atol=1e-4)
    np.testing.assert_array_equal(r["ball.n_bounce"], ref["n_bounce"])


def test_time_event_and_step_events_match_fmpy(bball):
    # a kick v += 2 m/s at t = 1 s, announced by nextEventTime; step_events = 1 makes every
    # completedIntegratorStep ask for event mode (which must change nothing else)
    starts = dict(t_kick=1.0, dv=2.0, step_events=1.0)
    r = _run(bball, **starts)
    ref = _on_grid(_fmpy(bball, **starts), len(r.time))
    np.testing.assert_allclose(r["ball.h"], ref["h"], atol=1e-4)
    np.testing.assert_allclose(r["ball.v"], ref["v"], atol=1e-4)
    k = int(round(1.0 / H))
    # the kick: v jumps by dv over the step ending at t = 1 s; the value recorded at an event time is
    # the one after the event (fmpy's last row there too); no bounce in [0.99, 1] (n_bounce unchanged)
    assert r["ball.n_bounce"][k] == r["ball.n_bounce"][k - 1]
    assert abs((r["ball.v"][k] - r["ball.v"][k - 1]) - (2.0 - G * H)) < 1e-9
    assert r["ball.n_step"][-1] > 0            # step events were handled
    b = FmuBlock("ball", path=bball, t_kick=1.0, dv=2.0)
    inst = FmuInstance(b)
    try:
        for j in range(150):
            inst.do_step(j * H, H)
    finally:
        inst.free()
    assert [t for t, kind in inst.events if kind == "time"] == [pytest.approx(1.0, abs=1e-12)]


# -- directional derivatives ----------------------------------------------------------------
A_LAG = 0.3   # lag.xml start value of a: der(x) = (k u - x) / a, y = x, x(0) = 0.5, k(0) = 1


@pytest.mark.parametrize("wrong", [False, True])
def test_wrong_directional_derivative_is_caught_and_replaced(tmp_path, wrong):
    path = build_fmu("lag", tmp_path, defines=("WRONG_DERIVATIVE",) if wrong else (),
                     fmu_name="lag_wrong" if wrong else "lag")
    b = FmuBlock("lag", path=path)
    assert b.jacobian_method == "directional"
    x, u = np.array([0.5]), np.array([0.2, 1.0])     # inputs (u, k)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lin = b.linearize_block(x, np.zeros(0), u, 0)
    msgs = [str(w.message) for w in caught]
    # closed form of der(x) = (k u - x)/a, y = x at u = 0.2, k = 1: A = -1/a, B = [k/a, u/a], C = 1, D = 0
    np.testing.assert_allclose(lin["Acc"], [[-1 / A_LAG]], rtol=1e-8)
    np.testing.assert_allclose(lin["Bc"], [[1 / A_LAG, 0.2 / A_LAG]], rtol=1e-8)
    np.testing.assert_allclose(lin["Cc"], [[1.0]], atol=1e-8)
    np.testing.assert_allclose(lin["D"], [[0.0, 0.0]], atol=1e-8)
    if wrong:
        assert len(msgs) == 1 and "d y / d x = 0" in msgs[0] and "central differences (1)" in msgs[0]
        assert lin["method"] == b.jacobian_method == "central"
        lin2 = b.linearize_block(x, np.zeros(0), u, 0)     # checked once: no second warning, still central
        assert lin2["method"] == "central"
    else:
        assert msgs == [] and lin["method"] == "directional"


def test_clocked_fmu_is_refused_naming_the_clock(tmp_path):
    import zipfile
    from meshflight.errors import FMUError
    src = build_fmu("bball3", tmp_path)
    dst = tmp_path / "clocked.fmu"
    clock = ('<Clock name="tick" valueReference="50" causality="local" variability="discrete" '
             'intervalVariability="constant" intervalDecimal="0.1"/>\n  </ModelVariables>')
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b"</ModelVariables>", clock.encode())
            zo.writestr(item, data)
    with pytest.raises(FMUError, match=r"clocked\.fmu: block 'ball': variable 'tick' is a Clock"):
        FmuBlock("ball", path=str(dst))


def test_discrete_input_of_a_model_exchange_fmu_is_set_in_event_mode(tmp_path):
    # lag.c returns fmi2Error when its discrete input k is set in continuous-time mode (FMI 2.0)
    from meshflight.components import Constant, Step
    path = build_fmu("lag", tmp_path)
    d = Diagram(sample_time=H, name="lag")
    d.add(Constant("u", value=1.0))
    d.add(Step("k", t_step=0.505, initial=1.0, final=2.0))   # k = 2 from the grid point t = 0.51 s on
    d.add(FmuBlock("lag", path=path))
    d.connect("u.y", "lag.u")
    d.connect("k.y", "lag.k")
    r = simulate(d.build(), 1.0)
    t = r.time
    # closed form: x' = (k - x)/a, x(0) = 0.5; k = 1 before 0.51 s, 2 after
    x1 = 1.0 - 0.5 * np.exp(-t / A_LAG)
    x51 = 1.0 - 0.5 * np.exp(-0.51 / A_LAG)
    x2 = 2.0 + (x51 - 2.0) * np.exp(-(t - 0.51) / A_LAG)
    np.testing.assert_allclose(r["lag.y"], np.where(t < 0.51 - 1e-9, x1, x2), atol=1e-8)
