"""The sample time and transfer-function coefficients as data (issue 12 item 2): no block built, nothing compiled.

The reference of every number is the rebuild path, which sets up every
block anew: for T, ``with_sample_time(d, T, rebuild=True)`` (the loader's
explicit document built again with another ``sample_time``); for a
coefficient, the topology loaded again with the block's coefficient as a
``--set`` override.  The data paths must give the same matrices to 1e-12
(measured: the same bits).
"""
from __future__ import annotations

import numpy as np
import pytest

import meshflight as mf
from meshflight.components import base
from meshflight.components.context import ParameterContext
from meshflight.components.errors import ParameterError, TopologyError
from meshflight.solvers.sweep import parameter_sweep
from meshflight.topologies import path
from meshflight.topologies.rebuild import with_sample_time

LOSSY = path("examples/platoon_leader_lossy.toml")
UAV = path("thesis/ch6_uav_mesh_leader.toml")
PLATOON = path("thesis/ch2_predecessor.toml")


def _matrices(m) -> list[np.ndarray]:
    return [np.asarray(x) for k in "ABCD" for x in getattr(m, k)] + [np.asarray(m.P)]


def _assert_same_model(a, b) -> None:
    assert type(a) is type(b) and a.dt == b.dt and a.state_names == b.state_names
    ma, mb = _matrices(a), _matrices(b)
    assert len(ma) == len(mb)
    for x, y in zip(ma, mb):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)


@pytest.fixture
def setups(monkeypatch):
    """Names of the blocks whose ``setup`` ran (a block is set up in its constructor, so: blocks built)."""
    ran: list[str] = []
    for cls in set(base.REGISTRY.values()):
        monkeypatch.setattr(cls, "setup", lambda self, _s=cls.setup: ran.append(self.name) or _s(self))
    return ran


@pytest.mark.parametrize("topology,times", [
    pytest.param(LOSSY, (0.05, 0.2), id="platoon"),
    pytest.param(UAV, (0.05,), id="uav_mesh", marks=pytest.mark.slow),     # 9 UAVs, 139 states: ~2-3 s loaded
])
def test_a_sample_time_sweep_shares_the_blocks_and_equals_the_rebuilt_diagrams(topology, times, setups):
    d = mf.load(topology)
    m0 = mf.linearize(d)                                  # warm: every structure compiled
    rebuilt = [mf.linearize(with_sample_time(d, T, rebuild=True)) for T in times]
    assert set(setups) == set(d.blocks)                   # the probe sees the rebuilds
    setups.clear()
    misses = base.COMPILE_CACHE.misses
    shared = []
    for T in times:
        dT = with_sample_time(d, T)
        assert dT.sample_time == T and d.sample_time == 0.1 and dT.origin.explicit()["sample_time"] == T
        assert all(dT.blocks[n] is b for n, b in d.blocks.items())
        shared.append(mf.linearize(dT))
    assert setups == [] and base.COMPILE_CACHE.misses == misses      # no block built, nothing compiled
    for T, a, b in zip(times, shared, rebuilt):
        assert a.dt == T
        _assert_same_model(a, b)
    assert not np.allclose(shared[0].A[0], m0.A[0])       # T did reach the discretization


def test_the_requirements_frontier_resamples_without_building_a_block(monkeypatch, setups):
    import meshflight.solvers.requirements as req
    d = mf.load(LOSSY)
    mf.linearize(d)
    seen = []
    monkeypatch.setattr(req, "frontier", lambda models, budget, **kw: seen.extend(models) or [])
    setups.clear()
    misses = base.COMPILE_CACHE.misses
    req.requirements(d, 2.0, [0.05, 0.2])
    assert setups == [] and base.COMPILE_CACHE.misses == misses
    assert [(T, m.dt) for T, m in seen] == [(0.05, 0.05), (0.2, 0.2)]


def test_a_resampled_run_equals_the_rebuilt_one_and_keeps_the_refusals():
    d = mf.load(LOSSY, overrides={"channel.p": 0.4})
    a = mf.simulate(with_sample_time(d, 0.05), 2.0, seed=3, progress=False)
    b = mf.simulate(with_sample_time(d, 0.05, rebuild=True), 2.0, seed=3, progress=False)
    assert a.names == b.names and len(a.time) == len(b.time) == 41        # 2 s at 0.05 s: 40 steps
    for n in b.names:
        np.testing.assert_allclose(a[n], b[n], rtol=0, atol=1e-12)
    # a diagram built in code (no loaded document) re-samples too; only the rebuild path needs the document
    code = mf.Diagram(sample_time=0.1)
    for blk in d.blocks.values():
        code.add(blk)
    for (db, dp), (sb, sp) in d.connections.items():
        code.connect(f"{sb}.{sp}", f"{db}.{dp}")
    code.analysis = d.analysis
    _assert_same_model(mf.linearize(with_sample_time(code, 0.05)), mf.linearize(with_sample_time(d, 0.05)))
    with pytest.raises(TopologyError, match="keeps no loaded document"):
        with_sample_time(code, 0.05, rebuild=True)
    with pytest.raises(TopologyError, match="min_sample_time"):
        with_sample_time(d, 1e-12)


