"""Nested SSP systems and system connectors (issue 13, SSP import), flattened into one diagram.

The pair archive of test_fmi_ssp_import.py (a constant command split by a Demux to two LagVehicles a, b)
is rewritten with subsystems, the way an SSP tool groups components.  Reference: the same native diagram
(with τ_a = 0.3 where a subsystem binds it), to the last bit — flattening adds nothing to the dynamics.
"""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("fmpy")

from test_fmi_ssp_import import SSV, edit_ssd, pair  # noqa: E402
from meshflight.errors import FMUError  # noqa: E402
from meshflight.fmus.ssp import export_ssp, load_ssp  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"


def q(tag, ns=SSD):
    return f"{{{ns}}}{tag}"


@pytest.fixture(scope="module")
def pair_ssp(tmp_path_factory):
    os.environ["MESHFLIGHT_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    return export_ssp(pair(), str(tmp_path_factory.mktemp("nested") / "pair.ssp"))


def _regroup(members, inputs, outputs, inner, outer, binding=None, name="grp"):
    """An edit moving components ``members`` into subsystem ``name`` with the given connectors and
    connections (inner: inside the subsystem; outer: replacing the top level's connections)."""
    def edit(text):
        ET.register_namespace("ssd", SSD)
        ET.register_namespace("ssc", SSC)
        root = ET.fromstring(text)
        top = root.find(q("System"))
        elements = top.find(q("Elements"))
        sub = ET.Element(q("System"), name=name)
        conns = ET.SubElement(sub, q("Connectors"))
        for cname, kind in [(c, "input") for c in inputs] + [(c, "output") for c in outputs]:
            ET.SubElement(ET.SubElement(conns, q("Connector"), name=cname, kind=kind), q("Real", SSC), unit="m/s2")
        if binding:
            pb = ET.SubElement(ET.SubElement(sub, q("ParameterBindings")), q("ParameterBinding"))
            ps = ET.SubElement(ET.SubElement(pb, q("ParameterValues")), f"{{{SSV}}}ParameterSet", version="1.0",
                               name="set")
            params = ET.SubElement(ps, f"{{{SSV}}}Parameters")
            for var, val in binding.items():
                ET.SubElement(ET.SubElement(params, f"{{{SSV}}}Parameter", name=var), f"{{{SSV}}}Real",
                              value=repr(val), unit="s")
        sub_el = ET.SubElement(sub, q("Elements"))
        for comp in [c for c in elements if c.get("name") in members]:
            elements.remove(comp)
            sub_el.append(comp)
        sub_conn = ET.SubElement(sub, q("Connections"))
        for attrs in inner:
            ET.SubElement(sub_conn, q("Connection"), attrs)
        elements.append(sub)
        top_conn = top.find(q("Connections"))
        for c in list(top_conn):
            top_conn.remove(c)
        for attrs in outer:
            ET.SubElement(top_conn, q("Connection"), attrs)
        return ET.tostring(root, encoding="unicode")
    return edit


def _c(sb, sc, db, dc):
    return {k: v for k, v in (("startElement", sb), ("startConnector", sc), ("endElement", db),
                              ("endConnector", dc)) if v is not None}


def _positions(r, a="a", b="b"):
    return np.c_[r[f"{a}.position"], r[f"{b}.position"]]


def test_subsystem_input_connectors_and_binding(pair_ssp, tmp_path):
    # cars = {a, b}: inputs cmd_a, cmd_b feed a.accel, b.accel; the subsystem binds a.tau = 0.3 (a name
    # relative to it): the flat diagram has blocks cars_a, cars_b and equals the native pair with τ_a = 0.3
    edit = _regroup(["a", "b"], ["cmd_a", "cmd_b"], [],
                    inner=[_c(None, "cmd_a", "a", "accel"), _c(None, "cmd_b", "b", "accel")],
                    outer=[_c("c", "y[1]", "s", "u[1]"), _c("c", "y[2]", "s", "u[2]"),
                           _c("s", "y1", "cars", "cmd_a"), _c("s", "y2", "cars", "cmd_b")],
                    binding={"a.tau": 0.3}, name="cars")
    d = load_ssp(edit_ssd(pair_ssp, tmp_path / "cars.ssp", edit))
    assert {"cars_a", "cars_b"} <= set(d.blocks) and d.blocks["cars_a"].params["tau"] == 0.3
    ref = simulate(pair(tau_a=0.3), 2.0)
    np.testing.assert_array_equal(_positions(simulate(d, 2.0), "cars_a", "cars_b"), _positions(ref))


def test_subsystem_output_connectors(pair_ssp, tmp_path):
    # split = {s}: inputs u1, u2 feed s.u[1], s.u[2]; outputs o1, o2 are driven by s.y1, s.y2 and feed the
    # cars at the top level: the same pair, the Demux renamed split_s
    edit = _regroup(["s"], ["u1", "u2"], ["o1", "o2"],
                    inner=[_c(None, "u1", "s", "u[1]"), _c(None, "u2", "s", "u[2]"),
                           _c("s", "y1", None, "o1"), _c("s", "y2", None, "o2")],
                    outer=[_c("c", "y[1]", "split", "u1"), _c("c", "y[2]", "split", "u2"),
                           _c("split", "o1", "a", "accel"), _c("split", "o2", "b", "accel")], name="split")
    d = load_ssp(edit_ssd(pair_ssp, tmp_path / "split.ssp", edit))
    assert "split_s" in d.blocks and "s" not in d.blocks
    np.testing.assert_array_equal(_positions(simulate(d, 2.0)), _positions(simulate(pair(), 2.0)))


def test_undriven_output_connector_and_top_level_connector_are_refused(pair_ssp, tmp_path):
    edit = _regroup(["s"], ["u1", "u2"], ["o1", "o2"],
                    inner=[_c(None, "u1", "s", "u[1]"), _c(None, "u2", "s", "u[2]"), _c("s", "y1", None, "o1")],
                    outer=[_c("c", "y[1]", "split", "u1"), _c("c", "y[2]", "split", "u2"),
                           _c("split", "o1", "a", "accel"), _c("split", "o2", "b", "accel")], name="split")
    with pytest.raises(FMUError, match=r"output connector split.o2 of the subsystem is driven by nothing"):
        load_ssp(edit_ssd(pair_ssp, tmp_path / "undriven.ssp", edit))

    def top_connector(text):
        return text.replace('<ssd:Connection startElement="s" startConnector="y2" endElement="b" '
                            'endConnector="accel" />',
                            '<ssd:Connection startConnector="ext" endElement="b" endConnector="accel" />')
    with pytest.raises(FMUError, match="connector 'ext' of the top-level system 'pair' is connected"):
        load_ssp(edit_ssd(pair_ssp, tmp_path / "top.ssp", top_connector))


def test_typed_fmu_ports_export_with_their_ssp_connector_types(tmp_path, monkeypatch):
    # typed FMUs in an archive: Integer, Enumeration and Boolean connectors keep their types in the SSD
    # (SSP 1.0's ssc:Integer / ssc:Enumeration / ssc:Boolean), Reals keep units.  Typed inputs are fed by
    # typed outputs of the same class (connect refuses a native Real there); the archive loads back
    import re
    import zipfile
    from fmi_fixtures import TYPED, build_fmu
    from meshflight.components import block_type
    from meshflight.fmus.block import FmuBlock
    from meshflight.fmus.ssp import load_ssp
    from meshflight.topologies.diagram import Diagram
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    d = Diagram(sample_time=0.01, name="typed")
    d.add(block_type("Constant")("cu", value=1.0))
    t2, t3 = build_fmu("typed2", tmp_path, resources=TYPED), build_fmu("typed3", tmp_path, resources=TYPED)
    for name, path in (("t", t2), ("src", t2), ("g", t3), ("gsrc", t3)):
        d.add(FmuBlock(name, path=path))
    for src, dst in (("cu.y", "t.u"), ("src.cnt", "t.n"), ("src.flag", "t.b"), ("gsrc.oe", "g.e")):
        d.connect(src, dst)
    ssp = export_ssp(d.build(), str(tmp_path / "typed.ssp"))
    ssd = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()

    def component(name):
        comp = ssd[ssd.index(f'<ssd:Component name="{name}"'):]
        comp = comp[:comp.index("</ssd:Component>")]
        return comp, dict(re.findall(r'<ssd:Connector name="(\w+)" kind="\w+">\s*<ssc:(\w+)', comp))
    comp, types = component("t")
    assert types == {"u": "Real", "n": "Integer", "b": "Boolean", "y": "Real",
                     "xo": "Real", "cnt": "Integer", "flag": "Boolean"}
    assert '<ssc:Real unit="m"' in comp
    comp, types = component("g")
    assert types["e"] == "Enumeration" and '<ssc:Enumeration name="Gear"' in comp
    back = load_ssp(ssp)
    assert back.blocks["t"].inputs["n"].signal_type == "Integer" and ("t", "n") in back.connections


def test_vector_ports_get_per_element_units_and_derivatives_units(tmp_path, monkeypatch):
    # issue 13: a vector port's unit "ft/s,ft/s,ft/s,rad/s" was declared as one Unit for each element; each
    # element now has its own unit, der() variables the state's unit per second, and FmuBlock rebuilds the
    # port's comma-separated unit; fmpy's validator reports nothing
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu
    from meshflight.components import LagVehicle, block_type
    from meshflight.fmus.block import FmuBlock
    from meshflight.fmus.export import export_fmu
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    ref = block_type("ReferenceFilter")("ref")
    p = export_fmu(ref, str(tmp_path / "ref.fmu"), fmi_version=2, interface="cs", sample_time=0.1)
    assert validate_fmu(p) == []
    units = {v.name: v.unit for v in read_model_description(p).modelVariables}
    assert [units[f"command[{i}]"] for i in (1, 2, 3, 4)] == ["ft/s", "ft/s", "ft/s", "rad/s"]
    assert units["x.r[4]"] == "rad" and units["der(x.r[4])"] == "rad/s"
    assert FmuBlock("r", path=p).inputs["command"].unit == ref.inputs["command"].unit == "ft/s,ft/s,ft/s,rad/s"
    car = export_fmu(LagVehicle("v"), str(tmp_path / "v.fmu"), fmi_version=3, interface="me", sample_time=0.01)
    units = {v.name: v.unit for v in read_model_description(car).modelVariables}
    assert units["der(x.position)"] == "m/s" and validate_fmu(car) == []


def test_typed_start_values_travel_as_typed_bindings(tmp_path, monkeypatch):
    # an FmuBlock's Integer, Enumeration and Boolean start values are written as ssv:Integer / ssv:Boolean
    # bindings and applied on import: cnt = 2 n + mode = 2·(−4) + 3 = −5 and flag = !b = 0 (typed2.c)
    import zipfile
    from fmi_fixtures import TYPED, build_fmu
    from meshflight.fmus.block import FmuBlock
    from meshflight.topologies.diagram import Diagram
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    d = Diagram(sample_time=0.01, name="typed")
    d.add(FmuBlock("t", path=build_fmu("typed2", tmp_path, resources=TYPED), n=-4, mode=3, b=True))
    ssp = export_ssp(d.build(), str(tmp_path / "typed.ssp"))
    ssd = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
    assert '<ssv:Integer value="-4"' in ssd and '<ssv:Boolean value="true"' in ssd
    r = simulate(load_ssp(ssp), 0.05)
    np.testing.assert_array_equal(r["t.cnt"], -5.0)
    np.testing.assert_array_equal(r["t.flag"], 0.0)
