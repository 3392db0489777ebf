"""A sweep over block parameters through a ParameterContext (issue 12 item 2): no block rebuilt, nothing compiled.

The reference of every number is the rebuild path: the same topology loaded
again with the value as a ``--set`` override (``load(..., overrides=...)``),
which builds and sets up every block anew.  The context path must give the
same matrices and the same run bit for bit.
"""
from __future__ import annotations

import pickle

import numpy as np
import pytest

import meshflight as mf
from meshflight.components import base
from meshflight.components.context import ParameterContext
from meshflight.components.errors import ParameterError
from meshflight.solvers.sweep import parameter_points, parameter_sweep
from meshflight.topologies import path

PLATOON = path("thesis/ch2_predecessor.toml")
LOSSY = path("examples/platoon_leader_lossy.toml")


def _linearized_and_run(d, ctx):
    return mf.linearize(d, params=ctx), mf.simulate(d, 1.0, params=ctx, progress=False)


def _same_model(a, b) -> bool:
    return all(len(getattr(a, k)) == len(getattr(b, k)) and
               all(np.array_equal(x, y) for x, y in zip(getattr(a, k), getattr(b, k))) for k in "ABCD") \
        and np.array_equal(a.P, b.P) and a.state_names == b.state_names


def _same_run(a, b) -> bool:
    return a.names == b.names and np.array_equal(a.time, b.time) and \
        all(np.array_equal(a[n], b[n]) for n in b.names)


@pytest.fixture(scope="module")
def platoon():
    return mf.load(PLATOON)


def _vehicle_taus(d) -> list[str]:
    return [f"{n}.tau" for n, b in d.blocks.items() if type(b).__name__ == "LagVehicle"]


def test_a_tau_sweep_through_a_context_equals_the_rebuilt_diagrams_bit_for_bit(platoon, monkeypatch):
    taus = [0.1, 0.25, 0.4]
    keys = _vehicle_taus(platoon)
    assert len(keys) == 6
    parameter_sweep(platoon, parameter_points(keys, taus[:1]), _linearized_and_run)   # warm: compiles the run
    setups = []
    for cls in {type(b) for b in platoon.blocks.values()}:
        monkeypatch.setattr(cls, "setup", lambda self, _s=cls.setup: setups.append(self.name) or _s(self))
    mf.load(PLATOON)
    assert len(setups) == len(platoon.blocks)           # the probe sees a rebuild
    setups.clear()
    misses = base.COMPILE_CACHE.misses
    rows = parameter_sweep(platoon, parameter_points(keys, taus), _linearized_and_run)
    assert base.COMPILE_CACHE.misses == misses          # nothing compiled for the new values
    assert setups == []                                 # no block built (a block's setup runs in its constructor)
    monkeypatch.undo()
    for tau, (m, r) in zip(taus, rows):
        d = mf.load(PLATOON, overrides={"vehicle.tau": tau})
        assert _same_model(m, mf.linearize(d)), tau
        assert _same_run(r, mf.simulate(d, 1.0, progress=False)), tau
    assert not _same_run(rows[0][1], rows[1][1])        # the values did reach the evaluation


def test_the_swept_diagram_and_its_blocks_are_left_as_they_were(platoon):
    blocks = dict(platoon.blocks)
    before = {n: dict(b.params) for n, b in blocks.items()}
    ctx = ParameterContext.of(platoon).with_changes({"v1.tau": 0.3})
    view = platoon.in_context(ctx)
    assert view.blocks["v1"].params["tau"] == 0.3 and view.blocks["v1"] is not blocks["v1"]
    assert view.blocks["v2"] is blocks["v2"]            # an unchanged block is itself
    assert view.blocks["v1"].compiled().structure is blocks["v1"].compiled().structure
    assert platoon.blocks == blocks and {n: dict(b.params) for n, b in blocks.items()} == before


def test_a_channel_loss_probability_through_a_context_equals_the_rebuilt_diagram():
    d = mf.load(LOSSY)
    ctx = ParameterContext.of(d).with_changes({"ch.p": 0.05})
    d2 = mf.load(LOSSY, overrides={"channel.p": 0.05})
    assert _same_model(mf.linearize(d, params=ctx), mf.linearize(d2))
    assert _same_run(mf.simulate(d, 1.0, params=ctx, progress=False, seed=3),
                     mf.simulate(d2, 1.0, progress=False, seed=3))


def test_structural_and_unknown_changes_are_refused_before_any_point_runs(platoon):
    ran = []
    with pytest.raises(ParameterError, match="structural"):
        parameter_sweep(platoon, [{"v1.tau": 0.2}, {"k1.den": [1.0, 1.0, 1.0]}], lambda d, c: ran.append(1))
    with pytest.raises(ParameterError, match="no block"):
        parameter_sweep(platoon, [{"nobody.tau": 0.2}], lambda d, c: ran.append(1))
    with pytest.raises(ParameterError, match="block.parameter"):
        parameter_sweep(platoon, [{"tau": 0.2}], lambda d, c: ran.append(1))
    with pytest.raises(ParameterError, match="must be"):
        parameter_sweep(platoon, [{"v1.tau": "fast"}], lambda d, c: ran.append(1))
    assert ran == []


