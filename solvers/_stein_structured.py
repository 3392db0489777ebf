"""A real Schur form of a block-triangular matrix from its diagonal blocks, for Stein solves at scale.

Formation meshes are directed acyclic (:mod:`._mjls_structure`): under the
permutation Π of :func:`~._mjls_structure.triangular_blocks`, read in reverse
topological order, the mean open loop Ā is block *upper* triangular,
Ā_p = Π Ā Πᵀ with diagonal blocks Ā_II of ≤ 10 states on the 10×10 UAV mesh.
With the small real Schur forms Ā_II = U_I T_I U_Iᵀ and U = blkdiag(U_I),

    Ā = Q T Qᵀ,   Q = Πᵀ U,   T = Uᵀ Ā_p U,

and T is upper quasi-triangular in real Schur canonical form: its blocks
below the diagonal are U_Iᵀ · 0 · U_J = 0 exactly and its diagonal blocks
are the T_I themselves.  This is a real Schur form in the sense the
Bartels–Stewart solver of :class:`~._mjls_lowrank.SchurStein` needs (the
eigenvalues are not sorted, which it does not need), obtained for Σ_I b_I³
flops and two products with a block-diagonal matrix instead of the ~25 n³
of a dense Schur reduction: at n = 1504, 0.3 s against 33 s on the two-core
machine (measured in this module's tests' benchmark, benchmarks/bench_links.py).

The closed loop of a Newton step, F̄ = Ā + B̄K, is not block triangular
(the disturbance enters at the leader and K feeds every state back to it);
:func:`open_loop_preconditioner` gives the exact open-loop solver, which
:class:`~._links_game.MomentStein` uses as GMRES preconditioner for F̄ and
the links' variance terms.  Nothing here is public API.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from . import _mjls_lowrank as _lr
from ._mjls_structure import triangular_blocks

__all__ = ["structured_schur", "structured_stein", "MAX_BLOCK"]

#: the structure is used when the largest diagonal block has at most this many states
#: (above, the per-block Schur forms approach the dense one's cost)
MAX_BLOCK = 200


def structured_schur(A, blocks=None):
    """(T, Q) with A = Q T Qᵀ, T upper quasi-triangular (real Schur canonical form), from A's block structure.

    Parameters
    ----------
    A : (n, n) array
        A real matrix, block lower-triangular after a permutation (the
        topological order of :func:`~._mjls_structure.triangular_blocks`).
    blocks : list of int arrays, optional
        That order's blocks (computed when omitted).

    Returns
    -------
    (T, Q) or None
        None when A is one block or has a diagonal block of more than
        MAX_BLOCK states (no useful structure).
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    blocks = triangular_blocks([A]) if blocks is None else blocks
    if n == 0 or len(blocks) == 1 or max(len(b) for b in blocks) > MAX_BLOCK:
        return None
    order = list(reversed(blocks))                 # reverse topological order: block upper triangular
    perm = np.concatenate(order)
    Ap = A[np.ix_(perm, perm)]
    U = np.zeros((n, n))
    Tdiag = []
    start = 0
    for b in order:
        s = slice(start, start + len(b))
        Tb, Ub = sla.schur(Ap[s, s], output="real")
        U[s, s] = Ub
        Tdiag.append((s, Tb))
        start += len(b)
    T = U.T @ Ap @ U
    for s, Tb in Tdiag:
        T[s, s] = Tb                               # the exact small Schur forms (T's rounding there is noise)
    T = np.triu(T, -1)
    sub = np.zeros(n, dtype=bool)                  # keep only the 2×2 blocks' subdiagonal entries
    for s, Tb in Tdiag:
        if Tb.shape[0] > 1:
            sub[s.start:s.stop - 1] = np.diag(Tb, -1) != 0.0
    d = np.diag(T, -1).copy()
    d[~sub[:-1]] = 0.0
    T = np.triu(T) + np.diag(d, -1)
    Q = np.zeros((n, n))
    Q[perm] = U
    return T, Q


def structured_stein(A, blocks=None):
    """A :class:`~._mjls_lowrank.SchurStein` for X − AᵀXA = R built from :func:`structured_schur`, or None."""
    ts = structured_schur(A, blocks)
    if ts is None:
        return None
    return _lr.SchurStein(A, schur=ts)
