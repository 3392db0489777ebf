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
sources' outputs, x_op = the initial state and Λ the map from the co-simulation's
states to the linearizer's kept coordinates, ξ = Λ(x − x_op) follows

    ξ(k+1) = A_i ξ(k) + B_i (w(k) − w(0)) + Λ (δ_i + G₁ ṙ_k)
    z(k)   = W s(k) = o_i + C_i ξ(k) + D_i (w(k) − w(0))

where δ_i = F_i(x_op, r(0), 0) − x_op (the drift at the operating point, zero
at an equilibrium), G₁ the first-order-hold gain of the sources, o_i = W G_i(x_op, r(0))
and W the outputs' weights.  δ_i, G₁ and o_i are read off the co-simulation's
own step (:mod:`._cosim_linear`) at x_op — never from the MJLS — so a wrong
A, B, C or D shows as a disagreement.  Λ is found from the observable
behaviour, Λ A_i^sim = A_i Λ and C_i Λ = C_i^sim on what z sees
(:mod:`._check_coordinates`), whatever coordinates the reducer chose; its
residual is certified (a model that is not the co-simulation's step is refused).
The part of ξ that z cannot see in the modes that occur never reaches z, so
the prediction is exact.

The comparison
--------------
At every step k and analysed output z_r, the ensemble mean of z_r and of z_r² are
compared with the prediction through z-scores with the ensemble's own standard
error (sample std / √R), corrected for the ensemble's skewness γ as Johnson
(JASA 73:536, 1978) does for the t test: (x̄ − μ + γs/6R + γ(x̄ − μ)²/3s) / (s/√R).
Without it the second moments of the control signals (right-skewed: rare
large kicks when packets return, skewness ≈ 4, kurtosis ≈ 23 at R = 1000)
gave one-sided max |z| of 4.2–5.3 on a correct model (5-link platoon, 15
seeds, all below the prediction); with it 3.4–4.2, as for the means.
Where the ensemble has no spread (every run equal, e.g. at k = 0 or while no loss can have acted yet), the standard error is 0 and
the point agrees when ensemble and prediction differ by at most
1e-9 (1 + |prediction|) — then its z-score is 0 — and is reported as infinite otherwise.

Each point should lie within 4σ, but the largest of n ≈ 2 × outputs × steps
z-scores exceeds 4 by chance far too often (8 020 points on the lossy
platoon: max |z| up to 4.2 on a correct model).  So the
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

from ._check_coordinates import left_map, sim_linear_parts
from ._cosim_linear import linear_step
from .cosim import _Engine, simulate
from .mjls_moments import MomentTrajectory, output_moments

#: the per-point bound on |z|: the family-wise bound is never below it
Z_BOUND = 4.0
#: largest relative residual of Λ A = Â Λ, Ĉ Λ = C accepted (rounding grows along the observability rows:
#: 4e-6 measured on the 3x3 UAV mesh at p = 0, 139 states, whose prediction still matches the run to 1e-9)
RESIDUAL_TOL = 1e-4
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


def _inputs(d, m, eng) -> list[tuple[str, int] | None]:
    """(source signal, component) of every MJLS input; None for an input port (the co-simulation adds 0 there)
    or the output of a constant block (w(k) − w(0) = 0).

    An input that replaces the output of a block other than a time source is refused.
    """
    from .interconnect import is_source
    out = []
    for name in m.input_names:
        ref, _, idx = name.partition("[")
        b, p = ref.split(".")
        blk = d.blocks[b]
        constant = not blk.inputs and not blk.n_cont and not blk.n_disc and not blk.compiled().time_varying
        if p in blk.inputs or constant:      # an added disturbance, or a constant: no deviation from w(0)
            out.append(None)
            continue
        if not is_source(blk):
            raise AnalysisError(f"[analysis] input {ref!r} is the output of block {b!r}, which is not a time source: "
                                "the co-simulation computes it, the MJLS takes it as given", file=d.source,
                                block=b, port=p)
        out.append((ref, int(idx[:-1]) if idx else 0))
    return out


def _sources(d, m, eng, plan, steps):
    """w(k) − w(0) of the MJLS inputs from the tabulated sources, and the number of source columns."""
    w_refs = _inputs(d, m, eng)
    sig_col = lambda ref, c: plan.sig_cols[eng.port_slice[ref].start + c]
    src = plan.sources                                   # (steps + 2, [r | dr]) by source column
    r0 = plan.r_cols.start
    n_r = plan.dr_cols.start - r0 if plan.dr_cols.stop > plan.dr_cols.start else src.shape[1]
    w_cols = [sig_col(*wr) - r0 if wr is not None else None for wr in w_refs]
    others = [j for j in range(n_r) if j not in set(w_cols)]
    moving = [j for j in others if np.ptp(src[:steps + 1, j]) > 0]
    if moving:
        name = next(n for n, sl in eng.port_slice.items() if any(sig_col(n, c) - r0 == moving[0]
                                                                  for c in range(sl.stop - sl.start)))
        raise AnalysisError(f"source signal {name!r} varies over the run but is not an [analysis] input: the MJLS "
                            "cannot predict its effect", file=d.source, block=name.split(".")[0])
    w = np.column_stack([src[:steps + 1, j] - src[0, j] if j is not None else np.zeros(steps + 1)
                         for j in w_cols]) if w_cols else np.zeros((steps + 1, 0))
    return w, src, n_r


def _at_operating_point(plan, theta, src, n_r):
    """Signals (n_sig, N) and drift x(1) − x_op (n_x, N) from x_op with sources at r(0), no slope, modes ``theta``."""
    plan.sources = np.concatenate([src[0, :n_r], np.zeros(src.shape[1] - n_r)])[None, :]
    x_op = plan.v[:plan.n_x, 0].copy()
    plan.set_modes(theta)
    plan.outputs(0)
    s_op = plan.signals().copy()
    plan.advance()
    return s_op, plan.v[:plan.n_x] - x_op[:, None]


def _probe(d, m, steps: int):
    """Inputs, state excitation and output offsets per term, π(0): see the module docstring.

    Returns ``(w (steps+1, m), e (steps, T, n), o (steps+1, T, q), π(0), comps, weights)`` with T
    the modes of an enumerated MJLS, or the terms 1, θ_1, …, θ_k of the moment form.
    """
    links = hasattr(m, "links") and hasattr(m, "A0")
    if links:
        chans = [t.name for t in m.links]
        k = len(chans)
        cols = [np.zeros(k, np.intp)] + [np.eye(k, dtype=np.intp)[i] for i in range(k)] + [np.ones(k, np.intp)]
    else:
        chans = list(m.channels)
        cols = [np.asarray(t, np.intp) for t in m.mode_tuples]
    eng = _Engine(d, None, "exact")
    for g in eng.groups:
        g.tabulate(eng.h, steps + 2)
    plan = linear_step(eng, steps, runs=len(cols), exact_limit=None)     # a few columns: any size is cheap
    if plan is None:
        raise AnalysisError("the Monte Carlo check needs an affine diagram (every block affine in every mode, "
                            "no FMU): only then is the MJLS exact", file=d.source)
    unknown = [c.name for c in eng.channels if c.name not in chans]
    if unknown:
        raise AnalysisError(f"channel {unknown[0]!r} is not a mode of the MJLS", file=d.source, block=unknown[0])
    w, src, n_r = _sources(d, m, eng, plan, steps)
    theta = np.array([[col[chans.index(c.name)] for col in cols] for c in eng.channels], np.intp)
    s_op, drift = _at_operating_point(plan, theta.reshape(len(eng.channels), len(cols)), src, n_r)
    foh = (plan.update[0][:, plan.dr_cols] @ src[:steps, n_r:].T).T if plan.dr_cols.stop > plan.dr_cols.start \
        else np.zeros((steps, plan.n_x))
    comps, weights = _outputs(d, m)
    rows = np.array([eng.port_slice[ref].start + c for ref, c in comps], np.intp)
    Lam = _state_map(d, m, eng, steps, chans, links, src, n_r, rows, weights)
    o = (weights[:, None] * s_op[rows]).T                # (columns, q)
    dx = (Lam @ drift).T                                 # (columns, n)
    if links:                                            # affine in the flags: all lost, then each link's increment
        o, dx = _affine_terms(o, d), _affine_terms(dx, d)
        pi0 = np.ones(1)
    else:
        pi0 = np.ones(1)
        for c in m.channel_info:
            pi0 = np.kron(pi0, c.initial)
    fo = foh @ Lam.T                                     # (steps, n), the same in every mode
    e = np.repeat(dx[None], steps, axis=0)
    if links:
        e[:, 0] += fo                                    # on the term 1 only
    else:
        e += fo[:, None, :]
    return w, e, np.broadcast_to(o[None], (steps + 1,) + o.shape), pi0, comps, weights


def _state_map(d, m, eng, steps, chans, links, src, n_r, rows, weights) -> np.ndarray:
    """Λ: the co-simulation's states to the MJLS's coordinates (:mod:`._check_coordinates`), certified.

    The cases are the modes that can occur (a reduction only answers for those): the enumerated
    modes reachable from θ(0), or for the moment form the flags that can occur, one link changed at a time.
    """
    if links:
        ps = [t.p for t in m.links]
        base = np.array([1 if p == 0.0 else 0 for p in ps], np.intp)
        cases = [base] + [np.where(np.arange(len(ps)) == i, 1 - base, base) for i, p in enumerate(ps) if 0 < p < 1]
        model = [(lambda M: (M[0], M[2]))(m.at(c)) for c in cases]
    else:
        from .linearize import active_modes
        act = active_modes(m)
        cases = [np.asarray(m.mode_tuples[i], np.intp) for i in act]
        model = [(m.A[i], m.C[i]) for i in act]
    theta = np.array([[c[chans.index(ch.name)] for c in cases] for ch in eng.channels], np.intp)
    As, Cs = sim_linear_parts(eng, steps, theta.reshape(len(eng.channels), len(cases)), src, n_r, rows, weights)
    Lam, res = left_map(model, list(zip(As, Cs)))
    if res > RESIDUAL_TOL:
        raise AnalysisError(f"the MJLS is not the co-simulation's step seen from z: relative residual {res:.2g} of "
                            "Λ A = Â Λ, Ĉ Λ = C (the linearization disagrees with the master)", file=d.source)
    return Lam


def _affine_terms(vals: np.ndarray, d) -> np.ndarray:
    """Rows [all lost, link 1 alone, …, link k alone, all received] → coefficients [1, θ_1, …, θ_k], checked."""
    base, alone, every = vals[0], vals[1:-1], vals[-1]
    inc = alone - base
    pred = base + inc.sum(axis=0)
    if not np.allclose(pred, every, rtol=1e-9, atol=1e-9 * (1 + np.abs(vals).max())):
        raise AnalysisError("the co-simulation's offsets at the operating point are not affine in the links' flags "
                            "(all links received differs from the sum of each link alone)", file=d.source)
    return np.vstack([base[None], inc])


def predict(d, m, steps: int) -> tuple[MomentTrajectory, list[tuple[str, int]], np.ndarray]:
    """Predicted E[z(k)] and E[z(k)²] of the analysed outputs, with their (signal, component) and weights."""
    w, e, o, pi0, comps, weights = _probe(d, m, steps)
    if hasattr(m, "links"):
        pi0 = None                                       # i.i.d. flags: no mode distribution to carry
    traj = output_moments(m, steps, w, state_excitation=e, output_offset=o, initial=pi0)
    return traj, comps, weights


def z_scores(pred, samples: np.ndarray, skew_corrected: bool = True) -> np.ndarray:
    """|z| of the ensemble mean of ``samples`` (axis 0: runs) against ``pred``; flat points as documented.

    z = (x̄ − μ) / (s/√R) with the ensemble's own s; ``skew_corrected`` adds Johnson's
    correction for a skewed population (N. J. Johnson, "Modified t tests and confidence
    intervals for asymmetrical populations", JASA 73:536–544, 1978):
    x̄ − μ + γ s / (6R) + γ (x̄ − μ)² / (3s), γ the ensemble's skewness.
    """
    R = samples.shape[0]
    mean = samples.mean(axis=0)
    sd = samples.std(axis=0, ddof=1) if R > 1 else np.zeros_like(mean)
    se = sd / np.sqrt(R)
    flat = se <= 1e-14 * (1 + np.abs(mean))
    dev = mean - pred
    if skew_corrected and R > 2:
        sd_ = np.where(flat, 1.0, sd)
        gamma = np.where(flat, 0.0, ((samples - mean) ** 3).mean(axis=0) / sd_ ** 3)
        dev = dev + gamma * sd_ / (6 * R) + gamma * dev ** 2 / (3 * sd_)
    diff = np.abs(dev)
    z = np.where(flat, np.where(np.abs(mean - pred) <= FLAT_TOL * (1 + np.abs(pred)), 0.0, np.inf),
                 diff / np.where(flat, 1, se))
    return z


def family_bound(points: int, alpha: float = ALPHA) -> float:
    """Bonferroni bound on the largest of ``points`` |z|-scores at family-wise rate ``alpha``, at least 4."""
    from scipy.stats import norm
    return max(Z_BOUND, float(norm.isf(alpha / (2 * max(points, 1)))))


def monte_carlo_check(d, runs: int, *, seed: int = 0, t_final: float | None = None, executor=None,
                      progress: bool | None = None) -> dict:
    """Ensemble of ``runs`` co-simulations against the MJLS moment recursions of :func:`linearize`.

    Parameters
    ----------
    d : Diagram
        A diagram with at least one lossy channel and an ``[analysis]`` table.
    runs : int
        Number of loss realizations R of the ensemble.
    seed : int
        Seed of the ensemble (run r uses :func:`~meshflight.solvers.ensemble.run_seed`).
    t_final : float, optional
        Length of each run in seconds (default the topology's ``t_final``, else 10 s).
    executor : optional
        Where the ensemble's pieces run (as :func:`~meshflight.solvers.sweep.map_jobs`).
    progress : bool, optional
        Progress of the ensemble on stderr.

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
