"""FMU export (FMI 3 ME, FMI 2 CS) and FmuBlock: validation, fmpy cross-checks, Jacobians, errors.

Every FMU here is built during the session from our own blocks, into tmp dirs.
"""
from __future__ import annotations

import os
import shutil
import zipfile

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy.validation import validate_fmu  # noqa: E402

from meshflight.components import Constant, DelayChannel, LagVehicle  # noqa: E402
from meshflight.errors import FMUError, MeshflightError  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.export import export_fmu  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402

H = 0.01      # communication step of topologies/thesis/ch2_predecessor.toml
TAU = 0.1     # actuator lag τ of the same file ([vehicle] tau)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmus")
    os.environ["MESHFLIGHT_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    return d


@pytest.fixture(scope="session")
def vehicle():
    # car 1 of the platoon: x_1(0) = -δ = -5 m (pattern "predecessor", spacing 5)
    return LagVehicle("v1", tau=TAU, x0=-5.0)


@pytest.fixture(scope="session")
def fmus(fmu_dir, vehicle):
    out = {}
    for ver, iface in ((3, "me"), (2, "cs"), (3, "cs"), (2, "me")):
        out[(ver, iface)] = export_fmu(vehicle, str(fmu_dir / f"v1_{ver}{iface}.fmu"), fmi_version=ver,
                                       interface=iface, sample_time=H)
    return out


def _native_response(tau=TAU, accel=1.0, t_final=2.0, x0=-5.0):
    """The native LagVehicle under a constant commanded acceleration (exact co-simulation)."""
    d = Diagram(sample_time=H, name="step")
    d.add(Constant("u", value=accel, unit="m/s2"))
    d.add(LagVehicle("car", tau=tau, x0=x0))
    d.connect("u.y", "car.accel")
    return simulate(d.build(), t_final)


def _input(accel=1.0, t_final=2.0):
    return np.array([(0.0, accel), (t_final, accel)], dtype=[("time", float), ("accel", float)])


@pytest.mark.parametrize("key", [(3, "me"), (2, "cs"), (3, "cs"), (2, "me")])
def test_exported_fmus_validate_cleanly(fmus, key):
    assert validate_fmu(fmus[key]) == []


def test_model_description_carries_parameters_units_and_derivatives(fmus):
    md = fmpy.read_model_description(fmus[(3, "me")])
    by = {v.name: v for v in md.modelVariables}
    assert by["tau"].causality == "parameter" and float(by["tau"].start) == TAU and by["tau"].unit == "s"
    assert by["accel"].unit == "m/s2" and by["position"].unit == "m"
    assert float(by["x.position"].start) == -5.0          # x0 of the fixture
    with zipfile.ZipFile(fmus[(3, "me")]) as zf:
        assert b'providesDirectionalDerivatives="true"' in zf.read("modelDescription.xml")
    # position, velocity, acceleration are states: no output depends on an input (feedthrough=() in vehicles.py)
    assert all(not [d for d in o.dependencies if d.causality == "input"] for o in md.outputs)


def test_fmi3_me_matches_native_with_cvode_and_runs_with_euler(fmus):
    native = _native_response()
    r = fmpy.simulate_fmu(fmus[(3, "me")], stop_time=2.0, solver="CVode", relative_tolerance=1e-10,
                          output_interval=H, input=_input(), output=["position", "velocity"])
    # 1e-6: the cross-tool tolerance
    np.testing.assert_allclose(r["position"], native["car.position"][:len(r)], atol=1e-6)
    e = fmpy.simulate_fmu(fmus[(3, "me")], stop_time=2.0, solver="Euler", step_size=1e-4, output_interval=1e-4,
                          input=_input(), output=["position"])
    # fmpy's Euler steps at the output interval; explicit Euler is first order: measured error 1.0e-3 at
    # h = 1e-3 s and 3.2e-3 at fmpy's default 4 ms, so ≈ 1e-4 at h = 1e-4 s; bound 5e-4
    assert abs(e["position"][-1] - native["car.position"][-1]) < 5e-4


def test_fmi2_cs_matches_native_in_fmpy(fmus):
    native = _native_response()
    r = fmpy.simulate_fmu(fmus[(2, "cs")], stop_time=2.0, fmi_type="CoSimulation", output_interval=H,
                          input=_input(), output=["position", "velocity", "acceleration"])
    for k in ("position", "velocity", "acceleration"):
        # exact ZOH step on both sides, constant input: agreement to rounding; 1e-6 is the bound
        np.testing.assert_allclose(r[k], native[f"car.{k}"][:len(r)], atol=1e-6)


def test_changed_parameter_reaches_the_dynamics(fmus, fmu_dir):
    # tau = 0.2 differs from the export value: the CS FMU falls back to RK4 sub-steps (export.py)
    native = _native_response(tau=0.2)
    r = fmpy.simulate_fmu(fmus[(2, "cs")], stop_time=2.0, fmi_type="CoSimulation", output_interval=H,
                          input=_input(), start_values={"tau": 0.2}, output=["position"])
    np.testing.assert_allclose(r["position"], native["car.position"][:len(r)], atol=1e-6)


def test_fmublock_ports_and_feedthrough(fmus):
    b = FmuBlock("car", path=fmus[(2, "cs")])
    assert list(b.inputs) == ["accel", "disturbance"] and list(b.outputs) == ["position", "velocity", "acceleration"]
    assert b.inputs["accel"].unit == "m/s2" and not b.inputs["accel"].optional and b.inputs["disturbance"].optional
    assert b.compiled().feedthrough == {"position": (), "velocity": (), "acceleration": ()}
    assert b.n_cont == 3 and b.jacobian_method == "directional"


@pytest.mark.parametrize("key", [(2, "cs"), (3, "me")])
def test_fmublock_linearization_equals_native_jacobian(fmus, vehicle, key):
    b = FmuBlock("car", path=fmus[key])
    x, u = np.array([1.0, 2.0, 0.5]), np.array([0.3, 0.0])
    lin = b.linearize_block(x, np.zeros(0), u, 0)
    ref = vehicle.compiled().affine(0)
    assert lin["method"] == "directional"
    for k in ("Acc", "Bc", "Cc", "D"):
        np.testing.assert_allclose(lin[k], ref[k], atol=1e-12)   # both are casadi's exact Jacobian


def test_fmublock_central_differences_without_directional_derivatives(fmus, vehicle, tmp_path):
    # the same FMU with providesDirectionalDerivative switched off
    src, dst = fmus[(2, "me")], tmp_path / "nodd.fmu"
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'providesDirectionalDerivative="true"', b'providesDirectionalDerivative="false"')
            zo.writestr(item, data)
    b = FmuBlock("car", path=str(dst))
    lin = b.linearize_block(np.array([1.0, 2.0, 0.5]), np.zeros(0), np.array([0.3, 0.0]), 0)
    assert b.jacobian_method == "central" and lin["method"] == "central"
    # central differences of an affine map: exact up to rounding / step 1e-6 → 1e-8
    np.testing.assert_allclose(lin["Acc"], vehicle.compiled().affine(0)["Acc"], atol=1e-8)


