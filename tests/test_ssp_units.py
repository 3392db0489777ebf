"""SSP connections between connectors of different units (issue 13 item 5, fmus/ssp_units.py).

The archives are exported from small diagrams in which an explicit native ``Gain`` converts the unit,
then edited by hand: the converting component is removed and the two connectors are joined directly,
the unit defined in the SSD's ``ssd:Units`` (or in the FMU's ``UnitDefinitions``).  References: the
archive before the edit (its explicit gain), and the native diagram with the hand-converted constant.
"""
from __future__ import annotations

import io
import re
import zipfile

import numpy as np
import pytest

pytest.importorskip("fmpy")

from meshflight.components import Constant, LagVehicle, block_type  # noqa: E402
from meshflight.errors import FMUError  # noqa: E402
from meshflight.fmus.ssp import export_ssp, load_ssp  # noqa: E402
from meshflight.fmus.ssp_units import UnitDef, base_unit  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402

H, T_FINAL, TAU = 0.01, 1.0, 0.1
FT = 0.3048                    # m per ft (exact, by definition)


def units_diagram() -> Diagram:
    """Four chains, each with an explicit native ``Gain`` converting a unit (the edits remove them):

    * c (2 ft/s²) → g0 (ft/s² → m/s², k = 0.3048) → a.accel (a LagVehicle);
    * a.position (m) → g1 (m → s, k = 1) → g2 (s → m/s², k = 0);
    * c2 (20 degC) → g3 (degC → K: k = 1, the explicit gain ignores the offset) → g4 (K → m/s², k = 0.01);
    * c4 ((1, 2, π) in "ft,ft,rad", units per element) → g6 (diag(0.3048, 0.3048, 180/π)) → g7 (identity in
      "m,m,deg").

    The outputs of g2, g4 and g7 feed nothing.
    """
    d = Diagram(sample_time=H, t_final=T_FINAL, name="units")
    gain = block_type("Gain")
    d.add(Constant("c", value=2.0, unit="ft/s2"))
    d.add(gain("g0", k=FT, input_unit="ft/s2", output_unit="m/s2"))
    d.add(LagVehicle("a", tau=TAU))
    d.add(gain("g1", k=1.0, input_unit="m", output_unit="s"))
    d.add(gain("g2", k=0.0, input_unit="s", output_unit="m/s2"))
    d.add(Constant("c2", value=20.0, unit="degC"))
    d.add(gain("g3", k=1.0, input_unit="degC", output_unit="K"))
    d.add(gain("g4", k=0.01, input_unit="K", output_unit="m/s2"))
    d.add(Constant("c4", value=1.0, direction=[1.0, 2.0, np.pi], unit="ft,ft,rad"))
    d.add(gain("g6", k=np.diag([FT, FT, 180 / np.pi]), input_unit="ft,ft,rad", output_unit="m,m,deg"))
    d.add(gain("g7", k=np.eye(3), input_unit="m,m,deg", output_unit="m,m,deg"))
    for src, dst in (("c.y", "g0.u"), ("g0.y", "a.accel"), ("a.position", "g1.u"), ("g1.y", "g2.u"),
                     ("c2.y", "g3.u"), ("g3.y", "g4.u"), ("c4.y", "g6.u"), ("g6.y", "g7.u")):
        d.connect(src, dst)
    return d.build()


def _native(accel: float):
    """Position of a LagVehicle driven by ``accel`` m/s², natively (the hand conversion's result)."""
    d = Diagram(sample_time=H, t_final=T_FINAL, name="ref")
    d.add(Constant("c", value=accel, unit="m/s2"))
    d.add(LagVehicle("a", tau=TAU))
    d.connect("c.y", "a.accel")
    return simulate(d.build())["a.position"]


def _rewrite(src: str, dst: str, ssd_edit=None, member_edit=None) -> str:
    """Copy an archive with ``ssd_edit(text)`` applied to its SSD and ``member_edit(name, bytes)`` to the rest."""
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item.filename)
            if item.filename == "SystemStructure.ssd" and ssd_edit:
                data = ssd_edit(data.decode()).encode()
            elif member_edit:
                data = member_edit(item.filename, data)
            zo.writestr(item, data)
    return dst


def _bypass(gain: str, src: str, units: str = ""):
    """SSD edit: remove component ``gain``, join ``src`` to what the gain fed, add ``units`` to ssd:Units."""
    def edit(ssd: str) -> str:
        ssd = re.sub(rf'\s*<ssd:Component name="{gain}".*?</ssd:Component>', "", ssd, flags=re.S)
        ssd = re.sub(rf'\s*<ssd:Connection startElement="[^"]*" startConnector="[^"]*" endElement="{gain}"[^>]*/>',
                     "", ssd)
        sb, sc = src.split(".")
        ssd = ssd.replace(f'<ssd:Connection startElement="{gain}" startConnector="y',     # y, or y[i]
                          f'<ssd:Connection startElement="{sb}" startConnector="{sc}')
        for name in re.findall(r'<ssc:Unit name="([^"]+)"', units):     # replaces the export's own definition
            ssd = re.sub(rf'\s*<ssc:Unit name="{re.escape(name)}">.*?</ssc:Unit>', "", ssd, flags=re.S)
        return ssd.replace("<ssd:Units>", "<ssd:Units>" + units, 1)
    return edit


