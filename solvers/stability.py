"""Error propagation in vehicle strings and meshes, from the linearized diagram (thesis Chapters 2 and 3).

Everything here is computed from :func:`~meshflight.solvers.linearize.linearize`
of the diagram itself, never from hand formulas, so a controller or vehicle
changed in the topology (``--set controller.num=[3,1]``) changes the result.

**Level responses.**  With w the lead input (``formation.leader.input``,
the leader's commanded acceleration), the linearization gives
G_x0(jω) (w → leader position) and G_L(jω) (w → averaged spacing error of
each follower on level L; for strings the follower index, for meshes
L = i + j − 2, §3.4.1).  The propagation functions are the ratios

    S(jω)   = G_1 G_x0⁻¹          (Eq 2.3 / 2.14 / 3.8 / 3.18: S, S_lp, S_o)
    T(jω)   = G_L G_{L−1}⁻¹       (Eq 2.4 / 2.15 / 3.9 / 3.19: T, T_lp, T_o)

(left division by the square matrix G_{L−1} for meshes).  T is checked to
be the same for every L ≥ 2 and every vehicle of a level; where it is not
(bidirectional strings) T is reported as undefined.

**T as a rational function** (for ‖t‖₁, Eq 2.9).  E_i = T E_{i−1} follows
from X_i = T X_{i−1} + (leader terms): T is the closed loop of one follower
from its predecessor's position to its own.  It is realized by linearizing
the diagram with a level-1 follower's ``position`` output replaced by w and
the position of its level-2 successor (a boundary vehicle for meshes, which
has that single predecessor, §3.3) as the output, then keeping the
controllable and observable part (:func:`control.minreal`).  This
realization is stable and minimal — unlike the closed loop from an injected
e_{i−1}, which runs the predecessor open loop and cancels its double
integrator against the zeros of S — and its frequency response is checked
against the ratio above.

**Mesh measures** (§3.4.1): ρ[T_o(jω)] and its eigenvector (Theorem 3.1,
geometric amplification), σ̄(T_o(jω)) (peak amplification between levels),
and the band where σ_min(T_o(jω)) > 1 (amplification in every direction).
A SISO string reports ρ = σ̄ = |T|.

**Disturbances** (§2.5): σ̄(T_de(jω)) of the N-follower string from every
follower's input disturbance to every spacing error (Eqs 2.22–2.23, 2.27),
and the uniform bound of Eq 2.25.

**Design** (§3.5): :func:`design_lambda`.
"""
from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
from scipy import optimize

from meshflight.errors import AnalysisError

#: default frequency grid (rad/s): 0.6 % spacing, peaks then refined locally
OMEGA = np.logspace(-2, 2, 1601)

__all__ = ["OMEGA", "Propagation", "propagation", "frequency_response", "complementary_sensitivity",
           "closed_loop_poles", "disturbance_to_error", "uniform_bound", "design_lambda", "LambdaDesign",
           "l1_norm", "rebuild_string", "nominal_mode"]


# -- linear-algebra kernels ------------------------------------------------------------------------
def _hessenberg_lu(M):
    """In-place LU of a stack of upper Hessenberg matrices (partial pivoting between adjacent rows)."""
    nw, n, _ = M.shape
    swaps = np.zeros((n, nw), bool)
    ls = np.zeros((n, nw), complex)
    for k in range(n - 1):
        sw = np.abs(M[:, k + 1, k]) > np.abs(M[:, k, k])
        if sw.any():
            tmp = M[sw, k].copy()
            M[sw, k] = M[sw, k + 1]
            M[sw, k + 1] = tmp
        piv = M[:, k, k]
        piv = np.where(piv == 0, 1e-300, piv)
        l = M[:, k + 1, k] / piv
        M[:, k + 1, k:] -= l[:, None] * M[:, k, k:]
        swaps[k], ls[k] = sw, l
    return M, swaps, ls


def _hessenberg_solve(U, swaps, ls, Y):
    """Solve with the factors of :func:`_hessenberg_lu` (Y: stack of right-hand sides, overwritten)."""
    n = U.shape[1]
    for k in range(n - 1):
        sw = swaps[k]
        if sw.any():
            tmp = Y[sw, k].copy()
            Y[sw, k] = Y[sw, k + 1]
            Y[sw, k + 1] = tmp
        Y[:, k + 1] -= ls[k][:, None] * Y[:, k]
    for k in range(n - 1, -1, -1):
        if k < n - 1:
            Y[:, k] -= np.einsum("fj,fjm->fm", U[:, k, k + 1:], Y[:, k + 1:])
        Y[:, k] /= U[:, k, k][:, None]
    return Y


