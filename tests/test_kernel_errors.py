"""The iterative Stein kernels signal failure with one private exception, never StopIteration (issue 12, item 10)."""
from __future__ import annotations

import numpy as np
import pytest

from meshflight.solvers import _mjls_lowrank as lr
from meshflight.solvers import _mjls_riccati as ric


def test_gmres_failure_is_an_iterative_solve_error(monkeypatch):
    rng = np.random.default_rng(0)
    n = 12
    F = [rng.standard_normal((n, n)) for _ in range(2)]
    F = [0.69 * f / np.abs(np.linalg.eigvals(f)).max() for f in F]     # ρ(L) close to 1: GMRES needs many steps
    st = ric.Stein(F, None, np.array([0.5, 0.5]), True, ric.KernelOptions(dense_unknowns=0))
    assert not st.dense
    R = [np.eye(n)]
    with monkeypatch.context() as mp:      # GMRES gives up (info > 0) far from the solution
        mp.setattr(ric.spla, "gmres", lambda op, b, **kw: (np.zeros_like(b), 7))
        with pytest.raises(lr.IterativeSolveError, match="GMRES did not converge \\(info=7") as e:
            st.solve(R)
    assert isinstance(e.value, np.linalg.LinAlgError) and not isinstance(e.value, StopIteration)
    # with a budget it converges to the dense (Kronecker) solution of X − Σ p_j F_jᵀ X F_j = I
    X = st.solve(R, rtol=1e-12)[0]
    K = np.eye(n * n) - sum(0.5 * np.kron(f.T, f.T) for f in F)
    np.testing.assert_allclose(X, np.linalg.solve(K, np.eye(n).reshape(-1)).reshape(n, n), rtol=1e-8, atol=1e-10)
