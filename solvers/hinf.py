"""The H∞ norm of an MJLS, certified both ways or refused.

:func:`hinf_norm` finds the norm by one of three methods (slycot AB13DD for
a single effective mode, the Theorem 5.3 LMI, the Riccati search of
Appendix C) and then certifies a bracket [γ_lo, γ_hi] around it with
:mod:`._hinf_certificate`: G_i ≻ 0 satisfying the strict Theorem 5.3
inequality at γ_hi, and an explicit disturbance with gain γ_lo, both
verified by checks that read only the MJLS matrices.  ``success`` means
both passed and γ_hi/γ_lo − 1 ≤ tol; anything else is reported as
``numerical_trouble`` with the bracket that was certified (and a warning),
never as a plain number.
"""
from __future__ import annotations

import math
import time
import warnings

import numpy as np

from meshflight.components.errors import MeshflightError

from . import _hinf_certificate as _cert
from . import _hinf_sinusoid as _sin
from ._hinf_lower import mean_lower_bound as _mean_lower_bound
from . import _mjls_riccati as _ric
from . import _sms
from . import progress as _progress
from ._hinf_search import GammaSearch
from . import _links_hinf
from .mjls_links import IndependentLinksMJLS, as_modes

__all__ = ["HinfResult", "hinf_norm", "verify_certificate"]


class HinfWarning(UserWarning):
    """An H∞ result that is not ``success``: the number is a bound, not the norm."""


class HinfResult(float):
    """Outcome of :func:`hinf_norm`: a float (γ) that carries its evidence.

    ``float(r)``, arithmetic and comparisons use γ.  For ``success`` γ lies
    in the certified bracket and the bracket is within ``tol``.

    Attributes
    ----------
    gamma : float
        The norm (``inf`` when not SMS); with ``numerical_trouble`` the
        method's value (within the bracket when its upper end is certified),
        which is not proven: only ``bracket`` is.
    bracket : tuple of float
        (γ_lo, γ_hi): certified lower and upper bounds.
    status : str
        ``"success"``, ``"not_sms"`` or ``"numerical_trouble"``.
    method : str
        ``"riccati"``, ``"lmi"``, ``"lti"`` (one effective mode: slycot
        AB13DD) or ``"static"`` (no states: z = D w).
    certificate : HinfCertificate or None
        ``.upper`` (G_i, the eigenvalue check) and ``.lower`` (the
        disturbance, its energies); see :func:`verify_certificate`.
    iterations : int
        Riccati tests or solver iterations.
    seconds : float
        Wall time, certificates included.
    detail : dict
        Counts (Newton steps, Stein iterations, undecided tests), solver
        status strings, ``certificate_seconds``, ``hints`` (what the next
        point of a sweep can pass as ``hints=``), and ``reason`` when not
        ``success``.
    """

    def __new__(cls, gamma, status, method, bracket=(0.0, math.inf), certificate=None,
                iterations=0, seconds=0.0, detail=None):
        self = super().__new__(cls, gamma)
        self.status, self.method = status, method
        self.bracket = (float(bracket[0]), float(bracket[1]))
        self.certificate = certificate
        self.iterations, self.seconds = int(iterations), float(seconds)
        self.detail = dict(detail or {})
        return self

    @property
    def gamma(self) -> float:
        return float(self)

    def __repr__(self):
        return (f"HinfResult(gamma={float(self)!r}, status={self.status!r}, method={self.method!r}, "
                f"bracket=({self.bracket[0]!r}, {self.bracket[1]!r}))")

    def __reduce__(self):
        return (HinfResult, (float(self), self.status, self.method, self.bracket, self.certificate,
                             self.iterations, self.seconds, self.detail))

    def to_dict(self) -> dict:
        """JSON-ready summary (no matrices)."""
        return dict(gamma=float(self), status=self.status, method=self.method, bracket=list(self.bracket),
                    certified=bool(self.certificate is not None and self.certificate.passed),
                    iterations=self.iterations, seconds=self.seconds)


