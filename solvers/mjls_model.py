"""The MJLS model: mode matrices, transition matrix, names (thesis eq. 5.1).

Kept apart from the solvers of :mod:`.mjls` so that every module that builds
an MJLS (the linearizer, the moment form, the structure code) can import it
without importing the solvers.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from meshflight.components.errors import AnalysisError, MeshflightError

from .mjls_provenance import ChannelInfo, Provenance

__all__ = ["MJLS", "ChannelInfo", "Provenance"]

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


def _names(v):
    return list(v) if v is not None else None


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
    """A discrete-time Markov jump linear system (thesis eq. 5.1), immutable.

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
        Signal names (w, z, x), e.g. ``"car3.spacing_error"``; they override
        those of ``provenance``.
    mode_labels : list of str, optional
        One label per mode, e.g. ``"ch=received"``.
    jacobian_method : str, optional
        How the mode matrices were obtained; ``"exact"`` unless the
        linearizer (or ``provenance``) says otherwise.
    provenance : Provenance, optional
        Everything else known about where the model came from: source file,
        channels, mode tuples, reduction basis, the unreduced model and the
        structured copy for the SMS radius (:mod:`.mjls_provenance`).

    Raises
    ------
    MeshflightError
        Sizes differ between modes, an entry is not finite, a probability is
        outside [0, 1] or a row of P does not sum to 1 (tolerance 1e-9); a
        name list or the provenance does not fit the sizes (AnalysisError).

    Notes
    -----
    Immutable, like :class:`~meshflight.solvers.mjls_links.IndependentLinksMJLS`:
    the matrices are read-only, assigning an attribute raises AttributeError,
    and :meth:`replace` and :meth:`with_loss_probability` return new objects.
    """

    def __init__(self, A, B, C, D, P, dt=None, *, initial=None, input_names=None,
                 output_names=None, state_names=None, mode_labels=None, jacobian_method=None,
                 provenance: Provenance | None = None):
        A = _as_mats("A", A)
        N = len(A)
        B, C, D = _as_mats("B", B, N), _as_mats("C", C, N), _as_mats("D", D, N)
        n = A[0].shape[0]
        m, q = B[0].shape[1], C[0].shape[0]
        for j in range(N):
            for name, M, shape in (("A", A[j], (n, n)), ("B", B[j], (n, m)),
                                   ("C", C[j], (q, n)), ("D", D[j], (q, m))):
                if M.shape != shape:
                    raise MeshflightError(f"MJLS: {name}[{j}] (mode {j}) has shape {M.shape}; expected {shape}"
                                          f" (n_states={n}, n_inputs={m}, n_outputs={q} from mode 0)")
        for M in A + B + C + D:
            M.setflags(write=False)
        over = {k: v for k, v in (("input_names", input_names), ("output_names", output_names),
                                  ("state_names", state_names), ("mode_labels", mode_labels),
                                  ("jacobian_method", jacobian_method)) if v is not None}
        for what in ("input_names", "output_names", "state_names", "mode_labels"):
            size = {"input_names": m, "output_names": q, "state_names": n, "mode_labels": N}[what]
            if what in over and len(over[what]) != size:
                raise MeshflightError(f"MJLS: {what} has {len(over[what])} entries; expected {size}")
        prov = provenance if provenance is not None else Provenance()
        if not isinstance(prov, Provenance):
            raise AnalysisError(f"MJLS: provenance must be a Provenance, got {type(prov).__name__}")
        self._assemble((A, B, C, D), P, dt, initial, dataclasses.replace(prov, **over) if over else prov)

    def _assemble(self, mats, P, dt, initial, prov):
        """Set every field once (the matrices are checked and read-only already)."""
        A = mats[0]
        N, n, m, q = len(A), A[0].shape[0], mats[1][0].shape[1], mats[2][0].shape[0]
        if dt is not None and not (isinstance(dt, (int, float, np.floating, np.integer)) and not isinstance(dt, bool)
                                   and math.isfinite(dt) and dt >= 0):
            # dt = 0 marks a continuous-time model (python-control's convention; the linearizer's too)
            raise MeshflightError(f"MJLS: dt must be None, 0 (continuous time) or a positive finite number "
                                  f"of seconds, got {dt!r}")
        P = _check_prob(P, N)
        p_vector = P.ndim == 1
        P = np.tile(P, (N, 1)) if p_vector else P
        is_iid = bool(np.all(np.abs(P - P[0]) <= 1e-12))
        if initial is None:
            initial = P[0].copy() if is_iid else _stationary(P)
        else:
            initial = _check_prob(initial, N)
            if initial.ndim != 1:
                raise MeshflightError("MJLS: initial must be a length-N probability vector")
        prov.check(n, m, q, N)
        P.setflags(write=False)
        initial.setflags(write=False)
        for name, val in (("A", A), ("B", mats[1]), ("C", mats[2]), ("D", mats[3]), ("P", P),
                          ("dt", None if dt is None else float(dt)), ("is_iid", is_iid), ("initial", initial),
                          ("_p_vector", p_vector), ("_prov", prov)):
            object.__setattr__(self, name, val)

    def __setattr__(self, name, value):
        raise AttributeError(f"MJLS is immutable (tried to set {name!r}); use m.replace({name}=...) or "
                             "m.with_loss_probability(p) for a new model")

    def __delattr__(self, name):
        raise AttributeError(f"MJLS is immutable (tried to delete {name!r})")

    def __setstate__(self, state):        # pickling (process pools, Dask) keeps the matrices read-only
        for name, val in state.items():
            if isinstance(val, np.ndarray):
                val.setflags(write=False)
            elif name in ("A", "B", "C", "D"):
                for M in val:
                    M.setflags(write=False)
            object.__setattr__(self, name, val)

    def replace(self, **changes) -> "MJLS":
        """A new MJLS with some fields changed; the others (names, channels, …) are kept.

        Parameters
        ----------
        **changes
            Any of ``A``, ``B``, ``C``, ``D``, ``P``, ``dt``, ``initial`` and
            the fields of :class:`Provenance` (``state_names``, ``basis``,
            ``unreduced``, ``sms_model``, ``channels``, …).  A new ``P``
            without ``initial`` gets the default θ(0) distribution of the new
            chain.  The models in the provenance (``unreduced``,
            ``sms_model``) are kept as they are unless replaced too (a sweep
            point replaces them with its own chain, :class:`~.sweep._Models`).

        Returns
        -------
        MJLS

        Raises
        ------
        AnalysisError
            An unknown field, or a change that does not fit the sizes.
        """
        prov_fields = {f.name for f in dataclasses.fields(Provenance)}
        unknown = set(changes) - prov_fields - {"A", "B", "C", "D", "P", "dt", "initial"}
        if unknown:
            raise AnalysisError(f"MJLS.replace: no field {sorted(unknown)[0]!r} (fields: A, B, C, D, P, dt, "
                                f"initial, {', '.join(sorted(prov_fields))})")
        prov = dataclasses.replace(self._prov, **{k: v for k, v in changes.items() if k in prov_fields})
        P = changes.get("P", self.P[0] if self._p_vector else self.P)
        initial = changes.get("initial", None if "P" in changes else self.initial)
        dt = changes.get("dt", self.dt)
        if any(k in changes for k in "ABCD"):
            return MJLS(*(changes.get(k, getattr(self, k)) for k in "ABCD"), P, dt, initial=initial,
                        provenance=prov)
        out = object.__new__(MJLS)
        out._assemble((self.A, self.B, self.C, self.D), P, dt, initial, prov)
        return out

    @classmethod
    def iid(cls, A, B, C, D, p, dt=None, **kw):
        """MJLS with i.i.d. modes, Pr(θ(k)=j) = p_j (thesis Theorems 5.2, 5.3)."""
        p = np.asarray(p, dtype=float)
        if p.ndim != 1:
            raise MeshflightError("MJLS.iid: p must be a probability vector")
        return cls(A, B, C, D, p, dt, **kw)

    n_modes = property(lambda self: len(self.A), doc="Number of modes N.")
    provenance = property(lambda self: self._prov, doc="Where the model came from (frozen Provenance).")
    input_names = property(lambda self: _names(self._prov.input_names), doc="Names of w (list) or None.")
    output_names = property(lambda self: _names(self._prov.output_names), doc="Names of z (list) or None.")
    state_names = property(lambda self: _names(self._prov.state_names), doc="Names of x (list) or None.")
    full_state_names = property(lambda self: _names(self._prov.full_state_names),
                                doc="Names of the unreduced state (the rows of ``basis``) or None.")
    mode_labels = property(lambda self: _names(self._prov.mode_labels), doc="One label per mode (list) or None.")
    jacobian_method = property(lambda self: self._prov.jacobian_method, doc="How the matrices were obtained.")
    source = property(lambda self: self._prov.source, doc="The topology file, or None.")
    basis = property(lambda self: self._prov.basis, doc="x = basis · ξ + unobservable part; None if unreduced.")
    projection = property(lambda self: self._prov.projection, doc="ξ = projection · x; None if unreduced.")
    sms_model = property(lambda self: self._prov.sms_model,
                         doc="The quotient in structure-keeping coordinates (for the SMS radius), or None.")
    channel_info = property(lambda self: self._prov.channels, doc="The channels (tuple of ChannelInfo).")
    channels = property(lambda self: [c.name for c in self._prov.channels], doc="Channel names, in mode order.")
    mode_tuples = property(lambda self: self._prov.mode_tuples,
                           doc="Each mode's channel modes (θ_1, …, θ_k), or None.")

    @property
    def unreduced(self) -> "MJLS":
        """The model before the unobservable subspace was removed (``self`` if nothing was)."""
        return self._prov.unreduced if self._prov.unreduced is not None else self

    def loss_transition(self, p: float, channel: str | None = None):
        """Transition matrix (a vector when i.i.d.) and channels with loss probability ``p``.

        Every Bernoulli channel (or only ``channel``) gets rows (p, 1 − p);
        the joint matrix is the Kronecker product over the channels, first
        channel most significant, as the linearizer orders the modes.

        Returns
        -------
        P : ndarray
            N×N, or the length-N row when every row is equal.
        channels : tuple of ChannelInfo

        Raises
        ------
        AnalysisError
            No (such) Bernoulli channel, or ``p`` outside [0, 1].
        """
        chans = self._prov.channels
        bern = {c.name for c in chans if c.bernoulli and channel in (None, c.name)}
        if not bern:
            what = f"no Bernoulli channel named {channel!r}" if channel else "no Bernoulli channel"
            raise AnalysisError(f"a loss sweep needs a channel, but the diagram has {what}"
                                + (f" (channels: {', '.join(c.name for c in chans)})" if chans else ""),
                                file=self.source)
        if not 0.0 <= p <= 1.0:
            raise AnalysisError(f"loss probability {p} outside [0, 1]")
        new = tuple(c.with_loss_probability(p) if c.name in bern else c for c in chans)
        P = np.ones((1, 1))
        for c in new:
            P = np.kron(P, c.transition)
        return (P[0].copy() if np.allclose(P, P[0:1, :]) else P), new

    def with_loss_probability(self, p: float, channel: str | None = None) -> "MJLS":
        """The unreduced model with every Bernoulli channel's (or ``channel``'s) loss probability ``p``.

        Mode matrices do not depend on p, only the transition matrix does.
        The result is not reduced (which states are unobservable depends on
        the modes active at p): :func:`~meshflight.solvers.linearize.with_loss_probability`
        reduces it.
        """
        base = self.unreduced
        P, chans = base.loss_transition(p, channel)
        return base.replace(P=P, channels=chans)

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
