"""Analysis and simulation solvers of meshflight.

Co-simulation (:mod:`.cosim`), linearization (:mod:`.linearize`), string and
mesh stability (:mod:`.stability`), Markov jump linear systems (:mod:`.mjls`),
H-infinity synthesis (:mod:`.synthesis`), estimation over lossy links
(:mod:`.estimation`) and parameter sweeps (:mod:`.sweep`).
"""
from __future__ import annotations

import importlib

_LAZY = {
    "MJLS": "mjls", "sms": "mjls", "hinf_norm": "hinf", "h2_norm": "mjls",
    "HinfResult": "hinf", "verify_certificate": "hinf",
    "GeneralizedPlant": "synthesis", "hinf_synthesis": "synthesis",
    "critical_loss_rate": "estimation",
    "simulate": "cosim", "SimulationResult": "cosim",
    "linearize": "linearize",
    "IndependentLinksMJLS": "mjls_links", "LinkTerm": "mjls_links",
    "EnsembleResult": "ensemble", "output_moments": "mjls_moments", "monte_carlo_check": "ensemble_check",
}


def __getattr__(name):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'meshflight.solvers' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{mod}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
