"""The one family of exceptions meshflight raises (re-exported).

The classes live in the bottom layer, :mod:`meshflight.components.errors`, so
that no module below the public face has to import it; this module keeps the
documented name ``meshflight.errors`` working.  The objects are the same, so
``except meshflight.errors.TopologyError`` catches what any layer raises.
"""
from __future__ import annotations

from meshflight.components.errors import (AlgebraicLoopError, AnalysisError, ConnectionError_, FMUError,
                                          MeshflightError, ParameterError, SimulationError, SolverError,
                                          TopologyError)

__all__ = ["MeshflightError", "TopologyError", "ConnectionError_", "AlgebraicLoopError",
           "ParameterError", "SimulationError", "AnalysisError", "SolverError", "FMUError"]
