"""A whole co-simulation run in C when every batch of a diagram is a compiled FMU group (issue 13, item 9).

The per-step path costs the master's Python around every group call: for each
communication step :func:`meshflight.solvers.cosim.simulate` evaluates the
outputs of every batch, records them, checks them and advances every batch,
each through :class:`~.stepping.FmuGroup` and one ctypes call.  When every
batch of the diagram is an :class:`~.stepping.FmuGroup` stepped by the
compiled loop (:mod:`.fastgroup`: FMI 2 co-simulation, Real signals) and
none needs the watchdog's thread, :func:`run_whole` does all of it in
``mf_run`` (``fmus/c/mf_master.c``) for up to :data:`CHUNK` steps per call:
per step the outputs of every group in the master's order (FMUs whose outputs
are held from the previous step scatter them, the others set their inputs and
are read), the record row ``rec[k] = sig[record_idx]`` into the run's
preallocated buffer, the finiteness check of the signal vector, and the
``fmi2SetReal`` / ``fmi2DoStep`` / ``fmi2GetReal`` of every FMU.  These are
the FMI calls of the per-step path in the same order with the same
arguments, so results are identical to it bit for bit (tested).
``MESHFLIGHT_FMU_LOOP=per-step`` keeps the per-step path (compiled groups, one
call each per step), ``MESHFLIGHT_FMU_LOOP=python`` the Python loop.
"""
from __future__ import annotations

import ctypes
import os

import numpy as np

from . import fastgroup

CHUNK = 1000
"""Communication steps per C call; between calls the progress line moves and Ctrl-C is seen."""


class _CGroup(ctypes.Structure):
    _fields_ = [("n", ctypes.c_long), ("slots", ctypes.c_void_p), ("after", ctypes.c_void_p),
                ("cache", ctypes.c_void_p), ("max_ny", ctypes.c_long), ("held", ctypes.c_void_p)]


def _usable(groups, sig: np.ndarray, rec: np.ndarray, steps: int, nrec: int) -> bool:
    if os.environ.get("MESHFLIGHT_FMU_LOOP") in ("per-step", "python"):
        return False
    return (bool(groups) and all(g.loop is not None and g.bounded for g in groups)
            and sig.dtype == np.float64 and sig.ndim == 1 and sig.flags.c_contiguous
            and rec.dtype == np.float64 and rec.flags.c_contiguous and rec.shape == (steps + 1, nrec))


def run_whole(passes, advancing, sig: np.ndarray, h: float, steps: int, rec: np.ndarray, record_idx: np.ndarray,
              progress=None) -> int | None:
    """Run steps 0 … ``steps`` of a diagram whose batches are all compiled FMU groups, in C.

    Parameters
    ----------
    passes : list of FmuGroup
        The batches in the master's output order (feedthrough levels); the caller
        (:meth:`.stepping.FmuGroup.run_whole`) checked that every batch is an FmuGroup.
    advancing : list of FmuGroup
        The batches advanced after each step, in the master's order.
    sig : ndarray
        The master's signal vector (updated in place; at the end it holds the last step's signals).
    h : float
        Communication step (s); t_k = k h.
    steps : int
        Number of steps: outputs are recorded at k = 0 … steps, the FMUs step for k < steps.
    rec : ndarray, shape (steps + 1, len(record_idx))
        The record, filled row by row.
    record_idx : array of int
        Positions in ``sig`` of the recorded values.
    progress : callable, optional
        Called with the number of steps done after every :data:`CHUNK` steps.

    Returns
    -------
    int or None
        None when the diagram does not qualify (the caller steps it itself); else the number of
        rows recorded: ``steps + 1``, or k + 1 when a signal became non-finite at step k (``sig``
        holds that step's signals, for the caller's error).

    Raises
    ------
    FMUError
        An FMI call failed; the same message as the per-step path.
    """
    groups = list({id(g): g for g in [*passes, *advancing]}.values())
    nrec = len(record_idx)
    if not _usable(groups, sig, rec, steps, nrec):
        return None
    lib = fastgroup._library()
    keep, cg = [], {}
    for g in groups:
        held = np.array([a and c is not None for a, c in zip(g.after, g.cached)], np.int32)
        for i in np.flatnonzero(held):
            g.loop.cache[i, :g.instances[i].n_y] = g.cached[i]
        keep.append(held)
        cg[id(g)] = (_CGroup(g.loop.n, ctypes.addressof(g.loop.slots), g.loop.after.ctypes.data,
                             g.loop.cache.ctypes.data, g.loop.max_ny, held.ctypes.data), held)
    pass_arr = (ctypes.POINTER(_CGroup) * max(len(passes), 1))(*[ctypes.pointer(cg[id(g)][0]) for g in passes])
    adv_arr = (ctypes.POINTER(_CGroup) * max(len(advancing), 1))(*[ctypes.pointer(cg[id(g)][0]) for g in advancing])
    idx = np.ascontiguousarray(record_idx, np.int64)
    err, k_stop = np.zeros(5, np.int32), ctypes.c_long(0)
    try:
        k0 = 0
        while k0 <= steps:
            k1 = min(k0 + CHUNK, steps + 1)
            rc = lib.mf_run(len(passes), ctypes.addressof(pass_arr), len(advancing), ctypes.addressof(adv_arr),
                            sig.ctypes.data, sig.size, k0, k1, steps, h, idx.ctypes.data, nrec, rec.ctypes.data,
                            err.ctypes.data, ctypes.byref(k_stop))
            if rc == 1:
                g = (passes if err[4] == 0 else advancing)[int(err[0])]
                g._check((int(err[1]) + 1, int(err[2]), int(err[3])), k_stop.value * h)
            if rc == 2:
                return k_stop.value + 1
            if progress is not None:
                progress(min(k1, steps))
            k0 = k1
        return steps + 1
    finally:
        for g in groups:
            g.adopt_cache(cg[id(g)][1].astype(bool))
