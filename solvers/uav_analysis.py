"""Analyses of the thesis' Chapter 6 on a linearized UAV formation diagram.

* :func:`sensed_complementary_sensitivity` and :func:`mesh_propagation` — T_o of
  §6.3 from the linearized diagram: the map from a predecessor's position
  p = [y x z ψ] to the follower's, and the peaks of σ̄(T_o) and ρ[T_o] of
  Fig 6.5 (mesh stability, §3.4–3.5: the design needs λ < 1/‖T_o‖∞).
* :func:`loss_curve` — the normalized H∞ performance against the loss
  probability of the leader broadcast (Fig 6.9), a Riccati sweep warm
  started from extrapolated neighbours; :func:`crossover` — the p above
  which leader information hurts (γ(p) > γ(1)).
* :func:`second_moments` — E z(k)² of an MJLS under a deterministic input
  (mean and second-moment recursions), to compare with Monte Carlo runs of
  the lossy co-simulation.
"""
from __future__ import annotations

import math
import warnings
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize_scalar

from meshflight.components.errors import AnalysisError

from .linearize import linearize


@dataclass
class FrequencyResponse:
    """T(jω) of a linearized diagram, continuous (``dt = 0``) or sampled (z = e^{jωh}).

    Attributes
    ----------
    A, B, C, D : ndarray
        State space of the map from the predecessor's sensed 8-vector
        m = [p; ṗ] to the follower's p (Hessenberg form of A).
    dt : float
        0 for the continuous design model, else the sample time h.
    follower, ahead : str
        Vehicle names.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    follower: str
    ahead: str

    @property
    def nyquist(self) -> float:
        """π/h for a sampled model, inf for a continuous one (rad/s)."""
        return math.pi / self.dt if self.dt else math.inf

    def __call__(self, omega) -> np.ndarray:
        """T_o at ω (rad/s): G(s)[I; sI] with s = jω, G(e^{jωh})[I; jωI] when sampled.

        The predecessor moves as p(t) = P e^{jωt}, so its measured velocity
        is ṗ = jω p (the derivative terms of Eq 6.4 are realised from
        measured velocities).  ``omega`` may be an array; the result then
        has shape (len(omega), 4, 4).
        """
        w = np.atleast_1d(np.asarray(omega, float))
        s = 1j * w
        z = np.exp(s * self.dt) if self.dt else s
        n = self.A.shape[0]
        M = z[:, None, None] * np.eye(n) - self.A[None]
        G = self.C[None] @ np.linalg.solve(M, np.broadcast_to(self.B, (len(w),) + self.B.shape)) + self.D[None]
        k = G.shape[2] // 2
        T = G[:, :, :k] + s[:, None, None] * G[:, :, k:]
        return T if np.ndim(omega) else T[0]


def sensed_complementary_sensitivity(diagram, follower: str = "v_1_2", ahead: str | None = None, *,
                                     sampled: bool = False, mode: str | int = "received") -> FrequencyResponse:
    """T_o of §6.3 from the linearized diagram: predecessor position → follower position, through the sensor.

    The UAV form: the follower senses its predecessor's state [p; ṗ], so T_o
    is evaluated as G [I; sI] on a frequency grid.  For vehicles that read
    positions directly (strings, the meshes of Chapter 3) the minimal
    realization of T is :func:`meshflight.solvers.stability.complementary_sensitivity`.

    The predecessor's sensed signal ``AHEAD.measurement`` ([p; ṗ], §6.4) is
    replaced by an exogenous input and the follower's ``pose`` p taken as
    the output (Fig 6.2); T_o = G [I; sI].  For a follower whose only
    vehicle ahead is the leader (v_1_2 in Eq 6.5) this is
    T_o(s) = [I + H_stab K]⁻¹ H_stab K; in the leader-following mesh
    (Eq 6.6) with a follower farther away it is T_lp = λ T_o.

    Parameters
    ----------
    diagram : Diagram
        A UAV mesh (patterns ``uav_mesh_predecessor`` / ``uav_mesh_leader``).
    follower, ahead : str
        Vehicle names; ``ahead`` defaults to the follower's first vehicle ahead.
    sampled : bool
        False (default): the continuous design model of the thesis (Fig 6.5),
        the sampled controller read as its continuous static gain, T_o(jω).
        True: the sampled-data model at the communication step (ZOH),
        evaluated at z = e^{jωh}.
    mode : "received", "lost" or int
        Channel mode when the diagram has a channel.

    Returns
    -------
    FrequencyResponse
    """
    d = diagram.build()
    if ahead is None:
        f = next((f for f in d.formation.followers if f["name"] == follower), None)
        if f is None or not f.get("ahead"):
            raise AnalysisError(f"sensed_complementary_sensitivity: {follower!r} is not a follower of the formation",
                                file=d.source, block=follower)
        ahead = f["ahead"][0]
    m = linearize(d, inputs=[f"{ahead}.measurement"], outputs=[f"{follower}.pose"], discrete=sampled,
                  reduce=False)
    if isinstance(mode, str):
        k = _joint_mode(m, mode)
    else:
        k = int(mode)
    H, Q = sla.hessenberg(m.A[k], calc_q=True)
    return FrequencyResponse(H, Q.T @ m.B[k], m.C[k] @ Q, m.D[k], float(m.dt or 0.0), follower, ahead)


def _peak(f: Callable[[np.ndarray], np.ndarray], lo: float, hi: float, n: int = 1500) -> tuple[float, float]:
    """Maximum of a vectorized f over [lo, hi]: log grid, then a bounded scalar refinement."""
    ws = np.logspace(math.log10(lo), math.log10(hi), n)
    vals = f(ws)
    i = int(np.argmax(vals))
    a, b = ws[max(i - 1, 0)], ws[min(i + 1, n - 1)]
    if b > a:
        r = minimize_scalar(lambda w: -float(f(np.array([w]))[0]), bounds=(a, b), method="bounded",
                            options={"xatol": 1e-7 * b})
        if -r.fun > vals[i]:
            return float(-r.fun), float(r.x)
    return float(vals[i]), float(ws[i])


def mesh_propagation(diagram, follower: str = "v_1_2", ahead: str | None = None, *, sampled: bool = False,
                     omega_range: tuple[float, float] = (1e-3, 1e2)) -> dict:
    """Peaks of σ̄(T_o(jω)) and ρ[T_o(jω)] (Fig 6.5) and the ρ-peak eigenvector.

    σ̄ is the worst amplification from one vehicle to its neighbour, ρ the
    geometric amplification across a large mesh (Theorem 3.1); λ < 1/‖T_o‖∞
    makes the leader-following design of §3.5 mesh stable.

    Returns
    -------
    dict
        ``sigma_peak``, ``sigma_omega``, ``rho_peak``, ``rho_omega``,
        ``rho_vector`` (unit eigenvector, largest component real positive,
        as ``[[re, im], ...]``), ``lambda_bound`` = 1/σ̄ peak, ``dc_gain``
        σ̄(T_o(0)), ``sampled``, ``dt``, ``follower``, ``ahead``.
    """
    T = sensed_complementary_sensitivity(diagram, follower, ahead, sampled=sampled)
    hi = min(omega_range[1], 0.999 * T.nyquist)
    sig = lambda w: np.linalg.svd(T(w), compute_uv=False)[:, 0]
    rho = lambda w: np.max(np.abs(np.linalg.eigvals(T(w))), axis=1)
    s_pk, s_w = _peak(sig, omega_range[0], hi)
    r_pk, r_w = _peak(rho, omega_range[0], hi)
    ev, V = np.linalg.eig(T(r_w))
    v = V[:, int(np.argmax(np.abs(ev)))]
    j = int(np.argmax(np.abs(v)))
    v = v * (abs(v[j]) / v[j]) / np.linalg.norm(v)
    return {"sigma_peak": s_pk, "sigma_omega": s_w, "rho_peak": r_pk, "rho_omega": r_w,
            "rho_vector": [[float(c.real), float(c.imag)] for c in v], "lambda_bound": 1.0 / s_pk,
            "dc_gain": float(sig(np.array([omega_range[0] * 1e-3]))[0]), "sampled": bool(sampled), "dt": T.dt,
            "follower": T.follower, "ahead": T.ahead}


# ---------------------------------------------------------------------------
# H∞ against the loss probability (Fig 6.9)
def _joint_mode(m, which: str) -> int:
    """The mode with every channel ``"received"`` (undisturbed) or ``"lost"``, as the channels define them."""
    from .mjls_provenance import joint_mode
    if which not in ("received", "lost"):
        raise AnalysisError(f"mode must be \"received\", \"lost\" or a mode index, got {which!r}",
                            file=getattr(m, "source", None))
    if m.n_modes == 1:
        return 0
    if not m.channel_info:
        raise AnalysisError(f"a model of {m.n_modes} modes without channel descriptions: which mode is "
                            f"{which!r} is not known", file=getattr(m, "source", None))
    return joint_mode(m.channel_info, "nominal" if which == "received" else "lost")


def reference_norms(m) -> dict:
    """Single-mode H∞ norms at p = 0 and p = 1 with slycot AB13DD (the 'X' marks of Fig 6.9)."""
    import control as ct
    k_rx, k_lost = _joint_mode(m, "received"), _joint_mode(m, "lost")
    out = {}
    for key, k in (("p0", k_rx), ("p1", k_lost)):
        t0 = time.perf_counter()
        out[key] = float(ct.norm(m.mode(k), p="inf"))
        out[key + "_seconds"] = time.perf_counter() - t0
    return out


def _curve_chunk(ps, context, on_row) -> list[dict]:
    """One piece of :func:`loss_curve`: serial H∞ points of an i.i.d. two-mode MJLS (mode 0 = lost,
    1 = received), each warm-started by :func:`~meshflight.solvers.sweep._bracket_hint`."""
    from meshflight.components.channels import BernoulliChannel
    from .hinf import HinfWarning
    from .mjls import MJLS, hinf_norm
    from .sweep import _bracket_hint
    mats, tol, method = context
    A, B, C, D, dt = mats
    rows: list[dict] = []
    hints: dict = {}             # the certificate's hints from the previous point of this piece
    for p in ps:
        mp = MJLS(A, B, C, D, BernoulliChannel.initial({"p": p}), dt)     # the channel's i.i.d. row
        kw = _bracket_hint(rows, p, tol)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HinfWarning)     # the row's status and bracket carry it
            info = hinf_norm(mp, method=method, tol=tol, hints=hints, **kw)
        hints = info.detail.get("hints", {})
        row = {"p": float(p), "gamma": float(info.gamma), "tests": int(info.iterations), "status": info.status,
               "bracket": list(info.bracket), "method": info.method, "seconds": time.perf_counter() - t0,
               "states": mp.n_states}
        rows.append(row)
        on_row(row)
    return rows


def loss_curve(m, ps: Sequence[float], *, tol: float = 1e-3, method: str = "riccati", workers: int = 1,
               progress: Callable[[int, int, dict], None] | None = None, executor=None) -> list[dict]:
    """H∞ norm γ(p) of the lossy formation at each loss probability (Fig 6.9).

    The diagram is linearized once (:func:`meshflight.linearize`); only the
    mode probabilities depend on p.  The points go through the sweep engine
    (:func:`meshflight.solvers.sweep.run`): contiguous pieces that depend on
    the points only, each swept with warm starts —
    :func:`~meshflight.solvers.mjls.hinf_norm` gets a bracket extrapolated
    from the previous points (log-quadratic), which the search tests but
    never trusts — so every executor gives the same rows, bit for bit.

    Parameters
    ----------
    m : MJLS
        Two modes, i.i.d., mode 0 = leader packet lost, 1 = received (one
        Bernoulli channel, as the linearizer orders them).
    ps : sequence of float
        Loss probabilities of the leader broadcast.
    tol : float
        Relative tolerance of each γ.
    method : {"riccati", "lmi", "auto"}
        H∞ method of :func:`~meshflight.solvers.mjls.hinf_norm`.
    workers : int
        Local processes when ``executor`` is not given (1: serial).  The
        Riccati kernels are single-threaded, so two processes use two cores.
    progress : callable, optional
        ``progress(k, n, row)`` after each point (serial) or each piece (parallel).
    executor : optional
        Any executor of :func:`~meshflight.solvers.sweep.map_jobs` (overrides ``workers``).

    Returns
    -------
    list of dict
        ``{"p", "gamma", "normalized" (γ/γ(p=0)), "tests", "seconds", "status", "bracket", "method",
        "states"}``.
    """
    from .sweep import _pieces, run
    if m.n_modes != 2 or not m.is_iid:
        raise AnalysisError("loss_curve: needs the two-mode i.i.d. MJLS of one Bernoulli channel")
    ps = [float(p) for p in ps]
    mats = (list(m.A), list(m.B), list(m.C), list(m.D), m.dt)
    if executor is None:
        n = max(1, min(int(workers), len(_pieces(ps))))
        executor = n if n > 1 else None
    rows = run(_curve_chunk, ps, (mats, tol, method), executor=executor, progress=progress)
    g0 = next((r["gamma"] for r in rows if r["p"] == 0.0), None)
    for r in rows:
        r["normalized"] = r["gamma"] / g0 if g0 and math.isfinite(r["gamma"]) else math.inf
    return rows


def crossover(rows: list[dict]) -> float | None:
    """Smallest p at which γ(p) rises above γ(1) (linear interpolation), or None.

    Above it the formation does worse with the lossy leader information
    than with none (Fig 6.9's dashed line).  The crossing itself is
    :func:`meshflight.solvers.sweep.crossover` of γ at the level γ(1).

    Parameters
    ----------
    rows : list of dict
        From :func:`loss_curve`, in increasing p, with a row at p = 1.

    Returns
    -------
    float or None
    """
    from .sweep import crossover as _crossing
    last = next((r for r in rows if r["p"] == 1.0), None)
    if last is None or not math.isfinite(last["gamma"]):
        return None
    k = next((i for i, r in enumerate(rows) if r["p"] >= 1.0), len(rows))
    return _crossing(rows[:k], last["gamma"], key="gamma")


def second_moments(m, w: np.ndarray, steps: int, outputs: Sequence[int] | None = None) -> np.ndarray:
    """E z_i(k)² for k = 0..steps of an i.i.d. MJLS from x(0) = 0 with a deterministic input w(k).

    Mean μ(k) = E x(k) and second moment X(k) = E x(k)x(k)ᵀ obey (θ(k)
    independent of x(k), Pr θ = j is p_j):
    μ⁺ = Σ p_j (A_j μ + B_j w), X⁺ = Σ p_j (A_j X A_jᵀ + A_j μ wᵀB_jᵀ + B_j w μᵀA_jᵀ + B_j w wᵀB_jᵀ),
    and E z zᵀ = Σ p_j (C_j X C_jᵀ + C_j μ wᵀD_jᵀ + D_j w μᵀC_jᵀ + D_j w wᵀD_jᵀ).

    Parameters
    ----------
    w : ndarray, shape (steps + 1, n_inputs) or (n_inputs,)
        The input (a constant if one-dimensional).
    outputs : sequence of int, optional
        Rows of z to return (default all).

    Returns
    -------
    ndarray, shape (steps + 1, len(outputs))
    """
    if not m.is_iid:
        raise AnalysisError("second_moments: i.i.d. modes only")
    p = m.P[0]
    W = np.broadcast_to(np.asarray(w, float), (steps + 1, m.n_inputs)) if np.ndim(w) == 1 else np.asarray(w, float)
    rows = list(range(m.n_outputs)) if outputs is None else list(outputs)
    n = m.n_states
    mu, X = np.zeros(n), np.zeros((n, n))
    out = np.zeros((steps + 1, len(rows)))
    act = [j for j in range(m.n_modes) if p[j] > 0]
    for k in range(steps + 1):
        wk = W[k]
        ez = np.zeros(len(rows))
        for j in act:
            C, D = m.C[j][rows], m.D[j][rows]
            Cmu, Dw = C @ mu, D @ wk
            ez += p[j] * (np.einsum("ij,jk,ik->i", C, X, C) + 2 * Cmu * Dw + Dw ** 2)
        out[k] = ez
        if k == steps:
            break
        mu_n, X_n = np.zeros(n), np.zeros((n, n))
        for j in act:
            A, Bw = m.A[j], m.B[j] @ wk
            Amu = A @ mu
            mu_n += p[j] * (Amu + Bw)
            X_n += p[j] * (A @ X @ A.T + np.outer(Amu, Bw) + np.outer(Bw, Amu) + np.outer(Bw, Bw))
        mu, X = mu_n, X_n
    return out
