"""The built-in check: the MJLS moment recursions against a Monte Carlo ensemble of the co-simulation.

How the linearized model relates to the simulated signals
---------------------------------------------------------
:func:`~meshflight.solvers.linearize.linearize` returns the mode matrices
(A_i, B_i, C_i, D_i) in deviation coordinates and drops every constant.  For
an affine diagram (every block affine in every mode, as the lossy platoon and
the UAV meshes are) one co-simulation step in joint mode i is *exactly*

    x(k+1) = F_i(x(k), r(t_k), ṙ_k),   s(k) = G_i(x(k), r(t_k))

with F_i, G_i affine, r the time sources' values and ṙ_k = (r(t_{k+1}) − r(t_k))/h
their slope over the step, which the exact method first-order holds into the
LTI set while the MJLS zero-order holds w.  With the [analysis] inputs w = the
sources' outputs and x_op = the initial state, ξ = basisᵀ(x − x_op) (the
linearizer's kept coordinates) follows

    ξ(k+1) = A_i ξ(k) + B_i (w(k) − w(0)) + basisᵀ (δ_i + G₁ ṙ_k)
    z(k)   = W s(k) = o_i + C_i ξ(k) + D_i (w(k) − w(0))

where δ_i = F_i(x_op, r(0), 0) − x_op (the drift at the operating point, zero
at an equilibrium), G₁ the first-order-hold gain of the sources, o_i = W G_i(x_op, r(0))
and W the outputs' weights.  δ_i, G₁ and o_i are read off the co-simulation's
own step (:mod:`._cosim_linear`) at x_op — never from the MJLS — so a wrong
A, B, C or D shows as a disagreement.  The unobservable part the linearizer
removed is invariant under every A_i and invisible in z, so the projection is exact.

The comparison
--------------
At every step k and analysed output z_r, the ensemble mean of z_r and of z_r² are
compared with the prediction through z-scores with the ensemble's own standard
error (sample std / √R).  Where the ensemble has no spread (every run equal,
e.g. at k = 0 or while no loss can have acted yet), the standard error is 0 and
the point agrees when ensemble and prediction differ by at most
1e-9 (1 + |prediction|) — then its z-score is 0 — and is reported as infinite otherwise.

Each point must lie within 4σ, but the largest of n ≈ 2 × outputs × steps
z-scores exceeds 4 by chance far too often (on the lossy platoon, 8 020
points, a correct model gave max |z| > 4 for 2 of 6 seeds at R = 1000).  So the
check agrees when the largest |z| is at most the Bonferroni bound
Φ⁻¹(1 − α / 2n) for a family-wise false-alarm rate α = 1e-3, and never less
than 4: 5.29 for the platoon.  Bonferroni holds for correlated points too.

A limit of any test with the ensemble's own standard error: an event rarer
than about 1/R that moves an output far (a held value far from the signal,
kept through k losses in a row with probability p^k) is missing from most
ensembles, and then the ensemble's spread is too small at those steps and
the check disagrees although the model is right.  Seen on
tests/resources/ensemble/three_links.toml with ch3's held value starting
5 m off (3.2e-4 chance of five losses in a row, R = 4000): max |z| 28–92.
More runs, or an initial held value at the signal, remove it.
"""
from __future__ import annotations

import numpy as np

from meshflight.components.errors import AnalysisError

from ._cosim_linear import linear_step
from .cosim import _Engine, simulate
from .mjls_moments import MomentTrajectory, output_moments

#: the per-point bound on |z|: the family-wise bound is never below it
Z_BOUND = 4.0
#: family-wise false-alarm rate of the check (Bonferroni over all compared points)
ALPHA = 1e-3
#: relative tolerance where the ensemble has no spread
FLAT_TOL = 1e-9


def _outputs(d, m) -> tuple[list[tuple[str, int]], np.ndarray]:
    """(signal, component) of every MJLS output and its weight, from the [analysis] table."""
    from .linearize import _resolve
    sig = _resolve(d, None, None)
    comps, weights = [], []
    for ref, w in zip(sig.outputs, sig.weights):
        size = d.blocks[ref.split(".")[0]].port(ref.split(".")[1]).size
        comps += [(ref, i) for i in range(size)]
        weights += list(np.broadcast_to(w, (size,)))
    if len(comps) != m.n_outputs:
        raise AnalysisError(f"the MJLS has {m.n_outputs} outputs but the [analysis] table names {len(comps)}",
                            file=d.source)
    return comps, np.array(weights, float)


