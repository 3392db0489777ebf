"""How one communication step is discretized for the linearizer: the co-simulation master's hold semantics.

The exact LTI set — the master's, from :func:`._step_order.step_order`
(``method="exact"``, or ``"auto"`` up to
:data:`~meshflight.solvers.interconnect.EXACT_STATE_LIMIT` states) — is split into
groups that no connection couples and each group is advanced as one system
with the outside signals held (:func:`_lti_rows`); every other continuous
block is advanced alone with its inputs held (:func:`_alone_rows`).  Matrix
exponentials are cached per distinct (A, B) within one linearization, with
their structural zeros kept exact.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from meshflight.components.discretize import zoh_matrices

from ._step_order import step_order
from .interconnect import layout, routing, solve_outputs, stacked


def _times_sparse(G: np.ndarray, S) -> np.ndarray:
    """G @ S for a small dense G and a sparse S, as a dense array."""
    return np.asarray((S.T @ G.T).T) if G.size else np.zeros((G.shape[0], S.shape[1]))


def _components(diagram, cset) -> list[list]:
    """The exact LTI set split into groups that no connection joins (advanced exactly, each alone).

    exp of a block-diagonal matrix is block-diagonal, so this changes no
    number; identical groups (the vehicles of a formation) share one
    exponential through the cache.
    """
    names = {b.name for b in cset}
    # only blocks that feed a continuous state of the set couple it (a spacing error that feeds only
    # sampled controllers does not): walk the set's connections backwards from its continuous blocks
    into: dict[str, set] = {}
    for (db, _), (sb, _) in diagram.connections.items():
        if db in names and sb in names:
            into.setdefault(db, set()).add(sb)
    feeding = {b.name for b in cset if b.n_cont}
    stack = list(feeding)
    while stack:
        for src in into.get(stack.pop(), ()):
            if src not in feeding:
                feeding.add(src)
                stack.append(src)
    names = feeding
    cset = [b for b in cset if b.name in names]
    parent = {n: n for n in names}

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a
    for (db, _), (sb, _) in diagram.connections.items():
        if db in names and sb in names:
            parent[find(db)] = find(sb)
    groups: dict[str, list] = {}
    for b in cset:
        groups.setdefault(find(b.name), []).append(b)
    return list(groups.values())


def _reach(A, Bin) -> np.ndarray:
    """Structural pattern of exp([[A, Bin], [0, 0]]): which state or input can reach which state."""
    n, m = Bin.shape
    R = np.zeros((n + m, n + m), dtype=np.float32)
    R[:n, :n] = A != 0
    R[:n, n:] = Bin != 0
    R[np.arange(n + m), np.arange(n + m)] = 1.0
    while True:          # squaring: the transitive closure in log₂(n) products
        R2 = ((R @ R) > 0).astype(np.float32)
        if np.array_equal(R2, R):
            return R[:n] > 0
        R = R2


def _foh_cached(cache, A, Bin, h):
    """:func:`~meshflight.components.discretize.zoh_matrices`, once per distinct (A, Bin) within one linearization.

    Entries that are structurally zero (no path in the graph of A from that
    state or input) are set to exactly zero: the Padé solve of ``expm``
    leaves ~1e-17 there, which hid the block-triangular structure of a
    platoon from the SMS solver.
    """
    key = (A.shape, Bin.shape, A.tobytes(), Bin.tobytes())
    if cache is None or key not in cache:
        Phi, G = zoh_matrices(A, Bin, h)
        mask = _reach(A, Bin)
        n = A.shape[0]
        val = (np.where(mask[:, :n], Phi, 0.0), np.where(mask[:, n:n + G.shape[1]], G, 0.0))
        if cache is None:
            return val
        cache[key] = val
    return cache[key]


def _lti_rows(diagram, cset, lay, mats, full, h, n, nw, cache):
    """Rows of A, B for one group of the exact LTI set: one system with the outside signals held (ZOH).

    Returns ``(rows, A_rows, B_rows)``, dense (an exponentiated group couples all its states).
    """
    YX, Yw, E, F, replaced = full
    clay = layout(diagram, cset)
    CS = stacked(cset, {b.name: mats[b.name] for b in cset}, clay)
    CM, coutside = routing(diagram, clay)
    # held columns: (a) outside signals, read from the full output solve; (b) w added into C-set inputs
    rows, cols, held_rows = [], [], []
    for r, src, c in coutside:
        rows.append(r)
        cols.append(len(held_rows))
        held_rows.append(lay.port_y[src].start + c)
    nh = len(held_rows)
    N = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(clay.n_u, nh))
    # rows of E for C-set inputs; C-set outputs replaced by w (F), as in the full solve above
    urows = np.concatenate([np.arange(lay.u[b.name].start, lay.u[b.name].stop) for b in cset]).astype(np.intp)
    yrows = np.concatenate([np.arange(lay.y[b.name].start, lay.y[b.name].stop) for b in cset]).astype(np.intp)
    Ec, Fc, rep_c = E[urows].toarray(), F[yrows].toarray(), replaced[yrows]
    keep_c = sp.diags((~rep_c).astype(float))
    Dc_, Cc_ = keep_c @ CS["D"], keep_c @ CS["Cc"]
    HY = (Dc_ @ N).toarray()
    CYx = solve_outputs(Dc_, CM, Cc_)
    CYh = solve_outputs(Dc_, CM, HY)
    CYw = solve_outputs(Dc_, CM, (Dc_ @ sp.csr_matrix(Ec)).toarray() + Fc)
    BM = (CS["Bc"] @ CM).toarray()
    Ac = CS["Acc"].toarray() + BM @ CYx
    Bh = BM @ CYh + (CS["Bc"] @ N).toarray()
    Bw = BM @ CYw + CS["Bc"].toarray() @ Ec
    Phi, Gh = _foh_cached(cache, Ac, np.hstack([Bh, Bw]), h)
    Gh, Gw = Gh[:, :nh], Gh[:, nh:]
    # map C-set states into the full state vector
    idx = np.concatenate([np.arange(lay.xc[b.name].start, lay.xc[b.name].stop) for b in cset if b.n_cont])
    cidx = np.concatenate([np.arange(clay.xc[b.name].start, clay.xc[b.name].stop) for b in cset if b.n_cont])
    Phi_full = np.zeros((len(idx), n))
    Phi_full[:, idx] = Phi[np.ix_(cidx, cidx)] if len(cidx) else Phi
    H_X = YX[held_rows].toarray() if nh else np.zeros((0, n))
    H_W = Yw[held_rows].toarray() if nh else np.zeros((0, nw))
    return idx, Phi_full + Gh[cidx] @ H_X, Gh[cidx] @ H_W + Gw[cidx]


def _alone_rows(blocks, lti_names, lay, mats, UX, Uw, h, n, cache):
    """Rows of A, B for the continuous blocks advanced alone with their inputs held (blockwise master).

    Φ_b on their own states, Γ_b on [xd_b; u_b], with u = U [x; w] — one sparse
    product for all of them (a 1000-car platoon has 3000 such blocks).
    Returns ``(rows, A_rows, B_rows)`` as sparse CSR rows (None when no block
    is advanced alone): each block's rows touch only its own states and
    what its inputs read.
    """
    ai, aj, av, gi, gj, gv, own = [], [], [], [], [], [], []
    start = 0
    for b in blocks:
        if b.n_cont and b.name not in lti_names:
            m = mats[b.name]
            xs, us = lay.xc[b.name], lay.u[b.name]
            nb_d = b.n_disc
            Bin = np.hstack([m["Acd"], m["Bc"]])
            Phi, G = _foh_cached(cache, np.asarray(m["Acc"], float), np.asarray(Bin, float), h)
            local = start + np.arange(xs.stop - xs.start)       # row numbers within the returned block
            start += local.size
            own.append(np.arange(xs.start, xs.stop))
            cols = np.arange(xs.start, xs.stop)
            if nb_d:
                cols = np.concatenate([cols, lay.n_xc + np.arange(lay.xd[b.name].start, lay.xd[b.name].stop)])
            Ad = np.hstack([Phi, G[:, :nb_d]])
            r, c = np.nonzero(Ad)
            ai.append(local[r])
            aj.append(cols[c])
            av.append(Ad[r, c])
            Gu = G[:, nb_d:]
            if Gu.size:
                r, c = np.nonzero(Gu)
                gi.append(local[r])
                gj.append(us.start + c)
                gv.append(Gu[r, c])
    if not own:
        return None
    cat = (lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt))
    Gall = sp.csr_matrix((cat(gv, float), (cat(gi, np.intp), cat(gj, np.intp))), shape=(start, lay.n_u))
    Aown = sp.csr_matrix((cat(av, float), (cat(ai, np.intp), cat(aj, np.intp))), shape=(start, n))
    return np.concatenate(own), (Aown + Gall @ UX).tocsr(), (Gall @ Uw).tocsr()


def held_step(diagram, blocks, lay, mats, S, full, UX, Uw, method: str, cache, sparse: bool = False):
    """(A, B) of one communication step: x⁺ = A x + B w for x = [xc; xd] (the master's hold semantics).

    ``full`` = (YX, Yw, E, F, replaced) of the whole diagram's output solve;
    ``S`` its stacked block matrices.  The rows come in pieces — each exact
    LTI group (dense), the blocks advanced alone and the discrete updates
    (sparse) — assembled into dense arrays, or with ``sparse`` into CSR
    matrices (a 1000-car platoon: 6000 states, ~10 nonzeros a row, where the
    dense A alone is 290 MB).
    """
    h = diagram.sample_time
    n = lay.n_xc + lay.n_xd
    nw = Uw.shape[1]
    pieces = []
    lti_names = set(step_order(diagram, method).exact)    # the master's exact set (one definition)
    for cset in _components(diagram, [b for b in blocks if b.name in lti_names]):
        if any(b.n_cont for b in cset):
            pieces.append(_lti_rows(diagram, cset, lay, mats, full, h, n, nw, cache))
    alone = _alone_rows(blocks, lti_names, lay, mats, UX, Uw, h, n, cache)
    if alone is not None:
        pieces.append(alone)
    if lay.n_xd:
        pieces.append((lay.n_xc + np.arange(lay.n_xd), (sp.hstack([S["Adc"], S["Add"]]) + S["Bd"] @ UX).tocsr(),
                       (S["Bd"] @ Uw).tocsr()))
    if not sparse:
        A, B = np.zeros((n, n)), np.zeros((n, nw))
        for rows, Ar, Br in pieces:
            A[rows] = Ar.toarray() if sp.issparse(Ar) else Ar
            B[rows] = Br.toarray() if sp.issparse(Br) else Br
        return A, B
    if not pieces:
        return sp.csr_matrix((n, n)), sp.csr_matrix((n, nw))
    missing = np.setdiff1d(np.arange(n), np.concatenate([p[0] for p in pieces]))
    if missing.size:            # rows no piece writes are zero, as in the dense assembly
        pieces.append((missing, sp.csr_matrix((missing.size, n)), sp.csr_matrix((missing.size, nw))))
    rows = np.concatenate([p[0] for p in pieces])
    order = np.empty(n, dtype=np.intp)
    order[rows] = np.arange(rows.size)          # each state row is in exactly one piece
    A = sp.vstack([sp.csr_matrix(p[1]) for p in pieces], format="csr")[order]
    B = sp.vstack([sp.csr_matrix(p[2]) for p in pieces], format="csr")[order]
    return A, B
