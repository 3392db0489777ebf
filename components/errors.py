"""The one family of exceptions meshflight raises.

Every error a user can cause is a :class:`MeshflightError`.  It carries the
location of the fault (file, line, block, port) as attributes, and its message
names them, so the CLI can print a single line and exit with status 2.

The family lives here, in the bottom layer, so that blocks, topologies, solvers
and FMUs can raise it without importing the public face; :mod:`meshflight.errors`
re-exports it under its documented name.  This module imports nothing.
"""
from __future__ import annotations


class MeshflightError(Exception):
    """Base class of every error meshflight reports to a user.

    Parameters
    ----------
    message : str
        What went wrong, in words.
    file : str, optional
        The topology, log or FMU file at fault.
    line : int, optional
        Line in ``file`` where the fault is, when known.
    block : str, optional
        Name of the block at fault.
    port : str, optional
        Name of the port at fault.
    where : tuple of (str, str), optional
        The ``(table, key)`` of a topology document the fault is about, e.g.
        ``("pattern", "lambda")``, for code that knows the key but not the
        line: the loader, which keeps a key-to-line map of the file, fills
        ``line`` from it.
    """

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None,
                 block: str | None = None, port: str | None = None, where: tuple[str, str] | None = None):
        self.file, self.line, self.block, self.port = file, line, block, port
        self.where = where
        self.detail = message
        super().__init__(self._compose())

    def _compose(self) -> str:
        where = ""
        if self.file:
            where = f"{self.file}:{self.line}: " if self.line else f"{self.file}: "
        return where + self.detail

    def with_file(self, file: str, line: int | None = None) -> "MeshflightError":
        """Return this error with the file (and line) it came from filled in."""
        if self.file is None:
            self.file = file
        if self.line is None and line is not None:
            self.line = line
        self.args = (self._compose(),)
        return self


class TopologyError(MeshflightError):
    """A topology file is malformed or describes an invalid diagram."""


class ConnectionError_(MeshflightError):
    """Two ports cannot be connected (size or unit mismatch, input used twice)."""


class AlgebraicLoopError(MeshflightError):
    """The diagram contains a loop of direct-feedthrough ports."""


class ParameterError(MeshflightError):
    """A block parameter is unknown, missing, of the wrong type or not finite."""


class SimulationError(MeshflightError):
    """The co-simulation could not proceed."""


class AnalysisError(MeshflightError):
    """An analysis was asked of a diagram or system that does not admit it."""


class SolverError(MeshflightError):
    """A numerical solver failed; ``status`` says how."""

    def __init__(self, message: str, *, status: str = "numerical_trouble", **kw):
        self.status = status
        super().__init__(message, **kw)


class FMUError(MeshflightError):
    """An FMU is missing, corrupt, or one of its FMI calls failed."""


__all__ = ["MeshflightError", "TopologyError", "ConnectionError_", "AlgebraicLoopError",
           "ParameterError", "SimulationError", "AnalysisError", "SolverError", "FMUError"]
