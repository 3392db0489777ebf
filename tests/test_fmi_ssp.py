"""Cross-tool checks: the Chapter 2 platoon with FMU vehicles, its SSP archive in meshflight,
fmpy.ssp and libcosim, and the CLI command functions.  FMUs are built during the session."""
from __future__ import annotations

import argparse
import os
import pathlib
import re
import zipfile

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy.validation import validate_fmu  # noqa: E402

from meshflight.errors import FMUError  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.export import export_fmu  # noqa: E402
from meshflight.fmus.ssp import export_ssp, load_ssp  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402
from meshflight.topologies.loader import load  # noqa: E402

TOPO = pathlib.Path(__file__).resolve().parents[1] / "topologies" / "thesis" / "ch2_predecessor.toml"
TOL = 1e-6   # the cross-tool tolerance


@pytest.fixture(scope="session")
def platoon():
    return load(TOPO)


@pytest.fixture(scope="session")
def work(tmp_path_factory):
    os.environ["MESHFLIGHT_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    return tmp_path_factory.mktemp("ssp")


@pytest.fixture(scope="session")
def ssp_file(platoon, work):
    return export_ssp(platoon, str(work / "p.ssp"))


def _swapped(d, work, version, interface):
    """The platoon with every LagVehicle replaced by its exported FMU."""
    n = Diagram(sample_time=d.sample_time, t_final=d.t_final, name=d.name)
    for name, b in d.blocks.items():
        if type(b).__name__ == "LagVehicle":
            f = export_fmu(b, str(work / f"{name}_{version}{interface}.fmu"), fmi_version=version,
                           interface=interface, sample_time=d.sample_time)
            n.add(FmuBlock(name, path=f))
        else:
            n.add(b)
    for (db, dp), (sb, sp) in d.connections.items():
        n.connect(f"{sb}.{sp}", f"{db}.{dp}")
    n.formation = d.formation
    n.analysis = d.analysis
    return n.build()


def _assert_same(r, ref, names, tol=TOL):
    for k in names:
        np.testing.assert_allclose(r[k], ref[k], atol=tol, err_msg=k)


def test_platoon_with_fmi2_cs_vehicles_gives_the_same_trajectories(platoon, work):
    # FMU blocks are held over a step, so the reference is the blockwise (per-block ZOH) master
    ref = simulate(platoon, method="blockwise")
    r = simulate(_swapped(platoon, work, 2, "cs"))
    _assert_same(r, ref, ref.names)


def test_platoon_with_fmi3_me_vehicles_gives_the_same_trajectories(platoon, work):
    ref = simulate(platoon, 2.0, method="blockwise")
    r = simulate(_swapped(platoon, work, 3, "me"), 2.0)     # 2 s: ME steps integrate in Python (DOP853)
    _assert_same(r, ref, ref.names)


def test_ssp_archive_is_schema_valid_and_holds_valid_fmus(ssp_file, platoon, work):
    from fmpy.ssp.ssd import read_ssd
    ssd = read_ssd(ssp_file, validate=True)            # fmpy's SSP 1.0 schema
    assert {c.name for c in ssd.system.elements} == set(platoon.blocks)
    with zipfile.ZipFile(ssp_file) as zf:
        zf.extract("resources/v1.fmu", work)
    assert validate_fmu(str(work / "resources" / "v1.fmu")) == []


def test_ssp_round_trip_gives_the_toml_peak_spacing_errors(ssp_file, platoon):
    ref = simulate(platoon).followers()
    got = simulate(load(ssp_file)).followers()           # the loader dispatches .ssp to load_ssp
    assert [f["name"] for f in got] == [f["name"] for f in ref]
    np.testing.assert_allclose([f["peak_spacing_error"] for f in got], [f["peak_spacing_error"] for f in ref],
                               rtol=TOL)


def test_ssp_as_black_box_fmus_equals_blockwise_master(ssp_file, platoon):
    d = load_ssp(ssp_file, native=False)
    assert all(isinstance(b, FmuBlock) for b in d.blocks.values())
    ref = simulate(platoon, 5.0, method="blockwise")
    _assert_same(simulate(d, 5.0), ref, ref.names)


def test_libcosim_equals_meshflight_after_step_coupling(ssp_file):
    cosim = pytest.importorskip("libcosimpy.CosimExecution", reason="libcosimpy is not installed")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    steps, h_ns = 300, 10_000_000                      # 3 s at the topology's 0.01 s, in libcosim's nanoseconds
    ex = cosim.CosimExecution.from_ssp_file(ssp_file, step_size=h_ns)
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    names = ["v1", "v5", "k1"]
    idx = {n: ex.slave_index_from_instance_name(n) for n in names}
    vr = {n: {v.name.decode(): v.reference for v in ex.slave_variables(idx[n])} for n in names}
    rows = []
    for _ in range(steps):
        ex.step(1)
        rows.append([obs.last_real_values(idx["v1"], [vr["v1"]["position"]])[0],
                     obs.last_real_values(idx["v5"], [vr["v5"]["position"]])[0],
                     obs.last_real_values(idx["k1"], [vr["k1"]["y"]])[0]])
    lib = np.array(rows)
    # libcosim steps every FMU, then passes outputs on: meshflight's coupling="after_step" (docs/fmi.md);
    # its values after step k are ours at t_{k+1}
    r = simulate(load_ssp(ssp_file, native=False, coupling="after_step"), steps * 0.01)
    ours = np.c_[r["v1.position"], r["v5.position"], r["k1.y"]][1:]
    np.testing.assert_allclose(lib, ours, atol=TOL)


def test_fmpy_ssp_runs_the_archive_and_reaches_the_same_steady_state(ssp_file, platoon):
    from fmpy.ssp.simulation import simulate_ssp
    res = simulate_ssp(ssp_file, stop_time=40.0, step_size=0.01)
    ref = simulate(platoon, method="blockwise")   # FMUs hold the lead input (ZOH); "exact" holds it first-order
    # fmpy.ssp starts every connector at 0 (not at the FMUs' initial outputs) and is a Jacobi master, so
    # the transient differs; after 40 s every car cruises at the leader's 20 m/s (Eq 2.8: 2 m/s2 over 10 s)
    # and holds its spacing: positions agree with meshflight's to 1e-3 m (measured)
    for i in range(6):
        assert abs(res[f"v{i}.velocity"][-1] - ref[f"v{i}.velocity"][-1]) < 1e-3
        assert abs(res[f"v{i}.position"][-1] - ref[f"v{i}.position"][-1]) < 1e-3
    assert abs(ref["v5.velocity"][-1] - 20.0) < 1e-3


def test_ssp_errors(tmp_path, ssp_file):
    with pytest.raises(FMUError, match="not found"):
        load_ssp(str(tmp_path / "none.ssp"))
    bad = tmp_path / "bad.ssp"
    bad.write_bytes(b"zzz")
    with pytest.raises(FMUError, match="not an SSP"):
        load_ssp(str(bad))
    with pytest.raises(FMUError, match="no component 'car9'"):
        load_ssp(ssp_file, overrides={"car9.tau": 0.2})


def test_ssp_unit_mismatch_is_an_fmu_error(tmp_path, ssp_file):
    # re-declare the spacing sensor's inputs in km: v0.position (m) -> e1 no longer fits
    src = zipfile.ZipFile(ssp_file)
    dst = tmp_path / "units.ssp"
    with zipfile.ZipFile(dst, "w") as zo:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "resources/e1.fmu":
                inner = tmp_path / "e1.fmu"
                inner.write_bytes(data)
                fixed = tmp_path / "e1b.fmu"
                with zipfile.ZipFile(inner) as zi, zipfile.ZipFile(fixed, "w") as zf:
                    for it in zi.infolist():
                        d = zi.read(it.filename)
                        if it.filename == "modelDescription.xml":
                            d = d.replace(b'unit="m"', b'unit="km"')
                            # km without a definition (the export's BaseUnit of m would define it wrongly)
                            d = re.sub(rb'<Unit name="m"\s*(/>|>.*?</Unit>)', b'<Unit name="km" />', d, flags=re.S)
                        if it.filename == "resources/meshflight.json":
                            continue      # make it a foreign FMU, imported as FmuBlock
                        zf.writestr(it, d)
                data = fixed.read_bytes()
            zo.writestr(item, data)
    # the SSD still declares e1's connectors in m: a connector in a unit that does not convert to its FMU
    # variable's (km is defined nowhere now) is refused; a compatible one is converted (test_fmi_audit_units.py)
    with pytest.raises(FMUError, match=r"SystemStructure.ssd line \d+: connector 'ahead' of component 'e1': unit "
                       r"'m', but the FMU variable is in 'km'"):
        load_ssp(str(dst))


def test_cli_command_functions(tmp_path, capsys):
    from meshflight.export_cmd import export_fmu_command, export_ssp_command
    f = tmp_path / "v1.fmu"
    ns = argparse.Namespace(topology=str(TOPO), block="v1", output=str(f), fmi_version=2, interface="cs",
                            set=["vehicle.tau=0.2"])
    assert export_fmu_command(ns) == 0 and validate_fmu(str(f)) == []
    md = fmpy.read_model_description(str(f))
    assert float(next(v for v in md.modelVariables if v.name == "tau").start) == 0.2   # the --set value
    with pytest.raises(FMUError, match="no block 'car9'"):
        export_fmu_command(argparse.Namespace(topology=str(TOPO), block="car9", output=str(f), fmi_version=3,
                                              interface="me", set=[]))
    s = tmp_path / "p.ssp"
    assert export_ssp_command(argparse.Namespace(topology=str(TOPO), output=str(s), set=[])) == 0
    assert zipfile.is_zipfile(s)
    assert str(s) in capsys.readouterr().out


@pytest.mark.parametrize("directional,tol", [(True, 1e-9), (False, 1e-6)])
def test_platoon_with_fmu_vehicles_gives_the_same_linearization(platoon, work, directional, tol):
    # issue 7: the MJLS of the FMU platoon equals the native one — 1e-9 with FMI directional derivatives,
    # 1e-6 with central differences; the result says which method it used
    import meshflight as mf
    n = _swapped(platoon, work, 3, "me")
    if not directional:
        for b in n.blocks.values():
            if isinstance(b, FmuBlock):
                b.jacobian_method = "central"
    native = mf.linearize(platoon, reduce=False, prune=False)
    fmu = mf.linearize(n, reduce=False, prune=False)
    assert fmu.jacobian_method == ("directional+exact" if directional else "central+exact")
    for name in "ABCD":
        a, b = getattr(native, name)[0], getattr(fmu, name)[0]
        assert np.max(np.abs(a - b)) <= tol * max(1.0, np.max(np.abs(a))), name
