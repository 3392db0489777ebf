"""Per-block linear models at an operating point, and the unobservable subspace of a family of modes.

Shared by the linearizer (:mod:`.linearize`) and the moment-form extraction
(:mod:`._link_extraction`).
"""
from __future__ import annotations

import math

import numpy as np

from meshflight.components.errors import AnalysisError
from meshflight.components.stepping import BlackBox


def _operating_point(diagram):
    """States from the initial condition, inputs from one evaluation of the outputs at t = 0.

    The evaluation is the master's own (its feedthrough passes, :mod:`._step_order`).
    """
    from .cosim import _Engine
    eng = _Engine(diagram, record=[], method="blockwise")
    sig = eng.sig0.copy()
    theta = np.array([int(np.argmax(b.initial_mode_distribution())) for b in eng.channels], np.intp)
    eng.evaluate_outputs(0.0, sig, theta)
    op = {}
    for g in eng.groups:
        U = sig[g.in_idx]
        for i, n in enumerate(g.names):
            op[n] = (g.Xc[i].copy(), g.Xd[i].copy(), U[i].copy())
    return op


def _check_op(d, op) -> dict:
    """An operating point names blocks of the diagram, each with (xc, xd, u) of the right sizes (issue 18)."""
    import difflib
    if not isinstance(op, dict):
        raise AnalysisError(f"op must be a dict {{block: (xc, xd, u)}}, got {type(op).__name__}", file=d.source)
    out = {}
    for name, v in op.items():
        if name not in d.blocks:
            close = difflib.get_close_matches(str(name), list(d.blocks), n=1)
            raise AnalysisError(f"op names {name!r}, which is not a block of the diagram"
                                + (f" (did you mean {close[0]!r}?)" if close else ""), file=d.source, block=str(name))
        b = d.blocks[name]
        n_u = sum(p.size for p in b.inputs.values())
        try:
            xc, xd, u = (np.asarray(x, dtype=float).reshape(-1) for x in v)
        except (TypeError, ValueError, OverflowError):
            raise AnalysisError(f"op[{name!r}] must be three numeric vectors (xc, xd, u)", file=d.source,
                                block=name) from None
        if (xc.size, xd.size, u.size) != (b.n_cont, b.n_disc, n_u):
            raise AnalysisError(f"op[{name!r}] has sizes ({xc.size}, {xd.size}, {u.size}); block {name!r} needs "
                                f"(xc, xd, u) of sizes ({b.n_cont}, {b.n_disc}, {n_u})", file=d.source, block=name)
        if not (np.all(np.isfinite(xc)) and np.all(np.isfinite(xd)) and np.all(np.isfinite(u))):
            raise AnalysisError(f"op[{name!r}] is not finite", file=d.source, block=name)
        out[name] = (xc, xd, u)
    return out


def flag_inputs(diagram, b, u, modes: dict[str, int] | None):
    """``u`` with every input fed by a channel's ``received`` output set to that channel's flag in ``modes``.

    A controller that switches on the flag (policy ``flag``) is bilinear in
    it; its Jacobian in a mode must be taken at that mode's flag, not at the
    operating point's (which is one mode's).  Without this the lost modes
    of a ``flag`` formation linearized exactly like ``hold``.
    """
    if not modes:
        return u
    out, k = None, 0
    for name, port in b.inputs.items():
        src = diagram.connections.get((b.name, name))
        if src is not None and src[1] == "received" and src[0] in modes:
            out = np.array(u, dtype=float, copy=True) if out is None else out
            out[k:k + port.size] = float(diagram.blocks[src[0]].received(modes[src[0]]))
        k += port.size
    return u if out is None else out


def block_model(diagram, b, th: int, op=None, modes=None) -> tuple[dict, str, dict | None]:
    """Linear model of one block at mode ``th``: (matrices, Jacobian method, operating point used).

    ``modes`` (channel name → mode) sets the inputs read from channels' flags (:func:`flag_inputs`).
    A :class:`~meshflight.components.stepping.BlackBox` (an FMU) linearizes itself; every other
    block from its casadi Jacobians (exactly, and without an operating point when affine).
    """
    if isinstance(b, BlackBox):
        if op is None or b.name not in op:   # blocks missing from a given op sit at the initial condition
            op = {**_operating_point(diagram), **(op or {})}
        xc, xd, u = op[b.name]
        m = b.linearize_block(xc, xd, flag_inputs(diagram, b, u, modes), th)
        return m, m.get("method", "central"), op
    cb = b.compiled()
    if cb.is_affine:
        return cb.affine(th), "exact", op
    if op is None or b.name not in op:
        op = {**_operating_point(diagram), **(op or {})}
    xc, xd, u = op[b.name]
    J = [np.array(M, float) for M in cb.jac_fn(0.0, xc, xd, flag_inputs(diagram, b, u, modes), th)]
    return (dict(Acc=J[0], Acd=J[1], Bc=J[2], Adc=J[3], Add=J[4], Bd=J[5], Cc=J[6], Cd=J[7], D=J[8]),
            "exact", op)


def block_mode(b, modes: dict[str, int]) -> int:
    """The mode a block reads: its own (a channel), its ``mode_of`` channel's, or 0."""
    return modes.get(b.name, modes.get(b.mode_of, 0) if b.mode_of else 0)


def block_models(diagram, modes: dict[str, int], op=None) -> tuple[dict, list[str]]:
    """Linear model of every block at the operating point and channel modes.

    Returns the per-block matrices and the list of Jacobian methods used
    ("exact" for casadi blocks, "directional"/"central" for FMUs).
    """
    mats, methods = {}, set()
    for b in diagram.blocks.values():
        mats[b.name], method, op = block_model(diagram, b, block_mode(b, modes), op, modes)
        methods.add(method)
    return mats, sorted(methods)


