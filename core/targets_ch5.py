"""Reproduction targets of Chapter 5: MJLS synthesis on the §5.7 examples (Theorem 5.4)."""
from __future__ import annotations

import os

import numpy as np

from meshflight.reproduce import Target


def _figdir() -> str:
    d = os.environ.get("MESHFLIGHT_FIGURES") or os.path.join(os.getcwd(), "docs", "figures")
    os.makedirs(d, exist_ok=True)
    return d


def t51():
    from meshflight.solvers.thesis_examples import SECOND_ORDER_A
    v = 1 / max(abs(np.linalg.eigvals(SECOND_ORDER_A))) ** 2
    return f"{v:.4f}", abs(v - 0.228) <= 0.01 * 0.228


def t52():
    from meshflight.solvers.synthesis import critical_loss_probability
    from meshflight.solvers.thesis_examples import second_order_example
    p = critical_loss_probability(second_order_example, 0.0, 0.2, tol=1e-5)
    return f"{p:.4f}", abs(p - 0.121) <= 0.005 * 0.121


def t53():
    from meshflight.plots import plot_loss_curve
    from meshflight.solvers.synthesis import loss_sweep
    from meshflight.solvers.thesis_examples import second_order_example
    ps = [0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.105, 0.11, 0.115, 0.12]
    sw = loss_sweep(second_order_example, ps)
    n = dict(zip(ps, sw.normalized))
    try:
        plot_loss_curve(ps, sw.normalized, os.path.join(_figdir(), "ch5_fig5_3.png"),
                        title="§5.7.1: normalized H∞ vs loss probability (Fig 5.3)")
    except Exception:  # noqa: BLE001 - the figure is a courtesy
        pass
    ok = bool(all(sw.verified) and n[0.1] < 2.5 and n[0.12] > 5 * n[0.1] and np.all(np.diff(sw.normalized) > 0))
    return (f"γ/γ(0) = {n[0.06]:.2f} (p = 0.06), {n[0.1]:.2f} (0.1), {n[0.11]:.2f} (0.11), {n[0.12]:.1f} (0.12); "
            f"{'all verified' if all(sw.verified) else 'NOT all verified'}"), ok


def t54():
    from meshflight.solvers.synthesis import hinf_synthesis
    from meshflight.solvers.thesis_examples import second_order_example
    plant = second_order_example(0.12)
    r = hinf_synthesis(plant)
    c = r.controller
    A, B2, C2 = plant.A[1], plant.B2[1], plant.C2[1]
    s = np.linalg.norm(A)
    e1 = float(np.abs(c.Bc[0]).max())
    e2 = float(np.linalg.norm(c.Cc[0] - c.Cc[1]) / np.linalg.norm(c.Cc[1]))
    e3 = float(np.linalg.norm(c.Ac[0] - (A - B2 @ c.Cc[0])) / s)
    e4 = float(np.linalg.norm(c.Ac[1] - (A + c.Bc[1] @ C2 - B2 @ c.Cc[1])) / s)
    ok = r.verified and e1 == 0 and e2 < 2e-2 and e3 < 2e-2 and e4 < 2e-2
    return f"|B_c0| = {e1:.1g}; C_c0 vs C_c1 {e2:.1e}; A_c0 {e3:.1e}; A_c1 {e4:.1e} (relative)", ok


FIG55_T = (0.02, 0.05, 0.1, 0.2)
FIG55_P = (0.0, 0.5, 0.7, 0.8, 0.9, 0.95)


def fig55_curve(T: float, ps=FIG55_P) -> tuple[list, bool]:
    """Normalized γ(p)/γ(0) of §5.7.2 at sample time T (FOH plant, shift 0.1 rad/s)."""
    from meshflight.solvers.synthesis import loss_sweep
    from meshflight.solvers.thesis_examples import vehicle_following_example
    sw = loss_sweep(lambda p: vehicle_following_example(p, T), list(ps))
    return [float(v) for v in sw.normalized], bool(all(sw.verified))


