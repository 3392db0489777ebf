"""Moment form of an MJLS whose modes are independent Bernoulli links.

A formation in which every follower has its own radio link has one
received flag θ_i(k) ∈ {0, 1} per link, independent across links and time,
Pr(θ_i = 1) = q_i = 1 − p_i (p_i the loss probability).  When the closed
loop is affine in the flags (the linearizer proves it, see
:mod:`._link_extraction`),

    [A B; C D](θ) = M₀ + Σ_i θ_i M_i,        M_i = L_i R_i  (rank r_i),

and every quantity of the i.i.d. theory depends on the flags only through
their first two moments:

    E[M(θ)] = M̄ = M₀ + Σ q_i M_i,
    E[M(θ)ᵀ W M(θ)] = M̄ᵀ W M̄ + Σ v_i M_iᵀ W M_i,      v_i = q_i (1 − q_i).

So SMS (the operator X ↦ E[A X Aᵀ]), the i.i.d. H∞ bounded-real lemma
(Theorem 5.3, one G) and H2 need k + 1 terms, never 2^k modes.  The
solvers consume this through :meth:`IndependentLinksMJLS.equivalent`: an
i.i.d. MJLS with 2k' modes M̄ ± √(k' v_i) M_i (each of probability 1/2k',
k' the links with 0 < p_i < 1) whose mean and second moment are exactly
those above, hence whose SMS radius, H∞ and H2 norms are exactly the
formation's.  :meth:`~IndependentLinksMJLS.enumerate` gives the 2^k-mode
MJLS of the joint flag process, for checks.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from meshflight.components.errors import AnalysisError

__all__ = ["IndependentLinksMJLS", "LinkTerm", "Provenance", "as_modes", "second_moment_radius", "sms",
           "MAX_ENUMERATED_MODES"]

#: the largest enumeration :meth:`IndependentLinksMJLS.enumerate` builds
MAX_ENUMERATED_MODES = 4096


@dataclass(frozen=True)
class LinkTerm:
    """One link's contribution M_i = L R to [A B; C D](θ), with its loss probability.

    Parameters
    ----------
    name : str
        The link's channel block.
    p : float
        Loss probability (θ_i = 1, received, with probability 1 − p).
    L : ndarray
        (n + q) × r: rows of the state update, then of the performance output.
    R : ndarray
        r × (n + m): columns of the state, then of the exogenous input.
    """

    name: str
    p: float
    L: np.ndarray
    R: np.ndarray

    @property
    def q(self) -> float:
        """Probability that a packet is received, 1 − p."""
        return 1.0 - self.p

    @property
    def variance(self) -> float:
        """Variance of the received flag, q(1 − q)."""
        return self.q * (1.0 - self.q)

    def dense(self) -> np.ndarray:
        """M_i as a dense (n + q) × (n + m) matrix."""
        return self.L @ self.R


@dataclass(frozen=True)
class Provenance:
    """Where a linearization came from (frozen: results are never annotated afterwards)."""

    source: str | None = None
    state_names: tuple = ()
    full_state_names: tuple = ()
    input_names: tuple = ()
    output_names: tuple = ()
    basis: np.ndarray | None = field(default=None, compare=False)
    jacobian_method: str = "exact"
    #: ξ = projection · x (x = basis · ξ + an unobservable part); None when nothing was reduced
    projection: np.ndarray | None = field(default=None, compare=False)


class IndependentLinksMJLS:
    """x(k+1) = A(θ) x + B(θ) w,  z = C(θ) x + D(θ) w  with independent Bernoulli links θ_i.

    Parameters
    ----------
    A0, B0, C0, D0 : array_like
        The system with every link lost (θ = 0).
    links : list of LinkTerm
        One term per link: its name, loss probability and low-rank factors.
    dt : float
        Sample time in seconds.
    provenance : Provenance, optional
        Names and origin.
    sms_model : IndependentLinksMJLS, optional
        The same quotient in coordinates that keep the block-triangular
        structure (a reduced model's), used for the SMS radius.

    Notes
    -----
    Immutable: :meth:`with_loss_probability` returns a new object.  Memory is
    (n + q)(n + m) for M₀ plus Σ r_i (2n + q + m) for the links — never the
    (n + q)(n + m)·2^k of an enumeration.
    """

    __slots__ = ("_A0", "_B0", "_C0", "_D0", "_links", "_dt", "_prov", "_sms")

    def __init__(self, A0, B0, C0, D0, links, dt, provenance: Provenance | None = None, sms_model=None):
        A0, B0, C0, D0 = (_frozen(M) for M in (A0, B0, C0, D0))
        n, m, q = A0.shape[0], B0.shape[1], C0.shape[0]
        if A0.shape != (n, n) or B0.shape != (n, m) or C0.shape != (q, n) or D0.shape != (q, m):
            raise AnalysisError(f"IndependentLinksMJLS: shapes A0 {A0.shape}, B0 {B0.shape}, C0 {C0.shape}, "
                                f"D0 {D0.shape} do not fit together")
        links = tuple(links)
        for t in links:
            if t.L.shape[0] != n + q or t.R.shape[1] != n + m or t.L.shape[1] != t.R.shape[0]:
                raise AnalysisError(f"IndependentLinksMJLS: link {t.name!r} has factors {t.L.shape} · {t.R.shape}; "
                                    f"expected ({n + q}, r) · (r, {n + m})")
            if not 0.0 <= t.p <= 1.0:
                raise AnalysisError(f"IndependentLinksMJLS: loss probability of link {t.name!r} is {t.p}, "
                                    "outside [0, 1]")
        for M in (A0, B0, C0, D0, *(t.L for t in links), *(t.R for t in links)):
            if not np.all(np.isfinite(M)):
                raise AnalysisError("IndependentLinksMJLS: matrices must be finite")
            M.setflags(write=False)
        for name, val in (("_A0", A0), ("_B0", B0), ("_C0", C0), ("_D0", D0), ("_links", links),
                          ("_dt", float(dt)), ("_prov", provenance or Provenance()), ("_sms", sms_model)):
            object.__setattr__(self, name, val)

    def __setattr__(self, name, value):
        raise AttributeError(f"IndependentLinksMJLS is immutable (tried to set {name!r}); "
                             "use with_loss_probability or build a new one")

    def __reduce__(self):
        # pickling (process pools, Dask) rebuilds through __init__: the default slot restore would assign
        return (IndependentLinksMJLS, (self._A0, self._B0, self._C0, self._D0, self._links, self._dt, self._prov,
                                       self._sms))

    # --- description -------------------------------------------------------
    A0 = property(lambda self: self._A0, doc="A with every link lost.")
    B0 = property(lambda self: self._B0, doc="B with every link lost.")
    C0 = property(lambda self: self._C0, doc="C with every link lost.")
    D0 = property(lambda self: self._D0, doc="D with every link lost.")
    links = property(lambda self: self._links, doc="The link terms (tuple of LinkTerm).")
    dt = property(lambda self: self._dt, doc="Sample time in seconds.")
    provenance = property(lambda self: self._prov, doc="Names and origin (Provenance).")
    n_states = property(lambda self: self._A0.shape[0], doc="State dimension n.")
    n_inputs = property(lambda self: self._B0.shape[1], doc="Disturbance dimension m (w).")
    n_outputs = property(lambda self: self._C0.shape[0], doc="Error dimension q (z).")
    n_links = property(lambda self: len(self._links), doc="Number of links k.")
    channels = property(lambda self: [t.name for t in self._links], doc="Link (channel block) names.")
    loss_probabilities = property(lambda self: np.array([t.p for t in self._links]),
                                  doc="Loss probability p_i of every link.")
    state_names = property(lambda self: list(self._prov.state_names) or None)
    input_names = property(lambda self: list(self._prov.input_names) or None)
    output_names = property(lambda self: list(self._prov.output_names) or None)
    source = property(lambda self: self._prov.source)
    jacobian_method = property(lambda self: self._prov.jacobian_method)
    basis = property(lambda self: self._prov.basis)
    projection = property(lambda self: self._prov.projection)
    is_iid = True

    def __repr__(self):
        ps = self.loss_probabilities
        pr = f"p={ps[0]:.4g}" if ps.size and np.all(ps == ps[0]) else f"p∈[{ps.min():.4g}, {ps.max():.4g}]"
        return (f"IndependentLinksMJLS(n_links={self.n_links}, n_states={self.n_states}, "
                f"n_inputs={self.n_inputs}, n_outputs={self.n_outputs}, {pr}, dt={self.dt})")

    def _M0(self) -> np.ndarray:
        return np.block([[self._A0, self._B0], [self._C0, self._D0]])

    def _split(self, M):
        n = self.n_states
        return M[:n, :n], M[:n, n:], M[n:, :n], M[n:, n:]

    def at(self, theta) -> tuple[np.ndarray, ...]:
        """(A, B, C, D) for one vector of received flags θ (1 = received)."""
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.size != self.n_links:
            raise AnalysisError(f"at(): θ has {theta.size} entries for {self.n_links} links")
        M = self._M0()
        on = [(t, th) for t, th in zip(self._links, theta) if th]
        if on:      # one product M₀ + [L_i] diag(θ_i) [R_i] instead of k rank-r updates
            L = np.hstack([t.L for t, _ in on])
            R = np.vstack([th * t.R for t, th in on])
            if len(on) > 32 and np.count_nonzero(L) < 0.05 * L.size:   # a link touches a few states
                import scipy.sparse as sps
                M += (sps.csr_matrix(L) @ sps.csr_matrix(R)).toarray()
            else:
                M += L @ R
        return self._split(M)

    def mean(self) -> tuple[np.ndarray, ...]:
        """(Ā, B̄, C̄, D̄) = E[(A, B, C, D)(θ)]."""
        return self.at([t.q for t in self._links])

    # --- other representations --------------------------------------------
    def with_loss_probability(self, p, channel: str | None = None) -> "IndependentLinksMJLS":
        """A new model with loss probability ``p`` on every link (or on link ``channel`` only).

        ``p`` may also be a sequence with one probability per link.
        """
        names = self.channels
        if channel is not None and channel not in names:
            raise AnalysisError(f"no link named {channel!r} (links: {', '.join(names)})", file=self.source)
        if np.ndim(p):
            ps = [float(v) for v in np.asarray(p, dtype=float).reshape(-1)]
            if len(ps) != self.n_links or channel is not None:
                raise AnalysisError(f"with_loss_probability: {len(ps)} probabilities for {self.n_links} links")
        else:
            ps = [float(p) if channel in (None, t.name) else t.p for t in self._links]
        for v in ps:
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise AnalysisError(f"loss probability {v} outside [0, 1]", file=self.source)
        links = [LinkTerm(t.name, v, t.L, t.R) for t, v in zip(self._links, ps)]
        sms = None if self._sms is None else self._sms.with_loss_probability(ps)
        return IndependentLinksMJLS(self._A0, self._B0, self._C0, self._D0, links, self._dt, self._prov, sms)

    def equivalent(self):
        """The i.i.d. MJLS with 2k' modes M̄ ± √(k' v_i) M_i, probability 1/2k' each.

        Its mean and second moment of [A B; C D] equal the formation's, so
        SMS radius, H∞ norm (Theorem 5.3) and H2 norm are exactly the
        formation's.  Links with p ∈ {0, 1} have no variance and only enter M̄.
        """
        from .mjls_model import MJLS
        A, B, C, D = self.mean()
        Mbar = np.block([[A, B], [C, D]])
        var = [t for t in self._links if t.variance > 0]
        names = dict(input_names=self.input_names, output_names=self.output_names, state_names=self.state_names,
                     jacobian_method=self.jacobian_method)
        if not var:
            return MJLS([A], [B], [C], [D], [1.0], self._dt, mode_labels=["mean (no link varies)"], **names)
        k = len(var)
        mats, labels = [], []
        for t in var:
            Mi = math.sqrt(k * t.variance) * (t.L @ t.R)
            for sign, lab in ((1.0, "+"), (-1.0, "-")):
                mats.append(self._split(Mbar + sign * Mi))
                labels.append(f"mean {lab} {t.name}")
        As, Bs, Cs, Ds = (list(x) for x in zip(*mats))
        return MJLS(As, Bs, Cs, Ds, np.full(2 * k, 1.0 / (2 * k)), self._dt, mode_labels=labels, **names)

    def enumerate(self, max_modes: int = MAX_ENUMERATED_MODES):
        """The 2^k-mode i.i.d. MJLS of the joint flag process (first link most significant, 0 = lost).

        Raises
        ------
        AnalysisError
            2^k exceeds ``max_modes`` (default 4096).
        """
        from .mjls_model import MJLS
        k = self.n_links
        if k > 62 or 2 ** k > max_modes:
            raise AnalysisError(f"enumerating {k} independent links gives 2^{k} modes, more than {max_modes}; "
                                "analyse the moment form (sms, hinf_norm and h2_norm accept it) instead")
        mats, probs, labels = [], [], []
        for tup in itertools.product((0, 1), repeat=k):
            mats.append(self.at(tup))
            probs.append(math.prod(t.q if th else t.p for t, th in zip(self._links, tup)))
            labels.append(", ".join(f"{t.name}={'received' if th else 'lost'}" for t, th in zip(self._links, tup))
                          or "nominal")
        As, Bs, Cs, Ds = (list(x) for x in zip(*mats))
        return MJLS(As, Bs, Cs, Ds, np.array(probs), self._dt, mode_labels=labels, input_names=self.input_names,
                    output_names=self.output_names, state_names=self.state_names,
                    jacobian_method=self.jacobian_method)

    # --- the second-moment operator, matrix-free ----------------------------
    def second_moment(self, X: np.ndarray) -> np.ndarray:
        """E[A(θ) X A(θ)ᵀ] = Ā X Āᵀ + Σ v_i A_i X A_iᵀ, with A_i = L_i^x R_i^x low rank."""
        n = self.n_states
        Abar = self.mean()[0]
        Y = Abar @ X @ Abar.T
        for t in self._links:
            if t.variance > 0:
                Lx, Rx = t.L[:n], t.R[:, :n]
                Y += t.variance * (Lx @ ((Rx @ X @ Rx.T) @ Lx.T))
        return Y

    def structure(self) -> np.ndarray:
        """Boolean sparsity pattern of the union of Ā and every A_i (for the block-triangular SMS path)."""
        n = self.n_states
        S = self._A0 != 0
        for t in self._links:
            rows = np.flatnonzero(np.any(t.L[:n] != 0, axis=1))
            cols = np.flatnonzero(np.any(t.R[:, :n] != 0, axis=0))
            S[np.ix_(rows, cols)] = True        # the pattern of L R lies in rows(L) × cols(R)
        return S


def _frozen(M) -> np.ndarray:
    """A float array nobody else can write: ``M`` itself when it already is one, else a copy.

    The extraction hands over fresh read-only arrays, which are kept
    without copying (a 6000-state A₀ is 290 MB).
    """
    if isinstance(M, np.ndarray) and M.dtype == np.float64 and not M.flags.writeable:
        return M
    return np.array(M, dtype=float, copy=True)


def as_modes(m):
    """``m`` itself, or for the moment form its exact 2k'-mode equivalent (same SMS radius, H∞, H2)."""
    return m.equivalent() if isinstance(m, IndependentLinksMJLS) else m