def test_a_context_and_its_diagram_pickle_together_for_an_executor(platoon):
    ctx = ParameterContext.of(platoon).with_changes({"v3.tau": 0.3})
    d, c = pickle.loads(pickle.dumps((platoon, ctx)))
    assert c["v3"]["tau"] == 0.3
    assert _same_model(mf.linearize(d, params=c), mf.linearize(platoon, params=ctx))


def test_a_context_of_another_structure_is_refused(platoon):
    other = mf.load(PLATOON, overrides={"controller.num": [3.0]})
    ctx = ParameterContext.of(other).with_changes({"v1.tau": 0.2})     # k1 of other: a numerator of another degree
    with pytest.raises(ParameterError, match="another structure"):
        platoon.in_context(ctx)


def test_a_controller_gain_sweep_compiles_nothing_and_equals_the_rebuilt_diagrams(platoon):
    keys = [f"{n}.gain" for n, b in platoon.blocks.items() if type(b).__name__ == "TransferFunction"]
    assert len(keys) == 5
    gains = [0.5, 1.5]

    def model(d, ctx):
        return mf.linearize(d, params=ctx)
    parameter_sweep(platoon, parameter_points(keys, gains[:1]), model)
    misses = base.COMPILE_CACHE.misses
    rows = parameter_sweep(platoon, parameter_points(keys, gains), model)
    assert base.COMPILE_CACHE.misses == misses
    for g, m in zip(gains, rows):
        assert _same_model(m, mf.linearize(mf.load(PLATOON, overrides={"controller.gain": g}))), g


def test_shim_controller_gains_are_data_with_the_numbers_of_a_block_built_with_them():
    from meshflight.components.uav import ShimController
    a = ShimController("c", leader=True, lam=0.6)
    b = ShimController("c", leader=True, lam=0.6, K_x=-0.03, K_phi=-0.5)
    assert a.compiled().structure is b.compiled().structure
    rng = np.random.default_rng(5)
    u = {"error": rng.normal(size=4), "error_rate": rng.normal(size=4), "attitude": rng.normal(size=2),
         "leader_error": rng.normal(size=4), "leader_error_rate": rng.normal(size=4)}
    via = a.evaluate(u=u, params={"K_x": -0.03, "K_phi": -0.5})["y"]["delta"]
    assert np.array_equal(via, b.evaluate(u=u)["y"]["delta"])
    # Eq 6.3 by hand (numpy): −K_a [φ θ] + K_p ê + K_d ê̇ with ê = e + (1 − λ)(e_l − e)
    g = b.gains
    e = u["error"] + 0.4 * (u["leader_error"] - u["error"])
    de = u["error_rate"] + 0.4 * (u["leader_error_rate"] - u["error_rate"])
    np.testing.assert_allclose(via, -g["K_a"] @ u["attitude"] + g["K_p"] @ e + g["K_d"] @ de, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("gain", [0.688, 0.312, -1.5])
def test_a_diagonal_controller_gain_is_data_with_the_numbers_of_a_block_built_with_it(gain):
    from meshflight.components import DiagonalTransferFunction
    a = DiagonalTransferFunction("k", num=[2.0, 1.0], den=[0.05, 1.0], size=4)
    b = DiagonalTransferFunction("k", num=[2.0, 1.0], den=[0.05, 1.0], size=4, gain=gain)
    assert a.compiled().structure is b.compiled().structure
    rng = np.random.default_rng(7)
    x, u = rng.normal(size=4), {"u": rng.normal(size=4)}
    via = a.evaluate(xc=x, u=u, params={"gain": gain})
    own = b.evaluate(xc=x, u=u)
    assert np.array_equal(via["y"]["y"], own["y"]["y"]) and np.array_equal(via["dxc"], own["dxc"])
    # by hand, K = gain (2s + 1)/(0.05 s + 1) = gain (40 s + 20)/(s + 20) in controllable canonical form:
    # d = 40 gain, c = gain (20 − 40·20) = −780 gain, so y = c x + d u channel by channel
    np.testing.assert_allclose(own["y"]["y"], -780 * gain * x + 40 * gain * u["u"], rtol=1e-13)


def _state_matrices(d, ctx):
    return [a.copy() for a in mf.linearize(d, params=ctx).A]


def test_a_parameter_sweep_gives_the_same_rows_in_a_process_pool(platoon):
    pts = parameter_points(_vehicle_taus(platoon), [0.05, 0.2, 0.5])
    serial = parameter_sweep(platoon, pts, _state_matrices)
    pooled = parameter_sweep(platoon, pts, _state_matrices, executor=2)
    assert all(np.array_equal(x, y) for a, b in zip(serial, pooled) for x, y in zip(a, b))
