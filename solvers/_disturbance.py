"""Disturbance propagation in strings (§2.5: T_de, Eq 2.25) and the design procedure of §3.5.

Part of :mod:`meshflight.solvers.stability`, which re-exports these names.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshflight.components.errors import AnalysisError

from ._freqresp import frequency_response
from ._formation_loop import OMEGA, _formation, _leader_split, _model, _refine_peak, closed_loop_poles


def rebuild_string(diagram, followers: int):
    """The same string pattern with ``followers`` followers (``pattern.followers`` changed).

    Goes through the pattern's generator (:func:`meshflight.topologies.rebuild.rebuild`)
    with the document the loader recorded (``diagram.origin``), so the ``--set``
    overrides of the user are kept (vehicle, controllers, leader, every
    ``pattern.*`` key) and no file is read.

    Parameters
    ----------
    diagram : Diagram
        Loaded from a string ``[pattern]`` topology.
    followers : int
        N of the rebuilt string.

    Returns
    -------
    Diagram

    Raises
    ------
    AnalysisError
        The diagram is not a string pattern.
    """
    from meshflight.topologies.rebuild import rebuild
    f = _formation(diagram)
    if f.kind != "string" or not f.pattern or getattr(diagram, "origin", None) is None:
        raise AnalysisError("disturbance-to-error gains for several N need a string [pattern] topology",
                            file=diagram.source)
    return rebuild(diagram, followers=int(followers))


def disturbance_to_error(diagram, omega=None, Ns=(1, 2, 5, 10), strict: bool = True) -> dict:
    """σ̄(T_de(jω)) for strings of N followers (Figs 2.10, 2.12; Eqs 2.22–2.23, 2.27).

    T_de maps every follower's input disturbance d_i (Eq 2.18) to every
    spacing error e_i.  The leader's states, not reached by d, are left out
    so T_de(0) can be evaluated (DC gains of Theorem 2.3).

    Parameters
    ----------
    diagram : Diagram
        A string pattern topology (rebuilt with each N, :func:`rebuild_string`).
    omega : array_like, optional
        Frequency grid (rad/s), default :data:`OMEGA`.
    Ns : sequence of int
        Numbers of followers.
    strict : bool
        Raise :class:`AnalysisError` for an unstable N (default).  Otherwise
        the frequency response is still evaluated on the jω axis — as the
        transfer-function computation of Eq 2.27 does, blind to stability —
        and ``"stable"``/``"unstable_poles"`` say what it means.

    Returns
    -------
    dict
        ``{"omega": grid, "N": {N: {"sigma": σ̄ on the grid, "peak", "peak_omega", "dc", "dc_omega",
        "stable", "unstable_poles"}}}``.
    """
    omega = OMEGA if omega is None else np.asarray(omega, float)
    out = {"omega": omega, "N": {}}
    for N in Ns:
        d = rebuild_string(diagram, N)
        f = d.formation
        m, (A, B, C, D), dt = _model(d, [fo["disturbance"] for fo in f.followers],
                                     [fo["spacing_error"] for fo in f.followers])
        bad = closed_loop_poles(d, strict=strict)
        bad = np.zeros(0) if strict else bad
        L, F = _leader_split(m, f.leader["name"])
        if L.size and np.allclose(B[L], 0) and np.allclose(A[np.ix_(L, F)], 0):
            A, B, C = A[np.ix_(F, F)], B[F], C[:, F]
        G = frequency_response(A, B, C, D, omega, dt)
        sig = np.linalg.svd(G, compute_uv=False)[:, 0]

        def smax(w, A=A, B=B, C=C, D=D, dt=dt):
            return float(np.linalg.svd(frequency_response(A, B, C, D, [w], dt)[0], compute_uv=False)[0])
        w_pk, pk = _refine_peak(smax, omega, sig)
        # DC gain (Theorem 2.3): at s = 0 unless a conserved mode makes A singular (then 1e-6 rad/s)
        w_dc = 0.0 if np.min(np.abs(np.linalg.eigvals(A) - (1.0 if dt else 0.0))) > 1e-9 else 1e-6
        dc = smax(w_dc)
        if dc >= pk:
            w_pk, pk = w_dc, dc
        out["N"][N] = {"sigma": sig, "peak": pk, "peak_omega": w_pk, "dc": dc, "dc_omega": w_dc,
                       "stable": not bad.size, "unstable_poles": [[float(z.real), float(z.imag)] for z in bad]}
    return out


def uniform_bound(T_abs, SH_abs, T_norm: float | None = None,
                  SH_norm: float | None = None) -> tuple[np.ndarray, float | None]:
    """Eq 2.25: σ̄(T_de(jω)) ≤ |S_lp H|(1 + (1 + |T_lp|)/(1 − |T_lp|)) for every N, where |T_lp| < 1.

    Parameters
    ----------
    T_abs : ndarray
        |T_lp(jω)| on a grid.
    SH_abs : ndarray
        |S_lp(jω) H(jω)| on the same grid (σ̄ of T_de for N = 1).
    T_norm, SH_norm : float, optional
        ‖T_lp‖∞ and ‖S_lp H‖∞ if known more precisely than the grid maxima
        (refined peaks, the DC value).

    Returns
    -------
    bound : ndarray
        The frequency-wise bound (inf where |T_lp| ≥ 1).
    uniform : float or None
        ‖S_lp H‖∞ (1 + (1 + ‖T_lp‖∞)/(1 − ‖T_lp‖∞)), None when ‖T_lp‖∞ ≥ 1.
    """
    T_abs, SH_abs = np.asarray(T_abs, float), np.asarray(SH_abs, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        b = np.where(T_abs < 1, SH_abs * (1 + (1 + T_abs) / (1 - T_abs)), np.inf)
    tn = float(np.max(T_abs)) if T_norm is None else float(T_norm)
    sh = float(np.max(SH_abs)) if SH_norm is None else float(SH_norm)
    uni = float(sh * (1 + (1 + tn) / (1 - tn))) if tn < 1 else None
    return b, uni


# -- design (§3.5) ---------------------------------------------------------------------------------
@dataclass
class LambdaDesign:
    """Result of :func:`design_lambda`: λ, K_p = λK, K_l = (1−λ)K and the predicted ‖T_lp‖∞ = λ‖T_o‖∞.

    Attributes
    ----------
    lam : float
        λ of Eq 3.17.
    Kp, Kl : control.TransferFunction
        The predecessor and leader controllers λK and (1 − λ)K.
    To_norm, Tlp_norm : float
        ‖T_o‖∞ and the predicted ‖T_lp‖∞ = λ‖T_o‖∞.
    """

    lam: float
    Kp: object
    Kl: object
    To_norm: float
    Tlp_norm: float


def design_lambda(K, To_norm: float, margin: float = 0.9) -> LambdaDesign:
    """The formation design procedure of §3.5.

    Step 2 picks λ < 1/‖T_o‖∞ (here λ = margin/‖T_o‖∞, capped at 1);
    step 3 uses Eq 3.17 with K_p = λK and K_l = (1−λ)K, so that
    T_lp = [I + H(K_p + K_l)]⁻¹ H K_p = λ T_o and ‖T_lp‖∞ = λ‖T_o‖∞ < 1.

    Parameters
    ----------
    K : control.TransferFunction, (num, den) or float
        The single-vehicle controller of step 1 (per channel).
    To_norm : float
        ‖T_o‖∞ = peak σ̄(T_o(jω)) of predecessor following with K.
    margin : float
        Fraction of 1/‖T_o‖∞ used, in (0, 1).

    Returns
    -------
    LambdaDesign
    """
    import control as ct
    if not np.isfinite(To_norm) or To_norm <= 0:
        raise AnalysisError(f"‖T_o‖∞ must be a positive number, got {To_norm}")
    if not 0 < margin < 1:
        raise AnalysisError(f"margin must lie in (0, 1), got {margin}")
    if isinstance(K, tuple):
        K = ct.tf(*K)
    elif np.isscalar(K):
        K = ct.tf([float(K)], [1.0])
    lam = min(1.0, margin / To_norm)
    return LambdaDesign(lam, lam * K, (1 - lam) * K, float(To_norm), lam * float(To_norm))
