"""The whole run in C (fmus/_fastrun.py, ``mf_run`` in fmus/c/mf_master.c) and the cached fmpy function tables.

References: the per-step path it replaces (``MESHFLIGHT_FMU_LOOP=per-step``: the compiled groups called once
per step from the master's Python loop) and the Python loop (``MESHFLIGHT_FMU_LOOP=python``) — the same FMI
calls in the same order, so trajectories must be identical bit for bit; and the native run of the same
topology within the FMI tests' tolerance (tests/test_fmi_ssp.py, 1e-6).
"""
from __future__ import annotations

import pathlib

import numpy as np
import pytest

pytest.importorskip("fmpy")

from meshflight.components import LagVehicle, block_type  # noqa: E402
from meshflight.fmus import _fastinst, _fastrun  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.export import export_fmu  # noqa: E402
from meshflight.fmus.ssp import export_ssp, load_ssp  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402
from meshflight.topologies.loader import load  # noqa: E402

TOPO = pathlib.Path(__file__).resolve().parents[1] / "topologies" / "thesis" / "ch2_predecessor.toml"
H = 0.01


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    d = load(TOPO)
    return d, export_ssp(d, str(tmp_path_factory.mktemp("fastrun") / "p.ssp"))


def _spy(monkeypatch):
    used = []
    real = _fastrun.run_whole

    def spy(*a, **k):
        out = real(*a, **k)
        used.append(out is not None)
        return out
    monkeypatch.setattr(_fastrun, "run_whole", spy)
    return used


def _same(a, b):
    assert a.names == b.names
    for name in a.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.parametrize("coupling", ["after_step", "direct"])
def test_whole_run_of_the_ch2_archive_equals_the_per_step_path(archive, coupling, monkeypatch):
    d, ssp = archive
    fmus = load_ssp(ssp, native=False, coupling=coupling)
    used = _spy(monkeypatch)
    fast = simulate(fmus, 5.0)
    assert used == [True]                                   # the 17 FMUs ran in one compiled loop
    monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", "per-step")
    _same(fast, simulate(fmus, 5.0))
    monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", "python")
    _same(fast, simulate(fmus, 5.0))
    if coupling == "direct":                                # the native master's Gauss–Seidel convention
        ref = simulate(d, 5.0, method="blockwise")
        for name in ref.names:
            np.testing.assert_allclose(fast[name], ref[name], atol=1e-6, err_msg=name)
    assert np.ptp(fast["v5.position"]) > 1.0


@pytest.fixture(scope="module")
def parts(archive, tmp_path_factory):
    """The archive's leader source, car and controller FMUs, and an unstable controller (pole at +1e3 1/s)."""
    blocks = load_ssp(archive[1], native=False).blocks
    bad = block_type("TransferFunction")("k", num=[2.0, 1.0], den=[-1e-3, 1.0])
    return dict(u=blocks["lead"].info.path, car=blocks["v1"].info.path, k=blocks["k1"].info.path,
                bad=export_fmu(bad, str(tmp_path_factory.mktemp("parts") / "bad.fmu"), fmi_version=2,
                               interface="cs", sample_time=H))


def _pair(parts, coupling="direct", car_coupling=None, ctrl="k"):
    d = Diagram(sample_time=H, name="pair")
    d.add(FmuBlock("u", path=parts["u"], coupling=coupling))
    d.add(FmuBlock("lead", path=parts["car"], coupling=coupling))
    d.add(FmuBlock("k", path=parts[ctrl], coupling=coupling))
    d.add(FmuBlock("car", path=parts["car"], x0=-5.0, coupling=car_coupling or coupling))
    d.connect("u.y", "lead.accel")
    d.connect("lead.position", "k.u")
    d.connect("k.y", "car.accel")
    return d


def test_mixed_couplings_and_chunks_equal_the_per_step_path(parts, monkeypatch):
    d = _pair(parts, car_coupling="after_step").build()     # one FMU holds its outputs, the others are read at t_k
    monkeypatch.setattr(_fastrun, "CHUNK", 7)               # runs cut in C calls of 7 steps
    used = _spy(monkeypatch)
    fast = simulate(d, 1.0)
    assert used == [True]
    monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", "per-step")
    _same(fast, simulate(d, 1.0))


