"""Typed FMU variables (FMI 2 Integer/Boolean/Enumeration, FMI 3 Float32/IntN/UIntN/Boolean/Enumeration),
outputs that alias states, and co-simulation FMUs linearized through their own interface.

Fixtures are hand-written C FMUs (tests/resources/fmi_typed, tests/resources/fmi_events) compiled
here with gcc against the headers fmpy ships.  Every expected number is the fixture's own formula
(its header comment), computed here independently (numpy float32 for Float32), or a closed form.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

pytest.importorskip("fmpy")

from fmi_fixtures import RESOURCES, TYPED, build_fmu  # noqa: E402
from meshflight.components import block_type  # noqa: E402
from meshflight.components.errors import FMUError  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.stepping import FmuInstance  # noqa: E402
from meshflight.fmus.typecast import TypeCast  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402

TAU, X0 = 0.4, 0.5      # typed2.xml start values of tau and x


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("typed")
    return dict(typed2=build_fmu("typed2", d, resources=TYPED), typed3=build_fmu("typed3", d, resources=TYPED),
                nostate=build_fmu("typed2", d, resources=TYPED, defines=("NO_STATE",), fmu_name="nostate",
                                  xml_edit=lambda s: s.replace('canGetAndSetFMUstate="true"',
                                                               'canGetAndSetFMUstate="false"')),
                d=d)


def _io(path, u, name="t"):
    inst = FmuInstance(FmuBlock(name, path=path))
    try:
        inst.set_inputs(np.array(u, float))
        return inst.get_outputs(0.0)
    finally:
        inst.free()


def test_fmi3_typed_inputs_and_outputs_use_their_own_functions(fmus):
    # typed3.c answers fmi3Error to a value reference of another type: each value went through its
    # own fmi3Set<Type>/fmi3Get<Type>.  Expected values: the formulas of typed3.c's header.
    b = FmuBlock("t", path=fmus["typed3"])
    assert list(b.inputs) == ["u32", "i8", "u16", "i64", "b", "e", "u"]
    assert b.outputs["y32"].unit == "m" and b.outputs["y32"].feedthrough == ("u32",)
    u = [0.1, -5, 65534, 2 ** 40, 1, 2, 0.25]
    y = _io(fmus["typed3"], u)
    assert y[0] == float(np.float32(2) * np.float32(0.1))     # 0.20000000298023224: rounded to float32 once
    assert y[0] != 0.2
    np.testing.assert_array_equal(y[1:], [5, 65535, 3 * 2 ** 40, 0, 2, 0.25 + 2 * -5])


@pytest.mark.parametrize("k, value, message", [
    (1, -5.5, "variable 'i8' (Int8) needs an integral value, got -5.5"),
    (1, 200, "variable 'i8' (Int8) cannot hold 200 (range -128 … 127)"),
    (2, -1, "variable 'u16' (UInt16) cannot hold -1 (range 0 … 65535)"),
    (4, 0.5, "variable 'b' (Boolean) needs 0 or 1, got 0.5"),
    (5, 3, "variable 'e' (Enumeration) has no item 3 (items: 1, 2)"),
    (0, 1e39, "variable 'u32' (Float32) cannot hold 1e+39"),
])
def test_fmi3_value_that_the_type_cannot_hold_is_refused_naming_the_variable(fmus, k, value, message):
    u = [0.1, -5, 7, 2, 1, 2, 0.25]
    u[k] = value
    with pytest.raises(FMUError, match="block 't'") as e:
        _io(fmus["typed3"], u)
    assert message in str(e.value) and "at t = 0 s" in str(e.value)


def test_fmi2_integer_boolean_enumeration_ports_in_a_diagram(fmus):
    # n = 3 (Integer), mode = 2 (Enumeration "mid"), b = 1 (Boolean), u = 1 through native Constants:
    # cnt = 2 n + mode = 8, flag = !b = 0; x follows x+ = u + (x - u) e^{-h/tau} (typed2.c), i.e. the
    # closed form x(t) = u + (x0 - u) e^{-t/tau} on the grid; y = 2 x + u; the alias output xo = x.
    h = 0.01
    d = Diagram(sample_time=h, name="typed")
    Const = block_type("Constant")
    for name, v in (("cu", 1.0), ("cn", 3.0), ("cm", 2.0), ("cb", 1.0)):
        d.add(Const(name, value=v))
    d.add(FmuBlock("t", path=fmus["typed2"]))
    d.connect("cu.y", "t.u")
    # a native (Real) output reaches a typed input only through an explicit TypeCast
    for src, port, typ in (("cn", "n", "Integer"), ("cm", "mode", "Enumeration"), ("cb", "b", "Boolean")):
        d.add(TypeCast(f"to_{port}", output_type=typ, declared_type="Mode" if port == "mode" else ""))
        d.connect(f"{src}.y", f"to_{port}.u")
        d.connect(f"to_{port}.y", f"t.{port}")
    r = simulate(d.build(), 1.0)
    x = 1.0 + (X0 - 1.0) * np.exp(-r.time / TAU)
    np.testing.assert_allclose(r["t.xo"], x, atol=1e-12)
    np.testing.assert_allclose(r["t.y"], 2 * x + 1.0, atol=1e-12)
    np.testing.assert_array_equal(r["t.cnt"], 8.0)
    np.testing.assert_array_equal(r["t.flag"], 0.0)


def test_fmi2_integer_input_fed_a_fractional_signal_is_refused(fmus):
    d = Diagram(sample_time=0.01, name="typed")
    d.add(block_type("Constant")("cn", value=2.5))
    d.add(FmuBlock("t", path=fmus["typed2"]))
    d.add(TypeCast("c", output_type="Integer"))         # rounding "none": the value is checked where it lands
    d.connect("cn.y", "c.u")
    d.connect("c.y", "t.n")
    with pytest.raises(FMUError, match=r"variable 'n' \(Integer\) needs an integral value, got 2.5"):
        simulate(d.build(), 0.1)


def test_typed_start_values_are_checked_and_set(fmus):
    # mode starts at 3 ("fast"): cnt = 2·0 + 3 with no input connected
    assert _io(fmus["typed2"], [0.0, 0, 3, 0])[2] == 3.0
    b = FmuBlock("t", path=fmus["typed2"], mode=3, n=-7, b=True)
    assert b.start_values == {"mode": 3.0, "n": -7.0, "b": 1.0}
    with pytest.raises(FMUError, match=r"start value: variable 'mode' \(Enumeration\) has no item 4"):
        FmuBlock("t", path=fmus["typed2"], mode=4)
    with pytest.raises(FMUError, match="variable 'label' is a String; only numeric start values"):
        FmuBlock("t", path=fmus["typed2"], label=1.0)
    with pytest.raises(FMUError, match=r"start value of 'tau' \(Real\) must be a number, got True"):
        FmuBlock("t", path=fmus["typed2"], tau=True)


@pytest.mark.parametrize("fixture, edit, message", [
    ("typed2", lambda s: s.replace('name="label" valueReference="30" causality="parameter" variability="fixed" '
                                   'initial="exact"', 'name="label" valueReference="30" causality="input" '
                                   'variability="discrete"'),
     "input variable 'label' is of type String; a String cannot be a meshflight signal"),
    ("typed3", lambda s: s.replace('<Float64 name="y" valueReference="62" causality="output" '
                                   'variability="continuous"/>', '<Binary name="y" valueReference="62" '
                                   'causality="output" variability="discrete"/>'),
     "output variable 'y' is of type Binary; a Binary cannot be a meshflight signal"),
])
def test_string_and_binary_signals_are_refused_naming_the_variable(fmus, fixture, edit, message):
    path = build_fmu(fixture, fmus["d"], resources=TYPED, fmu_name=f"{fixture}_bad", xml_edit=edit)
    with pytest.raises(FMUError) as e:
        FmuBlock("t", path=path)
    assert message in str(e.value) and "it cannot be connected" in str(e.value)


def test_unconnected_string_parameter_is_harmless(fmus):
    # typed2 has a String parameter 'label' (and typed3 a String 'tag'): loading and stepping work
    assert "label" not in FmuBlock("t", path=fmus["typed2"]).inputs
    assert _io(fmus["typed3"], [0, 0, 0, 0, 0, 1, 1.5])[-1] == 1.5


def test_cs_fmu_is_linearized_through_its_own_interface(fmus):
    # typed2 is co-simulation only with no directional derivatives: d x/dt = (u - x)/tau, so at (x0, u = 1)
    # A = -1/tau, B = 1/tau (closed form); y = 2x + u, xo = x (alias of x: exactly 1); the Integer and
    # Boolean outputs are piecewise constant (rows 0), and so are the columns of n, mode, b
    b = FmuBlock("t", path=fmus["typed2"])
    assert b.interface == "cs" and b.n_cont == 1 and b.jacobian_method == "central"
    lin = b.linearize_block(np.array([X0]), np.zeros(0), np.array([1.0, 3.0, 2.0, 1.0]), 0)
    np.testing.assert_allclose(lin["Acc"], [[-1 / TAU]], rtol=1e-7)
    np.testing.assert_allclose(lin["Bc"], [[1 / TAU, 0, 0, 0]], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(lin["Cc"], [[2.0], [1.0], [0.0], [0.0]], rtol=1e-8, atol=1e-12)
    assert lin["Cc"][1, 0] == 1.0                         # the alias row is exact, not a difference
    np.testing.assert_allclose(lin["D"], [[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], atol=1e-8)
    # offsets make the affine model exact at the operating point: f(x0, u) = (1 - x0)/tau
    f = lin["Acc"] @ [X0] + lin["Bc"] @ [1.0, 3, 2, 1] + lin["f0"]
    np.testing.assert_allclose(f, [(1.0 - X0) / TAU], rtol=1e-10)


def test_cs_fmu_without_get_set_state_or_directional_derivatives_is_refused(fmus):
    b = FmuBlock("t", path=fmus["nostate"])
    with pytest.raises(FMUError, match=r"neither directional derivatives nor get/set FMU state "
                                       r"\(canGetAndSetFMUstate=\"false\"\)"):
        b.linearize_block(np.array([X0]), np.zeros(0), np.zeros(4), 0)


def test_output_aliasing_a_state_gets_its_exact_jacobian_row(tmp_path):
    # lag.c with WRONG_DERIVATIVE, and y made an FMI 2 alias of the state x (valueReference 0): lag.c's
    # directional derivative of vr 0 is 0 (wrong), but an alias output is y = x, so C = 1, D = 0 exactly,
    # with no disagreement to warn about (der(x) = (k u - x)/a: A = -1/a, B = k/a with a = 0.3, k = 1)
    path = build_fmu("lag", tmp_path, defines=("WRONG_DERIVATIVE",), fmu_name="lag_alias", resources=RESOURCES,
                     xml_edit=lambda s: s.replace('name="y" valueReference="3"', 'name="y" valueReference="0"'))
    b = FmuBlock("lag", path=path)
    assert b.jacobian_method == "directional"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lin = b.linearize_block(np.array([0.5]), np.zeros(0), np.array([0.2, 1.0]), 0)
    assert b.jacobian_method == "directional" and lin["method"] == "directional"
    assert lin["Cc"].tolist() == [[1.0]] and lin["D"].tolist() == [[0.0, 0.0]]
    np.testing.assert_allclose(lin["Acc"], [[-1 / 0.3]], rtol=1e-12)
    np.testing.assert_allclose(lin["Bc"][0, 0], 1 / 0.3, rtol=1e-12)
    assert math.isclose(lin["y0"][0] + lin["Cc"][0, 0] * 0.5, 0.5)


def test_stateless_cs_fmu_is_linearized_on_fresh_instances(fmus):
    # typed3 is stateless, without directional derivatives or FMU state: y = u + 2 i8 gives D = 1 for u
    # (typed3.c); y32 = 2 u32 gives 2 (difference step 1e-3 for Float32, exact for a linear map up to float32
    # rounding 2^-23 relative); the integer columns and rows are zero
    b = FmuBlock("t", path=fmus["typed3"])
    lin = b.linearize_block(np.zeros(0), np.zeros(0), np.array([0.1, -5, 7, 2, 1, 2, 0.25]), 0)
    D = lin["D"]
    assert D.shape == (7, 7)
    assert abs(D[0, 0] - 2.0) < 1e-3 and D[6, 6] == pytest.approx(1.0, abs=1e-9)
    D[0, 0] = D[6, 6] = 0.0
    assert np.all(D == 0.0)


def test_cs_fmu_hiding_its_states_is_refused(fmus):
    # typed2 without ModelStructure/Derivatives: its state x is hidden; y = 2x + u responds to a change δ
    # of u by δ at once and by δ(1 + 2(1 - e^{-h/tau})) after one doStep, so it is not a static gain
    path = build_fmu("typed2", fmus["d"], resources=TYPED, fmu_name="hidden",
                     xml_edit=lambda s: s.replace('<Derivatives>\n      <Unknown index="2" dependencies="1 3"/>\n'
                                                  '    </Derivatives>\n', ''))
    b = FmuBlock("t", path=path)
    assert b.n_cont == 0
    with pytest.raises(FMUError, match="declares no states .* it has hidden states"):
        b.linearize_block(np.zeros(0), np.zeros(0), np.array([1.0, 0, 1, 0]), 0)


@pytest.mark.parametrize("version", [2, 3])
def test_sampled_cs_fmu_gives_the_native_discrete_model(tmp_path, monkeypatch, version):
    # issue 13: a diagram with a sampled controller linearized through FMUs is discrete at the same step
    # as natively (it was dt = 0 with the controller taken as a static gain).  The DiscreteStateSpace
    # exported as an FMI 2 or FMI 3 CS FMU is linearized through its own doStep and get/set FMU state; reference:
    # the native linearization of the same diagram (exact casadi Jacobians), to 1e-9.
    import meshflight as mf
    from meshflight.fmus.export import export_fmu
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    h = 0.1

    def loop(ctrl):
        d = Diagram(sample_time=h, name="loop")
        d.add(block_type("LagVehicle")("car", tau=0.5, x0=1.0))
        d.add(ctrl)
        d.connect("car.position", "k.u")
        d.connect("k.y", "car.accel")
        return d.build()
    k = block_type("DiscreteStateSpace")("k", A=[[0.5, 0.1], [0.0, 0.8]], B=[[1.0], [0.5]], C=[[-0.3, -0.2]],
                                         D=[[-0.4]], x0=[0.2, -0.1])
    fb = FmuBlock("k", path=export_fmu(k, str(tmp_path / "k.fmu"), fmi_version=version, interface="cs",
                                       sample_time=h))
    assert fb.n_disc == 2 and fb.is_discrete
    native = mf.linearize(loop(k), inputs=[], outputs=["car.position"], reduce=False, prune=False)
    fmu = mf.linearize(loop(fb), inputs=[], outputs=["car.position"], reduce=False, prune=False)
    assert native.dt == fmu.dt == h
    np.testing.assert_allclose(fmu.A[0], native.A[0], atol=1e-9)
    np.testing.assert_allclose(fmu.C[0], native.C[0], atol=1e-9)


def test_continuous_diagram_through_an_me_fmu_stays_continuous(tmp_path, monkeypatch):
    # dt = 0 through model-exchange FMUs: a LagVehicle exported as FMI 3 ME in a loop with a native
    # TransferFunction gives the native continuous model (dt = 0, A to 1e-9 with the FMU's checked
    # directional derivatives); reference: the native diagram's exact casadi linearization
    import meshflight as mf
    from meshflight.fmus.export import export_fmu
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))

    def loop(car):
        d = Diagram(sample_time=0.01, name="loop")
        d.add(car)
        d.add(block_type("TransferFunction")("k", num=[-2.0, -1.0], den=[0.1, 1.0]))
        d.connect("car.position", "k.u")
        d.connect("k.y", "car.accel")
        return d.build()
    native_car = block_type("LagVehicle")("car", tau=0.3, x0=1.0)
    me = export_fmu(native_car, str(tmp_path / "car.fmu"), fmi_version=3, interface="me", sample_time=0.01)
    native = mf.linearize(loop(native_car), inputs=[], outputs=["car.position"], reduce=False, prune=False)
    fmu = mf.linearize(loop(FmuBlock("car", path=me)), inputs=[], outputs=["car.position"], reduce=False,
                       prune=False)
    assert native.dt == fmu.dt == 0
    np.testing.assert_allclose(fmu.A[0], native.A[0], atol=1e-9)


def test_me_fmu_discrete_integer_input_is_set_in_event_mode(tmp_path):
    # gain_me.c refuses fmi2SetInteger of its discrete input k in continuous-time mode (FMI 2.0); driven by
    # Constants u = 1, k = 3 it follows der(x) = k u − x: x(t) = 3 + (x0 − 3) e^{−t} (closed form, x0 = 0.5,
    # DOP853 at rtol 1e-10), and its Integer output m = 2k = 6
    path = build_fmu("gain_me", tmp_path, resources=TYPED)
    d = Diagram(sample_time=0.01, name="gain")
    d.add(block_type("Constant")("cu", value=1.0))
    d.add(block_type("Constant")("ck", value=3.0))
    d.add(FmuBlock("g", path=path))
    d.add(TypeCast("c", output_type="Integer"))
    d.connect("cu.y", "g.u")
    d.connect("ck.y", "c.u")
    d.connect("c.y", "g.k")
    r = simulate(d.build(), 1.0)
    np.testing.assert_allclose(r["g.y"], 3.0 + (0.5 - 3.0) * np.exp(-r.time), atol=1e-8)
    np.testing.assert_array_equal(r["g.m"], 6.0)


def test_start_value_of_an_output_with_initial_exact_is_settable(tmp_path):
    # FMI 2.0 allows setting a start value of any variable with initial="exact" (outputs too); the alias
    # output of lag.c made exact shares x's value reference, so its start value starts the state: y(0) = 2
    path = build_fmu("lag", tmp_path, fmu_name="lag_exact", resources=RESOURCES,
                     xml_edit=lambda s: s.replace('name="y" valueReference="3" causality="output" variability='
                                                  '"continuous" initial="calculated">\n      <Real/>',
                                                  'name="y" valueReference="0" causality="output" variability='
                                                  '"continuous" initial="exact">\n      <Real start="0.5"/>'))
    b = FmuBlock("lag", path=path, y=2.0)
    assert b.start_values == {"y": 2.0}
    assert _io(path, [0.0, 1.0])[0] == 0.5                  # the file's start value
    inst = FmuInstance(b)
    try:
        assert inst.get_outputs(0.0)[0] == 2.0 and inst.get_states()[0] == 2.0
    finally:
        inst.free()
    with pytest.raises(FMUError, match=r"variable 'der\(x\)' \(local, initial calculated\) has no settable start"):
        FmuBlock("lag", path=path, **{"der(x)": 1.0})


@pytest.mark.parametrize("version", [2, 3])
def test_discrete_state_space_outputs_are_declared_discrete(tmp_path, monkeypatch, version):
    # issue 13 item 6: y = C xd (D = 0) changes only when xd updates, once per step: variability "discrete";
    # with D != 0 it follows the (continuous) input and stays "continuous"; fmpy's validator finds nothing,
    # and the exported FMU still steps as the native block: y(k) = C xd(k), xd(k+1) = A xd(k) + B u
    # (computed here from the matrices)
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu
    from meshflight.fmus.export import export_fmu
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    A, B, C = np.array([[0.5, 0.1], [0.0, 0.8]]), np.array([[1.0], [0.5]]), np.array([[-0.3, -0.2]])
    variability = {}
    for D in (None, [[-0.4]]):
        k = block_type("DiscreteStateSpace")("k", A=A.tolist(), B=B.tolist(), C=C.tolist(), x0=[0.2, -0.1],
                                             **({} if D is None else {"D": D}))
        path = export_fmu(k, str(tmp_path / f"k{D is None}.fmu"), fmi_version=version, interface="cs",
                          sample_time=0.1)
        assert validate_fmu(path) == []
        variability[D is None] = {v.name: v.variability for v in read_model_description(path).modelVariables
                                  if v.causality == "output"}
        if D is None:
            d = Diagram(sample_time=0.1, name="ds")
            d.add(block_type("Constant")("c", value=1.0))
            d.add(FmuBlock("k", path=path))
            d.connect("c.y", "k.u")
            r = simulate(d.build(), 0.5)
            x, want = np.array([0.2, -0.1]), []
            for _ in r.time:
                want.append(float((C @ x)[0]))
                x = A @ x + B[:, 0]
            np.testing.assert_allclose(r["k.y"], want, atol=1e-12)
    assert variability == {True: {"y": "discrete"}, False: {"y": "continuous"}}


@pytest.mark.parametrize("version", [2, 3])
def test_exported_parameters_are_tunable_between_steps(tmp_path, monkeypatch, version):
    # issue 13 item 6: the dynamics' parameters are variability="tunable" (a channel's seed stays fixed).
    # A LagVehicle CS FMU (x' = v, v' = a, a' = (u - a)/tau) stepped at h = 0.01 with u = 1: 20 steps at the
    # export tau = 0.1 (exact ZOH), 20 at tau = 0.3 set between steps (RK4 sub-steps), 20 back at 0.1 (exact
    # again).  Reference: the exact ZOH step expm([[A, B], [0, 0]] h) of each tau, computed here with scipy.
    import fmpy
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu
    from scipy.linalg import expm
    from meshflight.fmus.export import export_fmu
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    car = block_type("LagVehicle")("car", tau=0.1)
    path = export_fmu(car, str(tmp_path / "car.fmu"), fmi_version=version, interface="cs", sample_time=0.01)
    assert validate_fmu(path) == []
    md = read_model_description(path)
    var = {v.name: v for v in md.modelVariables}
    assert var["tau"].variability == "tunable"
    ch = export_fmu(block_type("BernoulliChannel")("ch", p=0.2), str(tmp_path / "ch.fmu"), fmi_version=version,
                    interface="cs", sample_time=0.01)
    assert {v.name: v.variability for v in read_model_description(ch).modelVariables}["seed"] == "fixed"
    fmu = fmpy.instantiate_fmu(fmpy.extract(path), md, fmi_type="CoSimulation")
    setr = fmu.setReal if version == 2 else fmu.setFloat64
    getr = fmu.getReal if version == 2 else fmu.getFloat64
    if version == 2:
        fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode() if version == 2 else fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()
    states = [var[n].valueReference for n in ("x.position", "x.velocity", "x.acceleration")]
    setr([var["accel"].valueReference], [1.0])
    x, t, h = np.zeros(len(states)), 0.0, 0.01
    for tau in (0.1, 0.3, 0.1):
        setr([var["tau"].valueReference], [tau])
        n = len(states)
        A = np.zeros((n, n))
        A[0, 1] = A[1, 2] = 1.0
        A[2, 2] = -1.0 / tau
        M = expm(np.block([[A, np.eye(n)[:, [2]] / tau], [np.zeros((1, n + 1))]]) * h)
        for _ in range(20):
            fmu.doStep(t, h)
            t += h
            x = M[:n, :n] @ x + M[:n, n]
        got = np.array(getr(states))
        # exact at the export tau; RK4 (10 sub-steps of 1 ms) at tau = 0.3: its error is below 1e-12 here
        np.testing.assert_allclose(got, x, atol=1e-11, err_msg=f"tau = {tau}")
        x = got
    fmu.terminate()
    fmu.freeInstance()
