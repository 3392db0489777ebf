"""The semidefinite programs behind :mod:`meshflight.solvers.synthesis`.

Theorem 5.4 of the seed thesis (Eq 5.13), written for N modes with i.i.d.
jumps (p_ij = p_j), its γ → ∞ limit (stabilizability), the controller
reconstruction of Eq 5.17 and the coordinate changes that keep the programs
well conditioned near the feasibility limit.

Everything here works on a *normalized* plant: the state is expressed in
coordinates x = T x̃ and the disturbance is divided by a reference level γ₀
(B₁/γ₀, D₁₁/γ₀, D₂₁/γ₀), so the LMI variable g = (γ/γ₀)² is of order one
and the matrices X, Y are balanced against each other.  The public module
maps the results back.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq

#: Mode matrices in the order of Eq 5.9: (A, B1, B2, C1, D11, D12, C2, D21).
ModeMats = tuple


@dataclass
class LMISolution:
    """Variables of Eq 5.13 at one solve (normalized coordinates)."""

    status: str            # "optimal" | "infeasible" | "numerical_trouble"
    g: float               # (γ/γ₀)²
    Y: np.ndarray | None = None
    X: np.ndarray | None = None
    L: list | None = None
    F: list | None = None
    W: list | None = None
    margin: float = float("nan")
    solver: str = ""
    solver_status: str = ""


def solver_options(solver: str, tight: bool) -> dict:
    """Tolerances that let the solvers get close to the feasibility limit."""
    if solver == "CLARABEL":
        eps = 1e-10 if tight else 1e-8
        return dict(tol_gap_abs=eps, tol_gap_rel=eps, tol_feas=eps, max_iter=150,
                    tol_ktratio=1e-8 if tight else 1e-6)
    if solver == "SCS":
        eps = 1e-9 if tight else 1e-6
        return dict(eps_abs=eps, eps_rel=eps, max_iters=200_000)
    return {}


class TimeLimit(Exception):
    """Raised between solves once the ``deadline`` passed to a solve has passed."""


def deadline(seconds: float | None) -> float | None:
    """The ``deadline`` argument (a ``time.perf_counter()`` value, None: no limit) for ``seconds`` from now."""
    return None if seconds is None else time.perf_counter() + float(seconds)


def _solve(prob: cp.Problem, solver: str, tight: bool, deadline: float | None = None) -> str:
    """Solve and return cvxpy's status; an inaccurate solution is not warned
    about (the callers classify it, and every controller is checked anyway).
    Raises :class:`TimeLimit` instead of starting a solve past ``deadline``
    (a ``time.perf_counter()`` value, None: no limit)."""
    if deadline is not None and time.perf_counter() > deadline:
        raise TimeLimit()
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            prob.solve(solver=solver, **solver_options(solver, tight))
    except cp.error.SolverError:
        return "solver_error"
    return prob.status


def transform(modes: list, T: np.ndarray, gamma0: float) -> list:
    """Plant matrices in coordinates x = T x̃ with w scaled by 1/γ₀."""
    Ti = np.linalg.inv(T)
    out = []
    for A, B1, B2, C1, D11, D12, C2, D21 in modes:
        out.append((Ti @ A @ T, Ti @ B1 / gamma0, Ti @ B2, C1 @ T, D11 / gamma0, D12,
                    C2 @ T, D21 / gamma0))
    return out


def _sym(M):
    return (M + M.T) / 2


def _big_lmi(modes, probs, Y, X, Ls, Fs, Ws, g):
    """The left-hand side of Eq 5.13 for N modes (a cvxpy expression)."""
    n = Y.shape[0]
    nw = modes[0][1].shape[1]
    nz = modes[0][3].shape[0]
    I = np.eye(n)
    R11 = cp.bmat([[Y, I, np.zeros((n, nw))],
                   [I, X, np.zeros((n, nw))],
                   [np.zeros((nw, n)), np.zeros((nw, n)), g * np.eye(nw)]])
    R22 = cp.bmat([[Y, I, np.zeros((n, nz))],
                   [I, X, np.zeros((n, nz))],
                   [np.zeros((nz, n)), np.zeros((nz, n)), np.eye(nz)]])
    Rs = []
    for (A, B1, B2, C1, D11, D12, C2, D21), p, L, F, W in zip(modes, probs, Ls, Fs, Ws):
        Rs.append(np.sqrt(p) * cp.bmat([
            [Y @ A + L @ C2, W, Y @ B1 + L @ D21],
            [A, A @ X + B2 @ F, B1],
            [C1, C1 @ X + D12 @ F, D11]]))
    m = 2 * n + nz
    rows = [[R11] + [R.T for R in Rs]]
    for i, R in enumerate(Rs):
        rows.append([R] + [R22 if j == i else np.zeros((m, m)) for j in range(len(Rs))])
    return _sym(cp.bmat(rows))


def _variables(modes):
    n = modes[0][0].shape[0]
    Y = cp.Variable((n, n), symmetric=True)
    X = cp.Variable((n, n), symmetric=True)
    Ls = [cp.Variable((n, m[6].shape[0])) for m in modes]
    Fs = [cp.Variable((m[2].shape[1], n)) for m in modes]
    Ws = [cp.Variable((n, n)) for m in modes]
    return Y, X, Ls, Fs, Ws


def _pack(status, g, Y, X, Ls, Fs, Ws, margin, solver, raw):
    if Y.value is None:
        return LMISolution(status, g, solver=solver, solver_status=raw)
    return LMISolution(status, g, Y.value.copy(), X.value.copy(), [L.value.copy() for L in Ls],
                       [F.value.copy() for F in Fs], [W.value.copy() for W in Ws],
                       margin, solver, raw)


def _classify(raw: str) -> str:
    if raw == "optimal":
        return "optimal"
    if raw == "infeasible":
        return "infeasible"
    return "numerical_trouble"


def min_gamma(modes, probs, solver="CLARABEL", tight=True, bound=None, deadline=None) -> LMISolution:
    """Minimize g = (γ/γ₀)² subject to Eq 5.13 (one SDP).

    ``bound`` caps X, Y ≤ bound·I: when some directions of X or Y do not
    affect γ (the shifted, uncontrollable leader of §5.7.2) the optimal set
    is unbounded and interior-point methods stall without it.
    """
    Y, X, Ls, Fs, Ws = _variables(modes)
    g = cp.Variable()
    big = _big_lmi(modes, probs, Y, X, Ls, Fs, Ws, g)
    cons = [big >> 0]
    if bound is not None:
        n = Y.shape[0]
        cons += [X << bound * np.eye(n), Y << bound * np.eye(n)]
    prob = cp.Problem(cp.Minimize(g), cons)
    raw = _solve(prob, solver, tight, deadline)
    gv = float(g.value) if g.value is not None else float("nan")
    return _pack(_classify(raw), gv, Y, X, Ls, Fs, Ws, 0.0, solver, raw)


def max_margin(modes, probs, g: float, bound: float, solver="CLARABEL",
               tight=True, deadline=None) -> LMISolution:
    """At fixed g, maximize t with Eq 5.13 ≥ t·I and X, Y ≤ bound·I.

    The sign of the optimal t decides feasibility; its optimum is a
    well-centred point, from which the controller is reconstructed with
    Y⁻¹ − X safely invertible.
    """
    Y, X, Ls, Fs, Ws = _variables(modes)
    t = cp.Variable()
    big = _big_lmi(modes, probs, Y, X, Ls, Fs, Ws, g)
    n = Y.shape[0]
    cons = [big >> t * np.eye(big.shape[0]), X << bound * np.eye(n), Y << bound * np.eye(n)]
    prob = cp.Problem(cp.Maximize(t), cons)
    raw = _solve(prob, solver, tight, deadline)
    tv = float(t.value) if t.value is not None else float("nan")
    status = _classify(raw)
    if status == "optimal" and not tv > 0:
        status = "infeasible"
    return _pack(status, g, Y, X, Ls, Fs, Ws, tv, solver, raw)


def stabilizability_margin(modes, probs, solver="CLARABEL", deadline=None) -> tuple[float, float]:
    """Margins of the two principal blocks of Eq 5.13 in the limit γ → ∞.

    The Y-rows of Eq 5.13 say that some mode-dependent observer gain
    K_i = Y⁻¹L_i makes e(k+1) = (A_i + K_i C₂,i) e second-moment stable
    (Theorem 5.2 with G = Y); the X-rows say the same of the state feedback
    A_i + B₂,i F_i X⁻¹ (G = X⁻¹).  Both are necessary; together they are
    sufficient (the observer-based controller of Eq 5.18 is block triangular
    in (x, e), hence SMS, and Theorem 5.3 then gives a finite γ).  Each LMI
    is homogeneous, normalized by trace G = n (which excludes G = 0), and its
    optimal margin t is > 0 exactly when it is feasible.  Returns (t_observer, t_state_feedback).
    """
    n = modes[0][0].shape[0]
    out = []
    for side in ("observer", "feedback"):
        G = cp.Variable((n, n), symmetric=True)
        t = cp.Variable()
        blocks = []
        for (A, B1, B2, C1, D11, D12, C2, D21), p in zip(modes, probs):
            if side == "observer":
                Lv = cp.Variable((n, C2.shape[0]))
                blocks.append(np.sqrt(p) * (G @ A + Lv @ C2))
            else:
                Fv = cp.Variable((B2.shape[1], n))
                blocks.append(np.sqrt(p) * (A @ G + B2 @ Fv))
        k = len(blocks)
        rows = [[G] + [R.T for R in blocks]]
        for i, R in enumerate(blocks):
            rows.append([R] + [G if j == i else np.zeros((n, n)) for j in range(k)])
        big = _sym(cp.bmat(rows))
        prob = cp.Problem(cp.Maximize(t), [big >> t * np.eye(n * (k + 1)), cp.trace(G) == n])
        raw = _solve(prob, solver, tight=True, deadline=deadline)
        if raw not in ("optimal", "optimal_inaccurate") or t.value is None:
            out.append(float("nan"))
        else:
            out.append(float(t.value))
    return out[0], out[1]


def balancing_transform(X: np.ndarray, Y: np.ndarray, clip: float = 1e8) -> np.ndarray:
    """T with T⁻¹ X T⁻ᵀ = Tᵀ Y T = Σ (diagonal), the balancing of (X, Y).

    In the new coordinates X̃ = T⁻¹XT⁻ᵀ and Ỹ = TᵀYT, so the two Lyapunov-like
    variables of Eq 5.13 have the same size; near p* the raw ones differ by
    six orders of magnitude (Y ~ 1e5, X ~ 1e-2 on §5.7.1).
    """
    Xs, Ys = _sym(X), _sym(Y)
    wX, VX = np.linalg.eigh(Xs)
    wX = np.clip(wX, wX.max() / clip, None)
    R = VX * np.sqrt(wX)                    # X ≈ R Rᵀ
    M = _sym(R.T @ Ys @ R)
    w, U = np.linalg.eigh(M)
    w = np.clip(w, w.max() / clip, None)
    sig = np.sqrt(np.sqrt(w))               # Σ^{1/2}, Σ = eig(XY)^{1/2}
    return R @ U / sig                      # T = R U Σ^{-1/2}


def reconstruct(sol: LMISolution, modes) -> tuple[list, list, list]:
    """Controller matrices of Eq 5.17 (n_c = n_x) from the LMI variables.

    The part of L_i that multiplies nothing (the left null space of
    [C₂,i D₂₁,i], e.g. the whole of L₀ when the packet is lost) does not
    appear in Eq 5.13 and is set to zero, so B_c,i acts only where the
    measurement can be non-zero (B_c0 = 0 in §5.7.1).
    """
    Y, X = _sym(sol.Y), _sym(sol.X)
    Yinv = np.linalg.inv(Y)
    M = Yinv - X
    Ac, Bc, Cc = [], [], []
    for (A, B1, B2, C1, D11, D12, C2, D21), L, F, W in zip(modes, sol.L, sol.F, sol.W):
        Mrow = np.hstack([C2, D21])
        U, s, _ = np.linalg.svd(Mrow, full_matrices=False)
        keep = s > 1e-12 * max(1.0, s.max(initial=0.0))
        Pi = U[:, keep] @ U[:, keep].T        # projector onto range [C2 D21]
        L = L @ Pi
        Bc.append(Yinv @ L)
        Cc.append(np.linalg.solve(M.T, F.T).T)
        inner = Y @ A @ X + Y @ B2 @ F + L @ C2 @ X - W
        Ac.append(-np.linalg.solve(M.T, (Yinv @ inner).T).T)
    return Ac, Bc, Cc


def osborne_scaling(modes, sweeps: int = 20) -> np.ndarray:
    """Diagonal state scaling equalizing row and column norms (Osborne).

    Rows of [A B₁ B₂] against columns of [A; C₁; C₂], summed over modes;
    powers of two, so the scaling itself adds no rounding.
    """
    n = modes[0][0].shape[0]
    Aa = sum(np.abs(m[0]) for m in modes)
    Ba = sum(np.hstack([np.abs(m[1]), np.abs(m[2])]) for m in modes)
    Ca = sum(np.vstack([np.abs(m[3]), np.abs(m[6])]) for m in modes)
    d = np.ones(n)
    for _ in range(sweeps):
        changed = False
        for k in range(n):
            As = Aa * d[None, :] / d[:, None]
            r = np.linalg.norm(np.r_[np.delete(As[k], k), Ba[k] / d[k]])
            c = np.linalg.norm(np.r_[np.delete(As[:, k], k), Ca[:, k] * d[k]])
            if r == 0 or c == 0:
                continue
            f = 2.0 ** np.round(np.log2(np.sqrt(r / c)))
            if f != 1.0:
                d[k] *= f
                changed = True
        if not changed:
            break
    return np.diag(d)


def sym_eig_floor(M: np.ndarray) -> float:
    """Smallest eigenvalue of the symmetric part of M."""
    return float(sla.eigvalsh(_sym(M))[0])


@dataclass
class GammaSearch:
    """Outcome of :func:`optimize_gamma` (γ in the original units)."""

    status: str
    gamma: float = float("inf")
    T: np.ndarray | None = None
    sigma_max: float = 1.0
    solver: str = ""
    solver_status: str = ""
    method: str = ""
    solves: int = 0
    message: str = ""


_LADDER = (1.0, 10.0, 100.0, 1e3, 1e4, 1e5)


def _initial_scale(modes, probs, solver, start, out: GammaSearch, deadline=None):
    """A first solution of Eq 5.13, accurate or not, to balance from.

    The disturbance is normalized by γ₀ from a ladder of scales (the warm
    start's γ first) until the solver returns any point; near p* only
    γ₀ ≫ 1 works in the raw coordinates.  Returns (T₀, γ₀, solution) or None.
    """
    T0 = osborne_scaling(modes) if start is None or start[0] is None else start[0]
    ladder = _LADDER if start is None or not np.isfinite(start[1]) else (start[1],) + _LADDER
    sol = None
    for g0 in ladder:
        sol = min_gamma(transform(modes, T0, g0), probs, solver, tight=False, deadline=deadline)
        out.solves += 1
        if sol.Y is not None and np.isfinite(sol.g) and sol.g > 0:
            return T0, g0, sol
        if sol.status == "infeasible" and g0 == ladder[-1]:
            out.status, out.message = "infeasible", "Eq 5.13 reported infeasible at every scale"
            return None
    out.message = f"no scale at which {solver} solved Eq 5.13 ({sol.solver_status})"
    return None


def _minimize(modes, probs, solver, gamma_tol, start, out: GammaSearch, deadline=None):
    """Minimize γ², re-balancing (X, Y) and re-normalizing w until two
    successive accurate optima in the current coordinates agree to
    gamma_tol/4.

    Clarabel's working tolerances (1e-8) suffice: after one
    balancing step the solver reports an accurate optimum on every plant of
    §5.7 except right at p*, where the tight ones (1e-10) are needed and
    the margin root search of :func:`_bisect` takes over if they stall.
    Some directions of X and Y do not affect γ (the uncontrollable, shifted
    leader of §5.7.2), so they drift between solves while γ does not.
    """
    first = _initial_scale(modes, probs, solver, start, out, deadline)
    if first is None:
        return None
    T0, g0, sol = first
    T, gam = T0, g0 * np.sqrt(sol.g)
    best, misses, prev_ok = None, 0, False
    for _ in range(8):
        T = T @ balancing_transform(sol.X, sol.Y)
        sol = min_gamma(transform(modes, T, gam), probs, solver, tight=False, deadline=deadline)
        out.solves += 1
        if sol.Y is None or not sol.g > 0:
            break
        new = gam * np.sqrt(sol.g)
        ok = sol.status == "optimal"
        misses = 0 if ok else misses + 1
        if misses >= 2 and best is None:
            gam = new
            break                       # stalled: leave it to the margin root search
        if ok:
            sig = max(np.linalg.eigvalsh(_sym(sol.X))[-1], np.linalg.eigvalsh(_sym(sol.Y))[-1])
            converged = prev_ok and abs(new / gam - 1) < 0.25 * gamma_tol
            if best is None or new <= best[0] or converged:
                best = (new, T.copy(), sig, sol.solver_status)
            if converged:
                break
        prev_ok = ok
        gam = new
    if best is None:
        out.message = f"{solver} never reached an accurate optimum of Eq 5.13 (last: {sol.solver_status})"
        out.T, out.gamma = T, gam
        return None
    return best


def _bisect(modes, probs, solver, gamma_tol, T, guess, out: GammaSearch, deadline=None):
    """Root of the feasibility margin t(γ) of :func:`max_margin` (Brent's
    safeguarded bisection).

    t(γ) is the largest t with Eq 5.13 ≥ t·I at level γ: continuous,
    increasing, and zero exactly at the optimal γ, so its sign is the
    feasibility test and its value lets Brent's method converge in a few
    solves.  The coordinates are fixed during the search (the root does not
    depend on them, the conditioning does).
    """
    if T is None or guess is None or not np.isfinite(guess):
        first = _initial_scale(modes, probs, solver, None if T is None else (T, guess), out, deadline)
        if first is None:
            return None
        T0, g0, sol = first
        T, guess = T0 @ balancing_transform(sol.X, sol.Y), g0 * np.sqrt(sol.g)
    bound = 1e6

    def margin(g):
        out.solves += 1
        sol = max_margin(transform(modes, T, g), probs, 1.0, bound, solver, deadline=deadline)
        if not np.isfinite(sol.margin):
            raise _NoMargin(f"{solver} returned no point at γ = {g:.6g} ({sol.solver_status})")
        return sol.margin

    try:
        f = margin(guess)
        step, lo, hi = 1.01, guess, guess
        while (f > 0) == (margin(lo) > 0) if f > 0 else (margin(hi) <= 0):
            if f > 0:
                hi, lo = lo, lo / step
            else:
                lo, hi = hi, hi * step
            step = step ** 2
            if lo < 1e-12 or hi > 1e12:
                out.message = "no sign change of the feasibility margin in [1e-12, 1e12]"
                return None
        root = brentq(margin, lo, hi, xtol=0.25 * gamma_tol * lo, rtol=1e-12, maxiter=60)
    except _NoMargin as err:
        out.message = str(err)
        return None
    top = root * (1 + 0.5 * gamma_tol)
    sol = max_margin(transform(modes, T, top), probs, 1.0, bound, solver, deadline=deadline)
    out.solves += 1
    if sol.status != "optimal":
        out.message = f"margin root γ = {root:.6g} found but not confirmed ({sol.solver_status})"
        return None
    sig = max(np.linalg.eigvalsh(_sym(sol.X))[-1], np.linalg.eigvalsh(_sym(sol.Y))[-1])
    return root, T @ balancing_transform(sol.X, sol.Y), sig, "optimal"


class _NoMargin(Exception):
    pass


def optimize_gamma(modes, probs, *, solver="CLARABEL", gamma_tol=1e-4, method="auto",
                   start=None, deadline=None) -> GammaSearch:
    """Smallest γ for which Eq 5.13 is feasible, with the balancing T found.

    ``deadline`` (a ``time.perf_counter()`` value, see :func:`deadline`) stops
    the search with :class:`TimeLimit` before an SDP would start after it."""
    out = GammaSearch("numerical_trouble", solver=solver)
    best = None
    if method in ("auto", "minimize"):
        out.method = "minimize"
        best = _minimize(modes, probs, solver, gamma_tol, start, out, deadline)
    if best is None and method in ("auto", "bisection") and out.status != "infeasible":
        out.method = "bisection"
        T = out.T if out.T is not None else (None if start is None else start[0])
        guess = out.gamma if np.isfinite(out.gamma) else (None if start is None else start[1])
        best = _bisect(modes, probs, solver, gamma_tol, T, guess, out, deadline)
    if best is not None:
        out.gamma, out.T, out.sigma_max, out.solver_status = best
        out.status = "optimal"
    return out


def central_controller(modes, probs, T, gamma, solver="CLARABEL", sigma_max=None, deadline=None):
    """Controller of Eq 5.17 from the margin-maximizing point of Eq 5.13 at γ.

    Solved in the balanced coordinates x = T x̃ and mapped back
    (A_c = T Ã_c T⁻¹, B_c = T B̃_c, C_c = C̃_c T⁻¹), so x_c has the meaning of
    the thesis' reconstruction (≈ −x on §5.7.1) whatever the scaling.

    The cap X, Y ≤ bound·I keeps the centre finite where the optimal set is
    unbounded; it starts at 10·σ_max (σ_max: the largest eigenvalue of X, Y at
    the optimum) and grows until the margin is positive.  A point the solver
    calls inaccurate is used when its margin is positive: the caller's
    independent closed-loop check decides.  Returns (Ac, Bc, Cc, ok, solves).
    """
    m2 = transform(modes, T, gamma)
    base = 100.0 if sigma_max is None else max(1.0, float(sigma_max))
    solves = 0
    for factor in (10.0, 100.0, 1000.0):
        sol = max_margin(m2, probs, 1.0, max(10.0, factor * base), solver, deadline=deadline)
        solves += 1
        if sol.Y is None or not np.isfinite(sol.margin) or not sol.margin > 0:
            continue
        Y, X = _sym(sol.Y), _sym(sol.X)
        Mc = np.linalg.cond(np.linalg.inv(Y) - X)
        if not np.isfinite(Mc) or Mc > 1e12:
            continue
        Ac, Bc, Cc = reconstruct(sol, m2)
        Ti = np.linalg.inv(T)
        return [T @ a @ Ti for a in Ac], [T @ b for b in Bc], [c @ Ti for c in Cc], True, solves
    return None, None, None, False, solves
