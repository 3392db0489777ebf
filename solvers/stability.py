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

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from meshflight.components.errors import AnalysisError

__all__ = ["OMEGA", "Propagation", "propagation", "frequency_response", "complementary_sensitivity",
           "closed_loop_poles", "disturbance_to_error", "uniform_bound", "design_lambda", "LambdaDesign",
           "l1_norm", "rebuild_string", "nominal_mode"]


from ._freqresp import _fmt_poles, frequency_response, l1_norm  # noqa: E402,F401  (re-exported)
from ._formation_loop import (OMEGA, _formation, _leader_split, _linearize, _model, _refine_peak,  # noqa: E402,F401
                              closed_loop_poles, nominal_mode)
from ._disturbance import (LambdaDesign, design_lambda, disturbance_to_error, rebuild_string,  # noqa: E402,F401
                           uniform_bound)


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
    levels : dict
        Followers by level (level → list of follower entries of the formation).
    note : str
        Why T is undefined, when it is.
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
    return diagram.upstream([ref.split(".")[0]], cut=[cut])


def complementary_sensitivity(diagram):
    """Minimal state-space realization of T (T, T_lp or T_o) from the diagram (see module docstring).

    The one definition of the complementary sensitivity for vehicles that read
    positions; the UAV mesh, whose followers sense [p; ṗ], has
    :func:`meshflight.solvers.uav_analysis.sensed_complementary_sensitivity`.

    Parameters
    ----------
    diagram : Diagram
        A string or mesh formation (e.g. from a pattern).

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

