"""The compiled integrator (``fmus/c/mf_me.c``) for model-exchange FMUs, with or without event indicators.

A model-exchange FMU is integrated between communication points with the inputs held
(:mod:`.me_integrate`).  Through scipy every right-hand side costs two fmpy calls and
the integrator's Python (192 µs per vehicle-step for a 3-state LagVehicle export).
:class:`CompiledMe` integrates each segment between events in C instead: Dormand–Prince 5(4)
with Hairer's error control at the same tolerances (rtol 1e-10, atol 1e-12), calling the FMU's
own ``GetContinuousStates`` / ``SetTime`` / ``SetContinuousStates`` / ``GetDerivatives`` and,
after every accepted step, ``GetEventIndicators`` and ``CompletedIntegratorStep`` through its
function pointers.  A sign change of an event indicator is located in C by bisection on the
step's continuous extension to ``EVENT_TOL`` (as the scipy path does on DOP853's dense output);
the segment then returns to Python at the located time, which handles the event (event mode,
event iteration, reinitialization) and starts the next segment.  Step events return the same
way; time events end segments.  ``MESHFLIGHT_FMU_LOOP=python`` keeps the scipy path for every
FMU; without gcc it is used too.
"""
from __future__ import annotations

import ctypes
import os

import numpy as np

_SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "c", "mf_me.c")
_LIB: list = []


class _Me(ctypes.Structure):
    _fields_ = [("version", ctypes.c_int), ("c", ctypes.c_void_p), ("set_time", ctypes.c_void_p),
                ("set_x", ctypes.c_void_p), ("get_dx", ctypes.c_void_p), ("completed", ctypes.c_void_p),
                ("get_z", ctypes.c_void_p), ("get_x", ctypes.c_void_p)]


def _library():
    if _LIB:
        return _LIB[0]
    from ._clib import compiled_library
    lib = None
    path = compiled_library(_SRC, "mf_me", libs=("-lm",))
    if path is not None:
        lib = ctypes.CDLL(path)
        p, d, i = ctypes.c_void_p, ctypes.c_double, ctypes.c_int
        lib.mf_me_integrate.argtypes = [p, ctypes.c_long, ctypes.c_long, p, p, d, d, d, d, p, p, i, i, p, p, p]
        lib.mf_me_integrate.restype = ctypes.c_int
    _LIB.append(lib)
    return lib


_CALLS = ("SetTime", "SetContinuousStates", "GetDerivatives", "CompletedIntegratorStep", "GetEventIndicators",
          "GetContinuousStates")


class CompiledMe:
    """One C call per integration segment of one ME instance (see module docstring).

    Parameters
    ----------
    lib : ctypes.CDLL
    inst : FmuInstance
        A model-exchange instance with continuous states or event indicators (without states each segment
        is one step: the indicators read at its end, a crossing located in time, CompletedIntegratorStep
        called after it).

    Attributes
    ----------
    sign : numpy.ndarray
        The signs of the event indicators the next segment compares against (see :meth:`integrate`).
    """

    RTOL, ATOL = 1e-10, 1e-12

    def __init__(self, lib, inst):
        self.lib, self.n, self.nz = lib, int(inst.nx), int(inst.nz)
        dll = inst.fmu.dll
        v = inst.info.version
        pre = "fmi2" if v == 2 else "fmi3"
        fn = lambda name: ctypes.cast(getattr(dll, pre + name), ctypes.c_void_p).value  # noqa: E731
        self.me = _Me(v, inst.fmu.component, fn("SetTime"), fn("SetContinuousStates"),
                      fn("GetDerivatives" if v == 2 else "GetContinuousStateDerivatives"),
                      fn("CompletedIntegratorStep"), fn("GetEventIndicators") if self.nz else None,
                      fn("GetContinuousStates"))
        self.event_tol = float(inst.EVENT_TOL)
        self.x, self.t, self.h = np.zeros(self.n), np.zeros(1), np.zeros(1)
        self.sign = np.zeros(self.nz)
        self.work, self.flags = np.zeros(9 * self.n + self.nz), np.zeros(6, np.int32)
        self.crossed = np.zeros(max(self.nz, 1), np.int32)
        self._p = (ctypes.addressof(self.me), self.x.ctypes.data, self.t.ctypes.data, self.h.ctypes.data,
                   self.sign.ctypes.data, self.work.ctypes.data, self.crossed.ctypes.data, self.flags.ctypes.data)

    @classmethod
    def build(cls, inst):
        """The integrator for this instance, or None (not model exchange, neither states nor event indicators,
        no compiler, or opted out)."""
        if os.environ.get("MESHFLIGHT_FMU_LOOP") == "python" or inst.interface != "me" or not (inst.nx or inst.nz):
            return None
        lib = _library()
        return cls(lib, inst) if lib is not None else None

    def integrate(self, t0: float, x0: np.ndarray | None, t1: float, check_last: bool = False):
        """Integrate from t0 towards t1, stopping at the first event.

        Parameters
        ----------
        t0, t1 : float
            Start and end of the segment.
        x0 : numpy.ndarray or None
            The states at t0; None reads them from the FMU.
        check_last : bool
            Compare the indicators at t0 with :attr:`sign` (the signs at the end of the previous
            communication step): a change is a state event at t0, before anything is integrated.

        Returns
        -------
        tuple
            ``(rc, t, x, event, terminate, failed call)``: rc 0, -1 (a failed FMI call, named) or -2 (step
            size underflow); event ``"state"`` (located; the FMU is set at t, x), ``"step"``
            (``completedIntegratorStep`` asked for event mode) or None (t = t1).
        """
        if x0 is not None:
            self.x[:] = x0
        self.t[0] = t0
        p = self._p
        rc = self.lib.mf_me_integrate(p[0], self.n, self.nz, p[1], p[2], t1, self.RTOL, self.ATOL, self.event_tol,
                                      p[3], p[4], int(x0 is None), int(check_last), p[5], p[6], p[7])
        fl = self.flags
        call = _CALLS[int(fl[2])] if rc == -1 else ""
        event = "state" if fl[4] or fl[5] else ("step" if fl[0] else None)
        return rc, float(self.t[0]), self.x.copy(), event, int(fl[1]), call
