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

from meshflight.components.errors import MeshflightError, SolverError
from . import _synthesis_lmi as _lmi

__all__ = ["GeneralizedPlant", "MJLSControllerMatrices", "SynthesisResult", "LossSweep",
           "hinf_synthesis", "loss_sweep", "critical_loss_probability"]

_NAMES = ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21")


def _as_modes(name: str, value, n_modes: int) -> list[np.ndarray]:
    if isinstance(value, (list, tuple)):
        mats = [np.atleast_2d(np.asarray(v, dtype=float)) for v in value]
        if len(mats) != n_modes:
            raise MeshflightError(
                f"GeneralizedPlant: {name} has {len(mats)} mode matrices but P gives "
                f"probabilities for {n_modes} modes")
    else:
        mats = [np.atleast_2d(np.asarray(value, dtype=float))] * n_modes
    for i, m in enumerate(mats):
        if m.ndim != 2:
            raise MeshflightError(f"GeneralizedPlant: {name} of mode {i} is not a matrix")
        if not np.all(np.isfinite(m)):
            raise MeshflightError(f"GeneralizedPlant: {name} of mode {i} has non-finite entries")
    return mats


def _probabilities(P) -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.ndim == 2:
        if P.shape[0] != P.shape[1]:
            raise MeshflightError(f"GeneralizedPlant: P must be square or a vector, got {P.shape}")
        if not np.allclose(P, P[0][None, :], atol=1e-12):
            raise MeshflightError(
                "GeneralizedPlant: Theorem 5.4 needs i.i.d. jumps (p_ij = p_j), "
                "but the rows of P differ")
        P = P[0]
    if P.ndim != 1 or P.size == 0:
        raise MeshflightError("GeneralizedPlant: P must be a probability vector (p_j per mode)")
    if not np.all(np.isfinite(P)) or np.any(P < 0):
        raise MeshflightError(f"GeneralizedPlant: probabilities must be finite and ≥ 0, got {P}")
    if abs(P.sum() - 1.0) > 1e-9:
        raise MeshflightError(f"GeneralizedPlant: probabilities sum to {P.sum():.12g}, not 1")
    return P