def frequency_response(A, B, C, D, omega, dt: float = 0.0, chunk: int = 256) -> np.ndarray:
    """G(jω) = C (sI − A)⁻¹ B + D at s = jω (or z = e^{jω dt}), by linear solves.

    A is reduced once to upper Hessenberg form, A = Q Hₕ Qᵀ (backward
    stable); each (sI − Hₕ) Y = Qᵀ B is then solved by Gaussian elimination
    with partial pivoting between adjacent rows — O(n²) per frequency,
    vectorized over the grid — plus one step of iterative refinement, and
    G = (C Q) Y + D.  (No inverse is formed.)

    Returns
    -------
    ndarray, shape (len(omega), p, m), complex
    """
    omega = np.atleast_1d(np.asarray(omega, float))
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
    n = A.shape[0]
    s = np.exp(1j * omega * dt) if dt else 1j * omega
    out = np.empty((omega.size, C.shape[0], B.shape[1]), complex)
    if n == 0:
        out[:] = D
        return out
    Hh, Q = sla.hessenberg(A, calc_q=True)
    Bq, Cq = Q.T @ B, C @ Q
    for k0 in range(0, omega.size, chunk):
        sk = s[k0:k0 + chunk]
        M = -np.broadcast_to(Hh, (sk.size, n, n)).astype(complex)
        M[:, np.arange(n), np.arange(n)] += sk[:, None]
        U, swaps, ls = _hessenberg_lu(M)
        Y = _hessenberg_solve(U, swaps, ls, np.broadcast_to(Bq, (sk.size,) + Bq.shape).astype(complex))
        R = Bq - sk[:, None, None] * Y + Hh @ Y             # residual of (sI − Hₕ) Y = Qᵀ B
        Y += _hessenberg_solve(U, swaps, ls, R)
        out[k0:k0 + chunk] = Cq @ Y + D
    return out


def l1_norm(sys, rtol: float = 1e-6) -> float:
    """‖t‖₁ of the impulse response of a stable LTI system (Eq 2.9).

    SISO: ∫₀^∞ |t(τ)| dτ (+|D|).  MIMO: the induced L∞ → L∞ norm,
    max_i Σ_j ‖t_ij‖₁.  Continuous systems are integrated on a uniform grid
    fine against the fastest pole and long against the slowest (exact
    propagation e^{A dτ}, composite Simpson); discrete ones sum |t_k|.
    """
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    if n == 0:
        return float(np.max(np.abs(D).sum(axis=1)))
    lam = np.linalg.eigvals(A)
    dt = float(sys.dt) if getattr(sys, "dt", 0) not in (None, True) and sys.dt else 0.0
    if dt:
        if np.max(np.abs(lam)) >= 1:
            raise AnalysisError(f"‖t‖₁ of an unstable discrete system (poles {_fmt_poles(lam[np.abs(lam) >= 1])})")
        decay = -np.log(np.max(np.abs(lam)))
        steps = int(min(2e6, np.ceil(-np.log(rtol) / max(decay, 1e-12)))) + 1
        acc, x = np.abs(D).copy(), B.copy()
        for _ in range(steps):
            acc += np.abs(C @ x)
            x = A @ x
        return float(np.max(acc.sum(axis=1)))
    if np.max(lam.real) >= 0:
        raise AnalysisError(f"‖t‖₁ of an unstable system (poles {_fmt_poles(lam[lam.real >= 0])})")
    slow, fast = -np.max(lam.real), np.max(np.abs(lam))
    t_end = -np.log(rtol) / slow * 1.5
    h = min(0.02 / fast, t_end / 2000.0)
    steps = int(np.ceil(t_end / h / 2.0)) * 2
    Phi = sla.expm(A * h)
    vals = np.empty((steps + 1,) + D.shape)
    x = B.copy()
    for k in range(steps + 1):
        vals[k] = C @ x
        x = Phi @ x
    w = np.ones(steps + 1)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    entry = h / 3.0 * np.tensordot(w, np.abs(vals), axes=1) + np.abs(D)
    return float(np.max(entry.sum(axis=1)))


def _fmt_poles(p) -> str:
    return ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" if abs(z.imag) > 1e-12 else f"{z.real:.4g}"
                     for z in np.atleast_1d(p)[:8])


# -- diagram helpers -------------------------------------------------------------------------------------
def nominal_mode(m) -> int:
    """Index of the mode with every channel delivering (the lossless loop analysed here)."""
    labels = getattr(m, "mode_labels", None) or ["nominal"]
    if len(labels) == 1:
        return 0

    def score(lab: str) -> int:
        parts = [p.split("=", 1)[-1] for p in lab.split(", ")]
        return sum(p.endswith("received") for p in parts) * 2 + sum(p.startswith("good") for p in parts)
    return int(max(range(len(labels)), key=lambda j: score(labels[j])))


