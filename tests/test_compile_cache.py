"""The compile cache of components/base.py is bounded (LRU) and shared by identical blocks (issue 12, item 8)."""
from __future__ import annotations

import numpy as np
import pytest

import meshflight as mf
from meshflight.components import base
from meshflight.components.vehicles import LagVehicle


@pytest.fixture
def small_cache(monkeypatch):
    cache = base.CompileCache(maxsize=8)
    monkeypatch.setattr(base, "COMPILE_CACHE", cache)
    return cache


def _lag(tau):
    return LagVehicle("v", tau=float(tau))


def test_a_tau_sweep_keeps_at_most_maxsize_compiled_blocks(small_cache):
    taus = np.linspace(0.05, 0.5, 40)
    for tau in taus:
        cb = _lag(tau).compiled()
        # the compiled dynamics are this τ's: ẋ3 = (u − x3)/τ (Eq 2.6) at x3 = 0, u = 1
        dx = np.asarray(cb.deriv_fn(0.0, np.zeros(3), np.zeros(0), np.array([1.0, 0.0]), 0)).ravel()
        assert dx[-1] == pytest.approx(1.0 / tau, rel=1e-12)
    # every τ is another signature (parameters are not yet function inputs): 40 compiles, 8 kept
    assert small_cache.misses == 40 and len(small_cache) == 8


def test_identical_blocks_compile_once(small_cache):
    a, b = _lag(0.1), _lag(0.1)
    assert a.compiled() is b.compiled()
    assert (small_cache.misses, small_cache.hits) == (1, 1)
    for tau in np.linspace(0.2, 0.3, 8):       # pushes τ = 0.1 out (least recently used)
        _lag(tau).compiled()
    assert a.compiled() is not _lag(0.1).compiled()
    assert small_cache.misses == 10 and len(small_cache) == 8


def test_a_reloaded_topology_compiles_nothing_new(small_cache, topo):
    d = mf.load(topo("thesis/ch2_predecessor.toml"))
    mf.linearize(d)
    misses = small_cache.misses
    mf.linearize(mf.load(topo("thesis/ch2_predecessor.toml")))
    assert small_cache.misses == misses and small_cache.hits > 0
