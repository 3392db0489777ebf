"""Second-moment radius of an MJLS, block by block when the modes share a triangular structure.

:func:`second_moment_radius` (behind :func:`meshflight.solvers.mjls.second_moment_radius`)
finds the common block-triangular structure (:func:`triangular_blocks`) and
takes the largest radius of the diagonal blocks (:func:`blockwise_radius`),
each computed by the kernel :func:`operator_radius` (dense Kronecker or
ARPACK); without structure the kernel runs on the whole operator.

Formation meshes built from predecessor and leader–predecessor patterns are
directed acyclic: information flows from the leader down the mesh and never
back.  Under one permutation of the states, every mode matrix A_i is then
block lower-triangular, the diagonal blocks being the strongly connected
components (SCCs) of the union sparsity graph of all A_i (edge c → r when
some |A_i[r, c]| > tol).  A topological order of the condensation of that
graph puts a block after every block it depends on.

Why the second-moment radius splits (used by
:func:`meshflight.solvers.mjls.second_moment_radius`).  Partition V_j into
blocks V_j,IJ.  The second-moment operator (Costa & Fragoso 1993; thesis
§5.4), L(V)_j = Σ_i p_ij A_i V_i A_iᵀ, maps block (I, J) to

    L(V)_j,IJ = Σ_i p_ij Σ_{K ≤ I, M ≤ J} A_i,IK V_i,KM A_i,JMᵀ,

so ordering the block pairs (I, J) by any linear extension of the product
order makes L block-triangular, with diagonal operators
L_IJ(V)_j = Σ_i p_ij A_i,II V_i A_i,JJᵀ.  Hence spec L = ∪ spec L_IJ.  The
pure blocks L_II are the second-moment operators of the sub-MJLS
(A_i,II, P).  A mixed block is no larger: for that sub-MJLS run on
x = (x_I, x_J) with block-diagonal modes, the mixed moments
E[x_I(k) x_J(k)ᵀ 1{θ(k)=j}] evolve by L_IJ, and by Cauchy–Schwarz
‖E[x_I x_Jᵀ 1{θ=j}]‖ ≤ (E‖x_I‖² E‖x_J‖²)^½, which grows like
(ρ_II ρ_JJ)^{k/2}.  The initial moments x_I(0) x_J(0)ᵀ δ_{j,θ(0)} span all
of L_IJ's domain, so ρ(L_IJ) ≤ (ρ_II ρ_JJ)^½ ≤ max(ρ_II, ρ_JJ) and

    ρ(L) = max_I ρ(L_II).

The same holds for i.i.d. modes, where L collapses to S ↦ Σ_j p_j A_j S A_jᵀ.
tests/test_mjls_structure.py checks it against the dense Kronecker matrix
(Pᵀ ⊗ I) blkdiag(A_i ⊗ A_i) on random block-triangular systems.

For the 10×10 UAV mesh (1504 states) the largest SCC has 10 states, so the
radius costs 204 dense eigenvalue problems of order ≤ 200 instead of an
ARPACK run on a 2.3-million-dimensional operator whose dominant eigenvalues
cluster at 0.998 (the leader's reference filter).
"""
from __future__ import annotations

import heapq

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sps
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from meshflight.components.errors import MeshflightError, SolverError

from . import _mjls_lowrank as _lr
from . import _mjls_riccati as _ric

__all__ = ["second_moment_radius", "operator_radius", "triangular_blocks", "mode_matrices", "sub_system",
           "block_radii", "blockwise_radius", "DENSE_SMS"]

DENSE_SMS = 1200      # N·n² up to which the Kronecker matrix is formed


def _congruence(a):
    """S ↦ a S aᵀ for symmetric S; sparse products when a is large and sparse (UAV meshes: 1.4 % filled)."""
    if a.shape[0] >= 200 and np.count_nonzero(a) < 0.05 * a.size:
        s = sps.csr_matrix(a)
        return lambda S: np.asarray(s @ np.asarray(s @ S).T)
    return lambda S: a @ S @ a.T


