"""meshflight: co-simulation and MJLS analysis of vehicle formations.

>>> import meshflight as mf
>>> d = mf.load(mf.topologies.path("thesis/ch2_predecessor.toml"))
>>> r = mf.simulate(d, t_final=40.0)          # r.time, r["e3.e"]
>>> m = mf.linearize(d)                        # MJLS (one mode without channels)
>>> mf.solvers.hinf_norm(m)                    # doctest: +SKIP
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

# The face is lazy (PEP 562): every ``import meshflight.<layer>`` runs this file
# first, so importing the solvers here would make ``import meshflight.components``
# load the co-simulation and the MJLS code.  A name is imported on first use.
_SUBPACKAGES = ("errors", "components", "topologies", "solvers", "fmus")
_LAZY = {
    "MeshflightError": "meshflight.errors",
    "load": "meshflight.topologies", "Diagram": "meshflight.topologies",
    "simulate": "meshflight.solvers.cosim", "SimulationResult": "meshflight.solvers.cosim",
    "linearize": "meshflight.solvers.linearize",
    "trim": "meshflight.solvers.trim",
    "read_log": "meshflight.solvers.mcaplog",
    "MJLS": "meshflight.solvers.mjls",
}

__all__ = ["load", "simulate", "linearize", "trim", "read_log", "MJLS", "Diagram", "SimulationResult",
           "MeshflightError", "errors", "components", "topologies", "solvers", "__version__"]


def _install_plugins():
    # The FMI/SSP layer registers its file loaders (.ssp, .ssd) and the "FMU" block
    # type with the topology loader; the face, which knows every layer, makes sure
    # it has done so before it hands out the loader.
    importlib.import_module("meshflight.fmus")


def __getattr__(name):
    if name in _SUBPACKAGES:
        value = importlib.import_module(f"{__name__}.{name}")
    elif name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    if name in ("load", "topologies"):
        _install_plugins()
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | set(_SUBPACKAGES))