def _inputs(d, m, eng) -> list[tuple[str, int]]:
    """(source signal, component) of every MJLS input; refuse inputs the co-simulation does not drive."""
    from .interconnect import is_source
    out = []
    for name in m.input_names:
        ref, _, idx = name.partition("[")
        b, p = ref.split(".")
        blk = d.blocks[b]
        if p in blk.inputs:
            raise AnalysisError(f"[analysis] input {ref!r} is an input port: the co-simulation adds no disturbance "
                                "there, so the Monte Carlo check cannot excite it", file=d.source, block=b, port=p)
        if not is_source(blk):
            raise AnalysisError(f"[analysis] input {ref!r} is the output of block {b!r}, which is not a time source: "
                                "the co-simulation computes it, the MJLS takes it as given", file=d.source,
                                block=b, port=p)
        out.append((ref, int(idx[:-1]) if idx else 0))
    return out


def _probe(d, m, steps: int):
    """w(k) − w(0), the per-mode state excitation and output offsets, π(0): see the module docstring."""
    if not getattr(m, "mode_tuples", None) and hasattr(m, "enumerate"):
        m = m.enumerate()
    tuples, chans = m.mode_tuples, [c.name for c in m.channel_blocks]
    eng = _Engine(d, None, "exact")
    for g in eng.groups:
        g.tabulate(eng.h, steps + 2)
    N = len(tuples)
    plan = linear_step(eng, steps, runs=N)
    if plan is None:
        raise AnalysisError("the Monte Carlo check needs an affine diagram (every block affine in every mode, "
                            "no FMU): only then is the MJLS exact", file=d.source)
    w_refs = _inputs(d, m, eng)
    sig_col = lambda ref, c: plan.sig_cols[eng.port_slice[ref].start + c]
    src = plan.sources                                   # (steps + 2, [r | dr]) by source column
    r0 = plan.r_cols.start
    n_r = plan.dr_cols.start - r0 if plan.dr_cols.stop > plan.dr_cols.start else src.shape[1]
    w_cols = [sig_col(ref, c) - r0 for ref, c in w_refs]
    others = [j for j in range(n_r) if j not in set(w_cols)]
    moving = [j for j in others if np.ptp(src[:steps + 1, j]) > 0]
    if moving:
        name = next(n for n, sl in eng.port_slice.items() if any(sig_col(n, c) - r0 == moving[0]
                                                                  for c in range(sl.stop - sl.start)))
        raise AnalysisError(f"source signal {name!r} varies over the run but is not an [analysis] input: the MJLS "
                            "cannot predict its effect", file=d.source, block=name.split(".")[0])
    w = src[:steps + 1, w_cols] - src[0, w_cols]
    # the operating point in every mode: x_op, sources at r(0), no slope
    theta = np.array([[t[chans.index(c.name)] for t in tuples] for c in eng.channels], np.intp).reshape(-1, N)
    plan.sources = np.vstack([np.concatenate([src[0, :n_r], np.zeros(src.shape[1] - n_r)])])
    x_op = plan.v[:plan.n_x, 0].copy()
    plan.set_modes(theta)
    plan.outputs(0)
    s_op = plan.signals()                                # (n_sig, N)
    plan.advance()
    drift = plan.v[:plan.n_x] - x_op[:, None]            # (n_x, N)
    U = plan.update[0]
    foh = (U[:, plan.dr_cols] @ src[:steps, n_r:].T).T if plan.dr_cols.stop > plan.dr_cols.start \
        else np.zeros((steps, plan.n_x))
    full = m.full_state_names
    where = {nm: i for i, nm in enumerate(plan.x_names)}
    missing = [nm for nm in full if nm not in where]
    if missing:
        raise AnalysisError(f"state {missing[0]!r} of the MJLS is not a state of the co-simulation", file=d.source)
    idx = np.array([where[nm] for nm in full], np.intp)
    Q = m.basis if getattr(m, "basis", None) is not None else np.eye(len(full))
    e = np.einsum("kn,nr->kr", foh[:, idx], Q)[:, None, :] + (drift[idx].T @ Q)[None, :, :]   # (steps, N, n)
    comps, weights = _outputs(d, m)
    rows = np.array([eng.port_slice[ref].start + c for ref, c in comps], np.intp)
    o = (weights[:, None] * s_op[rows]).T                # (N, q)
    pi0 = np.ones(1)
    for c in m.channel_blocks:
        pi0 = np.kron(pi0, np.asarray(c.initial_mode_distribution(), float))
    return m, w, e, np.broadcast_to(o[None], (steps + 1, N, len(comps))), pi0, comps, weights


