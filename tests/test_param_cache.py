"""Parameters as data (issue 12, items 2 and 8): compiled functions take the data parameters as an input,
the compile cache is keyed on structure, and nothing changes a block's parameters after construction."""
from __future__ import annotations

import ast
import pathlib

import numpy as np
import pytest
import scipy.linalg

import meshflight as mf
from meshflight.components import base
from meshflight.components.base import REGISTRY
from meshflight.components.compiled import CompiledBlock, element_of
from meshflight.components.context import BatchCompiled, ParameterContext
from meshflight.components.errors import ParameterError
from meshflight.components.sources import Constant
from meshflight.components.vehicles import LagVehicle
from meshflight.topologies import path
from meshflight.topologies.diagram import Diagram

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: values for the required parameters of the block types that have some
SAMPLES = {"TransferFunction": dict(num=[2.0, 1.0], den=[0.05, 1.0]), "Gain": dict(k=[[2.0, -1.0]]),
           "SpacingError": dict(spacing=[5.0]), "MeshSpacingError": dict(spacing=[[5.0, 0.0]]),
           "DiscreteStateSpace": dict(A=[[0.5, 0.1], [0.0, 0.9]], B=[[1.0], [0.5]], C=[[1.0, 2.0]])}


@pytest.fixture
def cache(monkeypatch):
    c = base.CompileCache(maxsize=64)
    monkeypatch.setattr(base, "COMPILE_CACHE", c)
    return c


def _lag_position(t, tau):
    """Position of 1/(s²(τs + 1)) under a unit step from rest (Eq 2.6, by partial fractions)."""
    return t ** 2 / 2 - tau * t + tau ** 2 * (1 - np.exp(-t / tau))


def test_a_platoon_tau_sweep_compiles_nothing_after_the_first_point(cache):
    peaks = []
    for k, tau in enumerate([0.1, 0.15, 0.2, 0.3]):
        d = mf.load(path("thesis/ch2_predecessor.toml"), overrides={"vehicle.tau": tau})
        r = mf.simulate(d, 2.0)
        mf.linearize(d)
        if k == 0:
            first = cache.misses
        peaks.append(float(np.max(np.abs(r["e1.e"]))))
    assert cache.misses == first and first > 0
    assert len(set(peaks)) == 4          # every τ ran with its own value


def test_two_vehicles_of_different_tau_share_one_set_and_match_the_closed_form(cache):
    d = Diagram(sample_time=0.01)
    d.add(Constant("u", value=1.0, unit="m/s2"))
    for name, tau in (("fast", 0.1), ("slow", 0.35)):
        d.add(LagVehicle(name, tau=tau))
        d.connect("u.y", f"{name}.accel")
    assert d.blocks["fast"].compiled().structure is d.blocks["slow"].compiled().structure
    r = mf.simulate(d, 3.0)
    for name, tau in (("fast", 0.1), ("slow", 0.35)):
        # the master's ZOH is exact for a constant input: the closed form to rounding
        np.testing.assert_allclose(r[f"{name}.position"], _lag_position(r.time, tau), rtol=0, atol=1e-11)


def _instances():
    for name, cls in sorted(REGISTRY.items()):
        try:
            yield name, cls("b", **SAMPLES.get(name, {}))
        except ParameterError:
            continue