def verify_certificate(m, certificate) -> tuple[bool, bool]:
    """Re-run the independent checks of a :class:`HinfCertificate` on ``m``.

    Parameters
    ----------
    m : MJLS
        The system the certificate is claimed for.
    certificate : HinfCertificate
        From ``hinf_norm(m).certificate``.

    Returns
    -------
    (upper_ok, lower_ok) : bool, bool
        ``upper_ok``: the stored G satisfy the strict Theorem 5.3
        inequality at the stored γ_hi (eigenvalues of the assembled matrix
        above the rounding threshold).  ``lower_ok``: the stored policy
        re-evaluated on ``m`` gives a disturbance with gain ≥ the stored γ_lo
        (to 1e-7 relative: the re-check's own rounding).
    """
    if certificate.upper is not None and certificate.upper.kind == "moment":
        from . import _links_hinf          # a moment-route certificate: checked on the moment form itself
        return _links_hinf.verify(m, certificate)
    m = as_modes(m)
    up = certificate.upper
    lo = certificate.lower
    if up is None:
        up_ok = False
    elif up.kind == "pencil":
        up_ok = _cert.check_upper_pencil(m, up.gamma).passed
    else:
        up_ok = _cert.check_upper(m, up.G, up.gamma, up.eps).passed
    lo_ok = False
    if lo is not None and lo.kind == "sinusoid":                  # i.i.d. modes: a deterministic sinusoid
        lo_ok = _sin.check_sinusoid(_sin.Spread.of_modes(m), lo)
    elif lo is not None and not lo.K and lo.w0.size == 1:         # frequency witness (one mode)
        md = _cert._Modes(m)
        w = float(lo.w0[0])
        G = md.C[0] @ np.linalg.solve(np.exp(1j * w) * np.eye(md.n) - md.A[0], md.B[0]) + md.D[0]
        lo_ok = bool(np.linalg.norm(G, 2) >= lo.gamma)
    elif lo is not None:
        again = _cert.check_lower(m, lo.K, lo.schedule)
        # The re-check solves the tail again from scratch; its residuals (and so
        # its error bound) differ in the last digits (2.5e-9 relative measured).
        lo_ok = bool(again.passed and again.gamma >= lo.gamma * (1 - 1e-7))
    return up_ok, lo_ok


# ---------------------------------------------------------------------------
def _game(m):
    """The disturbance game of C.16 (coupled form for general P) on the active modes."""
    modes = m._active()
    A, B, C, D = ([M[j] for j in modes] for M in (m.A, m.B, m.C, m.D))
    if m.is_iid:
        p = np.array([m.P[0, j] for j in modes])
        P = np.tile(p, (len(modes), 1))
    else:
        P, p = m.P, m.initial
    with _ric.blas_threads(_ric.threads_for(m.n_states)):
        return _ric.Game(A, B, C, D, P, p, m.is_iid)


def _d_bound(m):
    """‖D‖-type lower bound: V(0) = γ²I − E DᵀD must be ≻ 0 (the first step of C.16)."""
    if m.is_iid:
        return math.sqrt(max(np.linalg.eigvalsh(sum(m.P[0, j] * m.D[j].T @ m.D[j] for j in m._active())).max(), 0.0))
    return max(math.sqrt(max(np.linalg.eigvalsh(d.T @ d).max(), 0.0)) for d in m.D)


def _static(m, t0):
    """No states: z = D_θ w, so ‖S‖∞ is a matrix norm, exactly."""
    g = _d_bound(m)
    return HinfResult(g, "success", "static", (g, g), None, 0, time.perf_counter() - t0,
                      dict(reason="no states: the norm of E DᵀD, computed exactly"))


def _lti(m, t0):
    import control as ct
    j = m._active()[0]
    sys = ct.ss(m.A[j], m.B[j], m.C[j], m.D[j], True if m.dt is None else m.dt)
    return float(ct.norm(sys, p="inf"))


def _lmi(m, progress=None):
    from . import _hinf_lmi
    if progress is not None:     # one cvxpy call that cannot report: the renderer's heartbeat covers it
        progress("H∞ norm", 0, 0, f"LMI eq. 5.6 with cvxpy + Clarabel, {m.n_states} states, {m.n_modes} modes")
    with _ric.blas_threads(_ric.threads_for(m.n_states)):
        return _hinf_lmi.solve(m)


