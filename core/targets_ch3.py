"""Reproduction targets 3.1–3.5 (thesis Chapter 3, vehicle meshes), computed from the shipped topologies."""
from __future__ import annotations

import numpy as np

from meshflight.reproduce import Target

TOL = "1 % on norms, 3 % on frequencies"
PRED, LEAD = "ch3_mesh_predecessor", "ch3_mesh_leader"


# the same loading and caching as Chapter 2's targets
from meshflight.targets_ch2 import _close, _diagram, _prop  # noqa: E402


def _vec(p) -> str:
    return "[" + ", ".join(f"{a:.2f}{b:+.2f}i" if abs(b) >= 5e-3 else f"{a:.2f}" for a, b in p["rho_vector"]) + "]"


def _t31():
    p = _prop(PRED)
    v = np.array([complex(a, b) for a, b in p["rho_vector"]])
    want = np.array([0.30 + 0.30j, 0.90])
    ok = (_close(p["rho_peak"], 1.30, .01) and _close(p["rho_omega"], 1.29, .03)
          and np.max(np.abs(v - want)) <= 0.01)            # the thesis prints two digits
    nums = [{"name": "peak ρ[T_o]", "value": float(p["rho_peak"]), "thesis": 1.30, "unit": "", "tolerance_rel": .01},
            {"name": "ω at the ρ peak", "value": float(p["rho_omega"]), "thesis": 1.29, "unit": "rad/s",
             "tolerance_rel": .03}]
    return f"{p['rho_peak']:.3f}, {p['rho_omega']:.3f} rad/s, {_vec(p)}", bool(ok), nums


def _t32():
    p = _prop(PRED)
    w = p["sigma_min_gt1_below"]
    return f"{w:.3f} rad/s", _close(w, 2.0, .03)


def _t33():
    p = _prop(LEAD)
    ok = _close(p["rho_peak"], 0.65, .01) and _close(p["rho_omega"], 1.29, .03)
    return f"{p['rho_peak']:.3f} at {p['rho_omega']:.3f} rad/s", ok


def _t34():
    from meshflight.propagation import level_errors
    out = []
    ok = True
    for name, want in ((PRED, "grow"), (LEAD, "shrink")):
        lev = level_errors(_diagram(name))
        peaks = [float(lv["e_norm"].max()) for lv in lev["levels"].values()]
        d = np.diff(peaks)
        ok &= bool(np.all(d > 0) if want == "grow" else np.all(d < 0))
        out.append(f"{'predecessor' if name == PRED else 'leader+predecessor'} peak ‖E_L‖, L=1..{len(peaks)}: "
                   + ", ".join(f"{v:.3f}" for v in peaks))
    return "; ".join(out), ok


def _t35():
    from meshflight.solvers.stability import closed_loop_poles, design_lambda, propagation
    p = _prop(PRED)
    # K of step 1: the controller block of the first follower (predecessor following, u = K e)
    pred = _diagram(PRED)
    k = pred.blocks[pred.formation.followers[0]["control"].split(".")[0]].params
    des = design_lambda(([float(k["gain"]) * float(x) for x in np.atleast_1d(k["num"])],
                         [float(x) for x in np.atleast_1d(k["den"])]), p["sigma_peak"])
    d = _diagram(LEAD, (("pattern.lambda", des.lam),))
    closed_loop_poles(d)                                         # raises if the mesh is not stable
    To = propagation(_diagram(PRED)).T
    lp = propagation(d)
    err = float(np.max(np.abs(lp.T - des.lam * To)) / np.max(np.abs(lp.T)))
    n = lp.numbers
    ok = err < 1e-6 and n["sigma_peak"] < 1 and n["rho_peak"] < 1
    return (f"λ = {des.lam:.3f} (0.9/‖T_o‖∞, ‖T_o‖∞ = {p['sigma_peak']:.3f}): ‖T_lp‖∞ = {n['sigma_peak']:.3f} "
            f"= λ‖T_o‖∞ {des.Tlp_norm:.3f}, max|T_lp − λT_o|/max|T_lp| = {err:.1e}, mesh stable"), ok


TARGETS = [
    Target("3.1", "peak ρ[T_o(jω)], ω, eigenvector (Eq 3.15/3.16, Fig 3.5)", "1.30, 1.29 rad/s, [0.30+0.30i, 0.90]",
           _t31, "meshflight analyze topologies/thesis/ch3_mesh_predecessor.toml --json", TOL + ", 0.01 on entries"),
    Target("3.2", "σ_min(T_o(jω)) > 1 for ω below", "2 rad/s", _t32,
           "meshflight analyze topologies/thesis/ch3_mesh_predecessor.toml --json", "3 %"),
    Target("3.3", "peak ρ[T_lp(jω)], K_l = K_p = K/2 (Eq 3.17, Fig 3.8)", "0.65 at 1.29 rad/s", _t33,
           "meshflight analyze topologies/thesis/ch3_mesh_leader.toml --json", TOL),
    Target("3.4", "level-set errors E₁…E₄ grow (predecessor, Fig 3.7) and shrink (leader+predecessor, Fig 3.9)",
           "qualitative", _t34,
           "meshflight analyze topologies/thesis/ch3_mesh_predecessor.toml --report out/ch3_mesh_predecessor",
           "strictly monotone peaks"),
    Target("3.5", "design procedure of §3.5: λ < 1/‖T_o‖∞, K_p = λK, K_l = (1−λ)K", "T_lp = λT_o, mesh stable",
           _t35, "meshflight analyze topologies/thesis/ch3_mesh_leader.toml --set pattern.lambda=0.688 --json",
           "identity to 1e-6"),
]