class GeneralizedPlant:
    """Generalized plant of Eq 5.9 with N modes and i.i.d. jumps.

    Parameters
    ----------
    A, B1, B2, C1, D11, D12, C2, D21 : list of array_like or array_like
        Per-mode matrices (one list entry per mode); a single matrix is used
        in every mode.  ``None`` for D11, D12 or D21 means zero.
    P : array_like
        Mode probabilities p_j (length N), or an N×N transition matrix whose
        rows are all equal (Theorem 5.4 covers only p_ij = p_j).
    dt : float
        Sample time in seconds.
    D22 : array_like, optional
        Must be zero (or omitted): Eq 5.9 and Theorem 5.4 assume y does not
        depend on u directly.
    mode_names : sequence of str, optional
        Labels of the modes, e.g. ``("lost", "received")``.
    """

    def __init__(self, A, B1, B2, C1, D11, D12, C2, D21, P, dt, *, D22=None,
                 mode_names: Sequence[str] | None = None):
        self.P = _probabilities(P)
        N = self.P.size
        self.A = _as_modes("A", A, N)
        nx = self.A[0].shape[0]
        self.B1 = _as_modes("B1", B1, N)
        self.B2 = _as_modes("B2", B2, N)
        self.C1 = _as_modes("C1", C1, N)
        self.C2 = _as_modes("C2", C2, N)
        nw, nu = self.B1[0].shape[1], self.B2[0].shape[1]
        nz, ny = self.C1[0].shape[0], self.C2[0].shape[0]
        self.D11 = _as_modes("D11", np.zeros((nz, nw)) if D11 is None else D11, N)
        self.D12 = _as_modes("D12", np.zeros((nz, nu)) if D12 is None else D12, N)
        self.D21 = _as_modes("D21", np.zeros((ny, nw)) if D21 is None else D21, N)
        want = {"A": (nx, nx), "B1": (nx, nw), "B2": (nx, nu), "C1": (nz, nx),
                "D11": (nz, nw), "D12": (nz, nu), "C2": (ny, nx), "D21": (ny, nw)}
        for name, shape in want.items():
            for i, m in enumerate(getattr(self, name)):
                if m.shape != shape:
                    raise MeshflightError(
                        f"GeneralizedPlant: {name} of mode {i} is {m.shape[0]}×{m.shape[1]}, "
                        f"expected {shape[0]}×{shape[1]} (n_x={nx}, n_w={nw}, n_u={nu}, "
                        f"n_z={nz}, n_y={ny})")
        if D22 is not None:
            d22 = [np.asarray(v, dtype=float) for v in
                   (D22 if isinstance(D22, (list, tuple)) else [D22])]
            if any(np.any(d != 0) for d in d22):
                raise MeshflightError(
                    "GeneralizedPlant: D22 ≠ 0 is not covered by Theorem 5.4 (Eq 5.9 has "
                    "y = C2 x + D21 w); absorb the feedthrough into the plant first")
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise MeshflightError(f"GeneralizedPlant: dt must be a positive sample time, got {dt}")
        self.dt = dt
        self.n_modes, self.nx, self.nw, self.nu, self.nz, self.ny = N, nx, nw, nu, nz, ny
        self.mode_names = tuple(mode_names) if mode_names is not None else tuple(
            f"mode{i}" for i in range(N))
        if len(self.mode_names) != N:
            raise MeshflightError("GeneralizedPlant: one mode name per mode, please")

    # -- constructors ---------------------------------------------------
    @classmethod
    def from_lti(cls, A, B1, B2, C1, D11, D12, C2, D21, dt, **kw) -> "GeneralizedPlant":
        """One-mode plant (P = [1]): the standard discrete H∞ problem."""
        return cls(A, B1, B2, C1, D11, D12, C2, D21, [1.0], dt, **kw)

    @classmethod
    def with_measurement_loss(cls, A, B1, B2, C1, D11, D12, C2, D21, p, dt, *,
                              lost_rows=None, **kw) -> "GeneralizedPlant":
        """Bernoulli loss y_c = θ y on the rows ``lost_rows`` of y (all by default).

        Mode 0: packet lost (θ = 0, probability p): those rows of C2 and D21
        are zeroed.  Mode 1: received (probability 1 − p).  Eq 4.1 / 5.20.
        """
        C2 = np.atleast_2d(np.asarray(C2, dtype=float))
        D21 = np.atleast_2d(np.asarray(D21, dtype=float))
        rows = np.arange(C2.shape[0]) if lost_rows is None else np.asarray(lost_rows)
        C2l, D21l = C2.copy(), D21.copy()
        C2l[rows, :] = 0.0
        D21l[rows, :] = 0.0
        return cls(A, B1, B2, C1, D11, D12, [C2l, C2], [D21l, D21], [p, 1.0 - p], dt,
                   mode_names=("lost", "received"), **kw)

    def modes(self) -> list[tuple]:
        """Per-mode tuples (A, B1, B2, C1, D11, D12, C2, D21)."""
        return [tuple(getattr(self, k)[i] for k in _NAMES) for i in range(self.n_modes)]

    def close_loop(self, controller: "MJLSControllerMatrices"):
        """Closed loop of Eq 5.11 with the controller of Eq 5.10, as an MJLS.

        State (x, x_c); A_cl,i = [[A_i, B2_i C_c,i], [B_c,i C2_i, A_c,i]],
        B_cl,i = [B1_i; B_c,i D21_i], C_cl,i = [C1_i, D12_i C_c,i], D_cl,i = D11_i.
        """
        from .mjls import MJLS
        if controller.n_modes != self.n_modes:
            raise MeshflightError(
                f"close_loop: controller has {controller.n_modes} modes, plant {self.n_modes}")
        As, Bs, Cs, Ds = [], [], [], []
        for (A, B1, B2, C1, D11, D12, C2, D21), Ac, Bc, Cc in zip(
                self.modes(), controller.Ac, controller.Bc, controller.Cc):
            if Bc.shape != (Ac.shape[0], self.ny) or Cc.shape != (self.nu, Ac.shape[0]):
                raise MeshflightError("close_loop: controller sizes do not match the plant")
            As.append(np.block([[A, B2 @ Cc], [Bc @ C2, Ac]]))
            Bs.append(np.vstack([B1, Bc @ D21]))
            Cs.append(np.hstack([C1, D12 @ Cc]))
            Ds.append(D11.copy())
        return MJLS(As, Bs, Cs, Ds, self.P.copy(), self.dt)

    def __repr__(self):
        return (f"GeneralizedPlant(N={self.n_modes}, n_x={self.nx}, n_w={self.nw}, "
                f"n_u={self.nu}, n_z={self.nz}, n_y={self.ny}, P={self.P.tolist()}, dt={self.dt})")