def sub_links(m: IndependentLinksMJLS, idx, links=None) -> IndependentLinksMJLS:
    """The moment form restricted to the states ``idx`` (A only: B, C, D are zero, one input and output).

    ``links``: the candidates (default: every link); the others are known not to touch ``idx``.
    """
    idx = np.asarray(idx, dtype=int)
    n, k = m.n_states, idx.size
    links_out = []
    for t in (m.links if links is None else links):
        Lx, Rx = t.L[:n][idx], t.R[:, :n][:, idx]
        if np.any(Lx) and np.any(Rx):
            links_out.append(LinkTerm(t.name, t.p, np.vstack([Lx, np.zeros((1, Lx.shape[1]))]),
                                      np.hstack([Rx, np.zeros((Rx.shape[0], 1))])))
    return IndependentLinksMJLS(m.A0[np.ix_(idx, idx)], np.zeros((k, 1)), np.zeros((1, k)), np.zeros((1, 1)),
                                links_out, m.dt)


def block_links(m: IndependentLinksMJLS, blocks) -> list[list]:
    """For each block of states, the links that can touch it (one pass over the links, not blocks × links)."""
    n = m.n_states
    owner = np.empty(n, dtype=int)
    for b, idx in enumerate(blocks):
        owner[idx] = b
    out: list[list] = [[] for _ in blocks]
    for t in m.links:
        rb = set(owner[np.flatnonzero(np.any(t.L[:n] != 0, axis=1))])
        cb = set(owner[np.flatnonzero(np.any(t.R[:, :n] != 0, axis=0))])
        for b in rb & cb:
            out[b].append(t)
    return out


