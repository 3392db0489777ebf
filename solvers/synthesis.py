"""Mode-dependent H∞ output-feedback synthesis for MJLS (thesis §5.6).

The plant is the generalized plant of Eq 5.9 with N modes and i.i.d. jumps
(p_ij = p_j), the controller the mode-dependent form of Eq 5.10::

    x_c(k+1) = A_c,θ(k) x_c(k) + B_c,θ(k) y(k),   u(k) = C_c,θ(k) x_c(k)

:func:`hinf_synthesis` solves the LMI of Theorem 5.4 (Eq 5.13, generalized
from two modes to N), rebuilds the controller with Eq 5.17 (n_c = n_x) and
checks it independently: the loop is closed (Eq 5.11) and its norm computed
by :func:`meshflight.solvers.mjls.hinf_norm`.  :func:`loss_sweep` and
:func:`critical_loss_probability` give the curves and thresholds of §5.7
(Fig 5.3, Fig 5.5, p* = 0.121).

Mode convention of the Bernoulli examples: mode 0 = packet lost (θ = 0,
probability p), mode 1 = packet received (θ = 1, probability 1 − p), as in
§5.7.1 where "controller 0 is used when the packet is dropped".
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from meshflight.components.errors import AnalysisError, SolverError
from . import _synthesis_lmi as _lmi

__all__ = ["GeneralizedPlant", "MJLSControllerMatrices", "SynthesisResult", "LossSweep",
           "hinf_synthesis", "loss_sweep", "critical_loss_probability"]

from ._synthesis_plant import GeneralizedPlant, MJLSControllerMatrices  # noqa: E402,F401  (re-exported)


@dataclass(frozen=True)
class SynthesisResult:
    """Outcome of :func:`hinf_synthesis`.

    ``gamma`` is the level at which the controller was rebuilt (the LMI
    certifies ‖closed loop‖∞ < gamma); ``gamma_lmi`` the LMI optimum, at most
    ``gamma_tol`` below it.  ``verified`` says the independent closed-loop
    norm is within 1e-3·gamma.  ``status``: "success", "infeasible" (no
    controller of the form Eq 5.10 stabilizes: certified by the γ → ∞ limit of
    Eq 5.13) or "numerical_trouble" (the solvers could not decide, or the
    check failed; ``message`` says which).

    Attributes
    ----------
    gamma : float
        Level of the rebuilt controller (inf if none).
    controller : MJLSControllerMatrices or None
    closed_loop_gamma : float
        ‖closed loop‖∞ from :func:`~meshflight.solvers.mjls.hinf_norm` (NaN unless verified).
    verified : bool
    status : {"success", "infeasible", "numerical_trouble"}
    gamma_lmi : float
        The LMI optimum.
    solver, solver_status, method : str
        The SDP solver, its last status, and "minimize" or "bisection".
    stabilizability_margins : tuple of float
        (observer, state feedback) margins of :func:`_synthesis_lmi.stabilizability_margin`.
    scaling : ndarray or None
        The balancing T of the coordinates (warm start of a neighbour).
    solves : int
        SDPs solved.
    wall_time : float
        Seconds.
    message : str
    """

    gamma: float
    controller: MJLSControllerMatrices | None
    closed_loop_gamma: float
    verified: bool
    status: str
    gamma_lmi: float = float("inf")
    solver: str = ""
    solver_status: str = ""
    method: str = ""
    stabilizability_margins: tuple = (float("nan"), float("nan"))
    scaling: np.ndarray | None = None
    solves: int = 0
    wall_time: float = 0.0
    message: str = ""


def _active(plant):
    idx = [i for i in range(plant.n_modes) if plant.P[i] > 0]
    modes = plant.modes()
    return idx, [modes[i] for i in idx], [float(plant.P[i]) for i in idx]


def _infeasible(margins, tol):
    return min(margins) < -tol


def hinf_synthesis(plant: GeneralizedPlant, *, gamma_tol: float = 1e-4, solver: str = "CLARABEL",
                   fallback_solver: str | None = "SCS", method: str = "auto",
                   verify: bool = True, hinf_method: str = "auto",
                   warm_start: SynthesisResult | None = None,
                   margin_tol: float = 1e-8, time_limit: float | None = None) -> SynthesisResult:
    """Optimal mode-dependent H∞ controller of Eq 5.10 by Theorem 5.4.

    Parameters
    ----------
    plant : GeneralizedPlant
        Eq 5.9 plant with i.i.d. modes.
    gamma_tol : float
        Relative accuracy of γ; the controller is rebuilt at γ_lmi·(1 + 2·gamma_tol).
    solver : str
        cvxpy solver for the SDPs (Clarabel by default).
    fallback_solver : str or None
        Secondary solver tried when ``solver`` fails outright (SCS).
    method : {"auto", "minimize", "bisection"}
        "minimize" minimizes γ² directly, re-balancing the coordinates until
        the solver reports an accurate optimum; "bisection" bisects on γ with
        margin-maximizing feasibility problems; "auto" does the first and
        falls back on the second.
    verify : bool
        Close the loop and compare its norm from :func:`mjls.hinf_norm`.
    hinf_method : str
        ``method`` passed to :func:`mjls.hinf_norm`.
    warm_start : SynthesisResult, optional
        A neighbouring result (e.g. the previous p of a sweep) whose scaling
        and γ start the iteration.
    margin_tol : float
        Stabilizability margins below −margin_tol count as infeasible.
    time_limit : float, optional
        Seconds after which no further SDP is started; the result is then
        "numerical_trouble" with a message saying so (a badly conditioned
        plant can otherwise take many minutes, e.g. §5.7.2 with a tiny shift).

    Returns
    -------
    SynthesisResult
    """
    if not isinstance(plant, GeneralizedPlant):
        raise AnalysisError("hinf_synthesis: plant must be a GeneralizedPlant")
    if method not in ("auto", "minimize", "bisection"):
        raise AnalysisError(f"hinf_synthesis: unknown method {method!r}")
    t0 = time.perf_counter()
    try:
        return _synthesize(plant, t0, gamma_tol, solver, fallback_solver, method, verify, hinf_method,
                           warm_start, margin_tol, _lmi.deadline(time_limit))
    except _lmi.TimeLimit:
        return SynthesisResult(np.inf, None, np.inf, False, "numerical_trouble", solver=solver,
                               wall_time=time.perf_counter() - t0,
                               message=f"time limit of {time_limit:g} s reached before Eq 5.13 was solved")


def _synthesize(plant, t0, gamma_tol, solver, fallback_solver, method, verify, hinf_method,
                warm_start, margin_tol, deadline) -> SynthesisResult:
    idx, modes, probs = _active(plant)
    margins = _lmi.stabilizability_margin(modes, probs, solver, deadline=deadline)
    res = dict(gamma=np.inf, controller=None, closed_loop_gamma=np.inf, verified=False, status="infeasible",
               solver=solver, stabilizability_margins=margins, solves=2)

    def done(**fields) -> SynthesisResult:      # the result is built once, never patched afterwards
        return SynthesisResult(**{**res, **fields, "wall_time": time.perf_counter() - t0})

    if _infeasible(margins, margin_tol):
        return done(message=("no mode-dependent controller of the form Eq 5.10 stabilizes the plant: "
                             f"observer margin {margins[0]:.3g}, state-feedback margin {margins[1]:.3g}"))
    solvers = [solver] + ([fallback_solver] if fallback_solver and fallback_solver != solver
                          else [])
    if method == "auto" and warm_start is not None and warm_start.method == "bisection":
        method = "bisection"          # the neighbour's minimization stalled: skip it here
    found = None
    for slv in solvers:
        found = _lmi.optimize_gamma(modes, probs, solver=slv, gamma_tol=gamma_tol, method=method,
                                    start=None if warm_start is None else
                                    (warm_start.scaling, warm_start.gamma_lmi), deadline=deadline)
        res["solves"] += found.solves
        if found.status == "optimal":
            break
    res.update(solver=found.solver, solver_status=found.solver_status, method=found.method)
    if found.status != "optimal":
        return done(status="infeasible" if found.status == "infeasible" and min(margins) < 0
                    else "numerical_trouble", message=found.message)
    res.update(gamma_lmi=found.gamma, scaling=found.T)
    # Rebuild at a slightly larger γ from a well-centred point; widen the
    # back-off if the independent check disagrees.
    for backoff in (2 * gamma_tol, 4 * gamma_tol, 8 * gamma_tol):
        gam_c = found.gamma * (1 + backoff)
        Ac, Bc, Cc, ok, nsol = _lmi.central_controller(modes, probs, found.T, gam_c, solver,
                                                       found.sigma_max, deadline=deadline)
        res["solves"] += nsol
        if not ok:
            continue
        ctrl = _full_controller(plant, idx, Ac, Bc, Cc)
        res.update(gamma=gam_c, controller=ctrl)
        if not verify:
            res.update(status="success", closed_loop_gamma=float("nan"))
            break
        cl, note = _closed_loop_norm(plant, ctrl, hinf_method,
                                     (found.gamma * (1 - 2e-3), gam_c * (1 + 2e-3)))
        res.update(closed_loop_gamma=cl, message=note,
                   verified=bool(np.isfinite(cl) and abs(cl - gam_c) <= 1e-3 * gam_c))
        if res["verified"]:
            res["status"] = "success"
            break
    else:
        res["status"] = "numerical_trouble"
    if res["controller"] is None:
        res["message"] = "the LMI optimum was found but no well-conditioned controller rebuilt"
    elif verify and not res["verified"]:
        res.update(status="numerical_trouble",
                   message=(f"closed-loop check failed: hinf_norm = {res['closed_loop_gamma']:.6g}, "
                            f"LMI γ = {res['gamma']:.6g}"))
    return done()


def _closed_loop_norm(plant, ctrl, hinf_method, bracket):
    """‖closed loop‖∞ by hinf_norm (the independent check), with a note when not certified to tol.

    For a ``numerical_trouble`` answer the certified upper end of its
    bracket is used (what a performance check needs; ``inf`` if none), and
    the note says so.
    """
    import warnings

    from .hinf import HinfWarning, hinf_norm
    cl_sys = plant.close_loop(ctrl)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HinfWarning)
        r = hinf_norm(cl_sys, method=hinf_method, bracket=bracket)
    if r.status in ("success", "not_sms"):
        return float(r), ""
    return float(r.bracket[1]), (f"closed-loop norm not certified to tol ({r.detail.get('reason')}); "
                                 f"its certified upper bound {r.bracket[1]:.6g} is used")


def _full_controller(plant, idx, Ac, Bc, Cc) -> MJLSControllerMatrices:
    """Controller for all modes; a mode of probability 0 never occurs and gets
    a copy of the most probable mode's matrices (B_c zeroed if its
    measurement is empty)."""
    best = idx[int(np.argmax([plant.P[i] for i in idx]))]
    pos = {i: k for k, i in enumerate(idx)}
    A_, B_, C_ = [], [], []
    for i in range(plant.n_modes):
        k = pos.get(i, pos[best])
        A_.append(Ac[k])
        B_.append(Bc[k] if i in pos or np.any(plant.C2[i]) or np.any(plant.D21[i])
                  else np.zeros_like(Bc[k]))
        C_.append(Cc[k])
    return MJLSControllerMatrices(A_, B_, C_, plant.dt)


@dataclass(frozen=True)
class LossSweep:
    """Normalized H∞ curve γ(p)/γ(0) of §5.7 (Fig 5.3, Fig 5.5).

    Attributes
    ----------
    p, gamma, normalized : ndarray
        Loss probabilities, γ(p) (inf where not "success") and γ(p)/γ(0).
    closed_loop_gamma : ndarray
        The independent closed-loop norms.
    verified : ndarray of bool
    status : list of str
    gamma_nominal : float
        γ(0).
    results : list of SynthesisResult
    """

    p: np.ndarray
    gamma: np.ndarray
    normalized: np.ndarray
    closed_loop_gamma: np.ndarray
    verified: np.ndarray
    status: list
    gamma_nominal: float
    results: list = field(repr=False, default_factory=list)


def synthesize_job(job):
    """``hinf_synthesis(plant, **kw)`` for ``job = (plant, kw)`` (picklable, for executors).

    Parameters
    ----------
    job : tuple
        ``(GeneralizedPlant, dict of hinf_synthesis keywords)``.

    Returns
    -------
    SynthesisResult
    """
    plant, kw = job
    return hinf_synthesis(plant, **kw)


def synthesis_chunk(points, kw, on_row) -> list:
    """One piece of a synthesis sweep (a chunk of :func:`meshflight.solvers.sweep.run`).

    Parameters
    ----------
    points : list of (float, GeneralizedPlant)
        Loss probabilities with their plants, solved in this order, each
        warm-started from the previous success.
    kw : dict
        Keywords of :func:`hinf_synthesis`.
    on_row : callable
        Called with each ``(p, SynthesisResult)``.

    Returns
    -------
    list of (float, SynthesisResult)
    """
    rows, warm = [], None
    for p, plant in points:
        r = hinf_synthesis(plant, warm_start=warm, **kw)
        rows.append((p, r))
        if r.status == "success":
            warm = r
        on_row(rows[-1])
    return rows


def loss_sweep(build_plant: Callable[[float], GeneralizedPlant], ps: Sequence[float], *,
               executor=None, progress=None, **synthesis_kw) -> LossSweep:
    """Synthesize at each loss probability p and normalize by γ(p = 0).

    The points go through the sweep engine (:func:`meshflight.solvers.sweep.run`,
    ``piece=None``): serially (``executor=None``) in increasing p, each
    warm-started from the previous feasible one; on an executor ("processes",
    an int, a ``concurrent.futures.Executor`` or a ``dask.distributed.Client``,
    see :func:`meshflight.solvers.sweep.map_jobs`) one cold point per job.
    γ(0) is computed if 0 is not among ``ps``.

    Parameters
    ----------
    build_plant : callable
        ``build_plant(p)`` returns the :class:`GeneralizedPlant` at loss probability p.
    ps : sequence of float
        Loss probabilities.
    executor : optional
        Where the points run (see above).
    progress : callable, optional
        ``progress(done, total, (p, result))`` (see :func:`meshflight.solvers.sweep.run`).
    **synthesis_kw
        Passed to :func:`hinf_synthesis`.

    Returns
    -------
    LossSweep

    Raises
    ------
    SolverError
        The nominal synthesis at p = 0 fails.
    """
    from .sweep import run
    ps = np.asarray(ps, dtype=float)
    order = np.argsort(ps)
    points = [(float(ps[k]), build_plant(float(ps[k]))) for k in order]
    done = run(synthesis_chunk, points, synthesis_kw, executor=executor, progress=progress, piece=None)
    results = [None] * ps.size
    for k, (_, r) in zip(order, done):
        results[k] = r
    zero = np.flatnonzero(ps == 0.0)
    if zero.size and results[zero[0]].status == "success":
        g0 = results[zero[0]].gamma
    else:
        r0 = hinf_synthesis(build_plant(0.0), **synthesis_kw)
        if r0.status != "success":
            raise SolverError(f"loss_sweep: nominal synthesis at p = 0 failed ({r0.message})",
                              status=r0.status)
        g0 = r0.gamma
    gam = np.array([r.gamma if r.status == "success" else np.inf for r in results])
    return LossSweep(ps, gam, gam / g0, np.array([r.closed_loop_gamma for r in results]),
                     np.array([r.verified for r in results]), [r.status for r in results],
                     g0, results)


def critical_loss_probability(build_plant: Callable[[float], GeneralizedPlant], lo: float = 0.0,
                              hi: float = 1.0, tol: float = 1e-5, *,
                              solver: str = "CLARABEL") -> float:
    """Loss probability p* above which Eq 5.13 is infeasible for every γ.

    Bisects on the sign of the stabilizability margin (the γ → ∞ limit of
    Eq 5.13, see :func:`_synthesis_lmi.stabilizability_margin`), which is a
    well-posed SDP even at p*, unlike Eq 5.13 itself whose γ blows up there.
    ``lo`` must be feasible and ``hi`` infeasible; ``tol`` is absolute in p.

    Parameters
    ----------
    build_plant : callable
        ``build_plant(p)`` returns the :class:`GeneralizedPlant` at loss probability p.
    lo, hi : float
        A feasible and an infeasible loss probability.
    tol : float
        Absolute tolerance in p.
    solver : str
        cvxpy solver of the SDPs.

    Returns
    -------
    float

    Raises
    ------
    AnalysisError
        ``lo`` is infeasible or ``hi`` feasible.
    SolverError
        An SDP failed.
    """
    def margin(p):
        _, modes, probs = _active(build_plant(p))
        return min(_lmi.stabilizability_margin(modes, probs, solver))

    m_lo, m_hi = margin(lo), margin(hi)
    if not np.isfinite(m_lo) or not np.isfinite(m_hi):
        raise SolverError("critical_loss_probability: the stabilizability SDP failed at a bracket end")
    if m_lo <= 0:
        raise AnalysisError(f"critical_loss_probability: p = {lo} is already infeasible")
    if m_hi > 0:
        raise AnalysisError(f"critical_loss_probability: p = {hi} is still feasible")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        m = margin(mid)
        if not np.isfinite(m):
            raise SolverError(f"critical_loss_probability: SDP failed at p = {mid}")
        lo, hi = (mid, hi) if m > 0 else (lo, mid)
    return 0.5 * (lo + hi)
