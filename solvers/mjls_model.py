"""The MJLS model: mode matrices, transition matrix, names (thesis eq. 5.1).

Kept apart from the solvers of :mod:`.mjls` so that every module that builds
an MJLS (the linearizer, the moment form, the structure code) can import it
without importing the solvers.
"""
from __future__ import annotations

import math

import numpy as np

from meshflight.components.errors import AnalysisError, MeshflightError

__all__ = ["MJLS"]

_PROB_TOL = 1e-9
MAX_ENTRY = 1e150      # a product of two entries must stay finite (1e308)


def _as_mats(name, mats, n_modes=None):
    if isinstance(mats, np.ndarray) and mats.ndim == 2:
        mats = [mats]
    out = []
    for j, M in enumerate(mats):
        try:
            M = np.array(M)
            if np.iscomplexobj(M):
                raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) is complex; an MJLS has real matrices")
            M = M.astype(float)
        except (TypeError, ValueError, AttributeError) as e:
            raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) is not a numeric matrix: {e}") from None
        if M.ndim == 1:
            M = M.reshape(1, -1) if name in ("C",) else M.reshape(-1, 1)
        if M.ndim != 2:
            raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) must be a matrix, got shape {M.shape}")
        if not np.all(np.isfinite(M)):
            raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) has non-finite entries")
        if M.size and np.abs(M).max() > MAX_ENTRY:
            raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) has an entry of magnitude {np.abs(M).max():.3g}, "
                                  f"beyond {MAX_ENTRY:g}: its products overflow; rescale the signals' units")
        out.append(M)
    if not out:
        raise MeshflightError(f"MJLS: {name} is empty: give one matrix per mode")
    if n_modes is not None and len(out) != n_modes:
        raise MeshflightError(f"MJLS: {name} has {len(out)} modes but A has {n_modes}")
    return tuple(out)


def _check_prob(P, N):
    P = np.array(P, dtype=float)
    if not np.all(np.isfinite(P)):
        raise MeshflightError("MJLS: P has non-finite entries")
    if P.ndim == 1:
        if P.shape[0] != N:
            raise MeshflightError(f"MJLS: probability vector P has length {P.shape[0]} but there are {N} modes")
        rows = P[None, :]
    elif P.ndim == 2:
        if P.shape != (N, N):
            raise MeshflightError(f"MJLS: transition matrix P has shape {P.shape}; expected ({N}, {N})")
        rows = P
    else:
        raise MeshflightError(f"MJLS: P must be an N×N matrix or a length-N vector, got shape {P.shape}")
    bad = np.argwhere((rows < -_PROB_TOL) | (rows > 1 + _PROB_TOL))
    if bad.size:
        i, j = bad[0]
        raise MeshflightError(f"MJLS: probability P[{i},{j}] = {rows[i, j]} is outside [0, 1]"
                              if P.ndim == 2 else f"MJLS: probability P[{j}] = {rows[i, j]} is outside [0, 1]")
    sums = rows.sum(axis=1)
    for i, s in enumerate(sums):
        if abs(s - 1.0) > _PROB_TOL:
            what = f"row {i} of P (from mode {i})" if P.ndim == 2 else "the probability vector P"
            raise MeshflightError(f"MJLS: {what} sums to {s!r}, not 1")
    return np.clip(P, 0.0, 1.0)


def _stationary(P):
    """Stationary distribution π = πP; Cesàro limit from uniform if not unique."""
    N = P.shape[0]
    M = np.vstack([P.T - np.eye(N), np.ones((1, N))])
    b = np.zeros(N + 1)
    b[-1] = 1.0
    pi, *_ = np.linalg.lstsq(M, b, rcond=None)
    if np.linalg.matrix_rank(P.T - np.eye(N), tol=1e-10) < N - 1 or np.any(pi < -1e-9):
        v = np.full(N, 1.0 / N)
        acc, Pk = np.zeros(N), np.eye(N)
        for _ in range(2000):
            acc += v @ Pk
            Pk = Pk @ P
        pi = acc / 2000
    pi = np.clip(pi, 0.0, None)
    return pi / pi.sum()


