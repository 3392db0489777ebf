"""The compiled stepping loop (``fmus/c/mf_master.c``) for a group of FMI 2 co-simulation FMUs.

Per communication step the Python master would make about four fmpy calls
per FMU (set inputs, doStep, read outputs), each through ctypes and fmpy's
argument conversion.  When every FMU of a group is FMI 2.0 co-simulation with
only Real inputs and outputs, :class:`CompiledLoop` makes one ctypes call per
step for the whole group instead: C gathers each FMU's inputs from the
master's signal vector, calls the FMU's own ``fmi2SetReal``, ``fmi2DoStep``
and ``fmi2GetReal`` through their function pointers (taken from the library
fmpy loaded), and scatters the outputs back.  Results are identical to the
Python loop (same calls, same order).  The loop is compiled once with the
system gcc into ``$MESHFLIGHT_CACHE/fmus``; without gcc the Python loop runs.
"""
from __future__ import annotations

import ctypes
import os

import numpy as np

_SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "c", "mf_master.c")
_LIB: list = []          # [ctypes.CDLL] once built, [None] if it cannot be


class _Slot(ctypes.Structure):
    _fields_ = [("component", ctypes.c_void_p), ("set", ctypes.c_void_p), ("step", ctypes.c_void_p),
                ("get", ctypes.c_void_p), ("nu", ctypes.c_long), ("ny", ctypes.c_long),
                ("vr_u", ctypes.c_void_p), ("vr_y", ctypes.c_void_p), ("in_idx", ctypes.c_void_p),
                ("out_idx", ctypes.c_void_p), ("u", ctypes.c_void_p), ("y", ctypes.c_void_p)]


def _library():
    if _LIB:
        return _LIB[0]
    from ._clib import compiled_library
    from .codegen import fmi_headers
    lib = None
    path = compiled_library(_SRC, "mf_master", flags=("-I", fmi_headers()))
    if path is not None:
        lib = ctypes.CDLL(path)
        p = ctypes.c_void_p
        lib.mf_group_outputs.argtypes = [ctypes.c_long, p, p, p, p]
        lib.mf_group_advance.argtypes = [ctypes.c_long, p, p, ctypes.c_double, ctypes.c_double, p, p,
                                         ctypes.c_long, p]
        lg, d = ctypes.c_long, ctypes.c_double
        lib.mf_run.argtypes = [lg, p, lg, p, p, lg, lg, lg, lg, d, p, lg, p, p, p]
    _LIB.append(lib)
    return lib


def _plain(access) -> bool:
    return access.n == 0 or access.plain


def eligible(instances) -> bool:
    """True when every instance is FMI 2 co-simulation with only Real inputs and outputs."""
    return bool(instances) and all(
        i.info.version == 2 and i.interface == "cs" and _plain(i._in_cont) and i._in_disc.n == 0
        and _plain(i._out) for i in instances)


class CompiledLoop:
    """One C call per communication step for a group of FMU instances (see module docstring).

    Parameters
    ----------
    instances : list of FmuInstance
    in_idx, out_idx : array of int, shape (n, n_u) and (n, n_y)
        Positions of each instance's inputs and outputs in the master's signal vector.
    after : list of bool
        Coupling ``after_step`` per instance.
    """

    def __init__(self, lib, instances, in_idx, out_idx, after):
        self.lib, self.n = lib, len(instances)
        self.keep = []                                   # arrays the C side points into
        self.slots = (_Slot * self.n)()
        self.max_ny = max(int(i.n_y) for i in instances) or 1
        for k, inst in enumerate(instances):
            dll = inst.fmu.dll
            arrs = [np.ascontiguousarray(inst.vr_u, np.uint32), np.ascontiguousarray(inst.vr_y, np.uint32),
                    np.ascontiguousarray(in_idx[k], np.int64), np.ascontiguousarray(out_idx[k], np.int64),
                    np.zeros(max(inst.n_u, 1)), np.zeros(max(inst.n_y, 1))]
            self.keep.append(arrs)
            addr = [a.ctypes.data for a in arrs]
            fn = lambda name: ctypes.cast(getattr(dll, name), ctypes.c_void_p).value  # noqa: E731
            self.slots[k] = _Slot(inst.fmu.component, fn("fmi2SetReal"), fn("fmi2DoStep"), fn("fmi2GetReal"),
                                  int(inst.n_u), int(inst.n_y), *addr)
        self.after = np.array(after, np.int32)
        self.cached_mask = np.zeros(self.n, np.int32)
        self.cache = np.zeros((self.n, self.max_ny))
        self.err = np.zeros(2, np.int32)
        # addresses taken once: numpy's .ctypes is a costly object to build on every step
        self._p = (ctypes.addressof(self.slots), self.after.ctypes.data, self.cache.ctypes.data,
                   self.err.ctypes.data, self.cached_mask.ctypes.data)
        self._sig: tuple = (None, 0)

    @classmethod
    def build(cls, instances, in_idx, out_idx, after):
        """The loop for these instances, or None (not all FMI 2 CS with Real signals, or no compiler)."""
        if os.environ.get("MESHFLIGHT_FMU_LOOP") == "python" or not eligible(instances):
            return None
        lib = _library()
        return cls(lib, instances, in_idx, out_idx, after) if lib is not None else None

    def _sig_ptr(self, sig: np.ndarray) -> int:
        if self._sig[0] is not sig:
            self._sig = (sig, sig.ctypes.data)
        return self._sig[1]

    def outputs(self, sig: np.ndarray, cached=None) -> tuple[int, int, int]:
        """Set inputs and read outputs of every slot not ``cached`` (bool per slot, None: none);
        (0, …) or (1 + slot, call, status)."""
        if cached is not None:
            self.cached_mask[:] = cached
        rc = self.lib.mf_group_outputs(self.n, self._p[0], self._sig_ptr(sig), self._p[4], self._p[3])
        return (rc, int(self.err[0]), int(self.err[1])) if rc else (0, 0, 0)

    def advance(self, sig: np.ndarray, t: float, h: float) -> tuple[int, int, int]:
        """Step every slot over [t, t + h]; outputs of ``after`` slots land in ``self.cache``."""
        rc = self.lib.mf_group_advance(self.n, self._p[0], self._sig_ptr(sig), t, h, self._p[1], self._p[2],
                                       self.max_ny, self._p[3])
        return (rc, int(self.err[0]), int(self.err[1])) if rc else (0, 0, 0)
