"""The compile cache of components/base.py is bounded (LRU), keyed on structure and shared (issue 12, item 8)."""
from __future__ import annotations

import numpy as np
import pytest

import meshflight as mf
from meshflight.components import base
from meshflight.components.controllers import DiscreteStateSpace, TransferFunction
from meshflight.components.vehicles import LagVehicle


@pytest.fixture
def small_cache(monkeypatch):
    cache = base.CompileCache(maxsize=8)
    monkeypatch.setattr(base, "COMPILE_CACHE", cache)
    return cache


def _lag(tau):
    return LagVehicle("v", tau=float(tau))


def _tf(pole):
    # num/den of a fixed order are data (element entries of p): one compiled set for every pole
    return TransferFunction("k", num=[1.0], den=[1.0, float(pole)])


def _dss(pole):
    # a state-space block's matrices are structural: one compiled set per value
    return DiscreteStateSpace("k", A=[[float(pole)]], B=[[1.0]], C=[[1.0]])


def test_a_tau_sweep_compiles_once(small_cache):
    taus = np.linspace(0.05, 0.5, 40)
    for tau in taus:
        cb = _lag(tau).compiled()
        # the compiled dynamics are this τ's: ẋ3 = (u − x3)/τ (Eq 2.6) at x3 = 0, u = 1
        dx = np.asarray(cb.deriv_fn(0.0, np.zeros(3), np.zeros(0), np.array([1.0, 0.0]), 0)).ravel()
        assert dx[-1] == pytest.approx(1.0 / tau, rel=1e-12)
    # τ is a data parameter (an input of the compiled functions): one compile for the sweep
    assert small_cache.misses == 1 and len(small_cache) == 1


def test_a_transfer_function_pole_sweep_compiles_once(small_cache):
    for pole in np.linspace(0.5, 5.0, 40):
        cb = _tf(pole).compiled()
        # 1/(s + a): ẋ = −a x + u
        assert float(cb.deriv_fn(0.0, [1.0], [], [0.0], 0)) == pytest.approx(-pole, rel=1e-12)
    assert small_cache.misses == 1 and len(small_cache) == 1
    TransferFunction("k", num=[1.0], den=[1.0, 2.0, 1.0]).compiled()      # another order: another set
    TransferFunction("k", num=[1.0, 0.0], den=[1.0, 2.0]).compiled()     # a zero coefficient: another set
    assert small_cache.misses == 3


def test_a_structural_sweep_keeps_at_most_maxsize_compiled_blocks(small_cache):
    for pole in np.linspace(0.5, 5.0, 40):
        cb = _dss(pole).compiled()
        # x⁺ = a x + u
        assert float(cb.update_fn(0.0, [], [1.0], [0.0], 0)) == pytest.approx(pole, rel=1e-12)
    assert small_cache.misses == 40 and len(small_cache) == 8


def test_identical_blocks_compile_once(small_cache):
    a, b = _dss(1.0), _dss(1.0)
    assert a.compiled().structure is b.compiled().structure
    assert (small_cache.misses, small_cache.hits) == (1, 1)
    for pole in np.linspace(2.0, 3.0, 8):       # pushes a = 1 out (least recently used)
        _dss(pole).compiled()
    assert a.compiled().structure is not _dss(1.0).compiled().structure
    assert small_cache.misses == 10 and len(small_cache) == 8


def test_a_reloaded_topology_compiles_nothing_new(small_cache, topo):
    d = mf.load(topo("thesis/ch2_predecessor.toml"))
    mf.linearize(d)
    misses = small_cache.misses
    mf.linearize(mf.load(topo("thesis/ch2_predecessor.toml")))
    assert small_cache.misses == misses and small_cache.hits > 0