class MJLS:
    """A discrete-time Markov jump linear system (thesis eq. 5.1).

    Parameters
    ----------
    A, B, C, D : list of array_like
        One matrix per mode: A_j (n×n), B_j (n×m), C_j (q×n), D_j (q×m).
    P : array_like
        N×N transition matrix, row i = from mode i,
        ``P[i, j] = Pr(θ(k+1)=j | θ(k)=i)``; or a length-N probability
        vector p for i.i.d. modes (p_ij = p_j).
    dt : float or None
        Sample time in seconds (None or 1.0 for a unitless step).
    initial : array_like, optional
        Distribution of θ(0).  Default: p for i.i.d. modes, the stationary
        distribution of P otherwise.
    input_names, output_names, state_names : list of str, optional
        Signal names (w, z, x), e.g. ``"car3.spacing_error"``.
    mode_labels : list of str, optional
        One label per mode, e.g. ``"ch=received"``.
    jacobian_method : str
        How the mode matrices were obtained; ``"exact"`` unless the
        linearizer says otherwise.

    Raises
    ------
    MeshflightError
        Sizes differ between modes, an entry is not finite, a probability is
        outside [0, 1] or a row of P does not sum to 1 (tolerance 1e-9).
    """

    def __init__(self, A, B, C, D, P, dt=None, *, initial=None, input_names=None,
                 output_names=None, state_names=None, mode_labels=None, jacobian_method="exact"):
        self.A = _as_mats("A", A)
        N = len(self.A)
        self.B = _as_mats("B", B, N)
        self.C = _as_mats("C", C, N)
        self.D = _as_mats("D", D, N)
        n = self.A[0].shape[0]
        m, q = self.B[0].shape[1], self.C[0].shape[0]
        for j in range(N):
            for name, M, shape in (("A", self.A[j], (n, n)), ("B", self.B[j], (n, m)),
                                   ("C", self.C[j], (q, n)), ("D", self.D[j], (q, m))):
                if M.shape != shape:
                    raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) has shape {M.shape}; expected {shape}"
                                          f" (n_states={n}, n_inputs={m}, n_outputs={q} from mode 0)")
        if dt is not None and not (isinstance(dt, (int, float, np.floating, np.integer)) and not isinstance(dt, bool)
                                   and math.isfinite(dt) and dt >= 0):
            # dt = 0 marks a continuous-time model (python-control's convention; the linearizer's too)
            raise MeshflightError(f"MJLS: dt must be None, 0 (continuous time) or a positive finite number "
                                  f"of seconds, got {dt!r}")
        P = _check_prob(P, N)
        self._p_vector = P.ndim == 1
        self.P = np.tile(P, (N, 1)) if P.ndim == 1 else P
        self.dt = None if dt is None else float(dt)
        self.is_iid = bool(np.all(np.abs(self.P - self.P[0]) <= 1e-12))
        if initial is None:
            self.initial = self.P[0].copy() if self.is_iid else _stationary(self.P)
        else:
            self.initial = _check_prob(initial, N)
            if self.initial.ndim != 1:
                raise MeshflightError("MJLS: initial must be a length-N probability vector")
        for what, names, size in (("input_names", input_names, m), ("output_names", output_names, q),
                                  ("state_names", state_names, n), ("mode_labels", mode_labels, N)):
            if names is not None and len(names) != size:
                raise MeshflightError(f"MJLS: {what} has {len(names)} entries; expected {size}")
        self.input_names = list(input_names) if input_names is not None else None
        self.output_names = list(output_names) if output_names is not None else None
        self.state_names = list(state_names) if state_names is not None else None
        self.mode_labels = list(mode_labels) if mode_labels is not None else None
        self.jacobian_method = jacobian_method

    @classmethod
    def iid(cls, A, B, C, D, p, dt=None, **kw):
        """MJLS with i.i.d. modes, Pr(θ(k)=j) = p_j (thesis Theorems 5.2, 5.3)."""
        p = np.asarray(p, dtype=float)
        if p.ndim != 1:
            raise MeshflightError("MJLS.iid: p must be a probability vector")
        return cls(A, B, C, D, p, dt, **kw)

    n_modes = property(lambda self: len(self.A), doc="Number of modes N.")
    n_states = property(lambda self: self.A[0].shape[0], doc="State dimension n.")
    n_inputs = property(lambda self: self.B[0].shape[1], doc="Disturbance dimension m (w).")
    n_outputs = property(lambda self: self.C[0].shape[0], doc="Error dimension q (z).")

    @property
    def transition_matrix(self):
        """The N×N transition matrix (rows equal to p when i.i.d.)."""
        return self.P

    @property
    def probabilities(self):
        """p with p_ij = p_j (i.i.d. case only)."""
        if not self.is_iid:
            raise AnalysisError("MJLS: the modes are not i.i.d.; use transition_matrix")
        return self.P[0]

    @property
    def stationary(self):
        """Stationary distribution π of the mode chain (π = πP)."""
        return self.P[0].copy() if self.is_iid else _stationary(self.P)

    def mode(self, j):
        """Mode ``j`` as a python-control ``StateSpace`` (A_j, B_j, C_j, D_j, dt)."""
        import control as ct
        if not 0 <= j < self.n_modes:
            raise MeshflightError(f"MJLS: mode {j} does not exist (N = {self.n_modes})")
        kw = {}
        # python-control reserves '.' in signal names; meshflight's "block.port" becomes "block:port"
        ctname = lambda names: [str(n).replace(".", ":") for n in names]
        if self.input_names:
            kw["inputs"] = ctname(self.input_names)
        if self.output_names:
            kw["outputs"] = ctname(self.output_names)
        if self.state_names:
            kw["states"] = ctname(self.state_names)
        dt = True if self.dt is None else self.dt
        return ct.ss(self.A[j], self.B[j], self.C[j], self.D[j], dt, **kw)

    def __repr__(self):
        kind = "iid p=" + np.array2string(self.P[0], precision=4) if self.is_iid else "Markov"
        return (f"MJLS(n_modes={self.n_modes}, n_states={self.n_states}, n_inputs={self.n_inputs}, "
                f"n_outputs={self.n_outputs}, {kind}, dt={self.dt})")

    # Modes with zero probability never occur (i.i.d. case); dropping them
    # keeps the averaged equations exact and the matrices smaller.
    def _active(self):
        if self.is_iid:
            keep = [j for j in range(self.n_modes) if self.P[0, j] > 0]
            return keep
        return list(range(self.n_modes))
