"""Extraction of the moment form (:mod:`.mjls_links`) from a diagram with independent Bernoulli links.

One closed-loop evaluation at θ = 0 (every link lost) gives M₀; each link's
term M_i = L_i R_i comes from the same evaluation, as a linear fractional
representation of the blocks that read the link's flag (the channel itself,
and blocks with ``mode_of`` = the channel):

* R_i picks up what those blocks' matrices multiply — their own states and
  their inputs as functions of (x, w) — times the change of their matrices
  between θ_i = 0 and θ_i = 1 (ΔC, ΔD for the outputs, ΔA, ΔB for the
  discrete-state update);
* L_i is the response of (x⁺, z) to that change: extra input columns that
  add to the blocks' outputs (propagated through the whole interconnection
  and the zero-order hold exactly as the co-simulation does) and unit
  columns into their discrete states.

This is exact — A(θ) = M₀ + Σ θ_i M_i with no products θ_iθ_j — when (1) the
flag-dependent blocks have no continuous dynamics that depend on the flag
and (2) no flag-dependent block's input depends, through a chain of direct
feedthrough, on a flag-dependent block's output (that would multiply two
changes).  Both are checked; so is the result, against the full closed
loop at three flag vectors (all received, one link, a random pattern).  A
failed check raises :class:`NotAffine` and the linearizer enumerates modes
instead.
"""
from __future__ import annotations

import numpy as np

from meshflight.components.errors import AnalysisError

from ._block_models import block_mode, block_model, observable_basis, quotient_coordinates, unobservable_subspace
from .mjls_links import IndependentLinksMJLS, LinkTerm, Provenance

#: relative tolerance of the check against the full closed loop
CHECK_RTOL = 1e-9
_DYN_KEYS = ("Acc", "Acd", "Bc")
_OUT_KEYS = ("Cc", "Cd", "D")
_UPD_KEYS = ("Adc", "Add", "Bd")


class NotAffine(AnalysisError):
    """The closed loop is not affine in the links' flags: enumerate the modes instead."""


def independent_bernoulli(chans) -> bool:
    """Whether every channel is a two-mode i.i.d. Bernoulli link (mode 1 = received)."""
    from meshflight.components.channels import BernoulliChannel
    return len(chans) >= 2 and all(isinstance(c, BernoulliChannel) for c in chans)


def _readers(d, chans) -> dict[str, list]:
    out = {c.name: [c] for c in chans}
    for b in d.blocks.values():
        if b.mode_of and b.mode_of in out and b not in out[b.mode_of]:
            out[b.mode_of].append(b)
    for (db, _), (sb, sp) in d.connections.items():      # controllers switching on a channel's flag
        if sp == "received" and sb in out and d.blocks[db] not in out[sb]:
            out[sb].append(d.blocks[db])
    return out


def _compress(L, R):
    """Same product L R without the inner directions that vanish exactly (a zero column of L or row of R).

    A link's terms are the few scalars its channel carries (8 for a UAV
    broadcast, 2 for a held platoon packet), so no numerical rank cut is
    needed; exact zeros (the ``received`` flag's output, a lost component
    that nothing reads) are dropped.
    """
    keep = np.any(L != 0, axis=0) & np.any(R != 0, axis=1)
    return np.ascontiguousarray(L[:, keep]), np.ascontiguousarray(R[keep])