def test_a_non_finite_signal_is_reported_as_by_the_per_step_path(parts, monkeypatch):
    d = _pair(parts, ctrl="bad").build()                    # the unstable controller overflows within the run
    used = _spy(monkeypatch)
    with pytest.raises(Exception) as fast:
        simulate(d, 40.0)
    assert used == [True]
    monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", "per-step")
    with pytest.raises(Exception) as slow:
        simulate(d, 40.0)
    assert type(fast.value) is type(slow.value) and str(fast.value) == str(slow.value)
    assert "non-finite" in str(fast.value)


def test_diagrams_with_native_blocks_keep_the_per_step_path(parts, monkeypatch):
    d = _pair(parts)
    d.add(LagVehicle("native"))
    d.connect("k.y", "native.accel")
    used = _spy(monkeypatch)
    simulate(d.build(), 0.1)
    assert used == []                                        # never asked: not every batch is an FMU group


def test_cached_function_tables_equal_fmpys_own(parts, tmp_path):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    car = parts["car"]
    md = read_model_description(car)
    kw = dict(guid=md.guid, unzipDirectory=extract(car, str(tmp_path / "x")),
              modelIdentifier=md.coSimulation.modelIdentifier)
    ref = FMU2Slave(**kw)
    first, second = _fastinst.FMU2Slave(**kw), _fastinst.FMU2Slave(**kw)    # the second from the table
    for fmu in (first, second):
        for name, f in ref._functions.items():
            g = fmu._functions[name]
            assert (g.argnames, g.argtypes, g.restype) == (f.argnames, f.argtypes, f.restype), name
    assert set(second._functions) == set(ref._functions)                      # every one was asked for above
    vrs = [v.valueReference for v in md.modelVariables if v.type == "Real"]
    accel = next(v.valueReference for v in md.modelVariables if v.name == "accel")
    values = []
    for fmu in (ref, second):                                                 # the same calls, the same numbers
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.setReal([accel], [0.5])
        for k in range(10):
            fmu.doStep(k * H, H)
        values.append(fmu.getReal(vrs))
        fmu.terminate()
        fmu.freeInstance()
    assert values[0] == values[1] and any(values[0])


def test_a_library_missing_an_fmi_function_is_refused_at_load_as_by_fmpy(parts, tmp_path, monkeypatch):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(parts["car"])
    kw = dict(guid=md.guid, unzipDirectory=extract(parts["car"], str(tmp_path / "x")),
              modelIdentifier=md.coSimulation.modelIdentifier)
    _fastinst.FMU2Slave(**kw)                                                  # the table exists
    table = dict(_fastinst._TABLES[_fastinst.FMU2Slave])
    table["fmi2NoSuchFunction"] = table["fmi2DoStep"]
    monkeypatch.setitem(_fastinst._TABLES, _fastinst.FMU2Slave, table)
    with pytest.raises(AttributeError, match="fmi2NoSuchFunction"):
        _fastinst.FMU2Slave(**kw)
    assert FMU2Slave is not _fastinst.FMU2Slave


def test_fmu_declarations_are_read_once_per_file_version(parts, tmp_path):
    import shutil

    from meshflight.fmus import _fastinfo
    from meshflight.fmus.block import FmuInfo
    f = tmp_path / "car.fmu"
    shutil.copy(parts["car"], f)
    first = _fastinfo.fmu_info(str(f), FmuInfo)
    assert _fastinfo.fmu_info(str(f), FmuInfo) is first                 # the SSP import and the block share it
    shutil.copy(parts["bad"], f)                                           # another FMU at the same path
    again = _fastinfo.fmu_info(str(f), FmuInfo)
    assert again is not first and "u" in again.by_name and "accel" not in again.by_name
    f.write_bytes(b"not a zip")
    for _ in range(2):                                                      # refused every time, never kept
        with pytest.raises(Exception, match="not a zip"):
            _fastinfo.fmu_info(str(f), FmuInfo)
