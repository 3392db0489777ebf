"""Issue 13 audit: exported units carry their definitions, and SSD connectors in a compatible unit convert.

* Every ``<Unit>`` meshflight writes (FMU ``UnitDefinitions``, SSD ``ssd:Units``) has a ``<BaseUnit>``:
  SI exponents, and the factor of a scaled unit (``ft`` = 0.3048 m by definition, ``deg`` = π/180 rad).
* meshflight's own import converts with them: a foreign tool's archive joining an FMU output in ``ft/s2``
  straight to an input in ``m/s2`` needs no hand-written definition any more.
* An SSD connector declaring another unit than its FMU variable's is converted when the two convert
  (SSP 1.0: variable → connector → connection → connector → variable composes to variable → variable),
  refused when they do not.

References: the definition of the foot (0.3048 m exactly), the closed form of a LagVehicle from rest,
x(t) = a (t²/2 − τt + τ²(1 − e^(−t/τ))), and fmpy's reader and validator of the model description.
"""
from __future__ import annotations

import math
import re
import zipfile

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from meshflight.components import Constant, LagVehicle, block_type  # noqa: E402
from meshflight.errors import FMUError  # noqa: E402
from meshflight.fmus.export import export_fmu  # noqa: E402
from meshflight.fmus.ssp import export_ssp, load_ssp  # noqa: E402
from meshflight.fmus.ssp_units import export_definition  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402

H, T_FINAL, TAU = 0.01, 0.5, 0.1
FT = 0.3048                    # m per ft (exact, by definition)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("MESHFLIGHT_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield tmp_path_factory.mktemp("audit_units")
    mp.undo()


def _ft_diagram():
    """c (2 ft/s²) → g0 (explicit ft/s² → m/s², k = 0.3048) → a.accel (LagVehicle, m/s²)."""
    d = Diagram(sample_time=H, t_final=T_FINAL, name="ft")
    d.add(Constant("c", value=2.0, unit="ft/s2"))
    d.add(block_type("Gain")("g0", k=FT, input_unit="ft/s2", output_unit="m/s2"))
    d.add(LagVehicle("a", tau=TAU))
    d.connect("c.y", "g0.u")
    d.connect("g0.y", "a.accel")
    return d.build()


@pytest.fixture(scope="module")
def ft_ssp(work):
    return export_ssp(_ft_diagram(), str(work / "ft.ssp"))


def _closed_form(accel: float) -> np.ndarray:
    t = np.arange(int(round(T_FINAL / H)) + 1) * H
    return accel * (t * t / 2 - TAU * t + TAU ** 2 * (1 - np.exp(-t / TAU)))


def _rewrite(src, dst, edit) -> str:
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                data = edit(data.decode()).encode()
            zo.writestr(item, data)
    return str(dst)


def _bypass_g0(ssd: str) -> str:
    """Remove g0 and join c.y (ft/s²) straight to a.accel (m/s²); drop the SSD's unit definitions."""
    ssd = re.sub(r'\s*<ssd:Component name="g0".*?</ssd:Component>', "", ssd, flags=re.S)
    ssd = re.sub(r'\s*<ssd:Connection startElement="c" startConnector="y" endElement="g0"[^>]*/>', "", ssd)
    ssd = ssd.replace('<ssd:Connection startElement="g0" startConnector="y"',
                      '<ssd:Connection startElement="c" startConnector="y"')
    return re.sub(r"\s*<ssd:Units>.*?</ssd:Units>", "", ssd, flags=re.S)


def test_export_definition_of_si_and_scaled_units():
    assert export_definition("m/s2") == {"m": "1", "s": "-2"}
    assert export_definition("1/s") == {"s": "-1"}
    assert export_definition("m/s/s") == {"m": "1", "s": "-2"}           # a derivative's unit, per second
    assert export_definition("ft/s") == {"m": "1", "s": "-1", "factor": repr(FT)}
    assert export_definition("rad/s") == {"s": "-1", "rad": "1"}
    assert float(export_definition("deg")["factor"]) == math.pi / 180
    assert float(export_definition("km/h")["factor"]) == pytest.approx(1 / 3.6, rel=1e-15)
    assert export_definition("degC") == {"K": "1", "offset": "273.15"}
    assert export_definition("veh") is None and export_definition("") is None