def moment_form(d, sig, chans, discrete: bool, op, names, keep_idx, model):
    """The :class:`IndependentLinksMJLS` of diagram ``d`` (unreduced, pruned to ``keep_idx``).

    ``model(modes, added, extras)`` evaluates the closed loop (the
    linearizer's mode model); ``names`` are the kept state names.
    """
    readers = _readers(d, chans)
    added = [f"{b.name}.{port}" for c in chans for b in readers[c.name] for port in b.outputs]
    extras: dict = {}
    lost = {c.name: 0 for c in chans}
    A, B, C, D, lay, methods = model(lost, added, extras, sparse=True)     # all CSR
    mats0, UX, Uw = extras["mats"], extras["UX"], extras["Uw"]
    Bcol, Dcol = B.tocsc(), D.tocsc()           # a link's injection columns, sliced 1000 times
    n, nw = A.shape[0], len(signal_names(d, sig.inputs))
    injected = Uw[:, nw:]
    col = {ref: nw + j for j, ref in enumerate(signal_names(d, added))}
    links = []
    for c in chans:
        Ls, Rs = [], []
        for b in readers[c.name]:
            on = {**lost, c.name: 1}
            m1 = block_model(d, b, block_mode(b, on), op, on)[0]
            delta = {k: np.asarray(m1[k], float) - np.asarray(mats0[b.name][k], float) for k in m1}
            if any(np.any(delta[k]) for k in _DYN_KEYS if k in delta):
                raise NotAffine(f"block {b.name!r} has continuous dynamics that depend on link {c.name!r}",
                                block=b.name)
            us = lay.u[b.name]
            if us.stop > us.start and injected[us].count_nonzero():
                raise NotAffine(f"the inputs of block {b.name!r} (reading link {c.name!r}) depend through direct "
                                "feedthrough on a flag-dependent block", block=b.name)
            pick = np.zeros((b.n_cont + b.n_disc + (us.stop - us.start), n + nw))
            xc, xd = lay.xc[b.name], lay.xd[b.name]
            pick[:b.n_cont, xc] = np.eye(b.n_cont)
            pick[b.n_cont:b.n_cont + b.n_disc, lay.n_xc + xd.start:lay.n_xc + xd.stop] = np.eye(b.n_disc)
            pick[b.n_cont + b.n_disc:, :n] = UX[us].toarray()
            pick[b.n_cont + b.n_disc:, n:] = Uw[us][:, :nw].toarray()
            out = np.hstack([delta["Cc"], delta["Cd"], delta["D"]])
            if np.any(out):
                Rs.append(out @ pick)
                cols = [col[r] for r in signal_names(d, [f"{b.name}.{p}" for p in b.outputs])]
                Ls.append(np.vstack([Bcol[:, cols].toarray(), Dcol[:, cols].toarray()]))
            upd = np.hstack([delta["Adc"], delta["Add"], delta["Bd"]])
            if b.n_disc and np.any(upd):
                Rs.append(upd @ pick)
                unit = np.zeros((n + C.shape[0], b.n_disc))
                unit[lay.n_xc + xd.start:lay.n_xc + xd.stop] = np.eye(b.n_disc)
                Ls.append(unit)
        L = np.hstack(Ls) if Ls else np.zeros((n + C.shape[0], 0))
        R = np.vstack(Rs) if Rs else np.zeros((0, n + nw))
        rows = np.concatenate([keep_idx, n + np.arange(C.shape[0])])
        cols = np.concatenate([keep_idx, n + np.arange(nw)])
        L, R = _compress(L[rows], R[:, cols])
        links.append(LinkTerm(c.name, float(c.params["p"]), L, R))
    sparse0 = (A[keep_idx][:, keep_idx], B[keep_idx][:, :nw], C[:, keep_idx], D[:, :nw])
    A0, B0, C0, D0 = (X.toarray() for X in sparse0)
    for X in (A0, B0, C0, D0):
        X.setflags(write=False)         # fresh and read-only: the moment form keeps them without a copy
    prov = Provenance(source=d.source, state_names=tuple(names), full_state_names=tuple(names),
                      input_names=tuple(signal_names(d, sig.inputs)),
                      output_names=tuple(signal_names(d, sig.outputs)),
                      jacobian_method="+".join(methods) if methods else "exact")
    mf = IndependentLinksMJLS(A0, B0, C0, D0, links, d.sample_time, prov)
    _check(mf, sparse0, chans, keep_idx, nw, model)
    return mf


def signal_names(d, refs) -> list[str]:
    """One name per scalar of the ports ``refs`` ("v1.y", or "m.y[0]", "m.y[1]", … for a vector port)."""
    out = []
    for r in refs:
        b, p = r.split(".")
        size = d.blocks[b].port(p).size
        out.extend([r] if size == 1 else [f"{r}[{i}]" for i in range(size)])
    return out


