"""The compiled stepping loop for FMI 2 co-simulation groups (fmus/fastgroup.py, fmus/c/mf_master.c).

Reference: the Python loop it replaces (MESHFLIGHT_FMU_LOOP=python) — the same FMI calls in the same
order, so the trajectories must be identical, bit for bit, under both couplings.
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fmpy")

from meshflight.components import Constant, LagVehicle, block_type  # noqa: E402
from meshflight.fmus import fastgroup  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.export import export_fmu  # noqa: E402
from meshflight.fmus.stepping import FmuGroup  # noqa: E402
from meshflight.solvers.cosim import simulate  # noqa: E402
from meshflight.topologies.diagram import Diagram  # noqa: E402

H = 0.01


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("loop")
    car = export_fmu(LagVehicle("v", tau=0.2), str(d / "car.fmu"), fmi_version=2, interface="cs", sample_time=H)
    ctrl = export_fmu(block_type("TransferFunction")("k", num=[2.0, 1.0], den=[0.1, 1.0]), str(d / "k.fmu"),
                      fmi_version=2, interface="cs", sample_time=H)
    return car, ctrl


@pytest.mark.parametrize("coupling", ["direct", "after_step"])
def test_compiled_loop_equals_the_python_loop(fmus, coupling, monkeypatch):
    car, ctrl = fmus
    d = Diagram(sample_time=H, name="loop")
    d.add(Constant("u", value=1.0, unit="m/s2"))
    d.add(FmuBlock("lead", path=car, coupling=coupling))
    d.connect("u.y", "lead.accel")
    # a controller FMU (feedthrough) drives a car FMU from the leader's speed
    d.add(FmuBlock("k", path=ctrl, coupling=coupling))
    d.add(FmuBlock("car", path=car, x0=-5.0, coupling=coupling))
    d.connect("lead.velocity", "k.u")
    d.connect("k.y", "car.accel")
    built = d.build()
    fast = simulate(built, 2.0, method="blockwise")
    monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", "python")
    slow = simulate(built, 2.0, method="blockwise")
    for name in fast.names:
        np.testing.assert_array_equal(fast[name], slow[name], err_msg=name)
    assert np.ptp(fast["car.position"]) > 0.1                       # something moved


def test_loop_is_used_only_for_fmi2_cs_groups_with_real_signals(fmus, tmp_path):
    car, _ = fmus
    blocks = [FmuBlock(f"c{i}", path=car) for i in range(3)]
    g = FmuGroup(blocks, H, np.zeros((3, 1), int), np.arange(6).reshape(3, 2))
    try:
        assert g.loop is not None and g.loop.n == 3
    finally:
        g.close()
    me = export_fmu(LagVehicle("v"), str(tmp_path / "me.fmu"), fmi_version=3, interface="me", sample_time=H)
    g = FmuGroup([FmuBlock("m", path=me)], H, np.zeros((1, 1), int), np.arange(2).reshape(1, 2))
    try:
        assert g.loop is None and not fastgroup.eligible(g.instances)
    finally:
        g.close()


def test_fmi2_cs_fmus_of_different_files_share_one_group(tmp_path, monkeypatch):
    # two vehicles exported with different τ (two files) at the same feedthrough level batch into one
    # FmuGroup, stepped by one compiled call; the result equals the Python loop's bit for bit
    from meshflight.solvers._cosim_engine import _Engine
    monkeypatch.setenv("MESHFLIGHT_CACHE", str(tmp_path / "cache"))
    paths = [export_fmu(LagVehicle("v", tau=tau), str(tmp_path / f"v{k}.fmu"), fmi_version=2, interface="cs",
                        sample_time=H) for k, tau in enumerate((0.1, 0.4))]
    d = Diagram(sample_time=H, name="two")
    d.add(Constant("u", value=1.0, unit="m/s2"))
    for k, p in enumerate(paths):
        d.add(FmuBlock(f"v{k}", path=p, x0=-5.0 * k))
        d.connect("u.y", f"v{k}.accel")
    built = d.build()
    groups = [g for g in _Engine(built, record=[], method="blockwise").groups if g.stepper is not None]
    assert len(groups) == 1 and groups[0].names == ["v0", "v1"] and groups[0].stepper.loop is not None
    for g in groups:
        g.stepper.close()
    fast = simulate(built, 1.0, method="blockwise")
    monkeypatch.setenv("MESHFLIGHT_FMU_LOOP", "python")
    slow = simulate(built, 1.0, method="blockwise")
    np.testing.assert_array_equal(fast["v1.position"], slow["v1.position"])
    assert fast["v0.velocity"][-1] != fast["v1.velocity"][-1]        # the two τ act: not one FMU twice