@pytest.mark.parametrize("name,block", list(_instances()), ids=lambda x: x if isinstance(x, str) else "")
def test_shared_functions_equal_the_numeric_ones_bit_for_bit(name, block):
    # another value of every data parameter (×0.75 keeps probabilities, time constants and gains valid)
    data = block.compiled().data
    changed: dict = {}
    for entry in data:                  # a plain entry, or an element num[i] of a vector parameter
        name, i = element_of(entry)
        if i is None:
            changed[name] = 0.75 * block.params[name]
        else:
            changed.setdefault(name, np.array(block.params[name], float))[i] *= 0.75 ** (i + 1)
    other = type(block)("b", **{**{k: v for k, v in block.params.items() if v is not None}, **changed})
    cb = other.compiled()
    assert cb.structure is block.compiled().structure or other.structure() != block.structure()
    old = CompiledBlock(other, ())                    # every parameter a constant: the former compile
    rng = np.random.default_rng(7)
    for theta in range(other.n_modes):
        args = (0.37, rng.normal(size=cb.n_cont), rng.normal(size=cb.n_disc), rng.normal(size=cb.n_u), theta)
        for new_f, old_f in ((cb.out_fn, old.out_p), (cb.deriv_fn, old.deriv_p), (cb.update_fn, old.update_p)):
            assert np.array_equal(np.asarray(new_f(*args)), np.asarray(old_f(*args, np.zeros(0))))
        for a, b in zip(cb.jac_fn(*args), old.jac_p(*args, np.zeros(0))):
            assert np.array_equal(np.asarray(a), np.asarray(b))
    assert cb.feedthrough == old.feedthrough and cb.is_affine == old.is_affine
    assert cb.time_varying == old.time_varying and cb.uses_theta == old.uses_theta


def test_which_parameters_are_data():
    assert LagVehicle("v", tau=0.2, leak=0.1).compiled().data == ("tau", "leak")
    assert LagVehicle("v", tau=0.2).compiled().data == ("tau",)            # leak = 0 stays a constant
    a = mf.components.TransferFunction("k", num=[2.0, 1.0], den=[0.05, 1.0], gain=1.0)
    b = mf.components.TransferFunction("k", num=[2.0, 1.0], den=[0.05, 1.0], gain=2.0)
    # the gain and the coefficients are data (the realization is written in them symbolically): one structure
    assert a.compiled().data == ("gain", "num[0]", "num[1]", "den[0]", "den[1]") and a.structure() == b.structure()
    c = mf.components.TransferFunction("k", num=[3.0, 0.5], den=[0.2, 1.0])
    assert c.compiled().structure is a.compiled().structure
    # which coefficients are 0 and how many there are is structure (order, feedthrough)
    assert mf.components.TransferFunction("k", num=[1.0], den=[0.05, 1.0]).structure() != a.structure()
    assert mf.components.TransferFunction("k", num=[2.0, 1.0], den=[0.05, 1.0, 1.0]).structure() != a.structure()
    assert a.compiled().structure is b.compiled().structure
    assert not np.array_equal(a.compiled().affine(0)["Cc"], b.compiled().affine(0)["Cc"])
    # the same bits as the realization of 2·num built as numbers (tf_realization, the former setup)
    C, D = (mf.components.tf_realization(np.array([4.0, 2.0]), np.array([0.05, 1.0]))[k] for k in (2, 3))
    assert np.array_equal(b.compiled().affine(0)["Cc"], C) and np.array_equal(b.compiled().affine(0)["D"], D)


def test_a_batch_of_different_tau_is_one_map_equal_to_each_block():
    blocks = [LagVehicle(f"v{i}", tau=tau, leak=0.05) for i, tau in enumerate([0.1, 0.2, 0.45])]
    batch = BatchCompiled(blocks)
    rng = np.random.default_rng(3)
    Xc, U = rng.normal(size=(3, 3)), rng.normal(size=(2, 3))
    Y = np.asarray(batch.out_map(0.0, Xc, np.zeros((0, 3)), U, np.zeros((1, 3))))
    X1 = np.asarray(batch.integrator(0.01)(x0=Xc, p=np.vstack([U, np.zeros((1, 3)), np.zeros((1, 3))]))["xf"])
    for j, b in enumerate(blocks):
        cb = b.compiled()
        assert np.array_equal(Y[:, j], np.asarray(cb.out_fn(0.0, Xc[:, j], [], U[:, j], 0)).ravel())
        # one CVODES step against the exact ZOH step of the same LTI block
        M = cb.affine(0)
        E = scipy.linalg.expm(np.block([[M["Acc"], M["Bc"]], [np.zeros((2, 5))]]) * 0.01)
        np.testing.assert_allclose(X1[:, j], E[:3, :3] @ Xc[:, j] + E[:3, 3:] @ U[:, j], rtol=0, atol=1e-9)