def operator_radius(m) -> float:
    """ρ of the whole second-moment operator of ``m``, no structure used (the kernel per block).

    Dense eigenvalues of (Pᵀ ⊗ I_{n²}) blkdiag(A_i ⊗ A_i) (i.i.d.:
    Σ_j p_j A_j ⊗ A_j) for N·n² ≤ ``DENSE_SMS``, ARPACK on the matrix-free
    map otherwise (restricted to symmetric V, where the Perron eigenvalue
    lies; the i.i.d. map uses the low-rank mode deviations and sparse
    products when it can).
    """
    n = m.n_states
    if m.is_iid:
        modes = m._active()
        p = [m.P[0, j] for j in modes]
        A = [m.A[j] for j in modes]
        if len(modes) == 1:
            # one mode occurs: the operator is S ↦ A S Aᵀ, whose spectral radius is ρ(A)² exactly
            return float(np.max(np.abs(np.linalg.eigvals(A[0])))) ** 2 if n else 0.0
        size = n * n
        factors = _lr.deviation_factors(A, p) if size > DENSE_SMS else None
        if factors is not None:
            # Σ p_j A_j S A_jᵀ = Ā S Āᵀ + Σ_j U_j (VᵀSV) U_jᵀ: one product instead of N.
            U, V = factors
            mean = _congruence(sum(pj * a for pj, a in zip(p, A)))

            def op(v):
                S = v.reshape(n, n)
                S = 0.5 * (S + S.T)
                Z = V.T @ S @ V
                return (mean(S) + sum(u @ Z @ u.T for u in U)).reshape(-1)
        else:
            congs = [_congruence(a) for a in A]

            def op(v):
                S = v.reshape(n, n)
                S = 0.5 * (S + S.T)
                return sum(pj * c(S) for pj, c in zip(p, congs)).reshape(-1)

        def dense():
            return sum(pj * np.kron(a, a) for pj, a in zip(p, A))
    else:
        A, P, N = m.A, m.P, m.n_modes
        size = N * n * n

        congs = [_congruence(a) for a in A]

        def op(v):
            V = v.reshape(N, n, n)
            AV = [c(0.5 * (V[i] + V[i].T)) for i, c in enumerate(congs)]
            return np.stack([sum(P[i, j] * AV[i] for i in range(N) if P[i, j]) for j in range(N)]).reshape(-1)

        def dense():
            return np.kron(P.T, np.eye(n * n)) @ sla.block_diag(*[np.kron(a, a) for a in A])
    with _ric.blas_threads(_ric.threads_for(n)):
        if size <= DENSE_SMS:
            return float(np.abs(np.linalg.eigvals(dense())).max())
        L = spla.LinearOperator((size, size), matvec=op, dtype=float)
        v0 = np.tile(np.eye(n).reshape(-1), size // (n * n))   # PSD start: the Perron vector is PSD
        try:
            vals = spla.eigs(L, k=3, which="LM", v0=v0, tol=1e-10, ncv=min(size - 1, 40), maxiter=5000,
                             return_eigenvectors=False)
        except spla.ArpackNoConvergence as e:
            if len(e.eigenvalues) == 0:
                raise SolverError("sms: ARPACK did not converge on the second-moment operator",
                                  status="numerical_trouble") from e
            vals = e.eigenvalues
        return float(np.abs(vals).max())


def second_moment_radius(m, use_structure: bool = True) -> float:
    """ρ of the second-moment operator: block-wise when ``use_structure`` finds blocks, else :func:`operator_radius`.

    A reduced model's ``sms_model`` (the same quotient in structure-keeping coordinates, similar mode
    matrices) is used for the structure.
    """
    if use_structure:
        m = getattr(m, "sms_model", None) or m
    if use_structure and len(blocks := triangular_blocks(mode_matrices(m))) > 1:
        return blockwise_radius(m, operator_radius, blocks)
    return operator_radius(m)


def triangular_blocks(A, tol: float = 0.0) -> list[np.ndarray]:
    """Blocks of the common block lower-triangular form of the square matrices ``A``.

    Parameters
    ----------
    A : sequence of array_like
        The mode matrices A_i, all n×n.
    tol : float
        An entry counts as structurally nonzero when |A_i[r, c]| > ``tol``.
        The default 0 keeps the decomposition exact; a positive value drops
        couplings below it, which changes the system.

    Returns
    -------
    blocks : list of ndarray of int
        State indices of each diagonal block (the SCCs of the union graph),
        each sorted, in a topological order: for every i and every pair of
        blocks I before J, ``A_i[np.ix_(blocks[I], blocks[J])]`` has no entry
        above ``tol``.  Ties are broken by the smallest state index, so an
        already triangular ordering is kept.  One block means no structure.

    Raises
    ------
    MeshflightError
        No matrix, a matrix that is not square, or sizes that differ.
    """
    mats = [np.asarray(a) for a in A]
    if not mats:
        raise MeshflightError("triangular_blocks: no matrices given")
    n = mats[0].shape[0] if mats[0].ndim == 2 else -1
    for i, a in enumerate(mats):
        if a.shape != (n, n):
            raise MeshflightError(f"triangular_blocks: A[{i}] has shape {a.shape}; expected square "
                                  f"({n}, {n}) like A[0]")
    if n <= 1:
        return [np.arange(n)]
    pattern = np.zeros((n, n), dtype=bool)
    for a in mats:
        pattern |= np.abs(a) > tol
    rows, cols = np.nonzero(pattern)
    # csgraph reads entry (u, v) as an edge u → v; x_c drives x_r, so the edge is c → r
    graph = sps.csr_matrix((np.ones(rows.size, dtype=np.int8), (cols, rows)), shape=(n, n))
    k, label = connected_components(graph, directed=True, connection="strong")
    if k == 1:
        return [np.arange(n)]
    members = [[] for _ in range(k)]
    for s, c in enumerate(label):
        members[c].append(s)
    # condensation edges label[c] → label[r]; Kahn's algorithm, smallest first state first
    cross = label[cols] != label[rows]
    edges = sps.csr_matrix((np.ones(int(cross.sum()), dtype=np.int8), (label[cols[cross]], label[rows[cross]])),
                           shape=(k, k))
    edges.sum_duplicates()
    edges.data[:] = 1
    indeg = np.asarray(edges.sum(axis=0)).ravel()
    first = [m[0] for m in members]
    ready = [(first[c], c) for c in range(k) if indeg[c] == 0]
    heapq.heapify(ready)
    order = []
    while ready:
        _, c = heapq.heappop(ready)
        order.append(c)
        for d in edges.indices[edges.indptr[c]:edges.indptr[c + 1]]:
            indeg[d] -= 1
            if indeg[d] == 0:
                heapq.heappush(ready, (first[d], d))
    return [np.array(members[c], dtype=int) for c in order]


def mode_matrices(m) -> list[np.ndarray]:
    """The A_i that enter the second-moment operator of ``m``: modes of zero probability are left out when i.i.d."""
    return [m.A[j] for j in m._active()]


def sub_system(m, idx):
    """The sub-MJLS (A_i restricted to the states ``idx``, same P and initial distribution).

    B, C, D are zero with one input and one output: only A_i and P enter the
    second-moment radius.
    """
    idx = np.asarray(idx, dtype=int)
    k = idx.size
    A = [a[np.ix_(idx, idx)] for a in m.A]
    z = [np.zeros((k, 1))] * m.n_modes, [np.zeros((1, k))] * m.n_modes, [np.zeros((1, 1))] * m.n_modes
    # type(m) is the MJLS class: built without importing .mjls, which imports this module
    return type(m)(A, *z, m.P[0] if m.is_iid else m.P, m.dt, initial=m.initial)


def block_radii(m, radius, blocks=None) -> list[tuple[np.ndarray, float]]:
    """Second-moment radius of each diagonal block of ``m``.

    Parameters
    ----------
    m : MJLS
        The system.
    radius : callable
        ``radius(sub_mjls) -> float``, the radius of one block (the
        unstructured kernel of :func:`~meshflight.solvers.mjls.second_moment_radius`).
    blocks : list of ndarray, optional
        From :func:`triangular_blocks`; found from ``m`` when omitted.

    Returns
    -------
    list of (indices, radius)
        One pair per block, in the order of ``blocks``.  Blocks whose mode
        matrices are equal (identical vehicles) are computed once.
    """
    if blocks is None:
        blocks = triangular_blocks(mode_matrices(m))
    active = m._active()
    seen: dict[bytes, float] = {}
    out = []
    for idx in blocks:
        key = b"".join(np.ascontiguousarray(m.A[j][np.ix_(idx, idx)]).tobytes() for j in active)
        key = idx.size.to_bytes(8, "little") + key
        if key not in seen:
            seen[key] = float(radius(sub_system(m, idx)))
        out.append((idx, seen[key]))
    return out


def blockwise_radius(m, radius, blocks=None) -> float:
    """ρ of the second-moment operator of ``m`` as the largest of its diagonal blocks' (module docstring)."""
    return max(r for _, r in block_radii(m, radius, blocks))