def _linearize(diagram, inputs, outputs):
    """The full linearization (no pruning of blocks, no reduction), so state names keep their blocks.

    ``[analysis] propagation_model = "continuous"`` analyses a sampled diagram
    through its continuous design model (sampled static gains read as
    continuous ones), as the thesis does for the sampled UAV mesh of
    Chapter 6 (Fig 6.5: T_o(jω) of Eqs 6.1–6.4); the default ``"diagram"``
    uses the diagram as it runs (discrete at z = e^{jωh} when sampled).
    """
    import inspect
    from .linearize import linearize
    kw = {k: False for k in ("prune", "reduce") if k in inspect.signature(linearize).parameters}
    model = (getattr(diagram, "analysis", None) or {}).get("propagation_model", "diagram")
    if model not in ("diagram", "continuous"):
        raise AnalysisError(f"[analysis] propagation_model must be \"diagram\" or \"continuous\", got {model!r}",
                            file=diagram.source)
    if model == "continuous":
        kw["discrete"] = False
    return linearize(diagram, inputs=inputs, outputs=outputs, **kw)


def _model(diagram, inputs, outputs):
    m = _linearize(diagram, inputs, outputs)
    j = nominal_mode(m)
    return m, (m.A[j], m.B[j], m.C[j], m.D[j]), float(m.dt or 0.0)


def _formation(diagram):
    f = diagram.formation
    if f.kind not in ("string", "mesh") or not f.followers:
        raise AnalysisError("propagation analysis needs a string or mesh formation (a [pattern] topology or a "
                            f"[formation] table); diagram {diagram.name!r} has formation kind {f.kind!r}",
                            file=diagram.source)
    for key in ("input", "position", "name"):
        if key not in f.leader:
            raise AnalysisError(f"formation leader lacks {key!r}", file=diagram.source)
    for fo in f.followers:
        for key in ("spacing_error", "position", "level"):
            if key not in fo:
                raise AnalysisError(f"formation follower {fo.get('name')!r} lacks {key!r}", file=diagram.source)
    for ref in [f.leader["input"], f.leader["position"]] + [x for fo in f.followers
                                                            for x in (fo["spacing_error"], fo["position"])]:
        b, _, p = ref.partition(".")
        if b not in diagram.blocks or p not in {**diagram.blocks[b].outputs, **diagram.blocks[b].inputs}:
            raise AnalysisError(f"formation signal {ref!r} does not exist in the diagram", file=diagram.source,
                                block=b, port=p)
    return f


def _leader_split(m, leader: str):
    """Indices of the leader's states and of the rest, and whether the leader is fed by the rest."""
    names = getattr(m, "state_names", [])
    L = np.array([k for k, s in enumerate(names) if s.split(".")[0] == leader], int)
    F = np.array([k for k in range(len(names)) if k not in set(L.tolist())], int)
    return L, F


def closed_loop_poles(diagram, strict: bool = True) -> np.ndarray:
    """Poles of the followers' closed loop; raise :class:`AnalysisError` naming any unstable one.

    The loop is linearized with the lead input and every follower's input
    disturbance as inputs.  Two kinds of modes are not properties of the
    formation's loop and are set aside:

    * the leader's own states (an open-loop double integrator driven by
      the lead input), when nothing in the formation feeds back into them
      (the spectrum is then block-triangular);
    * modes exactly at s = 0 (z = 1) that no input reaches (PBH test) —
      conserved quantities of a non-minimal realization, e.g. the
      difference of the two controller integrators that both integrate
      e_{i+1} in the bidirectional law of Eq 2.26 with an integrating K.

    Parameters
    ----------
    diagram : Diagram
    strict : bool
        Raise on an unstable pole (default); otherwise return the unstable
        poles (an empty array when the loop is stable).

    Returns
    -------
    ndarray
        With ``strict``: the poles kept (continuous: s-plane; discrete:
        z-plane); without: the unstable ones.
    """
    f = _formation(diagram)
    dist = [fo["disturbance"] for fo in f.followers if "disturbance" in fo
            and fo["disturbance"].partition(".")[2] in diagram.blocks.get(fo["disturbance"].partition(".")[0],
                                                                          None).inputs]
    m = _linearize(diagram, [f.leader["input"]] + dist, [f.leader["position"]])
    j = nominal_mode(m)
    A, B, dt = m.A[j], m.B[j], float(m.dt or 0.0)
    L, F = _leader_split(m, f.leader["name"])
    if L.size and F.size and np.allclose(A[np.ix_(L, F)], 0.0):
        A, B = A[np.ix_(F, F)], B[F]
    poles = np.linalg.eigvals(A) if A.size else np.zeros(0)
    scale = max(1.0, float(np.max(np.abs(poles)))) if poles.size else 1.0
    bad = poles[np.abs(poles) >= 1 - 1e-9] if dt else poles[poles.real >= -1e-9 * scale]
    rigid = 1.0 if dt else 0.0
    real_bad = []
    for lam in bad:
        if abs(lam - rigid) < 1e-7 * scale:
            M = np.hstack([A - lam * np.eye(A.shape[0]), B])
            if np.linalg.svd(M, compute_uv=False)[-1] < 1e-8 * scale:
                continue                               # unreachable conserved quantity, see above
        real_bad.append(lam)
    if real_bad and not strict:
        return np.array(real_bad)
    if real_bad:
        raise AnalysisError(f"the closed loop of {diagram.name!r} is not stable: pole(s) "
                            f"{_fmt_poles(np.array(real_bad))}{' (z-plane)' if dt else ''}; string/mesh "
                            "propagation needs a stabilizing controller", file=diagram.source)
    return poles if strict else np.zeros(0, complex)


