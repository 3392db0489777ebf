"""Reproduction targets 2.1–2.8 (thesis Chapter 2, vehicle strings), computed from the shipped topologies.

Frequency-domain values come from :func:`meshflight.solvers.stability.propagation`
and :func:`~meshflight.solvers.stability.disturbance_to_error` on the
linearized diagrams; peak-error ratios from the co-simulation.
"""
from __future__ import annotations

import functools

import numpy as np

from meshflight.reproduce import Target

TOL = "1 % on norms, 3 % on frequencies"


def _close(got: float, want: float, rel: float) -> bool:
    return got is not None and abs(got - want) <= rel * abs(want)


@functools.lru_cache(maxsize=None)
def _diagram(name: str, overrides: tuple = ()):
    from meshflight.topologies import load, path
    return load(path(f"thesis/{name}.toml"), overrides=dict(overrides))


@functools.lru_cache(maxsize=None)
def _prop(name: str) -> dict:
    from meshflight.propagation import propagation_json
    return propagation_json(_diagram(name))


@functools.lru_cache(maxsize=None)
def _peak_ratio(name: str) -> float:
    """Peak |e_5| / peak |e_4| of a 40 s co-simulation (Figs 2.6, 2.14)."""
    from meshflight.solvers.cosim import simulate
    r = simulate(_diagram(name), 40.0, seed=0)
    f = r.followers()
    return f[-1]["peak_spacing_error"] / f[-2]["peak_spacing_error"]


def _t21():
    p = _prop("ch2_predecessor")
    ok = (_close(p["sigma_peak"], 1.21, .01) and _close(p["sigma_omega"], 0.93, .03)
          and _close(p["S_at_sigma_peak"], 0.50, .01))
    return f"{p['sigma_peak']:.3f}, {p['sigma_omega']:.3f} rad/s, {p['S_at_sigma_peak']:.3f}", ok


def _t22():
    p = _prop("ch2_predecessor")
    return f"{p['t_l1']:.3f}", _close(p["t_l1"], 1.37, .01)


def _t23():
    r = _peak_ratio("ch2_predecessor")
    return f"{r:.3f}", _close(r, 1.10, .01)


def _t24():
    p = _prop("ch2_predecessor_k2")
    r = _peak_ratio("ch2_predecessor_k2")
    return f"{p['sigma_peak']:.3f}; {r:.3f}", _close(p["sigma_peak"], 1.44, .01) and _close(r, 1.18, .01)


def _t25():
    p = _prop("ch2_leader_predecessor")
    ok = _close(p["sigma_peak"], 0.605, .01) and _close(p["sigma_omega"], 0.93, .03)
    return f"{p['sigma_peak']:.4f} at {p['sigma_omega']:.3f} rad/s", ok


def _t26():
    pre = _prop("ch2_predecessor")["disturbance_to_error"]
    lp = _prop("ch2_leader_predecessor")
    peaks_p = [pre[k]["peak"] for k in ("1", "2", "5", "10")]
    peaks_l = [lp["disturbance_to_error"][k]["peak"] for k in ("1", "2", "5", "10")]
    bound = lp["uniform_bound"]
    grows = all(b >= a - 1e-9 for a, b in zip(peaks_p, peaks_p[1:])) and peaks_p[-1] > 2 * peaks_p[0]
    bounded = bound is not None and max(peaks_l) <= bound
    txt = (f"predecessor peaks (N=1,2,5,10) {', '.join(f'{v:.3g}' for v in peaks_p)}; leader+predecessor "
           f"{', '.join(f'{v:.3g}' for v in peaks_l)} ≤ Eq 2.25 bound {bound:.3g}")
    return txt, grows and bounded


def _kf0(d) -> float:
    """K_f(0) of the bidirectional string: the DC gain of block ``kf1`` (the pattern's K_f of follower 1)."""
    t = d.blocks["kf1"].params
    num, den = np.atleast_1d(t["num"]), np.atleast_1d(t["den"])
    return float(num[-1] / den[-1]) * float(t["gain"])


