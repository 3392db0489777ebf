"""Connection-time type checks of typed ports (issue 13, item 2), in TOML topologies and SSP archives.

The fixtures are the hand-written C FMUs of tests/resources/fmi_typed (typed2: FMI 2 CS with Integer
n/cnt, Enumeration "Mode" mode, Boolean b/flag; typed3: FMI 3 CS with Float32, Int8, UInt16, Int64,
Boolean and Enumeration "Gear").  Expected values are typed2.c's formula cnt = 2 n + mode (its header),
and the rules of meshflight.components.signal_types re-derived here independently as a table.
"""
from __future__ import annotations

import itertools
import re
import zipfile

import numpy as np
import pytest

pytest.importorskip("fmpy")

from fmi_fixtures import TYPED, build_fmu  # noqa: E402
from meshflight.cli import main  # noqa: E402
from meshflight.components.base import Port  # noqa: E402
from meshflight.components.errors import ConnectionError_, FMUError, MeshflightError  # noqa: E402
from meshflight.components.signal_types import SIGNAL_TYPES, connection_problem  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.ssp import export_ssp, load_ssp  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402
from meshflight.topologies.loader import load  # noqa: E402


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("connect_types")
    return dict(typed2=build_fmu("typed2", d, resources=TYPED), typed3=build_fmu("typed3", d, resources=TYPED),
                # the same model with a different declaration of enumeration "Mode" (items renumbered)
                mode2=build_fmu("typed2", d, resources=TYPED, fmu_name="mode2",
                                xml_edit=lambda s: s.replace('<Item name="fast" value="3"/>',
                                                             '<Item name="fast" value="4"/>')),
                d=d)


# -- the rules, as an independent table ---------------------------------------------------------------
def _klass(t):
    return ("float" if t in ("Real", "Float64", "Float32") else "bool" if t == "Boolean"
            else "enum" if t == "Enumeration" else "int")


@pytest.mark.parametrize("src, dst", list(itertools.product(SIGNAL_TYPES, repeat=2)))
def test_every_pair_of_types_connects_exactly_when_the_rules_say(src, dst):
    # allowed: the same class at any width, integer -> float, an enumeration to the same declared type
    expect = _klass(src) == _klass(dst) or (_klass(src), _klass(dst)) == ("int", "float")
    dt = lambda t: "Mode(slow=1, mid=2)" if t == "Enumeration" else ""  # noqa: E731
    out = Port("y", 1, "", "out", signal_type=src, declared_type=dt(src))
    inp = Port("u", 1, "", "in", signal_type=dst, declared_type=dt(dst))
    why = connection_problem(out, inp)
    assert (why is None) == expect, why
    if not expect:
        assert "TypeCast" in why


def test_enumerations_connect_only_to_the_same_declaration():
    mk = lambda d, io: Port("p", 1, "", io, signal_type="Enumeration", declared_type=d)  # noqa: E731
    assert connection_problem(mk("Mode(slow=1, mid=2)", "out"), mk("Mode", "in")) is None   # a cast names no items
    assert "type Gear cannot feed one of type Mode" in connection_problem(mk("Gear(low=1)", "out"),
                                                                         mk("Mode(slow=1)", "in"))
    assert "declarations of enumeration Mode differ" in connection_problem(mk("Mode(slow=1)", "out"),
                                                                          mk("Mode(slow=2)", "in"))


def test_mixed_vector_port_is_checked_element_by_element():
    out = Port("y", 2, "", "out", signal_type=("Integer", "Real"), declared_type=("", ""))
    ok = Port("u", 2, "", "in", signal_type=("Int64", "Float32"), declared_type=("", ""))
    bad = Port("u", 2, "", "in", signal_type=("Real", "Integer"), declared_type=("", ""))
    assert connection_problem(out, ok) is None
    assert connection_problem(out, bad).startswith("element 2: a Real value cannot feed an Integer input")


