"""The co-simulation master's stepper for FmuBlocks, and where their archives are unpacked.

:class:`FmuGroup` is what the co-simulation master's batch delegates to for
FmuBlocks (``_Group`` calls ``block.numeric_group``).  Per communication
step [t_k, t_k + h]:

* ``outputs(t_k)``: set the inputs of t_k, read the outputs (coupling
  ``direct``), or return the outputs read right after the previous doStep
  (coupling ``after_step``, the Jacobi convention of libcosim and fmpy.ssp);
* ``advance(t_k)``: with the inputs of t_k held, ``doStep(t_k, h)`` for
  co-simulation, or integrate the model-exchange FMU over the step
  (:mod:`.me_integrate`).

One instance is :class:`~.instance.FmuInstance`; Jacobians are in
:mod:`.jacobian`.  Both are re-exported here.
"""
from __future__ import annotations

import weakref

import numpy as np

from meshflight.components.errors import FMUError

from . import archive, fastgroup, watchdog
from .instance import FmuInstance
from .jacobian import linearize_fmu

__all__ = ["FmuGroup", "FmuInstance", "linearize_fmu", "unzip"]

def unzip(path: str) -> str:
    """The folder an FMU is unpacked into (see :func:`.archive.unpacked`)."""
    return archive.unpacked(path)


class FmuGroup:
    """The master's stepper for FmuBlocks of one batch (see module docstring)."""

    def __init__(self, blocks, h: float, in_idx: np.ndarray, out_idx: np.ndarray):
        self.blocks, self.h = blocks, h
        self.in_idx, self.out_idx = in_idx, out_idx
        self.instances = []
        try:
            for b in blocks:
                self.instances.append(FmuInstance(b))
        except Exception:
            for inst in self.instances:
                inst.free()
            raise
        self._finalizer = weakref.finalize(self, _free_all, list(self.instances))
        self.after = [b.params["coupling"] == "after_step" for b in blocks]
        self.cached: list[np.ndarray | None] = [None] * len(blocks)
        self.loop = fastgroup.CompiledLoop.build(self.instances, in_idx, out_idx, self.after)
        limits = [float(b.params.get("fmu_timeout") or 0.0) for b in blocks]
        self.timeout = min((x for x in limits if x > 0), default=None)
        self._current = 0

    def outputs(self, t: float, sig: np.ndarray, theta) -> None:
        if self.loop is not None and _flat(sig):
            cached = np.array([a and c is not None for a, c in zip(self.after, self.cached)])
            self._check(self.loop.outputs(sig, cached), t)
            for i in np.flatnonzero(cached):
                sig[self.out_idx[i]] = self.cached[i]
            return
        for i, inst in enumerate(self.instances):
            if self.after[i] and self.cached[i] is not None:
                sig[self.out_idx[i]] = self.cached[i]
                continue
            inst.set_inputs(sig[self.in_idx[i]])
            sig[self.out_idx[i]] = inst.get_outputs(t)

    def advance(self, t: float, sig: np.ndarray, theta) -> None:
        """Step every FMU of the group from t to t + h, on the watchdog's worker thread (one hand-off per step).

        Ctrl-C interrupts the wait even when an FMU never returns from ``doStep``; ``fmu_timeout``
        (the smallest non-zero one of the group) bounds the whole step.
        """
        self._current = 0
        try:
            watchdog.call(lambda: self._advance(t, sig), self.timeout)
        except watchdog.Abandoned:
            for inst in self.instances:
                inst.stuck = True
            b = self.blocks[self._current]
            raise FMUError(f"block {b.name!r}: {self.instances[self._current].fmi}DoStep did not return within "
                           f"{self.timeout:g} s (fmu_timeout) at t = {t:g} s; the call was abandoned",
                           file=b.info.path, block=b.name) from None
        except KeyboardInterrupt:
            for inst in self.instances:
                inst.stuck = True   # a worker may still be inside one of them
            raise

    def _advance(self, t: float, sig: np.ndarray) -> None:
        if self.loop is not None and _flat(sig):
            self._check(self.loop.advance(sig, t, self.h), t)
            for i, a in enumerate(self.after):
                if a:
                    self.cached[i] = self.loop.cache[i, :self.instances[i].n_y].copy()
            return
        for i, inst in enumerate(self.instances):
            self._current = i
            inst.set_inputs(sig[self.in_idx[i]])
            inst.do_step(t, self.h)
            if self.after[i]:
                self.cached[i] = inst.get_outputs(t + self.h)

    def _check(self, result: tuple[int, int, int], t: float) -> None:
        """Turn a failure reported by the compiled loop into the FMUError the Python loop would raise."""
        rc, call, status = result
        if not rc:
            return
        inst = self.instances[rc - 1]
        self._current = rc - 1
        st = _STATUS[status] if 0 <= status < len(_STATUS) else "failed"
        raise FMUError(f"block {inst.block.name!r}: fmi2{('SetReal', 'DoStep', 'GetReal')[call]} returned {st} at "
                       f"t = {t:g} s", file=inst.path, block=inst.block.name)

    def close(self) -> None:
        self._finalizer()


_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]


def _flat(sig: np.ndarray) -> bool:
    return sig.dtype == np.float64 and sig.ndim == 1 and sig.flags.c_contiguous


def _free_all(instances) -> None:
    for inst in instances:
        inst.free()