def _check(mf: IndependentLinksMJLS, sparse0, chans, keep_idx, nw, model, seed=0):
    """Compare the moment form with the full closed loop at three flag vectors (raises NotAffine).

    Entry by entry, in sparse arithmetic: the closed loop's A(θ), B(θ) come
    sparse from ``model`` and M₀ + Σ θ_i L_i R_i is formed from the sparse
    ``sparse0`` = (A₀, B₀, C₀, D₀) and the links' factors (a link touches a few
    states), so a 1000-car platoon is checked without a dense 6000² matrix.
    """
    import scipy.sparse as sps
    k, n = len(chans), mf.n_states
    rng = np.random.default_rng(seed)
    rand = rng.integers(0, 2, k)
    if k > 2 and rand.sum() < 2:
        rand[:2] = 1
    one = np.zeros(k, int)
    one[k // 2] = 1
    A0s, B0s, C0s, D0s = sparse0
    Ls = [sps.csr_matrix(t.L) for t in mf.links]
    Rs = [sps.csr_matrix(t.R) for t in mf.links]
    # every flag vector costs one closed-loop evaluation: the single-link check only for few links
    for theta in ((np.ones(k, int), one, rand) if k <= 8 else (np.ones(k, int), rand)):
        A, B, C, D, _, _ = model({c.name: int(t) for c, t in zip(chans, theta)}, (), None, sparse=True)
        on = np.flatnonzero(theta)
        LR = (sps.hstack([Ls[i] for i in on]) @ sps.vstack([Rs[i] for i in on])).tocsr() if on.size else \
            sps.csr_matrix((n + mf.n_outputs, n + mf.n_inputs))
        want = [A[keep_idx][:, keep_idx], B[keep_idx][:, :nw], C[:, keep_idx], D[:, :nw]]
        got = [A0s + LR[:n, :n], B0s + LR[:n, n:], C0s + LR[n:, :n], D0s + LR[n:, n:]]
        for W, G, name in zip(want, got, "ABCD"):
            scale = max(1.0, _absmax(W))
            err = _absmax(W - G)
            if err > CHECK_RTOL * scale:
                raise NotAffine(f"the moment form differs from the closed loop in {name} by {err:.3g} "
                                f"(flags {''.join(map(str, theta))}): the links interact")


def _absmax(X) -> float:
    """Largest |entry| of a dense or sparse matrix (0 when empty)."""
    import scipy.sparse as sps
    if sps.issparse(X):
        X = X.tocsr()
        return float(np.abs(X.data).max()) if X.nnz else 0.0
    X = np.asarray(X)
    return float(np.abs(X).max()) if X.size else 0.0


#: above this many stacked rows the reduction uses the sufficient LTI test (see reduce_links)
DENSE_REDUCTION_ROWS = 4000
#: above this many states only the marginal unobservable modes are removed, block by block
STRUCTURED_REDUCTION_STATES = 1000
#: diagonal blocks whose sub-MJLS radius is above 1 − MARGINAL are searched for unobservable modes
MARGINAL = 1e-6


def reduce_links(mf: IndependentLinksMJLS) -> IndependentLinksMJLS:
    """Remove a subspace V that no flag pattern lets z see: A(θ)V ⊆ V and C(θ)V = 0 for every θ.

    For an affine family that is A₀V ⊆ V, A_iV ⊆ V, C₀V = 0, C_iV = 0.
    Small models get the largest such V (as the enumeration would, over
    every mode); large ones the largest V with A₀V ⊆ V, C₀V = 0 and
    R_i V = 0 — which implies the conditions, costs one LTI computation
    instead of k + 1, and contains the formation's common translation
    (every link sees a translation as no change: R_i V = 0).  w → z is
    unchanged either way.
    """
    import scipy.linalg as sla
    n = mf.n_states
    terms = [(t.L[:n], t.R[:, :n], t.L[n:]) for t in mf.links]
    if (len(terms) + 1) * n <= DENSE_REDUCTION_ROWS:
        As = [mf.A0] + [mf.A0 + Lx @ Rx for Lx, Rx, _ in terms]
        Cs = [mf.C0] + [mf.C0 + Lz @ Rx for _, Rx, Lz in terms]
        V = unobservable_subspace(As, Cs)
    elif n <= STRUCTURED_REDUCTION_STATES:
        Q = observable_basis(mf.A0, np.vstack([mf.C0] + [Rx for _, Rx, _ in terms]))
        V = sla.null_space(Q.T) if Q.shape[1] < n else np.zeros((n, 0))
    else:
        V = marginal_unobservable(mf)
    if not V.shape[1]:
        return mf
    keep, P, W = quotient_coordinates(V, mf.structure())
    red = lambda X: X[keep] - W @ X[P]          # rows of an update: x⁺ in the structured coordinates
    pv = mf.provenance
    links = [LinkTerm(t.name, t.p, np.vstack([red(t.L[:n]), t.L[n:]]), np.hstack([t.R[:, keep], t.R[:, n:]]))
             for t in mf.links]
    A0 = mf.A0[np.ix_(keep, keep)] - W @ mf.A0[np.ix_(P, keep)]
    proj = np.eye(n)[keep]
    proj[:, P] -= W
    names = tuple(pv.state_names[i] for i in keep) if pv.state_names else ()
    structured = IndependentLinksMJLS(A0, red(mf.B0), mf.C0[:, keep], mf.D0, links, mf.dt, Provenance(
        source=pv.source, state_names=names, full_state_names=pv.full_state_names, input_names=pv.input_names,
        output_names=pv.output_names, basis=np.eye(n)[:, keep], jacobian_method=pv.jacobian_method,
        projection=proj))
    if n > STRUCTURED_REDUCTION_STATES:
        return structured           # an orthonormal basis would cost n³ and fill every matrix
    # the orthonormal complement keeps the H∞ certificates well conditioned (the structured
    # coordinates amplified the lower witness' error ×400 on the lossy platoon); SMS uses the other
    Q = sla.null_space(V.T)
    links = [LinkTerm(t.name, t.p, np.vstack([Q.T @ t.L[:n], t.L[n:]]), np.hstack([t.R[:, :n] @ Q, t.R[:, n:]]))
             for t in mf.links]
    prov = Provenance(source=pv.source, state_names=tuple(f"xi[{i}]" for i in range(Q.shape[1])),
                      full_state_names=pv.full_state_names, input_names=pv.input_names,
                      output_names=pv.output_names, basis=Q, jacobian_method=pv.jacobian_method, projection=Q.T)
    return IndependentLinksMJLS(Q.T @ mf.A0 @ Q, Q.T @ mf.B0, mf.C0 @ Q, mf.D0, links, mf.dt, prov, structured)

def marginal_unobservable(mf: IndependentLinksMJLS, tol: float = 1e-9) -> np.ndarray:
    """Unobservable modes on or outside the unit circle, found block by block (large formations).

    The union pattern of A₀ and the A_i is block lower-triangular (upstream
    blocks first).  Only a block whose own second-moment radius reaches
    1 − MARGINAL can make the formation fail SMS, so only those are
    searched: for each eigenvalue λ of Ā[b, b] with |λ|² ≥ 1 − MARGINAL, the
    eigenvector is extended downstream by block forward substitution,
    (Ā[d, d] − λI) x_d = −Ā[d, <d] x_{<d}, and kept when Āx = λx,
    R_i x = 0 for every link (so A(θ)x = λx for every flag pattern) and
    C₀x = 0 — an exactly invariant, unobservable direction (the common
    translation of a platoon: λ = 1).  Stable unobservable modes stay: they
    change neither the verdict nor the norms.  Costs a few small eigen- and
    block solves instead of an O(n³) observability computation.
    """
    import scipy.sparse as sps
    from . import _mjls_structure as _st
    from .mjls_links import block_radii
    n = mf.n_states
    blocks = _st.triangular_blocks([mf.structure().astype(float)])
    Abar = mf.mean()[0]          # Āx = λx with R_i x = 0 is A(θ)x = λx for every θ; Ā's held states are not marginal
    A = sps.csr_matrix(Abar)
    R = np.vstack([t.R[:, :n] for t in mf.links]) if mf.links else np.zeros((0, n))
    found = []
    for k, (b, radius) in enumerate(zip(blocks, block_radii(mf, blocks))):
        if radius < 1.0 - MARGINAL:
            continue
        lam, vec = np.linalg.eig(Abar[np.ix_(b, b)])
        for j in np.flatnonzero(np.abs(lam) ** 2 >= 1.0 - MARGINAL):
            x = np.zeros(n, dtype=complex)
            x[b] = vec[:, j]
            ok = True
            for d in blocks[k + 1:]:
                rhs = -(A[d] @ x)
                try:
                    x[d] = np.linalg.solve(Abar[np.ix_(d, d)] - lam[j] * np.eye(d.size), rhs)
                except np.linalg.LinAlgError:
                    ok = False           # λ is also a downstream eigenvalue: not decided here
                    break
            scale = max(1.0, float(np.abs(x).max()))
            if not ok or np.abs(A @ x - lam[j] * x).max() > tol * scale or (
                    R.size and np.abs(R @ x).max() > tol * scale) or np.abs(mf.C0 @ x).max() > tol * scale:
                continue
            found += [x.real, x.imag] if abs(lam[j].imag) > 0 else [x.real]
    if not found:
        return np.zeros((n, 0))
    U, sv, _ = np.linalg.svd(np.array(found).T, full_matrices=False)
    return U[:, sv > 1e-12 * sv[0]]