def _unit(name: str, **base) -> str:
    attrs = " ".join(f'{k}="{v}"' for k, v in base.items())
    return f'<ssc:Unit name="{name}"><ssc:BaseUnit {attrs}/></ssc:Unit>'


@pytest.fixture(scope="module")
def work(tmp_path_factory, monkeypatch_module):
    monkeypatch_module.setenv("MESHFLIGHT_CACHE", str(tmp_path_factory.mktemp("cache")))
    return tmp_path_factory.mktemp("ssp_units")


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


@pytest.fixture(scope="module")
def ft_ssp(work):
    """The archive of :func:`units_diagram`, exported once."""
    return export_ssp(units_diagram(), str(work / "units.ssp"))


def _line(path: str, text: str) -> int:
    ssd = zipfile.ZipFile(path).read("SystemStructure.ssd").decode().splitlines()
    return 1 + next(i for i, s in enumerate(ssd) if text in s)


def test_ft_to_m_connection_is_converted_like_the_hand_conversion(ft_ssp, work):
    path = _rewrite(ft_ssp, str(work / "ft_direct.ssp"), _bypass("g0", "c.y", _unit("ft/s2", m=1, s=-2, factor=FT)))
    d = load_ssp(path)
    assert "g0" not in d.blocks and "a_accel_ssp_unit" in d.blocks
    np.testing.assert_allclose(d.blocks["a_accel_ssp_unit"].K, [[FT]], rtol=1e-15)
    x = simulate(d)["a.position"]
    np.testing.assert_allclose(x, _native(2.0 * FT), atol=1e-12)                 # the hand conversion
    np.testing.assert_allclose(x, simulate(load_ssp(ft_ssp))["a.position"], atol=1e-12)   # the explicit gain
    t = np.arange(len(x)) * H                 # LagVehicle from rest: a (t²/2 − τt + τ²(1 − e^(−t/τ)))
    np.testing.assert_allclose(x, 2.0 * FT * (t * t / 2 - TAU * t + TAU ** 2 * (1 - np.exp(-t / TAU))), atol=1e-9)


def test_undefined_unit_is_refused_naming_both_units_and_the_line(ft_ssp, work):
    # the export defines the units it writes (ft/s2 with factor 0.3048): remove that definition too
    undefine = lambda ssd: re.sub(r'\s*<ssc:Unit name="ft/s2">.*?</ssc:Unit>', "", ssd, flags=re.S)  # noqa: E731
    path = _rewrite(ft_ssp, str(work / "ft_undefined.ssp"), lambda ssd: undefine(_bypass("g0", "c.y")(ssd)))
    line = _line(path, 'startElement="c" startConnector="y" endElement="a"')
    with pytest.raises(FMUError) as e:
        load_ssp(path)
    assert str(e.value).startswith(f"{path}: SystemStructure.ssd line {line}: mismatched units connecting c.y (ft/s2) "
                                   "to a.accel (m/s2): 'ft/s2' is defined neither by the FMU nor in the SSD's Units")


def test_m_to_s_is_refused_with_one_error(ft_ssp, work):
    path = _rewrite(ft_ssp, str(work / "ms_direct.ssp"), _bypass("g1", "a.position"))     # a.position (m) → g2.u (s)
    line = _line(path, 'startElement="a" startConnector="position" endElement="g2"')
    with pytest.raises(FMUError) as e:
        load_ssp(path)
    assert str(e.value) == (f"{path}: SystemStructure.ssd line {line}: mismatched units connecting a.position (m) to "
                            "g2.u (s): 'm' is m and 's' is s; their SI base units differ, so they do not convert")


def test_offset_units_convert_with_factor_and_offset(ft_ssp, work):
    # 20 degC straight into g4's input in K: 293.15 K, × 0.01
    d = load_ssp(_rewrite(ft_ssp, str(work / "deg_direct.ssp"),
                          _bypass("g3", "c2.y", _unit("degC", K=1, offset=273.15))))
    assert {"g4_u_ssp_unit", "g4_u_ssp_offset", "g4_u_ssp_offset_value"} <= set(d.blocks)
    np.testing.assert_allclose(simulate(d)["g4.y"], 0.01 * 293.15, rtol=1e-14)


PER_ELEMENT = _unit("ft", m=1, factor=FT) + _unit("deg", rad=1, factor=np.pi / 180)


def test_units_listed_per_element_convert_element_by_element(ft_ssp, work):
    d = load_ssp(_rewrite(ft_ssp, str(work / "per_element.ssp"), _bypass("g6", "c4.y", PER_ELEMENT)))
    np.testing.assert_allclose(np.diag(d.blocks["g7_u_ssp_unit"].K), [FT, FT, 180 / np.pi], rtol=1e-15)
    y = simulate(d)["g7.y"]
    np.testing.assert_allclose(y, np.tile([FT, 2 * FT, 180.0], (len(y), 1)), rtol=1e-14)