def _search(m, game, tol, bracket, gamma0, progress=None):
    lo = _d_bound(m)
    hints = [] if bracket is None else [float(bracket[1]), float(bracket[0])]
    guess = float(gamma0) if gamma0 is not None else None
    with _ric.blas_threads(_ric.threads_for(m.n_states)):
        if m.is_iid and not hints and guess is None:
            lo = max(lo, _mean_lower_bound(m) * (1 - 1e-9))
        return GammaSearch(game, lo, tol, progress=progress).run(hints=hints, guess=guess)


def _approach(game, lo, hi, K, G, tol, max_tests=16):
    """The worst-case gain of a stabilizing solution within ~tol²/4 of the norm (bisection below hi)."""
    if K is None or G is None or lo <= 0:
        return K
    goal = max(0.25 * tol * tol, 1e-10)
    for _ in range(max_tests):
        if hi / lo - 1 <= goal:
            break
        g = math.sqrt(lo * hi)
        r = _ric.newton_test(game, g, G0=G, K0=K)
        if r["feasible"]:
            hi, G, K = g, r["G"], r["K"]
        elif r["feasible"] is False:
            lo = g
        else:
            break
    return K


def _certify(m, game, lo, hi, tol, G_hint=None, K_hi=None, witness_steps=None, hints=None):
    """Certified bracket from the search's bracket (lo infeasible, hi feasible).

    Upper: the strict inequality a little above hi, at offsets up to 0.45 tol
    (the closer the harder: the margin shrinks with the distance to the
    norm); one mode: the pencil test.  Lower, cheapest first: one mode, the
    frequency response at its peak; i.i.d. modes, the best deterministic
    sinusoid (:mod:`._hinf_sinusoid`); the stationary worst-case gain of a
    stabilizing solution close to the norm; value iteration at targets
    between lo and hi (then lower), skipped when the worst disturbance needs
    far more steps than the budget allows (the stationary witness' closed
    loop needs more than HOPELESS × the budget to build up).  ``hints``
    (:func:`_hints_of` at a neighbouring sweep point) only reorder the ε
    ladder of the upper certificate.
    Returns (HinfCertificate, reason or None).
    """
    up = low = None
    eps_first = None if not hints else hints.get("eps")
    with _ric.blas_threads(_ric.threads_for(m.n_states)):
        for k in (0.1, 0.25, 0.45):
            if game.N == 1 and game.iid:
                up = _cert.check_upper_pencil(m, hi * (1 + k * tol))
                if up.passed:
                    break
            up = _cert.upper_certificate(game, m, hi * (1 + k * tol), G_hint, K_hint=K_hi, eps_first=eps_first)
            if up is not None and up.passed:
                break
        top = up.gamma if up is not None and up.passed else hi
        need, floor = top / (1 + tol), top / (1 + 0.98 * tol)
        # First the cheap witness: the stationary worst-case gain of a
        # stabilizing solution very close to the norm (its gain error shrinks
        # like the square root of the distance), pulse w₀ then w = Kx.
        if game.N == 1 and game.iid:
            low = _cert.frequency_witness(m)
        elif game.iid:       # a deterministic sinusoid, its mean-square gain exact: two Stein solves
            low = _sin.sinusoid_witness(_sin.Spread.of_modes(m), frequency=(hints or {}).get("omega"), need=need)
        if low is not None and low.passed and low.gamma >= need:
            return _verdict(up, low, tol)
        # (On the 9-UAV MJLS six bisections raise the stationary witness from
        # 16 to 82 at p = 0.5, where the norm is 111.8; more do not help.)
        K_near = _approach(game, lo, hi, K_hi, G_hint, tol, max_tests=16 if game.n <= 100 else 6)
        steps = _cert.witness_steps(game) if witness_steps is None else int(witness_steps)
        # Large systems get one value iteration (each costs ~WITNESS_FLOPS).
        small = game.n <= 100 or witness_steps is not None
        targets = (0.5 * (lo + hi), lo, 0.5 * (lo + floor), floor) if small else (lo,)
        if K_near is not None:
            c = _cert.check_lower(m, K_near, (), game)
            if c.passed and (low is None or c.gamma > low.gamma):
                low = c
            if not small and c.passed and c.amplification > HOPELESS * steps:
                targets = ()             # the 9-UAV mesh: ~1e7 steps needed, 256 allowed
        for target in targets:
            if target <= 0 or (low is not None and low.passed and low.gamma >= need):
                break
            r = _ric.newton_test(game, target)
            if r["feasible"]:
                continue
            # Value iteration from the stabilizing gain at hi (its tail is well
            # damped, so the residual bound is tight) and from the last policy
            # of the broken Newton test (often fewer steps).
            for start in (K_hi, r.get("policy")) if small else (r.get("policy"),):
                if start is None:
                    continue
                c = _cert.lower_witness(game, m, target, start, steps)
                if c is not None and c.passed and (low is None or c.gamma > low.gamma):
                    low = c
                if low is not None and low.gamma >= need:
                    break
    return _verdict(up, low, tol)


