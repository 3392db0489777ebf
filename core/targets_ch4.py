"""Reproduction targets of Chapter 4: communication limits of estimation over a lossy link."""
from __future__ import annotations

import os

import numpy as np

from meshflight.reproduce import Target
from meshflight.solvers import estimation as est


def _figdir() -> str:
    d = os.environ.get("MESHFLIGHT_FIGURES") or os.path.join(os.getcwd(), "docs", "figures")
    os.makedirs(d, exist_ok=True)
    return d


def t41():
    # Theorem 4.3 with C invertible: the divergence threshold of E[M(k)] equals 1/rho(A)^2
    A = np.array([[1.5, 0.3], [0.0, 0.7]])
    C = np.eye(2)
    B, V, W = np.eye(2), np.eye(2), np.eye(2)
    pc = float(est.critical_loss_rate(A, C))
    thr = float(est.boundedness_threshold(A, B, C, V, W))
    ok = abs(thr - pc) <= 0.01 * pc
    return f"threshold {thr:.4f} = 1/ρ² {pc:.4f} (C invertible)", ok


def t42():
    s = est.counterexample_443()
    thr = float(est.boundedness_threshold(s.A, s.B, s.C, s.V, s.W))
    pc = float(est.critical_loss_rate(s.A, s.C))
    ok = abs(thr - 1 / 16) <= 0.01 / 16
    try:
        from meshflight._pyplot import pyplot
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(6, 4))
        for p in (0.03, 0.05, 0.0625, 0.08, 0.12):
            r = est.expected_prediction_covariance(s.A, s.B, s.C, s.V, s.W, p, 18, method="exact", merge_rtol=1e-6)
            ax.semilogy(r.k, r.trace, "o-", ms=3, label=f"p = {p}")
        ax.set_xlabel("step k")
        ax.set_ylabel("tr E[M(k)]")
        ax.set_title("§4.4.3: E[M(k)] bounded only for p < 1/16 (1/ρ² = 0.25)")
        ax.legend()
        ax.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        fig.savefig(os.path.join(_figdir(), "ch4_counterexample.png"), dpi=100)
        plt.close(fig)
    except Exception:  # noqa: BLE001 - the figure is a courtesy; the number is the target
        pass
    return f"{thr:.4f} (1/ρ² = {pc:.2f})", ok, [{"name": "boundedness threshold p", "value": thr,
                                                "thesis": 1 / 16, "unit": "", "tolerance_rel": .01}]


def t43():
    reg = est.feasible_region(bits=16, n=3, rates=np.array([48.0, 144.0, 480.0, 4800.0]))
    A_c = est.A_C_SECTION_45
    # independent: p_max = 1 / rho(expm(A_c * 48 / R))^2
    from scipy.linalg import expm
    ref = [min(1.0, 1.0 / max(abs(np.linalg.eigvals(expm(A_c * 48.0 / R)))) ** 2) for R in reg.rates]
    ok = bool(np.allclose(reg.p_max, ref, rtol=1e-9))
    try:
        est.plot_feasible_region(path=os.path.join(_figdir(), "ch4_feasible_region.png"))
    except Exception:  # noqa: BLE001
        pass
    return "p_max(R) at 48, 144, 480, 4800 bit/s: " + ", ".join(f"{v:.3g}" for v in reg.p_max), ok


TARGETS = [
    Target("4.1", "Theorem 4.3: E[M(k)] bounded ⇔ pρ(A)² < 1 when C is invertible", "theorem", t41,
           "python -c 'from meshflight.solvers.estimation import boundedness_threshold'", "1 %"),
    Target("4.2", "§4.4.3 counterexample: E[M(k)] unbounded for p above", "1/16 = 0.0625 (not 1/ρ² = 0.25)", t42,
           "python -c 'from meshflight.solvers.estimation import counterexample_443'", "1 %"),
    Target("4.3", "§4.5 feasible (p, R) region: p·ρ(e^{A_c·48/R})² < 1 (Fig 4.4)", "curve", t43,
           "python -c 'from meshflight.solvers.estimation import plot_feasible_region'", "exact formula"),
]
