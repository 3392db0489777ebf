"""fmpy's FMU classes with their FMI function table built once per class, not once per instance.

fmpy's ``_FMU._loadFunctions`` runs ``inspect.getmembers`` and ``inspect.signature`` over the ~34 FMI
wrappers of its class every time an FMU is loaded, to learn each C function's argument and result
types; for the 17 FMUs of issue 13's archive that was 0.034 s of 0.054 s of instantiation.  The
types depend on the class alone.  The classes here let fmpy build the table for the first instance
of a class and keep it (argument names, argument types, result type per function).  A later instance
checks that its library has every function (one ``dlsym`` each: a missing one raises ctypes' own
``AttributeError`` at load, as fmpy does) and gives each function fmpy's attributes when it is first
called — what fmpy would have set, so every call behaves the same.
"""
from __future__ import annotations

import _ctypes

from fmpy import fmi2, fmi3

_TABLES: dict[type, dict[str, tuple]] = {}


class _Functions(dict):
    """An FMU's function table, each C function given its fmpy types when first called (``_call``)."""

    def __init__(self, dll, table: dict):
        super().__init__()
        self.dll, self.table = dll, table

    def __missing__(self, name: str):
        argnames, argtypes, restype = self.table[name]          # KeyError for a name fmpy does not know either
        c_fun = getattr(self.dll, name)
        c_fun.argnames, c_fun.argtypes, c_fun.restype = argnames, argtypes, restype
        self[name] = c_fun
        return c_fun


class _CachedFunctions:
    """Mixin: ``_loadFunctions`` from the table of the first instance of the class (see module docstring)."""

    def _loadFunctions(self) -> None:          # noqa: N802 - fmpy's name
        table = _TABLES.get(type(self))
        if table is None:
            super()._loadFunctions()
            _TABLES[type(self)] = {name: (f.argnames, f.argtypes, f.restype) for name, f in self._functions.items()}
            return
        dll = self.dll
        for name in table:                     # every function present, as fmpy requires, by one dlsym each
            try:
                _ctypes.dlsym(dll._handle, name)
            except OSError:
                getattr(dll, name)             # ctypes' own AttributeError, as fmpy raises it
        self._functions = _Functions(dll, table)


class FMU2Slave(_CachedFunctions, fmi2.FMU2Slave):
    """fmpy's FMI 2.0 co-simulation FMU, its function table built once (see module docstring)."""


class FMU2Model(_CachedFunctions, fmi2.FMU2Model):
    """fmpy's FMI 2.0 model-exchange FMU, its function table built once (see module docstring)."""


class FMU3Slave(_CachedFunctions, fmi3.FMU3Slave):
    """fmpy's FMI 3.0 co-simulation FMU, its function table built once (see module docstring)."""


class FMU3Model(_CachedFunctions, fmi3.FMU3Model):
    """fmpy's FMI 3.0 model-exchange FMU, its function table built once (see module docstring)."""
