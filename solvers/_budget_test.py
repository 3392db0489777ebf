"""The certified budget test: is ‖S‖∞ below a level?  (Used by :mod:`meshflight.solvers.requirements`.)

See the module docstring of :mod:`~meshflight.solvers.requirements` for why a
test at the level is enough and what each verdict proves.
"""
from __future__ import annotations

import math

from meshflight.components.errors import AnalysisError

__all__ = ["budget_test", "MEETS", "FAILS", "UNDECIDED"]

#: verdicts of :func:`budget_test`
MEETS, FAILS, UNDECIDED = "meets", "fails", "undecided"
#: largest state dimension at which an undecided level test falls back to the full certified norm
FULL_STATES = 60
#: value-iteration steps allowed to a failure witness at least (hinf_norm's budget is ~250 at n = 139;
#: on the 9-UAV mesh at p = 0.00625, 13 % above a level, 1000 steps decided what 250 did not, in ~6 s)
BUDGET_WITNESS_STEPS = 2000


def _witness_from_above(game, m, fail_level: float, steps: int, max_tests: int = 8):
    """A disturbance whose certified gain exceeds ``fail_level``, built from stabilizing solutions.

    Returns (LowerCertificate or None, whether value iteration was run).

    The Newton test broke down at ``fail_level``, so the norm is (very
    likely) above it.  γ is doubled until the Riccati equation has a
    stabilizing solution, then bisected towards the norm; the worst-case
    gain K of each stabilizing solution is a disturbance w = Kx whose
    certified stationary gain (:func:`~meshflight.solvers._hinf_certificate.check_lower`)
    approaches the norm from below as γ does.  Failing that, value iteration
    at ``fail_level`` from the stabilizing gain closest to the norm (its tail
    is well damped, so the residual bound is tight).  These are the
    witnesses of the norm's own certificate, at a few Newton tests instead
    of a whole search; only the checks decide.
    """
    from . import _hinf_certificate as cert
    from . import _mjls_riccati as ric
    lo, hi, G, K = float(fail_level), None, None, None
    for _ in range(max_tests):
        g = 2.0 * lo if hi is None else math.sqrt(lo * hi)
        r = ric.newton_test(game, g, G0=G, K0=K)
        if r["feasible"]:
            hi, G, K = g, r["G"], r["K"]
            c = cert.check_lower(m, K, (), game)
            if c.passed and c.gamma > fail_level:
                return c, False
            if hi / lo - 1.0 < 1e-3:
                break
        elif r["feasible"] is False:
            lo = g
        else:
            break
    if K is None:
        return None, False
    return cert.lower_witness(game, m, fail_level, K, steps), True


def _sinusoid(m):
    """The deterministic-sinusoid witness of an i.i.d. MJLS (:mod:`._hinf_sinusoid`): two Stein solves."""
    from . import _hinf_sinusoid as sin
    return sin.sinusoid_witness(sin.Spread.of_modes(m))


def _cheap_test(m, level: float, fail_level: float, witness_steps: int | None) -> dict | None:
    """The verdict from certificates at the level alone, or None when they decide nothing."""
    from . import _hinf_certificate as cert
    from . import _mjls_riccati as ric
    from .hinf import _game
    from ._sms import fast_sms
    from .mjls import sms
    game = _game(m)
    if not fast_sms(m, game):
        stable, radius = sms(m)
        if not stable and radius > 1.0:
            return dict(verdict=FAILS, how=f"not second-moment stable (radius {radius:.6g}): γ = ∞",
                        gamma_bracket=[math.inf, math.inf])
        return None
    one = game.N == 1 and game.iid
    with ric.blas_threads(ric.threads_for(m.n_states)):
        up = cert.check_upper_pencil(m, level) if one else cert.upper_certificate(game, m, level)
        if up is not None and up.passed:
            return dict(verdict=MEETS, how=f"{up.kind} certificate at γ = {level:.6g}", gamma_bracket=[0.0, level])
        low = cert.frequency_witness(m) if one else _sinusoid(m) if game.iid else None
        if low is None or not low.passed or low.gamma <= fail_level:
            r = ric.newton_test(game, fail_level)
            if r["feasible"] is False and r.get("policy") is not None:
                low = cert.check_lower(m, r["policy"], (), game)
                steps = max(cert.witness_steps(game), BUDGET_WITNESS_STEPS) if witness_steps is None \
                    else int(witness_steps)
                ran = False
                if not (low.passed and low.gamma > fail_level):
                    low, ran = _witness_from_above(game, m, fail_level, steps)
                # value iteration from the broken test's policy only when none ran from a stabilizing
                # gain (that one is better damped; two runs of 2000 steps doubled an undecided test's cost)
                if not ran and (low is None or not (low.passed and low.gamma > fail_level)):
                    low = cert.lower_witness(game, m, fail_level, r["policy"], steps)
    if low is not None and low.passed and low.gamma > fail_level:
        return dict(verdict=FAILS, how=f"disturbance with certified gain {low.gamma:.6g} > {fail_level:.6g}",
                    gamma_bracket=[float(low.gamma), math.inf])
    return None


