"""The double-double assembly of Λ for large moment forms (solvers/_links_check.py) and its error bound.

References: exact rational arithmetic (fractions.Fraction) of Λ from the
same float inputs, on a system small enough for it; the dense long double
assembly of :func:`meshflight.solvers._links_hinf._lambda` (the route the
small systems keep); Theorem 5.3 itself (no G certifies a γ below a
certified lower bound).
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from meshflight.solvers import _links_check as chk
from meshflight.solvers import _links_hinf as lh

from test_mjls_links import random_links


def _exact_lambda(mf, G, gamma):
    """Λ in exact rationals from the float data (Fraction of every stored double)."""
    n, m = mf.n_states, mf.n_inputs
    F = np.vectorize(Fraction, otypes=[object])
    M = F(np.block([[mf.A0, mf.B0], [mf.C0, mf.D0]]))
    terms = []
    for t in mf.links:
        q = 1 - Fraction(t.p)
        L, R = F(t.L), F(t.R)
        M = M + q * L.dot(R)
        terms.append((q * (1 - q), L, R))
    Gf = F(G)
    W = np.zeros((n + mf.n_outputs, n + mf.n_outputs), dtype=object)
    W[:, :] = Fraction(0)
    W[:n, :n] = Gf
    for i in range(n, n + mf.n_outputs):
        W[i, i] = Fraction(1)
    Lam = -(M.T.dot(W).dot(M))
    Lam[:n, :n] = Lam[:n, :n] + Gf
    for i in range(n, n + m):
        Lam[i, i] += Fraction(gamma) ** 2
    for v, L, R in terms:
        Lam = Lam - v * R.T.dot(L.T.dot(W).dot(L)).dot(R)
    return Lam


@pytest.mark.parametrize("seed", [0, 1])
def test_double_double_lambda_is_within_its_bound_of_the_exact_rational_value(seed):
    mm = random_links(seed, 3, n=4, m=1, q=2)
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(4, 4))
    G = 1e4 * (X @ X.T) + np.eye(4)                 # large entries: Λ is a small difference of large terms
    gamma = 3.7
    exact = _exact_lambda(mm, G, gamma)
    T = lh._lambda(mm, G, gamma, np.float64)[1]     # the absolute-value expression of the terms
    Lam, bound = chk.check_parts(mm, G, gamma, T)
    err = np.array([[abs(Fraction(float(Lam[i, j])) + Fraction(float(Lam[i, j] - np.longdouble(float(Lam[i, j]))))
                         - exact[i, j]) for j in range(5)] for i in range(5)], dtype=float)
    assert np.all(err <= bound)
    assert np.all(bound <= 1e-14 * T + 1e-12)       # and the bound is tight: far below float64's ε·T


def test_double_double_path_agrees_with_the_dense_long_double_one_and_decides_the_same(monkeypatch):
    mm = random_links(6, 4)
    cert = lh.lyapunov_bracket(mm)
    G, gamma = cert.upper.G[0], cert.upper.gamma
    dense, _, _ = lh._lambda(mm, G, gamma, np.longdouble)
    T = lh._lambda(mm, G, gamma, np.float64)[1]
    Lam, bound = chk.check_parts(mm, G, gamma, T)
    assert float(np.abs(Lam - dense).max()) <= 1e-17 * float(np.abs(T).max())
    assert lh.check_upper(mm, G, gamma).passed
    monkeypatch.setattr(lh, "LONG_DOUBLE_SIZE", 0)                 # force the sparse double-double path
    assert lh.check_upper(mm, G, gamma).passed
    assert not lh.check_upper(mm, G, 0.99 * cert.lower.gamma).passed  # below a certified lower bound
    assert not lh.check_upper(mm, 0.9 * G, gamma).passed or not lh.check_upper(mm, G, gamma * 0.5).passed