def unobservable_subspace(As, Cs, tol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis of the largest subspace V with A_i V ⊆ V and C_i V = 0 for every mode.

    V_0 = ∩ ker C_i, V_{k+1} = V_k ∩ ∩_i A_i⁻¹ V_k (at most n steps).
    """
    n = As[0].shape[0]
    if n == 0:
        return np.zeros((0, 0))
    C = np.vstack(Cs) if Cs[0].shape[0] else np.zeros((0, n))
    scale = max(1.0, max(np.abs(A).max() for A in As), np.abs(C).max() if C.size else 1.0)

    def null(M):
        if M.shape[0] == 0:
            return np.eye(M.shape[1])
        u, sv, vt = np.linalg.svd(M, full_matrices=True)
        rank = int((sv > tol * scale * max(M.shape)).sum())
        return vt[rank:].T

    V = null(C)
    for _ in range(n):
        if V.shape[1] == 0:
            break
        # x ∈ V with A_i x ∈ V  ⇔  (I − V Vᵀ) A_i V c = 0
        Pperp = np.eye(n) - V @ V.T
        W = null(np.vstack([Pperp @ A @ V for A in As]))
        if W.shape[1] == V.shape[1]:
            break
        V = np.linalg.qr(V @ W)[0] if W.shape[1] else np.zeros((n, 0))
    return V


def observable_basis(A: np.ndarray, C: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis of the observable subspace span{Cᵀ, AᵀCᵀ, (Aᵀ)²Cᵀ, …} by block Krylov.

    Each new block AᵀQ_new is orthogonalized twice against the basis (classical Gram–Schmidt with
    re-orthogonalization) and its directions kept above ``tol`` × the scale (QR with column norms),
    so the cost is a few products with A per step — O(n² · dim) instead of one SVD of the
    stacked observability conditions per step.  The unobservable subspace is its orthogonal
    complement.
    """
    n = A.shape[0]
    if n == 0 or C.shape[0] == 0:
        return np.zeros((n, 0))
    scale = max(1.0, float(np.abs(A).max()), float(np.abs(C).max()))
    import scipy.linalg as sla
    import scipy.sparse as sp
    At = sp.csr_matrix(A.T) if np.count_nonzero(A) < 0.2 * A.size else A.T

    def new_directions(X, Q):
        for _ in range(2):
            if Q.shape[1]:
                X = X - Q @ (Q.T @ X)
        if X.shape[1] == 0:
            return X
        # rank-revealing QR (LAPACK geqp3): |R_jj| decreasing, several times cheaper than an SVD here
        Qx, Rx, _ = sla.qr(X, mode="economic", pivoting=True)
        d = np.abs(np.diag(Rx))
        return Qx[:, d > tol * scale * max(1.0, math.sqrt(n))]
    Q = new_directions(C.T.astype(float), np.zeros((n, 0)))
    block = Q
    while block.shape[1] and Q.shape[1] < n:
        block = new_directions(np.asarray(At @ block), Q)
        Q = np.hstack([Q, block])
    return Q


#: entries of the pivot map W below this (relative) are the rounding of the SVD basis, not couplings
W_ROUNDING = 1e-11


def quotient_coordinates(V: np.ndarray, pattern: np.ndarray, tol: float = 1e-6):
    """Coordinates for removing an invariant subspace V without destroying the block-triangular structure.

    Picks dim V *pivot* coordinates P, as far upstream as possible (the
    first diagonal blocks of ``pattern``'s triangular form, largest |V|
    entries first) with V[P] well conditioned, and returns ``(keep, P, W)``
    with W = V[keep] V[P]⁻¹.  With x = E_keep ξ + V a, an A with AV ⊆ V
    acts on ξ as A[keep, keep] − W A[P, keep] (and B as B[keep] − W B[P]; a
    C with CV = 0 as C[:, keep]).  The correction only adds entries from the
    pivots' block to the blocks below it, so the reduced matrices keep the
    triangular form — an orthonormal complement fills them instead (the
    10×10 mesh became one 1500-state block).  Every complement gives a
    similar quotient: spectra, radii and norms are the same.
    """
    from ._mjls_structure import triangular_blocks
    n, r = V.shape
    if r == 0:
        return np.arange(n), np.zeros(0, dtype=int), np.zeros((n, 0))
    scale = float(np.abs(V).max())
    chosen: list[int] = []
    for blk in triangular_blocks([pattern.astype(float)]):
        for i in sorted(blk, key=lambda i: -float(np.abs(V[i]).max())):
            if np.abs(V[i]).max() <= tol * scale:
                break
            trial = V[chosen + [int(i)]]
            s = np.linalg.svd(trial, compute_uv=False)
            if s[-1] > tol * scale:
                chosen.append(int(i))
                if len(chosen) == r:
                    break
        if len(chosen) == r:
            break
    if len(chosen) < r:
        raise AnalysisError("reducing the unobservable subspace: no well-conditioned pivot coordinates")
    P = np.array(chosen, dtype=int)
    keep = np.setdiff1d(np.arange(n), P)
    W = V[keep] @ np.linalg.inv(V[P])
    # V is an orthonormal basis from an SVD, so its entries carry ~1e-16 of every direction; W's
    # exact zeros (a direction that does not touch a state) come out as that rounding, and would
    # couple every block.  Below W_ROUNDING they are zeros.
    W[np.abs(W) < W_ROUNDING * max(1.0, float(np.abs(W).max()))] = 0.0
    return keep, P, W