def budget_test(m, level: float, *, fail_level: float | None = None, tol: float = 1e-4,
                full: bool | None = None, witness_steps: int | None = None) -> dict:
    """Certified verdict on ‖S‖∞ < ``level`` for one MJLS, without computing the norm.

    Parameters
    ----------
    m : MJLS or IndependentLinksMJLS
    level : float
        The budget: "meets" means ‖S‖∞ < ``level`` is proven.
    fail_level : float, optional
        "fails" means ‖S‖∞ > ``fail_level`` is proven (default ``level``;
        :func:`max_loss` passes the budget computed from the reference's upper bound).
    tol : float
        Relative tolerance of the full norm computed when the certificates at
        the level decide nothing.
    full : bool, optional
        Fall back to the certified norm (:func:`~meshflight.solvers.mjls.hinf_norm`)
        when the level test is undecided.  Default: only up to FULL_STATES
        states — on the 139-state UAV mesh the norm costs ~10 s a point and
        decided none of the points the level test left undecided (its lower
        certificate is the same kind of witness, from a whole search).
    witness_steps : int, optional
        Value-iteration steps allowed for the failure witness (see ``hinf_norm``).

    Returns
    -------
    dict
        ``verdict`` ("meets", "fails" or "undecided"), ``how`` (the certificate
        that decided), ``gamma_bracket`` (what the test proved about γ).
    """
    from .hinf import _d_bound, hinf_norm
    from .mjls_links import as_modes
    level = float(level)
    fail_level = level if fail_level is None else float(fail_level)
    if not (level > 0 and fail_level >= level and math.isfinite(fail_level)):
        raise AnalysisError(f"budget_test: levels must satisfy 0 < level <= fail_level < inf, got {level}, {fail_level}")
    m = as_modes(m)
    if m.n_states == 0:
        g = _d_bound(m)
        v = MEETS if g < level else FAILS if g > fail_level else UNDECIDED
        return dict(verdict=v, how=f"static system, γ = {g:.6g} exactly", gamma_bracket=[g, g])
    out = _cheap_test(m, level, fail_level, witness_steps)
    if out is not None:
        return out
    if not (m.n_states <= FULL_STATES if full is None else full):
        return dict(verdict=UNDECIDED, how="no certificate at the level", gamma_bracket=[0.0, math.inf])
    import warnings
    from .hinf import HinfWarning
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HinfWarning)
        h = hinf_norm(m, tol=tol, witness_steps=witness_steps)
    lo, hi = (float(v) for v in h.bracket)
    if hi < level:
        return dict(verdict=MEETS, how=f"certified norm {float(h):.6g} ≤ {hi:.6g}", gamma_bracket=[lo, hi])
    if lo > fail_level:
        return dict(verdict=FAILS, how=f"certified norm {float(h):.6g} ≥ {lo:.6g}", gamma_bracket=[lo, hi])
    return dict(verdict=UNDECIDED, how=f"certified bracket [{lo:.6g}, {hi:.6g}] contains the budget "
                f"{level:.6g}" + ("" if h.status == "success" else f" ({h.status})"), gamma_bracket=[lo, hi])
