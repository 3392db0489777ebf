"""The data of a synthesis problem: the generalized plant of Eq 5.9 and the controller of Eq 5.10.

Part of :mod:`meshflight.solvers.synthesis`, which re-exports both classes.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from meshflight.components.errors import AnalysisError

__all__ = ["GeneralizedPlant", "MJLSControllerMatrices"]

_NAMES = ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21")


def _as_modes(name: str, value, n_modes: int) -> list[np.ndarray]:
    if isinstance(value, (list, tuple)):
        mats = [np.atleast_2d(np.asarray(v, dtype=float)) for v in value]
        if len(mats) != n_modes:
            raise AnalysisError(
                f"GeneralizedPlant: {name} has {len(mats)} mode matrices but P gives "
                f"probabilities for {n_modes} modes")
    else:
        mats = [np.atleast_2d(np.asarray(value, dtype=float))] * n_modes
    for i, m in enumerate(mats):
        if m.ndim != 2:
            raise AnalysisError(f"GeneralizedPlant: {name} of mode {i} is not a matrix")
        if not np.all(np.isfinite(m)):
            raise AnalysisError(f"GeneralizedPlant: {name} of mode {i} has non-finite entries")
    return mats


def _probabilities(P) -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.ndim == 2:
        if P.shape[0] != P.shape[1]:
            raise AnalysisError(f"GeneralizedPlant: P must be square or a vector, got {P.shape}")
        if not np.allclose(P, P[0][None, :], atol=1e-12):
            raise AnalysisError(
                "GeneralizedPlant: Theorem 5.4 needs i.i.d. jumps (p_ij = p_j), "
                "but the rows of P differ")
        P = P[0]
    if P.ndim != 1 or P.size == 0:
        raise AnalysisError("GeneralizedPlant: P must be a probability vector (p_j per mode)")
    if not np.all(np.isfinite(P)) or np.any(P < 0):
        raise AnalysisError(f"GeneralizedPlant: probabilities must be finite and ≥ 0, got {P}")
    if abs(P.sum() - 1.0) > 1e-9:
        raise AnalysisError(f"GeneralizedPlant: probabilities sum to {P.sum():.12g}, not 1")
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
    signals : dict, optional
        Signal names of the slots, ``{"w": [...], "u": [...], "z": [...], "y": [...]}``
        (a linearized topology's; empty lists when not given).
    channels : sequence of str, optional
        The channels whose joint modes are the plant's modes.
    """

    def __init__(self, A, B1, B2, C1, D11, D12, C2, D21, P, dt, *, D22=None,
                 mode_names: Sequence[str] | None = None, signals: dict | None = None,
                 channels: Sequence[str] = ()):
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
                    raise AnalysisError(
                        f"GeneralizedPlant: {name} of mode {i} is {m.shape[0]}×{m.shape[1]}, "
                        f"expected {shape[0]}×{shape[1]} (n_x={nx}, n_w={nw}, n_u={nu}, "
                        f"n_z={nz}, n_y={ny})")
        if D22 is not None:
            d22 = [np.asarray(v, dtype=float) for v in
                   (D22 if isinstance(D22, (list, tuple)) else [D22])]
            if any(np.any(d != 0) for d in d22):
                raise AnalysisError(
                    "GeneralizedPlant: D22 ≠ 0 is not covered by Theorem 5.4 (Eq 5.9 has "
                    "y = C2 x + D21 w); absorb the feedthrough into the plant first")
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise AnalysisError(f"GeneralizedPlant: dt must be a positive sample time, got {dt}")
        self.dt = dt
        self.n_modes, self.nx, self.nw, self.nu, self.nz, self.ny = N, nx, nw, nu, nz, ny
        self.mode_names = tuple(mode_names) if mode_names is not None else tuple(
            f"mode{i}" for i in range(N))
        if len(self.mode_names) != N:
            raise AnalysisError("GeneralizedPlant: one mode name per mode, please")
        self.signals = {k: list((signals or {}).get(k) or []) for k in ("w", "u", "z", "y")}
        self.channels = list(channels)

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
        from meshflight.components.channels import BernoulliChannel
        return cls(A, B1, B2, C1, D11, D12, [C2l, C2], [D21l, D21], BernoulliChannel.initial({"p": p}), dt,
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
            raise AnalysisError(
                f"close_loop: controller has {controller.n_modes} modes, plant {self.n_modes}")
        As, Bs, Cs, Ds = [], [], [], []
        for (A, B1, B2, C1, D11, D12, C2, D21), Ac, Bc, Cc in zip(
                self.modes(), controller.Ac, controller.Bc, controller.Cc):
            if Bc.shape != (Ac.shape[0], self.ny) or Cc.shape != (self.nu, Ac.shape[0]):
                raise AnalysisError("close_loop: controller sizes do not match the plant")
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
    """Mode-dependent controller of Eq 5.10: lists A_c,i, B_c,i, C_c,i.

    Attributes
    ----------
    Ac, Bc, Cc : list of ndarray
        One matrix per mode: x_c(k+1) = A_c,θ x_c + B_c,θ y, u = C_c,θ x_c.
    dt : float
        Sample time (s).
    """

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
            raise AnalysisError(f"with_input_map: {len(Ms)} maps for {self.n_modes} modes")
        for i, (b, m) in enumerate(zip(self.Bc, Ms)):
            if m.shape[0] != b.shape[1]:
                raise AnalysisError(f"with_input_map: the map of mode {i} has {m.shape[0]} rows, "
                                      f"the controller reads {b.shape[1]} signals")
        return MJLSControllerMatrices([a.copy() for a in self.Ac], [b @ m for b, m in zip(self.Bc, Ms)],
                                      [c.copy() for c in self.Cc], self.dt)

    def mode(self, i: int):
        """Controller of mode i as a python-control ``StateSpace`` (D_c = 0)."""
        import control as ct
        return ct.ss(self.Ac[i], self.Bc[i], self.Cc[i],
                     np.zeros((self.Cc[i].shape[0], self.Bc[i].shape[1])), self.dt)