def test_a_tiled_batch_repeats_the_columns_run_major():
    blocks = [LagVehicle("a", tau=0.1), LagVehicle("b", tau=0.3)]
    batch = BatchCompiled(blocks)
    twice = batch.tiled(2)
    assert twice.nb == 4 and np.array_equal(twice.P, [[0.1, 0.3, 0.1, 0.3]])
    U = np.array([[1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    dx = np.asarray(twice.structure.deriv_p.map(4)(0.0, np.zeros((3, 4)), np.zeros((0, 4)), U, np.zeros((1, 4)),
                                                   twice.P))
    np.testing.assert_allclose(dx[2], [10.0, 1 / 0.3, 10.0, 1 / 0.3], rtol=1e-15)     # (u − a)/τ at a = 0


def test_a_parameter_context_evaluates_other_values_without_building_blocks(cache):
    v = LagVehicle("v", tau=0.1)
    ctx = ParameterContext([v]).with_values("v", tau=0.4)
    assert v.params["tau"] == 0.1 and ctx["v"]["tau"] == 0.4
    misses = cache.misses
    got = ctx.bind("v").affine(0)
    ref = LagVehicle("w", tau=0.4).compiled().affine(0)
    assert cache.misses == misses
    assert all(np.array_equal(got[k], ref[k]) for k in ref)
    with pytest.raises(ParameterError, match="structural"):
        ctx.with_values("v", leak=0.2)           # 0 in the block: a constant of its functions
    with pytest.raises(ParameterError, match="no parameter"):
        ctx.with_values("v", tua=0.2)


def test_evaluate_at_other_values_equals_a_block_built_with_them(cache):
    v = LagVehicle("v", tau=0.1)
    v.compiled()
    misses = cache.misses
    got = v.evaluate(xc=[0.0, 1.0, 0.5], u={"accel": 2.0}, params={"tau": 0.25})
    assert cache.misses == misses
    # Eq 2.6: ȧ = (u − a)/τ = (2 − 0.5)/0.25
    assert got["dxc"][2] == (2.0 - 0.5) / 0.25
    ref = LagVehicle("w", tau=0.25).evaluate(xc=[0.0, 1.0, 0.5], u={"accel": 2.0})
    assert np.array_equal(got["dxc"], ref["dxc"])


def test_parameters_are_read_only():
    v = LagVehicle("v", tau=0.1)
    with pytest.raises(TypeError):
        v.params["tau"] = 0.2
    g = mf.components.Gain("g", k=[[1.0, 2.0]])
    with pytest.raises(ValueError):
        g.params["k"][0, 0] = 5.0
    assert v.bound({"tau": 0.3}).params["tau"] == 0.3 and v.params["tau"] == 0.1


def _mutations(tree):
    """``x.params[...] = …``, ``x.params[...] += …``, ``del x.params[...]`` and ``x.params.update(…)`` & co."""
    def is_params(node):
        return isinstance(node, ast.Attribute) and node.attr == "params"
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, (ast.Assign, ast.Delete)):
            targets = node.targets
        elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
            targets = [node.target]
        for t in targets:
            if isinstance(t, ast.Subscript) and is_params(t.value):
                yield node.lineno
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and is_params(node.func.value)
                and node.func.attr in ("update", "setdefault", "pop", "popitem", "clear")):
            yield node.lineno


def test_no_code_mutates_block_parameters():
    found = []
    for pkg in ("components", "topologies", "solvers", "fmus", "core"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            text = f.read_text()
            if ".params" in text:
                found += [f"{f.relative_to(ROOT)}:{n}" for n in _mutations(ast.parse(text))]
    assert found == []


def test_the_scan_finds_a_planted_mutation():
    planted = "def f(b):\n    b.params['tau'] = 1\n    b.params.update(x=1)\n    del b.params['x']\n"
    assert sorted(_mutations(ast.parse(planted))) == [2, 3, 4]