def predict(d, m, steps: int) -> tuple[MomentTrajectory, list[tuple[str, int]], np.ndarray]:
    """Predicted E[z(k)] and E[z(k)²] of the analysed outputs, with their (signal, component) and weights."""
    m, w, e, o, pi0, comps, weights = _probe(d, m, steps)
    traj = output_moments(m, steps, w, state_excitation=e, output_offset=o, initial=pi0)
    return traj, comps, weights


def z_scores(pred: float, samples: np.ndarray) -> np.ndarray:
    """|z| of the ensemble mean of ``samples`` (axis 0: runs) against ``pred``; flat points as documented."""
    R = samples.shape[0]
    mean = samples.mean(axis=0)
    se = samples.std(axis=0, ddof=1) / np.sqrt(R) if R > 1 else np.zeros_like(mean)
    diff = np.abs(mean - pred)
    flat = se <= 1e-14 * (1 + np.abs(mean))
    z = np.where(flat, np.where(diff <= FLAT_TOL * (1 + np.abs(pred)), 0.0, np.inf), diff / np.where(flat, 1, se))
    return z


def family_bound(points: int, alpha: float = ALPHA) -> float:
    """Bonferroni bound on the largest of ``points`` |z|-scores at family-wise rate ``alpha``, at least 4."""
    from scipy.stats import norm
    return max(Z_BOUND, float(norm.isf(alpha / (2 * max(points, 1)))))


def monte_carlo_check(d, runs: int, *, seed: int = 0, t_final: float | None = None, executor=None,
                      progress: bool | None = None) -> dict:
    """Ensemble of ``runs`` co-simulations against the MJLS moment recursions of :func:`linearize`.

    Returns
    -------
    dict
        ``{"runs", "seed", "max_z_score", "agrees", "worst": {"output", "t", "moment"}, "outputs",
        "time", "predicted_mean", "predicted_second", "ensemble_mean", "ensemble_std"}`` (arrays per output).
    """
    from .linearize import linearize
    b = d.build()
    if not b.channels:
        raise AnalysisError("--monte-carlo needs a diagram with a lossy channel", file=b.source)
    m = linearize(b)
    t_final = b.t_final if t_final is None else t_final
    t_final = 10.0 if t_final is None else float(t_final)
    steps = int(round(t_final / b.sample_time))
    traj, comps, weights = predict(b, m, steps)
    signals = sorted({ref for ref, _ in comps}, key=[ref for ref, _ in comps].index)
    ens = simulate(b, t_final, seed=seed, runs=runs, record=signals, method="exact", executor=executor,
                   progress=progress)
    Z = np.stack([weights[j] * (ens.samples(ref) if ens.samples(ref).ndim == 2 else ens.samples(ref)[:, :, c])
                  for j, (ref, c) in enumerate(comps)], axis=2)                     # (R, steps + 1, q)
    zm = z_scores(traj.mean, Z)
    zs = z_scores(traj.second, Z ** 2)
    worst = max(((float(zm.max()), "mean", np.unravel_index(np.argmax(zm), zm.shape)),
                 (float(zs.max()), "second moment", np.unravel_index(np.argmax(zs), zs.shape))))
    names = [f"{ref}[{c}]" if d.blocks[ref.split(".")[0]].port(ref.split(".")[1]).size > 1 else ref
             for ref, c in comps]
    k, j = (int(x) for x in worst[2])
    bound = family_bound(zm.size + zs.size)
    return {"runs": int(runs), "seed": seed, "max_z_score": worst[0], "agrees": bool(worst[0] <= bound),
            "bound": bound, "points": int(zm.size + zs.size), "beyond_4_sigma": int((zm > Z_BOUND).sum()
                                                                                   + (zs > Z_BOUND).sum()),
            "worst": {"output": names[j], "t": float(ens.time[k]), "moment": worst[1]},
            "batched": bool(ens.meta["batched"]), "outputs": names, "weights": weights.tolist(),
            "time": ens.time, "predicted_mean": traj.mean, "predicted_second": traj.second,
            "ensemble_mean": Z.mean(axis=0), "ensemble_std": Z.std(axis=0, ddof=1) if runs > 1 else 0 * Z[0],
            "max_z_mean": float(zm.max()), "max_z_second": float(zs.max())}