def _levels(f) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    for fo in f.followers:
        out.setdefault(int(fo["level"]), []).append(fo)
    return dict(sorted(out.items()))


def _successor_pair(f):
    """(predecessor, follower) with the follower at level 2 following that single level-1 vehicle."""
    names = {fo["name"]: fo for fo in f.followers}
    for k, fo in enumerate(f.followers):
        if int(fo["level"]) != 2:
            continue
        preds = fo.get("predecessors")
        if preds is None and f.kind == "string":
            preds = [f.followers[k - 1]["name"]] if k else []
        if preds and len(preds) == 1 and preds[0] in names and int(names[preds[0]]["level"]) == 1:
            return names[preds[0]], fo
    return None


# -- the propagation functions ------------------------------------------------------------------------
@dataclass
class Propagation:
    """Propagation functions of a formation on a frequency grid, with the peaks refined.

    Attributes
    ----------
    kind : {"string", "mesh"}
    omega : ndarray
        Grid (rad/s).
    T, S : ndarray, shape (len(omega), p, p)
        T(jω) (T, T_lp or T_o) and S(jω) (S, S_lp or S_o); ``T`` is None when
        the error ratio differs between levels (bidirectional strings).
    rho, sigma_max, sigma_min : ndarray
        ρ[T(jω)], σ̄(T(jω)), σ_min(T(jω)) on the grid.
    numbers : dict
        The JSON numbers of :func:`meshflight.propagation.propagation_json`.
    T_system : control.StateSpace or None
        Minimal realization of T (see the module docstring).
    ratio_mismatch : float
        Largest relative difference between the level ratios (consistency check).
    """

    kind: str
    omega: np.ndarray
    T: np.ndarray | None
    S: np.ndarray
    rho: np.ndarray | None
    sigma_max: np.ndarray | None
    sigma_min: np.ndarray | None
    numbers: dict = field(default_factory=dict)
    T_system: object = None
    ratio_mismatch: float = 0.0
    levels: dict = field(default_factory=dict)
    note: str = ""