@dataclass(frozen=True)
class MJLSControllerMatrices:
    """Mode-dependent controller of Eq 5.10: lists A_c,i, B_c,i, C_c,i."""

    Ac: list
    Bc: list
    Cc: list
    dt: float

    @property
    def n_modes(self) -> int:
        return len(self.Ac)

    @property
    def n_c(self) -> int:
        return self.Ac[0].shape[0]

    def with_input_map(self, M) -> "MJLSControllerMatrices":
        """The same controller reading y through a map: B_c,i ← B_c,i M_i.

        For a controller designed on a measurement y_d = M y (e.g. relative
        coordinates, :data:`~meshflight.solvers.thesis_examples.RELATIVE_INPUT_MAP`)
        that must run where the loop provides y.  ``M`` is one matrix or one per mode.
        """
        Ms = [np.atleast_2d(np.asarray(m, dtype=float)) for m in
              (M if isinstance(M, (list, tuple)) else [M] * self.n_modes)]
        if len(Ms) != self.n_modes:
            raise MeshflightError(f"with_input_map: {len(Ms)} maps for {self.n_modes} modes")
        for i, (b, m) in enumerate(zip(self.Bc, Ms)):
            if m.shape[0] != b.shape[1]:
                raise MeshflightError(f"with_input_map: the map of mode {i} has {m.shape[0]} rows, "
                                      f"the controller reads {b.shape[1]} signals")
        return MJLSControllerMatrices([a.copy() for a in self.Ac], [b @ m for b, m in zip(self.Bc, Ms)],
                                      [c.copy() for c in self.Cc], self.dt)

    def mode(self, i: int):
        """Controller of mode i as a python-control ``StateSpace`` (D_c = 0)."""
        import control as ct
        return ct.ss(self.Ac[i], self.Bc[i], self.Cc[i],
                     np.zeros((self.Cc[i].shape[0], self.Bc[i].shape[1])), self.dt)


