"""The second-moment stability verdict shared by :mod:`.mjls` and :mod:`.hinf`.

SMS iff the radius of the second-moment operator is below 1 − SMS_MARGIN;
within NEAR_ONE of 1 a verified Lyapunov certificate is required; and a
cheaper Lyapunov test when it decides.  It reads only ``m.A``, ``m.P`` and
the active modes, so it needs neither module (no import cycle).
"""
from __future__ import annotations

import numpy as np

from . import _mjls_riccati as _ric
from . import _mjls_structure as _st
from ._mjls_structure import DENSE_SMS

SMS_MARGIN = 1e-9     # SMS iff radius < 1 − SMS_MARGIN (marginal systems are not SMS)


def verdict(m):
    """(stable, radius) of :func:`meshflight.solvers.mjls.sms` for a system with states."""
    r = _st.second_moment_radius(m, True)
    stable = bool(r < 1.0 - SMS_MARGIN)
    if stable and r > 1.0 - NEAR_ONE:
        stable = lyapunov_certified(m)
    return stable, r


NEAR_ONE = 1e-6       # radii this close to 1 need a Lyapunov certificate to count as SMS


def lyapunov_certified(m) -> bool:
    """SMS near ρ = 1, decided by a Lyapunov certificate checked independently.

    X − L(X) = I is solved and its residual E = X − L(X) − I computed with
    plain products; X ≻ 0 and ‖E‖₂ < 1/2 give X − L(X) ⪰ I/2 ≻ 0, the
    Lyapunov inequality of Theorems 5.1/5.2.  When the test fails the
    radius is too close to 1 to decide, and the system is not reported SMS
    (with a warning).
    """
    import warnings
    modes = m._active()
    A = [m.A[j] for j in modes]
    p = np.array([m.P[0, j] for j in modes]) if m.is_iid else None
    X = _ric.lyapunov_solution(A, None if m.is_iid else m.P, p, m.is_iid)
    ok = False
    if X is not None and all(np.all(np.isfinite(x)) and _ric.is_pd(x) for x in X):
        if m.is_iid:
            LX = [sum(pj * a.T @ X[0] @ a for pj, a in zip(p, A))]
        else:
            LX = [a.T @ sum(m.P[i, j] * X[j] for j in range(m.n_modes)) @ a for i, a in enumerate(A)]
        res = max(np.linalg.norm(_ric.sym(x - lx) - np.eye(m.n_states), 2) for x, lx in zip(X, LX))
        ok = bool(res < 0.5)
    if not ok:
        warnings.warn("sms: the second-moment radius is within 1e-6 of 1 and no Lyapunov certificate "
                      "could be verified; reported as not SMS (undecided)", RuntimeWarning, stacklevel=3)
    return ok


def fast_sms(m, game=None) -> bool:
    """SMS by the Lyapunov equation when it is cheaper than the radius.

    X − L(X) = I has a positive definite solution iff ρ(L) < 1, and then
    L(X) = X − I ⪯ (1 − 1/λmax(X)) X gives ρ ≤ 1 − 1/λmax(X) ≤ 1 − 1/‖X‖_F
    (L positive).  So ‖X‖_F < 1/SMS_MARGIN certifies the margin of
    :func:`meshflight.solvers.mjls.sms`; a larger X is decided by the radius itself.
    """
    if m.n_modes * m.n_states ** 2 <= DENSE_SMS:
        return verdict(m)[0]
    modes = m._active()
    n = m.n_states
    with _ric.blas_threads(_ric.threads_for(n)):
        try:
            if game is not None and game.lowrank is not None:
                X = [game.lowrank.solve(None, np.eye(n), rtol=1e-10)[0]]
            elif m.is_iid:
                X = _ric.lyapunov_solution([m.A[j] for j in modes], None, [m.P[0, j] for j in modes], True)
            else:
                X = _ric.lyapunov_solution(list(m.A), m.P, None, False)
        except (np.linalg.LinAlgError, ValueError):          # incl. _mjls_lowrank.IterativeSolveError
            X = None
        # Inside the single-thread block: a threaded Cholesky took 27 ms CPU, not 0.3 (n = 139, loaded cores).
        pd = X is not None and all(np.all(np.isfinite(x)) and _ric.is_pd(x) for x in X)
    if not pd:
        return False
    if max(np.linalg.norm(x) for x in X) < 1.0 / SMS_MARGIN:
        return True
    return verdict(m)[0]