class _Evaluator:
    """Level responses G_L(jω) of one linearization, evaluated on demand."""

    def __init__(self, diagram):
        self.f = f = _formation(diagram)
        self.levels = _levels(f)
        refs = [f.leader["position"]] + [fo["spacing_error"] for lv in self.levels.values() for fo in lv]
        self.m, (A, B, C, D), self.dt = _model(diagram, [f.leader["input"]], refs)
        closed_loop_poles(diagram)
        self.sys = (A, B, C, D)
        p = diagram.signal(f.leader["position"])[1].size
        nw = B.shape[1]
        for lv in self.levels.values():
            for fo in lv:
                pe = diagram.signal(fo["spacing_error"])[1].size
                if pe != p or nw != p:
                    raise AnalysisError(f"non-square loop: the lead input {f.leader['input']!r} has {nw} entries, the "
                                        f"leader position {p} and the spacing error {fo['spacing_error']!r} {pe}; "
                                        "T(jω) = G_L G_(L-1)^-1 and ρ[T] need them equal", file=diagram.source)
        self.p = p

    def responses(self, omega):
        G = frequency_response(*self.sys, omega, self.dt)
        p = self.p
        G0 = G[:, :p, :]
        out, k = {}, p
        for L, lv in self.levels.items():
            out[L] = [G[:, k + q * p:k + (q + 1) * p, :] for q in range(len(lv))]
            k += p * len(lv)
        return G0, out

    def T_S(self, omega):
        G0, Gl = self.responses(omega)
        S = _right_div(Gl[min(Gl)][0], G0)
        Ts, mismatch = [], 0.0
        Ls = sorted(Gl)
        # far up the string the responses fall below the round-off of the leader's position
        # (|G_5| ~ 1e-20 at 100 rad/s); compare ratios only where every level is resolved
        mags = np.stack([np.abs(Gl[L][0]).max(axis=(1, 2)) for L in Ls])
        ok = np.all(mags > 1e-7 * np.abs(G0).max(axis=(1, 2)), axis=0)
        # a ratio is resolved only where its divisor G_(L-1) is well conditioned: near a
        # transmission zero of a level response (e.g. a lightly damped mode of the R-50 in
        # Chapter 6) X G⁻¹ is round-off, so the consistency check skips those frequencies
        conds = []
        for a, b in zip(Ls, Ls[1:]):
            ca = np.linalg.cond(Gl[a][0]) if Gl[a][0].shape[1] > 1 else np.ones(len(omega))
            for Gb in Gl[b]:
                Ts.append(_right_div(Gb, Gl[a][0]))
                conds.append(ca)
            for Ga in Gl[a][1:]:      # vehicles of one level share their error (§3.4.1)
                mismatch = max(mismatch, _rel(Ga[ok], Gl[a][0][ok]) if ok.any() else 0.0)
        if not Ts:
            return None, S, 0.0
        T = Ts[0]
        for Tk, ck in zip(Ts[1:], conds[1:]):
            good = ok & (ck < 1e8) & (conds[0] < 1e8)
            mismatch = max(mismatch, _rel(Tk[good], T[good]) if good.any() else 0.0)
        return T, S, mismatch


def _right_div(X, Y):
    """X Y⁻¹ for stacks of square matrices (solve, not inv)."""
    return np.swapaxes(np.linalg.solve(np.swapaxes(Y, 1, 2), np.swapaxes(X, 1, 2)), 1, 2)


def _rel(X, Y) -> float:
    return float(np.max(np.abs(X - Y)) / max(np.max(np.abs(Y)), 1e-300))


def _measures(T):
    sv = np.linalg.svd(T, compute_uv=False)
    ev = np.linalg.eigvals(T)
    return np.max(np.abs(ev), axis=1), sv[:, 0], sv[:, -1]


def _refine_peak(fun, omega, values):
    """Maximize fun(ω) near the grid maximum (bounded Brent search in log ω)."""
    k = int(np.argmax(values))
    lo, hi = np.log(omega[max(k - 1, 0)]), np.log(omega[min(k + 1, omega.size - 1)])
    if hi <= lo:
        return float(omega[k]), float(values[k])
    r = optimize.minimize_scalar(lambda x: -fun(np.exp(x)), bounds=(lo, hi), method="bounded",
                                 options={"xatol": 1e-7})
    if -r.fun >= values[k]:
        return float(np.exp(r.x)), float(-r.fun)
    return float(omega[k]), float(values[k])


def _unit_vector(v) -> list[list[float]]:
    """Unit 2-norm, phase fixed so the largest-magnitude entry is real positive."""
    v = np.asarray(v, complex)
    v = v / np.linalg.norm(v)
    k = int(np.argmax(np.abs(v)))
    v = v * np.exp(-1j * np.angle(v[k]))
    return [[float(z.real), float(z.imag)] for z in v]


def _reached_from(diagram, ref: str) -> set[str]:
    """Blocks fed, directly or not, by output ``ref``."""
    readers: dict[str, set[str]] = {}
    for (db, _dp), (sb, sp) in diagram.connections.items():
        readers.setdefault(f"{sb}.{sp}", set()).add(db)
    out_of = {b: [f"{b}.{p}" for p in blk.outputs] for b, blk in diagram.blocks.items()}
    seen: set[str] = set()
    todo = list(readers.get(ref, ()))
    while todo:
        b = todo.pop()
        if b in seen:
            continue
        seen.add(b)
        for o in out_of[b]:
            if o != ref:
                todo.extend(readers.get(o, ()))
    return seen


def _reaching(diagram, ref: str, cut: str) -> set[str]:
    """Blocks that feed output ``ref``, the walk being cut at the replaced output ``cut``."""
    feeders: dict[str, set[str]] = {}
    for (db, _dp), (sb, sp) in diagram.connections.items():
        if f"{sb}.{sp}" != cut:
            feeders.setdefault(db, set()).add(sb)
    seen: set[str] = set()
    todo = [ref.split(".")[0]]
    while todo:
        b = todo.pop()
        if b in seen:
            continue
        seen.add(b)
        todo.extend(feeders.get(b, ()))
    return seen