def knee(ps, normalized, level: float = 2.0) -> float:
    """Loss probability where the normalized curve first crosses ``level``
    (:func:`meshflight.solvers.sweep.crossover`, linear interpolation; 1.0 if it never does)."""
    from meshflight.solvers.sweep import crossover
    p = crossover([{"p": float(q), "normalized": float(v)} for q, v in zip(ps, normalized)], level)
    return 1.0 if p is None else float(p)


def t55():
    # the four curves are independent: one process each (2 cores: ≈ 1 min), on the sweeps' one executor path
    from meshflight.solvers.executors import map_jobs
    workers = max(1, min(len(FIG55_T), os.cpu_count() or 1))
    res = map_jobs(fig55_curve, list(FIG55_T), workers) if workers > 1 else [fig55_curve(T) for T in FIG55_T]
    curves = {T: c for T, (c, _) in zip(FIG55_T, res)}
    verified = all(v for _, v in res)
    knees = {T: knee(FIG55_P, c) for T, c in curves.items()}
    try:
        from meshflight.plots import plot_loss_curve
        plot_loss_curve([list(FIG55_P)] * len(FIG55_T), [curves[T] for T in FIG55_T],
                        os.path.join(_figdir(), "ch5_fig5_5.png"),
                        title="§5.7.2: normalized H∞ vs loss probability (Fig 5.5)",
                        labels=[f"T = {T:g} s" for T in FIG55_T], ylim=(0.9, 6))
    except Exception:  # noqa: BLE001 - the figure is a courtesy
        pass
    i9 = FIG55_P.index(0.9)
    ks = [knees[T] for T in FIG55_T]
    ok = bool(verified and curves[0.02][i9] < 2.0 and all(a > b for a, b in zip(ks, ks[1:]))
              and all(np.all(np.diff(c) >= -1e-3) for c in curves.values()))
    return (f"γ(0.9)/γ(0) = {curves[0.02][i9]:.2f} at T = 0.02 s; knee (γ/γ(0) = 2) at p = "
            + ", ".join(f"{knees[T]:.2f}" for T in FIG55_T)
            + f" for T = {', '.join(f'{T:g}' for T in FIG55_T)} s; "
            f"{'all verified' if verified else 'NOT all verified'}"), ok, _t55_numbers(curves[0.02][i9], knees)


def _t55_numbers(g09, knees) -> list[dict]:
    """The numbers behind 5.5's sentence; the thesis gives a curve (Fig 5.5), no values to compare."""
    return ([{"name": "γ(0.9)/γ(0) at T = 0.02 s", "value": float(g09), "thesis": None, "unit": "",
              "tolerance_rel": None}]
            + [{"name": f"knee p (γ/γ(0) = 2) at T = {T:g} s", "value": float(knees[T]), "thesis": None, "unit": "",
                "tolerance_rel": None} for T in FIG55_T])


TARGETS = [
    Target("5.1", "§5.7.1: 1/ρ(A)², no stabilizing estimator beyond (Theorem 4.3)", "0.228", t51,
           "python -c 'from meshflight.solvers.thesis_examples import SECOND_ORDER_A'"),
    Target("5.2", "§5.7.1: Theorem 5.4 LMI infeasible above p*", "0.121", t52,
           "meshflight synthesize topologies/thesis/ch5_second_order.toml --loss 0.12:0.122:3", "0.5 %"),
    Target("5.3", "§5.7.1: normalized H∞ vs p (Fig 5.3): reasonable below 0.1, knee near 0.11", "curve", t53,
           "meshflight synthesize topologies/thesis/ch5_second_order.toml --loss 0:0.12:13", "shape"),
    Target("5.4", "§5.7.1 at p = 0.12: B_c0 = 0, C_c0 ≈ C_c1, A_c0 ≈ A − B₂C_c0, A_c1 ≈ A + B_c1C₂ − B₂C_c1",
           "structure", t54, "meshflight synthesize topologies/thesis/ch5_second_order.toml --loss 0.12 -o c.toml",
           "2 %"),
    Target("5.5", "§5.7.2 (Fig 5.5): good up to p ≈ 0.9 at T = 0.02 s; knee moves left as T grows", "curve", t55,
           "meshflight synthesize topologies/thesis/ch5_vehicle_following.toml --set sample_time=0.02 --loss 0:0.95:20",
           "shape"),
]