def second_moment_radius(m: IndependentLinksMJLS, use_structure: bool = True) -> float:
    """ρ of X ↦ E[A(θ) X A(θ)ᵀ] = Ā X Āᵀ + Σ v_i A_i X A_iᵀ.

    With ``use_structure``, the union sparsity pattern of Ā and the A_i is
    split into its block-triangular form and ρ is the largest radius of the
    diagonal blocks (the theorem of :mod:`._mjls_structure`, which holds for
    the equivalent 2k'-mode MJLS because all its modes share that pattern);
    each block keeps only the links that touch it, so a block of one
    vehicle with one link is a 2-mode problem of ~15 states however many
    links the formation has.
    """
    from . import _mjls_structure as _st
    if m.n_states == 0:
        return 0.0
    if use_structure and m._sms is not None:
        m = m._sms
    blocks = _st.triangular_blocks([m.structure().astype(float)]) if use_structure else [np.arange(m.n_states)]
    if len(blocks) <= 1:
        return float(_st.operator_radius(m.equivalent()))
    return max(block_radii(m, blocks))


def block_radii(m: IndependentLinksMJLS, blocks) -> list[float]:
    """Second-moment radius of each diagonal block's sub-system (identical blocks computed once)."""
    from . import _mjls_structure as _st
    seen: dict[bytes, float] = {}
    out = []
    for idx, cand in zip(blocks, block_links(m, blocks)):
        sub = sub_links(m, idx, cand)
        key = (sub.A0.tobytes() + b"|".join(t.L.tobytes() + t.R.tobytes() + repr(t.p).encode()
                                             for t in sub.links))
        if key not in seen:
            seen[key] = float(_st.operator_radius(sub.equivalent()))
        out.append(seen[key])
    return out


def sms(m: IndependentLinksMJLS) -> tuple[bool, float]:
    """(stable, radius) with the margins of :func:`meshflight.solvers.mjls.sms`."""
    from . import _sms
    r = second_moment_radius(m)
    stable = bool(r < 1.0 - _sms.SMS_MARGIN)
    if stable and r > 1.0 - _sms.NEAR_ONE:
        stable = _sms.lyapunov_certified(m.equivalent())
    return stable, r
