"""The compiled integrator (``fmus/c/mf_me.c``) for model-exchange FMUs without event indicators.

A model-exchange FMU is integrated between communication points with the inputs held
(:mod:`.me_integrate`).  Through scipy every right-hand side costs two fmpy calls and
the integrator's Python (192 µs per vehicle-step for a 3-state LagVehicle export).  For
FMUs that declare no event indicators — so no state event can be missed between steps —
:class:`CompiledMe` integrates each segment in C instead: Dormand–Prince 5(4) with
Hairer's error control at the same tolerances (rtol 1e-10, atol 1e-12), calling the FMU's
own ``SetTime`` / ``SetContinuousStates`` / ``GetDerivatives`` and, after every accepted
step, ``CompletedIntegratorStep`` through its function pointers; a step event returns to
Python, which handles it as before.  Time events end segments as before.  FMUs with event
indicators keep the scipy path (DOP853 with dense output for the root location).
``MESHFLIGHT_FMU_LOOP=python`` keeps the scipy path for every FMU; without gcc it is used too.
"""
from __future__ import annotations

import ctypes
import os

import numpy as np

_SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "c", "mf_me.c")
_LIB: list = []


class _Me(ctypes.Structure):
    _fields_ = [("version", ctypes.c_int), ("c", ctypes.c_void_p), ("set_time", ctypes.c_void_p),
                ("set_x", ctypes.c_void_p), ("get_dx", ctypes.c_void_p), ("completed", ctypes.c_void_p)]


def _library():
    if _LIB:
        return _LIB[0]
    from ._clib import compiled_library
    lib = None
    path = compiled_library(_SRC, "mf_me", libs=("-lm",))
    if path is not None:
        lib = ctypes.CDLL(path)
        p = ctypes.c_void_p
        lib.mf_me_integrate.argtypes = [p, ctypes.c_long, p, p, ctypes.c_double, ctypes.c_double,
                                        ctypes.c_double, p, p, p]
        lib.mf_me_integrate.restype = ctypes.c_int
    _LIB.append(lib)
    return lib


_CALLS = ("SetTime", "SetContinuousStates", "GetDerivatives", "CompletedIntegratorStep")


class CompiledMe:
    """One C call per integration segment of one ME instance (see module docstring).

    Parameters
    ----------
    lib : ctypes.CDLL
    inst : FmuInstance
        A model-exchange instance with states and no event indicators.
    """

    RTOL, ATOL = 1e-10, 1e-12

    def __init__(self, lib, inst):
        self.lib, self.n = lib, int(inst.nx)
        dll = inst.fmu.dll
        v = inst.info.version
        pre = "fmi2" if v == 2 else "fmi3"
        fn = lambda name: ctypes.cast(getattr(dll, pre + name), ctypes.c_void_p).value  # noqa: E731
        self.me = _Me(v, inst.fmu.component, fn("SetTime"), fn("SetContinuousStates"),
                      fn("GetDerivatives" if v == 2 else "GetContinuousStateDerivatives"),
                      fn("CompletedIntegratorStep"))
        self.x, self.t, self.h = np.zeros(self.n), np.zeros(1), np.zeros(1)
        self.work, self.flags = np.zeros(9 * self.n), np.zeros(4, np.int32)
        self._p = (ctypes.addressof(self.me), self.x.ctypes.data, self.t.ctypes.data, self.h.ctypes.data,
                   self.work.ctypes.data, self.flags.ctypes.data)

    @classmethod
    def build(cls, inst):
        """The integrator for this instance, or None (event indicators, no states, no compiler, or opted out)."""
        if (os.environ.get("MESHFLIGHT_FMU_LOOP") == "python" or inst.interface != "me" or not inst.nx
                or inst.nz):
            return None
        lib = _library()
        return cls(lib, inst) if lib is not None else None

    def integrate(self, t0: float, x0: np.ndarray, t1: float) -> tuple[int, float, np.ndarray, int, int, str]:
        """Integrate from (t0, x0) towards t1; ``(rc, t, x, enter, terminate, failed call)``."""
        self.x[:] = x0
        self.t[0] = t0
        p = self._p
        rc = self.lib.mf_me_integrate(p[0], self.n, p[1], p[2], t1, self.RTOL, self.ATOL, p[3], p[4], p[5])
        call = _CALLS[int(self.flags[2])] if rc == -1 else ""
        return rc, float(self.t[0]), self.x.copy(), int(self.flags[0]), int(self.flags[1]), call