@pytest.mark.parametrize("version, interface", [(2, "cs"), (3, "me")])
def test_exported_units_carry_base_units_fmpy_reads(work, version, interface):
    from fmpy.validation import validate_fmu
    c = Constant("c", value=1.0, direction=[1.0, 2.0, 3.0], unit="ft,ft/s,deg")
    path = export_fmu(c, str(work / f"c{version}.fmu"), fmi_version=version, interface=interface, sample_time=H)
    assert validate_fmu(path) == []
    units = {u.name: u.baseUnit for u in fmpy.read_model_description(path).unitDefinitions}
    assert set(units) >= {"ft", "ft/s", "deg"}
    assert (units["ft"].m, units["ft"].factor) == (1, FT)
    assert (units["ft/s"].m, units["ft/s"].s, units["ft/s"].factor) == (1, -1, FT)
    assert (units["deg"].rad, units["deg"].factor) == (1, math.pi / 180)


def test_ssd_units_define_the_scaled_units_of_connectors(ft_ssp):
    ssd = zipfile.ZipFile(ft_ssp).read("SystemStructure.ssd").decode()
    assert re.search(r'<ssc:Unit name="ft/s2">\s*<ssc:BaseUnit m="1" s="-2" factor="0.3048"\s*/>', ssd)
    assert re.search(r'<ssd:Connector name="y" kind="output">\s*<ssc:Real unit="ft/s2"', ssd)


def test_own_import_converts_with_the_exported_fmu_definitions(ft_ssp, work):
    # no SSD definitions left: c's FMU defines ft/s2 itself, so the direct connection converts (was refused)
    path = _rewrite(ft_ssp, work / "bypass.ssp", _bypass_g0)
    d = load_ssp(path, native=False)
    np.testing.assert_allclose(simulate(d)["a.position"], _closed_form(2.0 * FT), atol=1e-9)


def _connector_unit(component: str, connector: str, unit: str, units: str = ""):
    def edit(ssd: str) -> str:
        i = ssd.index(f'<ssd:Component name="{component}"')
        j = ssd.index(f'<ssd:Connector name="{connector}"', i)
        k = ssd.index('unit="', j) + len('unit="')
        ssd = ssd[:k] + unit + ssd[ssd.index('"', k):]
        return ssd.replace("<ssd:Units>", "<ssd:Units>" + units, 1)
    return edit


KMH_S = '<ssc:Unit name="km/h/s"><ssc:BaseUnit m="1" s="-2" factor="0.2777777777777778" /></ssc:Unit>'


@pytest.mark.parametrize("native", [True, False])
def test_connector_in_a_compatible_unit_is_converted(ft_ssp, work, native):
    # a.accel's connector declared in km/h/s (its variable is in m/s2): the values cross in km/h/s and are
    # converted back, so the run is the archive's own (was refused: "a connector has its variable's unit")
    path = _rewrite(ft_ssp, work / f"kmh{native}.ssp", _connector_unit("a", "accel", "km/h/s", KMH_S))
    np.testing.assert_allclose(simulate(load_ssp(path, native=native))["a.position"], _closed_form(2.0 * FT),
                               atol=1e-9)


def test_connector_in_a_unit_that_does_not_convert_is_refused(ft_ssp, work):
    bad = _rewrite(ft_ssp, work / "accel_s.ssp", _connector_unit("a", "accel", "s"))
    with pytest.raises(FMUError, match=r"SystemStructure.ssd line \d+: connector 'accel' of component 'a': unit "
                                       r"'s', but the FMU variable is in 'm/s2': 's' is s and 'm/s2' is m·s-2; "
                                       r"their SI base units differ"):
        load_ssp(bad)
    nowhere = _rewrite(ft_ssp, work / "accel_furlong.ssp", _connector_unit("a", "accel", "furlong/s2"))
    with pytest.raises(FMUError, match=r"unit 'furlong/s2', but the FMU variable is in 'm/s2', and 'furlong/s2' "
                                       r"is defined neither by the FMU nor in the SSD's Units"):
        load_ssp(nowhere)
