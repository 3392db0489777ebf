"""Typed [analysis]/[synthesis] specifications built by the loader, and errors located without parsing
messages (issue 12, item 5: solvers never read files; the loader maps a spec field back to its line).

The reference of every line number is the text itself: the test finds the line of the key by scanning
the TOML text it wrote, independently of the loader's key→line map.
"""
from __future__ import annotations

import ast
import dataclasses
import os
import pathlib

import numpy as np
import pytest

import meshflight as mf
from meshflight.errors import AnalysisError, TopologyError
from meshflight.topologies.sections import analysis_spec
from meshflight.topologies.specs import AnalysisSpec, OutputSpec, SynthesisSpec
from meshflight.topologies.writer import closed_document, toml_text

ROOT = pathlib.Path(__file__).resolve().parents[1]
PRED = str(ROOT / "topologies" / "thesis" / "ch2_predecessor.toml")
LOSSY = str(ROOT / "topologies" / "examples" / "platoon_leader_lossy.toml")
SECOND = str(ROOT / "topologies" / "thesis" / "ch5_second_order.toml")


def line_of(text: str, start: str) -> int:
    """1-based line of the first line of ``text`` that starts with ``start`` (the test's own reference)."""
    return next(i for i, ln in enumerate(text.splitlines(), 1) if ln.startswith(start))


def test_the_diagram_carries_frozen_typed_specs():
    d = mf.load(PRED)
    assert isinstance(d.analysis, AnalysisSpec) and isinstance(d.synthesis, SynthesisSpec)
    # the predecessor pattern's defaults (patterns._string): w = the lead input, z = the N = 5 spacing errors
    assert d.analysis.inputs == ("lead.y",)
    assert d.analysis.outputs == tuple(OutputSpec(f"e{i}.e") for i in range(1, 6))
    assert d.synthesis.empty and d.analysis.line("inputs") is None       # a pattern's defaults are in no file
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.analysis.inputs = ("x.y",)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.analysis.outputs[0].signal = "x.y"


def test_synthesis_spec_fields_and_lines():
    text = open(SECOND).read()
    d = mf.load(SECOND)
    # docs/api.md, "From a topology": controls = ["control.u"], measurements = ["ch.y"]
    assert d.synthesis.controls == ("control.u",) and d.synthesis.measurements == ("ch.y",)
    assert d.synthesis.line("controls") == line_of(text, "controls")
    assert d.synthesis.line("measurements") == line_of(text, "measurements")
    assert d.analysis.line("outputs") == line_of(text, "outputs")


def test_an_analysis_port_fault_names_file_and_line_of_its_key(tmp_path):
    base = open(PRED).read()
    for key, ref, what in (("outputs", "e9.e", "no block 'e9'"), ("inputs", "lead.q", "has no port 'q'")):
        text = base + f'\n[analysis]\n{key} = ["{ref}"]\n'
        path = tmp_path / f"{key}.toml"
        path.write_text(text)
        d = mf.load(str(path))
        with pytest.raises(AnalysisError, match=what) as info:
            mf.linearize(d)
        e = info.value
        assert (e.file, e.line) == (str(path), line_of(text, key))
        assert str(e).startswith(f"{path}:{line_of(text, key)}: [analysis]")


def test_an_outputs_argument_has_no_line():
    # signals given to linearize() are the caller's, not the file's: the fault names the file only
    with pytest.raises(AnalysisError, match="no block 'e9'") as info:
        mf.linearize(mf.load(PRED), outputs=["e9.e"])
    assert info.value.line is None and info.value.file == PRED


@pytest.mark.parametrize("old, new, key", [
    ("lambda = 0.5", "lambda = 2.0", "lambda"),
    ('kind = "leader_predecessor"', 'kind = "leder"', "kind"),      # "unknown pattern kind ...": no "[table]"
    ("leader_speed_gain = 1.0", "leader_speed_gain = -1.0", "leader_speed_gain"),
])
def test_a_pattern_fault_gets_its_line_from_the_key_it_names(old, new, key):
    text = open(LOSSY).read().replace(old, new)
    with pytest.raises(TopologyError) as info:
        mf.load("/x/topo.toml", text=text)
    e = info.value
    assert e.where == ("pattern", key) and e.line == line_of(text, key)
    assert str(e).startswith(f"/x/topo.toml:{e.line}: ")