@dataclass
class SynthesisResult:
    """Outcome of :func:`hinf_synthesis`.

    ``gamma`` is the level at which the controller was rebuilt (the LMI
    certifies ‖closed loop‖∞ < gamma); ``gamma_lmi`` the LMI optimum, at most
    ``gamma_tol`` below it.  ``verified`` says the independent closed-loop
    norm is within 1e-3·gamma.  ``status``: "success", "infeasible" (no
    controller of the form Eq 5.10 stabilizes: certified by the γ → ∞ limit of
    Eq 5.13) or "numerical_trouble" (the solvers could not decide, or the
    check failed; ``message`` says which).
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
        raise MeshflightError("hinf_synthesis: plant must be a GeneralizedPlant")
    if method not in ("auto", "minimize", "bisection"):
        raise MeshflightError(f"hinf_synthesis: unknown method {method!r}")
    t0 = time.perf_counter()
    token = _lmi.deadline(time_limit)
    try:
        return _synthesize(plant, t0, gamma_tol, solver, fallback_solver, method, verify, hinf_method,
                           warm_start, margin_tol)
    except _lmi.TimeLimit:
        return SynthesisResult(np.inf, None, np.inf, False, "numerical_trouble", solver=solver,
                               wall_time=time.perf_counter() - t0,
                               message=f"time limit of {time_limit:g} s reached before Eq 5.13 was solved")
    finally:
        _lmi._DEADLINE.reset(token)


def _synthesize(plant, t0, gamma_tol, solver, fallback_solver, method, verify, hinf_method,
                warm_start, margin_tol) -> SynthesisResult:
    idx, modes, probs = _active(plant)
    margins = _lmi.stabilizability_margin(modes, probs, solver)
    res = SynthesisResult(np.inf, None, np.inf, False, "infeasible", solver=solver,
                          stabilizability_margins=margins, solves=2)
    if _infeasible(margins, margin_tol):
        res.message = ("no mode-dependent controller of the form Eq 5.10 stabilizes the plant: "
                       f"observer margin {margins[0]:.3g}, state-feedback margin {margins[1]:.3g}")
        res.wall_time = time.perf_counter() - t0
        return res
    solvers = [solver] + ([fallback_solver] if fallback_solver and fallback_solver != solver
                          else [])
    if method == "auto" and warm_start is not None and warm_start.method == "bisection":
        method = "bisection"          # the neighbour's minimization stalled: skip it here
    found = None
    for slv in solvers:
        found = _lmi.optimize_gamma(modes, probs, solver=slv, gamma_tol=gamma_tol, method=method,
                                    start=None if warm_start is None else
                                    (warm_start.scaling, warm_start.gamma_lmi))
        res.solves += found.solves
        if found.status == "optimal":
            break
    res.solver, res.solver_status, res.method = found.solver, found.solver_status, found.method
    if found.status != "optimal":
        res.status = "infeasible" if found.status == "infeasible" and min(margins) < 0 \
            else "numerical_trouble"
        res.message = found.message
        res.wall_time = time.perf_counter() - t0
        return res
    res.gamma_lmi, res.scaling = found.gamma, found.T
    # Rebuild at a slightly larger γ from a well-centred point; widen the
    # back-off if the independent check disagrees.
    for backoff in (2 * gamma_tol, 4 * gamma_tol, 8 * gamma_tol):
        gam_c = found.gamma * (1 + backoff)
        Ac, Bc, Cc, ok, nsol = _lmi.central_controller(modes, probs, found.T, gam_c, solver,
                                                             found.sigma_max)
        res.solves += nsol
        if not ok:
            continue
        ctrl = _full_controller(plant, idx, Ac, Bc, Cc)
        res.gamma, res.controller = gam_c, ctrl
        if not verify:
            res.status, res.closed_loop_gamma = "success", float("nan")
            break
        cl, note = _closed_loop_norm(plant, ctrl, hinf_method,
                                     (found.gamma * (1 - 2e-3), gam_c * (1 + 2e-3)))
        res.closed_loop_gamma = cl
        res.message = note
        res.verified = bool(np.isfinite(cl) and abs(cl - gam_c) <= 1e-3 * gam_c)
        if res.verified:
            res.status = "success"
            break
    else:
        res.status = "numerical_trouble"
    if res.controller is None:
        res.message = "the LMI optimum was found but no well-conditioned controller rebuilt"
    elif verify and not res.verified:
        res.status = "numerical_trouble"
        res.message = (f"closed-loop check failed: hinf_norm = {res.closed_loop_gamma:.6g}, "
                       f"LMI γ = {res.gamma:.6g}")
    res.wall_time = time.perf_counter() - t0
    return res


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


@dataclass
class LossSweep:
    """Normalized H∞ curve γ(p)/γ(0) of §5.7 (Fig 5.3, Fig 5.5)."""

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
    """
    def margin(p):
        _, modes, probs = _active(build_plant(p))
        return min(_lmi.stabilizability_margin(modes, probs, solver))

    m_lo, m_hi = margin(lo), margin(hi)
    if not np.isfinite(m_lo) or not np.isfinite(m_hi):
        raise SolverError("critical_loss_probability: the stabilizability SDP failed at a bracket end")
    if m_lo <= 0:
        raise MeshflightError(f"critical_loss_probability: p = {lo} is already infeasible")
    if m_hi > 0:
        raise MeshflightError(f"critical_loss_probability: p = {hi} is still feasible")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        m = margin(mid)
        if not np.isfinite(m):
            raise SolverError(f"critical_loss_probability: SDP failed at p = {mid}")
        lo, hi = (mid, hi) if m > 0 else (lo, mid)
    return 0.5 * (lo + hi)
