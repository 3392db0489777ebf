"""Reproduction targets of the thesis' Chapter 6 (formation of nine helicopters), ids 6.1–6.4.

Values and tolerances from ``shared/reference/thesis-targets.md``; the
issue allows 5 % on the peak frequencies of 6.1 and a crossover in
[0.45, 0.55] for 6.4.
"""
from __future__ import annotations

import functools

import numpy as np

from meshflight.reproduce import Target
from meshflight.topologies import load, path

PRED = "thesis/ch6_uav_mesh_predecessor.toml"
LEAD = "thesis/ch6_uav_mesh_leader.toml"
VEHICLES = ("1_2", "1_3", "2_3", "3_3")


@functools.lru_cache(maxsize=1)
def _propagation() -> dict:
    from meshflight.solvers.uav_analysis import mesh_propagation
    return mesh_propagation(load(path(PRED)))


def _rel(got: float, want: float) -> float:
    return abs(got - want) / abs(want)


def _t61():
    r = _propagation()
    ok = (_rel(r["sigma_peak"], 2.27) <= 0.01 and _rel(r["sigma_omega"], 2.44) <= 0.05
          and _rel(r["rho_peak"], 1.77) <= 0.01 and _rel(r["rho_omega"], 1.15) <= 0.05)
    return (f"{r['sigma_peak']:.3f} at {r['sigma_omega']:.3f} rad/s; {r['rho_peak']:.3f} at "
            f"{r['rho_omega']:.3f} rad/s", ok)


def _t62():
    v = np.array([complex(*c) for c in _propagation()["rho_vector"]])
    want = np.array([-0.08 + 0.32j, 0.94, 0.01 - 0.01j, 0.0])
    txt = "[" + "; ".join(f"{c.real:.2f}{c.imag:+.2f}i" for c in v) + "]"
    return txt, bool(np.max(np.abs(v - want)) <= 0.02)


def _t63():
    from meshflight.solvers.cosim import simulate
    peaks = {}
    for key, rel in (("pred", PRED), ("lead", LEAD)):
        r = simulate(load(path(rel), overrides={"reference.pole": 0.0}), 30.0,
                     record=[f"e_{v}.e" for v in VEHICLES] + [f"k_{v}.delta" for v in VEHICLES])
        peaks[key] = ([float(np.abs(r[f"e_{v}.e"][:, 1]).max()) for v in VEHICLES],
                      [float(np.abs(r[f"k_{v}.delta"][:, 1]).max()) for v in VEHICLES])
    grow = lambda xs: all(b > a for a, b in zip(xs, xs[1:]))
    shrink = lambda xs: all(b < a for a, b in zip(xs, xs[1:]))
    ok = grow(peaks["pred"][0]) and grow(peaks["pred"][1]) and shrink(peaks["lead"][0])
    f = lambda xs: "/".join(f"{x:.2f}" for x in xs)
    return (f"peak x errors (1,2)/(1,3)/(2,3)/(3,3): predecessor {f(peaks['pred'][0])} ft, "
            f"λ=0.4 {f(peaks['lead'][0])} ft; peak δ_lon predecessor {f(peaks['pred'][1])}, "
            f"λ=0.4 {f(peaks['lead'][1])}", ok)


def _t64():
    import control as ct
    from meshflight.solvers.linearize import linearize
    from meshflight.solvers.mjls import MJLS, hinf_norm
    m = linearize(load(path(LEAD), overrides={"channel.policy": "zero"}))
    g0 = float(ct.norm(m.mode(1), p="inf"))      # p = 0: leader packets always received
    g1 = float(ct.norm(m.mode(0), p="inf"))      # p = 1: always lost
    from meshflight.components.channels import BernoulliChannel
    at = lambda p: hinf_norm(MJLS(list(m.A), list(m.B), list(m.C), list(m.D), BernoulliChannel.initial({"p": p}),
                                  m.dt),
                             method="riccati", tol=1e-3)
    ps = [0.45, 0.5, 0.55]
    gs = [at(p) for p in ps]
    cross = None
    for (pa, ga), (pb, gb) in zip(zip(ps, gs), zip(ps[1:], gs[1:])):
        if ga < g1 <= gb:
            cross = pa + (g1 - ga) * (pb - pa) / (gb - ga)
            break
    ok = cross is not None and 0.45 <= cross <= 0.55
    txt = (f"crossover p = {cross:.3f}" if cross is not None else "no crossover in [0.45, 0.55]")
    nums = [{"name": "crossover p", "value": cross, "thesis": 0.50, "unit": "", "tolerance_rel": None,
             "tolerance_abs": 0.05}]
    return (f"{txt} (γ(0) = {g0:.3f}, γ(1) = {g1:.1f} = {g1 / g0:.1f}× nominal; policy 'zero')", ok, nums)


TARGETS = [
    Target("6.1", "peak σ̄(T_o), ω; peak ρ[T_o], ω (Fig 6.5)", "2.27 at 2.44 rad/s; 1.77 at 1.15 rad/s", _t61,
           f"meshflight analyze topologies/{PRED} --json", "1 % on peaks, 5 % on ω"),
    Target("6.2", "eigenvector at the ρ peak (Fig 6.5)", "[−0.08+0.32i; 0.94; 0.01−0.01i; 0]", _t62,
           f"meshflight analyze topologies/{PRED} --json", "±0.02 per component (two printed decimals)"),
    Target("6.3", "predecessor following amplifies x errors and δ_lon (Fig 6.6); λ=0.4 attenuates (Fig 6.7)",
           "qualitative", _t63, f"meshflight run topologies/{LEAD} --set reference.pole=0 --plot out",
           "errors grow / shrink level by level"),
    Target("6.4", "normalized H∞ vs p (Fig 6.9): worse than p=1 above the crossover", "about 0.50", _t64,
           f"meshflight analyze topologies/{LEAD} --loss 0:1:51", "crossover in [0.45, 0.55]"),
]