# -- TOML topologies --------------------------------------------------------------------------------
def _topology(tmp_path, fmus, blocks: str, conns: list[tuple[str, str]], name="t.toml"):
    text = "sample_time = 0.01\nt_final = 0.05\n\n"
    text += blocks.format(**{k: v for k, v in fmus.items() if k != "d"})
    for a, b in conns:
        text += f'\n[[connections]]\nfrom = "{a}"\nto = "{b}"\n'
    p = tmp_path / name
    p.write_text(text)
    return str(p), text


BASE = '''
[[blocks]]
name = "t"
type = "FMU"
params = {{ path = "{typed2}" }}

[[blocks]]
name = "src"
type = "FMU"
params = {{ path = "{typed2}", n = 4, mode = 3 }}

[[blocks]]
name = "g"
type = "FMU"
params = {{ path = "{typed3}" }}

[[blocks]]
name = "m2"
type = "FMU"
params = {{ path = "{mode2}" }}

[[blocks]]
name = "c"
type = "Constant"
params = {{ value = 2.0 }}

'''
BLOCKS = BASE + '''
[[blocks]]
name = "k"
type = "Gain"
params = {{ k = 1.0, input_unit = "s" }}
'''


@pytest.mark.parametrize("conn, message", [
    (("c.y", "t.n"), r"mismatched types connecting output 'y' \(1, \) of block 'c' \(Constant\) to input 'n' "
                     r"\(1, , Integer\) of block 't' \(FMU\): a Real value cannot feed an Integer input"),
    (("src.flag", "t.u"), r"a Boolean value cannot feed a Real input \(a Boolean is not a number"),
    (("src.flag", "t.n"), r"a Boolean value cannot feed an Integer input"),
    (("src.cnt", "t.b"), r"an Integer value cannot feed a Boolean input"),
    (("g.oe", "t.mode"), r"an enumeration of type Gear cannot feed one of type Mode"),
    (("m2.cnt", "t.mode"), r"an Integer value cannot feed an Enumeration Mode\(slow=1, mid=2, fast=3\) input"),
    (("g.oe", "t.n"), r"an Enumeration Gear\(low=1, high=2\) value cannot feed an Integer input"),
    (("c.y", "g.ob"), r"block 'g' \(FMU\) has no input 'ob'"),                   # an output as the target
    (("t.y", "k.u"), r"mismatched units connecting output 'y' \(1, m\)"),
])
def test_toml_connection_of_wrong_types_is_refused_naming_file_line_block_port(tmp_path, fmus, conn, message,
                                                                                capsys):
    path, text = _topology(tmp_path, fmus, BLOCKS, [conn])
    line = text.splitlines().index(f'to = "{conn[1]}"') + 1          # the loader points at the 'to' key
    with pytest.raises(MeshflightError, match=message) as e:
        load(path)
    assert e.value.file == path and e.value.line == line
    assert e.value.block == conn[1].split(".")[0] and e.value.port == conn[1].split(".")[1]
    # the CLI: one line on stderr, exit 2
    assert main(["check", path]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{path}:{line}:" in err[0]


def test_enumeration_declared_twice_differently_is_refused(tmp_path, fmus):
    # m2 declares Mode with fast = 4, t with fast = 3: the same item value would mean another item
    path, _ = _topology(tmp_path, fmus, BLOCKS + '''
[[blocks]]
name = "gm"
type = "TypeCast"
params = {{ input_type = "Enumeration", output_type = "Enumeration", declared_type = "Mode" }}
''', [("c.y", "gm.u")])
    d = Diagram(sample_time=0.01)
    t, m2 = d.add(FmuBlock("t", path=fmus["typed2"])), d.add(FmuBlock("m2", path=fmus["mode2"]))
    assert t.inputs["mode"].declared_type == "Mode(slow=1, mid=2, fast=3)"
    assert m2.inputs["mode"].declared_type == "Mode(slow=1, mid=2, fast=4)"
    with pytest.raises(MeshflightError, match="a Real value cannot feed an Enumeration Mode input"):
        load(path)


def test_allowed_conversions_run_and_keep_the_values(tmp_path, fmus):
    # Integer -> Integer (src.cnt -> t.n), Int8 -> Integer (g.o8 -> src.n), Boolean -> Boolean, Float32 ->
    # Float64 (g.y32 -> g.u) and Integer -> Real (t.cnt -> k2): src starts n = 4 (overridden by g.o8 = -i8 = 0)
    # and mode = 3, so src.cnt = 2*0 + 3 = 3 and t.cnt = 2*3 + 1 = 7 (typed2.c: cnt = 2 n + mode)
    blocks = BASE + '''
[[blocks]]
name = "k2"
type = "Gain"
params = {{ k = 2.0 }}
'''
    path, _ = _topology(tmp_path, fmus, blocks, [("src.cnt", "t.n"), ("g.o8", "src.n"), ("src.flag", "t.b"),
                                                  ("g.y32", "g.u"), ("t.cnt", "k2.u")])
    r = simulate(load(path), 0.05)
    np.testing.assert_array_equal(r["src.cnt"], 3.0)
    np.testing.assert_array_equal(r["t.cnt"], 7.0)
    np.testing.assert_array_equal(r["k2.y"], 14.0)


def test_typecast_converts_explicitly_and_values_are_still_checked(tmp_path, fmus):
    blocks = BASE + '''
[[blocks]]
name = "cast"
type = "TypeCast"
params = {{ output_type = "Integer" }}
'''
    path, _ = _topology(tmp_path, fmus, blocks, [("c.y", "cast.u"), ("cast.y", "t.n")])
    r = simulate(load(path), 0.02)
    np.testing.assert_array_equal(r["t.cnt"], 2 * 2 + 1)          # cnt = 2 n + mode, n = 2, mode = 1
    path, _ = _topology(tmp_path, fmus, blocks.replace("2.0", "2.6"), [("c.y", "cast.u"), ("cast.y", "t.n")],
                        name="frac.toml")
    with pytest.raises(FMUError, match=r"variable 'n' \(Integer\) needs an integral value, got 2.6"):
        simulate(load(path), 0.02)


def test_typecast_parameters_are_checked(fmus):
    from meshflight.fmus.typecast import TypeCast
    with pytest.raises(MeshflightError, match="'output_type' of block 'x' .* must be one of .*got 'Int'"):
        TypeCast("x", output_type="Int")
    with pytest.raises(MeshflightError, match="an Enumeration side needs 'declared_type'"):
        TypeCast("x", output_type="Enumeration")


# -- SSP archives edited by hand ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def typed_ssp(fmus, tmp_path_factory):
    import os
    os.environ["MESHFLIGHT_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    d = Diagram(sample_time=0.01, t_final=0.05, name="typed")
    for name in ("t", "src"):
        d.add(FmuBlock(name, path=fmus["typed2"], **({"n": 4, "mode": 3} if name == "src" else {})))
    d.connect("src.cnt", "t.n")
    d.connect("src.flag", "t.b")
    return export_ssp(d.build(), str(tmp_path_factory.mktemp("ssp") / "typed.ssp"))


def _edit(src: str, dst, edit) -> tuple[str, str]:
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for it in zi.infolist():
            data = zi.read(it.filename)
            if it.filename == "SystemStructure.ssd":
                text = edit(data.decode())
                data = text.encode()
            zo.writestr(it, data)
    return str(dst), text


def _line_of(text: str, needle: str) -> int:
    return next(i + 1 for i, ln in enumerate(text.splitlines()) if needle in ln)


def test_archive_as_exported_loads_and_runs(typed_ssp):
    r = simulate(load_ssp(typed_ssp), 0.03)
    np.testing.assert_array_equal(r["t.cnt"], 2 * (2 * 4 + 3) + 1)     # t.n = src.cnt = 11, t.mode = 1


CONN_N = 'startElement="src" startConnector="cnt" endElement="t" endConnector="n"'


@pytest.mark.parametrize("old, new, needle, message", [
    # a connection of other types (Boolean into Integer)
    (CONN_N, 'startElement="src" startConnector="flag" endElement="t" endConnector="n"', 'startConnector="flag" '
     'endElement="t" endConnector="n"', r"mismatched types connecting output 'flag' .* a Boolean value cannot "
     r"feed an Integer input"),
    # both ends outputs
    (CONN_N, 'startElement="src" startConnector="cnt" endElement="t" endConnector="cnt"', 'endConnector="cnt"',
     r"connection src.cnt -> t.cnt: both ends are outputs"),
])
def test_ssp_connection_errors_name_the_ssd_line(tmp_path, typed_ssp, old, new, needle, message, capsys):
    path, text = _edit(typed_ssp, tmp_path / "bad.ssp", lambda s: s.replace(old, new))
    line = _line_of(text, needle)
    with pytest.raises(FMUError, match=message) as e:
        load_ssp(path)
    assert f"SystemStructure.ssd line {line}: " in str(e.value) and e.value.block == "t"
    assert main(["run", path, "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"SystemStructure.ssd line {line}:" in err[0]


def _connector(text: str, comp: str, name: str) -> tuple[int, int]:
    start = text.index(f'<ssd:Component name="{comp}"')
    i = text.index(f'<ssd:Connector name="{name}"', start)
    return i, text.index("</ssd:Connector>", i)


@pytest.mark.parametrize("connector, edit, message", [
    ("n", lambda c: c.replace("<ssc:Integer />", "<ssc:Real />"),
     r"connector 'n' of component 't': declared ssc:Real, but the FMU variable is Integer"),
    ("n", lambda c: c.replace('kind="input"', 'kind="output"'),
     r"connector 'n' of component 't': kind 'output' does not match the FMU variable's causality 'input'"),
    ("u", lambda c: c.replace('unit="m"', 'unit="s"'),
     r"connector 'u' of component 't': unit 's', but the FMU variable is in 'm'"),
    ("n", lambda c: c.replace('name="n"', 'name="nn"'), r"connector 'nn' of component 't': its FMU has no variable"),
    ("b", lambda c: c.replace("<ssc:Boolean />", "<ssc:String />"), r"an ssc:String connector cannot carry"),
])
def test_ssp_connector_not_matching_its_fmu_variable_is_refused(tmp_path, typed_ssp, connector, edit, message):
    def change(text):
        i, j = _connector(text, "t", connector)
        return text[:i] + edit(text[i:j]) + text[j:]
    if connector == "u":            # u is unconnected in the archive: give it a connector first
        def change(text):           # noqa: F811
            anchor = text.index("<ssd:Connector ", text.index('<ssd:Component name="t"'))
            return (text[:anchor] + '<ssd:Connector name="u" kind="input"><ssc:Real unit="s" /></ssd:Connector>\n'
                    + text[anchor:])
    path, text = _edit(typed_ssp, tmp_path / "conn.ssp", change)
    with pytest.raises(FMUError, match=message) as e:
        load_ssp(path)
    line = int(re.search(r"SystemStructure.ssd line (\d+):", str(e.value)).group(1))
    assert "<ssd:Connector" in text.splitlines()[line - 1] and e.value.block == "t"


def test_connection_written_input_first_is_followed(tmp_path, typed_ssp):
    # SSP 1.0: start and end do not give the direction, the connectors' kinds do
    swapped = 'startElement="t" startConnector="n" endElement="src" endConnector="cnt"'
    path, _ = _edit(typed_ssp, tmp_path / "rev.ssp", lambda s: s.replace(CONN_N, swapped))
    a, b = simulate(load_ssp(typed_ssp), 0.03), simulate(load_ssp(path), 0.03)
    np.testing.assert_array_equal(a["t.cnt"], b["t.cnt"])
    assert load_ssp(path).connections[("t", "n")] == ("src", "cnt")


def test_bare_ssd_errors_carry_file_and_line(tmp_path, typed_ssp):
    folder = tmp_path / "unz"
    with zipfile.ZipFile(typed_ssp) as zf:
        zf.extractall(folder)
    ssd = folder / "SystemStructure.ssd"
    text = ssd.read_text().replace(CONN_N, 'startElement="src" startConnector="flag" endElement="t" '
                                           'endConnector="n"')
    ssd.write_text(text)
    with pytest.raises(FMUError) as e:
        load_ssp(str(ssd))
    assert e.value.file == str(ssd) and e.value.line == _line_of(text, 'startConnector="flag" endElement="t"')


def test_typecast_exports_to_ssp_and_runs_natively_as_fmu_and_in_libcosim(tmp_path, fmus, monkeypatch, capfd):
    # Constant 3 -> TypeCast(Integer) -> t.n and Constant 1 -> TypeCast(Boolean) -> t.b: cnt = 2*3 + 1 = 7 and
    # flag = !b = 0 (typed2.c).  The casts export as FMI 2 CS FMUs with an Integer / Boolean output
    # (fmi2GetInteger refuses a value that is not one), so the archive joins ssc:Integer to ssc:Integer
    from fmpy.validation import validate_fmu
    from meshflight.components import block_type
    from meshflight.fmus.export import export_fmu
    from meshflight.fmus.typecast import TypeCast
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))

    def diagram(value=3.0):
        d = Diagram(sample_time=0.01, t_final=0.05, name="cast")
        d.add(block_type("Constant")("cn", value=value))
        d.add(block_type("Constant")("cb", value=1.0))
        d.add(FmuBlock("t", path=fmus["typed2"]))
        d.add(TypeCast("c", output_type="Integer"))
        d.add(TypeCast("cbb", output_type="Boolean"))
        for a, b in (("cn.y", "c.u"), ("c.y", "t.n"), ("cb.y", "cbb.u"), ("cbb.y", "t.b")):
            d.connect(a, b)
        return d.build()
    ssp = export_ssp(diagram(), str(tmp_path / "cast.ssp"))
    ssd = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
    comp = ssd[ssd.index('<ssd:Component name="c"'):]
    assert re.search(r'<ssd:Connector name="y" kind="output">\s*<ssc:Integer', comp[:comp.index("</ssd:Component>")])
    for native in (True, False):
        r = simulate(load_ssp(ssp, native=native), 0.05)
        np.testing.assert_array_equal(r["t.cnt"], 7.0)
        np.testing.assert_array_equal(r["t.flag"], 0.0)
    cast = export_fmu(TypeCast("k", output_type="Integer"), str(tmp_path / "k.fmu"), fmi_version=2,
                      interface="cs", sample_time=0.01)
    assert validate_fmu(cast) == []
    # a value that is not an Integer is refused by the exported cast itself; the error carries the FMU's own
    # log message, which is not printed (stdout belongs to the command)
    frac = export_ssp(diagram(2.5), str(tmp_path / "frac.ssp"))
    capfd.readouterr()
    with pytest.raises(FMUError, match=r"block 'c': fmi2GetInteger returned Error at t = 0 s; the FMU logged: "
                                       r"value reference \d+ holds 2.5, which is not an Integer"):
        simulate(load_ssp(frac, native=False), 0.05)
    assert "2.5" not in capfd.readouterr().out
    lc = pytest.importorskip("libcosimpy.CosimExecution", reason="libcosimpy is not installed")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    ex = lc.CosimExecution.from_ssp_file(ssp, step_size=10_000_000)
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    i = ex.slave_index_from_instance_name("t")
    vr = {v.name.decode(): v.reference for v in ex.slave_variables(i)}
    ex.step(5)
    assert obs.last_integer_values(i, [vr["cnt"]]) == [7] and obs.last_boolean_values(i, [vr["flag"]]) == [False]


def test_typecast_exports_only_where_it_can(tmp_path, fmus, monkeypatch):
    from meshflight.fmus.export import export_fmu
    from meshflight.fmus.typecast import TypeCast
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    with pytest.raises(FMUError, match="has Integer or Boolean ports; it exports as an FMI 2 co-simulation FMU"):
        export_fmu(TypeCast("k", output_type="Integer"), str(tmp_path / "k.fmu"), fmi_version=3, interface="cs",
                   sample_time=0.01)
    with pytest.raises(FMUError, match="port 'y' is an Enumeration; an exported enumeration needs its items"):
        export_fmu(TypeCast("k", output_type="Enumeration", declared_type="Mode"), str(tmp_path / "e.fmu"),
                   fmi_version=2, interface="cs", sample_time=0.01)


def test_fuzzed_connector_types_are_refused_exactly_when_the_class_differs(tmp_path, typed_ssp):
    # every typed connector of t, re-declared as each SSP 1.0 type: accepted only with its variable's class
    var_class = {"n": "Integer", "b": "Boolean", "cnt": "Integer", "flag": "Boolean", "y": "Real", "xo": "Real"}
    for k, (conn, want) in enumerate(var_class.items()):
        for ctype in ("Real", "Integer", "Boolean"):
            def change(text, conn=conn, ctype=ctype):
                i, j = _connector(text, "t", conn)
                return text[:i] + re.sub(r"<ssc:\w+( unit=\"\w+\")? />", f"<ssc:{ctype} />", text[i:j]) + text[j:]
            path, _ = _edit(typed_ssp, tmp_path / f"f{k}{ctype}.ssp", change)
            if ctype == want:
                load_ssp(path)
            else:
                with pytest.raises(FMUError, match=f"connector '{conn}' of component 't': declared ssc:{ctype}"):
                    load_ssp(path)


def test_connect_error_is_a_connection_error_in_python(fmus):
    from meshflight.components import block_type
    d = Diagram(sample_time=0.01)
    d.add(block_type("Constant")("c", value=1.0))
    d.add(FmuBlock("t", path=fmus["typed2"]))
    with pytest.raises(ConnectionError_) as e:
        d.connect("c.y", "t.b", line=7)
    assert (e.value.block, e.value.port, e.value.line) == ("t", "b", 7)


# -- vector ports whose elements have different types, routed element by element in an archive --------------
def _vector_typed3(s: str) -> str:
    # typed3 with its Int8 and Int64 inputs as one vector port v = (i8, i64) and the outputs w = (o8, o64)
    for old, new in (('name="i8"', 'name="v[1]"'), ('name="i64"', 'name="v[2]"'),
                     ('name="o8"', 'name="w[1]"'), ('name="o64"', 'name="w[2]"')):
        s = s.replace(old, new)
    return s


def test_swapped_elements_of_typed_vectors_are_routed_with_their_types(tmp_path, fmus):
    # typed3.c: o8 = -i8, o64 = 3 i64.  src starts i8 = i64 = 7 (a vector input left open starts alike), so
    # src.w = (-7, 21).  Straight, t.v = (-7, 21) and t.w = (7, 63); swapped in the SSD (w[1] -> v[2],
    # w[2] -> v[1]) t.v = (21, -7) and t.w = (-21, -21).  Int8 -> Int64 widens; Int64 -> Int8 is the same
    # class (checked in range when set: 21 fits)
    import os
    os.environ["MESHFLIGHT_CACHE"] = str(tmp_path / "cache")
    path = build_fmu("typed3", tmp_path, resources=TYPED, fmu_name="vec3", xml_edit=_vector_typed3)
    d = Diagram(sample_time=0.01, t_final=0.03, name="vec")
    src = d.add(FmuBlock("src", path=path, **{"v[1]": 7, "v[2]": 7}))
    t = d.add(FmuBlock("t", path=path))
    assert src.outputs["w"].signal_type == ("Int8", "Int64") and t.inputs["v"].size == 2
    d.connect("src.w", "t.v")
    ssp = export_ssp(d.build(), str(tmp_path / "vec.ssp"))
    np.testing.assert_array_equal(simulate(load_ssp(ssp), 0.02)["t.w"][-1], [7, 63])

    def swap(text):
        a = 'startElement="src" startConnector="w[1]" endElement="t" endConnector="v[1]"'
        b = 'startElement="src" startConnector="w[2]" endElement="t" endConnector="v[2]"'
        return text.replace(a, "@A").replace(b, a.replace('"v[1]"', '"v[2]"')).replace(
            "@A", b.replace('"v[2]"', '"v[1]"'))
    path2, _ = _edit(ssp, tmp_path / "swapped.ssp", swap)
    dd = load_ssp(path2)
    assert dd.blocks["t_v_ssp_select"].outputs["y"].signal_type == ("Int64", "Int8")   # types carried
    np.testing.assert_array_equal(simulate(dd, 0.02)["t.w"][-1], [-21, -21])

    # one element of the Int8/Int64 vector into t's Boolean input: refused at that connection's line
    extra = '<ssd:Connection startElement="src" startConnector="w[1]" endElement="t" endConnector="b" />'
    path3, text = _edit(ssp, tmp_path / "bad.ssp", lambda s: s.replace("</ssd:Connections>",
                                                                       extra + "\n</ssd:Connections>"))
    with pytest.raises(FMUError, match=r"an Int8 value cannot feed a Boolean input") as e:
        load_ssp(path3)
    line = _line_of(text, 'endConnector="b"')
    assert f"SystemStructure.ssd line {line}:" in str(e.value)


_T2_TYPES = {"y": "Real", "xo": "Real", "cnt": "Integer", "flag": "Boolean",
             "u": "Real", "n": "Integer", "mode": "Enumeration", "b": "Boolean"}      # typed2.xml


@pytest.mark.parametrize("out, inp", list(itertools.product(["y", "xo", "cnt", "flag"], ["u", "n", "mode", "b"])))
def test_every_rewiring_of_the_archive_loads_exactly_when_the_types_connect(tmp_path, typed_ssp, out, inp):
    # the archive's two connections replaced by one src.out -> t.inp: it loads iff the rule table allows it
    # (units: y, xo and u are in m, the others have none, which matches anything); otherwise one FMUError
    flag = 'startElement="src" startConnector="flag" endElement="t" endConnector="b"'

    def rewire(text):
        text = re.sub(r"<ssd:Connection " + re.escape(flag) + r" */>\s*", "", text)
        return text.replace(CONN_N, f'startElement="src" startConnector="{out}" endElement="t" endConnector="{inp}"')
    path, _ = _edit(typed_ssp, tmp_path / "rewired.ssp", rewire)
    expect = _klass(_T2_TYPES[out]) == _klass(_T2_TYPES[inp]) and _T2_TYPES[inp] != "Enumeration" or (
        (_klass(_T2_TYPES[out]), _klass(_T2_TYPES[inp])) == ("int", "float"))
    if expect:
        d = load_ssp(path)
        assert d.connections[("t", inp)] == ("src", out)
    else:
        with pytest.raises(FMUError, match="mismatched types connecting") as e:
            load_ssp(path)
        assert "SystemStructure.ssd line" in str(e.value) and e.value.block == "t" and e.value.port == inp


def test_export_ssp_cli_refuses_an_enumeration_typecast_in_one_line_and_writes_nothing(tmp_path, fmus, capsys):
    blocks = BASE + '''
[[blocks]]
name = "cast"
type = "TypeCast"
params = {{ output_type = "Enumeration", declared_type = "Mode" }}
'''
    path, _ = _topology(tmp_path, fmus, blocks, [("c.y", "cast.u"), ("cast.y", "t.mode")])
    out = tmp_path / "x.ssp"
    assert main(["export-ssp", path, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "block 'cast' (TypeCast): port 'y' is an Enumeration" in err[0]
    assert not out.exists() and not (tmp_path / "x.ssp.part").exists()