def complementary_sensitivity(diagram):
    """Minimal state-space realization of T (T, T_lp or T_o) from the diagram (see module docstring).

    Returns
    -------
    control.StateSpace or None
        None when the formation has no level-2 vehicle with a single
        level-1 predecessor (N = 1 strings, 2×2 meshes).
    """
    import control as ct
    f = _formation(diagram)
    pair = _successor_pair(f)
    if pair is None:
        return None
    pred, fo = pair
    m, (A, B, C, D), dt = _model(diagram, [pred["position"]], [fo["position"]])
    # keep the blocks that w reaches and that reach the output (structurally, so the leader's
    # repeated zero poles are not left to a numerical rank decision), then minreal the rest
    keep = _reached_from(diagram, pred["position"]) & _reaching(diagram, fo["position"], pred["position"])
    idx = np.array([k for k, s in enumerate(m.state_names) if s.split(".")[0] in keep], int)
    A, B, C = A[np.ix_(idx, idx)], B[idx], C[:, idx]
    full = ct.ss(A, B, C, D, dt) if dt else ct.ss(A, B, C, D)
    sysm = ct.minreal(full, tol=1e-9, verbose=False)
    lam = np.linalg.eigvals(sysm.A) if sysm.nstates else np.zeros(0)
    unstable = lam[np.abs(lam) >= 1] if dt else lam[lam.real >= 0]
    if unstable.size:
        raise AnalysisError(f"the realization of T from {pred['name']} to {fo['name']} is not stable "
                            f"(poles {_fmt_poles(unstable)})", file=diagram.source)
    return sysm


def _sigma_min_band(fun, omega, smin):
    """Upper edge of the band, starting at the bottom of the grid, where σ_min(T(jω)) > 1."""
    above = smin > 1.0
    if not above[0]:
        return None
    k = int(np.argmax(~above)) if not above.all() else None
    if k is None:
        return float(omega[-1])
    return float(optimize.brentq(lambda w: fun(w) - 1.0, omega[k - 1], omega[k], xtol=1e-10))


def propagation(diagram, omega=None) -> Propagation:
    """Propagation functions and their peaks for a string or mesh diagram.

    Parameters
    ----------
    diagram : Diagram
        With a ``formation`` (kind "string" or "mesh"), e.g. from a pattern.
    omega : array_like, optional
        Frequency grid (rad/s); default :data:`OMEGA`.

    Returns
    -------
    Propagation

    Raises
    ------
    AnalysisError
        No formation, an unstable closed loop (naming the poles), unknown
        signal names, a non-square loop.
    """
    from .linearize import _resolve
    _resolve(diagram, None, None)                     # unknown [analysis] names fail here, clearly
    omega = OMEGA if omega is None else np.asarray(omega, float)
    ev = _Evaluator(diagram)
    f = ev.f
    T, S, mismatch = ev.T_S(omega)
    nums: dict = {k: None for k in ("sigma_peak", "sigma_omega", "rho_peak", "rho_omega", "rho_vector",
                                    "S_at_sigma_peak", "t_l1", "sigma_min_gt1_below")}
    note = ""
    if T is None or mismatch > 1e-5:
        note = ("the spacing-error ratio G_L/G_(L-1) differs between levels (max relative difference "
                f"{mismatch:.2g}), so no single propagation function T exists for pattern {f.pattern!r}"
                if T is not None else "fewer than two levels of followers: T is undefined")
        return Propagation(f.kind, omega, None, S, None, None, None, nums, None, mismatch, ev.levels, note)
    rho, smax, smin = _measures(T)

    def at(w):
        Tw, Sw, _ = ev.T_S(np.array([w]))
        return Tw[0], Sw[0]

    def m_at(w, which):
        r, a, b = _measures(at(w)[0][None])
        return {"rho": r, "smax": a, "smin": b}[which][0]

    w_s, s_pk = _refine_peak(lambda w: m_at(w, "smax"), omega, smax)
    w_r, r_pk = _refine_peak(lambda w: m_at(w, "rho"), omega, rho)
    Tr = at(w_r)[0]
    lam, vec = np.linalg.eig(Tr)
    kmax = int(np.argmax(np.abs(lam)))
    S_pk = float(np.linalg.svd(at(w_s)[1], compute_uv=False)[0])
    band = _sigma_min_band(lambda w: m_at(w, "smin"), omega, smin)
    Tsys = complementary_sensitivity(diagram)
    t_l1 = None
    if Tsys is not None:
        check = frequency_response(Tsys.A, Tsys.B, Tsys.C, Tsys.D, omega, ev.dt)
        err = _rel(check, T)
        if err > 1e-5:       # T from G_2/G_1 loses digits where G_1 is tiny: compare where resolved
            good = np.abs(T).max(axis=(1, 2)) > 1e-6 * np.abs(T).max()
            err = _rel(check[good], T[good])
        if err > 1e-5:
            raise AnalysisError(f"the realized T differs from the spacing-error ratio by {err:.2g} (relative); "
                                "the formation does not propagate errors through one T", file=diagram.source)
        t_l1 = l1_norm(Tsys)
    nums.update(sigma_peak=s_pk, sigma_omega=w_s, rho_peak=r_pk, rho_omega=w_r,
                rho_vector=_unit_vector(vec[:, kmax]), S_at_sigma_peak=S_pk, t_l1=t_l1,
                sigma_min_gt1_below=band)
    return Propagation(f.kind, omega, T, S, rho, smax, smin, nums, Tsys, mismatch, ev.levels, note)