# Value iteration is skipped when the near-optimal closed loop needs more than
# HOPELESS × the step budget to build up its energy ((I − L_K)⁻¹(I) of the
# stationary witness): on the 9-UAV mesh 5e6–1e8 against 256 steps, and no
# value iteration there ever broke down within the budget (11-point sweep).
HOPELESS = 1000.0


def _hints_of(cert) -> dict:
    """What a neighbouring sweep point can reuse: the ε that passed the upper check, the sinusoid's ω."""
    up = None if cert is None else cert.upper
    low = None if cert is None else cert.lower
    out = {"eps": up.eps} if up is not None and up.passed and up.kind == "lmi" else {}
    if low is not None and low.passed and low.kind == "sinusoid":
        out["omega"] = float(low.frequency)
    return out


_verdict = _cert.verdict       # the one rule, shared with the other H∞ route


def hinf_norm(m, method: str = "auto", tol: float = 1e-4, return_info=None, *, hints=None,
              bracket=None, gamma0=None, witness_steps=None, progress=None, route: str = "auto") -> HinfResult:
    """H∞ norm of an MJLS, with a certificate both ways.

    ‖S‖∞ = sup ‖z‖_2E / ‖w‖_2 with x(0) = 0 (thesis eq. 5.3): for i.i.d. modes
    over w(k) depending on θ(0..k−1) (Theorem 5.3, C.16); for general P the
    worst initial mode of the mode-dependent bounded real lemma (Costa & do Val
    1996).  docs/api.md#mjls gives the definitions and the certificates.

    Parameters
    ----------
    m : MJLS
    method : {"auto", "riccati", "lmi"}
        ``"riccati"``: search on γ with a Newton test of the Riccati
        equation (C.16, Appendix C; coupled form for general P).  ``"lmi"``:
        minimize γ² subject to eq. 5.6 with cvxpy + Clarabel (n ≲ 60).
        ``"auto"``: slycot AB13DD when only one mode can occur, else
        ``"riccati"``.  Every method's answer is certified the same way.
    tol : float
        Relative width of the certified bracket: ``success`` needs
        γ_hi/γ_lo − 1 ≤ tol.
    return_info : ignored
        Kept for old callers: the result is always an :class:`HinfResult`.
    bracket : (float, float), optional
        Hints (lower, upper) from a neighbouring sweep point; tested, never trusted.
    gamma0 : float, optional
        A single hint, e.g. the norm at the previous sweep point.
    witness_steps : int, optional
        Steps of value iteration allowed for the lower-bound witness (each
        ≈ 4 N (n+m)³ flops).  Default: a budget of ~6e9 flops (20 000 steps
        for small systems, ~130 at n = 150).  Large systems whose worst
        disturbance builds up slowly need more: a random 150-state
        packet-loss loop was certified with 2 383 steps (6 s), and the
        9-UAV mesh would need ~1e6.
    hints : dict, optional
        ``result.detail["hints"]`` of a neighbouring sweep point (the ε of
        the perturbed Riccati solve whose solution passed the upper check,
        the frequency of the sinusoid witness): tried first, never trusted;
        the certificate is checked as always.
    progress : callable or bool, optional
        ``progress(stage, i, n, note)`` (:mod:`meshflight.solvers.progress`) after
        each test of the γ search and at the LMI solve and the certificate;
        default: the active callback of a command, if any.  It does not change the result.
    route : {"auto", "moment", "equivalent"}
        For an :class:`~meshflight.solvers.mjls_links.IndependentLinksMJLS`:
        ``"moment"`` runs the Riccati search and both certificates on the
        moment form itself (k + 1 terms, :mod:`._links_hinf`; the upper
        certificate has ``kind == "moment"``), ``"equivalent"`` on its exact
        2k-mode equivalent; ``"auto"`` takes the moment route when it is the
        cheaper one (:func:`~._links_hinf.moment_route`).  Ignored for an MJLS.

    Returns
    -------
    HinfResult
        float-like γ with ``.bracket``, ``.status``, ``.method``,
        ``.certificate``.  ``inf`` with status ``not_sms`` when the system
        is not SMS.  Status ``numerical_trouble`` (and an
        :class:`HinfWarning`) when the bracket could not be certified to
        ``tol``: then only ``bracket`` is proven (an end that could not be
        proven is 0 or ``inf``) and γ is the method's unproven value.
    """
    gamma0, bracket = _checked_args(method, tol, gamma0, bracket, witness_steps, route)
    if isinstance(m, IndependentLinksMJLS) and m.n_states and method != "lmi" and (
            route == "moment" or (route == "auto" and _links_hinf.moment_route(m))):
        return _moment(m, tol, bracket, gamma0, witness_steps, progress)
    m = as_modes(m)     # independent links: the exact 2k-mode equivalent of the moment form
    progress = _progress.resolve(progress)
    t0 = time.perf_counter()
    if m.n_states == 0:
        return _static(m, t0)
    game = _game(m)
    if not _sms.fast_sms(m, game):
        return HinfResult(math.inf, "not_sms", method, (math.inf, math.inf), None, 0,
                          time.perf_counter() - t0, dict(reason="not second-moment stable"))
    try:
        solved = _solve(m, game, method, tol, bracket, gamma0, t0, progress)
    except (RuntimeError, np.linalg.LinAlgError, FloatingPointError, ValueError) as e:
        return _refuse(HinfResult(math.inf, "numerical_trouble", method, (0.0, math.inf), None, 0,
                                  time.perf_counter() - t0, dict(reason=str(e))))
    return _certified(m, game, solved, tol, witness_steps, hints, progress, t0)