def _t27():
    d = _diagram("ch2_bidirectional")
    tde = _prop("ch2_bidirectional")["disturbance_to_error"]
    kf = abs(_kf0(d))
    rows, ok = [], True
    for k in ("1", "2", "5", "10"):
        N = int(k)
        U = np.triu(np.ones((N, N)))
        exact = np.linalg.svd(U, compute_uv=False)[0] / kf      # E(0) = -U_N D(0)/K_f(0), proof of Thm 2.3
        dc = tde[k]["dc"]
        ok &= dc >= np.sqrt(N) / kf - 1e-9 and abs(dc - exact) <= 1e-6 * exact
        rows.append(f"N={N}: {dc:.3f} (≥ √N/|K_f(0)| = {np.sqrt(N) / kf:.3f})")
    return "; ".join(rows), bool(ok)


def _t28():
    tde = _prop("ch2_bidirectional_integral")["disturbance_to_error"]
    dc_zero = all(tde[k]["dc"] < 1e-3 for k in tde)
    p5, p10 = tde["5"]["peak"], tde["10"]["peak"]
    unstable = [k for k in tde if not tde[k]["stable"]]
    txt = (f"DC gain ≈ 0 for all N (≤ {max(tde[k]['dc'] for k in tde):.1e} at 1e-6 rad/s); peak N=5 {p5:.3g} > "
           f"N=10 {p10:.3g} on the jω axis")
    if unstable:
        poles = tde[unstable[-1]]["unstable_poles"][0]
        txt += (f" — but the loop is unstable for N = {', '.join(unstable)} (e.g. poles "
                f"{poles[0]:.3g}±{abs(poles[1]):.3g}j at N={unstable[-1]}), so the N=10 curve is not a gain")
    return txt, None if dc_zero and p5 > p10 else False


TARGETS = [
    Target("2.1", "‖T‖∞, ω at peak, |S(jω₀)| (predecessor, Fig 2.4)", "1.21, 0.93 rad/s, 0.50", _t21,
           "meshflight analyze topologies/thesis/ch2_predecessor.toml --json", TOL),
    Target("2.2", "‖t‖₁ of the impulse response of T (Eq 2.9)", "1.37", _t22,
           "meshflight analyze topologies/thesis/ch2_predecessor.toml --json", "1 %"),
    Target("2.3", "peak spacing error ratio car 5 / car 4 (Fig 2.6)", "1.10", _t23,
           "meshflight run topologies/thesis/ch2_predecessor.toml --json", "1 %"),
    Target("2.4", "‖T₂‖∞; peak error ratio car 5 / car 4 with K₂ (Figs 2.13, 2.14)", "1.44; 1.18", _t24,
           "meshflight analyze topologies/thesis/ch2_predecessor_k2.toml --json; "
           "meshflight run topologies/thesis/ch2_predecessor_k2.toml --json", "1 %"),
    Target("2.5", "‖T_lp‖∞ (leader + predecessor, K_l = K_p = K/2, Fig 2.7)", "0.605 at 0.93 rad/s", _t25,
           "meshflight analyze topologies/thesis/ch2_leader_predecessor.toml --json", TOL),
    Target("2.6", "σ̄(T_de) for N = 1, 2, 5, 10: grows (predecessor), bounded by Eq 2.25 (leader+predecessor)",
           "qualitative + bound", _t26,
           "meshflight analyze topologies/thesis/ch2_leader_predecessor.toml --report out/ch2_lp", "monotone; ≤ bound"),
    Target("2.7", "DC gain of T_de, bidirectional K_p = K_f (Theorem 2.3, Fig 2.12 left)", "≥ √N/|K_f(0)|", _t27,
           "meshflight analyze topologies/thesis/ch2_bidirectional.toml --json", "exact (1e-6)"),
    Target("2.8", "bidirectional with integrator: DC gain 0, peak N=5 > N=10 (Fig 2.12 right)", "qualitative", _t28,
           "meshflight analyze topologies/thesis/ch2_bidirectional_integral.toml --json", "qualitative"),
]