# -- disturbances (§2.5) -------------------------------------------------------------------------------
def rebuild_string(diagram, followers: int):
    """The same string pattern with ``followers`` followers (``pattern.followers`` overridden).

    The expanded document kept in ``diagram.meta["document"]`` carries every
    table as loaded (with ``--set`` overrides applied), so the rebuilt
    diagram has the same vehicle, controllers and leader.
    """
    from meshflight.topologies.loader import build_explicit
    from meshflight.topologies.patterns import expand
    f = _formation(diagram)
    doc = diagram.meta.get("document")
    if f.kind != "string" or not f.pattern or not isinstance(doc, dict):
        raise AnalysisError("disturbance-to-error gains for several N need a string [pattern] topology",
                            file=diagram.source)
    base = {k: v for k, v in doc.items() if k not in ("blocks", "connections", "formation", "analysis")}
    pat = {}
    if diagram.source and os.path.exists(diagram.source):
        try:                                   # keys of [pattern] the formation info does not carry
            with open(diagram.source, "rb") as fh:
                pat = dict(tomllib.load(fh).get("pattern", {}))
        except (OSError, tomllib.TOMLDecodeError):
            pat = {}
    pat.update({"kind": f.pattern, "followers": int(followers), "spacing": float(f.info.get("spacing", 5.0))})
    if f.info.get("lambda") is not None:
        pat["lambda"] = f.info["lambda"]
    base["pattern"] = pat
    return build_explicit(expand(base, diagram.source), diagram.source)


def disturbance_to_error(diagram, omega=None, Ns=(1, 2, 5, 10), strict: bool = True) -> dict:
    """σ̄(T_de(jω)) for strings of N followers (Figs 2.10, 2.12; Eqs 2.22–2.23, 2.27).

    T_de maps every follower's input disturbance d_i (Eq 2.18) to every
    spacing error e_i.  The leader's states, not reached by d, are left out
    so T_de(0) can be evaluated (DC gains of Theorem 2.3).

    Parameters
    ----------
    diagram : Diagram
        A string pattern topology (rebuilt with each N, :func:`rebuild_string`).
    omega : array_like, optional
        Frequency grid (rad/s), default :data:`OMEGA`.
    Ns : sequence of int
        Numbers of followers.
    strict : bool
        Raise :class:`AnalysisError` for an unstable N (default).  Otherwise
        the frequency response is still evaluated on the jω axis — as the
        transfer-function computation of Eq 2.27 does, blind to stability —
        and ``"stable"``/``"unstable_poles"`` say what it means.

    Returns
    -------
    dict
        ``{"omega": grid, "N": {N: {"sigma": σ̄ on the grid, "peak", "peak_omega", "dc", "dc_omega",
        "stable", "unstable_poles"}}}``.
    """
    omega = OMEGA if omega is None else np.asarray(omega, float)
    out = {"omega": omega, "N": {}}
    for N in Ns:
        d = rebuild_string(diagram, N)
        f = d.formation
        m, (A, B, C, D), dt = _model(d, [fo["disturbance"] for fo in f.followers],
                                     [fo["spacing_error"] for fo in f.followers])
        bad = closed_loop_poles(d, strict=strict)
        bad = np.zeros(0) if strict else bad
        L, F = _leader_split(m, f.leader["name"])
        if L.size and np.allclose(B[L], 0) and np.allclose(A[np.ix_(L, F)], 0):
            A, B, C = A[np.ix_(F, F)], B[F], C[:, F]
        G = frequency_response(A, B, C, D, omega, dt)
        sig = np.linalg.svd(G, compute_uv=False)[:, 0]

        def smax(w, A=A, B=B, C=C, D=D, dt=dt):
            return float(np.linalg.svd(frequency_response(A, B, C, D, [w], dt)[0], compute_uv=False)[0])
        w_pk, pk = _refine_peak(smax, omega, sig)
        # DC gain (Theorem 2.3): at s = 0 unless a conserved mode makes A singular (then 1e-6 rad/s)
        w_dc = 0.0 if np.min(np.abs(np.linalg.eigvals(A) - (1.0 if dt else 0.0))) > 1e-9 else 1e-6
        dc = smax(w_dc)
        if dc >= pk:
            w_pk, pk = w_dc, dc
        out["N"][N] = {"sigma": sig, "peak": pk, "peak_omega": w_pk, "dc": dc, "dc_omega": w_dc,
                       "stable": not bad.size, "unstable_poles": [[float(z.real), float(z.imag)] for z in bad]}
    return out