def _certified(m, game, solved, tol, witness_steps, hints, progress, t0) -> HinfResult:
    """Certify the search's bracket both ways (:func:`_certify`) and build the answer."""
    gamma, used, iters, detail, out = solved
    t1 = time.perf_counter()
    if progress is not None:
        progress("H∞ norm", 0, 0, f"certifying the bracket [{out['lo']:.6g}, {out['hi']:.6g}] both ways")
    cert, reason = _certify(m, game, out["lo"], out["hi"], tol, out["G"], out["K"], witness_steps, hints)
    detail["certificate_seconds"] = time.perf_counter() - t1
    detail["hints"] = _hints_of(cert)
    if progress is not None:
        progress("H∞ norm", 1, 1, "done")
    return _result(gamma, used, iters, detail, float(out["hi"]), cert, reason, t0)


def _moment(m, tol, bracket, gamma0, witness_steps, progress) -> HinfResult:
    """The moment-form route (:mod:`._links_hinf`): the same search and certificates on M₀ + Σ θ_i L_i R_i."""
    res = HinfResult(**_links_hinf.hinf_norm(m, tol, bracket, gamma0, witness_steps,
                                             _progress.resolve(progress), _approach))
    return res if res.status in ("success", "not_sms") else _refuse(res)


def _result(gamma, used, iters, detail, search_hi, cert, reason, t0) -> HinfResult:
    """The answer from the certificate: ``success`` inside a bracket within tol, else refused with the bracket."""
    lo = cert.lower.gamma if cert.lower is not None and cert.lower.passed else 0.0
    hi = cert.upper.gamma if cert.upper is not None and cert.upper.passed else math.inf
    seconds = time.perf_counter() - t0
    if reason is None:
        gamma = _inside(gamma, lo, hi, used, search_hi, detail)
        return HinfResult(gamma, "success", used, (lo, hi), cert, iters, seconds, detail)
    detail["reason"] = reason
    # The number is the method's own (inside the bracket when the upper end is
    # certified, else not proven at all); the bracket says what was proven.
    best = gamma if lo <= gamma <= hi else hi
    return _refuse(HinfResult(best, "numerical_trouble", used, (lo, hi), cert, iters, seconds, detail))


