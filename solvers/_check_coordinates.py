"""The map from the co-simulation's states to an MJLS's state coordinates, from their observable behaviour.

A linearization reduced to the part z can see has coordinates ξ = Λ x of the
co-simulation's states x, with Λ A_θ = Â_θ Λ and Ĉ_θ Λ = C_θ in every mode θ
(the removed subspace, ker Λ, is invariant and unobservable).  How a reducer
picks ξ (an orthogonal complement, quotient coordinates, …) does not matter:
when (Â, Ĉ) is observable, these equations fix Λ.  They are solved on the
observability rows, built block by block as in a Krylov method and
orthonormalized on the MJLS side while the same combinations are applied on
the co-simulation side (a row r with r Λ = f stays so under combinations and
under r ↦ r Â_θ, f ↦ f A_θ), so no power of A is ever formed.  The residuals
of the equations are returned: they certify that the MJLS is the
co-simulation's step seen from z.  (The basis a reducer stores is not
needed: the moment form's quotient coordinates ξ = x_keep − W x_P, for one,
are not basisᵀ x.)
"""
from __future__ import annotations

import numpy as np

from ._cosim_linear import linear_step


def sim_linear_parts(eng, steps: int, theta: np.ndarray, src: np.ndarray, n_r: int, rows: np.ndarray,
                     weights: np.ndarray):
    """A_θ (n_x × n_x) and the weighted output rows C_θ (q × n_x) of the co-simulation's step, per column of θ.

    ``theta`` (n_channels, T): the mode of every channel in each of T cases.  The step is affine, so a
    unit change of each state (sources held at r(0), no slope) gives the linear part exactly.
    """
    T = theta.shape[1]
    probe = linear_step(eng, steps, runs=1, exact_limit=None)
    nx = probe.n_x
    plan = linear_step(eng, steps, runs=T * (nx + 1), exact_limit=None)
    plan.sources = np.concatenate([src[0, :n_r], np.zeros(src.shape[1] - n_r)])[None, :]
    for c in range(T):
        base = c * (nx + 1)
        plan.v[np.arange(nx), base + 1 + np.arange(nx)] += 1.0
    plan.set_modes(np.repeat(theta, nx + 1, axis=1))
    plan.outputs(0)
    S = weights[:, None] * plan.signals()[rows]
    plan.advance()
    X = plan.v[:nx]
    As, Cs = [], []
    for c in range(T):
        base = c * (nx + 1)
        As.append(X[:, base + 1:base + 1 + nx] - X[:, base:base + 1])
        Cs.append(S[:, base + 1:base + 1 + nx] - S[:, base:base + 1])
    return As, Cs


def left_map(model: list, sim: list, tol: float = 1e-10) -> tuple[np.ndarray, float]:
    """Λ with Λ A = Â Λ and Ĉ Λ = C on what z can see, for every pair, and the largest relative residual.

    ``model``: [(Â_θ, Ĉ_θ)]; ``sim``: [(A_θ, C_θ)] in the same cases.  When (Â, Ĉ) is not observable in
    these cases (a model reduced over modes that cannot occur here), Λ is fixed on the observable rows
    only and maps into them: the rest of ξ never reaches z (it is invariant and unobservable), so the
    predicted moments of z are the same.
    """
    n = model[0][0].shape[0]
    nx = sim[0][0].shape[0]
    basis_r, basis_f = np.zeros((0, n)), np.zeros((0, nx))
    frontier = [(Cr, Cf) for (_, Cr), (_, Cf) in zip(model, sim)]
    scale = max(1.0, max(float(np.abs(Cr).max(initial=0.0)) for _, Cr in model))
    while frontier and basis_r.shape[0] < n:
        Xr, Xf = frontier.pop(0)
        size = max(float(np.abs(Xr).max(initial=0.0)), tol * scale)
        for _ in range(2):                          # twice is enough (Gram-Schmidt re-orthogonalization)
            coef = Xr @ basis_r.T
            Xr, Xf = Xr - coef @ basis_r, Xf - coef @ basis_f
        if not Xr.size:
            continue
        U, s, Vt = np.linalg.svd(Xr, full_matrices=False)
        keep = s > tol * size * max(Xr.shape)
        if not keep.any():
            continue
        new_r, new_f = Vt[keep], (U[:, keep].T @ Xf) / s[keep, None]
        basis_r, basis_f = np.vstack([basis_r, new_r]), np.vstack([basis_f, new_f])
        frontier += [(new_r @ Ar, new_f @ Af) for (Ar, _), (Af, _) in zip(model, sim)]
    L = basis_r.T @ basis_f                         # basis_r: orthonormal rows spanning the observable rows
    res = 0.0
    for (Ar, Cr), (Af, Cf) in zip(model, sim):
        lhs, rhs = basis_r @ Ar @ L, basis_f @ Af    # (B_r Â) Λ = B_f A on the observable rows
        res = max(res, float(np.abs(lhs - rhs).max(initial=0.0)) / (1.0 + np.abs(rhs).max(initial=0.0)),
                  float(np.abs(Cr @ L - Cf).max(initial=0.0)) / (1.0 + np.abs(Cf).max(initial=0.0)))
    return L, res