def uniform_bound(T_abs, SH_abs, T_norm: float | None = None,
                  SH_norm: float | None = None) -> tuple[np.ndarray, float | None]:
    """Eq 2.25: σ̄(T_de(jω)) ≤ |S_lp H|(1 + (1 + |T_lp|)/(1 − |T_lp|)) for every N, where |T_lp| < 1.

    Parameters
    ----------
    T_abs : ndarray
        |T_lp(jω)| on a grid.
    SH_abs : ndarray
        |S_lp(jω) H(jω)| on the same grid (σ̄ of T_de for N = 1).
    T_norm, SH_norm : float, optional
        ‖T_lp‖∞ and ‖S_lp H‖∞ if known more precisely than the grid maxima
        (refined peaks, the DC value).

    Returns
    -------
    bound : ndarray
        The frequency-wise bound (inf where |T_lp| ≥ 1).
    uniform : float or None
        ‖S_lp H‖∞ (1 + (1 + ‖T_lp‖∞)/(1 − ‖T_lp‖∞)), None when ‖T_lp‖∞ ≥ 1.
    """
    T_abs, SH_abs = np.asarray(T_abs, float), np.asarray(SH_abs, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        b = np.where(T_abs < 1, SH_abs * (1 + (1 + T_abs) / (1 - T_abs)), np.inf)
    tn = float(np.max(T_abs)) if T_norm is None else float(T_norm)
    sh = float(np.max(SH_abs)) if SH_norm is None else float(SH_norm)
    uni = float(sh * (1 + (1 + tn) / (1 - tn))) if tn < 1 else None
    return b, uni


# -- design (§3.5) ---------------------------------------------------------------------------------
@dataclass
class LambdaDesign:
    """Result of :func:`design_lambda`: λ, K_p = λK, K_l = (1−λ)K and the predicted ‖T_lp‖∞ = λ‖T_o‖∞."""

    lam: float
    Kp: object
    Kl: object
    To_norm: float
    Tlp_norm: float


def design_lambda(K, To_norm: float, margin: float = 0.9) -> LambdaDesign:
    """The formation design procedure of §3.5.

    Step 2 picks λ < 1/‖T_o‖∞ (here λ = margin/‖T_o‖∞, capped at 1);
    step 3 uses Eq 3.17 with K_p = λK and K_l = (1−λ)K, so that
    T_lp = [I + H(K_p + K_l)]⁻¹ H K_p = λ T_o and ‖T_lp‖∞ = λ‖T_o‖∞ < 1.

    Parameters
    ----------
    K : control.TransferFunction, (num, den) or float
        The single-vehicle controller of step 1 (per channel).
    To_norm : float
        ‖T_o‖∞ = peak σ̄(T_o(jω)) of predecessor following with K.
    margin : float
        Fraction of 1/‖T_o‖∞ used, in (0, 1).

    Returns
    -------
    LambdaDesign
    """
    import control as ct
    if not np.isfinite(To_norm) or To_norm <= 0:
        raise AnalysisError(f"‖T_o‖∞ must be a positive number, got {To_norm}")
    if not 0 < margin < 1:
        raise AnalysisError(f"margin must lie in (0, 1), got {margin}")
    if isinstance(K, tuple):
        K = ct.tf(*K)
    elif np.isscalar(K):
        K = ct.tf([float(K)], [1.0])
    lam = min(1.0, margin / To_norm)
    return LambdaDesign(lam, lam * K, (1 - lam) * K, float(To_norm), lam * float(To_norm))
