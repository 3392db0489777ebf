"""Issue 13 audit: a model-exchange-only meshflight FMU in a diagram is exported as co-simulation in an SSP.

SSP masters step co-simulation FMUs only.  An ``FmuBlock`` whose model-exchange FMU is a meshflight export
(it carries ``resources/meshflight.json``) is exported again, as an FMI 2 co-simulation FMU, from the
block it came from, with the FmuBlock's start values as that block's parameters (``x.position`` → ``x0``);
any other model-exchange-only FMU is still refused (tests/test_fmi_ssp_import.py).  References: the
diagram run with the model-exchange FmuBlock (integrated by meshflight, rtol 1e-10), and libcosim running
the archive; the LagVehicle's closed form from x0 with a constant command.
"""
from __future__ import annotations

import zipfile

import numpy as np
import pytest

pytest.importorskip("fmpy")

from meshflight.components import Constant, LagVehicle  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.export import export_fmu  # noqa: E402
from meshflight.fmus.ssp import export_ssp, load_ssp  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402

H, TAU, X0, STEPS = 0.01, 0.1, -10.0, 100


def _diagram(me_path):
    d = Diagram(sample_time=H, t_final=STEPS * H, name="me_in_ssp")
    d.add(Constant("u", value=1.0, unit="m/s2"))
    d.add(FmuBlock("v", path=me_path, x0=X0))
    d.connect("u.y", "v.accel")
    return d.build()


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    work = tmp_path_factory.mktemp("audit_ssp")
    mp.setenv("MESHFLIGHT_CACHE", str(work / "cache"))
    me = export_fmu(LagVehicle("v", tau=TAU), str(work / "v_me.fmu"), fmi_version=3, interface="me",
                    sample_time=H)
    d = _diagram(me)
    yield d, export_ssp(d, str(work / "me.ssp"))
    mp.undo()


def test_model_exchange_meshflight_fmu_is_packed_as_co_simulation(archive):
    import fmpy
    d, ssp = archive
    with zipfile.ZipFile(ssp) as zf:
        zf.extract("resources/v.fmu", str(ssp) + ".d")
    md = fmpy.read_model_description(str(ssp) + ".d/resources/v.fmu")
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    back = load_ssp(ssp)                                      # rebuilt natively: the start value is its x0
    assert type(back.blocks["v"]).__name__ == "LagVehicle" and back.blocks["v"].params["x0"] == X0
    ref = simulate(d)                                         # the diagram with the model-exchange FmuBlock
    np.testing.assert_allclose(simulate(load_ssp(ssp, native=False))["v.position"], ref["v.position"], atol=1e-9)


def test_libcosim_runs_the_archive_with_the_me_block_as_co_simulation(archive):
    cosim = pytest.importorskip("libcosimpy.CosimExecution", reason="libcosimpy is not installed")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    d, ssp = archive
    ex = cosim.CosimExecution.from_ssp_file(ssp, step_size=10_000_000)        # 0.01 s in nanoseconds
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    i = ex.slave_index_from_instance_name("v")
    vr = {v.name.decode(): v.reference for v in ex.slave_variables(i)}["position"]
    rows = []
    for _ in range(STEPS):
        ex.step(1)
        rows.append(obs.last_real_values(i, [vr])[0])
    ref = simulate(d)["v.position"]
    # libcosim's value after step k is meshflight's at t_{k+1} (docs/fmi.md); the position feeds nothing through
    np.testing.assert_allclose(rows, ref[1:], atol=1e-9)
    t = (np.arange(STEPS) + 1) * H            # from rest at x0, command 1: x0 + t²/2 − τt + τ²(1 − e^(−t/τ))
    np.testing.assert_allclose(rows, X0 + t * t / 2 - TAU * t + TAU ** 2 * (1 - np.exp(-t / TAU)), atol=1e-9)


@pytest.mark.slow     # ~50 s: compiles the lossy platoon's 36 FMUs
def test_lossy_platoon_archive_runs_in_fmpy_ssp_with_the_same_losses(tmp_path, monkeypatch):
    # issue 13 item 8: the exported lossy platoon runs in fmpy.ssp too (libcosim: tests/test_fmi_channels.py).
    # fmpy.ssp is a Jacobi master that starts every connector at 0 and labels row k with the step's start time,
    # so its row k is meshflight's after_step value at t_{k+1}; the leader and the channel's output (its input
    # is the leader's position, its losses drawn by the same channel FMU with the same seed) agree to rounding,
    # held where a packet was lost.  The followers start from different connector values and differ
    # (docs/fmi.md, "Not predicted: losses under a Jacobi master").
    import os
    from fmpy.ssp.simulation import simulate_ssp
    import meshflight as mf
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    topo = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "topologies", "examples",
                        "platoon_leader_lossy.toml")
    ssp = export_ssp(mf.load(topo), str(tmp_path / "lossy.ssp"))
    res = simulate_ssp(ssp, stop_time=20.0, step_size=0.1)
    d = load_ssp(ssp, native=False, coupling="after_step")
    src = "{}.{}".format(*d.connections[("ch", "u")])          # what the channel transmits (the leader's position)
    ours = simulate(d, 20.0, record=sorted({"v0.position", src, "ch.y"}))
    n = len(res)
    for name in ("v0.position", "ch.y"):
        np.testing.assert_allclose(np.asarray(res[name]), np.ravel(ours[name])[1:n + 1], atol=1e-9, err_msg=name)
    u, y = np.ravel(ours[src]), np.ravel(ours["ch.y"])
    lost = (np.diff(y) == 0) & (np.diff(u) != 0)          # the input moved but the output held: a lost packet
    assert 0 < lost.sum() < len(lost)
    assert all(np.isfinite(np.asarray(res[f"v{i}.position"])).all() for i in range(6))