def _leading_text(node) -> str:
    """The literal text a message expression starts with: ``"..."``, ``f"..."``, ``"..." + x``, ``f"..."[:300]``."""
    if isinstance(node, ast.Constant):
        return str(node.value)
    if isinstance(node, ast.JoinedStr):
        return _leading_text(node.values[0]) if node.values else ""
    if isinstance(node, ast.BinOp):
        return _leading_text(node.left)
    if isinstance(node, ast.Subscript):
        return _leading_text(node.value)
    return ""


def test_every_table_message_of_the_generators_names_its_key():
    """Each ``TopologyError("[table] ...")`` a pattern generator raises passes ``where=(table, key)``: the loader
    finds the line from it and parses no message (a new raise without one would lose its line)."""
    missing = []
    for f in sorted((ROOT / "topologies").glob("patterns*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if (isinstance(node, ast.Call) and getattr(node.func, "id", None) == "TopologyError" and node.args
                    and _leading_text(node.args[0]).startswith("[")
                    and not any(k.arg == "where" for k in node.keywords)):
                missing.append(f"{f.name}:{node.lineno}")
    assert not missing, missing


def test_synthesis_table_is_strict_with_its_line(tmp_path):
    text = open(SECOND).read().replace('measurements = ["ch.y"]', 'measurements = ["ch.y"]\nmeasurement = ["y.y"]')
    with pytest.raises(TopologyError, match="unknown key 'measurement'.*did you mean 'measurements'") as info:
        mf.load("/x/syn.toml", text=text)
    assert info.value.line == line_of(text, "measurement =")


def test_analysis_spec_round_trips_its_table():
    d = mf.load(PRED)
    table = {"inputs": ["lead.y", "v3.disturbance"], "outputs": ["e1.e", {"signal": "k2.y", "weight": 0.1}],
             "propagation_model": "continuous"}
    spec = analysis_spec(table, d, "ssp")
    assert spec.as_table() == table and spec.source == "ssp" and spec.lines == ()
    assert spec.outputs[1] == OutputSpec("k2.y", 0.1)
    with pytest.raises(TopologyError, match="propagation_model"):
        analysis_spec({"propagation_model": "fast"}, d)


def test_weights_from_the_spec_reach_the_linearization():
    # z = 0.1 · u_2: the C and D rows of the weighted output are 0.1 times the unweighted ones
    d = mf.load(PRED)
    plain = mf.linearize(d, outputs=["k2.y"], reduce=False)
    text = open(PRED).read() + '\n[analysis]\noutputs = [{ signal = "k2.y", weight = 0.1 }]\n'
    weighted = mf.linearize(mf.load(PRED, text=text), reduce=False)
    np.testing.assert_allclose(weighted.C[0], 0.1 * plain.C[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(weighted.D[0], 0.1 * plain.D[0], rtol=0, atol=1e-15)


def test_closed_document_keeps_the_overrides_and_adds_blocks():
    d = mf.load(LOSSY, overrides={"vehicle.tau": 0.2, "pattern.spacing": 7.0})
    doc = closed_document(d, params={"ch": {"p": 0.3}},
                          blocks=[{"name": "extra", "type": "Constant", "params": {"value": 1.0}}])
    back = mf.load("/x/closed.toml", text=toml_text(doc, ["a comment"]))
    assert back.blocks["v2"].params["tau"] == 0.2 and back.blocks["v2"].params["x0"] == -14.0   # x_i(0) = −i·7
    assert back.blocks["ch"].params["p"] == 0.3 and "extra" in back.blocks
    assert d.blocks["ch"].params["p"] == mf.load(LOSSY).blocks["ch"].params["p"] != 0.3      # d is unchanged
    assert back.analysis.as_table() == d.analysis.as_table()
    with pytest.raises(TopologyError, match="no block 'nope'"):
        closed_document(d, params={"nope": {"p": 0.1}})
    from meshflight.topologies import Diagram
    with pytest.raises(TopologyError, match="not loaded from a topology"):
        closed_document(Diagram())


def test_solvers_read_no_file_while_analysing(monkeypatch):
    # the loaded diagram is all a linearization and a string rebuild need: no open() after load
    import builtins
    from meshflight.solvers.stability import rebuild_string
    d = mf.load(LOSSY, overrides={"vehicle.tau": 0.2})
    opened = []
    real = builtins.open
    monkeypatch.setattr(builtins, "open", lambda f, *a, **k: opened.append(os.fspath(f)) or real(f, *a, **k))
    mf.linearize(rebuild_string(d, 2))
    assert [f for f in opened if f.endswith(".toml")] == []


@pytest.mark.parametrize("old, new, fragment", [
    ('params = { p = 0.1, policy = "zero" }', 'params = { p = 1.5, policy = "zero" }', "parameter 'p'"),
    ('params = { k = 1.0 }', 'params = { k = 1.0, kk = 2 }', "unknown parameter 'kk'"),
])
def test_a_block_parameter_fault_is_put_on_the_line_of_its_key(old, new, fragment):
    # the block says which parameter (where = ("params", name)); the loader finds that key's line in the item,
    # which here is not the [[blocks]] header (the fallback when no key is named)
    text = open(SECOND).read().replace(old, new)
    with pytest.raises(TopologyError, match=fragment) as info:
        mf.load("/x/t.toml", text=text)
    want = line_of(text, new)
    header = max(i for i, ln in enumerate(text.splitlines()[:want], 1) if ln.startswith("[[blocks]]"))
    assert info.value.line == want != header and info.value.where == ("params", fragment.split("'")[1])


def test_every_parameter_fault_of_a_block_names_its_parameter():
    """Each ``ParameterError`` of a block whose message starts by naming a parameter (``parameter 'tau' ...``,
    ``unknown parameter ...``, ``f"{where} ..."`` with ``where = f"parameter ..."``) passes ``where=("params",
    name)``, so the loader finds the key's line without reading the message."""
    missing = []
    for f in sorted((ROOT / "components").glob("*.py")) + [ROOT / "fmus" / "typecast.py"]:
        for node in ast.walk(ast.parse(f.read_text())):
            if not (isinstance(node, ast.Call) and getattr(node.func, "id", None) == "ParameterError" and node.args):
                continue
            first = node.args[0]
            lead = _leading_text(first)
            aliased = (isinstance(first, ast.JoinedStr) and first.values
                       and isinstance(first.values[0], ast.FormattedValue)
                       and getattr(first.values[0].value, "id", None) == "where")
            if (lead.startswith(("parameter ", "unknown parameter", "missing parameter")) or aliased) \
                    and not any(k.arg == "where" for k in node.keywords):
                missing.append(f"{f.name}:{node.lineno}")
    assert not missing, missing


def test_a_spec_built_in_code_is_normalized_and_checked():
    spec = AnalysisSpec(inputs=["lead.y"], outputs=["e1.e", {"signal": "k1.y", "weight": [0.5]}])
    assert spec.inputs == ("lead.y",) and spec.outputs == (OutputSpec("e1.e"), OutputSpec("k1.y", (0.5,)))
    assert SynthesisSpec(controls=["a.u"]).controls == ("a.u",)
    with pytest.raises(TopologyError, match="propagation_model"):
        AnalysisSpec(propagation_model="fast")
    d = mf.load(PRED)
    d.analysis = AnalysisSpec(inputs=["lead.y"], outputs=["e2.e"])
    m = mf.linearize(d)
    assert m.D[0].shape == (1, 1)                                      # one input w, one output z


def test_a_resampled_diagram_keeps_the_lines_of_its_specs(tmp_path):
    from meshflight.topologies.rebuild import with_sample_time
    text = open(PRED).read() + '\n[analysis]\noutputs = ["e9.e"]\n'
    path = tmp_path / "t.toml"
    path.write_text(text)
    d = with_sample_time(mf.load(str(path)), 0.05)
    with pytest.raises(AnalysisError, match="no block 'e9'") as info:
        mf.linearize(d)
    assert (info.value.file, info.value.line) == (str(path), line_of(text, "outputs"))