def _solve(m, game, method, tol, bracket, gamma0, t0, progress=None):
    """The method's γ and the Riccati search's bracket (every method ends with it, a few tests
    around its answer): (γ, method used, iterations, detail, search output)."""
    detail, iters = {}, 0
    if method == "lmi":
        gamma, detail = _lmi(m, progress)
        iters, used = detail.get("iterations", 0), "lmi"
    elif method == "auto" and m.is_iid and len(m._active()) == 1:
        gamma, used = _lti(m, t0), "lti"
    else:
        gamma, used = None, "riccati"
    out = _search(m, game, tol, bracket, gamma0 if gamma is None else gamma, progress)
    if gamma is None:
        gamma, iters = float(out["gamma"]), out["tests"]
    detail.update({k: out[k] for k in ("newton", "inner", "undecided", "conflicts")}, riccati_tests=out["tests"])
    return gamma, used, iters, detail, out


def _checked_args(method, tol, gamma0, bracket, witness_steps, route="auto"):
    """Validate hinf_norm's arguments; returns the usable (gamma0, bracket) hints."""
    if route not in ("auto", "moment", "equivalent"):
        raise MeshflightError(f"hinf_norm: route must be 'auto', 'moment' or 'equivalent', got {route!r}"[:200])
    if method not in ("auto", "lmi", "riccati"):
        raise MeshflightError(f"hinf_norm: unknown method {method!r}; use 'auto', 'riccati' or 'lmi'")
    if not (isinstance(tol, (int, float)) and 0 < tol < 1):
        raise MeshflightError(f"hinf_norm: tol must be a number in (0, 1), got {tol!r}")
    gamma0 = _hint("gamma0", gamma0)
    if witness_steps is not None and (isinstance(witness_steps, bool) or not isinstance(witness_steps, (int, np.integer))
                                      or witness_steps < 0):
        raise MeshflightError(f"hinf_norm: witness_steps must be a whole number ≥ 0, got {witness_steps!r}")
    if bracket is not None:
        try:
            b = [_hint("bracket", x) for x in bracket]
        except TypeError:
            raise MeshflightError(f"hinf_norm: bracket must be a (lower, upper) pair of numbers, got {bracket!r}") \
                from None
        bracket = tuple(b) if len(b) == 2 and None not in b else None
    return gamma0, bracket


def _inside(gamma, lo, hi, used, riccati_hi, detail):
    """The method's γ, or a certified one when the method's lies outside the proven bracket."""
    if used == "lti" and (gamma < lo or gamma > hi) and abs(gamma / min(max(gamma, lo), hi) - 1) < 1e-6:
        gamma = min(max(gamma, lo), hi)      # AB13DD's own tolerance (measured 1e-8 below the peak)
    if not (lo <= gamma * (1 + 1e-12) and gamma <= hi * (1 + 1e-12)):
        # The solver's own number is wrong (Clarabel on a badly scaled LMI was
        # measured 3.6e-4 high on the lossy platoon): report the certified one.
        detail[f"{used}_gamma"] = gamma
        detail["note"] = (f"the {used} value {gamma:.7g} lies outside the certified bracket; "
                          f"reporting the Riccati value inside it")
        gamma = riccati_hi if lo <= riccati_hi <= hi else math.sqrt(lo * hi)
    return gamma


def _hint(name, v):
    """A hint as a float, or None when it cannot help (not finite, ≤ 0, beyond 1e150); never trusted anyway."""
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise MeshflightError(f"hinf_norm: {name} must be a number, got {v!r}")
    v = float(v)
    return v if math.isfinite(v) and 0 < v < 1e150 else None


def _refuse(res: HinfResult) -> HinfResult:
    warnings.warn(f"hinf_norm: {res.detail.get('reason')}; returning {float(res):.6g} with status "
                  f"'numerical_trouble': only the bracket {res.bracket} is certified", HinfWarning, stacklevel=3)
    return res
