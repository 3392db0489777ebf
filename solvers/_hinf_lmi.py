"""The Theorem 5.3 LMI for the H∞ norm of an MJLS (cvxpy + Clarabel).

min γ² subject to eq. 5.6 (i.i.d. modes) or the coupled bounded real lemma
(general P).  Used for cross-checks (n ≲ 60); its answer is certified by
:mod:`._hinf_certificate` like any other.  Nothing here is public API.
"""
from __future__ import annotations

import math
import warnings

import numpy as np



def _problem(m):
    import cvxpy as cp
    n, w, q = m.n_states, m.n_inputs, m.n_outputs
    M = [np.block([[a, b], [c, d]]) for a, b, c, d in zip(m.A, m.B, m.C, m.D)]
    g2 = cp.Variable(nonneg=True)
    cons = []
    if m.is_iid:
        G = cp.Variable((n, n), symmetric=True)
        W = cp.bmat([[G, np.zeros((n, q))], [np.zeros((q, n)), np.eye(q)]])
        R = cp.bmat([[G, np.zeros((n, w))], [np.zeros((w, n)), g2 * np.eye(w)]]) - \
            sum(m.P[0, j] * (M[j].T @ W @ M[j]) for j in m._active())
        cons += [0.5 * (R + R.T) >> 0, G >> 0]
    else:
        Gs = [cp.Variable((n, n), symmetric=True) for _ in range(m.n_modes)]
        for i in range(m.n_modes):
            Ei = sum(m.P[i, j] * Gs[j] for j in range(m.n_modes) if m.P[i, j])
            W = cp.bmat([[Ei, np.zeros((n, q))], [np.zeros((q, n)), np.eye(q)]])
            R = cp.bmat([[Gs[i], np.zeros((n, w))], [np.zeros((w, n)), g2 * np.eye(w)]]) - M[i].T @ W @ M[i]
            cons += [0.5 * (R + R.T) >> 0, Gs[i] >> 0]
    return cp.Problem(cp.Minimize(g2), cons), g2


def solve(m):
    """(γ, detail) from the LMI; RuntimeError when Clarabel gives no usable optimum."""
    import cvxpy as cp
    prob, g2 = _problem(m)
    try:
        with warnings.catch_warnings():      # the status string carries it
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as e:
        raise RuntimeError(f"hinf_norm(method='lmi'): Clarabel failed: {e}") from e
    st = prob.status
    detail = dict(solver_status=st, solver="CLARABEL", solve_time=prob.solver_stats.solve_time,
                  iterations=prob.solver_stats.num_iters or 0)
    if st in ("optimal", "optimal_inaccurate") and g2.value is not None:
        # Inaccurate optima are fine here: the certificate decides.
        return math.sqrt(max(float(g2.value), 0.0)), detail
    raise RuntimeError(f"hinf_norm(method='lmi'): Clarabel status {st!r}")