def test_swapped_elements_convert_through_the_selection(ft_ssp, work):
    # c4.y[2] → g7.u[1] and c4.y[1] → g7.u[2] (ft → m), c4.y[3] → g7.u[3] (rad → deg)
    def edit(ssd: str) -> str:
        ssd = _bypass("g6", "c4.y", PER_ELEMENT)(ssd)
        a = 'startElement="c4" startConnector="y[1]" endElement="g7" endConnector="u[1]"'
        b = 'startElement="c4" startConnector="y[2]" endElement="g7" endConnector="u[2]"'
        assert a in ssd and b in ssd
        return ssd.replace(a, a.replace("u[1]", "u[2]")).replace(b, b.replace("u[2]", "u[1]"))
    d = load_ssp(_rewrite(ft_ssp, str(work / "swapped.ssp"), edit))
    np.testing.assert_allclose(d.blocks["g7_u_ssp_select"].K, [[0, FT, 0], [FT, 0, 0], [0, 0, 180 / np.pi]],
                               rtol=1e-15)
    y = simulate(d)["g7.y"]
    np.testing.assert_allclose(y, np.tile([2 * FT, FT, 180.0], (len(y), 1)), rtol=1e-14)


def _fmu_units(definition: str):
    """Member edit: give c.fmu's modelDescription the unit definition ``definition`` for ft/s2."""
    def edit(name: str, data: bytes) -> bytes:
        if name != "resources/c.fmu":
            return data
        out = io.BytesIO()
        with zipfile.ZipFile(io.BytesIO(data)) as zi, zipfile.ZipFile(out, "w") as zo:
            for item in zi.infolist():
                b = zi.read(item.filename)
                if item.filename == "modelDescription.xml":
                    b = re.sub(rb'<Unit name="ft/s2"\s*(/>|>.*?</Unit>)', definition.encode(), b, flags=re.S)
                    assert definition.encode() in b
                zo.writestr(item, b)
        return out.getvalue()
    return edit


def test_fmu_unit_definitions_are_used_and_conflicts_refused(ft_ssp, work):
    fmu_def = f'<Unit name="ft/s2"><BaseUnit m="1" s="-2" factor="{FT}"/></Unit>'
    path = _rewrite(ft_ssp, str(work / "ft_fmu.ssp"), _bypass("g0", "c.y"), _fmu_units(fmu_def))
    d = load_ssp(path, native=False)            # c and a are FmuBlocks: c's unit comes from its FMU
    np.testing.assert_allclose(simulate(d)["a.position"], _native(2.0 * FT), atol=1e-9)
    bad = _rewrite(ft_ssp, str(work / "ft_conflict.ssp"),
                   _bypass("g0", "c.y", _unit("ft/s2", m=1, s=-2, factor=0.3)), _fmu_units(fmu_def))
    with pytest.raises(FMUError, match=r"mismatched units connecting c.y \(ft/s2\) to a.accel \(m/s2\): unit "
                                       r"'ft/s2' is defined as m·s-2 × 0.3048 by the FMU c.fmu but as m·s-2 × 0.3 "
                                       r"by the SSD \(line \d+\)"):
        load_ssp(bad, native=False)


def _tau_in(value: str, unit: str, units: str = ""):
    """SSD edit: car a's exported binding tau = 0.1 becomes ``value`` in ``unit`` (and g0 is kept)."""
    def edit(ssd: str) -> str:
        ssd, n = re.subn(r'(<ssv:Parameter name="tau">\s*<ssv:Real value=")0\.1(")', rf'\g<1>{value}\2 unit="{unit}"',
                         ssd)
        assert n == 1
        return ssd.replace("<ssd:Units>", "<ssd:Units>" + units, 1)
    return edit


def test_parameter_binding_in_another_unit_is_converted_or_refused(ft_ssp, work):
    d = load_ssp(_rewrite(ft_ssp, str(work / "tau_ms.ssp"), _tau_in("300", "ms", _unit("ms", s=1, factor=1e-3))))
    ref = Diagram(sample_time=H, t_final=T_FINAL, name="ref")          # 300 ms = 0.3 s, by hand
    ref.add(Constant("c", value=2.0 * FT, unit="m/s2"))
    ref.add(LagVehicle("a", tau=0.3))
    ref.connect("c.y", "a.accel")
    np.testing.assert_allclose(simulate(d)["a.position"], simulate(ref.build())["a.position"], atol=1e-12)
    with pytest.raises(FMUError, match=r"component 'a': parameter binding 'tau' is given in 'm' but the variable is "
                                       r"in 's': 'm' is m and 's' is s; their SI base units differ"):
        load_ssp(_rewrite(ft_ssp, str(work / "tau_m.ssp"), _tau_in("3", "m")))


def test_unit_definitions_describe_and_si_names():
    assert base_unit("km") is None and base_unit("kg*m/s2") == {"kg": 1, "m": 1, "s": -2}
    assert UnitDef("deg", (0,) * 7 + (1,), np.pi / 180).describe() == f"rad × {np.pi / 180:g}"
