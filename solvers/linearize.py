"""Linearization of a whole connected diagram into an LTI system or a Markov jump linear system.

Every block is linearized with exact casadi Jacobians (FMU blocks with
directional derivatives or central differences) at an operating point —
by default the topology's initial condition — and the per-block models are
interconnected by eliminating the algebraic relations of the diagram.

* A diagram without discrete blocks or channels gives a **continuous** LTI
  (``dt = 0``): ẋ = A x + B w, z = C x + D w.
* Otherwise the result is **discrete** at the communication step h, with
  exactly the co-simulation's discretization (:mod:`.interconnect`): the LTI
  continuous set advanced as one system with the held signals zero-order
  held, other continuous blocks advanced alone with their inputs held, and
  discrete blocks updated from the outputs at t_k.  One mode per joint
  channel state; joint modes are ordered with the first channel (diagram
  order) most significant, so the transition matrix is the Kronecker product
  P = P₁ ⊗ P₂ ⊗ … of the channels' own matrices.

Exogenous inputs w and performance outputs z come from the topology's
``[analysis]`` table (or the ``inputs``/``outputs`` arguments): an input
naming an *output* port (``"lead.y"``) replaces that signal by w; one
naming an *input* port (``"v3.disturbance"``) adds w to it.  Outputs are
signal names, optionally weighted: ``{signal = "k1.y", weight = 0.1}``.
Exogenous inputs of a discrete model are zero-order held over each step.
States are deviations from the operating point.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from meshflight.components.errors import AnalysisError

from ._block_models import (_check_op, _operating_point, block_mode, block_model,  # noqa: F401
                            block_models, quotient_coordinates, unobservable_subspace)
from ._link_extraction import NotAffine, independent_bernoulli, moment_form, reduce_links, signal_names
from .mjls_links import MAX_ENUMERATED_MODES, IndependentLinksMJLS
from ._held_step import held_step
from .interconnect import layout, routing, solve_outputs, stacked


@dataclass
class Signals:
    """Resolved exogenous inputs and performance outputs."""

    inputs: list[str]
    outputs: list[str]
    weights: list[np.ndarray]


def _resolve(diagram, inputs, outputs) -> Signals:
    """The inputs, outputs and weights: those given, else the diagram's :class:`~meshflight.topologies.specs.AnalysisSpec`.

    A fault in a signal of the spec names the file and the line of its ``[analysis]`` key.
    """
    spec = diagram.analysis
    ins_given = [(ref, spec.line("inputs")) for ref in spec.inputs] if inputs is None else \
        [(ref, None) for ref in inputs]
    outs_given = [(o.signal, 1.0 if o.weight is None else o.weight, spec.line("outputs")) for o in spec.outputs] \
        if outputs is None else [(*_output_arg(diagram, o), None) for o in outputs]
    ins, outs, weights = [], [], []
    for ref, line in ins_given:
        if not isinstance(ref, str):
            raise AnalysisError(f"[analysis] input {ref!r} must be a 'block.port' string", file=diagram.source)
        _check_ref(diagram, ref, "input", line)
        ins.append(ref)
    for ref, w, line in outs_given:
        _check_ref(diagram, ref, "output", line)
        b, p = ref.split(".")
        port = diagram.blocks[b].port(p)
        try:
            if isinstance(w, bool) or (isinstance(w, (list, tuple)) and any(isinstance(x, bool) for x in w)):
                raise TypeError
            w = np.broadcast_to(np.asarray(w, float), (port.size,)).copy()
        except (TypeError, ValueError, OverflowError):
            raise AnalysisError(f"[analysis] weight of output {ref!r} must be a number or {port.size} numbers, "
                                f"got {w!r}"[:300], file=diagram.source, line=line, block=b, port=p) from None
        if not np.all(np.isfinite(w)):
            raise AnalysisError(f"[analysis] weight of output {ref!r} must be finite", file=diagram.source,
                                line=line, block=b, port=p)
        outs.append(ref)
        weights.append(w)
    return Signals(ins, outs, weights)


def _output_arg(diagram, o) -> tuple[str, object]:
    """``(signal, weight)`` of an ``outputs=`` argument: ``"block.port"`` or ``{"signal", "weight"}``."""
    ref, w = (o.get("signal"), o.get("weight", 1.0)) if isinstance(o, dict) else (o, 1.0)
    if not isinstance(ref, str):
        raise AnalysisError(f"[analysis] output {o!r} needs a 'signal'", file=diagram.source)
    return ref, w


def _check_ref(diagram, ref: str, what: str, line: int | None = None) -> None:
    if ref.count(".") != 1:
        raise AnalysisError(f"[analysis] {what} {ref!r} must read 'block.port'", file=diagram.source, line=line)
    b, p = ref.split(".")
    if b not in diagram.blocks:
        raise AnalysisError(f"[analysis] {what} {ref!r}: no block {b!r} in the diagram", file=diagram.source,
                            line=line, block=b, port=p)
    blk = diagram.blocks[b]
    if p not in blk.outputs and p not in blk.inputs:
        raise AnalysisError(f"[analysis] {what} {ref!r}: block {b!r} ({blk.type_name}) has no port {p!r} "
                            f"(outputs: {', '.join(blk.outputs) or 'none'}; inputs: {', '.join(blk.inputs) or 'none'})",
                            file=diagram.source, line=line, block=b, port=p)
    if what == "output" and p not in blk.outputs:
        raise AnalysisError(f"[analysis] output {ref!r} is an input port; name the output that drives it",
                            file=diagram.source, line=line, block=b, port=p)


def _mode_model(diagram, sig: Signals, modes: dict[str, int], discrete: bool, op=None, added=(), extras=None,
                method: str = "auto", cache: dict | None = None, sparse: bool = False):
    """Closed-loop matrices at one joint mode.

    ``added`` output refs get extra input columns after w that *add* to
    those outputs (the injections of the moment form); ``extras``, a dict,
    receives the block models, the layout and the input map U = [UX, Uw].
    ``method`` is the co-simulation master's ("auto", "exact", "blockwise");
    ``cache`` keeps matrix exponentials between calls of one linearization;
    ``sparse``: a discrete model's A, B, C, D as CSR matrices (the moment form's extraction).
    """
    blocks = list(diagram.blocks.values())
    lay = layout(diagram, blocks)
    mats, methods = block_models(diagram, modes, op)
    S = stacked(blocks, mats, lay)
    M, outside = routing(diagram, lay)
    nw = sum((diagram.blocks[r.split(".")[0]].port(r.split(".")[1]).size for r in list(sig.inputs) + list(added)))
    # w injection: F into outputs (replacing them), E into inputs (added)
    F = sp.lil_matrix((lay.n_y, nw))
    E = sp.lil_matrix((lay.n_u, nw))
    replaced = np.zeros(lay.n_y, bool)
    k = 0
    for ref in sig.inputs:
        b, p = ref.split(".")
        blk = diagram.blocks[b]
        if p in blk.outputs:
            sl = lay.port_y[ref]
            for j, r in enumerate(range(sl.start, sl.stop)):
                F[r, k + j] = 1.0
            replaced[sl] = True
            k += blk.outputs[p].size
        else:
            sl = lay.port_u[ref]
            for j, r in enumerate(range(sl.start, sl.stop)):
                E[r, k + j] = 1.0
            k += blk.inputs[p].size
    for ref in added:
        sl = lay.port_y[ref]
        for j, r in enumerate(range(sl.start, sl.stop)):
            F[r, k + j] = 1.0
        k += sl.stop - sl.start
    F, E = F.tocsr(), E.tocsr()
    keep = sp.diags((~replaced).astype(float))
    Cc, Cd, D = keep @ S["Cc"], keep @ S["Cd"], keep @ S["D"]
    # y = (I - D M)^-1 (Cc xc + Cd xd + (D E + F) w)
    # all of it sparse: the outputs and inputs as functions of (x, w) touch few blocks each
    Yx = solve_outputs(D, M, Cc, dense=False)
    Yd = solve_outputs(D, M, Cd, dense=False)
    Yw = solve_outputs(D, M, (D @ E + F), dense=False)
    Ux, Ud, Uw = (M @ Yx).tocsr(), (M @ Yd).tocsr(), (M @ Yw + E).tocsr()
    # performance outputs
    zrows, zw = [], []
    for ref, w in zip(sig.outputs, sig.weights):
        sl = lay.port_y[ref]
        zrows.extend(range(sl.start, sl.stop))
        zw.extend(w)
    Wz = np.asarray(zw, float)[:, None]       # diag(w) z as a row scaling (a 2000×2000 product before)
    if sparse and discrete:
        Cz = sp.csr_matrix(sp.hstack([Yx[zrows], Yd[zrows]]).multiply(Wz)) if zrows else \
            sp.csr_matrix((0, lay.n_xc + lay.n_xd))
        Dz = sp.csr_matrix(Yw[zrows].multiply(Wz)) if zrows else sp.csr_matrix((0, nw))
    else:
        Cz = Wz * sp.hstack([Yx[zrows], Yd[zrows]]).toarray() if zrows else np.zeros((0, lay.n_xc + lay.n_xd))
        Dz = Wz * Yw[zrows].toarray() if zrows else np.zeros((0, nw))
    UX = sp.hstack([Ux, Ud]).tocsr()
    if extras is not None:
        extras.update(mats=mats, lay=lay, UX=UX, Uw=Uw)
    if not discrete:
        A = S["Acc"].toarray() + (S["Bc"] @ Ux).toarray()
        B = (S["Bc"] @ Uw).toarray()
        return A, B, Cz[:, :lay.n_xc], Dz, lay, methods
    YX = sp.hstack([Yx, Yd]).tocsr()        # all outputs at t_k as functions of [xc; xd]
    A, B = held_step(diagram, blocks, lay, mats, S, (YX, Yw, E, F, replaced), UX, Uw, method, cache, sparse)
    return A, B, Cz, Dz, lay, methods



def joint_modes(diagram):
    """Channels, joint mode tuples (first channel most significant), joint transition matrix."""
    chans = diagram.channels
    if not chans:
        return [], [()], np.ones((1, 1))
    tuples = list(itertools.product(*[range(c.n_modes) for c in chans]))
    P = np.ones((1, 1))
    for c in chans:
        P = np.kron(P, c.mode_transition())
    return chans, tuples, P


def influencing_blocks(diagram, sig: Signals) -> set[str]:
    """Blocks whose states can reach a performance output (structurally).

    Walks the connections backwards from the blocks of the outputs; a port
    replaced by an exogenous input cuts the walk.  Other blocks' states can
    neither move z nor any kept state, so dropping them leaves the
    input-output behaviour unchanged (e.g. the leader's open-loop
    integrators when w replaces the leader's position).
    """
    replaced = {r for r in sig.inputs if r.split(".")[1] in diagram.blocks[r.split(".")[0]].outputs}
    return diagram.upstream([r.split(".")[0] for r in sig.outputs if r not in replaced], cut=replaced)


def _state_names(d, is_disc: bool) -> tuple[list[str], list[str]]:
    """State names [xc; xd] of the linearization and the block owning each."""
    names = [f"{b}.{s}[{i}]" if st.size > 1 else f"{b}.{s}" for b, blk in d.blocks.items()
             for s, st in blk.continuous_states.items() for i in range(st.size)]
    owner = [b for b, blk in d.blocks.items() for st in blk.continuous_states.values() for _ in range(st.size)]
    if is_disc:
        names += [f"{b}.{s}[{i}]" if st.size > 1 else f"{b}.{s}" for b, blk in d.blocks.items()
                  for s, st in blk.discrete_states.items() for i in range(st.size)]
        owner += [b for b, blk in d.blocks.items() for st in blk.discrete_states.values() for _ in range(st.size)]
    return names, owner


def _moment(d, sig, chans, op, names, idx, insist, method, cache):
    """The moment form of a diagram with independent Bernoulli links, or None to enumerate instead."""
    def model(modes, added, extras, sparse=False):
        return _mode_model(d, sig, modes, True, op, added, extras, method, cache, sparse)
    try:
        return moment_form(d, sig, chans, True, op, names, idx, model)
    except NotAffine as e:
        if insist or 2 ** len(chans) > MAX_ENUMERATED_MODES:
            raise AnalysisError(f"{e.detail}; {len(chans)} links would need 2^{len(chans)} modes, more than "
                                f"{MAX_ENUMERATED_MODES}", file=d.source) from None
        return None


def _check_enumerable(d, chans) -> None:
    """Refuse before enumerating more joint channel modes than MAX_ENUMERATED_MODES."""
    n_joint = int(np.prod([c.n_modes for c in chans])) if chans else 1
    if n_joint > MAX_ENUMERATED_MODES:
        kinds = sorted({type(c).__name__ for c in chans})
        raise AnalysisError(f"{len(chans)} channels ({', '.join(kinds)}) have {n_joint} joint modes, more than "
                            f"{MAX_ENUMERATED_MODES}: only independent Bernoulli links avoid the enumeration "
                            "(the moment form); Markov (Gilbert–Elliott) links keep the product chain",
                            file=d.source)


def linearize(diagram, *, inputs=None, outputs=None, discrete: bool | None = None, op=None,
              prune: bool = True, reduce: bool = True, moment: bool | None = None, method: str = "auto",
              params=None):
    """Linearize a diagram into a (one- or many-mode) :class:`~meshflight.solvers.mjls.MJLS`.

    Parameters
    ----------
    diagram : Diagram
    inputs, outputs : list, optional
        Exogenous inputs w and performance outputs z (default: the
        topology's ``[analysis]`` table).  See the module docstring.
    discrete : bool, optional
        Force a discrete model at the communication step even for a
        continuous diagram (default: discrete iff the diagram has discrete
        blocks or channels).
    op : dict, optional
        Operating point ``{block: (xc, xd, u)}``; blocks it does not name sit at the initial
        condition.  Unknown block names and entries of the wrong size are an
        :class:`~meshflight.errors.AnalysisError`.
    prune : bool
        Drop the states of blocks that cannot reach any performance output
        (see :func:`influencing_blocks`); only when outputs are given.
    reduce : bool
        Also remove the subspace that is unobservable from z in every mode
        (:func:`unobservable_subspace`), e.g. a common translation of the whole
        formation, which no spacing error sees.  The input–output behaviour
        w → z is unchanged; stability and norms then describe the formation
        rather than its absolute position.  The kept coordinates are
        ``m.basis`` (columns in terms of ``m.full_state_names``); only modes
        that can occur are considered (:func:`active_modes`).

    moment : bool, optional
        With two or more independent Bernoulli links, return the moment form
        :class:`~meshflight.solvers.mjls_links.IndependentLinksMJLS` (k + 1
        terms instead of 2^k modes).  None (default): the moment form when
        the closed loop is affine in the links' flags (checked), else the
        enumerated modes; True: the moment form or an error; False: always
        enumerate.

    method : {"auto", "exact", "blockwise"}
        The co-simulation master's discretization, which the linearization
        reproduces (:func:`~meshflight.solvers.cosim.simulate`): ``exact``
        advances the LTI continuous blocks as one system, ``blockwise`` each
        block alone with its inputs held; ``auto`` is exact up to
        :data:`~meshflight.solvers.interconnect.EXACT_STATE_LIMIT` states.
    params : ParameterContext, optional
        Evaluate the blocks at these values (:meth:`Diagram.in_context
        <meshflight.topologies.diagram.Diagram.in_context>`: no rebuilt block, no compile).

    Returns
    -------
    MJLS or IndependentLinksMJLS
        ``dt = 0`` for a continuous model.  Attributes ``state_names``,
        ``input_names``, ``output_names``, ``mode_labels``, ``channels`` and
        ``jacobian_method`` describe it.
    """
    from .mjls import MJLS
    d, op = _prepared(diagram, method, op, params)
    cache: dict = {}
    sig = _resolve(d, inputs, outputs)
    is_disc = d.is_discrete if discrete is None else bool(discrete)
    names, idx = _kept_states(d, sig, is_disc, prune)
    chans = d.channels
    if is_disc and independent_bernoulli(chans) and moment is not False:
        mf = _moment(d, sig, chans, op, names, idx, moment, method, cache)
        if mf is not None:
            return reduce_links(mf) if reduce and sig.outputs and mf.n_states else mf
    _check_enumerable(d, chans)
    chans, tuples, P = joint_modes(d)
    As, Bs, Cs, Ds, methods = _mode_matrices(d, sig, chans, tuples, idx, is_disc, op, method, cache)
    if len(tuples) > 1 and np.allclose(P, P[0:1, :]):
        Pm = P[0].copy()
    else:
        Pm = P
    m = MJLS(A=As, B=Bs, C=Cs, D=Ds, P=Pm, dt=d.sample_time if is_disc else 0.0,
             provenance=_provenance(d, sig, names, chans, tuples, methods))
    if reduce and sig.outputs and m.n_states:
        m = reduce_unobservable(m)
    return m


def _prepared(diagram, method: str, op, params):
    """The built diagram (at ``params``' values) and the checked operating point of a :func:`linearize` call."""
    d = diagram.build() if params is None else diagram.in_context(params)
    if method not in ("auto", "exact", "blockwise"):
        raise AnalysisError(f"method must be 'auto', 'exact' or 'blockwise', got {method!r}"[:200], file=d.source)
    return d, (None if op is None else _check_op(d, op))


def _kept_states(d, sig, is_disc: bool, prune: bool):
    """Names and indices of the states kept: all, or (``prune``) those of blocks reaching an output."""
    names, owner = _state_names(d, is_disc)
    idx = np.arange(len(names), dtype=np.intp)
    if prune and sig.outputs:
        keep = influencing_blocks(d, sig)
        idx = np.array([i for i, b in enumerate(owner) if b in keep], dtype=np.intp)
    return [names[i] for i in idx], idx


def _mode_matrices(d, sig, chans, tuples, idx, is_disc: bool, op, method: str, cache: dict):
    """(A, B, C, D) of every joint mode on the kept states, and the Jacobian methods used; finite or refused."""
    As, Bs, Cs, Ds = [], [], [], []
    methods: set[str] = set()
    for tup in tuples:
        modes = {c.name: m for c, m in zip(chans, tup)}
        A, B, C, D, lay, meth = _mode_model(d, sig, modes, is_disc, op, method=method, cache=cache)
        methods.update(meth)
        As.append(A[np.ix_(idx, idx)]); Bs.append(B[idx]); Cs.append(C[:, idx]); Ds.append(D)
    for M in As + Bs + Cs + Ds:
        if not np.all(np.isfinite(M)):
            raise AnalysisError("linearization produced non-finite matrices (is the operating point valid?)",
                                file=d.source)
    return As, Bs, Cs, Ds, methods


def active_modes(m) -> list[int]:
    """Modes that occur with positive probability (from θ(0) or the chain)."""
    P = np.asarray(m.P, float)
    P = np.tile(P, (m.n_modes, 1)) if P.ndim == 1 else P
    init = np.asarray(getattr(m, "initial", None) if getattr(m, "initial", None) is not None else P[0], float)
    reach = set(np.flatnonzero(init > 0))
    frontier = list(reach)
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(P[i] > 0):
            if j not in reach:
                reach.add(int(j))
                frontier.append(int(j))
    return sorted(int(i) for i in reach)


def reduce_unobservable(m):
    """Remove the subspace unobservable from z in every mode that can occur.

    The returned MJLS has the same modes and w → z behaviour.  Its states are
    coordinates ξ = basisᵀ x in an orthonormal basis of the complement (x =
    basis · ξ + an unobservable part; ``projection`` = basisᵀ), which keeps
    the H∞ certificates well conditioned.  Because an orthonormal complement
    fills the formation's block-triangular structure, the reduced model also
    carries ``sms_model``: the same quotient in coordinates that keep the
    structure (:func:`~._block_models.quotient_coordinates`; similar mode
    matrices, so the same second-moment spectrum), from which the SMS radius
    is computed block by block.  The unreduced model is kept as
    ``.unreduced`` so a sweep over loss probabilities can reduce again for
    the modes active at each p.
    """
    from .mjls import MJLS
    modes = active_modes(m)
    V = unobservable_subspace([m.A[i] for i in modes], [m.C[i] for i in modes])
    if not V.shape[1]:
        return m                    # nothing to remove: m.unreduced is m (or the model it was reduced from)
    n = m.n_states
    P = m.P[0] if m.is_iid else m.P
    Q = sla.null_space(V.T) if V.shape[1] < n else np.zeros((n, 0))
    pattern = np.zeros((n, n), dtype=bool)
    for i in modes:
        pattern |= m.A[i] != 0
    keep, piv, W = quotient_coordinates(V, pattern)
    k = keep.size
    z = [np.zeros((k, 1))] * m.n_modes, [np.zeros((1, k))] * m.n_modes, [np.zeros((1, 1))] * m.n_modes
    sms_model = MJLS([A[np.ix_(keep, keep)] - W @ A[np.ix_(piv, keep)] for A in m.A], *z, P, m.dt,
                     initial=m.initial)
    return m.replace(A=[Q.T @ A @ Q for A in m.A], B=[Q.T @ B for B in m.B], C=[C @ Q for C in m.C], P=P,
                     initial=None, state_names=[f"xi[{i}]" for i in range(Q.shape[1])],
                     basis=Q if m.basis is None else m.basis @ Q,       # a reduced model reduced again
                     projection=Q.T if m.projection is None else Q.T @ m.projection,
                     sms_model=sms_model, unreduced=m.unreduced)


def with_loss_probability(m, p: float, channel: str | None = None):
    """The same linearization with every Bernoulli channel's loss probability set to ``p``.

    Mode matrices do not depend on p, only the transition matrix does, so a
    sweep linearizes once.  ``channel`` restricts the change to one channel.
    Returns the model reduced for the modes active at this p.
    """
    if isinstance(m, IndependentLinksMJLS):
        return m.with_loss_probability(p, channel)
    return reduce_unobservable(m.with_loss_probability(p, channel))


def _provenance(d, sig, names, chans, tuples, methods):
    """The frozen description of a mode MJLS built from diagram ``d`` (no Block object is kept)."""
    from .mjls_model import ChannelInfo, Provenance
    return Provenance(
        source=d.source, state_names=names, full_state_names=names,
        input_names=signal_names(d, sig.inputs), output_names=signal_names(d, sig.outputs),
        mode_labels=[", ".join(f"{c.name}={c.mode_labels()[k]}" for c, k in zip(chans, t)) or "nominal"
                     for t in tuples],
        channels=[ChannelInfo.of(c) for c in chans], mode_tuples=tuples,
        jacobian_method="+".join(sorted(methods)) if methods else "exact")
