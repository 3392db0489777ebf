"""meshflight: co-simulation and MJLS analysis of vehicle formations.

>>> import meshflight as mf
>>> d = mf.load(mf.topologies.path("thesis/ch2_predecessor.toml"))
>>> r = mf.simulate(d, t_final=40.0)          # r.time, r["e3.e"]
>>> m = mf.linearize(d)                        # MJLS (one mode without channels)
>>> mf.solvers.hinf_norm(m)                    # doctest: +SKIP
"""
from __future__ import annotations

from . import errors
from .errors import MeshflightError
from meshflight import components, topologies, solvers
from meshflight.topologies import load, Diagram
from meshflight.solvers.cosim import simulate, SimulationResult
from meshflight.solvers.linearize import linearize
from meshflight.solvers.mcaplog import read_log
from meshflight.solvers.mjls import MJLS

__version__ = "0.1.0"

__all__ = ["load", "simulate", "linearize", "read_log", "MJLS", "Diagram", "SimulationResult",
           "MeshflightError", "errors", "components", "topologies", "solvers", "__version__"]
