"""The certificate types of a certified H∞ bracket and the matrices both checks read (:mod:`._hinf_certificate`)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["EPS", "ROUNDING", "UpperCertificate", "LowerCertificate", "HinfCertificate"]

EPS = np.finfo(float).eps
ROUNDING = 100.0          # the check's margin, in units of ε·size·scale


@dataclass(frozen=True)
class UpperCertificate:
    """‖S‖∞ < ``gamma`` (strict Theorem 5.3 inequality).

    Attributes
    ----------
    gamma : float
    G : tuple of ndarray
        One matrix for i.i.d. modes, else one per mode.
    eps : float
        The relative ε of the weight ε·s·I added to make the inequality strict.
    min_eig : float
        Smallest eigenvalue of the diagonally scaled Λ_i and G_i (the worst one).
    threshold : float
        The scaled rounding bound that eigenvalue must exceed.
    passed : bool
    kind : str
        ``"lmi"`` (G_i and the Theorem 5.3 inequality) or ``"pencil"`` (one
        mode: no eigenvalue of the symplectic pencil of γ²I − G~G on the
        unit circle; ``min_eig`` is then the smallest distance ||z| − 1|).
    """
    gamma: float
    G: tuple = field(repr=False)
    eps: float
    min_eig: float
    threshold: float
    passed: bool
    kind: str = "lmi"


@dataclass(frozen=True)
class LowerCertificate:
    """‖S‖∞ ≥ ``gamma``: the disturbance w(0) = ``w0``, then w(k) = K x(k) (or a sinusoid, see ``kind``).

    Attributes
    ----------
    gamma : float
        √((E‖z‖² − error)/(E‖w‖² + error)), the certified gain of the disturbance.
    K : tuple of ndarray
        The policy: one gain (i.i.d.; w(k) may not depend on θ(k)) or one per mode.
    w0 : ndarray
        The first disturbance sample (unit norm).
    mode : int or None
        The initial mode θ(0) for general P; None for i.i.d. (θ(0) ~ p).
    energy_z, energy_w : float
        E Σ‖z(k)‖² and Σ E‖w(k)‖² of that disturbance.
    error : float
        Bound on the rounding error of either energy.
    passed : bool
        The closed loop under K is SMS and the bound is positive.
    schedule : tuple
        Gains used before K (w(1) uses the last entry, …, see :func:`check_lower`).
    amplification : float
        λmax of (I − L_K)⁻¹(I): about 1/(1 − ρ) of the tail's closed loop, the
        number of steps a disturbance needs to build up its energy.
    kind : str
        ``"policy"`` (the above), ``"frequency"`` (one mode: a sinusoid at
        ω = ``w0[0]``) or ``"sinusoid"`` (i.i.d. modes: w(k) = Re(a e^{iωk})
        with a = ``w0`` and ω = ``frequency``, :mod:`._hinf_sinusoid`).
    frequency : float
        ω of a ``"sinusoid"`` witness.
    """
    gamma: float
    K: tuple = field(repr=False)
    w0: np.ndarray = field(repr=False)
    mode: int | None
    energy_z: float
    energy_w: float
    error: float
    passed: bool
    schedule: tuple = field(default=(), repr=False)
    amplification: float = math.nan
    kind: str = "policy"
    frequency: float = math.nan


@dataclass(frozen=True)
class HinfCertificate:
    """Both sides of an H∞ answer; either may be None when not obtained."""
    upper: UpperCertificate | None
    lower: LowerCertificate | None

    @property
    def passed(self) -> bool:
        return bool(self.upper and self.upper.passed and self.lower and self.lower.passed)


class _Modes:
    """The matrices the checks use, read from the MJLS alone (active modes)."""

    def __init__(self, m):
        modes = m._active()
        self.iid = m.is_iid
        self.A = [m.A[j] for j in modes]
        self.B = [m.B[j] for j in modes]
        self.C = [m.C[j] for j in modes]
        self.D = [m.D[j] for j in modes]
        if self.iid:
            self.p = np.array([m.P[0, j] for j in modes])
            self.P = np.tile(self.p, (len(modes), 1))
        else:
            self.P, self.p = m.P, m.initial
        self.N = len(modes)
        self.n, self.m = self.B[0].shape
        self.M = [np.block([[a, b], [c, d]]) for a, b, c, d in zip(self.A, self.B, self.C, self.D)]

    def expect(self, G):
        if self.iid:
            return [G[0]] * self.N
        return [sum(self.P[i, j] * G[j] for j in range(self.N) if self.P[i, j]) for i in range(self.N)]