def test_initial_parameter_alias_sets_the_state_start(fmus):
    b = FmuBlock("car", path=fmus[(2, "cs")], x0=-10.0)
    assert b.initial_continuous[0] == -10.0
    assert b.evaluate(u={"accel": 0.0})["y"]["position"][0] == -10.0


# -- errors -------------------------------------------------------------------------------
def test_missing_and_corrupt_fmu(tmp_path):
    with pytest.raises(FMUError, match="not found"):
        FmuBlock("x", path=str(tmp_path / "nope.fmu"))
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"not a zip")
    with pytest.raises(FMUError, match="not a zip"):
        FmuBlock("x", path=str(bad))
    empty = tmp_path / "empty.fmu"
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("readme.txt", "no model description")
    with pytest.raises(FMUError, match="modelDescription"):
        FmuBlock("x", path=str(empty))


def _patched(src, dst, old: bytes, new: bytes):
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(old, new)
            zo.writestr(item, data)
    return str(dst)


def test_wrong_version_interface_and_variable(fmus, tmp_path):
    v1 = _patched(fmus[(2, "cs")], tmp_path / "v1.fmu", b'fmiVersion="2.0"', b'fmiVersion="1.0"')
    with pytest.raises(FMUError, match="FMI version 1.0"):
        FmuBlock("x", path=v1)
    with pytest.raises(FMUError, match="does not provide co-simulation"):
        FmuBlock("x", path=fmus[(3, "me")], interface="cs")
    with pytest.raises(FMUError, match="no variable 'mass'"):
        FmuBlock("x", path=fmus[(2, "cs")], mass=3.0)
    assert issubclass(FMUError, MeshflightError)


def test_instantiate_failure_names_fmu_call_and_time(fmus, tmp_path):
    bad = _patched(fmus[(2, "cs")], tmp_path / "guid.fmu", b'guid="{', b'guid="{0')
    d = Diagram(sample_time=H)
    d.add(Constant("u", value=1.0, unit="m/s2"))
    d.add(FmuBlock("car", path=bad))
    d.connect("u.y", "car.accel")
    with pytest.raises(FMUError, match=r"guid\.fmu.*'car'.*Instantiate.*t = 0 s"):
        simulate(d.build(), 0.1)


def test_dostep_failure_names_fmu_call_status_and_time(fmu_dir):
    # a delay block exported for h = 0.01 s, stepped at 0.015 s: its discrete state cannot sub-step
    path = export_fmu(DelayChannel("z", steps=1, unit="m"), str(fmu_dir / "z.fmu"), fmi_version=2,
                      interface="cs", sample_time=H)
    d = Diagram(sample_time=0.015)
    d.add(Constant("u", value=1.0, unit="m"))
    d.add(FmuBlock("z", path=path))
    d.connect("u.y", "z.u")
    with pytest.raises(FMUError, match=r"z\.fmu.*fmi2DoStep returned Error at t = 0 s"):
        simulate(d.build(), 0.1)


def test_unsupported_exports(vehicle, tmp_path):
    from meshflight.components import BernoulliChannel
    with pytest.raises(FMUError, match="FMI version must be 2 or 3"):
        export_fmu(vehicle, str(tmp_path / "a.fmu"), fmi_version=1)
    with pytest.raises(FMUError, match="interface must be"):
        export_fmu(vehicle, str(tmp_path / "a.fmu"), interface="se")
    # model exchange keeps the sampling with time events, FMI 3 and FMI 2 (tests/test_fmi_me_sampled.py,
    # tests/test_fmi_audit_me.py): a DelayChannel exports as ME
    # a channel exports as co-simulation only (its mode process steps per communication step;
    # tests/test_fmi_channels.py tests the CS export)
    with pytest.raises(FMUError, match="is a channel: .* co-simulation only"):
        export_fmu(BernoulliChannel("c", p=0.5), str(tmp_path / "c.fmu"))
