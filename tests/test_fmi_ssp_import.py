"""SSP import that is never silently wrong: parameter bindings, element-wise connections,
sources outside the archive, and export of model-exchange-only FMUs.

The archives are exported from a small diagram in the session and then edited by hand
(the edits an SSP tool would make).  References: the native diagram with the same change
(meshflight's exact master), and libcosim on the edited archive (when installed).
"""
from __future__ import annotations

import os
import re
import warnings
import zipfile

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from meshflight.components import Constant, LagVehicle, block_type  # noqa: E402
from meshflight.errors import FMUError  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.ssp import export_ssp, load_ssp  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402

H, T_FINAL = 0.01, 2.0
TAU = 0.1        # both cars' actuator lag, as in topologies/thesis/ch2_predecessor.toml
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
SSM = "http://ssp-standard.org/SSP1/SystemStructureParameterMapping"


def pair(direction=(1.0, -2.0), tau_a=TAU):
    """Constant vector command (1, -2) m/s2, split by a Demux, to two LagVehicles a and b."""
    d = Diagram(sample_time=H, t_final=T_FINAL, name="pair")
    d.add(Constant("c", value=1.0, direction=list(direction), unit="m/s2"))
    d.add(block_type("Demux")("s", sizes=[1, 1], unit="m/s2"))
    d.add(LagVehicle("a", tau=tau_a))
    d.add(LagVehicle("b", tau=TAU))
    d.connect("c.y", "s.u")
    d.connect("s.y1", "a.accel")
    d.connect("s.y2", "b.accel")
    return d.build()


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    os.environ["MESHFLIGHT_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    return tmp_path_factory.mktemp("ssp_import")


@pytest.fixture(scope="module")
def pair_ssp(work):
    return export_ssp(pair(), str(work / "pair.ssp"))


def edit_ssd(src, dst, edit) -> str:
    """Copy archive ``src`` to ``dst`` with ``edit(ssd_text) -> ssd_text`` applied (and extra files)."""
    extra = {}
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                out = edit(data.decode())
                if isinstance(out, tuple):
                    out, extra = out
                data = out.encode()
            zo.writestr(item, data)
        for name, text in extra.items():
            zo.writestr(name, text)
    return str(dst)


def _bind(component: str, body: str):
    def edit(ssd):
        head = f'<ssd:Component name="{component}"'
        i = ssd.index(head)
        j = ssd.index("</ssd:Component>", i)
        k = ssd.find("</ssd:ParameterBindings>", i, j)
        if k >= 0:      # the export binds the block's parameters already: add this binding after them (it wins)
            return ssd[:k] + body + ssd[k:]
        return ssd[:j] + f"<ssd:ParameterBindings>{body}</ssd:ParameterBindings>" + ssd[j:]
    return edit


def _rebind(component: str, name: str, value: float):
    """Change the value of an existing (exported) inline binding of ``name`` on ``component``."""
    def edit(ssd):
        i = ssd.index(f'<ssd:Component name="{component}"')
        j = ssd.index(f'<ssv:Parameter name="{name}">', i)
        k = ssd.index('value="', j) + len('value="')
        return ssd[:k] + repr(value) + ssd[ssd.index('"', k):]
    return edit


def _inline_set(params: str, mapping: str = "") -> str:
    return (f'<ssd:ParameterBinding><ssd:ParameterValues><ssv:ParameterSet xmlns:ssv="{SSV}" version="1.0" '
            f'name="set"><ssv:Parameters>{params}</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues>'
            f"{mapping}</ssd:ParameterBinding>")


TAU_03 = '<ssv:Parameter name="tau"><ssv:Real value="0.3" unit="s"/></ssv:Parameter>'


def _positions(r):
    return np.c_[r["a.position"], r["b.position"]]


# -- parameter bindings ---------------------------------------------------------------------
def test_inline_parameter_binding_changes_the_result(pair_ssp, work):
    bound = edit_ssd(pair_ssp, work / "bound.ssp", _bind("a", _inline_set(TAU_03)))
    r = simulate(load_ssp(bound))
    ref = simulate(pair(tau_a=0.3))                   # the native diagram with τ_a = 0.3
    plain = simulate(load_ssp(pair_ssp))
    np.testing.assert_allclose(_positions(r), _positions(ref), atol=1e-12)
    # the binding matters: a unit acceleration command through 1/(s²(τs + 1)) from rest gives
    # x(t) = t²/2 − τt + τ²(1 − e^(−t/τ)), so at t = 2 s car a is 0.320 m behind its τ = 0.1 self
    x = lambda t, tau: t * t / 2 - tau * t + tau ** 2 * (1 - np.exp(-t / tau))
    assert abs(r["a.position"][-1] - x(T_FINAL, 0.3)) < 1e-9          # exact ZOH of a constant input
    assert abs(plain["a.position"][-1] - x(T_FINAL, TAU)) < 1e-9
    assert abs((plain["a.position"][-1] - r["a.position"][-1]) - 0.3201) < 1e-4
    np.testing.assert_allclose(r["b.position"], plain["b.position"], atol=1e-12)
    # as a black-box FMU the binding becomes the FMU's start value of tau (the exported binding of the
    # block's parameters, tau = 0.1 and leak = 0 of LagVehicle, comes first and is overridden for tau)
    fr = load_ssp(bound, native=False)
    assert isinstance(fr.blocks["a"], FmuBlock) and fr.blocks["a"].start_values == {"tau": 0.3, "leak": 0.0}


def test_ssv_file_and_mapping_and_overrides(pair_ssp, work):
    ssv = (f'<?xml version="1.0" encoding="UTF-8"?><ssv:ParameterSet xmlns:ssv="{SSV}" version="1.0" name="p">'
           '<ssv:Parameters><ssv:Parameter name="lag"><ssv:Real value="150"/></ssv:Parameter></ssv:Parameters>'
           "</ssv:ParameterSet>")
    ssm = (f'<?xml version="1.0" encoding="UTF-8"?><ssm:ParameterMapping xmlns:ssm="{SSM}" '
           'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0">'
           '<ssm:MappingEntry source="lag" target="tau"><ssc:LinearTransformation factor="0.002"/>'
           "</ssm:MappingEntry></ssm:ParameterMapping>")
    body = ('<ssd:ParameterBinding source="resources/a.ssv">'
            '<ssd:ParameterMapping source="resources/a.ssm"/></ssd:ParameterBinding>')

    def edit(ssd):
        return _bind("a", body)(ssd), {"resources/a.ssv": ssv, "resources/a.ssm": ssm}
    f = edit_ssd(pair_ssp, work / "ssv.ssp", edit)
    ref = simulate(pair(tau_a=0.3))                   # 150 ms × 0.002 = 0.3 s
    np.testing.assert_allclose(_positions(simulate(load_ssp(f))), _positions(ref), atol=1e-12)
    # a user override wins over the archive's binding
    back = simulate(load_ssp(f, overrides={"a.tau": TAU}))
    np.testing.assert_allclose(_positions(back), _positions(simulate(pair())), atol=1e-12)


def test_bindings_that_cannot_be_applied_are_refused(pair_ssp, work):
    bad_type = _inline_set('<ssv:Parameter name="tau"><ssv:Boolean value="true"/></ssv:Parameter>')
    with pytest.raises(FMUError, match=r"parameter 'tau' is a Boolean value"):
        load_ssp(edit_ssd(pair_ssp, work / "b1.ssp", _bind("a", bad_type)))
    bad_unit = _inline_set('<ssv:Parameter name="tau"><ssv:Real value="300" unit="ms"/></ssv:Parameter>')
    with pytest.raises(FMUError, match=r"component 'a': parameter binding 'tau' is given in 'ms'"):
        load_ssp(edit_ssd(pair_ssp, work / "b2.ssp", _bind("a", bad_unit)))
    outside = '<ssd:ParameterBinding source="../secret.ssv"/>'
    # binding 2: the export's own binding of a's parameters is binding 1
    with pytest.raises(FMUError, match=r"binding 2 of component 'a' refers to '../secret.ssv', outside the archive"):
        load_ssp(edit_ssd(pair_ssp, work / "b3.ssp", _bind("a", outside)))
    unknown = _inline_set('<ssv:Parameter name="mass"><ssv:Real value="3"/></ssv:Parameter>')
    with pytest.warns(UserWarning, match=r"component 'a' match no variable of its FMU and are ignored.*mass"):
        load_ssp(edit_ssd(pair_ssp, work / "b4.ssp", _bind("a", unknown)))


# -- element-wise connections -----------------------------------------------------------------
def _swap(ssd):
    a = '<ssd:Connection startElement="c" startConnector="y[1]" endElement="s" endConnector="u[1]" />'
    b = '<ssd:Connection startElement="c" startConnector="y[2]" endElement="s" endConnector="u[2]" />'
    assert a in ssd and b in ssd
    return ssd.replace(a, a.replace('"u[1]"', '"u[2]"')).replace(b, b.replace('"u[2]"', '"u[1]"'))


def test_swapped_element_connections_are_followed(pair_ssp, work):
    swapped = edit_ssd(pair_ssp, work / "swapped.ssp", _swap)
    d = load_ssp(swapped)
    ref = simulate(pair(direction=(-2.0, 1.0)))      # the native diagram with the two commands swapped
    r = simulate(d)
    np.testing.assert_allclose(_positions(r), _positions(ref), atol=1e-12)
    # a now gets −2 m/s², b 1 m/s²: the lag's acceleration is command·(1 − e^(−t/τ))
    lag = 1 - np.exp(-T_FINAL / TAU)
    assert abs(r["a.acceleration"][-1] + 2 * lag) < 1e-9 and abs(r["b.acceleration"][-1] - lag) < 1e-9
    # the same through black-box FMUs
    rf = simulate(load_ssp(swapped, native=False))
    np.testing.assert_allclose(_positions(rf), _positions(simulate(pair(direction=(-2.0, 1.0)),
                                                                   method="blockwise")), atol=1e-9)


def test_partial_and_double_element_connections_are_refused(pair_ssp, work):
    def drop(ssd):
        return ssd.replace('<ssd:Connection startElement="c" startConnector="y[2]" endElement="s" '
                           'endConnector="u[2]" />', "")
    with pytest.raises(FMUError, match=r"only some elements of input s.u|connector s.u\[2\] is not connected"):
        load_ssp(edit_ssd(pair_ssp, work / "partial.ssp", drop))

    def double(ssd):
        return ssd.replace('endElement="s" endConnector="u[2]"', 'endElement="s" endConnector="u[1]"')
    with pytest.raises(FMUError, match=r"connector s.u\[1\] is connected twice"):
        load_ssp(edit_ssd(pair_ssp, work / "double.ssp", double))


def test_libcosim_agrees_on_binding_and_swap(pair_ssp, work):
    cosim = pytest.importorskip("libcosimpy.CosimExecution", reason="libcosimpy is not installed")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    # the export binds a's parameters already (tau = 0.1): the archive is edited there, as a user would;
    # a second, appended binding is kept by meshflight and ignored by libcosim (test below)
    both = edit_ssd(pair_ssp, work / "both.ssp", lambda s: _rebind("a", "tau", 0.3)(_swap(s)))
    steps = int(round(T_FINAL / H))
    ex = cosim.CosimExecution.from_ssp_file(both, step_size=10_000_000)     # 0.01 s in nanoseconds
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    idx = {n: ex.slave_index_from_instance_name(n) for n in ("a", "b")}
    vr = {n: {v.name.decode(): v.reference for v in ex.slave_variables(idx[n])}["position"] for n in idx}
    rows = []
    for _ in range(steps):
        ex.step(1)
        rows.append([obs.last_real_values(idx[n], [vr[n]])[0] for n in ("a", "b")])
    r = simulate(load_ssp(both, native=False, coupling="after_step"))
    # libcosim's values after step k are meshflight's at t_{k+1} (docs/fmi.md, step conventions)
    np.testing.assert_allclose(np.array(rows), _positions(r)[1:], atol=1e-9)
    # and the binding and the swap both took effect there: from rest, x(t) = c (t²/2 − τt + τ²(1 − e^(−t/τ)))
    # gives −2.980 m for a (c = −2, τ = 0.3) and 1.810 m for b (c = 1, τ = 0.1) at 2 s; the Jacobi master
    # delivers the command one step late, which moves them by less than c·h·t = 0.04 m
    assert abs(rows[-1][0] + 2.980) < 0.05 and abs(rows[-1][1] - 1.810) < 0.05


# -- archive boundaries and export -------------------------------------------------------------
@pytest.mark.parametrize("source", ["../x.fmu", "/tmp/x.fmu", "file:///tmp/x.fmu", "resources/../../x.fmu"])
def test_fmu_source_outside_the_archive_is_refused(pair_ssp, work, source):
    f = edit_ssd(pair_ssp, work / "outside.ssp",
                 lambda s: s.replace('source="resources/a.fmu"', f'source="{source}"'))
    with pytest.raises(FMUError, match=rf"component 'a' refers to '{source}', outside the archive"):
        load_ssp(f)


def _foreign(path: str) -> str:
    """The FMU without resources/meshflight.json: not a meshflight export any more (a model-exchange-only
    meshflight export is exported again as co-simulation from its block, tests/test_fmi_audit_ssp.py)."""
    out = path[:-4] + "_foreign.fmu"
    with zipfile.ZipFile(path) as zi, zipfile.ZipFile(out, "w") as zo:
        for item in zi.infolist():
            if item.filename != "resources/meshflight.json":
                zo.writestr(item, zi.read(item.filename))
    return out


def test_export_ssp_refuses_a_model_exchange_only_fmu(work):
    from meshflight.fmus.export import export_fmu
    me = _foreign(export_fmu(LagVehicle("v", tau=TAU), str(work / "v_me.fmu"), fmi_version=3, interface="me",
                             sample_time=H))
    d = Diagram(sample_time=H, name="me_only")
    d.add(Constant("u", value=1.0, unit="m/s2"))
    d.add(FmuBlock("v", path=me))
    d.connect("u.y", "v.accel")
    with pytest.raises(FMUError, match=r"block 'v'.*model exchange only.*co-simulation"):
        export_ssp(d.build(), str(work / "me_only.ssp"))
    assert not os.path.exists(work / "me_only.ssp")


def test_fmublock_start_values_travel_as_bindings(work):
    from meshflight.fmus.export import export_fmu
    cs = export_fmu(LagVehicle("v", tau=TAU), str(work / "v_cs.fmu"), fmi_version=2, interface="cs", sample_time=H)
    d = Diagram(sample_time=H, t_final=1.0, name="starts")
    d.add(Constant("u", value=1.0, unit="m/s2"))
    d.add(FmuBlock("v", path=cs, x0=-10.0))
    d.connect("u.y", "v.accel")
    with pytest.warns(UserWarning, match=r"block 'v': start values of x.position \(not parameters\)"):
        f = export_ssp(d.build(), str(work / "starts.ssp"))
    with zipfile.ZipFile(f) as zf:
        assert re.search(rb'<ssv:Parameter name="x.position">\s*<ssv:Real value="-10.0"', zf.read("SystemStructure.ssd"))
    back = load_ssp(f, native=False)
    assert back.blocks["v"].start_values == {"x.position": -10.0}
    assert simulate(back, 0.1)["v.position"][0] == -10.0       # x0 of the block above


def test_cli_export_ssp_of_a_model_exchange_only_fmu_exits_2(work):
    import subprocess
    import sys
    from meshflight.fmus.export import export_fmu
    os.replace(_foreign(export_fmu(LagVehicle("v", tau=TAU), str(work / "cli_me.fmu"), fmi_version=2,
                                   interface="me", sample_time=H)), str(work / "cli_me.fmu"))
    topo = work / "me_topo.toml"
    topo.write_text('name = "me_topo"\nsample_time = 0.01\n\n[[blocks]]\nname = "u"\ntype = "Constant"\n'
                    'params = { value = 1.0, unit = "m/s2" }\n\n[[blocks]]\nname = "v"\ntype = "FMU"\n'
                    'params = { path = "cli_me.fmu" }\n\n[[connections]]\nfrom = "u.y"\nto = "v.accel"\n')
    r = subprocess.run([sys.executable, "-m", "meshflight.cli", "export-ssp", str(topo), "-o", str(work / "x.ssp")],
                       capture_output=True, text=True, env={**os.environ})
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "cli_me.fmu" in lines[0] and "block 'v'" in lines[0]
    assert "model exchange only" in lines[0]


def test_nonzero_start_time_is_refused(pair_ssp, work):
    f = edit_ssd(pair_ssp, work / "start.ssp", lambda s: s.replace('startTime="0.0"', 'startTime="5.0"'))
    with pytest.raises(FMUError, match=r"start\.ssp: DefaultExperiment startTime = 5.0 s is not supported"):
        load_ssp(f)


def test_system_binding_with_prefix_wins_over_component_binding(pair_ssp, work):
    tau_02 = _inline_set('<ssv:Parameter name="tau"><ssv:Real value="0.2"/></ssv:Parameter>')
    system = _inline_set(TAU_03).replace("<ssd:ParameterBinding>", '<ssd:ParameterBinding prefix="a.">')

    def edit(ssd):
        ssd = _bind("a", tau_02)(ssd)
        return ssd.replace("<ssd:Elements>", f"<ssd:ParameterBindings>{system}</ssd:ParameterBindings><ssd:Elements>",
                           1)
    f = edit_ssd(pair_ssp, work / "system.ssp", edit)
    # SSP 1.0: bindings at a higher level of the hierarchy take precedence → τ_a = 0.3
    np.testing.assert_allclose(_positions(simulate(load_ssp(f))), _positions(simulate(pair(tau_a=0.3))), atol=1e-12)


def test_elements_gathered_from_two_outputs_are_routed(pair_ssp, work):
    # s.u[2] now comes from car a's acceleration: car b follows a's acceleration instead of -2 m/s²
    def edit(ssd):
        return ssd.replace('startElement="c" startConnector="y[2]" endElement="s" endConnector="u[2]"',
                           'startElement="a" startConnector="acceleration" endElement="s" endConnector="u[2]"')
    d = load_ssp(edit_ssd(pair_ssp, work / "gathered.ssp", edit))
    assert {"s_u_ssp_mux", "s_u_ssp_select"} <= set(d.blocks)
    ref = Diagram(sample_time=H, t_final=T_FINAL, name="ref")       # the same wiring, built natively
    ref.add(Constant("c", value=1.0, direction=[1.0, -2.0], unit="m/s2"))
    ref.add(block_type("Demux")("s", sizes=[1, 1], unit="m/s2"))
    ref.add(LagVehicle("a", tau=TAU))
    ref.add(LagVehicle("b", tau=TAU))
    ref.connect("c.y", "s.u")
    ref.connect("s.y1", "a.accel")
    ref.connect("a.acceleration", "b.accel")
    np.testing.assert_allclose(_positions(simulate(d)), _positions(simulate(ref.build())), atol=1e-12)

    def bad_unit(ssd):
        return ssd.replace('startElement="c" startConnector="y[2]" endElement="s" endConnector="u[2]"',
                           'startElement="a" startConnector="position" endElement="s" endConnector="u[2]"')
    with pytest.raises(FMUError, match=r"mismatched units connecting a.position \(m\) to s.u \(m/s2\)"):
        load_ssp(edit_ssd(pair_ssp, work / "gathered_bad.ssp", bad_unit))


def test_connection_with_a_transformation_is_refused(pair_ssp, work):
    def edit(ssd):
        old = 'endElement="a" endConnector="accel" />'
        return ssd.replace(old, 'endElement="a" endConnector="accel"><ssc:LinearTransformation factor="2"/>'
                                "</ssd:Connection>")
    with pytest.raises(FMUError, match=r"connection s.y1 -> a.accel carries a LinearTransformation"):
        load_ssp(edit_ssd(pair_ssp, work / "transform.ssp", edit))


def test_swapped_archive_exports_again(pair_ssp, work):
    d = load_ssp(edit_ssd(pair_ssp, work / "swapped2.ssp", _swap))
    again = export_ssp(d, str(work / "again.ssp"))
    ref = simulate(pair(direction=(-2.0, 1.0)))
    np.testing.assert_allclose(_positions(simulate(load_ssp(again))), _positions(ref), atol=1e-12)


def test_a_binding_set_again_to_another_value_warns(pair_ssp, work):
    # meshflight applies the later of two bindings of tau; libcosim was measured to keep the first
    # (a's position at 2 s: 1.81 m for tau = 0.1 against 1.49 m for tau = 0.3 with the binding put before)
    f = edit_ssd(pair_ssp, work / "twice.ssp", _bind("a", _inline_set(TAU_03)))
    with pytest.warns(UserWarning, match="binding 2 of component 'a' sets tau again, .* but libcosim keeps the first"):
        d = load_ssp(f)
    assert d.blocks["a"].params["tau"] == 0.3
    same = edit_ssd(pair_ssp, work / "same.ssp", _rebind("a", "tau", 0.3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_ssp(same).blocks["a"].params["tau"] == 0.3
