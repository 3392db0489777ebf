"""Human labels, units and one-line meanings of every quantity meshflight prints or reports.

One table, :data:`QUANTITIES`, used by the text output of ``analyze`` and by the
quantity tables of every report (:func:`meshflight.report.write_report`), so a
quantity reads the same everywhere.  ``—`` marks a dimensionless quantity (a
gain, a ratio, a probability); a quantity the table does not know is shown with
the unit ``?`` — the report tests fail on it, so every reported number gets a row.
"""
from __future__ import annotations

#: dimensionless (a gain between signals of the same unit, a ratio, a probability)
NONE = "—"
UNKNOWN = "?"

#: key → (label, unit, meaning); keys are the JSON keys of ``analyze --json`` and the report numbers
QUANTITIES: dict[str, tuple[str, str, str]] = {
    # propagation (Chapters 2-3; keys of analyze --json "propagation")
    "sigma_peak": ("peak σ̄(T(jω)) = ‖T‖∞", NONE,
                   "largest amplification of a spacing error from one vehicle to the next (> 1: not string/mesh "
                   "stable)"),
    "sigma_omega": ("ω at the σ̄ peak", "rad/s", "frequency of the largest amplification"),
    "rho_peak": ("peak ρ[T(jω)]", NONE, "spectral radius: growth per level far down the formation (> 1: errors "
                                        "grow geometrically, §3.4)"),
    "rho_omega": ("ω at the ρ peak", "rad/s", "frequency of the fastest geometric growth"),
    "rho_vector": ("eigenvector at the ρ peak", NONE, "direction of the errors that grow fastest"),
    "S_at_sigma_peak": ("σ̄(S(jω)) at the σ̄(T) peak", NONE,
                        "how much of the leader's motion reaches the first error at that frequency"),
    "t_l1": ("‖t‖₁ of T", NONE, "peak-to-peak (L1 impulse-response) gain of T; > 1: the peak error can grow "
                                "from car to car (Eq 2.9)"),
    "sigma_min_gt1_below": ("σ_min(T) > 1 below", "rad/s",
                            "below this frequency every error direction grows from level to level "
                            "(none: at no frequency)"),
    "uniform_bound": ("uniform bound of Eq 2.25", NONE,
                      "bound on σ̄(T_de) for every number of followers (exists when ‖T_lp‖∞ < 1)"),
    "uniform bound of Eq 2.25": ("uniform bound of Eq 2.25", NONE,
                                 "bound on σ̄(T_de) for every number of followers (exists when ‖T_lp‖∞ < 1)"),
    "lambda_bound": ("1/‖T_o‖∞", NONE, "largest λ for which T_lp = λ T_o stays below 1 (§3.5)"),
    "dc_gain": ("DC gain of T", NONE, "steady-state error ratio between levels"),
    "kind": ("formation", NONE, "string (Chapter 2) or mesh (Chapter 3)"),
    "pattern": ("pattern", NONE, "the information pattern that generated the diagram"),
    "note": ("note", NONE, "what the analysis could not compute, and why"),
    # packet loss (Chapters 4-5; rows of analyze --json "mjls")
    "p": ("loss probability p", NONE, "probability that a packet is lost (Bernoulli channel)"),
    "stable": ("second-moment stable", NONE, "E‖x(k)‖² → 0 from every initial state and mode"),
    "radius": ("SMS radius", NONE, "spectral radius of the second-moment operator (stable below 1)"),
    "gamma": ("γ = H∞ norm w → z", NONE, "worst-case gain from the exogenous input to the performance outputs "
                                         "(Theorem 5.3; mixed units: as the outputs are scaled)"),
    "normalized": ("γ(p)/γ(0)", NONE, "performance relative to no packet loss (as Figs 5.3, 6.9)"),
    "bracket": ("certified bracket", NONE, "γ lies in it: upper end by a Theorem 5.3 certificate, lower end by "
                                           "an explicit disturbance"),
    "status": ("status", NONE, "success: the bracket is within tolerance; anything else is flagged"),
    "modes": ("modes", NONE, "number of Markov modes of the MJLS"),
    "states": ("states", NONE, "number of states of the (reduced) MJLS"),
    # the demo report (Chapter 6)
    "σ̄(T_o) peak (thesis 2.27)": ("σ̄(T_o) peak (thesis 2.27)", NONE, "largest amplification from a "
                                  "predecessor's position to its follower's (Fig 6.5)"),
    "ω at σ̄ peak, rad/s (thesis 2.44)": ("ω at the σ̄ peak (thesis 2.44)", "rad/s", "where it occurs"),
    "ρ[T_o] peak (thesis 1.77)": ("ρ[T_o] peak (thesis 1.77)", NONE, "growth per level far down the mesh"),
    "ω at ρ peak, rad/s (thesis 1.15)": ("ω at the ρ peak (thesis 1.15)", "rad/s", "where it occurs"),
    "eigenvector (thesis [−0.08+0.32i; 0.94; 0.01−0.01i; 0])": (
        "eigenvector at the ρ peak (thesis [−0.08+0.32i; 0.94; 0.01−0.01i; 0])", NONE,
        "direction [y x z ψ] of the errors that grow fastest: mostly x"),
    "sampled loop: σ̄ peak": ("sampled loop: σ̄(T_o) peak", NONE, "the same with the 100 ms ZOH loop"),
    "sampled loop: ω at σ̄ peak, rad/s": ("sampled loop: ω at the σ̄ peak", "rad/s", "where it occurs"),
    "sampled loop: ρ peak": ("sampled loop: ρ[T_o] peak", NONE, "the same with the 100 ms ZOH loop"),
    "sampled loop: ω at ρ peak, rad/s": ("sampled loop: ω at the ρ peak", "rad/s", "where it occurs"),
    "1/‖T_o‖∞": ("1/‖T_o‖∞", NONE, "largest λ for which T_lp = λ T_o stays below 1 (§3.5)"),
    "loss probability": ("loss probability", NONE, "probability that a leader packet is lost"),
    "fraction of packets lost": ("fraction of packets lost", NONE, "lost / sent in this run"),
    "peak x error (3,3), ft": ("peak x spacing error of (3,3)", "ft", "the last helicopter of the mesh"),
    "γ(0), Riccati": ("γ(0), Riccati", NONE, "H∞ norm w → z without losses (Appendix C)"),
    "γ(0), slycot": ("γ(0), slycot", NONE, "the same by slycot's AB13DD (LTI reference)"),
    "γ(1), Riccati": ("γ(1), Riccati", NONE, "H∞ norm with every leader packet lost"),
    "γ(1), slycot": ("γ(1), slycot", NONE, "the same by slycot's AB13DD"),
    "γ(1)/γ(0)": ("γ(1)/γ(0)", NONE, "cost of losing the leader information entirely"),
    "crossover p (thesis ≈ 0.50)": ("crossover p (thesis ≈ 0.50)", NONE,
                                    "above this loss rate leader information hurts"),
    "sweep points": ("sweep points", NONE, "loss probabilities of the sweep"),
    "sweep time, s": ("sweep time", "s", "wall time of the H∞ sweep"),
}


def describe(key: str, units: dict | None = None) -> tuple[str, str, str]:
    """(label, unit, meaning) of a quantity.

    Parameters
    ----------
    key : str
        A JSON key (``sigma_peak``) or a report number's name.
    units : dict, optional
        Overrides for keys the table cannot know (names with a value in them): key → unit, or
        key → (unit, meaning), or key → (label, unit, meaning).

    Returns
    -------
    tuple of str
        The unit is :data:`UNKNOWN` when neither ``units`` nor the table has the key.
    """
    if units and key in units:
        u = units[key]
        if isinstance(u, str):
            base = QUANTITIES.get(key, (key, u, ""))
            return base[0], u, base[2]
        if len(u) == 2:
            return key, u[0], u[1]
        return tuple(u)
    return QUANTITIES.get(key, (key, UNKNOWN, ""))