def _numerator_points(c_values):
    return [{"k1.num": [c, 1.0]} for c in c_values]


def _model(d, ctx):
    return mf.linearize(d, params=ctx)


def test_a_controller_coefficient_sweep_compiles_nothing_and_equals_the_rebuilt_block(setups):
    d = mf.load(PLATOON)
    cs = [1.5, 2.5, 3.25]
    parameter_sweep(d, _numerator_points(cs[:1]), _model)           # warm: the first point
    rebuilt = [mf.linearize(mf.load(PLATOON, overrides={"k1.num": [c, 1.0]})) for c in cs]
    assert set(setups) == set(d.blocks)                   # the probe sees the rebuilds
    setups.clear()
    misses = base.COMPILE_CACHE.misses
    rows = parameter_sweep(d, _numerator_points(cs), _model)
    assert setups == [] and base.COMPILE_CACHE.misses == misses     # no block built, nothing compiled
    for a, b in zip(rows, rebuilt):
        _assert_same_model(a, b)
    assert not np.allclose(rows[0].A[0], rows[1].A[0])              # the coefficient did reach the model
    # a pole of the controller (a den coefficient) likewise
    ctx = ParameterContext.of(d).with_changes({"k2.den": [0.08, 1.0]})
    _assert_same_model(mf.linearize(d, params=ctx), mf.linearize(mf.load(PLATOON, overrides={"k2.den": [0.08, 1.0]})))
    assert base.COMPILE_CACHE.misses == misses


def test_a_coefficient_run_equals_the_rebuilt_one():
    d = mf.load(PLATOON)
    ctx = ParameterContext.of(d).with_changes({"k3.num": [2.75, 1.5], "k3.gain": 0.5})
    a = mf.simulate(d, 1.0, params=ctx, progress=False)
    b = mf.simulate(mf.load(PLATOON, overrides={"k3.num": [2.75, 1.5], "k3.gain": 0.5}), 1.0, progress=False)
    for n in b.names:
        np.testing.assert_allclose(a[n], b[n], rtol=0, atol=1e-12)


@pytest.mark.parametrize("change,why", [
    ({"k1.den": [0.05, 1.0, 1.0]}, "structural"),     # another order
    ({"k1.num": [0.0, 1.0]}, "structural"),           # a coefficient to 0: another feedthrough
    ({"k1.num": [2.0, 1.0, 1.0]}, "structural"),      # another length
    ({"k1.den": [1e-300, 1e300]}, "too small"),       # what setup refuses, refused in the context too
])
def test_changes_a_context_cannot_take_are_refused_before_any_point(change, why):
    d = mf.load(PLATOON)
    ran = []
    with pytest.raises(ParameterError, match=why) as info:
        parameter_sweep(d, [{"v1.tau": 0.2}, change], lambda d, c: ran.append(1))
    assert ran == [] and info.value.block == "k1"


def test_diagonal_transfer_function_coefficients_are_data_with_the_numbers_of_a_rebuilt_block():
    from meshflight.components import DiagonalTransferFunction
    k = DiagonalTransferFunction("k", num=[2.0, 1.0], den=[0.05, 1.0], size=2, gain=1.5)
    other = DiagonalTransferFunction("k", num=[3.0, 1.0], den=[0.07, 1.0], size=2, gain=1.5)
    assert other.compiled().structure is k.compiled().structure        # one compiled set for both
    args = dict(u={"u": [1.0, 2.0]}, xc=[0.3, -0.1])
    via = k.evaluate(**args, params={"num": [3.0, 1.0], "den": [0.07, 1.0]})
    own = other.evaluate(**args)
    assert np.array_equal(via["y"]["y"], own["y"]["y"]) and np.array_equal(via["dxc"], own["dxc"])
    # closed form, channel 2 of 1.5 (3s + 1)/(0.07s + 1): d = 4.5/0.07, a = 1/0.07, c = 1.5/0.07 − d a
    d, a = 4.5 / 0.07, 1.0 / 0.07
    assert own["y"]["y"][1] == pytest.approx(d * 2.0 + (1.5 / 0.07 - d * a) * -0.1, rel=1e-12)
    assert own["dxc"][1] == pytest.approx(-a * -0.1 + 2.0, rel=1e-12)
