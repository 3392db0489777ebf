"""Linear interconnection algebra shared by the co-simulation master and the linearizer.

Both need the same two things from a diagram:

* the **partition** into the *LTI continuous set* (blocks that are affine, time
  invariant, single-mode and without discrete states: vehicles, transfer
  functions, gains, sums, sensors) and the *held* blocks (discrete blocks,
  channels, sources, nonlinear and FMU blocks), whose outputs are held over a
  communication step;
* the **composition** of a set of affine blocks into one linear system, by
  eliminating the algebraic relations u = M y (+ injections) — possible
  because the diagram has no algebraic loop.

The LTI continuous set is advanced *as one system*, exactly (matrix
exponential), with the held signals zero-order held and the signals of
time-only sources first-order held.  This makes the co-simulation of an LTI
diagram exact at the sample instants for piecewise-linear sources whose
breakpoints lie on the grid, and it is precisely the discretization the
linearizer uses for sampled diagrams.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from meshflight.components.discretize import foh_matrices  # noqa: F401  (imported from here by the master and linearizer)

#: above this many states in the LTI continuous set the master advances
#: blocks one by one (Gauss–Seidel, batched) instead of as one system
EXACT_STATE_LIMIT = 1200


def is_lti_continuous(block) -> bool:
    """True for blocks advanced with the LTI continuous set."""
    cb = block.compiled()
    return cb.is_affine and not cb.time_varying and block.n_modes == 1 and not block.is_discrete


def is_source(block) -> bool:
    """Blocks whose outputs are functions of time only (first-order held)."""
    cb = block.compiled()
    return cb.time_varying and not block.inputs and block.n_cont == 0 and block.n_disc == 0


@dataclass
class Layout:
    """Offsets of every block's states, inputs and outputs in stacked vectors."""

    xc: dict
    xd: dict
    u: dict
    y: dict
    n_xc: int
    n_xd: int
    n_u: int
    n_y: int
    port_y: dict   # "block.port" -> slice in y
    port_u: dict   # "block.port" -> slice in u


def layout(diagram, blocks=None) -> Layout:
    blocks = list(diagram.blocks.values()) if blocks is None else blocks
    xc, xd, u, y, port_y, port_u = {}, {}, {}, {}, {}, {}
    kc = kd = ku = ky = 0
    for b in blocks:
        xc[b.name] = slice(kc, kc + b.n_cont)
        kc += b.n_cont
        xd[b.name] = slice(kd, kd + b.n_disc)
        kd += b.n_disc
        s = ku
        for n, p in b.inputs.items():
            port_u[f"{b.name}.{n}"] = slice(ku, ku + p.size)
            ku += p.size
        u[b.name] = slice(s, ku)
        s = ky
        for n, p in b.outputs.items():
            port_y[f"{b.name}.{n}"] = slice(ky, ky + p.size)
            ky += p.size
        y[b.name] = slice(s, ky)
    return Layout(xc, xd, u, y, kc, kd, ku, ky, port_y, port_u)


def stacked(blocks, mats: dict, lay: Layout):
    """Block-diagonal sparse matrices of the per-block linear models."""
    dims = {"Acc": ("n_cont", "n_cont"), "Acd": ("n_cont", "n_disc"), "Bc": ("n_cont", "n_u"),
            "Adc": ("n_disc", "n_cont"), "Add": ("n_disc", "n_disc"), "Bd": ("n_disc", "n_u"),
            "Cc": ("n_y", "n_cont"), "Cd": ("n_y", "n_disc"), "D": ("n_y", "n_u")}
    total = {"n_cont": lay.n_xc, "n_disc": lay.n_xd, "n_u": lay.n_u, "n_y": lay.n_y}
    offs = {"n_cont": lay.xc, "n_disc": lay.xd, "n_u": lay.u, "n_y": lay.y}
    S = {}
    for key, (rk, ck) in dims.items():
        rows, cols, vals = [], [], []
        for b in blocks:
            r0, c0 = offs[rk][b.name], offs[ck][b.name]
            nr, nc = r0.stop - r0.start, c0.stop - c0.start
            if not nr or not nc:
                continue
            M = np.asarray(mats[b.name][key], float).reshape(nr, nc)
            i, j = np.nonzero(M)
            rows.append(i + r0.start)
            cols.append(j + c0.start)
            vals.append(M[i, j])
        cat = (lambda xs: np.concatenate(xs) if xs else np.zeros(0))
        S[key] = sp.csr_matrix((cat(vals), (cat(rows).astype(np.intp), cat(cols).astype(np.intp))),
                               shape=(total[rk], total[ck]))
    return S


def routing(diagram, lay: Layout, external: dict[str, int] | None = None):
    """Sparse M with u = M y for connections inside the layout.

    Connections from blocks outside the layout are returned as
    ``(rows_in_u, source "block.port", component)`` so the caller can wire
    them to held or exogenous signals.
    """
    rows, cols, outside = [], [], []
    for (db, dp), (sb, spn) in diagram.connections.items():
        key = f"{db}.{dp}"
        if key not in lay.port_u:
            continue
        us = lay.port_u[key]
        src = f"{sb}.{spn}"
        if src in lay.port_y:
            ys = lay.port_y[src]
            rows.extend(range(us.start, us.stop))
            cols.extend(range(ys.start, ys.stop))
        else:
            for c, r in enumerate(range(us.start, us.stop)):
                outside.append((r, src, c))
    M = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(lay.n_u, lay.n_y))
    return M, outside


def solve_outputs(D: sp.spmatrix, M: sp.spmatrix, rhs: np.ndarray | sp.spmatrix, dense: bool = True):
    """Solve y = rhs + D M y, i.e. y = (I − D M)⁻¹ rhs (I − DM is unipotent without algebraic loops).

    ``dense=False`` returns a CSR matrix (large formations: the outputs as
    functions of the states are sparse, their dense form is gigabytes).
    """
    if not dense:
        n = D.shape[0]
        if n == 0 or rhs.shape[1] == 0:
            return sp.csr_matrix((n, rhs.shape[1]))
        DM = (D @ M).tocsr()
        y = term = sp.csr_matrix(rhs)
        if DM.nnz:
            for _ in range(n):
                term = DM @ term
                term.eliminate_zeros()
                if term.nnz == 0:
                    return y.tocsr()
                y = y + term
            return sp.csr_matrix(solve_outputs(D, M, rhs))     # an algebraic loop: the LU solve
        return y
    n = D.shape[0]
    K = (sp.identity(n, format="csc") - (D @ M).tocsc())
    if n == 0:
        return np.zeros((0, rhs.shape[1]))
    if rhs.shape[1] == 0:
        return np.zeros((n, 0))
    # (I − DM)⁻¹ = Σ_k (DM)^k, a finite sum (DM is nilpotent: its powers follow chains of direct
    # feedthrough): sparse products keep a sparse right-hand side sparse, where a sparse LU with a
    # dense right-hand side of thousands of columns cost 80 s on a 10×10 UAV mesh.
    DM = (D @ M).tocsr()
    if sp.issparse(rhs) and DM.nnz:
        y = term = sp.csr_matrix(rhs)
        for _ in range(n):
            term = DM @ term
            term.eliminate_zeros()
            if term.nnz == 0:
                return y.toarray()
            y = y + term
    rhs = rhs.toarray() if sp.issparse(rhs) else np.asarray(rhs)
    lu = spla.splu(K)
    return lu.solve(rhs)


